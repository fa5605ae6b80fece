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
def _sift_up(hk, heap, pos, i, key, node):
    """Place ``node`` with ``key`` at heap slot ``i`` or above (its key only ever decreases)."""
    while i > 0:
        up = (i - 1) >> 1
        if hk[up] <= key:
            break
        hk[i] = hk[up]
        heap[i] = heap[up]
        pos[heap[i]] = i
        i = up
    hk[i] = key
    heap[i] = node
    pos[node] = i


@njit(**_JIT)
def _pop(hk, heap, pos, size):
    """Remove the root of the indexed heap (keys ``hk`` kept beside the nodes, in heap order, so a sift reads
    them in sequence); returns (node, new size)."""
    top = heap[0]
    pos[top] = -2  # settled
    size -= 1
    if size == 0:
        return top, 0
    node = heap[size]
    key = hk[size]
    i = 0
    while True:
        child = 2 * i + 1
        if child >= size:
            break
        if child + 1 < size and hk[child + 1] < hk[child]:
            child += 1
        if hk[child] >= key:
            break
        hk[i] = hk[child]
        heap[i] = heap[child]
        pos[heap[i]] = i
        i = child
    hk[i] = key
    heap[i] = node
    pos[node] = i
    return top, size


@njit(**_JIT)
def dijkstra_all(passable, costs, scale, source, reverse, dist, hk, heap, pos):
    """Least edge-cost sums from ``source`` to every cell (``reverse=False``) or from every cell to
    ``source`` (``reverse=True``: the step u -> v still pays for v, the cell entered), into ``dist``
    (float64, inf where unreachable). ``hk`` (float64), ``heap`` and ``pos`` (int32) are scratch of the
    grid's size (an indexed binary heap with decrease-key, so its size never exceeds the cells). Returns the
    cells settled."""
    width = passable.shape[1]
    flat = passable.ravel()
    cflat = costs.ravel()
    dist[:] = np.inf
    pos[:] = -1  # -1 unseen, -2 settled, else the index in the heap
    dist[source] = 0.0
    hk[0] = 0.0
    heap[0] = source
    pos[source] = 0
    size = 1
    offsets = (-1, 1, -width, width, -width - 1, -width + 1, width - 1, width + 1)
    settled = 0
    while size > 0:
        node, size = _pop(hk, heap, pos, size)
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
                at = pos[nb]
                if at == -1:
                    at = size
                    size += 1
                _sift_up(hk, heap, pos, at, nd, nb)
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


@njit(**_JIT)
def quantize_distances(dist, quantum, missing, table, column):
    """``table[:, column]`` = floor(dist * quantum) (uint16), ``missing`` where dist is inf or that would not
    fit below ``missing`` (the uniform landmark table, :mod:`planner.landmarks`)."""
    limit = float(missing)
    for i in range(dist.shape[0]):
        q = math.floor(dist[i] * quantum) if dist[i] != np.inf else limit
        table[i, column] = missing if q >= limit else np.uint16(q)
