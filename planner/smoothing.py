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
key node or at a switch point from which this key node was in sight. Given a length budget (the A* path's
length, from :func:`planner.plan`), a leg is also replaced when keeping it could make the whole path longer
than the budget. A cost budget (the grid path's :func:`planner.metrics.path_cost`, on a costed map with
``cost_travel_multiplier > 0``) works the same way: a leg is kept only if its cost plus the cost of the
straight way on along the key nodes fits, and that straight way costs no more than the key path's rest,
whose cost is at most the grid path's (see :func:`planner.key_nodes`); so the result never costs more than
the grid path, and never enters an inscribed or lethal cell (those are not passable). A costed leg also may
not run through a cell costlier than the costliest cell of the key segments it replaces, so smoothing does
not take the path nearer to walls than the key path went. Where the mix of
curves and fallbacks would turn harder per pixel than the key-node path itself (narrow corridors), the
key-node path is returned. Taut key nodes (``key_nodes="taut"``) touch the corners they wrap, where no curve
passes inside; where their legs fall back on a short path, the legs are tried again through the free cells
beside the corners (:func:`planner._taut.cell_guides`) and the answer that curves more is kept.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from . import _inputs, _taut
from . import _kernels as k
from .costmap import MAX_NON_OBSTACLE, PreparedMap, as_prepared
from .errors import InvalidArgumentError
from .grid import Grid
from .metrics import max_turn_per_px, path_length
from .options import PlanOptions, check_number

#: A leg may take this many times its straight length in steps (plus a constant) before it is given up.
_ITERATION_FACTOR = 4.0
_ITERATION_SLACK = 64
#: Steps without getting closer to the local goal before the leg counts as stalled.
_STALL_STEPS = 48
#: A leg that fails is tried again with the steering limit multiplied by these (up to 90 deg per step);
#: sharper than that is no smoother than the key-node corner it replaces.
_RETRY_TURN_FACTORS = (1.0, 2.0, 4.0)
#: After this many legs, a path where most legs fell back stops trying: its curves and fallbacks would turn
#: harder than the key-node path, which is then the answer anyway (saves the time on maze-like maps).
_GIVE_UP_AFTER_LEGS = 16
#: From this many legs on (then at every doubling), a path with fallbacks whose settled part already turns
#: harder per pixel than the whole key path stops: the end rule would return the key path anyway.
_TURN_CHECK_FIRST = 8
#: Taut key nodes whose curves were rejected are tried again through the cells beside them only on paths of
#: fewer legs than this (the first turn check's leg: a longer rejected path is cluttered, see smooth_apf).
_RETRY_MAX_LEGS = 8


@dataclass(frozen=True)
class SmoothResult:
    waypoints: np.ndarray  # (M, 2) float64, the first and last exactly the key path's
    fallbacks: int


def smooth_apf(map_: Grid | PreparedMap, key_nodes: np.ndarray, options: PlanOptions | None = None, *,
               max_length: float | None = None, max_cost: float | None = None,
               start_heading: tuple[float, float] | None = None) -> SmoothResult:
    """Smooth a key-node path with the APF (see the module docstring); ``options`` default to PlanOptions().

    With ``max_length`` (at least the key path's length) the result is never longer: a leg is kept only if,
    after it, going straight along the key nodes would still fit (that straight way is always clear, see
    above), so the budget holds by induction and the end result fits. ``max_cost`` (at least the key path's
    :func:`planner.metrics.path_cost` with ``options.cost_travel_multiplier``) bounds the cost the same way.
    ``start_heading`` (a pixel direction ``[dx, dy]``, e.g. a start pose's yaw) is the robot's heading at the
    first key node (default: towards the second); the first leg then turns from it by at most the steering
    limit per step (2x or 4x on a retry, as for every leg). Only where that leg fits (clear, within the
    budgets: on a straight way the length budget leaves no room for a curve); else it falls back as any
    leg does.
    """
    if options is not None and not isinstance(options, PlanOptions):
        raise InvalidArgumentError(f"options must be a PlanOptions or None, got {type(options).__name__}",
                                   field="options", value=repr(options))
    options = options or PlanOptions()
    prepared = as_prepared(map_, options.robot_radius)
    # the legs' buffers are sized from the key path's chords and the kernels index the field with its points
    # unchecked: a key node far off the map asked for gigabytes (MemoryError), a NaN came back as a waypoint
    keys = _inputs.polyline(key_nodes, "key_nodes")
    _inputs.on_map(keys, "key_nodes", prepared.width, prepared.height, margin=0.5)
    padded = prepared.to_padded(keys)
    for i in range(len(keys) - 1):  # the straight way along the key nodes is every leg's fallback: it must be clear
        if not k.segment_clear(prepared.passable, padded[i, 0], padded[i, 1], padded[i + 1, 0], padded[i + 1, 1]):
            raise InvalidArgumentError(f"key_nodes[{i}] {keys[i].tolist()} to key_nodes[{i + 1}] "
                                       f"{keys[i + 1].tolist()} is not in line of sight (planner.line_of_sight): "
                                       f"the straight way along the key nodes must be clear", field=f"key_nodes[{i}]",
                                       value=keys[i].tolist())
    for name, budget in (("max_length", max_length), ("max_cost", max_cost)):
        if budget is not None:  # a NaN budget was no budget, a negative one refused every leg silently
            check_number(name, budget, low=0.0, high=float(np.finfo(np.float64).max))
    if start_heading is not None:
        heading = _inputs.polyline([start_heading], "start_heading")[0]
        if not np.hypot(*heading) > 0:
            raise InvalidArgumentError(f"start_heading {heading.tolist()} has no direction: give [dx, dy] not both 0",
                                       field="start_heading", value=heading.tolist())
        start_heading = (float(heading[0]), float(heading[1]))
    return smooth_key_path(prepared, keys, options, max_length=max_length, max_cost=max_cost,
                           start_heading=start_heading)


