"""The worker pool: N long-lived planner processes, one task at a time each, driven from the event loop.

Design (docs/service.md, "Worker pool"):
- each worker has its own duplex pipe; the loop watches the pipe with ``add_reader`` (no threads, no
  executor), so a reply or the EOF of a dead worker wakes the loop directly;
- a request takes an idle worker (preferring one that already holds its map) or waits in a bounded queue;
  past ``backlog`` waiters it fails at once with ``Overloaded`` (503);
- the remaining time to the request's deadline is the planner's ``timeout_s``, so the search stops itself;
  a worker still busy ``kill_grace_s`` after the deadline is killed and replaced;
- a worker that dies (crash, OOM kill, SIGKILL) fails only its own task (``WorkerCrashed``) and is
  replaced in the same slot; the other workers keep serving.
- the main process sends a map's packed occupancy only to a worker that does not hold it yet: each
  reply lists what the worker's LRU evicted, so the main process knows every worker's maps exactly.
"""

from __future__ import annotations

import asyncio
import logging
import multiprocessing
import os
import signal
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from multiprocessing.connection import Connection
from typing import Any

from . import _worker
from .store import StoredMap

log = logging.getLogger("service.pool")


class PoolError(Exception):
    pass


class Overloaded(PoolError):
    """Every worker is busy and the backlog is full."""


class DeadlineExceeded(PoolError):
    """The request's deadline passed (waiting for a worker or planning)."""


class WorkerCrashed(PoolError):
    """The worker running this task died."""


class PoolClosed(PoolError):
    pass


@dataclass(eq=False)
class _Slot:
    index: int
    proc: Any = None
    conn: Connection | None = None
    pid: int | None = None
    ready: bool = False
    maps: set[str] = field(default_factory=set)
    task_map: str | None = None
    future: asyncio.Future[dict[str, Any]] | None = None
    cache_bytes: int = 0
    early_deaths: int = 0  # deaths before warming up, in a row: backs off a crash loop


