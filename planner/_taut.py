"""Compiled kernels for key nodes off the cell centres: the key-node path pulled taut around the obstacle
corners it wraps (``key_nodes="taut"``).

Private, like :mod:`planner._kernels`: padded coordinates, contiguous arrays, no validation.

Why corners: a shortest any-angle path bends only at convex obstacle corners. Under our sight rule a path
may not touch a blocked cell's closed square, so a corner itself is not usable; a taut key node sits
``CORNER_OFFSET`` off the corner (each axis) in the free cell diagonal to the blocked one (its *wrap
point*), which costs at most ``2 * sqrt(2) * CORNER_OFFSET`` px per bend (0.011 px). The offset is a power
of two, so every such point is exact in floating point.

How: :func:`taut_path` replaces each key node by the shortest way between its neighbours that bends the
same way (:func:`taut_between`: the convex hull of the corners inside the triangle they span), until
nothing changes: the classic rubber band, which ends on the shortest path of the input's homotopy class.
A later pass looks again at the nodes next to a change, and where a node is the wrap point of a corner that
stays on the hull (:func:`stays_wrapped`, from the few corners next to its two segments) the triangle scan
is skipped: it would leave the node where it is.

Segments that end at a pulled point are checked with a margin (:func:`clear_with_margin`): a segment
between two such points may pass a third corner very closely, and a near-touch that an independent checker
with a tolerance (``bench/checker.py``: 1e-9 in the segment's parameter) would call a touch must not be
accepted. The segment and its two copies shifted sideways by ``MARGIN`` must all be clear: a blocked unit
square nearer than ``MARGIN`` to the segment would cross one of the copies.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from ._kernels import key_node_indices, segment_clear

_JIT = dict(cache=True, nogil=True)

#: where a pulled key node sits, each axis, off the corner it wraps (px; a power of two: exact in floats)
CORNER_OFFSET = 1.0 / 256.0
#: the least distance a segment ending at a pulled key node keeps from every blocked square (px)
MARGIN = 1e-5


@njit(**_JIT)
def clear_with_margin(passable, ax, ay, bx, by, margin):
    """Exact sight (:func:`planner._kernels.segment_clear`) for the segment and its copies shifted by
    ``margin`` either side: no blocked square is nearer to it than ``margin`` (away from its ends)."""
    if not segment_clear(passable, ax, ay, bx, by):
        return False
    dx = bx - ax
    dy = by - ay
    n = math.sqrt(dx * dx + dy * dy)
    if n == 0.0:
        return True
    ox = -dy / n * margin
    oy = dx / n * margin
    return (segment_clear(passable, ax + ox, ay + oy, bx + ox, by + oy)
            and segment_clear(passable, ax - ox, ay - oy, bx - ox, by - oy))


@njit(**_JIT)
def _wrap_direction(passable, x, y):
    """For the lattice corner at ``(x + 0.5, y + 0.5)`` (between cells (x, y), (x+1, y), (x, y+1),
    (x+1, y+1)): where exactly one of the four is blocked (a convex corner), the diagonal ``(sx, sy)`` from
    it into the free cell opposite the blocked one; else ``(0, 0)``."""
    ul = passable[y, x] == 0
    ur = passable[y, x + 1] == 0
    ll = passable[y + 1, x] == 0
    lr = passable[y + 1, x + 1] == 0
    if ul + ur + ll + lr != 1:
        return 0.0, 0.0
    return (-1.0 if (ur or lr) else 1.0), (-1.0 if (ll or lr) else 1.0)


@njit(**_JIT)
def wrap_points(passable, offset, out):
    """Every wrap point of the padded grid, written to ``out`` (room for ``(H - 1) * (W - 1)``); returns how
    many (for the benchmark's exact reference, ``bench/_visibility.py``)."""
    h = passable.shape[0]
    w = passable.shape[1]
    m = 0
    for y in range(h - 1):
        for x in range(w - 1):
            sx, sy = _wrap_direction(passable, x, y)
            if sx != 0.0:
                out[m, 0] = x + 0.5 + sx * offset
                out[m, 1] = y + 0.5 + sy * offset
                m += 1
    return m


@njit(**_JIT)
def _cross(ox, oy, ax, ay, bx, by):
    return (ax - ox) * (by - oy) - (ay - oy) * (bx - ox)


#: a triangle whose bounding box holds more corners than this is not searched (the node stays where it is)
MAX_TRIANGLE_CORNERS = 1 << 16


@njit(**_JIT)
def taut_between(passable, ax, ay, vx, vy, bx, by, offset, chain, qx, qy, ox, oy, hull):
    """The shortest path from a to b that bends the way a-v-b does, where a-v and v-b are clear and a-b is
    not: the obstacles between them lie inside the triangle (a, v, b), and the path is the convex hull of a,
    b and the convex corners inside it (those on a-b too, which block it by touching), on v's side, each
    corner then moved to its wrap point. Writes the
    path's interior points to ``chain`` and returns their count; 0 when there is nothing to wrap, -1 when
    the triangle is too large or the buffers too small (``qx``, ``qy``: the hull's points, ``ox``, ``oy``:
    their wrap points, at least ``len(chain) + 2``; ``hull``: three times that: the hull, then the sort order)."""
    h = passable.shape[0]
    w = passable.shape[1]
    turn = _cross(ax, ay, vx, vy, bx, by)
    if turn == 0.0:
        return 0
    sgn = 1.0 if turn > 0 else -1.0
    x0 = max(0, int(math.floor(min(ax, vx, bx) - 0.5)))
    x1 = min(w - 2, int(math.ceil(max(ax, vx, bx) - 0.5)))
    y0 = max(0, int(math.floor(min(ay, vy, by) - 0.5)))
    y1 = min(h - 2, int(math.ceil(max(ay, vy, by) - 0.5)))
    if (x1 - x0 + 1) * (y1 - y0 + 1) > MAX_TRIANGLE_CORNERS:
        return -1
    cap = chain.shape[0]
    qx[0], qy[0], ox[0], oy[0] = ax, ay, math.nan, math.nan  # ox, oy: where each hull point goes (a, b: NaN)
    qx[1], qy[1], ox[1], oy[1] = bx, by, math.nan, math.nan
    n = 2
    # each edge's x on a row's corner line, x = px + (cy - py) * slope: rounding moves a row's range by far less
    # than a cell, which the range's half-cell slack covers, and every corner in it is tested exactly below
    s_av = (vx - ax) / (vy - ay) if vy != ay else 0.0
    s_vb = (bx - vx) / (by - vy) if by != vy else 0.0
    s_ba = (ax - bx) / (ay - by) if ay != by else 0.0
    for y in range(y0, y1 + 1):
        # only the corners of this row between the triangle's edges (thin triangles are the common case)
        cy = y + 0.5
        lo = 1e300
        hi = -1e300
        if (ay - cy) * (vy - cy) <= 0.0 and ay != vy:
            xc = ax + (cy - ay) * s_av
            lo = min(lo, xc)
            hi = max(hi, xc)
        if (vy - cy) * (by - cy) <= 0.0 and vy != by:
            xc = vx + (cy - vy) * s_vb
            lo = min(lo, xc)
            hi = max(hi, xc)
        if (by - cy) * (ay - cy) <= 0.0 and by != ay:
            xc = bx + (cy - by) * s_ba
            lo = min(lo, xc)
            hi = max(hi, xc)
        if lo > hi:
            continue
        xa = max(x0, int(math.floor(lo - 0.5)))
        # _wrap_direction along the row, each column's two cells read once (the left pair is the last right pair)
        ul = passable[y, xa] == 0
        ll = passable[y + 1, xa] == 0
        for x in range(xa, min(x1, int(math.ceil(hi - 0.5))) + 1):
            ur = passable[y, x + 1] == 0
            lr = passable[y + 1, x + 1] == 0
            single = ul + ur + ll + lr == 1
            lower_left = ll
            ul = ur
            ll = lr
            if not single:
                continue
            sx = -1.0 if (ur or lr) else 1.0
            sy = -1.0 if (lower_left or lr) else 1.0
            cx = x + 0.5
            cy = y + 0.5
            # inside the triangle, strictly off a-v and v-b (a corner on them would block them); exact
            # arithmetic: corners are halves, key points multiples of CORNER_OFFSET
            if sgn * _cross(ax, ay, vx, vy, cx, cy) <= 0.0 or sgn * _cross(vx, vy, bx, by, cx, cy) <= 0.0:
                continue
            base = sgn * _cross(bx, by, ax, ay, cx, cy)
            if base < 0.0:
                continue
            wx = cx + sx * offset
            wy = cy + sy * offset
            if base == 0.0:
                # a corner on a-b itself blocks it by touching: wrapped on v's side where its blocked cell is
                # on the other (then its wrap point is on v's side); one on v's side wraps nothing new
                if sgn * _cross(bx, by, ax, ay, wx, wy) <= 0.0:
                    continue
                cx = wx
                cy = wy
            if n >= cap + 2:
                return -1
            qx[n] = cx
            qy[n] = cy
            ox[n] = wx
            oy[n] = wy
            n += 1
    if n == 2:
        return 0
    # Andrew's monotone chain: the hull counter-clockwise, collinear points dropped
    # sort the corner indices by (x, y) into the back half of ``hull`` (insertion sort: a handful of points)
    order = hull[2 * cap + 5:]  # past the hull's 2 (cap + 2) + 1 entries
    for i in range(n):
        j = i
        while j > 0 and (qx[order[j - 1]] > qx[i] or (qx[order[j - 1]] == qx[i] and qy[order[j - 1]] > qy[i])):
            order[j] = order[j - 1]
            j -= 1
        order[j] = i
    m = 0
    for i in range(n):
        p = order[i]
        while m >= 2 and _cross(qx[hull[m - 2]], qy[hull[m - 2]], qx[hull[m - 1]], qy[hull[m - 1]],
                                qx[p], qy[p]) <= 0.0:
            m -= 1
        hull[m] = p
        m += 1
    low = m + 1
    for i in range(n - 2, -1, -1):
        p = order[i]
        while m >= low and _cross(qx[hull[m - 2]], qy[hull[m - 2]], qx[hull[m - 1]], qy[hull[m - 1]],
                                  qx[p], qy[p]) <= 0.0:
            m -= 1
        hull[m] = p
        m += 1
    m -= 1  # the first point closes the cycle
    ia = -1
    for i in range(m):
        if hull[i] == 0:
            ia = i
    if ia == -1:
        return -1
    # a-b is a hull edge (every corner lies strictly on v's side): go round the other way from a to b
    step = -1 if hull[(ia + 1) % m] == 1 else 1
    k = 0
    i = (ia + step) % m
    while hull[i] != 1:
        if k >= m:  # b is not on the hull (rounding): leave this node alone
            return -1
        p = hull[i]
        if p == 0:  # a inside the chain: not the expected shape
            return -1
        chain[k, 0] = ox[p]
        chain[k, 1] = oy[p]
        k += 1
        i = (i + step) % m
    return k


#: how near a segment the corners :func:`stays_wrapped` looks at are (px): past the slivers' width, 2 * sqrt(2) *
#: CORNER_OFFSET (0.011), with room for rounding
_SLIVER_REACH = 1.0 / 32.0


@njit(**_JIT)
def stays_wrapped(passable, ax, ay, vx, vy, bx, by, offset):
    """True when :func:`taut_between` (a, v, b) would leave v where it is, shown without its triangle scan.

    That is so when v is the wrap point of a convex corner c (``v = c + offset * (sx, sy)``) that is one of the
    corners it collects (strictly inside the triangle, off the base) and every other point it collects lies
    in the closed triangle (a, c, b): c is then a vertex of their hull, so v is in the chain it returns, which
    is then no shorter than a-v-b (through v) and is rejected. The triangle (a, v, b) outside (a, c, b) is two
    slivers within |v - c| (0.0055 px) of a-v and v-b, so only the lattice corners next to those two segments
    need a look (:func:`_near_corners_inside`). False means "not shown" (the caller runs taut_between); exact
    arithmetic throughout, as in taut_between (corners are halves, points multiples of ``offset``)."""
    x = int(math.floor(vx))
    y = int(math.floor(vy))
    h = passable.shape[0]
    w = passable.shape[1]
    if x < 0 or y < 0 or x > w - 2 or y > h - 2:
        return False
    sx, sy = _wrap_direction(passable, x, y)
    cx = x + 0.5
    cy = y + 0.5
    if sx == 0.0 or vx != cx + sx * offset or vy != cy + sy * offset:
        return False
    turn = _cross(ax, ay, vx, vy, bx, by)
    if turn == 0.0:
        return False
    sgn = 1.0 if turn > 0 else -1.0
    if sgn * _cross(ax, ay, vx, vy, cx, cy) <= 0.0 or sgn * _cross(vx, vy, bx, by, cx, cy) <= 0.0 or \
            sgn * _cross(bx, by, ax, ay, cx, cy) <= 0.0:
        return False
    return _near_corners_inside(passable, ax, ay, vx, vy, ax, ay, vx, vy, bx, by, cx, cy, sgn, offset) and \
        _near_corners_inside(passable, vx, vy, bx, by, ax, ay, vx, vy, bx, by, cx, cy, sgn, offset)


@njit(**_JIT)
def _near_corners_inside(passable, px, py, qx, qy, ax, ay, vx, vy, bx, by, cx, cy, sgn, offset):
    """Whether every point :func:`taut_between` (a, v, b) collects from the lattice corners within
    _SLIVER_REACH of segment p-q lies in the closed triangle (a, c, b) (c itself excepted). Walks the corner
    lines across the segment's longer axis: on each, only the corner nearest the segment can be that near."""
    h = passable.shape[0]
    w = passable.shape[1]
    dx = qx - px
    dy = qy - py
    if dx == 0.0 and dy == 0.0:
        return False
    along_x = abs(dx) >= abs(dy)
    slope = dy / dx if along_x else dx / dy
    lo = min(px, qx) if along_x else min(py, qy)
    hi = max(px, qx) if along_x else max(py, qy)
    start = px if along_x else py
    base = py if along_x else px
    reach = _SLIVER_REACH * 1.5  # along the shorter axis: a distance times at most sqrt(2)
    for i in range(int(math.floor(lo - _SLIVER_REACH - 0.5)), int(math.ceil(hi + _SLIVER_REACH - 0.5)) + 1):
        major = i + 0.5
        minor = base + (major - start) * slope
        j = int(math.floor(minor))
        if abs(minor - (j + 0.5)) > reach:
            continue
        x, y = (i, j) if along_x else (j, i)
        if x < 0 or y < 0 or x > w - 2 or y > h - 2:
            continue
        sx, sy = _wrap_direction(passable, x, y)
        if sx == 0.0:
            continue
        sx_ = x + 0.5
        sy_ = y + 0.5
        if sx_ == cx and sy_ == cy:
            continue
        # the point taut_between would collect for this corner, if any (its rules, in its order)
        if sgn * _cross(ax, ay, vx, vy, sx_, sy_) <= 0.0 or sgn * _cross(vx, vy, bx, by, sx_, sy_) <= 0.0:
            continue
        b = sgn * _cross(bx, by, ax, ay, sx_, sy_)
        if b < 0.0:
            continue
        if b == 0.0:
            wx = sx_ + sx * offset
            wy = sy_ + sy * offset
            if sgn * _cross(bx, by, ax, ay, wx, wy) <= 0.0:
                continue
            sx_ = wx
            sy_ = wy
        if sgn * _cross(ax, ay, cx, cy, sx_, sy_) < 0.0 or sgn * _cross(cx, cy, bx, by, sx_, sy_) < 0.0:
            return False
    return True


@njit(**_JIT)
def taut_path(passable, points, passes, offset, margin, certify=True):
    """Pull a key-node polyline (padded points, ends fixed, every segment clear) taut: each interior node in
    turn is dropped where its neighbours see each other, or replaced by :func:`taut_between` of its
    neighbours when that is shorter and every new segment is clear with ``margin``. Repeated (a later pass
    looks again only at nodes next to a change), this converges to the shortest path that bends the way the
    input does, a hair off each corner; every change shortens the path, so the result is never longer than
    the input. Returns the new points. ``certify``: skip :func:`taut_between` where :func:`stays_wrapped`
    proves it would change nothing (the same result; False only for the tests that check it)."""
    cap = 1024  # corners a triangle's hull may hold; more, and the node stays as it is
    chain = np.empty((cap, 2), dtype=np.float64)
    qx = np.empty(cap + 2, dtype=np.float64)
    qy = np.empty(cap + 2, dtype=np.float64)
    ox = np.empty(cap + 2, dtype=np.float64)
    oy = np.empty(cap + 2, dtype=np.float64)
    hull = np.empty(3 * cap + 8, dtype=np.int64)
    cur = points.copy()
    fresh = np.ones(cur.shape[0], dtype=np.bool_)  # nodes next to a change: the ones worth another look
    for _ in range(passes):
        n = cur.shape[0]
        out = np.empty((2 * n + cap, 2), dtype=np.float64)
        out_fresh = np.zeros(2 * n + cap, dtype=np.bool_)
        out[0] = cur[0]
        m = 1
        changed = False
        touch = False  # the next node written sits next to a change
        for t in range(1, n - 1):
            vx = cur[t, 0]
            vy = cur[t, 1]
            if not (fresh[t - 1] or fresh[t] or fresh[t + 1] or touch or out_fresh[m - 1]):
                out[m, 0] = vx
                out[m, 1] = vy
                m += 1
                continue
            ax = out[m - 1, 0]
            ay = out[m - 1, 1]
            bx = cur[t + 1, 0]
            by = cur[t + 1, 1]
            if clear_with_margin(passable, ax, ay, bx, by, margin):
                changed = True
                out_fresh[m - 1] = True
                touch = True
                continue
            if certify and stays_wrapped(passable, ax, ay, vx, vy, bx, by, offset):
                k = 0  # taut_between would leave v where it is (see stays_wrapped)
            else:
                k = taut_between(passable, ax, ay, vx, vy, bx, by, offset, chain, qx, qy, ox, oy, hull)
            ok = k > 0 and m + k + (n - t) < out.shape[0]
            if ok:
                length = math.hypot(chain[0, 0] - ax, chain[0, 1] - ay) + \
                    math.hypot(bx - chain[k - 1, 0], by - chain[k - 1, 1])
                for i in range(k - 1):
                    length += math.hypot(chain[i + 1, 0] - chain[i, 0], chain[i + 1, 1] - chain[i, 1])
                ok = length < math.hypot(vx - ax, vy - ay) + math.hypot(bx - vx, by - vy) - 1e-9
            if ok:
                ok = clear_with_margin(passable, ax, ay, chain[0, 0], chain[0, 1], margin) and \
                    clear_with_margin(passable, chain[k - 1, 0], chain[k - 1, 1], bx, by, margin)
                for i in range(k - 1):
                    if ok:
                        ok = clear_with_margin(passable, chain[i, 0], chain[i, 1], chain[i + 1, 0],
                                               chain[i + 1, 1], margin)
            if ok:
                out[m:m + k] = chain[:k]
                out_fresh[m - 1:m + k] = True
                m += k
                changed = True
                touch = True
            else:
                out[m, 0] = vx
                out[m, 1] = vy
                m += 1
                touch = False
        out[m] = cur[n - 1]
        m += 1
        cur = out[:m].copy()
        fresh = out_fresh[:m].copy()
        if not changed:
            break
    return cur


@njit(**_JIT)
def taut_key_nodes(passable, path, optimal, passes, offset, margin):
    """``key_nodes(method="taut")`` in one call: the greedy key cells of a grid path (unpadded int cells,
    :func:`planner._kernels.key_node_indices`) pulled taut (:func:`taut_path`); unpadded float points, the
    ends exactly the path's."""
    keep = key_node_indices(passable, path, optimal)
    greedy = np.empty((keep.shape[0], 2), dtype=np.float64)
    for i in range(keep.shape[0]):
        greedy[i, 0] = path[keep[i], 0] + 1.0
        greedy[i, 1] = path[keep[i], 1] + 1.0
    points = taut_path(passable, greedy, passes, offset, margin)
    m = points.shape[0]
    for i in range(m):
        points[i, 0] -= 1.0
        points[i, 1] -= 1.0
    points[0, 0] = path[0, 0]  # exactly the ends (they never move)
    points[0, 1] = path[0, 1]
    points[m - 1, 0] = path[path.shape[0] - 1, 0]
    points[m - 1, 1] = path[path.shape[0] - 1, 1]
    return points


@njit(**_JIT)
def cell_guides(passable, points, margin):
    """The taut path with each bend moved back to the centre of the free cell its point lies in, where the
    segment from the previous guide and the one on to the next taut point stay clear with ``margin``: a
    path with a little room at every corner, for a smoother that cannot curve round a point touching one.
    Every guide segment is clear (a guide sees the next taut point, which sees the one after). Padded
    points in and out; the ends stay."""
    out = points.copy()
    for i in range(1, points.shape[0] - 1):
        cx = math.floor(points[i, 0] + 0.5)
        cy = math.floor(points[i, 1] + 0.5)
        if clear_with_margin(passable, out[i - 1, 0], out[i - 1, 1], cx, cy, margin) and \
                clear_with_margin(passable, cx, cy, points[i + 1, 0], points[i + 1, 1], margin):
            out[i, 0] = cx
            out[i, 1] = cy
    return out
