import numpy as np
import pytest

import planner
from planner import max_turn_deg, max_turn_per_px, min_clearance, path_length


def test_path_length():
    assert path_length(np.array([[0, 0], [3, 4], [3, 5]])) == pytest.approx(6.0)
    assert path_length(np.array([[1, 1]])) == 0.0


def test_turns():
    square = np.array([[0, 0], [10, 0], [10, 10]], dtype=float)
    assert max_turn_deg(square) == pytest.approx(90.0)
    assert max_turn_per_px(square) == pytest.approx(90.0)
    straight = np.array([[0, 0], [1, 1], [2, 2], [2, 2]], dtype=float)  # repeated points have no heading
    assert max_turn_deg(straight) == 0.0 and max_turn_per_px(straight) == 0.0
    # a quarter circle sampled every pixel spreads 90 degrees over ~pi*r/2 pixels
    r = 20.0
    t = np.linspace(0, np.pi / 2, int(np.pi * r / 2) + 1)
    arc = np.c_[r * np.cos(t), r * np.sin(t)]
    assert max_turn_per_px(arc) < 4.0 and max_turn_deg(arc) < 4.0


def test_min_clearance():
    free = np.ones((5, 9), dtype=bool)
    free[2, 4] = False
    g = planner.load_map(free)
    assert min_clearance(g, np.array([[0, 2], [2, 2]])) == pytest.approx(1.0)  # (0, 2) is next to the map edge
    assert min_clearance(g, np.array([[4, 1.5]])) == pytest.approx(0.5)  # halfway into the blocked cell
    assert min_clearance(g, np.array([[6.5, 2.0]])) == pytest.approx(2.0)  # between (6,2)=2 and (7,2)=2