class WorkerPool:
    def __init__(self, size: int, *, backlog: int, kill_grace_s: float, worker_cache_bytes: int,
                 max_pixels: int, start_method: str = "spawn",
                 on_change: Callable[[WorkerPool], None] | None = None) -> None:
        self.size, self.backlog, self.kill_grace_s = size, backlog, kill_grace_s
        self.worker_cache_bytes, self.max_pixels = worker_cache_bytes, max_pixels
        self._ctx = multiprocessing.get_context(start_method)
        self._slots = [_Slot(i) for i in range(size)]
        self._idle: list[_Slot] = []
        self._waiters: deque[asyncio.Future[_Slot]] = deque()
        self._loop: asyncio.AbstractEventLoop | None = None
        self._all_ready: asyncio.Event | None = None
        self._closing = False
        self.restarts = 0
        self._on_change = on_change or (lambda pool: None)

    # ---- state, for /readyz, /metrics and the debug endpoint
    @property
    def ready(self) -> bool:
        return self._all_ready is not None and self._all_ready.is_set()

    @property
    def workers_ready(self) -> int:
        return sum(s.ready for s in self._slots)

    @property
    def queue_depth(self) -> int:
        return sum(not f.done() for f in self._waiters)

    @property
    def busy(self) -> int:
        return sum(s.ready and s.future is not None for s in self._slots)

    @property
    def cache_bytes(self) -> list[int]:
        return [s.cache_bytes for s in self._slots]

    def pids(self) -> list[int | None]:
        return [s.pid for s in self._slots]

    def busy_slots(self) -> list[bool]:
        return [s.future is not None for s in self._slots]

    # ---- lifecycle
    async def start(self) -> None:
        """Start every worker and wait until each has warmed up its kernels."""
        self._loop = asyncio.get_running_loop()
        self._all_ready = asyncio.Event()
        # Children inherit the environment: OpenCV reads its pixel limit from it before any decode.
        os.environ["OPENCV_IO_MAX_IMAGE_PIXELS"] = str(self.max_pixels)
        for slot in self._slots:
            self._spawn(slot)
        await self._all_ready.wait()

    def _spawn(self, slot: _Slot) -> None:
        parent, child = self._ctx.Pipe(duplex=True)
        proc = self._ctx.Process(target=_worker.main, args=(child, self.worker_cache_bytes, self.max_pixels),
                                 name=f"fusion-worker-{slot.index}", daemon=True)
        proc.start()
        child.close()  # only the worker holds its end, so its death reads as EOF here
        slot.proc, slot.conn, slot.pid, slot.ready = proc, parent, proc.pid, False
        slot.maps, slot.future, slot.task_map, slot.cache_bytes = set(), None, None, 0
        assert self._loop is not None
        self._loop.add_reader(parent.fileno(), self._on_readable, slot, parent)
        # uvloop's add_reader makes the fd non-blocking; then recv() of a reply that has not fully arrived
        # raises BlockingIOError mid-message (and looked like a dead worker). Readiness still comes from the
        # loop; once a reply starts arriving, reading the rest of it blocks only for that message.
        os.set_blocking(parent.fileno(), True)

    async def close(self) -> None:
        self._closing = True
        for fut in self._waiters:
            if not fut.done():
                fut.set_exception(PoolClosed("the service is shutting down"))
        for slot in self._slots:
            self._detach(slot)
            if slot.future is not None and not slot.future.done():
                slot.future.set_exception(PoolClosed("the service is shutting down"))
            if slot.proc is not None and slot.proc.is_alive():
                slot.proc.terminate()
        for slot in self._slots:
            if slot.proc is not None:
                await asyncio.to_thread(slot.proc.join, 2.0)
                if slot.proc.is_alive():
                    slot.proc.kill()

    def _detach(self, slot: _Slot) -> None:
        if slot.conn is not None:
            assert self._loop is not None
            self._loop.remove_reader(slot.conn.fileno())
            slot.conn.close()
            slot.conn = None

    # ---- pipe events
    def _on_readable(self, slot: _Slot, conn: Connection) -> None:
        if slot.conn is not conn:  # a stale callback for a replaced worker
            return
        try:
            msg = conn.recv()
        except (EOFError, OSError):
            self._on_dead(slot)
            return
        if isinstance(msg, tuple) and msg[0] == "ready":
            slot.ready, slot.early_deaths = True, 0
            if self._all_ready is not None and all(s.ready for s in self._slots):
                self._all_ready.set()
            self._release(slot)
            return
        if "evicted" in msg and slot.task_map is not None:
            slot.maps.add(slot.task_map)
            slot.maps.difference_update(msg["evicted"])
            slot.cache_bytes = msg["cache_bytes"]
        fut, slot.future, slot.task_map = slot.future, None, None
        if fut is not None and not fut.done():
            fut.set_result(msg)
        if "need_map" not in msg:
            self._release(slot)
        else:
            slot.future = fut  # stays busy: run() resends the task with the map

    def _on_dead(self, slot: _Slot) -> None:
        pid = slot.pid
        self._detach(slot)
        if slot in self._idle:
            self._idle.remove(slot)
        fut, slot.future = slot.future, None
        if not slot.ready:
            slot.early_deaths += 1
        slot.ready = False
        if fut is not None and not fut.done():
            fut.set_exception(WorkerCrashed(f"worker {slot.index} (pid {pid}) died while planning"))
        if slot.proc is not None:
            slot.proc.join(0)
        if self._closing:
            return
        self.restarts += 1
        delay = 0.0 if not slot.early_deaths else min(30.0, 0.5 * 2 ** (slot.early_deaths - 1))
        log.warning("worker %d (pid %s) exited with %s; starting a replacement in %.1f s", slot.index, pid,
                    slot.proc.exitcode if slot.proc is not None else None, delay)
        assert self._loop is not None
        self._loop.call_later(delay, self._respawn, slot)
        self._on_change(self)

    def _respawn(self, slot: _Slot) -> None:
        if not self._closing and slot.conn is None:
            self._spawn(slot)

    # ---- scheduling
    def _release(self, slot: _Slot) -> None:
        while self._waiters:
            fut = self._waiters.popleft()
            if not fut.done():
                fut.set_result(slot)
                self._on_change(self)
                return
        self._idle.append(slot)
        self._on_change(self)

    async def _acquire(self, map_id: str, deadline: float) -> _Slot:
        if self._closing:
            raise PoolClosed("the service is shutting down")
        if self._idle:
            # most recently used first: its process and CPU caches are warm (LIFO beats round robin on latency)
            slot = next((s for s in reversed(self._idle) if map_id in s.maps), self._idle[-1])
            self._idle.remove(slot)
            return slot
        if self.queue_depth >= self.backlog:
            raise Overloaded(f"all {self.size} workers are busy and {self.queue_depth} plans are waiting "
                             f"(backlog={self.backlog})")
        assert self._loop is not None
        fut: asyncio.Future[_Slot] = self._loop.create_future()
        self._waiters.append(fut)
        self._on_change(self)
        try:
            return await asyncio.wait_for(fut, deadline - self._loop.time())
        except (asyncio.TimeoutError, asyncio.CancelledError) as exc:
            if fut.done() and not fut.cancelled() and fut.exception() is None:
                self._release(fut.result())  # handed a worker just as we gave up: pass it on
            if isinstance(exc, asyncio.TimeoutError):
                raise DeadlineExceeded("the deadline passed while waiting for a free worker") from None
            raise
        finally:
            try:
                self._waiters.remove(fut)
            except ValueError:
                pass
            self._on_change(self)

    async def run(self, task: dict[str, Any], stored: StoredMap, deadline: float, *,
                  answer_grace_s: float = 0.0) -> dict[str, Any]:
        """Run ``task`` on a worker by ``deadline`` (loop time); the reply is ``{"results": [...], ...}``.

        ``answer_grace_s`` lets a batch wait a little past the deadline for the per-item timeouts the
        worker reports itself.
        """
        assert self._loop is not None
        slot = await self._acquire(stored.map_id, deadline)
        # the worker's clock is time.monotonic(); the loop's (uvloop's, say) may have another origin
        task = {**task, "map_id": stored.map_id, "deadline": time.monotonic() + deadline - self._loop.time()}
        fut = self._send(slot, task, stored)
        reply = await self._wait(slot, fut, deadline + answer_grace_s)
        if reply.get("need_map"):  # only if our view of the worker's cache was stale
            slot.maps.discard(stored.map_id)
            fut = self._send(slot, task, stored)
            reply = await self._wait(slot, fut, deadline + answer_grace_s)
        return reply

    def _send(self, slot: _Slot, task: dict[str, Any], stored: StoredMap) -> asyncio.Future[dict[str, Any]]:
        assert self._loop is not None and slot.conn is not None
        has_map = stored.map_id in slot.maps
        task["map"] = None if has_map else (stored.packed, stored.width, stored.height, stored.resolution,
                                            stored.origin)
        fut: asyncio.Future[dict[str, Any]] = self._loop.create_future()
        # nobody may be waiting when a worker dies after a 504: keep asyncio quiet about it
        fut.add_done_callback(lambda f: None if f.cancelled() else f.exception())
        slot.future, slot.task_map = fut, stored.map_id
        try:
            slot.conn.send(task)
        except (BrokenPipeError, OSError):
            self._on_dead(slot)
        return fut

    async def _wait(self, slot: _Slot, fut: asyncio.Future[dict[str, Any]], deadline: float) -> dict[str, Any]:
        assert self._loop is not None
        try:
            return await asyncio.wait_for(asyncio.shield(fut), max(0.0, deadline - self._loop.time()))
        except asyncio.TimeoutError:
            self._loop.create_task(self._reap(slot, fut))
            raise DeadlineExceeded("the deadline passed while planning") from None

    async def _reap(self, slot: _Slot, fut: asyncio.Future[dict[str, Any]]) -> None:
        """After a 504: give the worker ``kill_grace_s`` to stop by itself, else kill it (it is replaced)."""
        try:
            await asyncio.wait_for(asyncio.shield(fut), self.kill_grace_s)
        except asyncio.TimeoutError:
            if slot.future is fut and slot.pid is not None:
                log.warning("worker %d (pid %d) overran its deadline by %.1f s: killing it", slot.index,
                            slot.pid, self.kill_grace_s)
                try:
                    os.kill(slot.pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
        except PoolError:
            pass
