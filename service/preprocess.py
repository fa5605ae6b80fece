"""Per-map preprocessing in the worker: JPS+ tables (planner.jps_plus) and, where a table does not pay,
subgoal graphs with their contraction hierarchy (planner.subgoals), built in a background thread.

A prepared map (one map, one robot radius and cost model) gets its table once it has served
``BUILD_AFTER_PLANS`` plans by the online search: a map planned on once is not worth 16 bytes a cell. The
build runs in one daemon thread of the worker (the kernel releases the GIL), so no request waits for it:
until the table is ready plans run on online JPS, and the first plan after it reads it (exact either way,
same paths). A map where the table would not pay (:func:`planner.jps_plus.worth_keeping`: mazes, random
clutter, where JPS's time is the open list, not the scans) has it dropped after the build and never
rebuilt. Such a map then gets a subgoal graph in the same job (mazes: a query 20x faster than online JPS),
kept only when a probe of queries on the map says it is faster than online JPS
(:meth:`planner.PreparedMap.build_subgoal_graph`, ``keep="if_worth"``), and never larger than the table's
share of the cache nor :data:`planner.subgoals.MAX_GRAPH_BYTES`. Both count in the prepared map's ``nbytes``,
so the worker's byte-bounded cache (``FUSION_WORKER_CACHE_BYTES``) evicts them with their map.

Where both are declined (random clutter: the search is thousands of jump points inside the octile bound's
gap), the same job builds the map's uniform landmark table (planner.landmarks: the differential heuristic
online JPS then reads, the same shortest paths with fewer jump points), kept only when the same probe says it
pays (:meth:`planner.PreparedMap.build_uniform_landmarks`, ``keep="if_worth"``) and never larger than the
table's share of the cache (2 bytes a padded cell and landmark: 17 MB for 1024x1024); answers then say
"jps_landmarks".

A costed plan (search "jps_costed", or "astar_costed" when it asked for plain A*) counts the same way towards
its prepared map's landmark table (planner.landmarks, ALT: a lower bound that cuts the costed search's
expansions, the same minimum cost), built by the same thread for the multiplier of the plan that queued it
(plans with another multiplier read it scaled, still exact), within the same share of the cache bound; answers
then say "jps_costed_landmarks" (or "astar_landmarks"), and the builds count in the same counters. The same job
first builds the costed search's own JPS+ table (:meth:`planner.PreparedMap.build_costed_jump_table`, the scans
over the open cells looked up), kept by the binary table's rule and within the same share (counted, and
declined, as a table build). Once the landmarks serve its plans and the map has served costed plans for
``hierarchy_after_s`` (``FUSION_HIERARCHY_AFTER_S``, 30 s: a map replaced every few seconds never pays for it),
a plan queues the map's costed contraction hierarchy for its multiplier (planner.hierarchy: seconds of CPU,
small maps only, within the subgoal graph's byte bound); answers then say "costed_hierarchy".

A patched version (live maps, issue 13: the worker that patched it calls :meth:`Preprocessor.derived`) waits
before its builds as long as its parent's builds took, or, where the parent finished none, as long as
``BUILD_S_PER_CELL`` (or the dearest build per cell this worker has seen) says they would take: rent before
buying. A version replaced sooner than its builds would take (a costed Milan patched every second; its builds
take about 2 s) never pays for them; one whose parent's binary table took a few milliseconds waits that long.
A queued build whose version a patch replaced, and which no plan read since, is skipped at its turn, so a
stream of versions never keeps the builder busy for builds that no plan will read. An uploaded map builds
after its second plan, as before.

What happened reaches ``/metrics`` through each answer's meta timings: :func:`annotate` adds the keys below
to the worker's reply and :data:`COUNT_KEYS` tells them from the stage timings in the API process (service/metrics.py).
"""

from __future__ import annotations

import queue
import threading
import time
import weakref
from typing import Any

