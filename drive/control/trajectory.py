"""Trajectories: trapezoidal and jerk-limited (S-curve) profiles of a move or a speed change.

Sans-I/O and pure: a ``Trajectory`` is a list of constant-jerk segments planned once from the
limits, then read at any time as position, velocity and acceleration. A position move ends at
rest exactly on its target; a speed change holds its final speed. docs/control.md,
"Position loop".
"""

from __future__ import annotations

import math
from bisect import bisect_right
from dataclasses import dataclass
from typing import NamedTuple

from can_protocol.errors import InvalidInput


class MotionLimits(NamedTuple):
    """The limits a trajectory keeps to (all magnitudes, positive).

    Attributes
    ----------
    v_max : float
        Speed, rad/s.
    a_max : float
        Acceleration, rad/s^2.
    j_max : float
        Jerk, rad/s^3; ``math.inf`` gives a trapezoidal profile (the acceleration steps).
    """

    v_max: float
    a_max: float
    j_max: float = math.inf

    def check(self) -> MotionLimits:
        """The limits, checked.

        Raises
        ------
        InvalidInput
            One line naming the first limit that is not a positive number (v_max and a_max
            finite; j_max may be inf).
        """
        for name, value, may_be_inf in (
            ("v_max", self.v_max, False),
            ("a_max", self.a_max, False),
            ("j_max", self.j_max, True),
        ):
            if math.isnan(value) or value <= 0.0 or (math.isinf(value) and not may_be_inf):
                raise InvalidInput(
                    f"trajectory limit {name} must be a positive number, got {value!r}"
                )
        return self


class MotionState(NamedTuple):
    """A trajectory's reference at one instant: position (rad), velocity (rad/s),
    acceleration (rad/s^2)."""

    p: float
    v: float
    a: float


@dataclass(frozen=True)
class Trajectory:
    """Constant-jerk segments from ``start``; after the last, the final state holds.

    Attributes
    ----------
    times : tuple of float
        Start of each segment, s (the first is 0).
    states : tuple of MotionState
        The state at the start of each segment.
    jerks : tuple of float
        Each segment's jerk, rad/s^3.
    end : MotionState
        The state from ``duration`` on: a move's target at rest, exactly.
    duration : float
        When the last segment ends, s.
    """

    times: tuple[float, ...]
    states: tuple[MotionState, ...]
    jerks: tuple[float, ...]
    end: MotionState
    duration: float

    def at(self, t: float) -> MotionState:
        """The reference at time ``t``, s (before 0: the start; from ``duration``: ``end``)."""
        if t >= self.duration:
            end = self.end
            # A speed held after a speed change moves the position on.
            return MotionState(end.p + end.v * (t - self.duration), end.v, 0.0)
        if t < 0.0:  # at rest in acceleration before the start (a trapezoid steps at 0)
            s = self.states[0]
            return MotionState(s.p + s.v * t, s.v, 0.0)
        i = bisect_right(self.times, t) - 1
        return _advance(self.states[i], self.jerks[i], t - self.times[i])


def _advance(s: MotionState, j: float, dt: float) -> MotionState:
    """The state ``dt`` s after ``s`` under jerk ``j``."""
    return MotionState(
        s.p + dt * (s.v + dt * (s.a / 2.0 + dt * j / 6.0)),
        s.v + dt * (s.a + dt * j / 2.0),
        s.a + dt * j,
    )


def _ramp(dv: float, lim: MotionLimits) -> list[tuple[float, float, float]]:
    """Segments (duration, acceleration at its start, jerk) taking the speed up by ``dv`` > 0
    from rest acceleration to rest acceleration."""
    a, j = lim.a_max, lim.j_max
    if math.isinf(j):
        return [(dv / a, a, 0.0)]
    if dv * j >= a * a:  # the acceleration reaches a_max: jerk, hold, jerk
        t_j = a / j
        return [(t_j, 0.0, j), (dv / a - t_j, a, 0.0), (t_j, a, -j)]
    t_j = math.sqrt(dv / j)  # a triangle of acceleration, peak j t_j < a_max
    return [(t_j, 0.0, j), (t_j, j * t_j, -j)]


def _ramp_time(dv: float, lim: MotionLimits) -> float:
    """How long ``_ramp`` takes, s: a ramp's distance from rest is dv times half of it."""
    return sum(seg[0] for seg in _ramp(dv, lim))


