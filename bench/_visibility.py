"""An exact any-angle reference under the planner's own sight rule, for the benchmark (slow, not a planner).

Shortest paths that may not touch a blocked cell's closed square bend only at convex obstacle corners, and
the corners themselves are not usable: the infimum over such paths is approached by bending a hair off each
corner. This is A* over the visibility graph of those wrap points (:func:`planner._taut` places them
``CORNER_OFFSET`` off the corner, in the free cell diagonal to the blocked one) plus the start and goal cell
centres, edges checked on demand with the same margin test the pulled key nodes use. Exact up to
``2 sqrt 2 * CORNER_OFFSET`` px per bend. It tries every wrap point from every expanded node, so it is
O(V^2) sight tests at worst: fine for AR0500SR's 2,428 and Milan's 8,851 wrap points, far too slow for
random512's 106,847.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from planner import _taut


def wrap_points(passable: np.ndarray) -> np.ndarray:
    """Every wrap point of the padded grid ``(V, 2)`` float64, padded frame."""
    h, w = passable.shape
    out = np.empty(((h - 1) * (w - 1), 2), dtype=np.float64)
    n = _taut.wrap_points(passable, _taut.CORNER_OFFSET, out)
    return out[:n].copy()


@njit(cache=True, nogil=True)
def _vg_astar(passable, nodes, start, goal, margin):
    n = nodes.shape[0]
    g = np.full(n, np.inf)
    parent = np.full(n, -1, dtype=np.int64)
    closed = np.zeros(n, dtype=np.bool_)
    g[start] = 0.0
    gx = nodes[goal, 0]
    gy = nodes[goal, 1]
    while True:
        u = -1
        best = np.inf
        for i in range(n):  # a linear scan for the least f: V is small, and V^2 sight tests dominate anyway
            if not closed[i] and g[i] < np.inf:
                f = g[i] + math.hypot(nodes[i, 0] - gx, nodes[i, 1] - gy)
                if f < best:
                    best = f
                    u = i
        if u == -1:
            return np.inf, parent
        if u == goal:
            return g[u], parent
        closed[u] = True
        ux = nodes[u, 0]
        uy = nodes[u, 1]
        for v in range(n):
            if closed[v]:
                continue
            d = g[u] + math.hypot(nodes[v, 0] - ux, nodes[v, 1] - uy)
            if d < g[v] - 1e-12 and _taut.clear_with_margin(passable, ux, uy, nodes[v, 0], nodes[v, 1], margin):
                g[v] = d
                parent[v] = u


def any_angle_optimum(passable: np.ndarray, corners: np.ndarray, start, goal) -> float:
    """The shortest length from cell centre ``start`` to ``goal`` (unpadded [x, y]) under the sight rule."""
    return any_angle_path(passable, corners, start, goal)[0]


def any_angle_path(passable: np.ndarray, corners: np.ndarray, start, goal) -> tuple[float, np.ndarray]:
    """The optimum's length and its vertices (unpadded frame, start to goal; empty where there is no path)."""
    ends = np.array([[start[0] + 1.0, start[1] + 1.0], [goal[0] + 1.0, goal[1] + 1.0]])
    nodes = np.ascontiguousarray(np.concatenate([ends, corners]))
    length, parent = _vg_astar(passable, nodes, 0, 1, _taut.MARGIN)
    if not np.isfinite(length):
        return float(length), np.empty((0, 2))
    chain = [1]
    while chain[-1] != 0:
        chain.append(int(parent[chain[-1]]))
    return float(length), nodes[chain[::-1]] - 1.0
