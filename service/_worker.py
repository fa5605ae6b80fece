"""The worker process: decoded grids in an LRU by map_id, plans one task at a time from its pipe.

Imported by the child before anything else, so nothing here imports cv2 (through ``planner``) at module
level: OpenCV's pixel limit must be in the environment first.
"""

from __future__ import annotations

import os
import time
import traceback
from collections import OrderedDict
from multiprocessing.connection import Connection
from typing import Any


def _warm_up() -> None:
    """Load (or compile) every numba kernel a request can reach, so the first request is not slow."""
    import numpy as np

    import planner
    from planner.render import encode_png, render

    free = np.ones((24, 24), dtype=bool)
    free[4:20, 12] = False
    grid = planner.Grid.from_free(free)
    for kw in ({}, {"search": "astar"}, {"robot_radius": 1.0}, {"smoothing": "none", "heuristic": "octile"}):
        result = planner.plan(grid, (2, 12), (22, 12), **kw)
    encode_png(render(grid, result))


def _result_dict(result: Any, include_grid_path: bool, hit: bool) -> dict[str, Any]:
    clearance = result.min_clearance
    return {
        "map_id": result.map_id, "start": list(result.start), "goal": list(result.goal),
        "waypoints": result.waypoints.round(3).tolist(), "key_nodes": result.key_nodes.tolist(),
        "grid_path": result.grid_path.tolist() if include_grid_path else None,
        "path_length": result.path_length, "grid_path_length": result.grid_path_length,
        "key_path_length": result.key_path_length, "run_time_ms": result.run_time_ms,
        "timings": result.timings, "expansions": int(result.expansions),
        "apf_fallbacks": int(result.apf_fallbacks), "max_turn_deg": result.max_turn_deg,
        "min_clearance": None if clearance != clearance else clearance,  # NaN is not JSON
        "max_turn_per_px": result.max_turn_per_px,
        "requested_goal": list(result.requested_goal or result.goal), "goal_adjusted": result.goal_adjusted,
        "world": None if result.waypoints_world is None else {
            "start": result.waypoints_world[0].tolist(), "goal": result.waypoints_world[-1].tolist(),
            "waypoints": result.waypoints_world.round(4).tolist(), "key_nodes": result.key_nodes_world.tolist(),
            "path_length": result.path_length_m, "grid_path_length": result.grid_path_length_m,
            "key_path_length": result.key_path_length_m},
        "cache": "hit" if hit else "miss",
    }


class _Worker:
    def __init__(self, cache_bytes: int) -> None:
        import planner

        self.planner = planner
        self.cache_bytes = cache_bytes
        self.grids: OrderedDict[str, Any] = OrderedDict()

    def grid(self, task: dict[str, Any]) -> tuple[Any, bool]:
        import numpy as np

        map_id = task["map_id"]
        grid = self.grids.get(map_id)
        if grid is not None:
            self.grids.move_to_end(map_id)
            return grid, True
        if task["map"] is None:  # the main process thought we had it; it resends on "need_map"
            return None, False
        packed, width, height, resolution, origin = task["map"]
        bits = np.unpackbits(np.frombuffer(packed, dtype=np.uint8), count=width * height)
        grid = self.planner.Grid.from_free(bits.reshape(height, width).astype(bool), resolution=resolution,
                                           origin=origin)
        self.grids[map_id] = grid
        return grid, False

    def evict(self) -> list[str]:
        evicted = []
        total = sum(g.nbytes for g in self.grids.values())
        while total > self.cache_bytes and len(self.grids) > 1:
            map_id, grid = self.grids.popitem(last=False)
            total -= grid.nbytes
            evicted.append(map_id)
        return evicted

    def plan_one(self, grid: Any, start: Any, goal: Any, task: dict[str, Any], hit: bool) -> Any:
        planner = self.planner
        options = dict(task["options"])
        remaining = task["deadline"] - time.monotonic()
        user_timeout = options.get("timeout_s")
        if remaining <= 0:
            return ("err", "timeout", "the request deadline passed before planning started", {})
        # The deadline becomes the search's own time budget, so the search stops itself.
        ours = user_timeout is None or remaining < user_timeout
        if ours:
            options["timeout_s"] = remaining
        try:
            result = planner.plan(grid, start, goal, **options)
        except planner.BudgetExceededError as exc:
            if ours and exc.details.get("field") == "timeout_s":
                return ("err", "timeout", f"planning stopped at the request deadline "
                        f"({exc.details.get('expansions', 0)} expansions)", {})
            return ("err", exc.code, exc.message, exc.details)
        except planner.PlannerError as exc:
            return ("err", exc.code, exc.message, exc.details)
        limit = task.get("max_waypoints")
        if limit and task["op"] == "plan":
            for name, points in (("waypoints", result.waypoints),
                                 ("grid_path", result.grid_path if task["grid_path"] else ())):
                if len(points) > limit:
                    # refused rather than thinned out: dropping points of a smoothed path could cut corners
                    return ("err", "invalid_argument", f"the plan has {len(points)} {name}, more than the limit "
                            f"max_waypoints={limit}; raise options.step_size (fewer smoothing steps), use "
                            f"smoothing='none' (the key-node path) or leave include_grid_path off",
                            {"field": name, "value": len(points), "limit": limit})
        if task["op"] == "render":
            from planner.render import encode_png, render

            return ("ok", encode_png(render(grid, result, scale=task.get("scale"))))
        return ("ok", _result_dict(result, task["grid_path"], hit and result.field_cached))

    def handle(self, task: dict[str, Any]) -> dict[str, Any]:
        grid, hit = self.grid(task)
        if grid is None:
            return {"need_map": True}
        results = []
        for start, goal in task["queries"]:
            results.append(self.plan_one(grid, start, goal, task, hit))
            hit = True  # the next query of a batch finds the grid (and its field) cached
        evicted = self.evict()
        return {"results": results, "evicted": evicted,
                "cache_bytes": sum(g.nbytes for g in self.grids.values())}


def main(conn: Connection, cache_bytes: int, max_pixels: int) -> None:
    os.environ["OPENCV_IO_MAX_IMAGE_PIXELS"] = str(max_pixels)
    _warm_up()
    worker = _Worker(cache_bytes)
    conn.send(("ready", os.getpid()))
    while True:
        try:
            task = conn.recv()
        except (EOFError, OSError):
            return  # the main process is gone
        if task is None:
            return
        try:
            reply = worker.handle(task)
        except Exception:  # a bug, not a bad request: report it, keep serving
            reply = {"results": [("err", "internal", "worker error", {"traceback": traceback.format_exc()})],
                     "evicted": [], "cache_bytes": 0}
        conn.send(reply)
