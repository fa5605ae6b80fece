"""Slow, obvious reference implementations the tests compare the compiled kernels against."""

from __future__ import annotations

import heapq
import math
from fractions import Fraction

import numpy as np

SQRT2 = math.sqrt(2.0)


def dijkstra_length(free: np.ndarray, start, goal) -> float | None:
    """Optimal 8-connected length (straight 1, diagonal sqrt 2, no corner cutting), or None."""
    h, w = free.shape
    dist = {tuple(start): 0.0}
    heap = [(0.0, tuple(start))]
    while heap:
        d, (x, y) = heapq.heappop(heap)
        if (x, y) == tuple(goal):
            return d
        if d > dist[(x, y)]:
            continue
        for dx in (-1, 0, 1):
            for dy in (-1, 0, 1):
                nx, ny = x + dx, y + dy
                if (dx, dy) == (0, 0) or not (0 <= nx < w and 0 <= ny < h) or not free[ny, nx]:
                    continue
                if dx and dy and not (free[y, nx] and free[ny, x]):
                    continue
                nd = d + (SQRT2 if dx and dy else 1.0)
                if nd < dist.get((nx, ny), math.inf) - 1e-12:
                    dist[(nx, ny)] = nd
                    heapq.heappush(heap, (nd, (nx, ny)))
    return None


def line_of_sight(free: np.ndarray, a, b) -> bool:
    """Exact, in rationals: the segment a-b (cell centres) meets no blocked cell's closed square."""
    h, w = free.shape
    ax, ay, bx, by = (Fraction(int(v)) for v in (*a, *b))
    half = Fraction(1, 2)
    for y in range(h):
        for x in range(w):
            if free[y, x]:
                continue
            lo, hi = Fraction(0), Fraction(1)
            for p, d, c in ((ax, bx - ax, x), (ay, by - ay, y)):
                if d == 0:
                    if not (c - half <= p <= c + half):
                        lo = Fraction(2)
                    continue
                t1, t2 = (c - half - p) / d, (c + half - p) / d
                lo, hi = max(lo, min(t1, t2)), min(hi, max(t1, t2))
            if lo <= hi:
                return False
    return True
