"""Path metrics: pure functions of a polyline ``(N, 2)`` of ``[x, y]`` points."""

from __future__ import annotations

import math

import numpy as np

from . import _kernels as k
from .grid import Grid


def _points(points: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 2)


def path_length(points: np.ndarray) -> float:
    """Sum of the segment lengths (pixels)."""
    return float(k.polyline_length(_points(points)))


def max_turn_deg(points: np.ndarray) -> float:
    """The sharpest heading change at any vertex of the path, in degrees (0 for a straight path)."""
    return math.degrees(k.turn_stats(_points(points), 1.0)[0])


def max_turn_per_px(points: np.ndarray, window: float = 1.0) -> float:
    """Worst turning per pixel of travel: the largest total heading change (degrees) over any stretch
    ``[s, s + window)`` of the path's arc length, divided by ``window``. A sharp corner counts fully in one
    stretch; a curve spreads its turning over its length (a path sampled every ``window`` pixels has one
    vertex per stretch)."""
    return math.degrees(k.turn_stats(_points(points), float(window))[1]) / window


def min_clearance(grid: Grid, points: np.ndarray) -> float:
    """Smallest distance from a path point to the nearest blocked cell centre (pixels; the map edge counts
    as blocked), sampling the grid's distance field bilinearly at every point."""
    p = _points(points)
    if len(p) == 0:
        return 0.0
    p = np.clip(p, 0.0, [grid.width - 1, grid.height - 1])
    return float(k.min_field(grid._padded_field(), np.ascontiguousarray(p)))
