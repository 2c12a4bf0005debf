"""The trajectory planner: limits kept, the target reached exactly, determinism, continuity."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from can_protocol.errors import InvalidInput
from drive.control.trajectory import (
    MotionLimits,
    MotionState,
    Trajectory,
    plan_move,
    plan_speed_change,
)

REL = 1e-9
"""Relative float tolerance on a limit."""

positions = st.floats(-1e5, 1e5, allow_nan=False)
limits = st.builds(
    MotionLimits,
    st.floats(1e-2, 1e4),
    st.floats(1e-1, 1e6),
    st.one_of(st.just(math.inf), st.floats(1.0, 1e8)),
)


def _samples(tr: Trajectory, n: int = 2001) -> tuple[np.ndarray, np.ndarray]:
    """Times across the trajectory and a little after, and the states there (rows p, v, a)."""
    t = np.linspace(0.0, 1.1 * tr.duration, n)
    t = np.union1d(t, np.asarray(tr.times))
    return t, np.array([tr.at(float(x)) for x in t])


def _keeps_limits(tr: Trajectory, lim: MotionLimits) -> None:
    t, s = _samples(tr)
    assert np.all(np.abs(s[:, 1]) <= lim.v_max * (1.0 + REL))
    assert np.all(np.abs(s[:, 2]) <= lim.a_max * (1.0 + REL))
    assert all(abs(j) <= lim.j_max for j in tr.jerks)
    if math.isfinite(lim.j_max):  # the acceleration is continuous, within the jerk limit
        da = np.abs(np.diff(s[:, 2]))
        dt = 8.0 * np.finfo(float).eps * max(1.0, tr.duration)  # the times' own rounding
        assert np.all(da <= lim.j_max * (np.diff(t) * (1.0 + 1e-9) + dt) + 1e-9 * lim.a_max)


def _continuous(tr: Trajectory, lim: MotionLimits) -> None:
    """Each segment ends where the next starts (the acceleration too, when jerk-limited)."""
    ends = [
        _advance_to(tr.states[i], tr.jerks[i], tr.times[i + 1] - tr.times[i])
        for i in range(len(tr.times) - 1)
    ]
    last = len(tr.times) - 1
    ends.append(_advance_to(tr.states[last], tr.jerks[last], tr.duration - tr.times[last]))
    nexts = [*tr.states[1:], tr.end]
    scale_p = max(1.0, abs(tr.end.p), abs(tr.states[0].p))
    # Segment times are absolute: their differences carry a rounding of eps * duration.
    dt = 8.0 * np.finfo(float).eps * max(1.0, tr.duration)
    j = lim.j_max if math.isfinite(lim.j_max) else 0.0
    for e, n in zip(ends, nexts, strict=True):
        assert e.p == pytest.approx(n.p, rel=1e-9, abs=1e-9 * scale_p + lim.v_max * dt)
        assert e.v == pytest.approx(n.v, rel=1e-9, abs=1e-9 * lim.v_max + lim.a_max * dt)
        if j:
            assert e.a == pytest.approx(n.a, rel=1e-9, abs=1e-9 * lim.a_max + j * dt)


def _advance_to(s: MotionState, j: float, dt: float) -> MotionState:
    return MotionState(
        s.p + s.v * dt + s.a * dt**2 / 2 + j * dt**3 / 6,
        s.v + s.a * dt + j * dt**2 / 2,
        s.a + j * dt,
    )


@settings(max_examples=200, deadline=None)
@given(positions, positions, limits)
def test_move_keeps_limits_and_ends_exactly_on_target(
    start: float, target: float, lim: MotionLimits
) -> None:
    tr = plan_move(start, target, lim)
    _keeps_limits(tr, lim)
    _continuous(tr, lim)
    assert tr.at(tr.duration) == MotionState(target, 0.0, 0.0)
    assert tr.at(tr.duration + 1.0) == MotionState(target, 0.0, 0.0)
    assert tr.at(0.0).p == start
    # Never past the target on the way (no overshoot in the reference).
    _, s = _samples(tr)
    lo, hi = sorted((start, target))
    span = max(1.0, abs(start), abs(target))
    assert np.all((s[:, 0] >= lo - 1e-9 * span) & (s[:, 0] <= hi + 1e-9 * span))


@settings(max_examples=100, deadline=None)
@given(positions, positions, limits)
def test_identical_inputs_give_identical_profiles(
    start: float, target: float, lim: MotionLimits
) -> None:
    a, b = plan_move(start, target, lim), plan_move(start, target, lim)
    assert a == b
    t = np.linspace(0.0, a.duration, 101)
    assert [a.at(float(x)) for x in t] == [b.at(float(x)) for x in t]


@settings(max_examples=200, deadline=None)
@given(st.floats(-1.0, 1.0), st.floats(-1.0, 1.0), limits)
def test_speed_change_keeps_limits_and_holds_the_target_speed(
    w0: float, w1: float, lim: MotionLimits
) -> None:
    tr = plan_speed_change(w0 * lim.v_max, w1 * lim.v_max, lim)
    _keeps_limits(tr, lim)
    _continuous(tr, lim)
    assert tr.at(tr.duration).v == w1 * lim.v_max
    assert tr.at(tr.duration + 5.0).a == 0.0


@settings(max_examples=100, deadline=None)
@given(st.floats(-1.0, 1.0), st.floats(-1.0, 1.0), limits)
def test_identical_inputs_give_identical_speed_changes(
    w0: float, w1: float, lim: MotionLimits
) -> None:
    a = plan_speed_change(w0 * lim.v_max, w1 * lim.v_max, lim)
    b = plan_speed_change(w0 * lim.v_max, w1 * lim.v_max, lim)
    assert a == b
    t = np.linspace(0.0, 1.1 * a.duration, 101)
    assert [a.at(float(x)) for x in t] == [b.at(float(x)) for x in t]


@settings(max_examples=200, deadline=None)
@given(positions, st.floats(1e-9, 1e-2), st.sampled_from([1.0, -1.0]), limits)
def test_a_move_of_less_than_a_count_keeps_limits_and_ends_on_target(
    start: float, distance: float, sign: float, lim: MotionLimits
) -> None:
    """Down to a nanoradian (a 2^20-count encoder's count is 6e-6 rad), from anywhere within
    the range: the planner's closed forms stay within the limits and end on the target."""
    target = start + sign * distance
    tr = plan_move(start, target, lim)
    _keeps_limits(tr, lim)
    assert tr.at(tr.duration) == MotionState(target, 0.0, 0.0)
    _, s = _samples(tr)
    lo, hi = sorted((start, target))
    span = max(1.0, abs(start), abs(target))
    assert np.all((s[:, 0] >= lo - 1e-9 * span) & (s[:, 0] <= hi + 1e-9 * span))


def test_s_curve_move_of_ten_turns_at_2000_rpm() -> None:
    """The bench's move: the jerk-limited profile is longer than the trapezoid by a / j and
    reaches 2000 r/min (the distance is long enough)."""
    v = 2000.0 * math.pi / 30.0
    a = 20_000.0 * math.pi / 30.0
    s = plan_move(0.0, 20.0 * math.pi, MotionLimits(v, a, 20.0 * a))
    trap = plan_move(0.0, 20.0 * math.pi, MotionLimits(v, a))
    assert s.duration - trap.duration == pytest.approx(1.0 / 20.0)
    assert max(abs(s.at(x).v) for x in np.linspace(0.0, s.duration, 1001)) == pytest.approx(v)
    # 10 turns at 2000 r/min: 0.3 s of cruise and ramps of 0.1 s, plus a / j.
    assert trap.duration == pytest.approx(0.4)


def test_short_move_peaks_below_v_max() -> None:
    lim = MotionLimits(100.0, 10.0, 10.0)
    tr = plan_move(0.0, 1.0, lim)
    peak = max(abs(tr.at(x).v) for x in np.linspace(0.0, tr.duration, 2001))
    assert peak < 100.0
    assert tr.at(tr.duration).p == 1.0


@pytest.mark.parametrize(
    ("limits", "word"),
    [
        (MotionLimits(math.nan, 1.0, 1.0), "v_max"),
        (MotionLimits(1.0, 0.0, 1.0), "a_max"),
        (MotionLimits(1.0, 1.0, -1.0), "j_max"),
        (MotionLimits(math.inf, 1.0, 1.0), "v_max"),
        (MotionLimits(1.0, math.inf, 1.0), "a_max"),
    ],
)
def test_bad_limits_are_refused_in_one_line(limits: MotionLimits, word: str) -> None:
    with pytest.raises(InvalidInput, match=word) as err:
        plan_move(0.0, 1.0, limits)
    assert "\n" not in str(err.value)


def test_bad_targets_are_refused() -> None:
    lim = MotionLimits(1.0, 1.0, 1.0)
    with pytest.raises(InvalidInput, match="target"):
        plan_move(0.0, math.nan, lim)
    with pytest.raises(InvalidInput, match="start"):
        plan_move(math.inf, 0.0, lim)
    with pytest.raises(InvalidInput, match="beyond v_max"):
        plan_speed_change(0.0, 2.0, lim)


@pytest.mark.parametrize("distance", [5e-324, -5e-324])
def test_a_distance_below_float_resolution_steps_to_the_target(distance: float) -> None:
    """A subnormal distance gives a peak speed of 0 (its square root underflows): no division
    by it (once a ZeroDivisionError), the start at 0, the target after the shortest time."""
    tr = plan_move(0.0, distance, MotionLimits(1.0, 0.5))
    assert tr.at(0.0) == MotionState(0.0, 0.0, 0.0)
    assert tr.at(tr.duration) == MotionState(distance, 0.0, 0.0)
    assert 0.0 < tr.duration < 1e-300
