"""Compiled loops of the landmark (ALT) preprocessing: one-to-all Dijkstra on the costed padded grid.

Private, like :mod:`planner._kernels`: contiguous arrays and scalars in, arrays out; :mod:`planner.landmarks`
validates and wraps. Edges are the search's (:func:`planner._kernels.astar_run`): 8-connected, no corner
cutting, a step into cell c costs ``step * (1 + scale * costs[c])``.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

SQRT2 = math.sqrt(2.0)
_JIT = dict(cache=True, nogil=True)


@njit(**_JIT)
def _sift_up(keys, heap, pos, i):
    node = heap[i]
    key = keys[node]
    while i > 0:
        up = (i - 1) >> 1
        if keys[heap[up]] <= key:
            break
        heap[i] = heap[up]
        pos[heap[i]] = i
        i = up
    heap[i] = node
    pos[node] = i


@njit(**_JIT)
def _pop(keys, heap, pos, size):
    """Remove the root of the indexed heap; returns (node, new size)."""
    top = heap[0]
    pos[top] = -2  # settled
    size -= 1
    if size == 0:
        return top, 0
    node = heap[size]
    key = keys[node]
    i = 0
    while True:
        child = 2 * i + 1
        if child >= size:
            break
        if child + 1 < size and keys[heap[child + 1]] < keys[heap[child]]:
            child += 1
        if keys[heap[child]] >= key:
            break
        heap[i] = heap[child]
        pos[heap[i]] = i
        i = child
    heap[i] = node
    pos[node] = i
    return top, size


@njit(**_JIT)
def dijkstra_all(passable, costs, scale, source, reverse, dist, heap, pos):
    """Least edge-cost sums from ``source`` to every cell (``reverse=False``) or from every cell to
    ``source`` (``reverse=True``: the step u -> v still pays for v, the cell entered), into ``dist``
    (float64, inf where unreachable). ``heap``/``pos`` are int32 scratch of the grid's size (an indexed
    binary heap with decrease-key, so its size never exceeds the cells). Returns the cells settled."""
    width = passable.shape[1]
    flat = passable.ravel()
    cflat = costs.ravel()
    dist[:] = np.inf
    pos[:] = -1  # -1 unseen, -2 settled, else the index in the heap
    dist[source] = 0.0
    heap[0] = source
    pos[source] = 0
    size = 1
    offsets = (-1, 1, -width, width, -width - 1, -width + 1, width - 1, width + 1)
    settled = 0
    while size > 0:
        node, size = _pop(dist, heap, pos, size)
        settled += 1
        d = dist[node]
        enter_node = 1.0 + scale * cflat[node]  # reverse: every step out of a neighbour enters this node
        for k in range(8):
            nb = node + offsets[k]
            if flat[nb] == 0 or pos[nb] == -2:
                continue
            step = 1.0
            if k >= 4:
                dx_off = 1 if (k == 5 or k == 7) else -1
                dy_off = width if k >= 6 else -width
                # no corner cutting: the same two side cells whichever way the diagonal is walked
                if flat[node + dx_off] == 0 or flat[node + dy_off] == 0:
                    continue
                step = SQRT2
            nd = d + step * (enter_node if reverse else 1.0 + scale * cflat[nb])
            if nd < dist[nb]:
                dist[nb] = nd
                if pos[nb] == -1:
                    heap[size] = nb
                    pos[nb] = size
                    size += 1
                _sift_up(dist, heap, pos, pos[nb])
    return settled


@njit(**_JIT)
def farthest_cell(dist, nearest):
    """The cell maximising min(nearest, dist) among the finite ones (farthest-point landmark selection), and
    ``nearest`` updated in place to that minimum; -1 when nothing is finite."""
    best = -1
    best_d = -1.0
    for i in range(dist.shape[0]):
        d = dist[i]
        if d == np.inf:
            continue
        if d < nearest[i]:
            nearest[i] = d
        if nearest[i] > best_d:
            best_d = nearest[i]
            best = i
    return best
