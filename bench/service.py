"""Service benchmark (issue 14: a thin service), driven by Debian's ``wrk``.

    python bench/service.py                 # ~2 minutes; prints the tables, writes docs/benchmarks.md "service"
    python bench/service.py --duration 2 --queries 20 --no-write     # a quick look

One run measures, on this machine:

- in-process capacity: the AR0500SR .scen queries with ``planner.plan`` as a worker plans them (the map's
  JPS+ table built as the worker builds it in its background, a ``timeout_s`` so the search looks at its
  clock as the worker's does for the request deadline; second pass, caches warm; once before the service
  runs and once right after the AR0500SR ones, pooled), median ms, and capacity = cores x 1000 / median
  (plans/s if every core planned); the search that served them, beside the service's (from its /metrics);
- a minimal FastAPI endpoint in its own uvicorn process (pydantic-validates the same JSON bodies, answers a
  ready 7.8 KB JSON), on uvicorn's h11 and httptools protocols: what one Python event loop can serve;
- ``fusion-planner serve --workers 2`` with AR0500SR uploaded, its queries cycled by a wrk Lua script
  (POST /v1/plan with map_id), 8 connections: requests/s, latency percentiles, non-2xx answers, and CPU
  time per request of the API process and of each worker (utime + stime from /proc/PID/stat, before/after);
  the same at 1 connection for the median latency, and at 8 with ``FUSION_WORKER_PIPELINE=1`` (what a
  worker's second task in its pipe pays);
- Milan_1_1024 with ``search=astar`` (tens of ms a plan: CPU-bound) with 1 and with 2 workers;

and checks issue 14's targets as ratios within the run. Servers listen on 127.0.0.1 only, run in their own
process groups and are always stopped; every wrk run is bounded by ``--duration``.
"""

from __future__ import annotations

import argparse
import collections
import os
import re
import resource
import signal
import statistics
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import httpx

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from bench._report import require_data, stamp, table, write_section  # noqa: E402
from bench._wrk import (  # noqa: E402
    CpuMeter,
    WrkMissing,
    WrkResult,
    free_port,
    lua_script,
    process,
    run_wrk,
    scen_queries,
    service,
    worker_pids,
    wrk_binary,
)

CORES = 2  # the machine issue 14 measures on; capacity = CORES x 1000 / median ms
CONNECTIONS = 8
# issue 14's targets
MIN_CAPACITY_FRACTION = 0.4
MAX_API_CPU_MS = 0.5
WORKER_CPU_SLACK_MS = 0.2
LATENCY_SLACK_MS = 1.0
MIN_SCALING = 1.6
DISTURBED_CORES = 0.25  # busy cores of other work above which a verdict is flagged
REQUEST_TIMEOUT_S = 60.0  # bench/_wrk.py's service() deadline: the worker's timeout_s, and the in-process one


@dataclass
class Load:
    """One wrk run and the CPU it cost the server's processes."""

    name: str
    wrk: WrkResult
    api_cpu_ms: float  # per request: the process tree minus the planner workers
    worker_cpu_ms: list[float] = field(default_factory=list)  # per request, one entry per worker
    wrk_cores: float = 0.0  # the load generator's own CPU during the run, in busy cores
    others_cores: float = 0.0  # the rest of the machine (other work on it) during the run, in busy cores

    @property
    def workers_cpu_ms(self) -> float:
        return sum(self.worker_cpu_ms)


@dataclass
class Results:
    queries: int
    duration_s: float
    local_median_ms: float
    local_mean_ms: float
    loads: dict[str, Load]
    load_average: tuple[str, str] = ("", "")
    local_search: str = ""  # the search that served the in-process plans (jps+ with the map's table)
    service_search: str = ""  # the same for the service's AR0500SR plans, from its /metrics
    local_pass_medians: tuple[float, ...] = ()  # the in-process median of each pass (before, after the service)

    @property
    def capacity(self) -> float:
        return CORES * 1000 / self.local_median_ms


def warm_kernel_cache() -> None:
    """Compile (or load) every numba kernel a worker loads, here, before any server starts: with a stale
    kernel cache (planner sources changed since the last run) each worker would otherwise compile its
    background builder's kernels (service/preprocess.py) during the first measured run, seconds of CPU that
    are no request's."""
    from service import _worker, preprocess

    _worker.warm_up()
    preprocess.warm_up_builders()


