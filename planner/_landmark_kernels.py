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


@njit(**_JIT)
def _unlink(node, bucket, head, nxt, prv):
    b = bucket[node]
    if prv[node] >= 0:
        nxt[prv[node]] = nxt[node]
    else:
        head[b] = nxt[node]
    if nxt[node] >= 0:
        prv[nxt[node]] = prv[node]


@njit(**_JIT)
def _link(node, b, bucket, head, nxt, prv):
    bucket[node] = b
    prv[node] = -1
    nxt[node] = head[b]
    if head[b] >= 0:
        prv[head[b]] = node
    head[b] = node


@njit(**_JIT)
def dijkstra_uniform(passable, source, dist, bucket, nxt, prv):
    """Grid distances from ``source`` to every cell of the uniform grid (the search's edges: 8-connected, no
    corner cutting, straight 1, diagonal sqrt 2) into ``dist`` (float64, inf where unreachable), by Dial's
    buckets one unit wide (Dinitz): every edge is at least 1 long, so when the search reaches the bucket
    [b, b + 1) no cell in it can still improve another in it, and all of them are final; an edge is at most
    sqrt 2 < 2, so three buckets in a ring hold every open cell. No heap: a constant time per cell, a few
    times faster than :func:`dijkstra_all`. ``bucket``, ``nxt``, ``prv`` (int32) are scratch of the grid's
    size (doubly linked bucket lists, so a cell sits in one bucket at a time). Returns the cells settled."""
    width = passable.shape[1]
    flat = passable.ravel()
    dist[:] = np.inf
    bucket[:] = -1  # -1 unseen, -2 settled, else the bucket (0..2) the cell is in
    head = np.full(3, -1, dtype=np.int64)
    dist[source] = 0.0
    _link(source, 0, bucket, head, nxt, prv)
    offsets = (-1, 1, -width, width, -width - 1, -width + 1, width - 1, width + 1)
    settled = 0
    level = 0  # the integer part of the distances of the bucket being settled
    empty = 0  # consecutive empty buckets: three means none is left
    while empty < 3:
        b = level % 3
        if head[b] < 0:
            empty += 1
            level += 1
            continue
        empty = 0
        while head[b] >= 0:
            node = head[b]
            head[b] = nxt[node]
            if head[b] >= 0:
                prv[head[b]] = -1
            bucket[node] = -2
            settled += 1
            d = dist[node]
            for k in range(8):
                nb = node + offsets[k]
                if flat[nb] == 0 or bucket[nb] == -2:
                    continue
                step = 1.0
                if k >= 4:
                    dx_off = 1 if (k == 5 or k == 7) else -1
                    dy_off = width if k >= 6 else -width
                    if flat[node + dx_off] == 0 or flat[node + dy_off] == 0:
                        continue
                    step = SQRT2
                nd = d + step
                if nd < dist[nb]:
                    if bucket[nb] >= 0:
                        _unlink(nb, bucket, head, nxt, prv)
                    dist[nb] = nd
                    _link(nb, int(nd) % 3, bucket, head, nxt, prv)
        level += 1
    return settled


@njit(**_JIT)
def choose_uniform_landmarks(distances, start, goal, count, missing):
    """(the goal's row as int64, the ``count`` landmarks with the largest bound |d(L, goal) - d(L, start)|,
    first index first among equals) of a uniform table; landmarks with a ``missing`` entry at either end
    are never chosen."""
    n = distances.shape[1]
    goal_row = np.empty(n, dtype=np.int64)
    bound = np.empty(n, dtype=np.int64)
    for j in range(n):
        gd = np.int64(distances[goal, j])
        sd = np.int64(distances[start, j])
        goal_row[j] = gd
        bound[j] = abs(gd - sd) if gd != missing and sd != missing else -1
    active = np.empty(min(count, n), dtype=np.int64)
    chosen = 0
    while chosen < active.shape[0]:
        best = -1
        for j in range(n):
            if bound[j] >= 0 and (best < 0 or bound[j] > bound[best]):
                best = j
        if best < 0:
            break
        active[chosen] = best
        bound[best] = -1
        chosen += 1
    return goal_row, active[:chosen]
