"""What the routes share, built by the app's lifespan and reached through ``Depends(get_state)``."""

from __future__ import annotations

import asyncio
from dataclasses import dataclass
from typing import Annotated, Any

from fastapi import Depends, Request

from .auth import ANONYMOUS, ApiKeys
from .config import Settings
from .errors import ApiError
from .metrics import Metrics
from .pool import WorkerPool
from .store import MapStore, StoredMap


@dataclass
class AppState:
    settings: Settings
    store: MapStore
    pool: WorkerPool
    metrics: Metrics
    keys: ApiKeys


async def get_state(request: Request) -> AppState:
    # async: FastAPI runs a plain def dependency in a thread pool, a thread hop on every request
    return request.app.state.fusion


async def get_principal(request: Request) -> str:
    """Who is calling: the hash of the caller's API key (set by the middleware), or ANONYMOUS without keys."""
    return getattr(request.state, "principal", None) or ANONYMOUS


State = Annotated[AppState, Depends(get_state)]
Principal = Annotated[str, Depends(get_principal)]


def map_not_found(map_id: str) -> ApiError:
    shown = map_id if len(map_id) <= 80 else map_id[:77] + "..."
    return ApiError(404, "map_not_found", f"map_id {shown!r} is not known (upload it with POST /v1/maps; "
                    f"maps may also be evicted from the store)", field="map_id", value=shown)


async def get_map(state: AppState, map_id: str, *, principal: str) -> StoredMap:
    """The stored map, or 404 map_not_found (503 store_unavailable if the shared store is down). With API
    keys, a map the caller does not own is "not found" too (not 403: ids cannot be probed): ownership is
    asked first, in the same one call for an unknown id and another tenant's, so neither the answer, its
    time nor the replica's cache (the map is fetched and kept only for an owner) tells them apart."""
    store = state.store
    if state.keys.enabled:
        stored = store.peek_owned(map_id, principal)
        if stored is None and store.remote:  # in a thread: it may wait on the network
            stored = await asyncio.to_thread(store.get_owned, map_id, principal)
    else:
        stored = store.peek(map_id)
        if stored is None and store.remote:
            stored = await asyncio.to_thread(store.get, map_id)
    if stored is None:
        raise map_not_found(map_id)
    return stored


#: A larger body of a route that parses its own JSON (validate, patches) is parsed in a decoder process, not on
#: the event loop: 1 MiB of points takes the parser and the wire model about 0.3 s (64 KiB: about 5000 points)
IN_LOOP_BODY_BYTES = 64 * 1024


async def off_loop(request: Request, size: int, limit: int, fn: Any, *args: Any) -> Any:
    """``fn(*args)`` here when its ``size`` bytes are few (at most ``limit``), else in a map decoder process."""
    if size <= limit:
        return fn(*args)
    return await request.app.state.map_decoder.run(fn, *args)


def json_body(model: Any) -> dict[str, Any]:
    """``openapi_extra`` documenting the JSON body ``model`` of a route that reads its body itself (no body
    parameter, so FastAPI puts none of its models in ``components``): the schema with its nested models
    written out in place. pydantic's ``$defs`` referenced as ``#/components/schemas/Patch`` left the patch
    body a dangling reference, and schemathesis sent that route no body at all (the session-13 audit)."""
    schema = model.model_json_schema(ref_template="{model}")
    defs = schema.pop("$defs", {})

    def inline(node: Any) -> Any:
        if isinstance(node, dict):
            if "$ref" in node:
                return inline(defs[node["$ref"]])  # the wire models nest without cycles
            return {k: inline(v) for k, v in node.items()}
        if isinstance(node, list):
            return [inline(v) for v in node]
        return node

    return {"requestBody": {"required": True, "content": {"application/json": {"schema": inline(schema)}}}}


async def require_json(request: Request) -> None:
    """415 unless the body is declared JSON, none included. Without the header the middleware takes the body
    for an upload (FUSION_MAX_UPLOAD_BYTES, no FUSION_MAX_JSON_BYTES): validate and patches parsed 32 MiB of
    it, and batch and through_poses said "body: Input should be a valid dictionary" of a JSON body sent as
    text/plain (found by the session-13 routes-audit audit). As the JSON plan route answers."""
    ctype = request.headers.get("content-type", "")
    if not ctype.startswith("application/json"):
        raise ApiError(415, "unsupported_media_type", f"content-type {ctype or '(none)'!r} is not supported: send "
                       "application/json", field="content-type", value=ctype)


async def parsed_body(request: Request, decode: Any) -> Any:
    """``decode(raw)`` of the JSON body of a route that parses its own (415 for another content type), off the
    event loop past ``IN_LOOP_BODY_BYTES``."""
    await require_json(request)
    raw = await request.body()
    return await off_loop(request, len(raw), IN_LOOP_BODY_BYTES, decode, raw)
