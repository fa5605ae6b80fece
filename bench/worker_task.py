"""A worker's CPU per plan task, the worker alone (issue 14 target 2b): AR0500SR .scen queries replayed as the
pool sends them.

    python bench/worker_task.py                      # a real worker process over a pipe, CPU from /proc
    python bench/worker_task.py --replay             # in-process: thread CPU of recv, handle - plan, reply, send
    python bench/worker_task.py --profile            # the same and a cProfile of it
    PYTHONPATH=/work/main python bench/worker_task.py --replay     # another checkout's service (A/B)
    python bench/worker_task.py --versions 400       # with 400 patched versions of the map cached first

The real-process mode starts ``service._worker.main`` as the pool does (spawn, a pipe, the cancel ring), sends
one pickled ``Task`` at a time and reads its reply with ``read_message``, and reports the worker's CPU per task
(utime + stime from /proc/PID/stat) beside the mean plan time the replies carry (``run_time_ms``): the
difference is the worker's overhead per task. No HTTP, no API process: what the worker does alone.
"""

from __future__ import annotations

import argparse
import cProfile
import multiprocessing
import os
import pickle
import pstats
import statistics
import sys
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
if os.environ.get("PYTHONPATH"):  # an A/B against another checkout: its planner and service, this script
    sys.path.insert(0, os.environ["PYTHONPATH"].split(os.pathsep)[0])
from bench._report import require_data  # noqa: E402
from bench._wrk import scen_queries  # noqa: E402

TICKS = os.sysconf("SC_CLK_TCK")
WINDOW = 3  # tasks in the worker's pipe at once (--window)


def _times(pid: int, tid: int | None = None) -> tuple[float, float]:
    """(utime, stime) in seconds of a process (or of one of its threads)."""
    stat = Path(f"/proc/{pid}/stat" if tid is None else f"/proc/{pid}/task/{tid}/stat")
    fields = stat.read_text().rsplit(")", 1)[1].split()
    return int(fields[11]) / TICKS, int(fields[12]) / TICKS


def _cpu_s(pid: int, tid: int | None = None) -> float:
    return sum(_times(pid, tid))


def _tasks(data: Path, n: int) -> tuple[list, object]:
    import numpy as np

    import planner
    from service.protocol import Limits, MapPayload, Task

    grid = planner.load_map(data / "AR0500SR.map")
    packed = np.packbits(np.asarray(grid.free), axis=None).tobytes()
    payload = MapPayload(packed, grid.width, grid.height, None, None, None)
    qs = scen_queries(data, "AR0500SR")
    limits = Limits(max_waypoints=100_000, max_points=1_000_000, max_render_pixels=16_000_000)
    tasks = []
    for i in range(n):
        s, g = qs[i % len(qs)]
        query = ([float(v) for v in s], [float(v) for v in g])  # as pydantic gives them (Pose: list[float])
        tasks.append(Task(seq=i, op="plan", cache_key="m" * 32, queries=[query], options={},
                          deadline=time.monotonic() + 3600, grid_path=False, scale=None, limits=limits))
    return tasks, payload


def _settle(pid: int, timeout_s: float = 60.0) -> None:
    """Wait until the worker's background builder is done (its CPU still for a second)."""
    end, last = time.monotonic() + timeout_s, -1.0
    while time.monotonic() < end:
        now = _cpu_s(pid)
        if now == last:
            return
        last = now
        time.sleep(1.0)


def _switches(pid: int) -> int:
    """Voluntary context switches of the worker's threads so far: how often it blocked."""
    total = 0
    for tid in os.listdir(f"/proc/{pid}/task"):
        for line in Path(f"/proc/{pid}/task/{tid}/status").read_text().splitlines():
            if line.startswith("voluntary_ctxt_switches"):
                total += int(line.split(":")[1])
    return total


def _threads(pid: int) -> dict[int, float]:
    return {int(t): _cpu_s(pid, int(t)) for t in os.listdir(f"/proc/{pid}/task")}


