"""The one serializer of a plan answer: a ``planner.PlanResult`` to the final ``PlanResponse`` JSON bytes.

It runs in the worker (orjson, NumPy arrays serialised directly), so the API process never decodes or
encodes an answer: it forwards these bytes (spliced into the envelope for a batch). The shape is
``clients.models.PlanResponse``; tests/service/test_answer.py holds the two together.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import orjson

from .protocol import Ok

_OPTIONS = orjson.OPT_SERIALIZE_NUMPY


def _points(a: np.ndarray, decimals: int | None = None) -> np.ndarray:
    a = a if decimals is None else a.round(decimals)
    return np.ascontiguousarray(a).reshape(-1, 2)


def _headings(headings: np.ndarray | None) -> np.ndarray | None:
    """One yaw per waypoint (radians, 6 decimals: a microradian), or None from a result without them. Still in
    (-pi, pi] as documented: rounded, pi itself (due west) became 3.141593 > pi and a yaw just above -pi
    -3.141593 <= -pi; they are answered as +-3.141592, within a microradian of the library's yaw."""
    if headings is None:
        return None
    return np.clip(np.ascontiguousarray(headings, dtype=np.float64).round(6), -_PI_6, _PI_6)


#: pi rounded down to 6 decimals: the largest heading answered, and minus it the smallest
_PI_6 = math.floor(math.pi * 1e6) / 1e6


def answer_points(result: Any, include_grid_path: bool) -> int:
    """Points the answer holds (every point array, the world copy included): what a batch bound counts."""
    n = len(result.waypoints) + len(result.key_nodes) + (len(result.grid_path) if include_grid_path else 0)
    if result.waypoints_world is not None:
        n += len(result.waypoints_world) + len(result.key_nodes_world)
    return n


def fewest_grid_cells(width: int, height: int, resolution: float | None, start: Any, goal: Any, frame: str,
                      goal_tolerance: float) -> int:
    """A sound lower bound on the cells of the grid path between two points: an 8-connected path takes at
    least the Chebyshev distance + 1 cells (the goal may move by goal_tolerance; in the world frame the
    axes may be rotated, so Euclidean / sqrt 2 is used). 0 when they are not both on the map (the planner
    then says which).

    There is no such bound on the smoothed waypoints: a leg the field cannot smooth falls back to one
    straight segment, and a path that would turn too hard is answered with its key nodes, so even a long
    path at a tiny step_size may come back as a handful of points. Those are counted after planning."""
    dx, dy = abs(goal[0] - start[0]), abs(goal[1] - start[1])
    slack = goal_tolerance
    if frame == "world":
        if not resolution:
            return 0
        cells, slack = math.hypot(dx, dy) / resolution / math.sqrt(2) - 1, slack / resolution
    else:
        cells = max(dx, dy)
    if cells > max(width, height):
        return 0
    return max(0, math.floor(cells - math.ceil(slack))) + 1


def encode_plan(result: Any, include_grid_path: bool, hit: bool) -> tuple[bytes, Ok]:
    """The answer's bytes, and the few numbers the API process needs without parsing them."""
    clearance = float(result.min_clearance)
    world = result.waypoints_world
    body: dict[str, Any] = {
        "map_id": result.map_id, "start": list(result.start), "goal": list(result.goal),
        "waypoints": _points(result.waypoints, 3), "headings": _headings(result.headings),
        "key_nodes": _points(result.key_nodes),
        "grid_path": _points(result.grid_path) if include_grid_path else None,
        "path_length": float(result.path_length), "grid_path_length": float(result.grid_path_length),
        "key_path_length": float(result.key_path_length), "run_time_ms": float(result.run_time_ms),
        "timings": result.timings, "expansions": int(result.expansions),
        "apf_fallbacks": int(result.apf_fallbacks), "max_turn_deg": float(result.max_turn_deg),
        "min_clearance": None if clearance != clearance else clearance,  # NaN is not JSON
        "max_turn_per_px": float(result.max_turn_per_px),
        "path_cost": float(result.path_cost), "mean_cost": float(result.mean_cost),
        "max_cost": float(result.max_cost), "grid_path_cost": float(result.grid_path_cost),
        "search_used": result.search_used,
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


def cost_layer_png(prepared: Any, scale: int = 1) -> bytes:
    """A prepared map's Nav2 cost layer as an RGBA PNG (``scale`` pixels a cell), drawn under a path: free
    cells transparent, 1-252 from yellow to red with rising opacity, inscribed magenta, lethal dark red,
    unknown grey."""
    import cv2

    c = np.asarray(prepared.cost_grid)
    t = c.astype(np.float32) / 252.0
    rgba = np.zeros(c.shape + (4,), dtype=np.uint8)  # OpenCV order: B, G, R, A
    rgba[..., 2] = 255
    rgba[..., 1] = np.clip(220 * (1.0 - t), 0, 255).astype(np.uint8)
    rgba[..., 3] = np.where(c > 0, 70 + (150 * t).clip(0, 150), 0).astype(np.uint8)
    for value, bgra in ((253, (200, 0, 200, 200)), (254, (0, 0, 120, 230)), (255, (128, 128, 128, 160))):
        rgba[c == value] = bgra
    if scale > 1:
        rgba = np.repeat(np.repeat(rgba, scale, axis=0), scale, axis=1)
    ok, buf = cv2.imencode(".png", rgba)
    if not ok:  # pragma: no cover
        raise RuntimeError("PNG encoding failed")
    return buf.tobytes()
