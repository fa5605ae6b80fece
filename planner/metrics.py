"""Path metrics: pure functions of a polyline ``(N, 2)`` of ``[x, y]`` points."""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from . import _inputs
from . import _kernels as k
from .costmap import MAX_NON_OBSTACLE, PreparedMap, as_prepared
from .errors import InvalidArgumentError
from .grid import Grid
from .options import check_number


def _points(points: np.ndarray) -> np.ndarray:
    """``points`` as float64 ``(N, 2)``; a point that is not finite is named (its NaN would be the answer)."""
    arr = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 2)
    finite = np.isfinite(arr).all(axis=1)
    if not finite.all():
        i = int(np.argmin(finite))
        raise InvalidArgumentError(f"points[{i}] must be finite numbers, got {arr[i].tolist()}",
                                   field=f"points[{i}]", value=repr(arr[i].tolist()))
    return arr


def _is_cells(points: object) -> bool:
    """Whether ``points`` is a C-contiguous int32 ``(N, 2)`` array, as the search returns a grid path."""
    return isinstance(points, np.ndarray) and points.dtype == np.int32 and points.ndim == 2 \
        and points.shape[1] == 2 and points.flags.c_contiguous


def path_length(points: np.ndarray) -> float:
    """Sum of the segment lengths (pixels)."""
    if _is_cells(points):
        # a grid path as the search returns it: the kernel takes it as is (the same sums: its steps are exact
        # in floats), without a float copy
        return float(k.polyline_length(points))
    return float(k.polyline_length(_points(points)))


def max_turn_deg(points: np.ndarray) -> float:
    """The sharpest heading change at any vertex of the path, in degrees (0 for a straight path)."""
    return math.degrees(k.turn_stats(_points(points), 1.0)[0])


def max_turn_per_px(points: np.ndarray, window: float = 1.0) -> float:
    """Worst turning per pixel of travel: the largest total heading change (degrees) over any stretch
    ``[s, s + window)`` of the path's arc length, divided by ``window``. A sharp corner counts fully in one
    stretch; a curve spreads its turning over its length (a path sampled every ``window`` pixels has one
    vertex per stretch)."""
    _check_window(window)
    return math.degrees(k.turn_stats(_points(points), float(window))[1]) / window


def turn_summary(points: np.ndarray, window: float = 1.0) -> tuple[float, float]:
    """(:func:`max_turn_deg`, :func:`max_turn_per_px`) from one pass over the path."""
    _check_window(window)
    sharpest, worst = k.turn_stats(_points(points), float(window))
    return math.degrees(sharpest), math.degrees(worst) / window


def _check_window(window: float) -> None:
    """A window of arc length must be positive and finite (0 was a ZeroDivisionError); the default 1.0, what
    the smoothing passes, skips the check."""
    if window != 1.0:
        check_number("window", window, low=0.0, high=1e12, open_low=True)


def min_clearance(map_: Grid | PreparedMap, points: np.ndarray) -> float:
    """Smallest distance from a path point to the nearest blocked cell centre (pixels; the map edge counts
    as blocked), sampling the grid's distance field bilinearly at every point (see :func:`path_clearance`
    for the exact value along the whole polyline)."""
    prepared = as_prepared(map_)
    p = _inputs.polyline(points, "points", allow_empty=True)  # a NaN is not clipped: the kernel read anywhere
    if len(p) == 0:
        return 0.0
    p = np.clip(p, 0.0, [prepared.width - 1, prepared.height - 1])
    return float(k.min_field(prepared.field, np.ascontiguousarray(prepared.to_padded(p))))


def path_clearance(map_: Grid | PreparedMap, points: np.ndarray) -> float:
    """Exact smallest distance from any point of the polyline (its segments, not only its vertices) to the
    nearest blocked cell centre (pixels; the map edge counts as blocked; keep-out cells of a mask do not).
    Points are clipped to the map."""
    prepared = as_prepared(map_)
    p = _inputs.polyline(points, "points", allow_empty=True)  # a NaN is not clipped: the kernel read anywhere
    if len(p) == 0:
        return 0.0
    p = np.clip(p, 0.0, [prepared.width - 1, prepared.height - 1])
    return float(k.polyline_clearance(prepared.field, np.ascontiguousarray(prepared.to_padded(p))))


