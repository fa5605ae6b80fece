"""Artificial-potential-field smoothing through the key nodes (the paper's second stage).

Each key node in turn is the local goal. The robot is attracted by ``F_att = G * d_g`` and, within the
influence distance ``rho0`` of an obstacle, repelled by the improved field

    F_rep = F_r1 * n0 + F_r2 * ng
    F_r1  = a (1/d0 - 1/rho0) d_g^n / d0^2
    F_r2  = (n a / 2) (1/d0 - 1/rho0)^2 d_g^(n-1)

(d0: distance to the nearest obstacle, from the map's distance field; n0: the unit direction away from it,
the field's gradient; ng: the unit direction to the local goal; d_g: the distance to it). The robot steps
``step_size`` along its heading, which turns towards the resultant force by at most ``max_turn_deg`` per
step, and it heads for the next key node once within ``switch_radius`` of the current one with the next in
sight, so corners are rounded. Every step is checked against the (inflated) grid. A leg that would collide,
stalls in a local minimum, or runs out of iterations is replaced by the straight segment to its key node
(``fallbacks`` counts them): that segment is always clear, because the leg started either at the previous
key node or at a switch point from which this key node was in sight.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from . import _kernels as k
from .grid import Grid
from .options import PlanOptions

#: A leg may take this many times its straight length in steps (plus a constant) before it is given up.
_ITERATION_FACTOR = 4.0
_ITERATION_SLACK = 64
#: Steps without getting closer to the local goal before the leg counts as stalled.
_STALL_STEPS = 48
#: A leg that fails is tried again with the steering limit multiplied by these (capped at 90 deg per step).
_RETRY_TURN_FACTORS = (1.0, 2.0, 4.0, 8.0)


@dataclass(frozen=True)
class SmoothResult:
    waypoints: np.ndarray  # (M, 2) float64, the first and last exactly the key path's
    fallbacks: int


def smooth_apf(grid: Grid, key_nodes: np.ndarray, options: PlanOptions | None = None) -> SmoothResult:
    """Smooth a key-node path with the APF (see the module docstring); ``options`` default to PlanOptions()."""
    options = options or PlanOptions()
    keys = np.asarray(key_nodes, dtype=np.float64)
    if len(keys) < 2:
        return SmoothResult(keys.copy(), 0)
    field = grid._padded_field()
    passable = grid._padded_passable(options.robot_radius)
    padded = keys + 1.0  # the kernels work in the padded frame
    max_turn = math.radians(options.max_turn_deg)
    pieces = [padded[:1]]
    fallbacks = 0
    px, py = padded[0]
    hx, hy = _unit(padded[1] - padded[0])
    target = 1
    last = len(padded) - 1
    while target <= last:
        gx, gy = padded[target]
        has_next = target < last
        nx, ny = padded[target + 1] if has_next else (gx, gy)
        leg = math.hypot(gx - px, gy - py)
        max_iters = int(_ITERATION_FACTOR * leg / options.step_size) + _ITERATION_SLACK
        out = np.empty((max_iters + 1, 2), dtype=np.float64)
        for turn in _steering_limits(max_turn):
            status, count, qx, qy, qhx, qhy = k.apf_leg(
                field, passable, px, py, hx, hy, gx, gy, nx, ny, has_next,
                options.attractive_gain, options.repulsive_gain, options.influence_distance,
                options.goal_exponent, options.step_size, options.switch_radius, turn, _STALL_STEPS,
                max_iters, out)
            if status == k.SWITCHED or status == k.ARRIVED:
                pieces.append(out[:count].copy())
                px, py, hx, hy = qx, qy, qhx, qhy
                break
        else:
            # Straight to this leg's key node from where the leg began.
            fallbacks += 1
            pieces.append(padded[target:target + 1])
            hx, hy = _unit(padded[target] - np.array([px, py]))
            px, py = gx, gy
        target += 1
    points = np.concatenate(pieces) - 1.0
    points[0] = keys[0]
    points[-1] = keys[-1]
    return SmoothResult(points, fallbacks)


def _steering_limits(max_turn: float) -> tuple[float, ...]:
    """The steering limit, then tighter turns for a leg that failed with it (a corner with little room)."""
    limits = tuple(max_turn * f for f in _RETRY_TURN_FACTORS if max_turn * f <= math.pi / 2 + 1e-9)
    return limits or (max_turn,)


def _unit(v: np.ndarray) -> tuple[float, float]:
    n = math.hypot(v[0], v[1])
    return (float(v[0] / n), float(v[1] / n)) if n > 0 else (1.0, 0.0)

