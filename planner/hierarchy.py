"""A contraction hierarchy of the costed grid: exact costed queries in a few hundred settled nodes.

Built once per prepared map and cost_travel_multiplier (:meth:`planner.PreparedMap.build_costed_hierarchy`):
the costed 8-connected grid (a step pays the cell it enters, Smac 2D's ``step * (1 + m c / 252)``) is a
directed graph; contracting its nodes one by one, with shortcuts where no witness path is as cheap, leaves
every node's "upward" edges (see :mod:`planner._hierarchy_kernels`). A query runs two upward Dijkstra
searches, from the start and backwards from the goal, with stall-on-demand, and unfolds the shortcuts of
the best meeting into the grid path: the minimum cost exactly, as costed A* gives (the path may be another
one of that cost). Only a plan with the hierarchy's multiplier reads it.

Costs: the build contracts every node, choosing the order by edge difference with lazy updates (AR0500SR
inflated by 5 px: 29 000 nodes, 440 000 upward edges, 9.3 MiB, about 6 s on this 2-core machine); a query
settles about 300 nodes (median) where costed JPS with its landmark table expands about 2 500 jump points.
Contraction hierarchies of 2D grids grow dense at the top (the separators), so the work per node grows with
the map: larger maps are declined before any work (:data:`MAX_NODES`), and a build that would pass its work
budget or its bytes is given up (None); costed JPS then serves the map.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from . import _hierarchy_kernels as hk

#: The build's work budget (witness nodes settled and pairs checked): AR0500SR (29 000 passable cells
#: inflated by 5 px) takes 5.7e7, about 6 s here; past the budget the build is given up.
MAX_WORK = 100_000_000
#: Maps with more passable cells are not tried: the work per node grows with the map (Milan_1_1024's 796 000
#: cells had 140 000 left after 200 s), so such a build would only spend its budget and give up.
MAX_NODES = 100_000
#: Bytes of the adjacency while contracting (both directions' pooled slots, 16 bytes each).
MAX_BUILD_BYTES = 1 << 28


@dataclass(frozen=True, eq=False)
class CostedHierarchy:
    """Upward edges in CSR per node (``f_*``: out-edges to nodes contracted later; ``b_*``: in-edges from
    them, ``b_to`` the far end), their costs, middles (-1: a grid step) and owners; ``node_of`` maps a padded
    cell to its node (-1 when not passable), ``cells`` the other way."""

    node_of: np.ndarray
    cells: np.ndarray
    f_off: np.ndarray
    f_to: np.ndarray
    f_w: np.ndarray
    f_mid: np.ndarray
    f_owner: np.ndarray
    b_off: np.ndarray
    b_to: np.ndarray
    b_w: np.ndarray
    b_mid: np.ndarray
    b_owner: np.ndarray
    width: int  # of the padded grid
    multiplier: float
    build_s: float

    @property
    def nodes(self) -> int:
        return int(self.cells.size)

    @property
    def edges(self) -> int:
        return int(self.f_to.size + self.b_to.size)

    @property
    def nbytes(self) -> int:
        return sum(a.nbytes for a in (self.node_of, self.cells, self.f_off, self.f_to, self.f_w, self.f_mid,
                                      self.f_owner, self.b_off, self.b_to, self.b_w, self.b_mid, self.b_owner))

    def route(self, start: int, goal: int, arrays: tuple[np.ndarray, ...],
              gen: int) -> tuple[np.ndarray, float, int] | None:
        """(the cells ``[x, y]`` from start to goal, minimum cost, nodes settled) between two passable padded
        cells; no cells and inf when no path joins them; None when a heap filled up (run again with larger
        heaps and a new generation). ``arrays``: a workspace's hierarchy arrays for :attr:`nodes` (stamped by
        ``gen``)."""
        s, t = int(self.node_of[start]), int(self.node_of[goal])
        if s == t:
            return np.array([[start % self.width - 1, start // self.width - 1]], dtype=np.int32), 0.0, 0
        best, meet, settled = hk.hierarchy_query(self.f_off, self.f_to, self.f_w, self.b_off, self.b_to, self.b_w,
                                                 s, t, *arrays[:6], gen, *arrays[6:])
        if best == -2.0:
            return None
        if meet < 0:
            return np.empty((0, 2), dtype=np.int32), float("inf"), settled
        path = hk.hierarchy_path(self.f_off, self.f_to, self.f_mid, self.b_off, self.b_to, self.b_mid,
                                 self.f_owner, self.b_owner, self.cells, self.width, s, t, meet, arrays[2],
                                 arrays[3])
        return path, float(best), settled


def build_costed_hierarchy(passable: np.ndarray, costs: np.ndarray, multiplier: float, *,
                           max_work: int = MAX_WORK, max_bytes: int = MAX_BUILD_BYTES,
                           max_nodes: int = MAX_NODES) -> CostedHierarchy | None:
    """Contract the costed grid of a padded passable mask and cost layer for ``multiplier``; None when it has
    more than ``max_nodes`` passable cells or the work or the adjacency's bytes would pass their bounds (the
    caller keeps its costed JPS)."""
    if int(np.count_nonzero(passable)) > max_nodes:
        return None
    t = time.perf_counter()
    node_of, cells, off, to, cost = hk.costed_graph(np.ascontiguousarray(passable), np.ascontiguousarray(costs),
                                                    multiplier / 252.0)
    # 16 bytes a slot (target, cost, middle), two directions
    f_off, f_to, f_w, f_mid, b_off, b_to, b_w, b_mid, ok = \
        hk.contract_directed(off, to, cost, max_work, max_bytes // 32)
    if not ok:
        return None
    arrays = [node_of, cells, f_off, f_to, f_w, f_mid, hk.owners(f_off), b_off, b_to, b_w, b_mid,
              hk.owners(b_off)]
    for a in arrays:
        a.setflags(write=False)
    return CostedHierarchy(*arrays, width=int(passable.shape[1]), multiplier=float(multiplier),
                           build_s=time.perf_counter() - t)
