"""bench/live.py: a live-map round (a patch, then plans at once on the new version) against the unchanged map,
over HTTP. Its plans on the new versions are cache hits: every worker holding the map derives each version."""

from __future__ import annotations

import pytest

from bench import live
from bench._report import DATA


def test_plans_on_each_new_version_are_cache_hits_on_both_workers() -> None:
    if not (DATA / f"{live.MAP}.map").exists():
        pytest.skip(f"Moving AI data not found in {DATA}")
    kinds = live.measure(DATA, rounds=2, n_clients=4)
    still, new = kinds["unchanged map"], kinds["new version each round"]
    assert len(still["plan"]) == len(new["plan"]) == 8 and len(new["patch"]) == 2 and not still["patch"]
    assert all(still["hit"]) and all(new["hit"]), (still["hit"], new["hit"], new["field"])
    assert set(still["search"]) == {"jps+"}  # the unchanged map has its table; a version lives too briefly
