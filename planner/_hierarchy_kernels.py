"""Compiled loops of the costed contraction hierarchy (:mod:`planner.hierarchy`). Private, like
:mod:`planner._kernels`: padded flat grids, trusted inputs.

Geisberger, Sanders, Schultes & Delling, "Contraction Hierarchies: Faster and Simpler Hierarchical Routing in
Road Networks" (WEA 2008), on the costed 8-connected grid without corner cutting. A step pays the cell it
enters, so the graph is directed: every node keeps its out-edges and its in-edges. Contracting a node v
removes it and, for each in-neighbour u and out-neighbour w with no *witness* (a path u -> w avoiding v
found by a bounded Dijkstra at most as costly), adds the shortcut u -> w of cost w(u, v) + w(v, w) with
middle v. A shortcut only ever stands for a path that exists, and a node is removed only once every shortest
path through it is kept by a shortcut (or a witness), so the distances between the nodes left never change.
Each contracted node's remaining edges lead to nodes contracted later ("up"): a shortest path then climbs
from the start and descends to the goal, so an upward Dijkstra from the start (out-edges) and one from the
goal (in-edges, backwards) meet on it.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from ._kernels import SQRT2
from ._subgoal_kernels import _heap_pop2, _heap_push2

_JIT = dict(cache=True, nogil=True)
#: Nodes a witness search settles at most: fewer is a faster build with more shortcuts (still exact).
_WITNESS_SETTLE = 500
#: Two costs closer than this are equal (float sums in different orders).
_EPS = 1e-9


@njit(**_JIT)
def costed_graph(passable, costs, scale):
    """Nodes (the passable padded cells, row-major) and the out-edges of the costed 8-connected grid in CSR:
    (node of each padded cell or -1, cell of each node, offsets, targets, costs). An edge into cell c costs
    ``step * (1 + scale * costs[c])``, the same float64 expression as :func:`planner._kernels.astar_run`."""
    h, w = passable.shape
    flat = passable.ravel()
    cflat = costs.ravel()
    node_of = np.full(flat.shape[0], -1, dtype=np.int32)
    n = 0
    for c in range(flat.shape[0]):
        if flat[c] != 0:
            node_of[c] = n
            n += 1
    cells = np.empty(n, dtype=np.int32)
    offsets = np.zeros(n + 1, dtype=np.int64)
    steps = (-1, 1, -w, w, -w - 1, -w + 1, w - 1, w + 1)
    to = np.empty(8 * n, dtype=np.int32)
    cost = np.empty(8 * n, dtype=np.float64)
    e = 0
    for c in range(flat.shape[0]):
        v = node_of[c]
        if v < 0:
            continue
        cells[v] = c
        for k in range(8):
            nb = c + steps[k]
            if flat[nb] == 0:
                continue
            step_cost = 1.0
            if k >= 4:
                dx_off = 1 if (k == 5 or k == 7) else -1
                dy_off = w if k >= 6 else -w
                if flat[c + dx_off] == 0 or flat[c + dy_off] == 0:
                    continue
                step_cost = SQRT2
            to[e] = node_of[nb]
            cost[e] = step_cost * (1.0 + scale * cflat[nb])
            e += 1
        offsets[v + 1] = e
    return node_of, cells, offsets, to[:e].copy(), cost[:e].copy()


# The adjacency while contracting, one per direction: node v's edges are the slots off[v] .. off[v] + deg[v]
# of the pooled arrays (far end, cost, middle), with room for cap[v]; a full node moves to the pool's end with
# twice the room, and a full pool is compacted into a larger one. Nodes differ widely in degree late in the
# build (a few dozen at the separators, 8 or so elsewhere), so this holds about 40 % of a table as wide as the
# widest node (AR0500SR: within 24 MiB, against 60 MB).


@njit(**_JIT)
def _find(nbr, off, deg, v, x):
    for e in range(off[v], off[v] + deg[v]):
        if nbr[e] == x:
            return e
    return -1


@njit(**_JIT)
def _remove(nbr, wt, mid, off, deg, v, x):
    e = _find(nbr, off, deg, v, x)
    if e >= 0:
        last = off[v] + deg[v] - 1
        nbr[e] = nbr[last]
        wt[e] = wt[last]
        mid[e] = mid[last]
        deg[v] -= 1


@njit(**_JIT)
def _append(nbr, wt, mid, off, deg, cap, end, v, x, w, m, max_slots):
    """Add the edge (x, w, m) to node v; returns the pool's arrays (new ones when it grew) and False when it
    would pass ``max_slots``."""
    if deg[v] == cap[v]:
        if end[0] + 2 * cap[v] > nbr.shape[0]:  # compact the live slots into a pool with room to spare
            live = 0
            for u in range(off.shape[0]):
                live += cap[u]
            size = 2 * live + 2 * cap[v]
            if size > max_slots:
                return nbr, wt, mid, False
            nbr2 = np.empty(size, dtype=np.int32)
            wt2 = np.empty(size, dtype=np.float64)
            mid2 = np.empty(size, dtype=np.int32)
            at = 0
            for u in range(off.shape[0]):
                for k in range(deg[u]):
                    nbr2[at + k] = nbr[off[u] + k]
                    wt2[at + k] = wt[off[u] + k]
                    mid2[at + k] = mid[off[u] + k]
                off[u] = at
                at += cap[u]
            nbr, wt, mid = nbr2, wt2, mid2
            end[0] = at
        o = off[v]
        e0 = end[0]
        for k in range(deg[v]):
            nbr[e0 + k] = nbr[o + k]
            wt[e0 + k] = wt[o + k]
            mid[e0 + k] = mid[o + k]
        off[v] = e0
        cap[v] *= 2
        end[0] += cap[v]
    e = off[v] + deg[v]
    nbr[e] = x
    wt[e] = w
    mid[e] = m
    deg[v] += 1
    return nbr, wt, mid, True


@njit(**_JIT)
def _witness(onbr, owt, ooff, odeg, src, skip, limit, targets, dist, stamp, mark, gen, hk, hv):
    """Bounded Dijkstra over the remaining out-edges from src, avoiding ``skip``, until it settles the
    ``targets`` nodes marked ``mark == gen`` or passes ``limit``: fills dist where stamp == gen; returns the
    nodes settled (the build's work)."""
    stamp[src] = gen
    dist[src] = 0.0
    size = _heap_push2(hk, hv, 0, 0.0, src)
    settled = 0
    while size > 0 and settled < _WITNESS_SETTLE:
        d, u, size = _heap_pop2(hk, hv, size)
        if d > limit:
            break
        if d > dist[u]:
            continue
        settled += 1
        if mark[u] == gen:
            targets -= 1
            if targets == 0:
                break
        for e in range(ooff[u], ooff[u] + odeg[u]):
            x = onbr[e]
            if x == skip:
                continue
            nd = d + owt[e]
            if nd > limit:
                continue
            if stamp[x] != gen or nd < dist[x]:
                stamp[x] = gen
                dist[x] = nd
                if size >= hk.shape[0]:
                    return settled  # the heap is full: fewer witnesses, more shortcuts (still exact)
                size = _heap_push2(hk, hv, size, nd, x)
    return settled


@njit(**_JIT)
def _shortcuts(onbr, owt, ooff, odeg, inbr, iwt, ioff, ideg, v, dist, stamp, mark, gen, hk, hv, out_u, out_w,
               out_d):
    """The shortcuts contracting v needs (in-neighbour u -> out-neighbour w with no witness); returns
    (count, gen, work). Counts past the buffers are returned but not written."""
    m = 0
    work = 0
    for i in range(ioff[v], ioff[v] + ideg[v]):
        u = inbr[i]
        wu = iwt[i]
        gen += 1
        limit = 0.0
        targets = 0
        for j in range(ooff[v], ooff[v] + odeg[v]):
            w = onbr[j]
            if w != u:
                limit = max(limit, wu + owt[j])
                mark[w] = gen
                targets += 1
        if targets == 0:
            continue
        work += _witness(onbr, owt, ooff, odeg, u, v, limit + _EPS, targets, dist, stamp, mark, gen, hk, hv) + \
            odeg[v]
        for j in range(ooff[v], ooff[v] + odeg[v]):
            w = onbr[j]
            if w == u:
                continue
            d = wu + owt[j]
            if stamp[w] == gen and dist[w] <= d + _EPS:
                continue
            if m < out_u.shape[0]:
                out_u[m] = u
                out_w[m] = w
                out_d[m] = d
            m += 1
    return m, gen, work


@njit(**_JIT)
def contract_directed(offsets, to, cost, max_work, max_slots):
    """Contract the directed graph (CSR out-edges). Returns (forward offsets, targets, costs, middles;
    backward the same; ok). Node v's forward edges are its out-edges v -> x to the nodes contracted after it,
    its backward edges its in-edges x -> v from them (``targets`` holds x); a middle is -1 for a grid step.
    ok is False, with empty arrays, once the work (witness nodes settled, pairs checked) passes ``max_work``
    or the adjacency would need more than ``max_slots`` pooled slots in either direction."""
    n = offsets.shape[0] - 1
    first = 12  # a grid node has at most 8 edges each way
    pool = n * first + n * first // 2
    empty_i = np.empty(0, dtype=np.int32)
    empty_f = np.empty(0, dtype=np.float64)
    empty_o = np.zeros(1, dtype=np.int64)
    if pool > max_slots:
        return empty_o, empty_i, empty_f, empty_i, empty_o, empty_i, empty_f, empty_i, False
    ooff = np.arange(n, dtype=np.int64) * first
    ioff = ooff.copy()
    ocap = np.full(n, first, dtype=np.int32)
    icap = ocap.copy()
    oend = np.full(1, n * first, dtype=np.int64)
    iend = oend.copy()
    onbr = np.empty(pool, dtype=np.int32)
    owt = np.empty(pool, dtype=np.float64)
    omid = np.full(pool, -1, dtype=np.int32)
    inbr = np.empty(pool, dtype=np.int32)
    iwt = np.empty(pool, dtype=np.float64)
    imid = np.full(pool, -1, dtype=np.int32)
    odeg = np.zeros(n, dtype=np.int32)
    ideg = np.zeros(n, dtype=np.int32)
    for v in range(n):
        for e in range(offsets[v], offsets[v + 1]):
            x = to[e]
            onbr[ooff[v] + odeg[v]] = x
            owt[ooff[v] + odeg[v]] = cost[e]
            odeg[v] += 1
            inbr[ioff[x] + ideg[x]] = v
            iwt[ioff[x] + ideg[x]] = cost[e]
            ideg[x] += 1
    dist = np.empty(n, dtype=np.float64)
    stamp = np.zeros(n, dtype=np.int64)
    mark = np.zeros(n, dtype=np.int64)
    gen = 0
    hk = np.empty(64 * _WITNESS_SETTLE + 64, dtype=np.float64)
    hv = np.empty(hk.shape[0], dtype=np.int32)
    su = np.empty(4096, dtype=np.int32)
    sw = np.empty(4096, dtype=np.int32)
    sd = np.empty(4096, dtype=np.float64)
    deleted = np.zeros(n, dtype=np.int32)
    qk = np.empty(n + 1, dtype=np.float64)
    qv = np.empty(n + 1, dtype=np.int32)
    qs = 0
    work = 0
    # The order: a lazy queue on edge difference + contracted neighbours. A popped node's priority is found
    # again and it goes back when it got worse than the next one: about 2/3 of the build's work, but without
    # it (the first priorities only) AR0500SR took 365 s and 6x the edges; a geometric nested-dissection
    # order (no priorities) gave twice the edges and 3x slower queries (measured 2026-12-16 13:35).
    for v in range(n):
        m, gen, w_ = _shortcuts(onbr, owt, ooff, odeg, inbr, iwt, ioff, ideg, v, dist, stamp, mark, gen, hk, hv, su, sw,
                                sd)
        work += w_
        qs = _heap_push2(qk, qv, qs, float(m - odeg[v] - ideg[v]), v)
    # the upward edges, in node order of contraction: (owner, target, cost, middle) per direction
    fcap = max(16, 2 * to.shape[0])
    f_from = np.empty(fcap, dtype=np.int32)
    f_to = np.empty(fcap, dtype=np.int32)
    f_w = np.empty(fcap, dtype=np.float64)
    f_mid = np.empty(fcap, dtype=np.int32)
    b_from = np.empty(fcap, dtype=np.int32)
    b_to = np.empty(fcap, dtype=np.int32)
    b_w = np.empty(fcap, dtype=np.float64)
    b_mid = np.empty(fcap, dtype=np.int32)
    nf = 0
    nb = 0
    while qs > 0:
        if work > max_work:
            return empty_o, empty_i, empty_f, empty_i, empty_o, empty_i, empty_f, empty_i, False
        p, v, qs = _heap_pop2(qk, qv, qs)
        m, gen, w_ = _shortcuts(onbr, owt, ooff, odeg, inbr, iwt, ioff, ideg, v, dist, stamp, mark, gen, hk, hv, su, sw,
                                sd)
        work += w_
        now = float(m - odeg[v] - ideg[v] + deleted[v])
        if qs > 0 and now > qk[0]:
            qs = _heap_push2(qk, qv, qs, now, v)
            continue
        if m > su.shape[0]:  # more shortcuts than the buffers hold: grow them and find them again
            su = np.empty(2 * m, dtype=np.int32)
            sw = np.empty(2 * m, dtype=np.int32)
            sd = np.empty(2 * m, dtype=np.float64)
            m, gen, w_ = _shortcuts(onbr, owt, ooff, odeg, inbr, iwt, ioff, ideg, v, dist, stamp, mark, gen, hk,
                                    hv, su, sw, sd)
            work += w_
        # v's remaining edges all lead to nodes contracted after it: they are its upward edges
        f_from, f_to, f_w, f_mid, nf = _record(v, onbr, owt, omid, ooff, odeg, f_from, f_to, f_w, f_mid, nf)
        b_from, b_to, b_w, b_mid, nb = _record(v, inbr, iwt, imid, ioff, ideg, b_from, b_to, b_w, b_mid, nb)
        for e in range(ooff[v], ooff[v] + odeg[v]):
            x = onbr[e]
            _remove(inbr, iwt, imid, ioff, ideg, x, v)
            deleted[x] += 1
        for e in range(ioff[v], ioff[v] + ideg[v]):
            x = inbr[e]
            _remove(onbr, owt, omid, ooff, odeg, x, v)
            deleted[x] += 1
        odeg[v] = 0
        ideg[v] = 0
        ocap[v] = 0  # its slots are free at the next compaction
        icap[v] = 0
        for k in range(m):
            u = su[k]
            w = sw[k]
            d = sd[k]
            e = _find(onbr, ooff, odeg, u, w)
            if e >= 0:
                if d < owt[e]:
                    owt[e] = d
                    omid[e] = v
                    e2 = _find(inbr, ioff, ideg, w, u)
                    iwt[e2] = d
                    imid[e2] = v
                continue
            onbr, owt, omid, ok = _append(onbr, owt, omid, ooff, odeg, ocap, oend, u, w, d, v, max_slots)
            if ok:
                inbr, iwt, imid, ok = _append(inbr, iwt, imid, ioff, ideg, icap, iend, w, u, d, v, max_slots)
            if not ok:
                return empty_o, empty_i, empty_f, empty_i, empty_o, empty_i, empty_f, empty_i, False
    f_off, f_to, f_w, f_mid = _csr(n, f_from[:nf], f_to[:nf], f_w[:nf], f_mid[:nf])
    b_off, b_to, b_w, b_mid = _csr(n, b_from[:nb], b_to[:nb], b_w[:nb], b_mid[:nb])
    return f_off, f_to, f_w, f_mid, b_off, b_to, b_w, b_mid, True


@njit(**_JIT)
def _grown(a, used, size):
    out = np.empty(size, dtype=a.dtype)
    out[:used] = a[:used]
    return out


@njit(**_JIT)
def _record(v, nbr, wt, mid, off, deg, owner, target, weight, middle, n):
    """Append node v's edges (one direction) to the edge list from ``n`` on, growing it when full; returns the
    list's arrays and its new length."""
    if n + deg[v] > owner.shape[0]:
        size = 2 * owner.shape[0] + deg[v]
        owner, target = _grown(owner, n, size), _grown(target, n, size)
        weight, middle = _grown(weight, n, size), _grown(middle, n, size)
    for e in range(off[v], off[v] + deg[v]):
        owner[n] = v
        target[n] = nbr[e]
        weight[n] = wt[e]
        middle[n] = mid[e]
        n += 1
    return owner, target, weight, middle, n


@njit(**_JIT)
def _csr(n, owner, target, weight, middle):
    off = np.zeros(n + 1, dtype=np.int64)
    for i in range(owner.shape[0]):
        off[owner[i] + 1] += 1
    for v in range(n):
        off[v + 1] += off[v]
    fill = off[:-1].copy()
    t = np.empty(owner.shape[0], dtype=np.int32)
    wt = np.empty(owner.shape[0], dtype=np.float64)
    md = np.empty(owner.shape[0], dtype=np.int32)
    for i in range(owner.shape[0]):
        j = fill[owner[i]]
        fill[owner[i]] += 1
        t[j] = target[i]
        wt[j] = weight[i]
        md[j] = middle[i]
    return off, t, wt, md


@njit(**_JIT)
def _settle(off, to, w, roff, rto, rw, v, d, dist, pred, stamp, other_dist, other_stamp, gen, hk, hv, size, best,
            meet):
    """Settle node v on one side: note a meeting, then relax its upward edges unless it is *stalled* (a node
    this side reached beside it, joined to it by one of v's edges of the other direction, gives v a cheaper
    label: then no shortest up-down route leaves v upwards here). Returns (heap size, best, meet, full)."""
    if other_stamp[v] == gen and d + other_dist[v] < best:
        best = d + other_dist[v]
        meet = v
    for e in range(roff[v], roff[v + 1]):
        x = rto[e]
        if stamp[x] == gen and dist[x] + rw[e] < d:
            return size, best, meet, False
    for e in range(off[v], off[v + 1]):
        x = to[e]
        nd = d + w[e]
        if stamp[x] != gen or nd < dist[x]:
            stamp[x] = gen
            dist[x] = nd
            pred[x] = e
            if size >= hk.shape[0]:
                return size, best, meet, True
            size = _heap_push2(hk, hv, size, nd, x)
    return size, best, meet, False


@njit(**_JIT)
def hierarchy_query(f_off, f_to, f_w, b_off, b_to, b_w, s, t, df, db, pf, pb, sf, sb, gen, hk, hv, hk2, hv2):
    """Upward Dijkstra from node s (forward edges) and from node t (backward edges), alternating; each side
    stops once its smallest key reaches the best meeting cost. Returns (cost, meeting node or -1, nodes
    settled); cost -2 when a heap is full (the caller grows it). ``pf``/``pb`` hold the edge each node was
    reached by (-1 at s and t), ``sf``/``sb`` stamp the nodes reached this query."""
    best = np.inf
    meet = -1
    sf[s] = gen
    df[s] = 0.0
    pf[s] = -1
    sb[t] = gen
    db[t] = 0.0
    pb[t] = -1
    fs = _heap_push2(hk, hv, 0, 0.0, s)
    bs = _heap_push2(hk2, hv2, 0, 0.0, t)
    settled = 0
    forward = True
    # the two sides stay written out: one helper popping and settling for either side gave the same searches
    # but 20-40 % slower queries (AR0500SR, 0.13-0.19 against 0.11-0.12 ms median, alternated, 2026-12-16 15:14)
    while fs > 0 or bs > 0:
        if fs == 0:
            forward = False
        elif bs == 0:
            forward = True
        if forward:
            if hk[0] >= best:
                fs = 0
            else:
                d, v, fs = _heap_pop2(hk, hv, fs)
                if d <= df[v]:
                    settled += 1
                    fs, best, meet, full = _settle(f_off, f_to, f_w, b_off, b_to, b_w, v, d, df, pf, sf, db, sb,
                                                   gen, hk, hv, fs, best, meet)
                    if full:
                        return -2.0, -1, settled
        else:
            if hk2[0] >= best:
                bs = 0
            else:
                d, v, bs = _heap_pop2(hk2, hv2, bs)
                if d <= db[v]:
                    settled += 1
                    bs, best, meet, full = _settle(b_off, b_to, b_w, f_off, f_to, f_w, v, d, db, pb, sb, df, sf,
                                                   gen, hk2, hv2, bs, best, meet)
                    if full:
                        return -2.0, -1, settled
        forward = not forward
    return best, meet, settled


@njit(**_JIT)
def _middle(off, to, mid, owner, x):
    """The middle of owner's stored edge with the other end x (-1: a grid step)."""
    for e in range(off[owner], off[owner + 1]):
        if to[e] == x:
            return mid[e]
    return -1


@njit(**_JIT)
def _unpack(f_off, f_to, f_mid, b_off, b_to, b_mid, a, b, m, out, k):
    """Append to ``out`` the nodes after a of the edge a -> b (middle m), shortcuts unfolded; returns the new
    count. A shortcut's halves a -> m and m -> b are stored at m (contracted before both): a -> m among m's
    backward edges, m -> b among its forward ones."""
    stack = np.empty((64, 3), dtype=np.int32)
    stack[0, 0] = a
    stack[0, 1] = b
    stack[0, 2] = m
    top = 1
    while top > 0:
        top -= 1
        x = stack[top, 0]
        y = stack[top, 1]
        md = stack[top, 2]
        if md == -1:
            out[k] = y
            k += 1
            continue
        if top + 2 > stack.shape[0]:
            grown = np.empty((2 * stack.shape[0], 3), dtype=np.int32)
            grown[:top] = stack[:top]
            stack = grown
        stack[top, 0] = md  # the second half below the first: x -> md unfolds first
        stack[top, 1] = y
        stack[top, 2] = _middle(f_off, f_to, f_mid, md, y)
        stack[top + 1, 0] = x
        stack[top + 1, 1] = md
        stack[top + 1, 2] = _middle(b_off, b_to, b_mid, md, x)
        top += 2
    return k


@njit(**_JIT)
def hierarchy_path(f_off, f_to, f_mid, b_off, b_to, b_mid, f_owner, b_owner, cells, width, s, t, meet, pf, pb):
    """The route s -> meet -> t as unpadded ``[x, y]`` int32 rows, shortcuts unfolded (one per grid step)."""
    chain = np.empty(64, dtype=np.int64)  # the forward edges, from meet back to s
    k = 0
    v = meet
    while v != s:
        if k >= chain.shape[0]:
            grown = np.empty(2 * chain.shape[0], dtype=np.int64)
            grown[:k] = chain[:k]
            chain = grown
        chain[k] = pf[v]
        k += 1
        v = f_owner[pf[v]]
    out = np.empty(cells.shape[0] + 1, dtype=np.int32)  # a shortest route visits a node at most once
    out[0] = s
    m = 1
    for i in range(k - 1, -1, -1):
        e = chain[i]
        m = _unpack(f_off, f_to, f_mid, b_off, b_to, b_mid, f_owner[e], f_to[e], f_mid[e], out, m)
    v = meet
    while v != t:
        e = pb[v]
        b = b_owner[e]  # the backward edge v -> b is stored at b
        m = _unpack(f_off, f_to, f_mid, b_off, b_to, b_mid, v, b, b_mid[e], out, m)
        v = b
    result = np.empty((m, 2), dtype=np.int32)
    for i in range(m):
        c = cells[out[i]]
        result[i, 0] = c % width - 1
        result[i, 1] = c // width - 1
    return result


@njit(**_JIT)
def owners(off):
    """The owner node of every CSR entry."""
    n = off.shape[0] - 1
    own = np.empty(off[n], dtype=np.int32)
    for v in range(n):
        for e in range(off[v], off[v + 1]):
            own[e] = v
    return own
