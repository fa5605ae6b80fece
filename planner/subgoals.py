"""Simple subgoal graphs: an exact per-map structure for mazes (Uras, Koenig & Hernandez, ICAPS 2013).

Subgoals are the cells at convex obstacle corners; an edge joins two subgoals when one reaches the other by
diagonal moves then one straight run without passing another subgoal (its length is then their octile
distance). A query joins the start and the goal to the subgoals they reach the same way and runs A* over the
graph (:func:`planner._subgoal_kernels.subgoal_run`); the edges unfold into the cells they stand for. The
result is a shortest grid path (the same length as online JPS's, perhaps a different one of equal length).

Where it pays: in a maze the search is the open list, and JPS's jump points are a few cells apart (maze512:
13,800 of them for a median query), while the graph has a node per corner and a query expands far fewer of
them. On open maps JPS+ is better (a few hundred expansions); on random clutter nearly every cell is at a
corner and the graph is dense. So a map keeps its graph only when a probe of queries on it says the graph is
faster than online JPS (:func:`pays_off`), which the service does in the background
(``service/preprocess.py``) after a map's JPS+ table was declined.

Memory: ``sub_id`` (4 bytes a padded cell), the subgoals' cells, CSR offsets and neighbour cells (4 bytes per
edge, both directions), all counted in the prepared map's ``nbytes``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import TYPE_CHECKING

import cv2
import numpy as np

from . import _subgoal_kernels as sk

if TYPE_CHECKING:
    from .costmap import PreparedMap

#: The most bytes a graph may take (the issue's bound for 1024x1024 maps); a larger one is not kept.
MAX_GRAPH_BYTES = 64 << 20
#: The scans' bound, in cells scanned per padded cell: past it the graph is declined (an open map, where every
#: subgoal sees far; JPS+ serves those): maze512 scans 2 a cell, random512 4.4, AR0500SR 9, Milan 121.
SCAN_CELLS_PER_CELL = 40.0
#: The contraction's work bound (witness nodes settled plus neighbour pairs checked) per padded cell: it bounds
#: the build time (a 1024x1024 maze: about 1.5 s on the 2-core machine); past it the rest is the core.
CONTRACTION_WORK_PER_CELL = 20.0
#: ... and at least this much on any map (a few milliseconds: small maps contract fully).
MIN_CONTRACTION_WORK = 1_000_000
#: Decline a hierarchy whose work bound left more than this share of the subgoals uncontracted (random
#: clutter: the graph is dense and contracting it would take minutes; its queries would search the core).
MAX_CORE_SHARE = 0.05
#: Keep the graph when the probe's queries take at most this share of online JPS's time on the same queries.
KEEP_RATIO = 0.7
#: Queries of the probe (random pairs of one region, fixed seed), and the best of how many runs each (3: on a
#: loaded 2-core machine a graph at 0.3x online was once declined with 2; a run is about 0.1 ms).
PROBE_QUERIES = 24
PROBE_REPEAT = 3


@dataclass(frozen=True, eq=False)
class SubgoalGraph:
    """A padded mask's subgoal graph (read-only arrays); ``build_s`` the seconds it took."""

    sub_id: np.ndarray  # int32 per padded cell: the subgoal's index, or -1
    cells: np.ndarray  # int32 flat padded cell of each subgoal
    offsets: np.ndarray  # int32 (subgoals + 1): subgoal i's neighbours are adj[offsets[i]:offsets[i + 1]]
    adj: np.ndarray  # int32 neighbour cells
    build_s: float
    # the contraction hierarchy over it (None: not built, queries run A* over the graph): upward edges in CSR
    # over subgoal indices, their lengths and middle nodes (-1: an edge of the graph), each node's rank
    up_off: np.ndarray | None = None
    up_to: np.ndarray | None = None
    up_w: np.ndarray | None = None
    up_mid: np.ndarray | None = None
    rank: np.ndarray | None = None
    core: int = 0  # subgoals left uncontracted when the build's work bound was reached (the last ranks)

    @property
    def subgoals(self) -> int:
        return int(self.cells.size)

    @property
    def edges(self) -> int:
        """Directed edges (each undirected edge twice)."""
        return int(self.adj.size)

    @property
    def max_degree(self) -> int:
        return int(np.diff(self.offsets).max()) if self.cells.size else 0

    @property
    def hierarchy(self) -> bool:
        return self.up_off is not None

    @property
    def nbytes(self) -> int:
        arrays = (self.sub_id, self.cells, self.offsets, self.adj, self.up_off, self.up_to, self.up_w, self.up_mid,
                  self.rank)
        return sum(a.nbytes for a in arrays if a is not None)


