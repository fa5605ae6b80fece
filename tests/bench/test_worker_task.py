"""bench/worker_task.py, the worker-alone harness of issue 14's target 2b: both modes run and measure something
that adds up (each stage costs CPU, the overhead is what the plan does not explain)."""

from __future__ import annotations

import pytest

from bench import worker_task
from bench._report import DATA


@pytest.fixture(scope="module")
def data():
    if not (DATA / "AR0500SR.map").exists():
        pytest.skip(f"Moving AI data not found in {DATA}")
    return DATA


def test_replay_times_every_stage_of_a_task(data) -> None:
    med = worker_task.replay(data, 40, 2, settle_s=0.0)
    assert set(med) == {"recv", "handle", "reply", "send", "plan"}
    assert all(v > 0 for v in med.values()), med
    assert med["plan"] > med["recv"] + med["reply"] + med["send"], med  # AR0500SR plans cost more than the IPC


def test_a_real_worker_process_reports_cpu_and_overhead_per_task(data) -> None:
    cpu, overhead = worker_task.real(data, 200, 1, window=2, settle=False, warm=20)
    assert cpu > 0 and overhead < cpu, (cpu, overhead)
