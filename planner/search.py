"""A* on the 8-connected grid (straight cost 1, diagonal sqrt(2), no corner cutting), on a costmap each step
also paid for by the cost of the cell it enters (Smac 2D's ``step * (1 + m * c / 252)``)."""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from . import _inputs
from . import _kernels as k
from . import _subgoal_kernels as sk
from .costmap import INSCRIBED, LETHAL, UNKNOWN, PreparedMap, as_prepared
from .errors import (
    BudgetExceededError,
    GoalOccupiedError,
    GoalOutsideMapError,
    InvalidArgumentError,
    NoPathError,
    PlannerTimedOutError,
    StartOccupiedError,
    StartOutsideMapError,
)
from .grid import Grid
from .landmarks import UniformLandmarkTable
from .options import ADMISSIBLE, HEURISTICS, SEARCHES, check_budget, check_number

if TYPE_CHECKING:
    from .hierarchy import CostedHierarchy
    from .subgoals import SubgoalGraph

_HEURISTIC_CODES = {"euclidean": k.H_EUCLIDEAN, "octile": k.H_OCTILE, "manhattan": k.H_MANHATTAN}
#: Expansions between two looks at the clock when a time budget is set (about a millisecond of search).
_CLOCK_CHUNK = 1 << 14
_INITIAL_HEAP = 1 << 15
_INT32_MAX = 2**31 - 1
_UNLIMITED = 2**62
#: astar_run's landmark arguments when there is no landmark bound
_NO_BOUND = (k.NO_LANDMARKS, k.NO_LANDMARK_GOAL, k.NO_ACTIVE, 1.0)
#: jps_run's (uniform) landmark arguments when there is no landmark bound
_NO_UNIFORM_BOUND = (k.NO_UNIFORM_LANDMARKS, k.NO_UNIFORM_GOAL, k.NO_ACTIVE)


@dataclass(frozen=True)
class SearchResult:
    path: np.ndarray  # (N, 2) int32 cells [x, y], start first, goal last
    expansions: int
    cost: float = math.nan  # the sum of the edge costs (the length when nothing is costed)
    #: which search ran: "jps+" (JPS reading the prepared map's jump table), "subgoals" (its subgoal graph),
    #: "jps", "astar", "jps_costed" (JPS on a costed map), "astar_costed", "jps_costed_landmarks" and
    #: "astar_landmarks" (the two with the prepared map's landmark bound), "jps_landmarks" (online JPS with the
    #: prepared map's uniform landmark bound), "costed_hierarchy" (the prepared map's costed contraction
    #: hierarchy)
    method: str = "jps"


class _Workspace:
    """Per-thread search arrays for one grid size, reused by every query so none is allocated per plan.

    ``stamp`` tells which entries of ``g``/``parent`` belong to the current query (see astar_run).
    """

    def __init__(self, cells: int) -> None:
        self.g = np.empty(cells, dtype=np.float64)
        self.parent = np.empty(cells, dtype=np.int32)
        self.stamp = np.zeros(cells, dtype=np.int32)
        self.gen = 0
        self.heap_f = np.empty(_INITIAL_HEAP, dtype=np.float64)
        self.heap_h = np.empty(_INITIAL_HEAP, dtype=np.float64)
        self.heap_n = np.empty(_INITIAL_HEAP, dtype=np.int32)
        # subgoal-graph queries only (allocated on first use): the goal's neighbours, stamped by generation,
        # and the scans' buffers
        self.goal_mark: np.ndarray | None = None
        self.reach = (np.empty(256, dtype=np.int32), np.empty(256, dtype=np.int32))
        self.hierarchy: tuple[np.ndarray, ...] = ()  # contraction-hierarchy queries: see hierarchy_arrays

    def next_generation(self) -> int:
        self.gen += 1
        if 2 * self.gen + 1 >= _INT32_MAX:
            self.stamp.fill(0)
            if self.goal_mark is not None:
                self.goal_mark.fill(0)
            for stamps in self.hierarchy[4:6]:
                stamps.fill(0)
            self.gen = 1
        return self.gen

    def hierarchy_arrays(self, nodes: int, edges: int) -> tuple[np.ndarray, ...]:
        """(df, db, pf, pb, sf, sb, heap keys, heap nodes, heap keys, heap nodes) for a hierarchy's upward
        searches: distances, predecessors and generation stamps per subgoal, and two heaps that hold every
        push (at most one per upward edge and seed)."""
        if not self.hierarchy or self.hierarchy[0].size != nodes or self.hierarchy[6].size < edges + nodes + 8:
            heap = edges + nodes + 8
            self.hierarchy = (np.empty(nodes), np.empty(nodes), np.empty(nodes, dtype=np.int32),
                              np.empty(nodes, dtype=np.int32), np.zeros(nodes, dtype=np.int32),
                              np.zeros(nodes, dtype=np.int32), np.empty(heap), np.empty(heap, dtype=np.int32),
                              np.empty(heap), np.empty(heap, dtype=np.int32))
        return self.hierarchy

    def goal_marks(self) -> np.ndarray:
        if self.goal_mark is None:
            self.goal_mark = np.zeros(self.stamp.size, dtype=np.int32)
        return self.goal_mark

    def grow_heap(self) -> None:
        self.heap_f = np.concatenate([self.heap_f, np.empty_like(self.heap_f)])
        self.heap_h = np.concatenate([self.heap_h, np.empty_like(self.heap_h)])
        self.heap_n = np.concatenate([self.heap_n, np.empty_like(self.heap_n)])

    @property
    def nbytes(self) -> int:
        arrays = (self.g, self.parent, self.stamp, self.heap_f, self.heap_h, self.heap_n, *self.reach)
        return sum(a.nbytes for a in (*arrays, *self.hierarchy)) + \
            (0 if self.goal_mark is None else self.goal_mark.nbytes)


