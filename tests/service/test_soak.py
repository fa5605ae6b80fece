"""A bounded soak: mixed valid and invalid traffic at a fixed rate from the project's own load-test script
(``python -m clients.loadtest --invalid-fraction``) against a real server with small cache bounds, while
new maps keep arriving (so both LRUs evict). Zero 5xx for valid requests, every invalid one its 4xx, the
RSS of the server and its workers within the cache bounds plus the baseline, and no worker leaks.

``FUSION_SOAK_S`` sets the duration (default 90 s; docs/reliability.md has the figures of a longer run).
The figures are printed (``pytest -s``) and written to ``$FUSION_SOAK_OUT`` when set.
"""

from __future__ import annotations

import importlib.util
import json
import os
import subprocess
import sys
import threading
from pathlib import Path

import cv2
import httpx
import numpy as np
from service_testlib import ROOT, png, run_server

_spec = importlib.util.spec_from_file_location("bad_inputs", Path(__file__).parent / "corpus" / "bad_inputs.py")
corpus = sys.modules.get("bad_inputs") or importlib.util.module_from_spec(_spec)
if "bad_inputs" not in sys.modules:
    sys.modules["bad_inputs"] = corpus
    _spec.loader.exec_module(corpus)

SOAK_S = float(os.environ.get("FUSION_SOAK_S", "90"))
STORE_BYTES, WORKER_CACHE_BYTES, WORKERS = 8 * 2**20, 24 * 2**20, 2
RATE, INVALID = 20, 0.2


def random_map(seed: int, size: int = 300) -> np.ndarray:
    """Open space with random rectangular obstacles (free = True)."""
    rng = np.random.default_rng(seed)
    free = np.ones((size, size), dtype=bool)
    for _ in range(40):
        x, y = rng.integers(0, size - 30, 2)
        w, h = rng.integers(3, 30, 2)
        free[y:y + h, x:x + w] = False
    free[:4, :4] = free[-4:, -4:] = True
    return free


def test_soak(tmp_path: Path) -> None:
    env = {"FUSION_STORE_BYTES": str(STORE_BYTES), "FUSION_WORKER_CACHE_BYTES": str(WORKER_CACHE_BYTES),
           "FUSION_REQUEST_TIMEOUT_S": "10"}
    map_file = tmp_path / "soak.png"
    cv2.imwrite(str(map_file), np.where(random_map(0), 255, 0).astype(np.uint8))
    with run_server(tmp_path, workers=WORKERS, env=env) as (url, proc), \
            httpx.Client(base_url=url, timeout=30) as c:
        before = c.get("/v1/_debug/workers").json()
        samples: list[int] = []
        stop = threading.Event()

        def tree_rss() -> int:
            return sum(corpus.rss_kb(p) for p in corpus.tree_pids(proc.pid))

        def sample() -> None:
            while not stop.is_set():
                samples.append(tree_rss())
                stop.wait(0.25)

        churn = {"maps": 0, "bad": []}

        def new_maps() -> None:  # a new map every 0.5 s, planned on once: the store and worker LRUs evict
            with httpx.Client(base_url=url, timeout=30) as c2:
                seed = 1
                while not stop.is_set():
                    r = c2.post("/v1/maps", files={"file": ("m.png", png(random_map(seed)))})
                    if r.status_code in (200, 201):
                        p = c2.post("/v1/plan", json={"map_id": r.json()["map_id"], "start": [1, 1],
                                                       "goal": [298, 298]})
                        if p.status_code >= 500:
                            churn["bad"].append(p.status_code)
                    else:
                        churn["bad"].append(r.status_code)
                    churn["maps"] += 1
                    seed += 1
                    stop.wait(0.5)

        # warm up (first plans on a map compile nothing, but allocate): then the baseline
        for s in range(3):
            c.post("/v1/maps", files={"file": ("m.png", png(random_map(1000 + s)))})
        baseline = tree_rss()
        threads = [threading.Thread(target=sample), threading.Thread(target=new_maps)]
        for t in threads:
            t.start()
        out = tmp_path / "loadtest.json"
        try:
            run = subprocess.run([sys.executable, "-m", "clients.loadtest", "--url", url, "--map", str(map_file),
                                  "--rate", str(RATE), "--duration", str(SOAK_S), "--concurrency", "16",
                                  "--invalid-fraction", str(INVALID), "--timeout", "20", "--max-error-rate", "1",
                                  "--out", str(out)],
                                 cwd=ROOT, capture_output=True, text=True, timeout=SOAK_S + 120)
        finally:
            stop.set()
            for t in threads:
                t.join(30)
        assert run.returncode == 0, run.stdout + run.stderr
        results = json.loads(out.read_text())
        after = c.get("/v1/_debug/workers").json()
        assert c.post("/v1/maps", files={"file": ("m.png", png(random_map(0)))}).status_code in (200, 201)
        zombies = corpus.zombies(proc.pid)
        end_rss = tree_rss()
    print(run.stdout)
    peak = max(samples)
    bound = baseline + (STORE_BYTES + WORKERS * WORKER_CACHE_BYTES) // 1024 + 150 * 1024
    figures = {"duration_s": SOAK_S, "rate": RATE, "invalid_fraction": INVALID, "maps_uploaded": churn["maps"],
               "baseline_rss_mb": round(baseline / 1024, 1), "peak_rss_mb": round(peak / 1024, 1),
               "end_rss_mb": round(end_rss / 1024, 1), "bound_mb": round(bound / 1024, 1),
               "requests": results["requests"], "ok": results["ok"], "errors": results["errors"],
               "dropped": results["dropped"], "invalid": results["invalid"], "latency_ms": results["latency_ms"],
               "throughput_rps": results["throughput_rps"]}
    print(json.dumps(figures))
    if os.environ.get("FUSION_SOAK_OUT"):
        Path(os.environ["FUSION_SOAK_OUT"]).write_text(json.dumps(figures, indent=2) + "\n")
    assert not churn["bad"], churn["bad"]
    assert not [k for k in results["errors"] if not k.startswith("4")], results["errors"]  # no 5xx, no timeouts
    assert results["ok"] > 0.9 * results["requests"], results
    assert results["invalid"]["sent"] > 0 and results["invalid"]["unexpected"] == 0, results["invalid"]
    assert peak <= bound, figures
    assert after["pids"] == before["pids"] and after["restarts"] == before["restarts"], (before, after)
    assert not zombies, zombies