def _versions(parent: Any, data: Path, count: int) -> None:
    """``count`` versions of the map made by patch tasks (one blocked cell each, as a live map's updates),
    each planned on twice as a navigator would (the second queues its JPS+ table): all cached in the worker."""
    import numpy as np

    import planner
    from service.protocol import Limits, Task

    grid = planner.load_map(data / "AR0500SR.map")
    ys, xs = np.nonzero(np.asarray(grid.free))
    s, g = scen_queries(data, "AR0500SR")[0]
    query = ([float(v) for v in s], [float(v) for v in g])
    for i in range(count):
        j = (i * 7919) % len(xs)
        patches = [{"op": "block", "cells": [[int(xs[j]), int(ys[j])]]}]
        child = planner.patch_grid(grid, patches).grid.map_id
        tasks = [Task(seq=-1, op="patch", cache_key="m" * 32, queries=[], options={"patches": patches},
                      deadline=time.monotonic() + 3600, limits=Limits())]
        tasks += [Task(seq=-1, op="plan", cache_key=child, queries=[query], options={},
                       deadline=time.monotonic() + 3600, limits=Limits())] * 2
        for t in tasks:
            parent.send_bytes(pickle.dumps(t, pickle.HIGHEST_PROTOCOL))
            _reply(parent)


def _reply(conn: Any) -> Any:
    """The next task's reply from a worker's pipe, past the reports an idle worker sends between tasks when a
    background build finished (``service.protocol.Status``)."""
    from service.protocol import Status, read_message

    while True:
        message, _ = read_message(conn.recv_bytes())
        if not isinstance(message, Status):
            return message


def real(data: Path, n: int, rounds: int, window: int, settle: bool = True, warm: int = 400,
         versions: int = 0) -> tuple[float, float]:
    """A real worker process fed ``n`` tasks ``rounds`` times, ``window`` of them in its pipe at once: the
    medians of its CPU per task and of that minus the plan time its replies report (ms). ``versions``:
    patched versions of the map cached in the worker first (see ``_versions``)."""
    from service import _worker

    ctx = multiprocessing.get_context("spawn")
    try:  # the pool's pipes (an older checkout: its one duplex socket pair)
        from service.pool import _pipes
    except ImportError:
        parent, child = ctx.Pipe(duplex=True)
    else:
        parent, child = _pipes(ctx)
    cancel = ctx.RawArray("q", 4)
    for i in range(len(cancel)):
        cancel[i] = -1
    proc = ctx.Process(target=_worker.main, args=(child, 512 * 2**20, 256 * 2**20, cancel), daemon=True)
    proc.start()
    child.close()
    try:
        parent.recv_bytes()  # Ready
        tasks, payload = _tasks(data, n)
        tasks[0].map = payload
        for t in tasks[: min(n, warm)]:  # warm: the map decoded, its field and JPS+ table built
            parent.send_bytes(pickle.dumps(t, pickle.HIGHEST_PROTOCOL))
            _reply(parent)
        if versions:
            _versions(parent, data, versions)
        if not settle:
            time.sleep(1.0)
        else:
            _settle(proc.pid)
        threads0 = _threads(proc.pid)
        per_task, overhead = [], []
        times0, switches0 = _times(proc.pid), _switches(proc.pid)
        for _ in range(rounds):
            plan_ms = 0.0
            c0 = _cpu_s(proc.pid)
            # a few tasks in the pipe, so the worker never waits for the next (waking a halted core costs
            # more than the overhead measured here, see docs/benchmarks.md)
            for t in tasks[:window]:
                parent.send_bytes(pickle.dumps(t, pickle.HIGHEST_PROTOCOL))
            for t in [*tasks[window:], *[None] * window]:
                plan_ms += _reply(parent).items[0].run_time_ms
                if t is not None:
                    parent.send_bytes(pickle.dumps(t, pickle.HIGHEST_PROTOCOL))
            cpu_ms = (_cpu_s(proc.pid) - c0) * 1000 / n
            per_task.append(cpu_ms)
            overhead.append(cpu_ms - plan_ms / n)
            print(f"worker CPU {cpu_ms:.3f} ms/task, plan {plan_ms / n:.3f} ms, overhead {cpu_ms - plan_ms / n:.3f}",
                  flush=True)
        times1 = _times(proc.pid)
        user, system = ((b - a) * 1000 / (n * rounds) for a, b in zip(times0, times1))
        blocks = (_switches(proc.pid) - switches0) / (n * rounds)
        print(f"of which user {user:.3f} ms/task, system {system:.3f} ms/task; {blocks:.2f} blocking waits a task")
        threads1 = _threads(proc.pid)
        print("CPU s of each worker thread during the rounds: "
              + ", ".join(f"{threads1[t] - threads0.get(t, 0.0):.2f}" for t in sorted(threads1)))
        print(f"median of {rounds}: CPU {statistics.median(per_task):.3f} ms/task, "
              f"overhead {statistics.median(overhead):.3f} ms/task (load {os.getloadavg()[0]:.2f})")
        return statistics.median(per_task), statistics.median(overhead)
    finally:
        parent.send_bytes(pickle.dumps(None))
        proc.join(5)
        if proc.is_alive():
            proc.kill()


