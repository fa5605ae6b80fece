"""bench/service.py in a very short mode against real servers: its tables have every row, with positive,
finite numbers (the targets themselves are the benchmark's business, not a test's), and it refuses to run
without wrk. The Lua script and the minimal reference endpoint are checked on their own."""

from __future__ import annotations

import json
import math
import os
import re
import shutil
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from bench import _wrk
from bench import service as bench

ROWS = ["in-process planner.plan, 1 core (median; jps+", "in-process capacity, 2 cores",
        "minimal FastAPI endpoint, h11, 8 conn", "minimal FastAPI endpoint, httptools, 8 conn",
        "service, 2 workers, AR0500SR, 8 conn", "service, 2 workers, AR0500SR, 1 conn",
        "service, 2 workers, AR0500SR, 8 conn, FUSION_WORKER_PIPELINE=1",
        "service, 1 worker, Milan_1_1024 search=astar, 8 conn",
        "service, 2 workers, Milan_1_1024 search=astar, 8 conn"]
TARGETS = ["1. throughput", "2a. API-process CPU", "2b. worker CPU", "3. median latency", "4. Milan"]


def _finite_positive(x: float) -> bool:
    return math.isfinite(x) and x > 0


@pytest.fixture(scope="module")
def results(movingai: Path, tmp_path_factory: pytest.TempPathFactory) -> bench.Results:
    if not shutil.which("wrk"):
        pytest.skip("wrk is not installed (.ci/run installs Debian's wrk)")
    return bench.measure(movingai, duration_s=1, n_queries=8, workdir=tmp_path_factory.mktemp("bench"))


def test_every_load_ran_without_errors(results: bench.Results) -> None:
    assert results.queries == 8 and _finite_positive(results.local_median_ms)
    assert _finite_positive(results.local_mean_ms) and _finite_positive(results.capacity)
    assert set(results.loads) == {"minimal-h11", "minimal-httptools", "service-8", "service-1",
                                  "service-8-pipeline-1", "milan-1", "milan-2"}
    # like for like: the in-process plans read the map's JPS+ table, as the service's workers do
    assert results.local_search.startswith("jps+") and "jps+" in results.service_search, results
    for key, load in results.loads.items():
        w = load.wrk
        assert w.requests > 0 and w.non_2xx == 0 and w.socket_errors == 0, (key, w)
        assert 0.5 < w.duration_s < 5, (key, w)
        for v in (w.rps, w.p50_ms, w.p90_ms, w.p99_ms, w.max_ms, load.api_cpu_ms):
            assert _finite_positive(v), (key, load)
        assert w.p50_ms <= w.p90_ms <= w.p99_ms <= w.max_ms, (key, w)
        assert 0 <= load.others_cores <= 2 * (os.cpu_count() or 1), load
        assert 0 < load.wrk_cores <= 2 * (os.cpu_count() or 1), load
    for key, workers in (("service-8", 2), ("service-8-pipeline-1", 2), ("milan-1", 1), ("milan-2", 2)):
        load = results.loads[key]
        assert len(load.worker_cpu_ms) == workers, load  # the workers were found by pid
        assert _finite_positive(load.workers_cpu_ms), load  # and they did the planning
    assert results.loads["minimal-h11"].worker_cpu_ms == []


def test_tables_have_every_row_and_a_verdict_per_target(results: bench.Results) -> None:
    md = bench.render(results, "python bench/service.py --duration 1 --queries 8")
    lines = md.splitlines()
    for row in ROWS:
        line = next((ln for ln in lines if ln.startswith(f"| {row}")), None)
        assert line is not None, row
        cells = [c.strip() for c in line.split("|")[2:-1]]
        numbers = [float(c) for c in cells if re.fullmatch(r"-?\d+(\.\d+)?(e[+-]?\d+)?", c)]
        assert numbers and all(math.isfinite(v) and v >= 0 for v in numbers), line
    for target in TARGETS:
        line = next((ln for ln in lines if ln.startswith(f"| {target}")), None)
        assert line is not None and re.search(r"\| (PASS|MISS)( \(disturbed\))? \|$", line), target
    assert "Machine:" in md and "Date:" in md and "Command: `python bench/service.py" in md


def test_missing_wrk_is_a_clear_error(monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture) -> None:
    monkeypatch.setenv("PATH", "/nonexistent")
    assert bench.main(["--duration", "1", "--no-write"]) == 2
    assert "wrk is not installed" in capsys.readouterr().err


def test_lua_script_cycles_the_bodies_as_json() -> None:
    bodies = [{"map_id": "a" * 32, "start": [1, 2], "goal": [3, 4]},
              {"map_id": "b", "start": [0, 0], "goal": [5, 6], "options": {"search": "astar"}}]
    script = _wrk.lua_script(bodies, headers={"Authorization": "Bearer k"})
    literals = re.findall(r'^"(.*)",?$', script, re.M)
    assert [json.loads(json.loads(f'"{s}"')) for s in literals] == bodies
    assert 'wrk.format("POST", "/v1/plan"' in script and 'headers["Authorization"] = "Bearer k"' in script


def test_minimal_endpoint_validates_and_answers_a_plan_sized_body() -> None:
    from bench._minimal_app import ANSWER_BYTES, app

    with TestClient(app) as c:
        ok = c.post("/v1/plan", json={"map_id": "0" * 32, "start": [1, 2], "goal": [3, 4]})
        assert ok.status_code == 200 and len(ok.content) == ANSWER_BYTES and ok.json()["path"]
        bad = c.post("/v1/plan", json={"map_id": "0" * 32, "start": [1], "goal": [3, 4]})
        assert bad.status_code == 422
