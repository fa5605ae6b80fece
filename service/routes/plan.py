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

from ..answer import fewest_grid_cells
from ..deps import AppState, Principal, State, get_map
from ..errors import ApiError, error_body, from_planner, request_id
from ..pool import DeadlineExceeded, Overloaded, PoolClosed, WorkerCrashed
from ..protocol import Answer, Failed, Limits, Ok, Op, Task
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
                       "mask": {"type": "string", "format": "binary", "description": "optional keep-out / "
                                "weighted mask image the size of the map (as on POST /v1/maps)"},
                       "mask_yaml": {"type": "string", "format": "binary", "description": "optional, with "
                                     "mask: a map_server mask YAML"},
                       "request": {**_inline(PlanQuery), "description": "PlanQuery as JSON (no map_id)"}}},
        "encoding": {"request": {"contentType": "application/json"}}},
}}}


async def _mask_parts(form: Any, limit: int) -> dict[str, bytes | None]:
    """The optional ``mask`` / ``mask_yaml`` file parts of a single-shot plan (as on POST /v1/maps)."""
    out: dict[str, bytes | None] = {}
    for name in ("mask", "mask_yaml"):
        part = form.get(name)
        out[name] = None if part is None or isinstance(part, str) else await part.read(limit + 1)
    return out


def _check_options(options: PlanOptions) -> tuple[dict[str, Any], Any]:
    """The planner validates the values (ranges live there); do it here too, before taking a worker.
    Returns the caller's options (to send) and the planner's view with every default filled in."""
    import planner

    kwargs = options.planner_kwargs()
    return kwargs, planner.PlanOptions.from_kwargs(kwargs)  # InvalidArgumentError -> 422 validation_error


def _check_answer_bounds(state: AppState, stored: StoredMap, queries: list[tuple[Any, Any]], opts: Any,
                         grid_path: bool) -> None:
    """A single plan whose grid path must exceed max_waypoints is refused before it takes a worker (it could
    only fail). Batch items are checked the same way by the worker, each against what is left of
    max_batch_points, before it plans them: one item's error must not cost the others their results."""
    if not grid_path or len(queries) != 1:
        return
    s = state.settings
    (start, goal), = queries
    need = fewest_grid_cells(stored.width, stored.height, stored.resolution, start, goal, opts.frame,
                             opts.goal_tolerance)
    if need > s.max_waypoints:
        raise ApiError(422, "validation_error", f"the grid path between these points has at least {need} "
                       f"cells, more than max_waypoints={s.max_waypoints}; leave include_grid_path off",
                       field="grid_path", value=need, limit=s.max_waypoints)


def cache_key(state: AppState, principal: str, map_id: str) -> str:
    """The worker-side name of a map: per principal with API keys, so a tenant never sees another's
    cache state (a hit, a zero field time) for a map both happen to hold."""
    return f"{principal}/{map_id}" if state.keys.enabled else map_id


async def _disconnected(request: Request) -> None:
    """Returns when the client has gone away (ASGI ``http.disconnect``; the body is already read)."""
    while (await request.receive())["type"] != "http.disconnect":
        pass


async def _run(state: AppState, request: Request, principal: str, stored: StoredMap,
               queries: list[tuple[Any, Any]], options: PlanOptions, *, grid_path: bool = False,
               op: Op = "plan", scale: int | None = None) -> list[tuple[Ok, bytes] | ApiError]:
    """Plan on a worker; each item is (its numbers, its final bytes: JSON or PNG) or an ApiError."""
    s, pool = state.settings, state.pool
    kwargs, opts = _check_options(options)
    if op == "render":
        from planner.render import render_scale

        render_scale(stored.width, stored.height, scale, s.max_render_pixels)  # 422 naming scale, before work
    else:
        _check_answer_bounds(state, stored, queries, opts, grid_path)
    task = Task(seq=0, op=op, cache_key=cache_key(state, principal, stored.map_id), queries=queries,
                options=kwargs, grid_path=grid_path, scale=scale,
                limits=Limits(max_waypoints=s.max_waypoints, max_points=s.max_batch_points,
                              max_render_pixels=s.max_render_pixels))
    loop = asyncio.get_running_loop()
    retry = {"Retry-After": str(s.retry_after_s)}
    t0 = time.perf_counter()
    run = asyncio.ensure_future(pool.run(task, stored, loop.time() + s.request_timeout_s,
                                         answer_grace_s=s.kill_grace_s if len(queries) > 1 else 0.0,
                                         on_abandon=lambda stage: state.metrics.abandoned.labels(stage).inc()))
    gone = asyncio.ensure_future(_disconnected(request))
    gone.add_done_callback(lambda g: None if g.cancelled() else run.cancel())
    try:
        answer: Answer = await run
    except asyncio.CancelledError:
        if not gone.done() or gone.cancelled():
            raise  # we are cancelled ourselves (shutdown), not our client gone
        state.metrics.plans.labels("cancelled").inc()
        raise ApiError(499, "client_closed_request", "the client closed the connection before the answer; "
                       "the plan was dropped or stopped") from None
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
    finally:
        gone.cancel()
    request.state.pool_ms = (time.perf_counter() - t0) * 1000  # wait + IPC + planning, for Server-Timing
    out: list[tuple[Ok, bytes] | ApiError] = []
    for item, body in answer.pairs():
        if isinstance(item, Ok) and body is not None:
            if op == "plan":
                state.metrics.observe_ok(item.cache_hit, item.timings)
            out.append((item, body))
            continue
        assert isinstance(item, Failed)
        code, message, details = item.code, item.message, item.details
        state.metrics.plans.labels(code).inc()
        if code == "timeout":
            out.append(ApiError(504, "timeout", f"{message} (request_timeout_s={s.request_timeout_s})"))
        elif code == "cancelled":
            out.append(ApiError(499, "client_closed_request", message))
        elif code == "internal":
            log.error("worker error (request_id=%s):\n%s", request_id(request), details.get("traceback"))
            out.append(ApiError(500, "internal", f"internal error in the worker; quote request_id "
                                                 f"{request_id(request)} when reporting it"))
        else:
            out.append(from_planner(code, message, details))
    return out


