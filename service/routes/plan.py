"""``/v1/plan``: one plan (JSON with a map_id, or multipart single-shot), a batch, and a rendered PNG."""

from __future__ import annotations

import asyncio
import logging
import math
import time
from typing import Any

import orjson
from fastapi import APIRouter, Query, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import Response
from pydantic import ValidationError

from clients.models import BatchRequest, BatchResponse, ErrorResponse, PlanOptions, PlanQuery, PlanRequest, PlanResponse

from ..deps import AppState, Principal, State, get_map
from ..errors import ApiError, error_body, from_planner, request_id
from ..pool import DeadlineExceeded, Overloaded, PoolClosed, WorkerCrashed
from ..store import StoredMap
from .maps import ingest

log = logging.getLogger("service")
router = APIRouter(prefix="/plan", tags=["plan"])
_ERRORS: dict[int | str, dict[str, Any]] = {
    code: {"model": ErrorResponse} for code in (400, 404, 413, 415, 422, 500, 503, 504)}


def _inline(model: type) -> dict[str, Any]:
    schema = model.model_json_schema(ref_template="#/components/schemas/{model}")
    schema.pop("$defs", None)  # PlanOptions is in components already (through the batch route)
    return schema


_PLAN_BODY = {"requestBody": {"required": True, "content": {
    "application/json": {"schema": _inline(PlanRequest)},
    "multipart/form-data": {"schema": {
        "type": "object", "required": ["map", "request"],
        "properties": {"map": {"type": "string", "format": "binary", "description": "the map file"},
                       "request": {**_inline(PlanQuery), "description": "PlanQuery as JSON (no map_id)"}}},
        "encoding": {"request": {"contentType": "application/json"}}},
}}}


def _check_options(options: PlanOptions) -> dict[str, Any]:
    """The planner validates the values (ranges live there); do it here too, before taking a worker."""
    import planner

    kwargs = options.planner_kwargs()
    planner.PlanOptions.from_kwargs(kwargs)  # InvalidArgumentError -> 422 validation_error
    return kwargs


async def _run(state: AppState, request: Request, stored: StoredMap, queries: list[tuple[Any, Any]],
               options: PlanOptions, *, grid_path: bool = False, op: str = "plan",
               scale: int | None = None) -> list[Any]:
    """Plan on a worker; each item is a result (dict or PNG bytes) or an ApiError."""
    s, pool = state.settings, state.pool
    task = {"op": op, "queries": queries, "options": _check_options(options), "grid_path": grid_path,
            "scale": scale, "max_waypoints": s.max_waypoints}
    loop = asyncio.get_running_loop()
    retry = {"Retry-After": str(s.retry_after_s)}
    t0 = time.perf_counter()
    try:
        reply = await pool.run(task, stored, loop.time() + s.request_timeout_s,
                               answer_grace_s=s.kill_grace_s if len(queries) > 1 else 0.0)
    except Overloaded as exc:
        state.metrics.rejected.inc()
        raise ApiError(503, "overloaded", str(exc), headers=retry) from None
    except DeadlineExceeded as exc:
        state.metrics.plans.labels("timeout").inc()
        raise ApiError(504, "timeout", f"{exc} (request_timeout_s={s.request_timeout_s})",
                       limit_s=s.request_timeout_s) from None
    except WorkerCrashed as exc:
        state.metrics.plans.labels("worker_crashed").inc()
        raise ApiError(503, "worker_crashed", f"{exc}; it has been replaced, retry the request",
                       headers=retry) from None
    except PoolClosed as exc:
        raise ApiError(503, "shutting_down", str(exc), headers=retry) from None
    request.state.pool_ms = (time.perf_counter() - t0) * 1000  # wait + IPC + planning, for Server-Timing
    out: list[Any] = []
    for item in reply["results"]:
        if item[0] == "ok":
            if op == "plan":
                state.metrics.observe_plan(item[1])
            out.append(item[1])
            continue
        _, code, message, details = item
        state.metrics.plans.labels(code).inc()
        if code == "timeout":
            out.append(ApiError(504, "timeout", f"{message} (request_timeout_s={s.request_timeout_s})"))
        elif code == "internal":
            log.error("worker error (request_id=%s):\n%s", request_id(request), details.get("traceback"))
            out.append(ApiError(500, "internal", f"internal error in the worker; quote request_id "
                                                 f"{request_id(request)} when reporting it"))
        else:
            out.append(from_planner(code, message, details))
    return out


def _one(items: list[Any]) -> Any:
    if isinstance(items[0], ApiError):
        raise items[0]
    return items[0]


def _parse(model: type, raw: bytes | str, loc: str) -> Any:
    try:
        return model.model_validate_json(raw)
    except ValidationError as exc:  # same 422 shape as FastAPI's own body validation
        raise RequestValidationError([{**e, "loc": (loc, *e["loc"])} for e in exc.errors()]) from None


@router.post("", response_model=PlanResponse, openapi_extra=_PLAN_BODY, responses=_ERRORS,
             summary="Plan a path (JSON with map_id, or multipart with the map)")