def smooth_key_path(prepared: PreparedMap, key_nodes: np.ndarray, options: PlanOptions, *,
                    max_length: float | None = None, max_cost: float | None = None,
                    start_heading: tuple[float, float] | None = None) -> SmoothResult:
    """:func:`smooth_apf` of a key path a plan made (on the map, its segments clear), unchecked."""
    keys = np.asarray(key_nodes, dtype=np.float64)
    if len(keys) < 2:
        return SmoothResult(keys.copy(), 0)
    first, rejected = _smooth(prepared, keys, keys, options, max_length, max_cost, start_heading)
    costed = prepared.costed and options.cost_travel_multiplier > 0
    # a path of many legs where the curves were rejected is a cluttered map: trying again is no use there (and
    # the answer does not depend on when the turn check stopped the legs)
    cluttered = rejected and len(keys) - 1 >= _RETRY_MAX_LEGS
    if first.fallbacks == 0 or cluttered or costed or np.array_equal(keys, np.rint(keys)):
        return first
    # taut key nodes touch the corners they wrap, where no curve can pass inside: try again through the free
    # cells beside them, and keep whichever answer curves more (fewer straight fallbacks; a tie keeps the first)
    guides = prepared.from_padded(_taut.cell_guides(prepared.passable, prepared.to_padded(keys), _taut.MARGIN))
    if max_length is not None and path_length(guides) > max_length:
        return first
    second, _ = _smooth(prepared, guides, keys, options, max_length, max_cost, start_heading)
    return second if second.fallbacks < first.fallbacks else first


def _smooth(prepared: PreparedMap, keys: np.ndarray, answer: np.ndarray, options: PlanOptions,
            max_length: float | None, max_cost: float | None,
            start_heading: tuple[float, float] | None) -> tuple[SmoothResult, bool]:
    """The legs through ``keys``; where they turn harder than ``answer`` (the key path), ``answer``, and
    then True (the curves were rejected)."""
    run = _LegRunner(prepared, prepared.to_padded(keys), options, max_length, max_cost)
    smoothed = run.smooth(start_heading)
    if smoothed is None:
        return SmoothResult(answer.copy(), len(answer) - 1), True
    points = prepared.from_padded(smoothed)
    points[0] = keys[0]
    points[-1] = keys[-1]
    if run.fallbacks and max_turn_per_px(points) > max_turn_per_px(answer):
        # Where few legs could be curved (narrow corridors), joining curves to straight fallbacks can turn
        # harder than the key-node path itself: then the key-node path is the smoother answer.
        return SmoothResult(answer.copy(), len(answer) - 1), True
    return SmoothResult(points, run.fallbacks), False


@dataclass(frozen=True, slots=True)
class _Leg:
    """One accepted stretch of the output: its points and length, where it left the robot (and heading),
    whether it ended by switching early to the next key node, and where it began."""

    points: np.ndarray
    length: float
    cost: float
    end: tuple[float, float]
    heading: tuple[float, float]
    switched: bool
    start: tuple[float, float]
    start_heading: tuple[float, float]


