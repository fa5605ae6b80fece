"""Hypothesis strategies: small random grids with two free cells."""

from __future__ import annotations

import numpy as np
from hypothesis import strategies as st


@st.composite
def grids_with_endpoints(draw, max_side: int = 14):
    h = draw(st.integers(2, max_side))
    w = draw(st.integers(2, max_side))
    density = draw(st.sampled_from([0.0, 0.1, 0.25, 0.4]))
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    free = rng.random((h, w)) >= density
    cells = np.argwhere(free)
    if len(cells) < 1:
        free[0, 0] = True
        cells = np.argwhere(free)
    i = draw(st.integers(0, len(cells) - 1))
    j = draw(st.integers(0, len(cells) - 1))
    (sy, sx), (gy, gx) = cells[i], cells[j]
    return free, (int(sx), int(sy)), (int(gx), int(gy))
