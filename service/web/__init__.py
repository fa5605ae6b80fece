"""The interactive page: ``GET /`` and its assets and bundled example maps under ``/ui/``.

The page is plain HTML, CSS and JavaScript in ``static/`` (no build step, nothing from a CDN); it talks to
the public API only (``POST /v1/maps``, ``GET /v1/maps/{id}``, ``/image`` and ``/costs.png``,
``POST /v1/plan``, ``POST /v1/plan/through_poses``, ``POST /v1/maps/{id}/patches``, ``POST /v1/paths/validate``).
Every URL in it is relative, so it also works behind a path prefix. The example maps and their manifest
``examples.json`` are made by ``examples/make_examples.py``.
"""

from __future__ import annotations

import json
from dataclasses import fields
from functools import lru_cache
from importlib.resources import files
from typing import Any

from fastapi import APIRouter
from fastapi.responses import HTMLResponse, Response

from clients.models import ErrorResponse, PlanOptions

from ..errors import ApiError

router = APIRouter(tags=["page"])
_STATIC = files(__name__) / "static"
_EXAMPLES = files(__name__) / "examples"
_ASSETS = {"app.js": "text/javascript; charset=utf-8", "app.css": "text/css; charset=utf-8"}
_MEDIA = {".png": "image/png", ".map": "text/plain; charset=utf-8"}
# the page and its assets change with the service version: revalidate rather than cache blindly
_NO_CACHE = {"Cache-Control": "no-cache"}
# what the browser must refuse on the page's behalf: it runs only its own script and style sheet, talks only to
# this service, draws maps from blobs, and may not be framed by another site (clickjacking) or sniffed
_PAGE_POLICY = {
    "Content-Security-Policy": "default-src 'none'; script-src 'self'; style-src 'self'; "
                               "img-src 'self' blob: data:; connect-src 'self'; frame-ancestors 'none'; "
                               "base-uri 'none'; form-action 'none'",
    "X-Frame-Options": "DENY",
    "X-Content-Type-Options": "nosniff",
    "Referrer-Policy": "no-referrer",
}
_PAGE_HEADERS = {**_NO_CACHE, **_PAGE_POLICY}
_404 = {404: {"model": ErrorResponse}}


@lru_cache(maxsize=1)
def _manifest() -> dict[str, dict[str, Any]]:
    return {e["name"]: e for e in json.loads((_EXAMPLES / "examples.json").read_text(encoding="utf-8"))}


# HEAD as well as GET (RFC 9110 9.1: a server supports both), so a monitor's or a link checker's HEAD finds the
# page and its files; left out of the OpenAPI document, whose operations are one per route
@router.head("/", include_in_schema=False)
@router.get("/", response_class=HTMLResponse, summary="The interactive planning page")
async def page() -> HTMLResponse:
    return HTMLResponse((_STATIC / "index.html").read_text(encoding="utf-8"), headers=_PAGE_HEADERS)


@router.head("/ui/static/{name}", include_in_schema=False)
@router.get("/ui/static/{name}", response_class=Response, summary="The page's script and style sheet",
            responses=_404)
async def asset(name: str) -> Response:
    if name not in _ASSETS:
        raise ApiError(404, "not_found", f"no page asset {name!r}; there are: {', '.join(sorted(_ASSETS))}",
                       field="name", value=name)
    return Response((_STATIC / name).read_bytes(), media_type=_ASSETS[name], headers=_PAGE_HEADERS)


@router.get("/ui/examples", summary="The bundled example maps, with a suggested start and goal each")
async def examples() -> list[dict[str, Any]]:
    return [{"name": e["name"], "title": e["title"], "url": f"ui/examples/{e['name']}", "start": e["start"],
             "goal": e["goal"]} for e in _manifest().values()]


@router.head("/ui/examples/{name}", include_in_schema=False)
@router.get("/ui/examples/{name}", response_class=Response, summary="One bundled example map file",
            responses={200: {"content": {"image/png": {}, "text/plain": {}}}, **_404})
async def example(name: str) -> Response:
    entry = _manifest().get(name)
    if entry is None:
        raise ApiError(404, "not_found", f"no example map {name!r}; there are: {', '.join(_manifest())}",
                       field="name", value=name)
    file = entry["file"]
    return Response((_EXAMPLES / file).read_bytes(), media_type=_MEDIA[file[file.rindex("."):]],
                    headers={"Content-Disposition": f'inline; filename="{file}"', **_PAGE_POLICY})


@router.get("/ui/defaults", summary="The planner's default for each plan option (the page's placeholders)")
async def defaults() -> dict[str, Any]:
    import planner

    wire = set(PlanOptions.model_fields)
    default = planner.PlanOptions()
    return {f.name: getattr(default, f.name) for f in fields(planner.PlanOptions) if f.name in wire}


__all__ = ["router"]