def path_cost(map_: Grid | PreparedMap, points: np.ndarray, cost_travel_multiplier: float = 0.0) -> float:
    """The cost of a polyline, the one definition every stage uses:

        cost = integral over the path of (1 + m * c(s) / 252) ds

    with ``c(s)`` the Nav2 cost of the cell the point at arc length ``s`` lies in (cells are the squares
    ``[x - 0.5, x + 0.5] x [y - 0.5, y + 0.5]``; where a segment only touches a cell, at a corner, it pays
    nothing there) and ``m`` the cost_travel_multiplier. With m = 0 it is the length.

    For a grid path, a step of length L between neighbouring centres a -> b costs
    ``L * (1 + m * (c_a + c_b) / 504)`` (half the step in each cell), whereas the search pays
    ``L * (1 + m * c_b / 252)`` (the cell entered, Smac 2D); so this cost equals the search's edge-cost sum
    minus ``m / 504 * sum(L_i * (c_b_i - c_a_i))``: for steps of one length the difference telescopes to
    ``m * L / 504 * (c_goal - c_start)``. Key nodes and smoothing compare paths by this function only.
    """
    cost, _, _ = cost_stats(map_, points, cost_travel_multiplier)
    return cost


def cost_stats(map_: Grid | PreparedMap, points: np.ndarray, cost_travel_multiplier: float = 0.0
               ) -> tuple[float, float, float]:
    """(:func:`path_cost`, mean cell cost along the path weighted by length, largest cost of a cell the path
    runs through). A single point has its cell's cost as mean and max.

    A point off the map lies in the cell at the map's edge nearest it (cost 254, the border); but the points
    must be finite and at most the map's larger side off it, else an InvalidArgumentError naming
    ``points[i]``: the cost walk steps through every cell a segment crosses, so a point 1e12 cells away never
    came back."""
    prepared = as_prepared(map_)
    p = _inputs.polyline(points, "points", allow_empty=True)
    _inputs.on_map(p, "points", prepared.width, prepared.height, margin=max(prepared.width, prepared.height))
    return grid_path_cost_stats(prepared, points if _is_cells(points) else p, cost_travel_multiplier)


def grid_path_cost_stats(prepared: PreparedMap, points: np.ndarray, cost_travel_multiplier: float
                         ) -> tuple[float, float, float]:
    """:func:`cost_stats` of points known to be on the map (a path the search or the smoothing made), unchecked."""
    if _is_cells(points) and len(points) > 1:
        # a grid path (or key cells) as the search returns it: the same sums without the padded float copy
        return _cost_summary(*k.polyline_cost_cells(prepared.padded_costs(), points), cost_travel_multiplier)
    p = np.ascontiguousarray(prepared.to_padded(_points(points)))
    if len(p) == 0:
        return 0.0, 0.0, 0.0
    return _cost_summary(*k.polyline_cost(prepared.padded_costs(), p), cost_travel_multiplier)


def _cost_summary(integral: float, length: float, worst: int, cost_travel_multiplier: float
                  ) -> tuple[float, float, float]:
    cost = length + cost_travel_multiplier * integral / MAX_NON_OBSTACLE
    mean = integral / length if length > 0 else float(max(worst, 0))
    return float(cost), float(mean), float(max(worst, 0))


class AnswerMetrics(NamedTuple):
    """What a plan reports about its answer (see :class:`planner.PlanResult`), from :func:`answer_metrics` (a
    named tuple: built once a plan, and a frozen dataclass's ``__init__`` costs a microsecond more)."""

    path_cost: float
    mean_cost: float
    max_cost: float
    max_turn_deg: float
    max_turn_per_px: float
    key_path_length: float
    path_length: float
    min_clearance: float
    tangent_yaws: np.ndarray  # world yaw of the tangent at each waypoint (planner.poses.path_headings)
    moving: bool  # whether any segment has a length


def answer_metrics(prepared: PreparedMap, waypoints: np.ndarray, keys: np.ndarray, cost_travel_multiplier: float,
                   origin_yaw: float) -> AnswerMetrics:
    """:func:`cost_stats`, :func:`turn_summary`, :func:`path_length` of the key nodes and of the waypoints,
    :func:`path_clearance` and the tangents of :func:`planner.poses.path_headings`, to the bit, in one
    compiled call (one plan paid about 30 us of call overhead for them one by one)."""
    p = _points(waypoints)
    if len(p) == 0:
        raise ValueError("answer_metrics needs at least one waypoint")
    (integral, cost_length, worst, sharpest, worst_turn, key_length, length, clearance, yaws,
     moving) = k.answer_metrics(prepared.padded_costs(), prepared.field, p, _points(keys), prepared.width,
                                prepared.height, 1.0, float(origin_yaw))
    cost, mean, top = _cost_summary(integral, cost_length, worst, cost_travel_multiplier)
    return AnswerMetrics(cost, mean, top, math.degrees(sharpest), math.degrees(worst_turn) / 1.0, float(key_length),
                         float(length), float(clearance), yaws, bool(moving))