def _peak_speed(distance: float, lim: MotionLimits) -> float:
    """The speed a rest-to-rest move of ``distance`` > 0 can peak at: v_max, or the speed whose
    two ramps cover the distance alone (closed forms of v T_ramp(v) = distance)."""
    v, a, j = lim.v_max, lim.a_max, lim.j_max
    if v * _ramp_time(v, lim) <= distance:
        return v
    if math.isinf(j):
        return math.sqrt(distance * a)
    # With a_max reached, T_ramp = v / a + a / j: v^2 / a + v a / j = distance.
    c = a / j
    v_a = 0.5 * a * (-c + math.sqrt(c * c + 4.0 * distance / a))
    if v_a * j >= a * a:
        return v_a
    # Without, T_ramp = 2 sqrt(v / j): 2 v^1.5 / sqrt(j) = distance.
    return (0.5 * distance * math.sqrt(j)) ** (2.0 / 3.0)


def _build(
    start: MotionState, pieces: list[tuple[float, float, float]], sign: float, end: MotionState
) -> Trajectory:
    """The trajectory of segments (duration, acceleration at start, jerk), mirrored by ``sign``;
    each segment's start state is integrated from the last, its acceleration taken as planned
    (a trapezoid's acceleration steps between segments)."""
    times: list[float] = []
    states: list[MotionState] = []
    jerks: list[float] = []
    t = 0.0
    s = start
    for dt, a0, j in pieces:
        if dt <= 0.0:
            continue
        s = MotionState(s.p, s.v, sign * a0)
        times.append(t)
        states.append(s)
        jerks.append(sign * j)
        s = _advance(s, sign * j, dt)
        t += dt
    if not times:  # nothing to do: the end state from the start
        return Trajectory((0.0,), (end,), (0.0,), end, 0.0)
    return Trajectory(tuple(times), tuple(states), tuple(jerks), end, t)


def _finite(name: str, value: float) -> float:
    if not math.isfinite(value):
        raise InvalidInput(f"trajectory {name} must be a finite number, got {value!r}")
    return value


def plan_move(start: float, target: float, limits: MotionLimits) -> Trajectory:
    """A rest-to-rest move from ``start`` to ``target`` (rad) within the limits.

    The peak speed is v_max, or lower where the distance is too short to reach it; the
    acceleration phases are mirror images. From ``duration`` on the position is ``target``
    exactly.

    Raises
    ------
    InvalidInput
        A position that is not finite, or a limit that is not a positive number.
    """
    lim = limits.check()
    distance = _finite("target", target) - _finite("start", start)
    end = MotionState(target, 0.0, 0.0)
    if distance == 0.0:
        return _build(end, [], 1.0, end)
    d = abs(distance)
    v = _peak_speed(d, lim)
    if v == 0.0:
        # A distance whose peak speed underflows (subnormal): the reference steps to the
        # target after the shortest time a float holds, never a division by that speed.
        return _build(MotionState(start, 0.0, 0.0), [(math.ulp(0.0), 0.0, 0.0)], 1.0, end)
    up = _ramp(v, lim)
    cruise = (d - v * _ramp_time(v, lim)) / v
    down = [(dt, -a0, -j) for dt, a0, j in up]
    pieces = [*up, (cruise, 0.0, 0.0), *down]
    return _build(MotionState(start, 0.0, 0.0), pieces, math.copysign(1.0, distance), end)


def plan_speed_change(start_speed: float, target_speed: float, limits: MotionLimits) -> Trajectory:
    """A speed change from ``start_speed`` to ``target_speed`` (rad/s), position from 0 (rad);
    the target speed holds from ``duration`` on.

    Raises
    ------
    InvalidInput
        A speed that is not finite or beyond v_max, or a limit that is not a positive number.
    """
    lim = limits.check()
    for name, w in (("start speed", start_speed), ("target speed", target_speed)):
        if abs(_finite(name, w)) > lim.v_max:
            raise InvalidInput(
                f"trajectory {name} {w:g} rad/s is beyond v_max = {lim.v_max:g} rad/s"
            )
    dv = target_speed - start_speed
    start = MotionState(0.0, start_speed, 0.0)
    if dv == 0.0:
        return _build(start, [], 1.0, start)
    pieces = _ramp(abs(dv), lim)
    t = _ramp_time(abs(dv), lim)
    end = MotionState(0.5 * (start_speed + target_speed) * t, target_speed, 0.0)
    return _build(start, pieces, math.copysign(1.0, dv), end)
