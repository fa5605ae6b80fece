"""What the routes share, built by the app's lifespan and reached through ``Depends(get_state)``."""

from __future__ import annotations

import asyncio
from dataclasses import dataclass
from typing import Annotated

from fastapi import Depends, Request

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


def get_state(request: Request) -> AppState:
    return request.app.state.fusion


State = Annotated[AppState, Depends(get_state)]


async def get_map(state: AppState, map_id: str) -> StoredMap:
    """The stored map, or 404 map_not_found (503 store_unavailable if the shared store is down)."""
    store = state.store
    stored = store.peek(map_id)
    if stored is None and store.remote:
        stored = await asyncio.to_thread(store.get, map_id)
    if stored is None:
        raise ApiError(404, "map_not_found", f"map_id {map_id!r} is not known (upload it with POST /v1/maps; "
                       f"maps may also be evicted from the store)", field="map_id", value=map_id)
    return stored
