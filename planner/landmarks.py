"""Landmarks (ALT): a per-map lower bound on the costed search's remaining cost, from precomputed distances.

Goldberg & Harrelson, "Computing the shortest path: A* search meets graph theory" (SODA 2005); on grid
maps, Sturtevant et al., "Memory-based heuristics for explicit state spaces" (IJCAI 2009, "differential
heuristics"). For a few landmark cells L the table holds, for every cell n, the least edge cost from L to n
and from n to L on the costed grid of one cost_travel_multiplier. A step's cost depends on the cell it enters,
so the graph is directed and both triangle inequalities are used:

    d(n, goal) >= d(L, goal) - d(L, n)        d(n, goal) >= d(n, L) - d(goal, L)

The search takes the largest of these over the query's active landmarks and the octile/euclidean bound
(:func:`planner._kernels.astar_run`). Each is a lower bound, so the search stays exact; a float32 entry is
rounded, so each bound is shrunk by its possible rounding error and the kernel re-opens a closed cell reached
more cheaply (the rounded bound is consistent only to a few ulps).

For a plan with another multiplier m than the table's m1 the bound is scaled by min(1, m / m1): every edge
costs ``step * (1 + m c / 252)``, at least min(1, m / m1) times its cost at m1, so the scaled bound is a lower
bound (and consistent) for m too, only weaker.

Landmarks are chosen by farthest-point selection in the largest connected region (the first the region's cell
farthest from its centroid, each next one the cell farthest by cost from those chosen before), which puts
them in the map's far corners and dead ends: where a query's goal lies "behind" a landmark the bound is close
to exact. Queries in other regions get no landmark bound.
Memory: 8 bytes per cell and landmark (two float32), counted in :attr:`planner.PreparedMap.nbytes`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from . import _landmark_kernels as lk
from .costmap import MAX_NON_OBSTACLE

#: Landmarks per table: 2 Dijkstra runs each (about 0.2 s a run) and 8.4 MB per landmark on a 1024x1024
#: map. More landmarks barely help on the Moving AI maps (docs/benchmarks.md): 6 or 16 expand about as many
#: cells on Milan as 4, and take 1.5x to 4x the build time and memory.
DEFAULT_LANDMARKS = 4
#: Per query, the landmarks giving the largest bound at the start are used (fewer look-ups per cell).
ACTIVE_LANDMARKS = 4


@dataclass(frozen=True, eq=False)
class LandmarkTable:
    """``distances[n, 2j]``: least cost from landmark j to padded cell n; ``[n, 2j + 1]``: from n to j
    (float32, inf where unreachable); costs with ``multiplier``. ``nodes``: the landmarks' padded indices."""

    nodes: np.ndarray
    distances: np.ndarray
    multiplier: float
    build_s: float

    @property
    def nbytes(self) -> int:
        return self.distances.nbytes + self.nodes.nbytes

    def scale_for(self, multiplier: float) -> float:
        """The factor that keeps the bound a lower bound for a plan with ``multiplier`` (see the module)."""
        return 1.0 if multiplier >= self.multiplier else multiplier / self.multiplier

    def query(self, start: int, goal: int, multiplier: float,
              active: int | None = None) -> tuple[np.ndarray, np.ndarray, float]:
        """(goal row as float64, the active landmarks' indices, scale) for :func:`planner._kernels.astar_run`:
        the landmarks whose bound at the start is largest, skipping those that cannot reach the goal or be
        reached from it (another region: no bound)."""
        active = ACTIVE_LANDMARKS if active is None else active
        goal_row = self.distances[goal].astype(np.float64)
        start_row = self.distances[start].astype(np.float64)
        usable = np.isfinite(goal_row[0::2]) & np.isfinite(goal_row[1::2])
        with np.errstate(invalid="ignore"):
            bound = np.maximum(goal_row[0::2] - start_row[0::2], start_row[1::2] - goal_row[1::2])
        bound = np.where(usable & np.isfinite(bound), bound, -np.inf)
        order = np.argsort(-bound, kind="stable")
        chosen = order[:active][usable[order[:active]]]
        return goal_row, np.ascontiguousarray(chosen, dtype=np.int64), self.scale_for(multiplier)


def build_landmark_table(passable: np.ndarray, costs: np.ndarray, multiplier: float, labels: np.ndarray, *,
                         count: int = DEFAULT_LANDMARKS) -> LandmarkTable:
    """Choose ``count`` landmarks in the largest region of ``labels`` (padded int32 region labels) and compute
    their distances to and from every cell of the padded grid ``passable``/``costs`` for ``multiplier`` > 0."""
    t = time.perf_counter()
    passable = np.ascontiguousarray(passable)
    costs = np.ascontiguousarray(costs)
    cells = passable.size
    scale = float(multiplier) / MAX_NON_OBSTACLE
    flat_labels = labels.ravel()
    sizes = np.bincount(flat_labels)
    sizes[0] = 0
    table = np.full((cells, 2 * count), np.inf, dtype=np.float32)
    if sizes.max(initial=0) == 0:
        return _frozen(np.empty(0, dtype=np.int64), table[:, :0], multiplier, t)
    region = np.flatnonzero(flat_labels == int(np.argmax(sizes)))
    # the first landmark: the region's cell farthest from its centroid (a far corner, without a search)
    width = passable.shape[1]
    xs, ys = region % width, region // width
    landmark = int(region[np.argmax((xs - xs.mean()) ** 2 + (ys - ys.mean()) ** 2)])
    dist = np.empty(cells, dtype=np.float64)
    keys = np.empty(cells, dtype=np.float64)
    heap = np.empty(cells, dtype=np.int32)
    pos = np.empty(cells, dtype=np.int32)
    nearest = np.full(cells, np.inf, dtype=np.float64)
    nodes = []
    for j in range(count):
        nodes.append(landmark)
        lk.dijkstra_all(passable, costs, scale, landmark, False, dist, keys, heap, pos)
        table[:, 2 * j] = dist
        nxt = lk.farthest_cell(dist, nearest)  # farthest (by cost from the landmarks) from all chosen so far
        lk.dijkstra_all(passable, costs, scale, landmark, True, dist, keys, heap, pos)
        table[:, 2 * j + 1] = dist
        if nxt < 0 or nearest[nxt] == 0.0:
            table = np.ascontiguousarray(table[:, :2 * (j + 1)])
            break
        landmark = nxt
    return _frozen(np.asarray(nodes, dtype=np.int64), table, multiplier, t)


def _frozen(nodes: np.ndarray, table: np.ndarray, multiplier: float, t0: float) -> LandmarkTable:
    table = np.ascontiguousarray(table)
    table.setflags(write=False)
    nodes.setflags(write=False)
    return LandmarkTable(nodes, table, float(multiplier), time.perf_counter() - t0)


def table_nbytes(passable_shape: tuple[int, int], count: int = DEFAULT_LANDMARKS) -> int:
    """Bytes of a table of ``count`` landmarks for a padded grid of this shape."""
    return 8 * count * passable_shape[0] * passable_shape[1]