_local = threading.local()


def _spaces() -> dict[int, _Workspace]:
    spaces: dict[int, _Workspace] | None = getattr(_local, "spaces", None)
    if spaces is None:
        spaces = _local.spaces = {}
    return spaces


def _workspace(cells: int) -> _Workspace:
    spaces = _spaces()
    ws = spaces.get(cells)
    if ws is None:
        if len(spaces) >= 2:  # keep at most two map sizes per thread
            spaces.pop(next(iter(spaces)))
        ws = spaces[cells] = _Workspace(cells)
    return ws


def workspace_bytes() -> int:
    """Bytes held by this thread's search workspaces (about 16 per cell of each map size searched lately),
    for callers that bound their memory."""
    return sum(ws.nbytes for ws in _spaces().values())


def release_workspaces() -> int:
    """Drop this thread's search workspaces (the next search allocates afresh); returns the bytes freed."""
    freed = workspace_bytes()
    _spaces().clear()
    return freed


def set_interrupt(check: Callable[[], bool] | None) -> None:
    """Have this thread's searches call ``check()`` every few thousand expansions and stop with
    BudgetExceededError (``field="interrupted"``) once it is true; None: no check."""
    _local.interrupt = check


def as_cell(point: Sequence[float], name: str) -> tuple[int, int]:
    """Validate a user point: two finite integer-valued numbers."""
    try:
        if _inputs.unordered(point):
            raise TypeError
        x, y = point  # type: ignore[misc]
    except (TypeError, ValueError):
        raise InvalidArgumentError(f"{name} must be a pair [x, y], got {point!r}", field=name,
                                   value=repr(point)) from None
    out = []
    for v in (x, y):
        try:
            # float() first: a huge int (10**30) is then inf or an OverflowError, never an int to index with
            f = float(v) if not isinstance(v, bool) and isinstance(v, (int, float, np.integer, np.floating)) \
                else math.nan
        except OverflowError:
            f = math.inf
        if not (math.isfinite(f) and f.is_integer()):
            raise InvalidArgumentError(f"{name} must be integer cell coordinates [x, y], got [{x!r}, {y!r}]",
                                       field=name, value=[repr(x), repr(y)])
        if abs(f) >= 2**31:
            outside = StartOutsideMapError if name == "start" else GoalOutsideMapError
            raise outside(f"{name} [{x!r}, {y!r}] is outside the map (beyond any map size)", field=name,
                          value=[repr(x), repr(y)])
        out.append(int(f))
    return out[0], out[1]