async def plan(request: Request, state: State, principal: Principal) -> Response:
    """JSON: a ``PlanRequest``. Multipart single-shot: a ``map`` file part and a ``request`` part holding a
    ``PlanQuery`` (the same JSON without ``map_id``); the map is stored, so later plans can use its id."""
    started = time.perf_counter()
    ctype = request.headers.get("content-type", "")
    if ctype.startswith("application/json"):
        req = _parse(PlanRequest, await request.body(), "body")
        stored = await get_map(state, req.map_id, principal=principal)
    elif ctype.startswith("multipart/form-data"):
        form = await request.form(max_files=1, max_fields=1, max_part_size=1 << 20)
        upload, raw = form.get("map"), form.get("request")
        if upload is None or isinstance(upload, str):
            raise ApiError(422, "validation_error", "multipart part 'map' (the map file) is missing",
                           field="map")
        if raw is None or not isinstance(raw, str):
            raise ApiError(422, "validation_error", "multipart part 'request' (PlanQuery JSON) is missing",
                           field="request")
        req = _parse(PlanQuery, raw, "request")
        stored, _ = await ingest(state, await upload.read(state.settings.max_upload_bytes + 1), owner=principal,
                                 decoder=request.app.state.map_decoder, part="map")
    else:
        raise ApiError(415, "unsupported_media_type", f"content-type {ctype or '(none)'!r} is not supported: "
                       "send application/json or multipart/form-data", field="content-type", value=ctype)
    result = _one(await _run(state, request, stored, [(req.start, req.goal)], req.options,
                             grid_path=req.include_grid_path))
    response = Response(orjson.dumps(result), media_type="application/json")  # 5-10x json.dumps
    # where the time went: the handler, the pool round trip (queue + IPC + plan), the plan in the worker
    response.headers["Server-Timing"] = (f"app;dur={(time.perf_counter() - started) * 1000:.3f}, "
                                         f"pool;dur={request.state.pool_ms:.3f}, plan;dur={result['run_time_ms']:.3f}")
    return response


@router.post("/batch", response_model=BatchResponse, responses=_ERRORS, summary="Plan many pairs on one map")
async def plan_batch(body: BatchRequest, request: Request, state: State, principal: Principal) -> Response:
    """One worker plans the queries in order under one deadline; each item gets its result or its error."""
    limit = state.settings.max_batch
    if len(body.queries) > limit:
        raise ApiError(422, "validation_error", f"queries has {len(body.queries)} items, more than "
                       f"max_batch={limit}", field="queries", value=len(body.queries), limit=limit)
    stored = await get_map(state, body.map_id, principal=principal)
    items = await _run(state, request, stored, [(q.start, q.goal) for q in body.queries], body.options,
                       grid_path=body.include_grid_path)
    rid = request_id(request)
    out = [{"index": i, "result": None, "error": error_body(r.code, r.message, rid, **r.details)["error"]}
           if isinstance(r, ApiError) else {"index": i, "result": r, "error": None} for i, r in enumerate(items)]
    failed = sum(isinstance(r, ApiError) for r in items)
    return Response(orjson.dumps({"map_id": stored.map_id, "items": out, "succeeded": len(items) - failed,
                                  "failed": failed}), media_type="application/json")


def _point(text: str, name: str) -> tuple[float, float]:
    """'X,Y': cells, or metres with frame=world (the planner checks which)."""
    try:
        x, y = (float(v) for v in text.split(","))
    except ValueError:
        raise ApiError(422, "validation_error", f"{name} {text!r} is not 'X,Y' numbers", field=name,
                       value=text[:80]) from None
    if not all(math.isfinite(v) and abs(v) <= 1e9 for v in (x, y)):  # the bounds of the JSON routes
        raise ApiError(422, "validation_error", f"{name} {text!r} must be finite numbers within +-1e9",
                       field=name, value=text[:80])
    return x, y


@router.get("/render", response_class=Response, summary="The plan drawn on its map, as PNG",
            responses={200: {"content": {"image/png": {}}}, **_ERRORS})
async def plan_render(request: Request, state: State, principal: Principal, map_id: str,
                      start: str = Query(..., examples=["25,25"]),
                      goal: str = Query(..., examples=["180,280"]),
                      options: str | None = Query(None, description="PlanOptions as JSON",
                                                  examples=['{"smoothing": "apf"}']),
                      scale: int | None = Query(None, ge=1, le=8, description="upscale (default: ~800 px)"),
                      ) -> Response:
    """A GET so a browser can show it: grid path (light blue), key nodes (orange), smoothed path (green)."""
    opts = _parse(PlanOptions, options, "query.options") if options else PlanOptions()
    stored = await get_map(state, map_id, principal=principal)
    png = _one(await _run(state, request, stored, [(_point(start, "start"), _point(goal, "goal"))], opts,
                          op="render", scale=scale))
    return Response(png, media_type="image/png")