def build_subgoal_graph(passable: np.ndarray, max_bytes: int = MAX_GRAPH_BYTES, *, hierarchy: bool = True,
                        max_work: int | None = None, max_core_share: float = MAX_CORE_SHARE
                        ) -> SubgoalGraph | None:
    """The subgoal graph of a padded passable mask (with its contraction hierarchy unless ``hierarchy`` is
    false; its work bounded by ``max_work``, default :data:`CONTRACTION_WORK_PER_CELL` a cell), or None when it
    would take more than ``max_bytes`` or leave more than ``max_core_share`` of the subgoals uncontracted."""
    t = time.perf_counter()
    passable = np.ascontiguousarray(passable, dtype=np.uint8)
    sub_id, cells = sk.mark_subgoals(passable)
    fixed = sub_id.nbytes + 2 * cells.nbytes + 4
    # each edge found once from each end (4 bytes a direction), perhaps twice: bound the scan's finds
    max_edges = max(0, (max_bytes - fixed) // 4)
    src, dst, fits = sk.subgoal_edges(passable, sub_id, cells, max_edges,
                                      int(max(SCAN_CELLS_PER_CELL * passable.size, MIN_CONTRACTION_WORK)))
    if not fits:
        return None
    n = max(int(cells.size), 1)
    # both directions, each edge once: a scan may find a subgoal from one end only
    key = np.sort(np.concatenate([src.astype(np.int64) * n + dst, dst.astype(np.int64) * n + src]))
    key = key[np.concatenate([key[:1] == key[:1], key[1:] != key[:-1]])]  # not np.unique: 100x slower here
    frm, to = (key // n).astype(np.int32), (key % n).astype(np.int32)
    offsets = np.searchsorted(frm, np.arange(cells.size + 1, dtype=np.int32)).astype(np.int32)
    adj = cells[to]
    parts: dict[str, np.ndarray] = {}
    core = 0
    if max_work is None:
        max_work = int(max(CONTRACTION_WORK_PER_CELL * passable.size, MIN_CONTRACTION_WORK))
    if hierarchy:
        width = passable.shape[1]
        dx, dy = np.abs(cells[frm] % width - adj % width), np.abs(cells[frm] // width - adj // width)
        weights = np.maximum(dx, dy) + (np.sqrt(2.0) - 1.0) * np.minimum(dx, dy)
        spent = sub_id.nbytes + 2 * cells.nbytes + 4 * adj.nbytes
        up_from, up_to, up_w, up_mid, rank, core, fits = sk.contract(offsets, to, weights,
                                                                     max(0, (max_bytes - spent) // 20), max_work,
                                                                     int(max_core_share * cells.size))
        if not fits or core > max_core_share * cells.size:
            return None  # too large, or mostly uncontracted: queries would search most of the graph
        order = np.argsort(up_from, kind="stable")
        parts = dict(up_off=np.searchsorted(up_from[order], np.arange(cells.size + 1)).astype(np.int32),
                     up_to=up_to[order], up_w=up_w[order], up_mid=up_mid[order], rank=rank)
    graph = SubgoalGraph(sub_id, cells, offsets, adj, 0.0, core=core, **parts)
    if graph.nbytes > max_bytes:
        return None
    for a in (sub_id, cells, offsets, adj, *parts.values()):
        a.setflags(write=False)
    return SubgoalGraph(sub_id, cells, offsets, adj, time.perf_counter() - t, core=core, **parts)


Pair = tuple[tuple[int, int], tuple[int, int]]


def probe_pairs(passable: np.ndarray, count: int = PROBE_QUERIES, seed: int = 0) -> list[Pair]:
    """``count`` random pairs of unpadded cells in the largest region of a padded mask (fixed seed)."""
    labels = cv2.connectedComponents(np.ascontiguousarray(passable, dtype=np.uint8), connectivity=4,
                                     ltype=cv2.CV_32S)[1]  # not the prepared map's: the probe keeps nothing
    sizes = np.bincount(labels.ravel())
    if sizes.size < 2:
        return []
    region = int(np.argmax(sizes[1:]) + 1)
    ys, xs = np.nonzero(labels == region)
    rng = np.random.default_rng(seed)
    picks = rng.integers(0, len(xs), size=(count, 2))
    return [((int(xs[a]) - 1, int(ys[a]) - 1), (int(xs[b]) - 1, int(ys[b]) - 1)) for a, b in picks]


def pays_off(prepared: PreparedMap, pairs: list[Pair] | None = None, repeat: int = PROBE_REPEAT
             ) -> tuple[float, float]:
    """(online JPS ms, subgoal graph ms) summed over the probe's queries on a prepared map whose graph is
    built (each the best of ``repeat`` runs)."""
    from .search import astar, release_workspaces

    if pairs is None:
        pairs = probe_pairs(prepared.passable)
    online = graph = 0.0
    for s, g in pairs:
        for use, add in ((False, 0), (True, 1)):
            best = float("inf")
            for _ in range(repeat):
                t = time.perf_counter()
                astar(prepared, s, g, use_table=use)
                best = min(best, time.perf_counter() - t)
            if add:
                graph += best
            else:
                online += best
    release_workspaces()  # the probe's thread (the service's background one) keeps no search arrays
    return online * 1e3, graph * 1e3