def check_endpoints(grid: Grid, passable: np.ndarray, start: tuple[int, int], goal: tuple[int, int],
                    robot_radius: float) -> None:
    size = f"{grid.width}x{grid.height} (x in [0, {grid.width - 1}], y in [0, {grid.height - 1}])"
    for point, name, outside, occupied in (
        (start, "start", StartOutsideMapError, StartOccupiedError),
        (goal, "goal", GoalOutsideMapError, GoalOccupiedError),
    ):
        x, y = point
        if not grid.contains(x, y):
            raise outside(f"{name} [{x}, {y}] is outside the map of size {size}", field=name, value=[x, y])
        if not passable[y + 1, x + 1]:
            why = "on an obstacle" if not grid.free[y, x] else f"within robot_radius={robot_radius} of an obstacle"
            raise occupied(f"{name} [{x}, {y}] is {why} (map {grid.width}x{grid.height})", field=name,
                           value=[x, y])


def astar(map_: Grid | PreparedMap, start: Sequence[float], goal: Sequence[float], *, heuristic: str = "octile",
          search: str = "jps", robot_radius: float = 0.0, max_expansions: int | None = None,
          timeout_s: float | None = None, cost_travel_multiplier: float = 0.0,
          use_table: bool = True) -> SearchResult:
    """Minimum-cost 8-connected path from ``start`` to ``goal`` (cells ``[x, y]``) on a grid or prepared map
    (a grid is prepared here for ``robot_radius``; a prepared map has its own).

    Edge cost: ``step * (1 + cost_travel_multiplier * c / 252)``, c the cost of the cell entered; with
    multiplier 0 (or no costs) the shortest path. ``search="jps"`` (jump point search) and ``"astar"`` (plain
    A*) both return an optimal path for "euclidean" and "octile"; on a costed map JPS jumps only through the
    cells whose 3x3 block is free at cost 0 (where its pruning is exact) and expands every other cell as A*
    does (``method="jps_costed"``). "manhattan" overestimates and may return a costlier path. With
    "jps", ``expansions`` counts jump points. With ``use_table`` JPS reads its scans from the prepared map's
    JPS+ table when one is built (:meth:`PreparedMap.build_jump_table`): the same expansions and path,
    reported as ``method="jps+"``; else it searches the map's subgoal graph when one is built
    (:meth:`PreparedMap.build_subgoal_graph`): a path of the same (optimal) length, ``expansions`` counting
    subgoals, ``method="subgoals"``. Likewise a costed search with an admissible heuristic reads the prepared
    map's landmark table when one is built (:meth:`PreparedMap.build_landmarks`; ALT, see
    :mod:`planner.landmarks`): its bound is the larger of the landmarks' and the octile one, so the minimum
    cost is the same with fewer expansions (the path may be another one of that cost), reported as
    ``method="jps_costed_landmarks"`` (``"astar_landmarks"`` with ``search="astar"``), and costed JPS reads
    its scans from the map's costed JPS+ table when one is built (:meth:`PreparedMap.build_costed_jump_table`:
    the same expansions, path and cost). Before any of these, a costed JPS search with an admissible heuristic
    reads the prepared map's costed contraction hierarchy when one is built for this multiplier
    (:meth:`PreparedMap.build_costed_hierarchy`): the same minimum cost (the path may be another one of that
    cost), ``expansions`` counting the nodes it settles, ``method="costed_hierarchy"``.
    Raises StartOutsideMapError, GoalOutsideMapError, StartOccupiedError, GoalOccupiedError, NoPathError,
    BudgetExceededError.
    """
    if heuristic not in HEURISTICS:
        raise InvalidArgumentError(f"heuristic={heuristic!r} is not one of {', '.join(HEURISTICS)}",
                                   field="heuristic", value=heuristic)
    if search not in SEARCHES:
        raise InvalidArgumentError(f"search={search!r} is not one of {', '.join(SEARCHES)}", field="search",
                                   value=search)
    if max_expansions is not None or timeout_s is not None or cost_travel_multiplier != 0.0:
        _check_budgets(max_expansions, timeout_s, cost_travel_multiplier)  # a plan's defaults skip this
    prepared = as_prepared(map_, robot_radius)
    grid, robot_radius = prepared.grid, prepared.robot_radius
    costed = prepared.costed and cost_travel_multiplier > 0
    s, g = as_cell(start, "start"), as_cell(goal, "goal")
    passable = prepared.passable
    _check_costed_endpoints(prepared, s, g)
    check_endpoints(grid, passable, s, g, robot_radius)
    width = passable.shape[1]
    s_node, g_node = prepared.node(s), prepared.node(g)
    ws = _workspace(passable.size)
    gen = ws.next_generation()
    deadline = None if timeout_s is None else time.perf_counter() + timeout_s
    budget = max_expansions if max_expansions is not None else _UNLIMITED
    heap_size, expansions = -1, 0
    code = _HEURISTIC_CODES[heuristic]
    # the per-map structures are read once: a background build that finishes mid-search changes nothing for
    # this query. JPS+ where it was kept (open maps), else the subgoal graph where it was (mazes).
    jumps = prepared.jump_table if search == "jps" and use_table and not costed else None
    graph = prepared.subgoal_graph if search == "jps" and use_table and not costed and jumps is None else None
    costed_jps = costed and search == "jps"
    method = ("jps_costed" if costed_jps else "astar_costed") if costed else "jps+" if jumps is not None \
        else "subgoals" if graph is not None else search
    hierarchy = prepared.costed_hierarchy if costed_jps and use_table and heuristic in ADMISSIBLE else None
    if hierarchy is not None and hierarchy.multiplier == float(cost_travel_multiplier):
        return _costed_hierarchy_search(prepared, hierarchy, ws, gen, s, g, max_expansions)
    cells = prepared.jump_cells() if costed_jps else None
    costed_table = prepared.costed_jump_table if costed_jps and use_table else None
    costed_jumps = k.NO_JUMP_TABLE if costed_table is None else costed_table
    bound = _NO_BOUND
    marks = prepared.landmark_table if costed and use_table and heuristic in ADMISSIBLE else None
    if marks is not None:  # ALT: the landmarks' lower bound beside the geometric one (planner.landmarks)
        goal_row, active, scale = marks.query(s_node, g_node, float(cost_travel_multiplier))
        bound = (marks.distances, goal_row, active, scale)
        # octile is never below euclidean and as admissible: the same optimum cost, a tighter bound
        code = k.H_OCTILE
        method = "jps_costed_landmarks" if costed_jps else "astar_landmarks"
    uniform = _NO_UNIFORM_BOUND
    table_read = prepared.landmark_table
    if search == "jps" and use_table and not costed and jumps is None and graph is None \
            and heuristic in ADMISSIBLE and isinstance(table_read, UniformLandmarkTable):
        # the differential heuristic beside the geometric one (planner.landmarks); octile is the tighter
        goal_row, active = table_read.query(s_node, g_node)
        uniform = (table_read.distances, goal_row, active)
        code = k.H_OCTILE
        method = "jps_landmarks"
    if graph is not None:  # join the start (the goal counted as a subgoal) and the goal to the graph
        start_adj, n_start = sk.reach(passable, graph.sub_id, s_node, g_node, ws.reach[0])
        goal_adj, n_goal = sk.reach(passable, graph.sub_id, g_node, -1, ws.reach[1])
        ws.reach = (start_adj, goal_adj)  # grown buffers are kept
        if graph.hierarchy:
            return _hierarchy_search(prepared, graph, ws, gen, s, g, start_adj[:n_start], goal_adj[:n_goal],
                                     max_expansions)
        sk.mark_cells(goal_adj, n_goal, ws.goal_marks(), gen)
    interrupted: Callable[[], bool] | None = getattr(_local, "interrupt", None)
    while True:
        if interrupted is not None and interrupted():
            raise BudgetExceededError(f"search interrupted by its caller ({expansions} expansions) from "
                                      f"[{s[0]}, {s[1]}] to [{g[0]}, {g[1]}]", field="interrupted",
                                      expansions=expansions)
        if deadline is not None and time.perf_counter() > deadline:
            raise PlannerTimedOutError(f"search stopped after timeout_s={timeout_s} s ({expansions} expansions) "
                                      f"from [{s[0]}, {s[1]}] to [{g[0]}, {g[1]}]", field="timeout_s",
                                      value=timeout_s, expansions=expansions)
        chunk = budget - expansions
        if deadline is not None or interrupted is not None:
            chunk = min(chunk, _CLOCK_CHUNK)
        if cells is not None:
            status, heap_size, done = k.jps_costed_run(cells, costed_jumps, prepared.costs,
                                                       float(cost_travel_multiplier), s_node, g_node, code, ws.g,
                                                       ws.parent, ws.stamp, gen, ws.heap_f, ws.heap_h, ws.heap_n,
                                                       heap_size, chunk, *bound)
        elif costed or search == "astar":  # one A* kernel: a uniform grid is its costs 0 (multiplier 0)
            costs, m = (prepared.costs, float(cost_travel_multiplier)) if costed else (passable, 0.0)
            status, heap_size, done = k.astar_run(passable, costs, m, s_node, g_node, code, ws.g, ws.parent,
                                                  ws.stamp, gen, ws.heap_f, ws.heap_h, ws.heap_n, heap_size, chunk,
                                                  *bound)
        elif graph is not None:
            status, heap_size, done = sk.subgoal_run(passable, graph.sub_id, graph.offsets, graph.adj, s_node,
                                                     g_node, start_adj, n_start, ws.goal_mark, code, ws.g,
                                                     ws.parent, ws.stamp, gen, ws.heap_f, ws.heap_h, ws.heap_n,
                                                     heap_size, chunk)
        else:  # JPS, reading the map's JPS+ table when it has one
            table = k.NO_JUMP_TABLE if jumps is None else jumps
            status, heap_size, done = k.jps_run(passable, table, s_node, g_node, code, ws.g, ws.parent, ws.stamp,
                                                gen, ws.heap_f, ws.heap_h, ws.heap_n, heap_size, chunk, *uniform)
        expansions += done
        if status == k.FOUND:
            path = k.trace_path(ws.parent, g_node, width) if graph is None else \
                sk.trace_subgoal_path(passable, ws.parent, g_node)
            return SearchResult(path, expansions, float(ws.g[g_node]), method)
        if status == k.NO_PATH:
            raise NoPathError(f"no path from [{s[0]}, {s[1]}] to [{g[0]}, {g[1]}] on the "
                              f"{grid.width}x{grid.height} map (robot_radius={robot_radius}); "
                              f"{expansions} cells searched", start=list(s), goal=list(g), expansions=expansions)
        if status == k.HEAP_FULL:
            ws.grow_heap()
            continue
        if expansions >= budget:
            raise BudgetExceededError(f"search stopped after max_expansions={max_expansions} expansions "
                                      f"from [{s[0]}, {s[1]}] to [{g[0]}, {g[1]}]", field="max_expansions",
                                      value=max_expansions, expansions=expansions)


