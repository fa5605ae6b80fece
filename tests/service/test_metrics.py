"""service/metrics.py: the event loop's cheap histograms expose exactly what prometheus_client's Histogram
exposes for the same observations (bucket edges included), and a plan's meta timings feed the stage
histograms and the preprocessing counters apart."""

from __future__ import annotations

import random

from prometheus_client import CollectorRegistry, Histogram, generate_latest

from service import preprocess as p
from service.metrics import _STAGE_BUCKETS, LoopHistogram, Metrics


def _samples(registry: CollectorRegistry) -> list[str]:
    """The exposition's lines, without prometheus_client's ``_created`` series (a start timestamp)."""
    return [ln for ln in generate_latest(registry).decode().splitlines() if "_created" not in ln]


def test_a_loop_histogram_exposes_what_prometheus_clients_histogram_does() -> None:
    ours, theirs = CollectorRegistry(), CollectorRegistry()
    a = LoopHistogram("x_seconds", "doc", ["stage"], _STAGE_BUCKETS, ours)
    b = Histogram("x_seconds", "doc", ["stage"], buckets=_STAGE_BUCKETS, registry=theirs)
    rng = random.Random(5)
    values = [*_STAGE_BUCKETS, 0.0, 1e-9, 99.0, *(rng.expovariate(200) for _ in range(500))]  # edges: le is <=
    for v in values:
        for stage in ("astar", "total"):
            a.labels(stage).observe(v)
            b.labels(stage).observe(v)
    assert _samples(ours) == _samples(theirs)
    assert any('x_seconds_bucket{le="0.0001",stage="astar"}' in ln for ln in _samples(ours))


def test_plan_timings_feed_the_stage_histograms_and_the_counts_apart() -> None:
    m = Metrics()
    m.observe_ok(True, {"astar": 0.2, "total": 0.5, p.SERVED_BY_TABLE: 1.0, p.SERVED_BY_GRAPH: 0.0,
                        p.SERVED_BY_LANDMARKS: 0.0, p.BUILT: 2.0, p.BUILD_MS: 30.0, p.DECLINED: 1.0})
    m.observe_ok(False, {"astar": 2.0, "total": 3.0, p.SERVED_BY_TABLE: 0.0})
    text = m.render().decode()
    assert 'fusion_plan_stage_duration_seconds_count{stage="astar"} 2.0' in text
    assert 'fusion_plan_stage_duration_seconds_sum{stage="total"} 0.0035' in text
    assert 'fusion_plan_stage_duration_seconds_bucket{le="0.0005",stage="astar"} 1.0' in text
    assert f'stage="{p.SERVED_BY_TABLE}"' not in text and f'stage="{p.BUILT}"' not in text  # counts, not stages
    assert 'fusion_plans_by_search_total{search="jps+"} 1.0' in text
    assert 'fusion_plans_by_search_total{search="online"} 1.0' in text
    assert 'fusion_preprocess_builds_total{outcome="kept"} 1.0' in text
    assert 'fusion_preprocess_builds_total{outcome="declined"} 1.0' in text
    assert "fusion_preprocess_build_seconds_total 0.03" in text
    assert 'fusion_cache_lookups_total{result="hit"} 1.0' in text and 'fusion_plans_total{outcome="ok"} 2.0' in text
