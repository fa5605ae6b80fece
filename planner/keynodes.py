"""Key nodes: the few path cells that straight, obstacle-free segments can join."""

from __future__ import annotations

import numpy as np

from . import _kernels as k
from .grid import Grid


def key_nodes(grid: Grid, path: np.ndarray, *, robot_radius: float = 0.0, optimal: bool = False) -> np.ndarray:
    """Reduce a grid path to key nodes: from each key node keep the farthest later path cell in sight.

    ``optimal=True`` promises that ``path`` is a shortest path (as from an admissible heuristic), which lets
    the reduction skip most line-of-sight checks; the result is the same.

    Line of sight is exact between cell centres and blocked by touching a blocked cell, corners included
    (see :func:`line_of_sight`). Returns ``(K, 2)`` int32 ``[x, y]``; first and last equal the path's.
    """
    path = np.ascontiguousarray(path, dtype=np.int32)
    if path.ndim != 2 or path.shape[1] != 2 or len(path) == 0:
        raise ValueError(f"path must be a non-empty (N, 2) array of [x, y], got shape {path.shape}")
    if len(path) <= 2:
        return path.copy()
    return path[k.key_node_indices(grid._padded_passable(robot_radius), path, optimal)]


def line_of_sight(grid: Grid, a: tuple[float, float], b: tuple[float, float], *, robot_radius: float = 0.0) -> bool:
    """Whether the segment from point ``a`` to point ``b`` crosses only usable cells.

    Cell ``(x, y)`` is the closed square ``[x - 0.5, x + 0.5] x [y - 0.5, y + 0.5]``; a segment that passes
    exactly through a corner also touches the two cells beside it. Points outside the map are blocked.
    """
    passable = grid._padded_passable(robot_radius)
    if all(float(v).is_integer() for v in (*a, *b)):
        ax, ay, bx, by = (int(v) + 1 for v in (*a, *b))
        h, w = passable.shape
        if not (0 < ax < w - 1 and 0 < bx < w - 1 and 0 < ay < h - 1 and 0 < by < h - 1):
            return False
        return bool(k.los_cells(passable, ax, ay, bx, by))
    return bool(k.segment_clear(passable, a[0] + 1.0, a[1] + 1.0, b[0] + 1.0, b[1] + 1.0))
