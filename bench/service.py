"""Service benchmark (issue 3): HTTP overhead over in-process planning, and throughput with 1 vs 2 workers.

    python bench/service.py            # prints the tables and writes the "service" section of docs/benchmarks.md

Overhead: the 200 AR0500SR queries, one at a time over a keep-alive httpx client on 127.0.0.1, against a
real ``fusion-planner serve``; minus the median in-process ``planner.plan`` time of the same queries in the
same run (maps and distance fields cached on both sides). Throughput: the 200 Milan_1_1024 queries, closed
loop, 4 concurrent clients, with ``--workers 1`` and ``--workers 2``.
"""

from __future__ import annotations

import os
import socket
import statistics
import subprocess
import sys
import threading
import time
from pathlib import Path

import httpx

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from bench._report import ROOT, require_data, stamp, table, write_section  # noqa: E402


def queries(data: Path, name: str) -> list[tuple[list[int], list[int]]]:
    rows = [ln.split("\t") for ln in (data / f"{name}.map.scen").read_text().splitlines()[1:] if ln.strip()]
    return [([int(r[4]), int(r[5])], [int(r[6]), int(r[7])]) for r in rows]


class Server:
    """``fusion-planner serve`` in a subprocess on a free 127.0.0.1 port."""

    def __init__(self, workers: int) -> None:
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            port = s.getsockname()[1]
        self.url = f"http://127.0.0.1:{port}"
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "service.cli", "serve", "--host", "127.0.0.1", "--port", str(port),
             "--workers", str(workers), "--log-level", "warning"], cwd=ROOT,
            env={**os.environ, "FUSION_REQUEST_TIMEOUT_S": "120"})

    def __enter__(self) -> str:
        end = time.monotonic() + 120
        with httpx.Client(base_url=self.url) as c:
            while time.monotonic() < end:
                try:
                    if c.get("/readyz").status_code == 200:
                        return self.url
                except httpx.TransportError:
                    pass
                time.sleep(0.1)
        raise RuntimeError("server did not become ready")

    def __exit__(self, *exc: object) -> None:
        self.proc.terminate()
        try:
            self.proc.wait(20)
        except subprocess.TimeoutExpired:
            self.proc.kill()


def in_process(data: Path, qs: list) -> list[float]:
    import planner

    grid = planner.load_map(data / "AR0500SR.map")
    planner.plan(grid, *qs[0])  # kernels and the distance field, as the service's warm-up and cache do
    times = []
    for start, goal in qs:
        t0 = time.perf_counter()
        planner.plan(grid, start, goal)
        times.append((time.perf_counter() - t0) * 1000)
    return times


def overhead(data: Path, qs: list) -> dict[str, float]:
    local = in_process(data, qs)
    with Server(workers=2) as url, httpx.Client(base_url=url, timeout=60) as c:
        map_id = c.post("/v1/maps", files={"file": ("AR0500SR.map", (data / "AR0500SR.map").read_bytes())}
                        ).json()["map_id"]
        for start, goal in qs[:8]:  # both workers get the map and its field
            c.post("/v1/plan", json={"map_id": map_id, "start": start, "goal": goal})
        health = []
        for _ in range(200):
            t0 = time.perf_counter()
            c.get("/healthz")
            health.append((time.perf_counter() - t0) * 1000)
        e2e, worker, sizes, app, pool = [], [], [], [], []
        for start, goal in qs:
            t0 = time.perf_counter()
            r = c.post("/v1/plan", json={"map_id": map_id, "start": start, "goal": goal})
            e2e.append((time.perf_counter() - t0) * 1000)
            body = r.json()
            worker.append(body["run_time_ms"])
            sizes.append(len(r.content))
            timing = dict(part.strip().split(";dur=") for part in r.headers["server-timing"].split(","))
            app.append(float(timing["app"]))
            pool.append(float(timing["pool"]))
        gaps = [a - b for a, b in zip(e2e, worker)]
    med = statistics.median
    return {"local": med(local), "e2e": med(e2e), "worker": med(worker), "gap": med(gaps),
            "health": med(health), "bytes": med(sizes), "app": med(app), "pool": med(pool),
            "http": med(a - b for a, b in zip(e2e, app)), "ipc": med(p - w for p, w in zip(pool, worker)),
            "handler": med(a - p for a, p in zip(app, pool))}


