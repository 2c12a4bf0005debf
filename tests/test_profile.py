"""Profiles: steps, ramps, plain data and its errors."""

from __future__ import annotations

import dataclasses

import pytest
from hypothesis import given
from hypothesis import strategies as st

from drive.files import Profile


def test_constant() -> None:
    p = Profile.constant(5.0)
    assert [p.value(t) for t in (-1.0, 0.0, 1e9)] == [5.0, 5.0, 5.0]


def test_steps_are_right_continuous_and_hold_their_ends() -> None:
    p = Profile.steps([(0.0, 0.0), (0.1, 5.0), (0.3, 0.0)])
    assert p.value(-1.0) == 0.0
    assert p.value(0.0999999) == 0.0
    assert p.value(0.1) == 5.0
    assert p.value(0.2) == 5.0
    assert p.value(0.3) == 0.0
    assert p.value(10.0) == 0.0


def test_ramp_and_points() -> None:
    r = Profile.ramp(0.1, 0.3, 200.0, 400.0)
    assert [r.value(t) for t in (0.0, 0.1, 0.2, 0.3, 1.0)] == pytest.approx(
        [200.0, 200.0, 300.0, 400.0, 400.0]
    )
    # A ramp up, a hold, a step down at 0.5 (repeated instant).
    p = Profile.points([(0.0, 0.0), (0.2, 10.0), (0.5, 10.0), (0.5, 2.0), (0.6, 4.0)])
    assert p.value(0.05) == pytest.approx(2.5)
    assert p.value(0.4999) == pytest.approx(10.0)
    assert p.value(0.5) == pytest.approx(2.0)
    assert p.value(0.55) == pytest.approx(3.0)
    assert p.end == 0.6
    assert p.start == 0.0


def test_is_frozen_and_compares_by_knots() -> None:
    p = Profile.steps([(0.0, 1.0), (1.0, 2.0)])
    with pytest.raises(dataclasses.FrozenInstanceError):
        p.times = (0.0,)  # type: ignore[misc]
    assert p == Profile.steps([(0.0, 1.0), (1.0, 2.0)])
    assert p != Profile.steps([(0.0, 1.0), (1.0, 3.0)])


# What tomllib returns for a scenario file's profiles (Python 3.10 has no tomllib):
#   speed_ref_rpm = 300.0
#   tau_load = { points = [[0.0, 0.0], [0.1, 5.0], [0.3, 0.0]] }
#   ramped = { points = [[0.0, 0.0], [0.1, 5.0]], ramp = true }
#   segments = [{ t = 0.0, value = 200.0 }, { t = 0.05, value = 400.0 },
#               { t = 0.2, value = 100.0, ramp = 0.1 }, { t = 0.3, value = 0.0 }]
SCENARIO = {
    "speed_ref_rpm": 300.0,
    "tau_load": {"points": [[0.0, 0.0], [0.1, 5.0], [0.3, 0.0]]},
    "ramped": {"points": [[0.0, 0.0], [0.1, 5.0]], "ramp": True},
    "segments": [
        {"t": 0.0, "value": 200.0},
        {"t": 0.05, "value": 400.0},
        {"t": 0.2, "value": 100.0, "ramp": 0.1},
        {"t": 0.3, "value": 0.0},
    ],
}


def test_from_toml_data() -> None:
    data = SCENARIO
    assert Profile.from_data(data["speed_ref_rpm"]) == Profile.constant(300.0)
    assert Profile.from_data(data["tau_load"]) == Profile.steps(
        [(0.0, 0.0), (0.1, 5.0), (0.3, 0.0)]
    )
    assert Profile.from_data(data["ramped"]).value(0.05) == pytest.approx(2.5)
    seg = Profile.from_data(data["segments"])
    assert [seg.value(t) for t in (0.0, 0.05, 0.2, 0.25, 0.2999, 0.3, 1.0)] == pytest.approx(
        [200.0, 400.0, 400.0, 250.0, 100.3, 0.0, 0.0]
    )


@given(
    st.lists(
        st.tuples(st.floats(-10.0, 10.0), st.floats(-1e3, 1e3)),
        min_size=1,
        max_size=8,
        unique_by=lambda x: x[0],
    ),
    st.floats(-20.0, 20.0),
)
def test_to_data_round_trips(points: list[tuple[float, float]], t: float) -> None:
    p = Profile.steps(sorted(points))
    q = Profile.from_data(p.to_data())
    assert q == p
    assert q.value(t) == p.value(t)


@pytest.mark.parametrize(
    ("data", "message"),
    [
        ("fast", "must be a number"),
        (True, "must be a number"),
        ({"pointz": [[0, 1]]}, "unknown key 'pointz'"),
        ({"ramp": True}, "missing key 'points'"),
        ({"points": []}, "non-empty list"),
        ({"points": [[0.0, 1.0, 2.0]]}, r"point 0: expected \[t, value\]"),
        ({"points": [[0.0, "x"]]}, "point 0: value must be a finite number"),
        ({"points": [[0.0, 1.0], [0.0, 2.0]]}, "point 1: t = 0.0 must come after"),
        ({"points": [[1.0, 1.0], [0.0, 2.0]], "ramp": True}, "point 1"),
        ({"points": [[0.0, 1.0]], "ramp": "yes"}, "'ramp' must be true or false"),
        ([], "empty list"),
        ([{"t": 0.0}], "entry 0: missing key 'value'"),
        ([{"t": 0.0, "value": 1.0, "ramp": 0.1}], "cannot ramp"),
        ([{"t": 0.0, "value": 1.0}, {"t": 0.0, "value": 2.0}], "entry 1"),
        ([{"t": 0.0, "value": 1.0}, {"t": 1.0, "value": 2.0, "ramp": -1}], "'ramp' must be >= 0"),
        (
            [{"t": 0, "value": 1}, {"t": 1, "value": 2, "ramp": 0.5}, {"t": 1.2, "value": 0}],
            r"entry 2: t = 1.2 s must come after .*ends at 1.5 s",
        ),
        ([{"t": 0.0, "value": float("nan")}], "entry 0: 'value' must be a finite number"),
        ([{"t": 0.0, "value": 1.0, "slope": 2}], "entry 0: unknown key 'slope'"),
        ([3.0], "entry 0: expected a table"),
    ],
)
def test_bad_data_is_refused_with_a_clear_message(data: object, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        Profile.from_data(data)


def test_bad_knots_are_refused() -> None:
    with pytest.raises(ValueError, match="at least one"):
        Profile((), ())
    with pytest.raises(ValueError, match="2 times but 1 values"):
        Profile((0.0, 1.0), (1.0,))
    with pytest.raises(ValueError, match="must not decrease"):
        Profile((1.0, 0.0), (1.0, 1.0))
    with pytest.raises(ValueError, match="more than twice"):
        Profile((1.0, 1.0, 1.0), (1.0, 2.0, 3.0))
    with pytest.raises(ValueError, match="must end after"):
        Profile.ramp(1.0, 1.0, 0.0, 1.0)
