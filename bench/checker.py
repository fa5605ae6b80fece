"""An independent path checker shared by the tests and the benchmarks.

It shares no code with the planner: a segment collides when it meets the closed square
``[x - 0.5, x + 0.5] x [y - 0.5, y + 0.5]`` of any blocked cell (Liang-Barsky clipping against every blocked
cell near it), or leaves the map. Touching a blocked cell's corner counts as a collision, which is what
"no corner cutting" means for diagonal moves.
"""

from __future__ import annotations

import numpy as np

_EPS = 1e-9


def segment_collides(free: np.ndarray, a, b) -> bool:
    h, w = free.shape
    ax, ay = float(a[0]), float(a[1])
    bx, by = float(b[0]), float(b[1])
    for v, hi in ((ax, w), (bx, w), (ay, h), (by, h)):
        if v < -0.5 - _EPS or v > hi - 0.5 + _EPS:
            return True
    x0 = max(int(np.floor(min(ax, bx) - 0.5)), 0)
    x1 = min(int(np.ceil(max(ax, bx) + 0.5)), w - 1)
    y0 = max(int(np.floor(min(ay, by) - 0.5)), 0)
    y1 = min(int(np.ceil(max(ay, by) + 0.5)), h - 1)
    ys, xs = np.nonzero(~free[y0:y1 + 1, x0:x1 + 1])
    if len(xs) == 0:
        return False
    cx, cy = xs + x0, ys + y0
    lo = np.zeros(len(cx))
    hi = np.ones(len(cx))
    for p, d, c in ((ax, bx - ax, cx), (ay, by - ay, cy)):
        if abs(d) < 1e-15:
            inside = (p >= c - 0.5 - _EPS) & (p <= c + 0.5 + _EPS)
            lo = np.where(inside, lo, 2.0)
            continue
        t1 = (c - 0.5 - p) / d
        t2 = (c + 0.5 - p) / d
        lo = np.maximum(lo, np.minimum(t1, t2))
        hi = np.minimum(hi, np.maximum(t1, t2))
    return bool(np.any(lo <= hi + _EPS))


def count_collisions(free: np.ndarray, points) -> int:
    """Number of segments of the polyline ``points`` that collide."""
    p = np.asarray(points, dtype=np.float64)
    if len(p) == 1:
        return int(segment_collides(free, p[0], p[0]))
    return sum(segment_collides(free, p[i], p[i + 1]) for i in range(len(p) - 1))


def corner_cuts(free: np.ndarray, cells) -> int:
    """Diagonal grid moves that squeeze between two cells of which one is blocked (or moves that jump)."""
    c = np.asarray(cells, dtype=np.int64)
    bad = 0
    for (x0, y0), (x1, y1) in zip(c[:-1], c[1:]):
        dx, dy = x1 - x0, y1 - y0
        if max(abs(dx), abs(dy)) != 1:
            bad += 1
        elif dx and dy and not (free[y0, x1] and free[y1, x0]):
            bad += 1
    return bad