#: Plans served by the online search on one prepared map before its table is built.
BUILD_AFTER_PLANS = 2
#: What a patched version expects its builds to take, seconds a cell, until a build on this worker says: about
#: what the costed JPS+ table and landmarks take here (Milan_1_1024: 2.2 s), the dearest of the builds.
BUILD_S_PER_CELL = 2e-6
#: Seconds a costed map must have served costed plans before its contraction hierarchy is built (seconds of
#: background CPU): a map replaced every few seconds (live patches) never pays for one (FUSION_HIERARCHY_AFTER_S).
HIERARCHY_AFTER_S = 30.0
#: A table may take at most this share of the worker's cache bound (16 bytes a cell: with the default 512 MiB,
#: maps up to about 2900x2900 cells); a larger map is served by online JPS only.
MAX_TABLE_SHARE = 0.25
# meta-timing keys (numbers, as the rest of the timings): builds finished since the last reply, their
# milliseconds, tables dropped as not worth keeping, and whether this plan read a table (1) or not (0); the
# same for subgoal graphs; and whether a costed plan read its map's landmark table
BUILT, BUILD_MS, DECLINED, SERVED_BY_TABLE = "preprocess_built", "preprocess_build_ms", "preprocess_declined", \
    "jps_plus"
GRAPH_BUILT, GRAPH_MS, GRAPH_DECLINED, SERVED_BY_GRAPH = "subgoals_built", "subgoals_build_ms", \
    "subgoals_declined", "subgoals"
SERVED_BY_LANDMARKS = "landmarks"
# and the uniform landmark tables of the maps where both were declined (their plans: SERVED_BY_LANDMARKS too)
MARKS_BUILT, MARKS_MS, MARKS_DECLINED = "landmarks_built", "landmarks_build_ms", "landmarks_declined"
# and the costed contraction hierarchies
HIER_BUILT, HIER_MS, HIER_DECLINED, SERVED_BY_HIERARCHY = "hierarchies_built", "hierarchies_build_ms", \
    "hierarchies_declined", "hierarchy"
_KEYS = (BUILT, BUILD_MS, DECLINED, SERVED_BY_TABLE, GRAPH_BUILT, GRAPH_MS, GRAPH_DECLINED, SERVED_BY_GRAPH,
         SERVED_BY_LANDMARKS, MARKS_BUILT, MARKS_MS, MARKS_DECLINED, HIER_BUILT, HIER_MS, HIER_DECLINED,
         SERVED_BY_HIERARCHY)
COUNT_KEYS = frozenset(_KEYS)  # the meta-timing keys that are counts, not stage timings
#: the searches that read a landmark table
_LANDMARK_SEARCHES = ("jps_costed_landmarks", "astar_landmarks", "jps_landmarks")


