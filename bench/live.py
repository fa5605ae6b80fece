"""Live maps over HTTP: plans on a map that changes, against plans on the same map unchanged, in one run.

    python -m bench.live [--rounds 30] [--clients 4] [--no-write]

A navigator's loop on Milan_1_1024 (1024x1024), ``fusion-planner serve --workers 2`` on 127.0.0.1: each round
one client patches the map (a 10x10 block at a random free place, fixed seed, ``ttl_s`` 30, always on the
uploaded map, as a costmap layer over a static map), then ``--clients`` clients plan at once on the new version
(the map's .scen queries in turn). The peer, in the same run and the same order: rounds whose clients plan
at once on the unchanged map, which every worker holds. Per round kind: the patch's round trip, the plans'
latency, how many were cache hits and the field time of the misses (a worker without the version builds
its distance field). Writes the table to docs/benchmarks.md (section "live").
"""

from __future__ import annotations

import argparse
import random
import statistics
import sys
import tempfile
import time
from collections import Counter
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import httpx
import numpy as np

from bench._report import require_data, stamp, table, write_section
from bench._wrk import scen_queries, service
from bench.service import upload, warm_kernel_cache

MAP, SIZE, SEED = "Milan_1_1024", 10, 12


def free_place(free: np.ndarray, rng: random.Random) -> tuple[int, int]:
    h, w = free.shape
    while True:
        x, y = rng.randrange(2, w - SIZE - 2), rng.randrange(2, h - SIZE - 2)
        if free[y:y + SIZE, x:x + SIZE].all():
            return x, y


def measure(data: Path, rounds: int, n_clients: int) -> dict[str, dict[str, list]]:
    """Per round kind ("unchanged map", "new version each round"): patch ms, plan ms, cache hits, the field ms
    of the misses and the searches used."""
    import planner

    free = planner.load_map(data / f"{MAP}.map").free
    queries = scen_queries(data, MAP)
    rng = random.Random(SEED)
    warm_kernel_cache()
    kinds: dict[str, dict[str, list]] = {k: {"patch": [], "plan": [], "hit": [], "field": [], "search": []}
                                         for k in ("unchanged map", "new version each round")}
    with tempfile.TemporaryDirectory(prefix="bench-live-") as tmp, service(Path(tmp), workers=2) as (url, _), \
            ThreadPoolExecutor(n_clients) as ex:
        clients = [httpx.Client(base_url=url, timeout=60) for _ in range(n_clients)]
        parent = upload(url, data / f"{MAP}.map")

        def plan(job: tuple[int, str, int]) -> dict:
            i, map_id, q = job
            s, g = queries[q % len(queries)]
            t = time.perf_counter()
            r = clients[i].post("/v1/plan", json={"map_id": map_id, "start": s, "goal": g})
            r.raise_for_status()
            return {"ms": (time.perf_counter() - t) * 1000, **r.json()}

        def plans_at_once(map_id: str, first: int) -> list[dict]:
            return list(ex.map(plan, [(i, map_id, first + i) for i in range(n_clients)]))

        for _ in range(3):  # every worker holds the map, its field and its JPS+ table (built after two plans)
            plans_at_once(parent, 0)
        time.sleep(2)
        for r in range(rounds):
            for kind in kinds:  # the peer and the live round alternate: the same minutes, the same queries
                target, k = parent, kinds[kind]
                if kind != "unchanged map":
                    x, y = free_place(free, rng)
                    t = time.perf_counter()
                    answer = clients[0].post(f"/v1/maps/{parent}/patches", json={
                        "patches": [{"op": "block", "rect": [x, y, x + SIZE - 1, y + SIZE - 1]}], "ttl_s": 30})
                    answer.raise_for_status()
                    k["patch"].append((time.perf_counter() - t) * 1000)
                    target = answer.json()["map_id"]
                for a in plans_at_once(target, r * n_clients):
                    k["plan"].append(a["ms"])
                    k["hit"].append(a["cache"] == "hit")
                    k["search"].append(a["search_used"])
                    if a["cache"] == "miss":
                        k["field"].append(a["timings"]["field"])
        for c in clients:
            c.close()
    return kinds


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=30)
    ap.add_argument("--clients", type=int, default=4)
    ap.add_argument("--no-write", action="store_true")
    args = ap.parse_args(argv)
    kinds = measure(require_data(), args.rounds, args.clients)

    def med(v: list[float]) -> float | str:
        return statistics.median(v) if v else "-"

    rows = [[kind, args.rounds, len(k["plan"]), med(k["patch"]), med(k["plan"]), float(np.percentile(k["plan"], 90)),
             max(k["plan"]), f"{100 * sum(k['hit']) / len(k['hit']):.0f}%", med(k["field"]),
             ", ".join(f"{s} {100 * n / len(k['search']):.0f}%" for s, n in Counter(k["search"]).most_common())]
            for kind, k in kinds.items()]
    headers = ["plans on", "rounds", "plans", "patch round trip, median ms", "plan latency p50 ms", "p90 ms",
               "max ms", "cache hits", "field ms of the misses, median", "searches"]
    text = table(headers, rows)
    print(text)
    live, still = kinds["new version each round"]["plan"], kinds["unchanged map"]["plan"]
    ratio = statistics.median(live) / statistics.median(still)
    print(f"median plan latency, new version / unchanged: {ratio:.2f}x")
    load = open("/proc/loadavg").read().split()[:3]
    body = (f"## Live maps over HTTP: plans on a new version of {MAP} each round, against the unchanged map\n\n"
            + stamp(f"python -m bench.live --rounds {args.rounds} --clients {args.clients}") + "\n"
            f"Load average at the end: {' '.join(load)} (2 shared cores: compare within the table). "
            f"`fusion-planner serve --workers 2`; each round, one client patches the uploaded map (a {SIZE}x{SIZE} "
            f"block at a random free place, seed {SEED}, `ttl_s` 30) and {args.clients} clients then plan at once "
            f"on the new version; the peer rounds, alternated with them, plan at once on the unchanged map (which "
            f"every worker holds with its field and JPS+ table). A new version is derived incrementally on every "
            f"worker that holds the map (`service.pool.WorkerPool._spread`); a miss is a plan on a worker without "
            f"it, which builds the distance field. A new version is planned by online JPS until its own JPS+ "
            f"table is built (in the background, once it has served plans for as long as its parent's builds "
            f"took: a version replaced every round never gets one), the unchanged map by its table. Median plan "
            f"latency, new version / unchanged map: "
            f"**{ratio:.2f}x**.\n\n" + text
            + "\nSession 12, the two changes that made these figures, each measured with this loop on this "
            "machine: before the versions were derived on every worker, one plan of the four each round was a "
            "miss on the other worker, with a field of 43-75 ms, and the plans behind it there took 61-108 ms "
            "(by hand, before this script); before a binary version inherited its parent's cost grid (the "
            "metrics computed it in full at the first plan on each version, 2-5 ms), this script measured a "
            "ratio of 3.54x (p50 26.4 against 7.48 ms, max 80.7 ms).\n")
    if not args.no_write:
        print(f"wrote {write_section('benchmarks.md', 'live', body)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
