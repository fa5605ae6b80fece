"""The fusion plan: A* -> key nodes -> APF smoothing, with timings and path metrics."""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .grid import Grid
from .keynodes import key_nodes as reduce_to_key_nodes
from .metrics import max_turn_deg, max_turn_per_px, min_clearance, path_length
from .options import ADMISSIBLE, PlanOptions
from .search import as_cell, astar
from .smoothing import smooth_apf


@dataclass(frozen=True)
class PlanResult:
    """What :func:`plan` returns. Points are ``[x, y]`` (column, row); lengths in pixels.

    ``waypoints`` is the final path (the smoothed one, or the key-node path with ``smoothing="none"``);
    its first and last points are exactly the start and the goal.
    ``timings`` are milliseconds per stage: field (distance field; 0 when already cached on the grid),
    astar, keynodes, smoothing, and total.
    ``max_turn_deg`` is the sharpest heading change at a vertex of ``waypoints``; ``max_turn_per_px`` the
    largest heading change over any pixel of travel (degrees per pixel); ``min_clearance`` the smallest
    distance from a waypoint to the nearest blocked cell centre.
    """

    map_id: str
    start: tuple[int, int]
    goal: tuple[int, int]
    grid_path: np.ndarray
    key_nodes: np.ndarray
    waypoints: np.ndarray
    grid_path_length: float
    key_path_length: float
    path_length: float
    expansions: int
    apf_fallbacks: int
    max_turn_deg: float
    max_turn_per_px: float
    min_clearance: float
    field_cached: bool
    options: PlanOptions
    timings: dict[str, float] = field(default_factory=dict)

    @property
    def run_time_ms(self) -> float:
        return self.timings["total"]


def plan(grid: Grid, start: Sequence[float], goal: Sequence[float], *, options: PlanOptions | None = None,
         **overrides: Any) -> PlanResult:
    """Plan from ``start`` to ``goal`` (cells ``[x, y]``) on ``grid``.

    Options are the fields of :class:`PlanOptions`, given as keywords (``heuristic="octile"``) or as an
    ``options`` object. Raises a :class:`planner.PlannerError` subclass for bad input, no path or budget.
    """
    opts = options if options is not None else PlanOptions()
    if overrides:
        opts = PlanOptions.from_kwargs({**opts.as_dict(), **overrides})
    t0 = time.perf_counter()
    s, g = as_cell(start, "start"), as_cell(goal, "goal")
    needs_field = opts.smoothing == "apf" or opts.robot_radius > 0
    field_cached = grid.has_field
    if needs_field:
        grid._padded_field()
    t1 = time.perf_counter()
    # the time budget covers the whole plan, so the field computed above counts against it
    remaining = None if opts.timeout_s is None else max(0.0, opts.timeout_s - (t1 - t0))
    search = astar(grid, s, g, heuristic=opts.heuristic, search=opts.search, robot_radius=opts.robot_radius,
                   max_expansions=opts.max_expansions, timeout_s=remaining)
    t2 = time.perf_counter()
    keys = reduce_to_key_nodes(grid, search.path, robot_radius=opts.robot_radius,
                               optimal=opts.heuristic in ADMISSIBLE)
    t3 = time.perf_counter()
    grid_length = path_length(search.path)
    if opts.smoothing == "apf":
        # smoothing must not undo what planning won: never longer than the A* path
        smooth = smooth_apf(grid, keys, opts, max_length=grid_length)
        waypoints, fallbacks = smooth.waypoints, smooth.fallbacks
    else:
        waypoints, fallbacks = keys.astype(np.float64), 0
    t4 = time.perf_counter()
    ms = 1000.0
    timings = {"field": (t1 - t0) * ms if needs_field and not field_cached else 0.0,
               "astar": (t2 - t1) * ms, "keynodes": (t3 - t2) * ms, "smoothing": (t4 - t3) * ms,
               "total": (t4 - t0) * ms}
    return PlanResult(
        map_id=grid.map_id, start=s, goal=g, grid_path=search.path, key_nodes=keys, waypoints=waypoints,
        grid_path_length=grid_length, key_path_length=path_length(keys),
        path_length=path_length(waypoints), expansions=search.expansions, apf_fallbacks=fallbacks,
        max_turn_deg=max_turn_deg(waypoints), max_turn_per_px=max_turn_per_px(waypoints),
        min_clearance=min_clearance(grid, waypoints) if needs_field else float("nan"),
        field_cached=field_cached or not needs_field, options=opts, timings=timings)