def in_process(data: Path, qs: list) -> tuple[list[float], str]:
    """ms per ``planner.plan`` of each query, planned as a worker plans it, and the searches that served them.

    Like for like: the worker holds the map, its distance field and (built in its background after two plans,
    kept where it pays) its JPS+ table, and its searches look at the clock every few thousand expansions
    (its interrupt check, for the request deadline); here a ``timeout_s`` makes them look the same way, after
    a first pass that warms the kernels and caches."""
    import planner

    grid = planner.load_map(data / "AR0500SR.map")
    grid.prepare().build_jump_table(keep="if_worth")  # as service/preprocess.py does
    options = planner.PlanOptions(timeout_s=REQUEST_TIMEOUT_S)
    for start, goal in qs:
        planner.plan(grid, start, goal, options=options)
    times, used = [], collections.Counter()
    for start, goal in qs:
        t0 = time.perf_counter()
        result = planner.plan(grid, start, goal, options=options)
        times.append((time.perf_counter() - t0) * 1000)
        used[result.search_used] += 1
    return times, _shares(used)


def _shares(counts: collections.Counter) -> str:
    total = sum(counts.values()) or 1
    return ", ".join(f"{name} {100 * n / total:.0f} %" for name, n in counts.most_common())


def service_searches(url: str) -> str:
    """The searches that served the service's plans so far (fusion_plans_by_search_total: jps+ or online)."""
    text = httpx.get(url + "/metrics", timeout=10).text
    counts = collections.Counter({m.group(1): float(m.group(2)) for m in re.finditer(
        r'^fusion_plans_by_search_total\{search="([^"]+)"\} (\S+)$', text, re.M)})
    return _shares(counts)


def bodies(map_id: str, qs: list, options: dict | None = None) -> list[dict]:
    return [{"map_id": map_id, "start": s, "goal": g, **({"options": options} if options else {})} for s, g in qs]


def drive(name: str, url: str, root_pid: int, script: Path, *, connections: int, duration_s: float,
          workers: list[int] | None = None, warmup_s: float = 1.0) -> Load:
    """A short warm-up run (every worker gets the map and its caches), then the measured run with CPU."""
    run_wrk(url, script, connections=connections, duration_s=warmup_s)
    meter = CpuMeter(root_pid, workers or [])
    children = resource.getrusage(resource.RUSAGE_CHILDREN)  # wrk, once it has been waited for
    meter.start()
    result = run_wrk(url, script, connections=connections, duration_s=duration_s)
    api_s, per_worker, rest_s = meter.stop()
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    wrk_s = after.ru_utime + after.ru_stime - children.ru_utime - children.ru_stime
    n, secs = max(result.requests, 1), max(result.duration_s, 1e-9)
    return Load(name, result, api_s * 1000 / n, [per_worker[p] * 1000 / n for p in workers or []],
                wrk_s / secs, max(0.0, rest_s - wrk_s) / secs)


def upload(url: str, path: Path) -> str:
    with httpx.Client(base_url=url, timeout=120) as c:
        r = c.post("/v1/maps", files={"file": (path.name, path.read_bytes())})
        r.raise_for_status()
        return r.json()["map_id"]


def minimal_endpoint(workdir: Path, script: Path, http: str, duration_s: float) -> Load:
    port = free_port()
    url = f"http://127.0.0.1:{port}"
    cmd = [sys.executable, "-m", "uvicorn", "bench._minimal_app:app", "--host", "127.0.0.1", "--port", str(port),
           "--http", http, "--log-level", "warning", "--no-access-log"]
    with process(cmd, url, "/healthz", workdir / f"minimal-{http}.log") as proc:
        return drive(f"minimal FastAPI endpoint, {http}, {CONNECTIONS} conn", url, proc.pid, script,
                     connections=CONNECTIONS, duration_s=duration_s)


def write_script(workdir: Path, name: str, body_list: list[dict]) -> Path:
    path = workdir / f"{name}.lua"
    path.write_text(lua_script(body_list))
    return path


