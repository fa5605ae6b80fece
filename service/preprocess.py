"""Per-map preprocessing in the worker: JPS+ tables built in a background thread (planner.jps_plus).

A prepared map (one map, one robot radius and cost model) gets its table once it has served
``BUILD_AFTER_PLANS`` plans by the online search: a map planned on once is not worth 16 bytes a cell. The
build runs in one daemon thread of the worker (the kernel releases the GIL), so no request waits for it:
until the table is ready plans run on online JPS, and the first plan after it reads it (exact either way,
same paths). A map where the table would not pay (:func:`planner.jps_plus.worth_keeping`: mazes, random
clutter, where JPS's time is the open list, not the scans) has it dropped after the build and never
rebuilt. The table counts in the prepared map's ``nbytes``, so the worker's byte-bounded cache
(``FUSION_WORKER_CACHE_BYTES``) evicts it with its map.

A costed plan (search "astar_costed") counts the same way towards its prepared map's landmark table
(planner.landmarks, ALT: a lower bound that cuts the costed search's expansions, the same minimum cost),
built by the same thread for the multiplier of the plan that queued it (plans with another multiplier read it
scaled, still exact), within the same share of the cache bound; answers then say "astar_landmarks", and the
builds count in the same counters.

What happened reaches ``/metrics`` through each answer's meta timings: :func:`annotate` adds the keys below
to the worker's reply and :func:`pop_counts` takes them out again in the API process (service/metrics.py).
"""

from __future__ import annotations

import queue
import threading
import weakref
from dataclasses import replace
from typing import Any

#: Plans served by the online search on one prepared map before its table is built.
BUILD_AFTER_PLANS = 2
#: A table may take at most this share of the worker's cache bound (16 bytes a cell: with the default 512 MiB,
#: maps up to about 2900x2900 cells); a larger map is served by online JPS only.
MAX_TABLE_SHARE = 0.25
# meta-timing keys (numbers, as the rest of the timings): builds finished since the last reply, their
# milliseconds, tables dropped as not worth keeping, and whether this plan read a table (1) or not (0)
BUILT, BUILD_MS, DECLINED, SERVED_BY_TABLE = "preprocess_built", "preprocess_build_ms", "preprocess_declined", \
    "jps_plus"
_KEYS = (BUILT, BUILD_MS, DECLINED, SERVED_BY_TABLE)


class Preprocessor:
    """Counts plans per prepared map and builds tables in one background thread."""

    def __init__(self, cache_bytes: int | None = None, build_after: int = BUILD_AFTER_PLANS) -> None:
        self.build_after = build_after
        self.max_table_bytes = None if cache_bytes is None else int(cache_bytes * MAX_TABLE_SHARE)
        self.plans: weakref.WeakKeyDictionary[Any, int] = weakref.WeakKeyDictionary()
        self.costed_plans: weakref.WeakKeyDictionary[Any, int] = weakref.WeakKeyDictionary()  # landmarks
        self.jobs: queue.SimpleQueue[Any] = queue.SimpleQueue()
        self.lock = threading.Lock()
        self.unreported = [0, 0.0, 0]  # built, build ms, declined
        self.thread: threading.Thread | None = None

    def after_plan(self, grid: Any, result: Any) -> None:
        """Note a successful plan; queue its prepared map's table once it has served enough online plans."""
        if result.search_used == "astar_costed":
            self._after_costed_plan(grid, result)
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
        self.plans[prepared] = n
        if n == self.build_after:
            self._start()
            self.jobs.put(weakref.ref(prepared))  # a map evicted before its turn is skipped

    def _after_costed_plan(self, grid: Any, result: Any) -> None:
        """The landmark counterpart of after_plan: queue the landmark table of a costed plan's prepared map."""
        from planner.landmarks import table_nbytes

        o = result.options
        prepared = grid.prepare(robot_radius=o.robot_radius, inflation_radius=o.inflation_radius,
                                cost_scaling_factor=o.cost_scaling_factor, allow_unknown=o.allow_unknown,
                                frame=o.frame)
        if prepared.landmark_table is not None or not o.preprocess == "use":
            return
        if self.max_table_bytes is not None and table_nbytes(prepared.passable.shape) > self.max_table_bytes:
            return
        n = self.costed_plans.get(prepared, 0) + 1
        self.costed_plans[prepared] = n
        if n == self.build_after:
            self._start()
            self.jobs.put(_LandmarkJob(weakref.ref(prepared), float(o.cost_travel_multiplier)))

    def _start(self) -> None:
        if self.thread is None:
            self.thread = threading.Thread(target=self._run, name="preprocess", daemon=True)
            self.thread.start()

    def _run(self) -> None:
        _warm_up()  # load the JPS+ kernels here, so no request pays for it when it first reads a table
        while True:
            job = self.jobs.get()
            prepared = job()
            if prepared is None:
                continue
            if isinstance(job, _LandmarkJob):
                seconds = prepared.build_landmarks(job.multiplier)
            else:
                seconds = prepared.build_jump_table(keep="if_worth")
            with self.lock:
                self.unreported[0] += 1
                self.unreported[1] += seconds * 1000.0
                self.unreported[2] += prepared.jump_table_state == "declined"
            del prepared

    def wait_idle(self, timeout: float = 10.0) -> bool:
        """For tests: wait until the queue is empty and no build runs (polling)."""
        import time

        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if self.jobs.empty() and all(p.jump_table_state != "absent" for p, n in list(self.plans.items())
                                         if n >= self.build_after) and \
                    all(p.landmark_table is not None for p, n in list(self.costed_plans.items())
                        if n >= self.build_after):
                return True
            time.sleep(0.01)
        return False

    def annotate(self, meta: Any, result: Any) -> Any:
        """The reply's meta with this plan's search and the builds finished since the last reply."""
        with self.lock:
            built, ms, declined = self.unreported
            self.unreported = [0, 0.0, 0]
        extra = {SERVED_BY_TABLE: 1.0 if result.search_used == "jps+" else 0.0}
        if built:
            extra.update({BUILT: float(built), BUILD_MS: ms, DECLINED: float(declined)})
        return replace(meta, timings={**meta.timings, **extra})


class _LandmarkJob:
    """A queued landmark build: the prepared map (weakly: an evicted map is skipped) and its multiplier."""

    def __init__(self, ref: weakref.ref, multiplier: float) -> None:
        self.ref, self.multiplier = ref, multiplier

    def __call__(self) -> Any:
        return self.ref()


def pop_counts(timings: dict[str, float]) -> tuple[dict[str, float], dict[str, float]]:
    """Split a reply's meta timings into (the stage timings, the preprocessing counts)."""
    counts = {key: timings[key] for key in _KEYS if key in timings}
    return {k: v for k, v in timings.items() if k not in counts}, counts


def _warm_up() -> None:
    import numpy as np

    import planner

    grid = planner.Grid.from_free(np.ones((8, 8), dtype=bool))
    planner.plan(grid, (0, 0), (7, 5), preprocess="build", smoothing="none")
    planner.plan(grid, (0, 0), (7, 5), preprocess="build", smoothing="none", inflation_radius=3.0,
                 cost_travel_multiplier=1.0)  # the landmark kernels
