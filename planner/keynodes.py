"""Key nodes: the few points (path cells, or obstacle corners with "taut") that straight, obstacle-free
segments can join."""

from __future__ import annotations

import numpy as np

from . import _inputs, _taut
from . import _kernels as k
from .costmap import PreparedMap, as_prepared
from .errors import InvalidArgumentError
from .grid import Grid

#: Refinement passes over the key nodes, and the shortest candidates tried per node and pass.
_REFINE_PASSES = 2
_REFINE_TRIES = 6
#: "taut": at most this many passes of the rubber band (it settles in 2-3 on the Moving AI maps)
_TAUT_PASSES = 8


def key_nodes(map_: Grid | PreparedMap, path: np.ndarray, *, robot_radius: float = 0.0, optimal: bool = False,
              cost_travel_multiplier: float = 0.0, method: str = "greedy") -> np.ndarray:
    """Reduce a grid path to key nodes: from each key node keep the farthest later path cell in sight.

    ``method="greedy"`` is that reduction (the paper's). ``"refined"`` then moves each key node along the grid
    path to where its two segments are shortest in sight, and drops the ones its neighbours see past
    (:func:`planner._kernels.refine_key_indices`): every change shortens the path, so it is never longer
    than the greedy one, with the same sight rule. Both are never longer than the grid path (a segment is
    no longer than any path between its ends). ``"taut"`` frees the key nodes from the cell centres: it
    pulls the greedy path taut like a rubber band, so it bends only at the obstacle corners it wraps (a hair
    off each, see :mod:`planner._taut`), as the shortest any-angle path of its homotopy class does; never
    longer than ``"greedy"``, every new segment in exact sight with a margin of 1e-5 px. On a costed
    map (below) the costed rule applies whatever the method.

    ``optimal=True`` promises that ``path`` is a shortest path (as from an admissible heuristic), which lets
    the reduction skip most line-of-sight checks; the result is the same.

    On a costed prepared map with ``cost_travel_multiplier > 0`` a segment is also kept only if its cost
    (:func:`planner.metrics.path_cost`) is not above the grid sub-path's it replaces, so the key path never
    costs more than the grid path; the scan from a key node then stops at the first cell out of sight.

    Line of sight is exact between cell centres and blocked by touching a blocked cell, corners included
    (see :func:`line_of_sight`). Returns ``(K, 2)`` ``[x, y]``, int32 cells (float64 points for ``"taut"``
    off the costed rule); first and last equal the path's. A ``path`` that is not finite integer cells on the
    map, all usable (an obstacle, or a cell within the robot radius of one), is an InvalidArgumentError
    naming ``path[i]``.
    """
    prepared = as_prepared(map_, robot_radius)
    # the kernels index the map with the cells unchecked: a NaN or an off-map cell read outside it (a segfault)
    path = _inputs.grid_cells(path, "path", prepared.passable)
    return reduce_path(prepared, path, optimal=optimal, cost_travel_multiplier=cost_travel_multiplier,
                       method=method)


def reduce_path(prepared: PreparedMap, path: np.ndarray, *, optimal: bool = False,
                cost_travel_multiplier: float = 0.0, method: str = "greedy") -> np.ndarray:
    """:func:`key_nodes` of a grid path the search returned (C-contiguous int32 usable cells), unchecked."""
    costed = prepared.costed and cost_travel_multiplier > 0
    if len(path) <= 2:
        return path.astype(np.float64) if method == "taut" and not costed else path.copy()
    if costed:
        keep = k.key_node_indices_costed(prepared.passable, prepared.costs, float(cost_travel_multiplier), path,
                                         prepared.field, prepared.sight_radius)
    elif method == "refined":
        keep = k.key_node_indices(prepared.passable, path, optimal)
        keep = k.refine_key_indices(prepared.passable, path, keep, _REFINE_PASSES, _REFINE_TRIES)
    elif method == "greedy":
        keep = k.key_node_indices(prepared.passable, path, optimal)
    elif method == "taut":  # the greedy key cells pulled taut, in one compiled call
        return _taut.taut_key_nodes(prepared.passable, path, optimal, _TAUT_PASSES, _taut.CORNER_OFFSET,
                                    _taut.MARGIN)
    else:
        raise ValueError(f"method must be 'greedy', 'refined' or 'taut', got {method!r}")
    return path[keep]


def line_of_sight(map_: Grid | PreparedMap, a: tuple[float, float], b: tuple[float, float], *,
                  robot_radius: float = 0.0) -> bool:
    """Whether the segment from point ``a`` to point ``b`` crosses only usable cells.

    Cell ``(x, y)`` is the closed square ``[x - 0.5, x + 0.5] x [y - 0.5, y + 0.5]``; a segment that passes
    exactly through a corner also touches the two cells beside it. Points outside the map are blocked.
    """
    prepared = as_prepared(map_, robot_radius)
    passable = prepared.passable
    (a, b) = _inputs.polyline([_pair(a, "a"), _pair(b, "b")], "points")
    if max(abs(a).max(), abs(b).max()) > 2.0**31:  # far off the map (blocked), and past the kernels' ints
        return False
    if all(float(v).is_integer() for v in (*a, *b)):
        ax, ay, bx, by = (int(v) for v in prepared.to_padded([a, b]).ravel())
        h, w = passable.shape
        if not (0 < ax < w - 1 and 0 < bx < w - 1 and 0 < ay < h - 1 and 0 < by < h - 1):
            return False
        return bool(k.los_cells(passable, ax, ay, bx, by))
    (pa, pb) = prepared.to_padded([a, b])
    return bool(k.segment_clear(passable, pa[0], pa[1], pb[0], pb[1]))


def _pair(point: object, name: str) -> object:
    """``point`` if it is a pair (its numbers are checked with the other one's), else InvalidArgumentError."""
    try:
        if len(point) == 2 and not isinstance(point, (str, bytes)):  # type: ignore[arg-type]
            return point
    except TypeError:
        pass
    raise InvalidArgumentError(f"{name} must be a point [x, y], got {point!r}", field=name, value=repr(point))