def measure(data: Path, *, duration_s: float = 8.0, n_queries: int | None = None,
            workdir: Path | None = None) -> Results:
    """The whole benchmark; ``n_queries`` cuts each map's .scen list (None: all of them)."""
    wrk_binary()  # fail before starting anything
    with tempfile.TemporaryDirectory(prefix="bench-service-") as tmp:
        work = workdir or Path(tmp)
        ar = scen_queries(data, "AR0500SR")[:n_queries]
        milan = scen_queries(data, "Milan_1_1024")[:n_queries]
        load_start = ", ".join(f"{v:.2f}" for v in os.getloadavg())
        warm_kernel_cache()
        local, local_search = in_process(data, ar)
        loads: dict[str, Load] = {}
        # the reference gets the same bodies (a well-formed map_id; it plans nothing)
        ref = write_script(work, "minimal", bodies("0" * 32, ar))
        for http in ("h11", "httptools"):
            loads[f"minimal-{http}"] = minimal_endpoint(work, ref, http, duration_s)
        with service(work, workers=2) as (url, proc):
            map_id = upload(url, data / "AR0500SR.map")
            script = write_script(work, "ar0500sr", bodies(map_id, ar))
            pids = worker_pids(url, proc.pid)
            loads["service-8"] = drive(f"service, 2 workers, AR0500SR, {CONNECTIONS} conn", url, proc.pid, script,
                                       connections=CONNECTIONS, duration_s=duration_s, workers=pids)
            loads["service-1"] = drive("service, 2 workers, AR0500SR, 1 conn", url, proc.pid, script,
                                       connections=1, duration_s=duration_s, workers=pids)
            service_search = service_searches(url)
        # again right after the AR0500SR runs: the machine's speed drifts within a minute (by 40 % between two
        # quiet runs here), and the targets compare the service with these figures; both passes count
        again, _ = in_process(data, ar)
        passes = (statistics.median(local), statistics.median(again))
        local = local + again
        with service(work, workers=2, env={"FUSION_WORKER_PIPELINE": "1"}) as (url, proc):
            map_id = upload(url, data / "AR0500SR.map")
            script = write_script(work, "ar0500sr-1", bodies(map_id, ar))
            loads["service-8-pipeline-1"] = drive(
                f"service, 2 workers, AR0500SR, {CONNECTIONS} conn, FUSION_WORKER_PIPELINE=1", url, proc.pid, script,
                connections=CONNECTIONS, duration_s=duration_s, workers=worker_pids(url, proc.pid))
        for workers in (1, 2):
            with service(work, workers=workers) as (url, proc):
                map_id = upload(url, data / "Milan_1_1024.map")
                script = write_script(work, f"milan-{workers}", bodies(map_id, milan, {"search": "astar"}))
                loads[f"milan-{workers}"] = drive(
                    f"service, {workers} worker{'s' * (workers > 1)}, Milan_1_1024 search=astar, {CONNECTIONS} conn",
                    url, proc.pid, script, connections=CONNECTIONS, duration_s=duration_s,
                    workers=worker_pids(url, proc.pid), warmup_s=2.0)
        load_end = ", ".join(f"{v:.2f}" for v in os.getloadavg())
    return Results(len(ar), duration_s, statistics.median(local), statistics.fmean(local), loads,
                   (load_start, load_end), local_search, service_search, passes)


# -- report --------------------------------------------------------------------------------------------
def main_rows(r: Results) -> list[list[object]]:
    rows: list[list[object]] = [
        [f"in-process planner.plan, 1 core (median; {r.local_search})", 1000 / r.local_median_ms, r.local_median_ms,
         "", "", "", "", "", "", ""],
        [f"in-process capacity, {CORES} cores ({CORES} x 1000 / median)", r.capacity, "", "", "", "", "", "", "",
         ""],
    ]
    for load in r.loads.values():
        w = load.wrk
        workers = " + ".join(f"{v:.3g}" for v in load.worker_cpu_ms) if load.worker_cpu_ms else "-"
        rows.append([load.name, w.rps, w.p50_ms, w.p90_ms, w.p99_ms, w.non_2xx + w.socket_errors,
                     load.api_cpu_ms, workers, load.wrk_cores, load.others_cores])
    return rows


MAIN_HEADERS = ["measure", "requests/s", "p50 ms", "p90 ms", "p99 ms", "non-2xx + socket errors",
                "API CPU ms/req", "worker CPU ms/req", "wrk, cores",
                "others, cores"]


def targets(r: Results) -> list[list[object]]:
    s8, s1, m1, m2 = (r.loads[k] for k in ("service-8", "service-1", "milan-1", "milan-2"))
    rows = []

    def add(name: str, measured: float, bound: float, ok: bool, unit: str, *used: Load) -> None:
        # a verdict on a machine that other work kept busy says little: show how busy, flag it
        others = max(u.others_cores for u in used)
        verdict = ("PASS" if ok else "MISS") + (" (disturbed)" if others > DISTURBED_CORES else "")
        rows.append([name, f"{measured:.3g} {unit}", f"{bound:.3g} {unit}", f"{others:.2f}", verdict])

    frac = s8.wrk.rps / r.capacity
    add("1. throughput / in-process capacity (2 workers, 8 conn)", frac, MIN_CAPACITY_FRACTION,
        frac >= MIN_CAPACITY_FRACTION, "x", s8)
    add("2a. API-process CPU per request", s8.api_cpu_ms, MAX_API_CPU_MS, s8.api_cpu_ms <= MAX_API_CPU_MS, "ms",
        s8)
    bound = r.local_mean_ms + WORKER_CPU_SLACK_MS
    add("2b. worker CPU per request (all workers) vs in-process mean + 0.2 ms", s8.workers_cpu_ms, bound,
        s8.workers_cpu_ms <= bound, "ms", s8)
    bound = r.local_median_ms + LATENCY_SLACK_MS
    add("3. median latency at 1 conn vs in-process median + 1 ms", s1.wrk.p50_ms, bound, s1.wrk.p50_ms <= bound,
        "ms", s1)
    ratio = m2.wrk.rps / m1.wrk.rps if m1.wrk.rps else 0.0
    add("4. Milan search=astar, 2 workers / 1 worker", ratio, MIN_SCALING, ratio >= MIN_SCALING, "x", m1, m2)
    return rows


