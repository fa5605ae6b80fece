"""The paper-like map: deterministic, and all six goals free and reachable from the start."""

from __future__ import annotations

import importlib.util

import cv2
import numpy as np
import pytest

from bench import paper
from bench._report import ROOT

SCRIPT = ROOT / "examples" / "maps" / "make_paper_map.py"


@pytest.fixture(scope="module")
def make_map():
    spec = importlib.util.spec_from_file_location("make_paper_map", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_drawing_is_binary_and_deterministic(make_map):
    a, b = make_map.draw(), make_map.draw()
    assert a.shape == (make_map.SIZE, make_map.SIZE) and a.dtype == np.uint8
    assert set(np.unique(a)) == {0, 255}
    assert np.array_equal(a, b)


def test_shipped_png_is_what_the_script_draws(make_map):
    shipped = cv2.imread(str(make_map.OUT), cv2.IMREAD_GRAYSCALE)
    assert shipped is not None, "examples/maps/paper.png is missing: run examples/maps/make_paper_map.py"
    assert np.array_equal(shipped, make_map.draw())


def test_start_and_goals_match_the_benchmark(make_map):
    assert tuple(make_map.START) == paper.START
    assert tuple(map(tuple, make_map.GOALS)) == paper.GOALS


def test_start_and_all_goals_are_free_and_reachable(make_map):
    free = (make_map.draw() > 127).astype(np.uint8)
    # 4-connected reachability is stricter than 8-connected without corner cutting, so it is enough
    _, labels = cv2.connectedComponents(free, connectivity=4)
    sx, sy = make_map.START
    assert free[sy, sx]
    for gx, gy in make_map.GOALS:
        assert free[gy, gx], f"goal {(gx, gy)} is blocked"
        assert labels[gy, gx] == labels[sy, sx], f"goal {(gx, gy)} is not reachable from the start"


def test_every_goal_is_behind_an_obstacle(make_map):
    """Each query must go around something, as in the paper: no straight line from the start to a goal."""
    from bench.checker import segment_collides

    free = make_map.draw() > 127
    for goal in make_map.GOALS:
        assert segment_collides(free, make_map.START, goal), f"goal {goal} is in plain sight of the start"


def test_reduction_is_a_percentage_of_the_baseline():
    assert paper.reduction(200.0, 150.0) == pytest.approx(25.0)
    assert paper.reduction(100.0, 120.0) == pytest.approx(-20.0)