def throughput(data: Path, qs: list, workers: int, options: dict, clients: int = 4) -> float:
    with Server(workers=workers) as url:
        with httpx.Client(base_url=url, timeout=120) as c:
            map_id = c.post("/v1/maps", files={"file": ("m.map", (data / "Milan_1_1024.map").read_bytes())}
                            ).json()["map_id"]
            for start, goal in qs[:2 * workers]:
                c.post("/v1/plan", json={"map_id": map_id, "start": start, "goal": goal, "options": options})
        lock, todo, done = threading.Lock(), list(qs), [0]

        def run() -> None:
            with httpx.Client(base_url=url, timeout=120) as cc:
                while True:
                    with lock:
                        if not todo:
                            return
                        start, goal = todo.pop()
                    r = cc.post("/v1/plan", json={"map_id": map_id, "start": start, "goal": goal,
                                                  "options": options})
                    if r.status_code == 200:
                        with lock:
                            done[0] += 1

        threads = [threading.Thread(target=run) for _ in range(clients)]
        t0 = time.perf_counter()
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        return done[0] / (time.perf_counter() - t0)


def main() -> None:
    data = require_data()
    o = overhead(data, queries(data, "AR0500SR"))
    milan = queries(data, "Milan_1_1024")
    # default options (JPS: ~1-2 ms a plan, so HTTP dominates) and plain A* (tens of ms: CPU-bound)
    configs = [("default (jps)", {}), ("search=astar", {"search": "astar"})]
    tps = {name: (throughput(data, milan, 1, opts), throughput(data, milan, 2, opts)) for name, opts in configs}
    tp1, tp2 = tps["search=astar"]
    over = o["e2e"] - o["local"]
    load = ", ".join(f"{v:.2f}" for v in os.getloadavg())
    md = "## Service (issue 3)\n\n" + stamp("python bench/service.py") + f"Load average at the end: {load}\n\n"
    md += "Overhead: 200 AR0500SR queries, sequential, keep-alive client on 127.0.0.1, 2 workers, map and " \
          "distance field cached.\n\n"
    md += table(["measure", "median ms"], [
        ["in-process planner.plan", o["local"]],
        ["POST /v1/plan end to end", o["e2e"]],
        ["**service overhead** (end to end - in-process; target <= 3)", over],
        ["planning inside the worker (run_time_ms)", o["worker"]],
        ["end to end - run_time_ms (the overhead of each request)", o["gap"]],
        ["  HTTP client + uvicorn + middleware (end to end - handler, Server-Timing app)", o["http"]],
        ["  handler: validation, store lookup, JSON encoding (app - pool)", o["handler"]],
        ["  pool: pipe send, worker wake-up, pickling, reply (pool - plan)", o["ipc"]],
        ["reference: GET /healthz round trip", o["health"]],
        ["response size, bytes", o["bytes"]],
    ])
    md += "\nThroughput: 200 Milan_1_1024 queries, closed loop, 4 concurrent clients.\n\n"
    md += table(["options", "1 worker, plans/s", "2 workers, plans/s", "scaling"],
                [[name, a, b, b / a] for name, (a, b) in tps.items()])
    md += f"\nTargets: overhead <= 3 ms ({'met' if over <= 3 else 'NOT met'}), scaling >= 1.5x on the " \
          f"CPU-bound load, search=astar ({'met' if tp2 / tp1 >= 1.5 else 'NOT met'}). With the default " \
          "options a Milan plan takes ~1-2 ms, less than the HTTP work around it, so the single event-loop " \
          "process and the 4 client threads, not the workers, share the 2 cores and bound the scaling.\n"
    print(md)
    print("wrote", write_section("benchmarks.md", "service", md))


if __name__ == "__main__":
    main()
