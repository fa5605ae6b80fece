"""JPS+: the jump point search scans precomputed once per prepared map (Harabor & Grastien, ICAPS 2014).

For every cell and each of the 8 moves the table holds how far the JPS scan leaving the cell that way goes:
the distance to the first jump point (> 0), or minus the passable cells before the wall (<= 0). A query
then reads each scan in one look-up (:func:`planner._kernels.jps_run` given the table); the successors, the expansions
and the path are exactly online JPS's, so the search stays exact (optimal). int16 entries while the padded
map is under 32767 cells a side (16 bytes per cell, 16.8 MB for 1024x1024), int32 beyond.

Whether it pays depends on the map: where the scans are long (open rooms, city maps) JPS spends its time
scanning and the table makes a query 10-30x faster; where jump points are a cell or two apart (mazes,
random clutter) the heap dominates and the table changes nothing. :func:`worth_keeping` measures that on
the table itself (the mean scan length), so a caller can drop a table that would only cost memory.
"""

from __future__ import annotations

import time

import numpy as np

from . import _kernels as k

#: Keep a table when a straight scan from a passable cell runs at least this many cells on average: below
#: it, the scans JPS+ saves are a few cells each and the open list dominates (measured on the Moving AI
#: maps, docs/benchmarks.md: AR0500SR and Milan run tens of cells, maze512 and random512 about 2).
MIN_MEAN_SCAN = 6.0


def table_dtype(passable_shape: tuple[int, int]) -> np.dtype:
    return np.dtype(np.int16) if max(passable_shape) < np.iinfo(np.int16).max else np.dtype(np.int32)


def table_nbytes(passable_shape: tuple[int, int]) -> int:
    """Bytes of the table for a padded mask of this shape (8 entries per cell)."""
    return 8 * passable_shape[0] * passable_shape[1] * table_dtype(passable_shape).itemsize


def build_jump_table(passable: np.ndarray) -> tuple[np.ndarray, float]:
    """The (8, cells) read-only jump table of a padded passable mask, and the seconds it took."""
    t = time.perf_counter()
    table = np.empty((8, passable.size), dtype=table_dtype(passable.shape))
    k.jps_plus_build(np.ascontiguousarray(passable), table)
    table.setflags(write=False)
    return table, time.perf_counter() - t


def mean_scan(table: np.ndarray, passable: np.ndarray) -> float:
    """Mean length of the 4 straight scans over the passable cells (jump point or wall, whichever is first)."""
    cells = np.flatnonzero(passable.ravel())
    if cells.size == 0:
        return 0.0
    return float(np.abs(table[:4, cells]).astype(np.float64).mean())


def worth_keeping(table: np.ndarray, passable: np.ndarray) -> bool:
    return mean_scan(table, passable) >= MIN_MEAN_SCAN
