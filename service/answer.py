"""The one serializer of a plan answer: a ``planner.PlanResult`` to the final ``PlanResponse`` JSON bytes.

It runs in the worker (orjson, NumPy arrays serialised directly), so the API process never decodes or
encodes an answer: it forwards these bytes (spliced into the envelope for a batch). The shape is
``clients.models.PlanResponse``; tests/service/test_answer.py holds the two together.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import orjson

from .protocol import Ok

_OPTIONS = orjson.OPT_SERIALIZE_NUMPY


def _points(a: np.ndarray, decimals: int | None = None) -> np.ndarray:
    a = a if decimals is None else a.round(decimals)
    return np.ascontiguousarray(a).reshape(-1, 2)


def answer_points(result: Any, include_grid_path: bool) -> int:
    """Points the answer holds (every point array, the world copy included): what a batch bound counts."""
    n = len(result.waypoints) + len(result.key_nodes) + (len(result.grid_path) if include_grid_path else 0)
    if result.waypoints_world is not None:
        n += len(result.waypoints_world) + len(result.key_nodes_world)
    return n


def encode_plan(result: Any, include_grid_path: bool, hit: bool) -> tuple[bytes, Ok]:
    """The answer's bytes, and the few numbers the API process needs without parsing them."""
    clearance = float(result.min_clearance)
    world = result.waypoints_world
    body: dict[str, Any] = {
        "map_id": result.map_id, "start": list(result.start), "goal": list(result.goal),
        "waypoints": _points(result.waypoints, 3), "key_nodes": _points(result.key_nodes),
        "grid_path": _points(result.grid_path) if include_grid_path else None,
        "path_length": float(result.path_length), "grid_path_length": float(result.grid_path_length),
        "key_path_length": float(result.key_path_length), "run_time_ms": float(result.run_time_ms),
        "timings": result.timings, "expansions": int(result.expansions),
        "apf_fallbacks": int(result.apf_fallbacks), "max_turn_deg": float(result.max_turn_deg),
        "min_clearance": None if clearance != clearance else clearance,  # NaN is not JSON
        "max_turn_per_px": float(result.max_turn_per_px),
        "requested_goal": list(result.requested_goal or result.goal), "goal_adjusted": bool(result.goal_adjusted),
        "world": None if world is None else {
            "start": world[0], "goal": world[-1], "waypoints": _points(world, 4),
            "key_nodes": _points(result.key_nodes_world), "path_length": float(result.path_length_m),
            "grid_path_length": float(result.grid_path_length_m),
            "key_path_length": float(result.key_path_length_m)},
        "cache": "hit" if hit else "miss",
    }
    meta = Ok(run_time_ms=float(result.run_time_ms), timings=dict(result.timings), cache_hit=hit,
              points=answer_points(result, include_grid_path))
    return orjson.dumps(body, option=_OPTIONS), meta