class Preprocessor:
    """Counts plans per prepared map and builds tables in one background thread."""

    def __init__(self, cache_bytes: int | None = None, build_after: int = BUILD_AFTER_PLANS,
                 hierarchy_after_s: float = HIERARCHY_AFTER_S, clock: Any = time.monotonic) -> None:
        self.build_after, self.hierarchy_after_s, self.clock = build_after, hierarchy_after_s, clock
        self.max_table_bytes = None if cache_bytes is None else int(cache_bytes * MAX_TABLE_SHARE)
        self.plans: weakref.WeakKeyDictionary[Any, int] = weakref.WeakKeyDictionary()
        self.costed_plans: weakref.WeakKeyDictionary[Any, int] = weakref.WeakKeyDictionary()  # landmarks
        # when each costed map served its first costed plan, and the maps whose hierarchy was queued
        self.first_costed: weakref.WeakKeyDictionary[Any, float] = weakref.WeakKeyDictionary()
        self.hierarchy_queued: weakref.WeakSet[Any] = weakref.WeakSet()
        # per map version (Grid): when it served its first and its latest plan, the seconds its builds took,
        # how long it serves plans before it queues builds (its parent's builds' seconds), when a patch replaced it
        self.first_plan: weakref.WeakKeyDictionary[Any, float] = weakref.WeakKeyDictionary()
        self.last_plan: weakref.WeakKeyDictionary[Any, float] = weakref.WeakKeyDictionary()
        self.build_s: weakref.WeakKeyDictionary[Any, float] = weakref.WeakKeyDictionary()
        self.wait_s: weakref.WeakKeyDictionary[Any, float] = weakref.WeakKeyDictionary()
        self.replaced_at: weakref.WeakKeyDictionary[Any, float] = weakref.WeakKeyDictionary()
        self.s_per_cell = BUILD_S_PER_CELL  # the dearest build finished here since, per cell
        self.jobs: queue.SimpleQueue[Any] = queue.SimpleQueue()
        self.lock = threading.Lock()
        # tables built, build ms, declined; graphs the same; uniform landmark tables the same; hierarchies
        self.unreported = [0, 0.0, 0, 0, 0.0, 0, 0, 0.0, 0, 0, 0.0, 0]
        self.thread: threading.Thread | None = None
        self.pending = 0  # jobs queued or being built (their counts not yet in ``unreported``)
        # the caller's keys of the maps whose finished builds grew them (``after_plan``'s ``key``), not yet taken
        self.grown: list[Any] = []

    def after_plan(self, grid: Any, result: Any, key: Any = None) -> None:
        """Note a successful plan; queue its prepared map's table once it has served enough online plans.
        ``key``: the caller's name for ``grid``, handed back by ``take_grown`` once a build on it finished."""
        now = self.clock()
        self.last_plan[grid] = now
        self.first_plan.setdefault(grid, now)
        if result.search_used in ("jps_costed", "astar_costed", "jps_costed_landmarks"):
            self._after_costed_plan(grid, result, key)
            return
        if result.search_used != "jps":
            return
        o = result.options
        prepared = grid.prepare(robot_radius=o.robot_radius, inflation_radius=o.inflation_radius,
                                cost_scaling_factor=o.cost_scaling_factor, allow_unknown=o.allow_unknown,
                                frame=o.frame)  # the cached one the plan used
        if prepared.jump_table_state != "absent":
            return
        from planner.jps_plus import table_nbytes

        if self.max_table_bytes is not None and table_nbytes(prepared.passable.shape) > self.max_table_bytes:
            return
        n = self.plans.get(prepared, 0) + 1
        if n <= 0:  # queued (-1): counted no further until its job ran or was skipped
            return
        self.plans[prepared] = n
        if n >= self.build_after and now - self.first_plan[grid] >= self.wait_s.get(grid, 0.0):
            self.plans[prepared] = -1
            self._queue(key, grid, weakref.ref(prepared))

    def _after_costed_plan(self, grid: Any, result: Any, key: Any) -> None:
        """The landmark counterpart of after_plan: queue the landmark table of a costed plan's prepared map,
        and once that serves plans and the map has served costed plans for ``hierarchy_after_s``, its costed
        contraction hierarchy (for the multiplier of the plan that queues it)."""
        from planner.landmarks import table_nbytes

        o = result.options
        if not o.preprocess == "use":
            return
        prepared = grid.prepare(robot_radius=o.robot_radius, inflation_radius=o.inflation_radius,
                                cost_scaling_factor=o.cost_scaling_factor, allow_unknown=o.allow_unknown,
                                frame=o.frame)
        now = self.clock()
        first = self.first_costed.setdefault(prepared, now)
        if result.search_used == "jps_costed_landmarks":  # the plans a hierarchy would serve
            if now - first >= self.hierarchy_after_s and prepared.costed_hierarchy_state == "absent" \
                    and prepared not in self.hierarchy_queued:
                self.hierarchy_queued.add(prepared)
                self._queue(key, grid, _CostedJob(weakref.ref(prepared), float(o.cost_travel_multiplier),
                                                  hierarchy=True))
            return
        if prepared.landmark_table is not None:
            return
        if self.max_table_bytes is not None and table_nbytes(prepared.passable.shape) > self.max_table_bytes:
            return
        n = self.costed_plans.get(prepared, 0) + 1
        if n <= 0:  # queued (-1): counted no further until its job ran or was skipped
            return
        self.costed_plans[prepared] = n
        if n >= self.build_after and now - self.first_plan[grid] >= self.wait_s.get(grid, 0.0):
            self.costed_plans[prepared] = -1
            self._queue(key, grid, _CostedJob(weakref.ref(prepared), float(o.cost_travel_multiplier)))

    def derived(self, parent: Any, child: Any) -> None:
        """A patch made ``child`` from ``parent``: the child waits as long as the parent's builds took (where
        the parent has none finished: as long as the dearest build per cell seen here would take on it) before
        it queues its own, and the parent's queued builds are skipped unless it serves a plan again."""
        self.replaced_at[parent] = self.clock()
        built = self.build_s.get(parent)
        self.wait_s[child] = built if built is not None else self.s_per_cell * child.width * child.height

    def _queue(self, key: Any, grid: Any, job: Any) -> None:
        self._start()
        with self.lock:
            self.pending += 1
        self.jobs.put((key, weakref.ref(grid), job))  # a map evicted before its turn is skipped

    def _replaced(self, grid: Any) -> bool:
        """A patch replaced this version and no plan has read it since."""
        at = self.replaced_at.get(grid)
        return at is not None and self.last_plan.get(grid, 0.0) <= at

    def _start(self) -> None:
        if self.thread is None:
            self.thread = threading.Thread(target=self._run, name="preprocess", daemon=True)
            self.thread.start()

    def _run(self) -> None:
        warm_up_builders()  # before the first build, so no plan on what it builds compiles a kernel
        while True:
            key, grid_ref, job = self.jobs.get()
            prepared, grid = job(), grid_ref()
            if prepared is None or grid is None or self._replaced(grid):
                if prepared is not None:  # a plan on it again counts afresh towards a build
                    for counts in (self.plans, self.costed_plans):
                        counts.pop(prepared, None)
                    self.hierarchy_queued.discard(prepared)
                del prepared, grid
                with self.lock:
                    self.pending -= 1
                continue
            started = time.perf_counter()
            costed = isinstance(job, _CostedJob)
            if costed and job.hierarchy:
                seconds = prepared.build_costed_hierarchy(job.multiplier, max_bytes=self._graph_bytes())
                with self.lock:
                    self.unreported[9] += 1
                    self.unreported[10] += seconds * 1000.0
                    self.unreported[11] += prepared.costed_hierarchy_state == "declined"
            elif costed:
                if self._table_fits(prepared):  # first the costed search's own JPS+ table, where it pays
                    seconds = prepared.build_costed_jump_table(keep="if_worth")
                    with self.lock:
                        self.unreported[0] += 1
                        self.unreported[1] += seconds * 1000.0
                        self.unreported[2] += prepared.costed_jump_table is None
                seconds = prepared.build_landmarks(job.multiplier)
                with self.lock:
                    self.unreported[0] += 1
                    self.unreported[1] += seconds * 1000.0
            else:
                seconds = prepared.build_jump_table(keep="if_worth")
                with self.lock:
                    self.unreported[0] += 1
                    self.unreported[1] += seconds * 1000.0
                    self.unreported[2] += prepared.jump_table_state == "declined"
            if not costed and prepared.jump_table_state == "declined":
                seconds = prepared.build_subgoal_graph(keep="if_worth", max_bytes=self._graph_bytes())
                with self.lock:
                    self.unreported[3] += 1
                    self.unreported[4] += seconds * 1000.0
                    self.unreported[5] += prepared.subgoal_graph_state == "declined"
                if prepared.subgoal_graph_state == "declined" and self._uniform_fits(prepared):
                    seconds = prepared.build_uniform_landmarks(keep="if_worth")
                    with self.lock:
                        self.unreported[6] += 1
                        self.unreported[7] += seconds * 1000.0
                        self.unreported[8] += prepared.landmark_table_state == "declined"
            took = time.perf_counter() - started
            self.build_s[grid] = self.build_s.get(grid, 0.0) + took
            self.s_per_cell = max(self.s_per_cell, took / (grid.width * grid.height))
            del prepared, grid
            with self.lock:
                self.pending -= 1
                if key is not None:
                    self.grown.append(key)

    def take_grown(self) -> list[Any]:
        """The keys of the maps that finished builds grew since the last call (repeats possible)."""
        with self.lock:
            grown, self.grown = self.grown, []
        return grown

    def _table_fits(self, prepared: Any) -> bool:
        from planner.jps_plus import table_nbytes

        return self.max_table_bytes is None or table_nbytes(prepared.passable.shape) <= self.max_table_bytes

    def _uniform_fits(self, prepared: Any) -> bool:
        from planner.landmarks import uniform_table_nbytes

        return self.max_table_bytes is None or uniform_table_nbytes(prepared.passable.shape) <= self.max_table_bytes

    def _graph_bytes(self) -> int:
        from planner.subgoals import MAX_GRAPH_BYTES

        return MAX_GRAPH_BYTES if self.max_table_bytes is None else min(MAX_GRAPH_BYTES, self.max_table_bytes)

    def wait_idle(self, timeout: float = 10.0) -> bool:
        """For tests: wait until the queue is empty and no build runs (polling)."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if not self.pending:
                return True
            time.sleep(0.01)
        return False

    def take_counts(self) -> dict[str, float]:
        """The builds finished since the last call, as the preprocessing keys of a reply's timings (empty: none)."""
        with self.lock:
            built, ms, declined, graphs, graph_ms, graphs_declined, marks, marks_ms, marks_declined, \
                hierarchies, hierarchy_ms, hierarchies_declined = self.unreported
            self.unreported = [0, 0.0, 0, 0, 0.0, 0, 0, 0.0, 0, 0, 0.0, 0]
        counts: dict[str, float] = {}
        if built:
            counts.update({BUILT: float(built), BUILD_MS: ms, DECLINED: float(declined)})
        if graphs:
            counts.update({GRAPH_BUILT: float(graphs), GRAPH_MS: graph_ms, GRAPH_DECLINED: float(graphs_declined)})
        if marks:
            counts.update({MARKS_BUILT: float(marks), MARKS_MS: marks_ms, MARKS_DECLINED: float(marks_declined)})
        if hierarchies:
            counts.update({HIER_BUILT: float(hierarchies), HIER_MS: hierarchy_ms,
                           HIER_DECLINED: float(hierarchies_declined)})
        return counts

    def news(self) -> bool:
        """Builds are queued or running, or finished ones are not reported yet (``take_grown``, ``take_counts``)."""
        with self.lock:
            return bool(self.pending or self.grown or any(self.unreported))

    def annotate(self, meta: Any, result: Any) -> Any:
        """The reply's meta with this plan's search and the builds finished since the last reply, added to its
        timings (the meta is the plan's own, just made: a copy would cost more than the rest of this)."""
        extra = {SERVED_BY_TABLE: 1.0 if result.search_used == "jps+" else 0.0,
                 SERVED_BY_GRAPH: 1.0 if result.search_used == "subgoals" else 0.0,
                 SERVED_BY_HIERARCHY: 1.0 if result.search_used == "costed_hierarchy" else 0.0,
                 SERVED_BY_LANDMARKS: 1.0 if result.search_used in _LANDMARK_SEARCHES else 0.0,
                 **self.take_counts()}
        meta.timings.update(extra)
        return meta