class _LegRunner:
    #: every leg in one compiled call (False: the Python loop below, which tests compare it against)
    compiled = True

    def __init__(self, prepared: PreparedMap, keys: np.ndarray, options: PlanOptions, max_length: float | None,
                 max_cost: float | None) -> None:
        self.fallbacks = 0
        self.field = prepared.field
        self.sight_radius = prepared.sight_radius  # lets the field prove most steps clear, unwalked
        self.passable = prepared.passable
        self.keys = keys
        self.o = options
        self.turns = _steering_limits(options.max_turn_deg)
        self.budget = math.inf if max_length is None else max_length + 1e-9
        # the cost budget, only where costs steer the plan (else cost = length, and the length budget rules)
        self.costs = prepared.costs if prepared.costed and options.cost_travel_multiplier > 0 else None
        self.gains = (options.attractive_gain, options.repulsive_gain, options.influence_distance,
                      options.goal_exponent, options.step_size, options.switch_radius)
        self.cost_scale = options.cost_travel_multiplier / MAX_NON_OBSTACLE
        self.cost_budget = math.inf if max_cost is None or self.costs is None else max_cost + 1e-9
        if self.compiled:
            return  # smooth() runs every leg in one compiled call, which needs nothing more
        seg = np.hypot(*np.diff(keys, axis=0).T)
        self.to_go = np.concatenate([np.cumsum(seg[::-1])[::-1], [0.0]])  # key length from node i to the end
        if self.costs is not None:
            stats = [k.polyline_cost(self.costs, np.ascontiguousarray(keys[i:i + 2])) for i in range(len(keys) - 1)]
            seg_cost = np.array([length + self.cost_scale * integral for integral, length, _ in stats])
            self.cost_to_go = np.concatenate([np.cumsum(seg_cost[::-1])[::-1], [0.0]])
            # the costliest cell of each key segment: a leg may not run through a costlier one (nearer a wall)
            self.peak = np.array([worst for _, _, worst in stats] + [0])
        else:
            self.cost_to_go = self.to_go
        self.out = np.empty((256, 2), dtype=np.float64)  # reused by every leg, grown when a leg needs more

    def smooth(self, start_heading: tuple[float, float] | None = None) -> np.ndarray | None:
        """The smoothed path (padded frame), or None when most legs fell back (see _GIVE_UP_AFTER_LEGS)."""
        keys, last = self.keys, len(self.keys) - 1
        heading = _unit(keys[1] - keys[0]) if start_heading is None else _unit(np.asarray(start_heading))
        if self.compiled:  # every leg in one compiled call (the loop below, step for step)
            costed = self.costs is not None
            points, self.fallbacks, kept = k.apf_path(
                self.field, self.passable, self.sight_radius, np.ascontiguousarray(keys), heading[0], heading[1],
                self.budget, *self.gains, self.turns, _STALL_STEPS, _ITERATION_FACTOR, _ITERATION_SLACK,
                _TURN_CHECK_FIRST, _GIVE_UP_AFTER_LEGS, costed, self.costs if costed else k.NO_COSTS,
                self.cost_scale, self.cost_budget)
            return points if kept else None
        legs: list[_Leg] = []
        travelled, paid = 0.0, 0.0
        pos = (keys[0][0], keys[0][1])
        target = 1
        check_at = _TURN_CHECK_FIRST
        key_turn = None
        while target <= last:
            if target >= check_at and self.fallbacks:
                # the legs before the last are settled (a redo replaces the last one only), and a pixel arc
                # of theirs is one of the final path, so this turn per pixel can only grow
                check_at *= 2
                key_turn = max_turn_per_px(keys) if key_turn is None else key_turn
                if max_turn_per_px(np.concatenate([keys[:1]] + [leg.points for leg in legs[:-1]])) > key_turn:
                    return None
            leg = self._apf(pos, heading, target, allow_switch=target < last, travelled=travelled, paid=paid)
            if leg is None and legs and legs[-1].switched:
                # This leg began where the previous one switched early and no curve fits from there: redo
                # the previous leg so it arrives at its key node, then try this one again from that node.
                prev = legs.pop()
                travelled -= prev.length
                paid -= prev.cost
                redo = self._apf(prev.start, prev.start_heading, target - 1, allow_switch=False,
                                 travelled=travelled, paid=paid) or self._straight(prev.start, target - 1)
                legs.append(redo)
                travelled += redo.length
                paid += redo.cost
                pos, heading = redo.end, redo.heading
                continue
            if leg is None:
                leg = self._straight(pos, target)
                if target >= _GIVE_UP_AFTER_LEGS and 2 * self.fallbacks > target:
                    return None
            legs.append(leg)
            travelled += leg.length
            paid += leg.cost
            pos, heading = leg.end, leg.heading
            target += 1
        return np.concatenate([keys[:1]] + [leg.points for leg in legs])

    def _cost(self, points: np.ndarray) -> float:
        """:func:`planner.metrics.path_cost` of a padded-frame polyline (its length where nothing is costed)."""
        p = np.ascontiguousarray(points, dtype=np.float64)
        if self.costs is None:
            return float(k.polyline_length(p))
        integral, length, _ = k.polyline_cost(self.costs, p)
        return length + self.cost_scale * integral

    def _apf(self, pos, heading, target, *, allow_switch, travelled, paid) -> _Leg | None:
        keys = self.keys
        gx, gy = keys[target]
        nx, ny = keys[target + 1] if allow_switch else (gx, gy)
        chord = _hypot(gx - pos[0], gy - pos[1])
        max_iters = int(_ITERATION_FACTOR * chord / self.o.step_size) + _ITERATION_SLACK
        if len(self.out) <= max_iters:
            self.out = np.empty((2 * max_iters, 2), dtype=np.float64)
        for turn in self.turns:
            # the reference the compiled loop is tested against: every sight walked (no field proofs, sight
            # radius -1), no costs tracked on the way (peak limit -1): this loop costs each whole leg itself
            status, count, qx, qy, qhx, qhy, walked, *_ = k.apf_leg(
                self.field, self.passable, -1.0, pos[0], pos[1], heading[0], heading[1], gx, gy, nx, ny,
                allow_switch, *self.gains, turn, _STALL_STEPS, max_iters, self.out, k.NO_COSTS, -1)
            if status != k.SWITCHED and status != k.ARRIVED:
                continue
            switched = status == k.SWITCHED
            # the straight way on from where the leg ended: to the next key node (in sight after a switch)
            rest = _hypot(nx - qx, ny - qy) + self.to_go[target + 1] if switched else self.to_go[target]
            if travelled + walked + rest > self.budget:
                continue
            points = self.out[:count].copy()
            cost = walked
            if self.costs is not None:
                integral, length, worst = k.polyline_cost(self.costs, np.concatenate([np.array([pos]), points]))
                cost = length + self.cost_scale * integral
                if worst > max(self.peak[target - 1], self.peak[target] if switched else 0):
                    continue
                rest_cost = self._cost(np.array([[qx, qy], [nx, ny]])) + self.cost_to_go[target + 1] if switched \
                    else self.cost_to_go[target]
                if paid + cost + rest_cost > self.cost_budget:
                    continue
            return _Leg(points, walked, cost, (qx, qy), (qhx, qhy), switched, pos, heading)
        return None

    def _straight(self, pos, target) -> _Leg:
        """The fallback: straight to the key node, clear because the leg began at the previous key node or at
        a switch point from which this one was in sight."""
        self.fallbacks += 1
        end = self.keys[target]
        dx, dy = end[0] - pos[0], end[1] - pos[1]
        length = _hypot(dx, dy)
        cost = self._cost(np.array([pos, end])) if self.costs is not None else length
        heading = (dx / length, dy / length) if length > 0 else (1.0, 0.0)
        return _Leg(end[None, :].copy(), length, cost, (end[0], end[1]), heading, False, pos, (0.0, 0.0))


@functools.lru_cache(maxsize=64)
def _steering_limits(max_turn_deg: float) -> np.ndarray:
    """The steering limit (radians), then the wider ones a leg that failed with it tries (a corner with
    little room). Cached per option value; read-only, as the kernels take it."""
    max_turn = math.radians(max_turn_deg)
    limits = [max_turn * f for f in _RETRY_TURN_FACTORS if max_turn * f <= math.pi / 2 + 1e-9] or [max_turn]
    out = np.array(limits, dtype=np.float64)
    out.flags.writeable = False
    return out


def _hypot(x: float, y: float) -> float:
    """C's hypot, which the kernels' math.hypot is (Python's math.hypot rounds differently in about 0.6 % of
    cases), so the Python leg loop computes what the compiled one does, to the bit."""
    return float(np.hypot(x, y))


def _unit(v: np.ndarray) -> tuple[float, float]:
    n = math.hypot(v[0], v[1])
    return (float(v[0] / n), float(v[1] / n)) if n > 0 else (1.0, 0.0)