def _one(items: list[tuple[Ok, bytes] | ApiError]) -> tuple[Ok, bytes]:
    item = items[0]
    if isinstance(item, ApiError):
        raise item
    return item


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
        form = await request.form(max_files=3, max_fields=1, max_part_size=1 << 20)
        upload, raw = form.get("map"), form.get("request")
        masks = await _mask_parts(form, state.settings.max_upload_bytes)
        if upload is None or isinstance(upload, str):
            raise ApiError(422, "validation_error", "multipart part 'map' (the map file) is missing",
                           field="map")
        if raw is None or not isinstance(raw, str):
            raise ApiError(422, "validation_error", "multipart part 'request' (PlanQuery JSON) is missing",
                           field="request")
        req = _parse(PlanQuery, raw, "request")
        stored, _ = await ingest(state, await upload.read(state.settings.max_upload_bytes + 1), owner=principal,
                                 decoder=request.app.state.map_decoder, part="map", **masks)
    else:
        raise ApiError(415, "unsupported_media_type", f"content-type {ctype or '(none)'!r} is not supported: "
                       "send application/json or multipart/form-data", field="content-type", value=ctype)
    meta, body = _one(await _run(state, request, principal, stored, [(req.start, req.goal)], req.options,
                                 grid_path=req.include_grid_path))
    response = Response(body, media_type="application/json")  # the worker's bytes, as they are
    # where the time went: the handler, the pool round trip (queue + IPC + plan), the plan in the worker
    response.headers["Server-Timing"] = (f"app;dur={(time.perf_counter() - started) * 1000:.3f}, "
                                         f"pool;dur={request.state.pool_ms:.3f}, plan;dur={meta.run_time_ms:.3f}")
    return response


@router.post("/batch", response_model=BatchResponse, responses=_ERRORS, summary="Plan many pairs on one map")
async def plan_batch(body: BatchRequest, request: Request, state: State, principal: Principal) -> Response:
    """One worker plans the queries in order under one deadline; each item gets its result or its error.
    All the answers together hold at most max_batch_points points: an item that would go past it gets its
    own 422 (``field: points``), and the others keep their results."""
    limit = state.settings.max_batch
    if len(body.queries) > limit:
        raise ApiError(422, "validation_error", f"queries has {len(body.queries)} items, more than "
                       f"max_batch={limit}", field="queries", value=len(body.queries), limit=limit)
    stored = await get_map(state, body.map_id, principal=principal)
    items = await _run(state, request, principal, stored, [(q.start, q.goal) for q in body.queries],
                       body.options, grid_path=body.include_grid_path)
    return Response(_batch_envelope(stored.map_id, items, request_id(request)), media_type="application/json")


def _batch_envelope(map_id: str, items: list[tuple[Ok, bytes] | ApiError], rid: str | None) -> bytes:
    """The BatchResponse, with each result's bytes spliced in as the worker made them (never parsed)."""
    parts = [b'{"map_id":', orjson.dumps(map_id), b',"items":[']
    failed = 0
    for i, item in enumerate(items):
        if i:
            parts.append(b",")
        if isinstance(item, ApiError):
            failed += 1
            parts.append(orjson.dumps({"index": i, "result": None,
                                       "error": error_body(item.code, item.message, rid, **item.details)["error"]}))
        else:
            parts += (b'{"index":', str(i).encode(), b',"result":', item[1], b',"error":null}')
    parts.append(f'],"succeeded":{len(items) - failed},"failed":{failed}}}'.encode())
    return b"".join(parts)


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
    _, png = _one(await _run(state, request, principal, stored, [(_point(start, "start"), _point(goal, "goal"))],
                             opts, op="render", scale=scale))
    return Response(png, media_type="image/png")