def replay(data: Path, n: int, rounds: int, with_profile: bool = False, settle_s: float = 3.0) -> dict[str, float]:
    """In one process, the worker's side of each task's pipe round trip, timed with the thread's CPU clock:
    reading and unpickling the Task, ``handle`` without ``planner.plan``, the reply's messages, the write."""
    import planner
    from service import _worker
    from service.protocol import read_message, reply_messages

    print(f"service from {_worker.__file__}")
    _worker.warm_up()
    worker = _worker._Worker(512 * 2**20, multiprocessing.RawArray("q", [-1] * 4))
    plan_cpu = [0.0]
    real_plan = planner.plan

    def timed_plan(*args: object, **kwargs: object) -> object:
        t = time.thread_time()
        try:
            return real_plan(*args, **kwargs)
        finally:
            plan_cpu[0] += time.thread_time() - t

    worker.planner = type("P", (), {**{k: getattr(planner, k) for k in dir(planner) if not k.startswith("__")},
                                    "plan": staticmethod(timed_plan)})
    api, conn = multiprocessing.Pipe(duplex=True)  # both ends here: a message must fit the pipe's buffer (the
    # first task carries AR0500SR's 32 KB of packed cells)
    tasks, payload = _tasks(data, n)
    tasks[0].map = payload
    raw = [pickle.dumps(t, pickle.HIGHEST_PROTOCOL) for t in tasks]
    stages = ("recv", "handle", "reply", "send")

    def serve(messages: list[bytes]) -> dict[str, float]:
        spent = dict.fromkeys(stages, 0.0)
        plan_cpu[0] = 0.0
        clock = time.thread_time
        for m in messages:
            api.send_bytes(m)
            t0 = clock()
            task = conn.recv()
            t1 = clock()
            reply, bodies = worker.handle(task)
            t2 = clock()
            out = reply_messages(reply, bodies)
            t3 = clock()
            for message in out:
                conn.send_bytes(message)
            t4 = clock()
            read_message(api.recv_bytes())
            for name, a, b in zip(stages, (t0, t1, t2, t3), (t1, t2, t3, t4)):
                spent[name] += b - a
        spent["handle"] -= plan_cpu[0]
        spent["plan"] = plan_cpu[0]
        return {k: v * 1000 / len(messages) for k, v in spent.items()}

    serve(raw)
    time.sleep(settle_s)  # the background builder's table
    serve(raw)
    raw = raw[1:]
    runs = [serve(raw) for _ in range(rounds)]
    med = {k: statistics.median(r[k] for r in runs) for k in runs[0]}
    over = sum(v for k, v in med.items() if k != "plan")
    print(f"ms of thread CPU a task (median of {rounds} rounds of {len(raw)}): "
          + ", ".join(f"{k} {v:.4f}" for k, v in med.items())
          + f"; overhead {over:.4f} (load {os.getloadavg()[0]:.2f})")
    if with_profile:
        prof = cProfile.Profile()
        prof.enable()
        serve(raw)
        prof.disable()
        pstats.Stats(prof).sort_stats(os.environ.get("SORT", "tottime")).print_stats(40)
    return med


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tasks", type=int, default=2000)
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--window", type=int, default=WINDOW, help="tasks in the pipe at once (1: the worker "
                    "blocks between tasks, as at one connection)")
    ap.add_argument("--replay", action="store_true", help="in-process, per-stage thread CPU")
    ap.add_argument("--profile", action="store_true", help="in-process, with cProfile")
    ap.add_argument("--versions", type=int, default=0, help="patched versions of the map cached in the "
                    "worker before the rounds (a live map's history)")
    ap.add_argument("--no-settle", action="store_true", help="measure 1 s after the warm-up tasks, as "
                    "bench/service.py does, not once the background builds are done")
    args = ap.parse_args()
    data = require_data()
    if args.replay or args.profile:
        replay(data, args.tasks, args.rounds, args.profile)
    else:
        real(data, args.tasks, args.rounds, args.window, not args.no_settle, versions=args.versions)


if __name__ == "__main__":
    main()