TARGET_HEADERS = ["target", "measured", "bound", "others, cores", "result"]


def render(r: Results, command: str) -> str:
    md = "## Service (issue 14: a thin service, driven by wrk)\n\n" + stamp(command)
    md += (f"Load average at the start / end: {r.load_average[0]} / {r.load_average[1]} (the 2 cores are shared "
           "with other work: figures move by tens of percent between runs; the targets are ratios within one "
           "run)\n\n")
    md += (f"{r.queries} AR0500SR .scen queries cycled by a wrk Lua script (POST /v1/plan JSON with map_id), "
           f"wrk -t1, {r.duration_s:g} s per run after a 1 s warm-up, 127.0.0.1; Milan_1_1024: its .scen queries "
           "with options search=astar. CPU per request: utime + stime from /proc/PID/stat before/after, the "
           "API process (the server's process tree minus the planner workers) and each worker by pid. "
           "uvicorn's event loop: its default (uvloop when installed).\n\n")
    md += table(MAIN_HEADERS, main_rows(r))
    passes = " and ".join(f"{m:.3g}" for m in r.local_pass_medians)
    md += (f"\nIn-process: two passes, before the service runs and right after the AR0500SR ones (medians "
           f"{passes} ms), pooled. In-process mean: {r.local_mean_ms:.3g} ms (the bound of 2b: CPU per request "
           "is a mean); the "
           f"service's AR0500SR plans were served by {r.service_search or '(no count)'}, the in-process ones by "
           f"{r.local_search}. \"wrk\": "
           "the load generator's CPU (getrusage); \"others\": busy cores outside the server and wrk during the "
           "run (/proc/stat): other work on the shared machine, CPU the server could not have.\n\n")
    md += "Issue 14's targets (ratios within this run):\n\n"
    md += table(TARGET_HEADERS, targets(r))
    md += (f"\n\"(disturbed)\": other work used more than {DISTURBED_CORES:g} of the {CORES} cores during the run(s) "
           "the target is judged on (column \"others\"), so the verdict is not the service's alone.\n")
    md += ("\nWhat the service does per plan request (issue 14): httptools + uvloop, no access log; the JSON "
           "plan route served as plain ASGI from ServiceMiddleware (its checks, then the wire model, the pool "
           "call and the worker's bytes, without FastAPI's routing and request objects); a worker holds up to "
           "FUSION_WORKER_PIPELINE=2 tasks, so it gets its next task while it plans (the row with "
           "FUSION_WORKER_PIPELINE=1 is the same service one task at a time); the worker answers the final "
           "JSON bytes (orjson) with its reply in one pipe message, validates each distinct option set once "
           "(the request deadline reaches the search through its interrupt check, not as a timeout_s that "
           "changes every plan), pickles its protocol messages as constructor arguments and runs under "
           "SCHED_BATCH (it does not preempt the event loop when a task wakes it); the API process "
           "observes its histograms with a bisect (no prometheus_client lock per bucket) and hears a client "
           "leave from the httptools protocol (no task per request waiting for http.disconnect). Every worker "
           "kernel is loaded in this process before the first server starts, so a stale kernel cache is not "
           "compiled inside a measured run.\n")
    return md


def _exit_on_sigterm() -> None:
    """A SIGTERM unwinds (every server's ``finally`` stops its process group) instead of killing us."""
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--duration", type=float, default=8.0, help="seconds per measured wrk run (default 8)")
    ap.add_argument("--queries", type=int, default=None, help="use only the first N .scen queries of each map")
    ap.add_argument("--no-write", action="store_true", help="print only; leave docs/benchmarks.md alone")
    args = ap.parse_args(argv)
    if not 1 <= args.duration <= 120:
        ap.error(f"--duration must be within 1..120 s, got {args.duration}")
    try:
        wrk_binary()
    except WrkMissing as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    _exit_on_sigterm()
    data = require_data()
    results = measure(data, duration_s=args.duration, n_queries=args.queries)
    command = "python bench/service.py" + "".join(f" {a}" for a in (argv if argv is not None else sys.argv[1:]))
    md = render(results, command)
    print(md)
    if not args.no_write:
        print("wrote", write_section("benchmarks.md", "service", md), file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