def _check_budgets(max_expansions: object, timeout_s: object, cost_travel_multiplier: object) -> None:
    """astar's numbers, as PlanOptions checks them (a plan passes what is left of its timeout, maybe 0): a
    string was a TypeError, 10**30 an OverflowError, a NaN timeout no budget at all and a negative multiplier
    negative edge costs, silently."""
    if max_expansions is not None:
        check_budget("max_expansions", max_expansions)
    if timeout_s is not None:
        check_number("timeout_s", timeout_s, low=0.0, high=1e9)
    check_number("cost_travel_multiplier", cost_travel_multiplier, low=0.0, high=1e3)


def _hierarchy_search(prepared: PreparedMap, graph: SubgoalGraph, ws: _Workspace, gen: int, s: tuple[int, int],
                      g: tuple[int, int], start_adj: np.ndarray, goal_adj: np.ndarray,
                      max_expansions: int | None) -> SearchResult:
    """The subgoal graph's contraction hierarchy (:mod:`planner.subgoals`): upward searches from the subgoals
    the start and the goal reach. It settles a few hundred subgoals, so it runs to its end in one call (no
    clock checks); ``max_expansions`` still bounds the subgoals it settles (checked after)."""
    passable = prepared.passable
    width = passable.shape[1]
    s_node, g_node = prepared.node(s), prepared.node(g)
    if s_node == g_node or g_node in start_adj:
        # the goal is h-reachable from the start: the octile distance, a lower bound, is met
        path = sk.unfold_walks(passable, np.array([s_node, g_node] if s_node != g_node else [s_node],
                                                  dtype=np.int32))
        return SearchResult(path, 0, _polyline_length(path), "subgoals")
    seeds = []
    for node, adj in ((s_node, start_adj), (g_node, goal_adj)):
        cells = np.concatenate([adj, [node]]) if graph.sub_id[node] >= 0 else adj
        dx, dy = np.abs(cells % width - node % width), np.abs(cells // width - node // width)
        seeds.append((graph.sub_id[cells].astype(np.int32),
                      np.maximum(dx, dy) + (math.sqrt(2.0) - 1.0) * np.minimum(dx, dy)))
    (fseed, fdist), (bseed, bdist) = seeds
    arrays = ws.hierarchy_arrays(graph.subgoals, graph.up_to.size)
    best, meet, settled = sk.ch_query(graph.up_off, graph.up_to, graph.up_w, fseed, fdist, fseed.size, bseed, bdist,
                                      bseed.size, *arrays[:6], gen, *arrays[6:])
    if max_expansions is not None and settled > max_expansions:
        raise BudgetExceededError(f"search stopped after max_expansions={max_expansions} expansions "
                                  f"from [{s[0]}, {s[1]}] to [{g[0]}, {g[1]}]", field="max_expansions",
                                  value=max_expansions, expansions=settled)
    if meet < 0:
        raise NoPathError(f"no path from [{s[0]}, {s[1]}] to [{g[0]}, {g[1]}] on the "
                          f"{prepared.width}x{prepared.height} map (robot_radius={prepared.robot_radius}); "
                          f"{settled} subgoals searched", start=list(s), goal=list(g), expansions=settled)
    route = sk.ch_route(graph.up_off, graph.up_to, graph.up_mid, graph.rank, graph.cells, arrays[2], arrays[3],
                        meet, graph.subgoals)
    points = np.concatenate([[s_node], route, [g_node]]).astype(np.int32)
    points = points[np.concatenate([[True], points[1:] != points[:-1]])]  # an endpoint that is a subgoal
    path = sk.unfold_walks(passable, points)
    return SearchResult(path, settled, float(best), "subgoals")


def _costed_hierarchy_search(prepared: PreparedMap, hierarchy: CostedHierarchy, ws: _Workspace, gen: int,
                             s: tuple[int, int], g: tuple[int, int], max_expansions: int | None) -> SearchResult:
    """The costed contraction hierarchy (:mod:`planner.hierarchy`): it settles a few hundred nodes, so it
    runs to its end in one call (no clock checks); ``max_expansions`` still bounds the nodes it settles."""
    heap = _INITIAL_HEAP
    while True:  # the heaps start small (the searches settle a few hundred nodes) and grow when they fill up
        found = hierarchy.route(prepared.node(s), prepared.node(g), ws.hierarchy_arrays(hierarchy.nodes, heap), gen)
        if found is not None:
            break
        heap, gen = 4 * heap, ws.next_generation()
    path, cost, settled = found
    if max_expansions is not None and settled > max_expansions:
        raise BudgetExceededError(f"search stopped after max_expansions={max_expansions} expansions "
                                  f"from [{s[0]}, {s[1]}] to [{g[0]}, {g[1]}]", field="max_expansions",
                                  value=max_expansions, expansions=settled)
    if path.size == 0:
        raise NoPathError(f"no path from [{s[0]}, {s[1]}] to [{g[0]}, {g[1]}] on the "
                          f"{prepared.width}x{prepared.height} map (robot_radius={prepared.robot_radius}); "
                          f"{settled} nodes searched", start=list(s), goal=list(g), expansions=settled)
    return SearchResult(path, settled, cost, "costed_hierarchy")


def _polyline_length(path: np.ndarray) -> float:
    return float(k.polyline_length(np.ascontiguousarray(path, dtype=np.float64)))


def _check_costed_endpoints(prepared: PreparedMap, start: tuple[int, int], goal: tuple[int, int]) -> None:
    """On a map with a cost layer, say why an endpoint is not passable when the obstacle map does not
    (a keep-out cell, an unknown cell, an inscribed cell of a grey map)."""
    if prepared.grid.costs is None:
        return
    costs = prepared.padded_costs()
    for (x, y), name, occupied in ((start, "start", StartOccupiedError), (goal, "goal", GoalOccupiedError)):
        if not prepared.grid.contains(x, y) or prepared.is_passable(x, y) or not prepared.grid.free[y, x]:
            continue
        c = int(costs[y + 1, x + 1])
        why = {LETHAL: "on a keep-out (lethal) cell", UNKNOWN: "on an unknown cell (allow_unknown is false)",
               INSCRIBED: f"within robot_radius={prepared.robot_radius} of an obstacle (an inscribed cell, 253)"
               }.get(c, f"on a cell of cost {c}")
        raise occupied(f"{name} [{x}, {y}] is {why} (map {prepared.width}x{prepared.height})", field=name,
                       value=[x, y], cost=c)