class _CostedJob:
    """A queued costed build: the prepared map (weakly: an evicted map is skipped), its multiplier, and which
    build: its costed JPS+ table and landmarks, or its costed hierarchy."""

    def __init__(self, ref: weakref.ref, multiplier: float, hierarchy: bool = False) -> None:
        self.ref, self.multiplier, self.hierarchy = ref, multiplier, hierarchy

    def __call__(self) -> Any:
        return self.ref()


def warm_up_builders() -> None:
    """Load (or compile) the kernels of every build and of the searches on what they build."""
    import numpy as np

    import planner

    grid = planner.Grid.from_free(np.ones((8, 8), dtype=bool))
    planner.plan(grid, (0, 0), (7, 5), preprocess="build", smoothing="none")
    maze = np.ones((8, 8), dtype=bool)
    maze[1:7, 3] = False
    prepared = planner.Grid.from_free(maze).prepare()
    prepared.build_subgoal_graph()  # and the subgoal graph's, build and query
    planner.astar(prepared, (0, 0), (7, 7))
    planner.plan(grid, (0, 0), (7, 5), preprocess="build", smoothing="none", inflation_radius=3.0,
                 cost_travel_multiplier=1.0)  # the landmark kernels
    costed = planner.Grid.from_free(maze).prepare(inflation_radius=3.0)
    costed.build_costed_hierarchy(1.0)  # and the costed hierarchy's, build and query
    planner.astar(costed, (0, 0), (7, 7), cost_travel_multiplier=1.0)
    tabled = planner.Grid.from_free(maze).prepare(inflation_radius=2.0)
    tabled.build_costed_jump_table()  # kept whatever it is worth: costed JPS on a table, with landmarks
    tabled.build_landmarks(1.0)
    planner.astar(tabled, (0, 0), (7, 7), cost_travel_multiplier=1.0)
