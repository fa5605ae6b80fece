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

**Uniform maps** (no costs: the shortest path, online JPS) get a :class:`UniformLandmarkTable`, the
differential heuristic of Sturtevant et al. for JPS (:func:`planner._kernels.jps_run`). The graph is
undirected, so one distance per cell and landmark serves both inequalities: h(n) = max_L |d(L, g) - d(L, n)|.
It is kept for the maps where neither JPS+ nor the subgoal graph pays (random clutter: the octile bound is
5-10 % low over a long query, and JPS expands thousands of jump points inside that gap). The landmarks are
spread evenly along the map's border (the nearest cell of the largest region to each of ``count`` evenly
spaced border points): on such a map shortest paths run nearly straight, and for a query the landmarks
"behind" its goal or start as seen along the query give a bound close to exact; per query the
:data:`UNIFORM_ACTIVE` with the largest bound at the start are read. Distances are stored in uint16
sixteenths of a cell, floored (:data:`QUANTUM`), so each bound is shrunk by one sixteenth to stay a lower
bound; a distance past the range (65534 / 16 = 4096 cells) or unreachable is :data:`NO_DISTANCE` (no bound).
Memory: 2 bytes per padded cell and landmark.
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


#: Uniform tables: at most this many landmarks, and at most this many cells settled by their Dijkstra runs in
#: all (about 25 ms per 512x512 run): 48 landmarks on a 512x512 map (25 MB), 12 on a 1024x1024 one (25 MB).
UNIFORM_LANDMARKS = 48
UNIFORM_BUILD_CELLS = 48 * 514 * 514
#: Per query, the uniform landmarks read (those with the largest bound at the start): on random512 12 of 48
#: expand about as many jump points as 16 and fewer than 8 (docs/benchmarks.md).
UNIFORM_ACTIVE = 12
#: A uniform table built with ``keep="if_worth"`` is kept when the probe's queries take at most this share of
#: online JPS's time with it (random512: about 0.2).
UNIFORM_KEEP_RATIO = 0.7
#: uint16 distances are in 1/QUANTUM cells, floored; NO_DISTANCE: unreachable or out of range.
QUANTUM = 16
NO_DISTANCE = 65535


@dataclass(frozen=True, eq=False)
class UniformLandmarkTable:
    """``distances[n, j]``: the grid distance between landmark j and padded cell n in uint16 sixteenths,
    floored (:data:`NO_DISTANCE` where unreachable or past the range). ``nodes``: the landmarks' padded
    indices."""

    nodes: np.ndarray
    distances: np.ndarray
    build_s: float

    @property
    def nbytes(self) -> int:
        return self.distances.nbytes + self.nodes.nbytes

    def query(self, start: int, goal: int, active: int = UNIFORM_ACTIVE) -> tuple[np.ndarray, np.ndarray]:
        """(goal row as int64, the active landmarks' indices) for :func:`planner._kernels.jps_run`: the
        ``active`` landmarks whose bound at the start is largest, skipping those without a distance to the
        goal (another region, or out of range)."""
        return lk.choose_uniform_landmarks(self.distances, start, goal, active, NO_DISTANCE)  # 1 us, not 30 in numpy


def uniform_landmark_count(passable_shape: tuple[int, int]) -> int:
    """Landmarks of a uniform table for a padded grid of this shape (the build's bound above)."""
    cells = passable_shape[0] * passable_shape[1]
    return max(1, min(UNIFORM_LANDMARKS, UNIFORM_BUILD_CELLS // cells))


def uniform_table_nbytes(passable_shape: tuple[int, int]) -> int:
    """Bytes of the uniform table :func:`build_uniform_landmark_table` builds for this padded shape."""
    return 2 * uniform_landmark_count(passable_shape) * passable_shape[0] * passable_shape[1]


def build_uniform_landmark_table(passable: np.ndarray, labels: np.ndarray, *,
                                 count: int | None = None) -> UniformLandmarkTable:
    """``count`` (default :func:`uniform_landmark_count`) landmarks spread along the border of the largest
    region of ``labels`` (padded int32 region labels) and their grid distances to every cell of the padded
    grid ``passable`` (8-connected, no corner cutting)."""
    t = time.perf_counter()
    passable = np.ascontiguousarray(passable)
    count = uniform_landmark_count(passable.shape) if count is None else int(count)
    cells = passable.size
    flat_labels = labels.ravel()
    sizes = np.bincount(flat_labels)
    sizes[0] = 0
    if sizes.max(initial=0) == 0:
        return _frozen_uniform(np.empty(0, dtype=np.int64), np.empty((cells, 0), dtype=np.uint16), t)
    region = np.flatnonzero(flat_labels == int(np.argmax(sizes)))
    nodes = _border_spread(region, passable.shape, count)
    table = np.empty((cells, nodes.size), dtype=np.uint16)
    dist = np.empty(cells, dtype=np.float64)
    scratch = [np.empty(cells, dtype=np.int32) for _ in range(3)]
    for j, landmark in enumerate(nodes):
        lk.dijkstra_uniform(passable, int(landmark), dist, *scratch)
        lk.quantize_distances(dist, QUANTUM, NO_DISTANCE, table, j)
    return _frozen_uniform(nodes, table, t)


def _border_spread(region: np.ndarray, shape: tuple[int, int], count: int) -> np.ndarray:
    """For ``count`` points evenly spaced along the grid's border, the nearest cell of ``region`` (flat padded
    indices) to each, without repeats."""
    height, width = shape
    xs, ys = (region % width).astype(np.float64), (region // width).astype(np.float64)
    perimeter = 2.0 * (width + height - 2)
    chosen: list[int] = []
    for i in range(count):
        t = (i + 0.5) / count * perimeter  # walk the border clockwise from the top-left corner
        if t < width - 1:
            px, py = t, 0.0
        elif t < width + height - 2:
            px, py = width - 1.0, t - (width - 1)
        elif t < 2 * width + height - 3:
            px, py = width - 1.0 - (t - (width + height - 2)), height - 1.0
        else:
            px, py = 0.0, height - 1.0 - (t - (2 * width + height - 3))
        cell = int(region[np.argmin((xs - px) ** 2 + (ys - py) ** 2)])
        if cell not in chosen:
            chosen.append(cell)
    return np.asarray(chosen, dtype=np.int64)


def _frozen_uniform(nodes: np.ndarray, table: np.ndarray, t0: float) -> UniformLandmarkTable:
    table = np.ascontiguousarray(table)
    table.setflags(write=False)
    nodes.setflags(write=False)
    return UniformLandmarkTable(nodes, table, time.perf_counter() - t0)


def table_nbytes(passable_shape: tuple[int, int], count: int = DEFAULT_LANDMARKS) -> int:
    """Bytes of a table of ``count`` landmarks for a padded grid of this shape."""
    return 8 * count * passable_shape[0] * passable_shape[1]

