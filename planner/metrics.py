"""Path metrics: pure functions of a polyline ``(N, 2)`` of ``[x, y]`` points."""

from __future__ import annotations

import math

import numpy as np


def path_length(points: np.ndarray) -> float:
    """Sum of the segment lengths (pixels)."""
    p = np.asarray(points, dtype=np.float64)
    if len(p) < 2:
        return 0.0
    return float(np.hypot(*np.diff(p, axis=0).T).sum())


def _turns(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Heading change (degrees, >= 0) at each interior vertex, and the arc length at which it happens."""
    p = np.asarray(points, dtype=np.float64)
    d = np.diff(p, axis=0)
    seg = np.hypot(d[:, 0], d[:, 1])
    keep = seg > 1e-9  # repeated points have no heading
    d, seg = d[keep], seg[keep]
    if len(d) < 2:
        return np.zeros(0), np.zeros(0)
    heading = np.arctan2(d[:, 1], d[:, 0])
    turn = np.abs((np.diff(heading) + math.pi) % (2 * math.pi) - math.pi)
    at = np.cumsum(seg)[:-1]
    return np.degrees(turn), at


def max_turn_deg(points: np.ndarray) -> float:
    """The sharpest heading change at any vertex of the path, in degrees (0 for a straight path)."""
    turn, _ = _turns(points)
    return float(turn.max()) if len(turn) else 0.0


def max_turn_per_px(points: np.ndarray, window: float = 1.0) -> float:
    """Worst turning per pixel of travel: the largest total heading change (degrees) over any stretch of
    ``window`` pixels of the path, divided by ``window``. A sharp corner counts fully in one stretch; a
    curve spreads its turning over its length."""
    turn, at = _turns(points)
    if len(turn) == 0:
        return 0.0
    csum = np.concatenate([[0.0], np.cumsum(turn)])
    # stretches [s, s + window): a path sampled every `window` pixels has one vertex per stretch
    hi = np.searchsorted(at, at + window - 1e-9, side="left")
    lo = np.arange(len(at))
    return float((csum[hi] - csum[lo]).max() / window)


def min_clearance(field: np.ndarray, points: np.ndarray) -> float:
    """Smallest distance from a path point to the nearest blocked cell centre (pixels), sampling the
    distance field bilinearly at every point of the path. ``field`` is ``Grid.distance_field()``."""
    p = np.asarray(points, dtype=np.float64)
    h, w = field.shape
    x = np.clip(p[:, 0], 0, w - 1)
    y = np.clip(p[:, 1], 0, h - 1)
    x0 = np.minimum(np.floor(x).astype(np.intp), w - 2 if w > 1 else 0)
    y0 = np.minimum(np.floor(y).astype(np.intp), h - 2 if h > 1 else 0)
    x1 = np.minimum(x0 + 1, w - 1)
    y1 = np.minimum(y0 + 1, h - 1)
    fx, fy = x - x0, y - y0
    f = field
    d = ((1 - fy) * ((1 - fx) * f[y0, x0] + fx * f[y0, x1]) + fy * ((1 - fx) * f[y1, x0] + fx * f[y1, x1]))
    return float(d.min()) if len(d) else 0.0
