"""Piecewise functions of time made of steps and linear ramps: references, loads, parameters.

A ``Profile`` is a list of knots ``(t_i, v_i)`` joined by straight lines; two knots at the same
instant make a step there (right-continuous), and the first and last values hold before and
after. ``Profile.from_data`` reads the three forms of a scenario file's profiles
(docs/inputs.md, "Scenario files"); ``value`` is a bisection, cheap enough for every period.
"""

from __future__ import annotations

import math
from bisect import bisect_right
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, TypeGuard

from can_protocol.errors import InvalidInput


def _number(x: object, what: str) -> float:
    # bool is an int in Python; in a scenario file it is surely a mistake for a number.
    if isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x):
        raise InvalidInput(f"{what} must be a finite number, got {x!r}")
    return float(x)


def _is_list(x: object) -> TypeGuard[Sequence[Any]]:
    """A list of plain data: a sequence, but not a string (which is a sequence of str too)."""
    return isinstance(x, Sequence) and not isinstance(x, (str, bytes))


def _point_pairs(raw: object) -> list[tuple[float, float]]:
    """The ``[t, value]`` pairs of a table's ``points``, as numbers."""
    if not _is_list(raw) or not raw:
        raise InvalidInput("profile: 'points' must be a non-empty list of [t, value] pairs")
    pts: list[tuple[float, float]] = []
    for i, p in enumerate(raw):
        if not _is_list(p) or len(p) != 2:
            raise InvalidInput(f"profile point {i}: expected [t, value], got {p!r}")
        pts.append((_number(p[0], f"profile point {i}: t"), _number(p[1], f"point {i}: value")))
    return pts


@dataclass(frozen=True)
class Profile:
    """Piecewise-linear function of time with steps.

    Parameters
    ----------
    times : tuple of float
        Knot instants, s, non-decreasing; an instant may appear twice (a step), not more.
    values : tuple of float
        Value at each knot, in the unit of whatever the profile describes.

    Raises
    ------
    InvalidInput
        If the knots are empty, of different lengths, not finite, decreasing or repeated more
        than twice.
    """

    times: tuple[float, ...]
    values: tuple[float, ...]
    _slopes: tuple[float, ...] = field(init=False, repr=False, compare=False)
    _end: float = field(init=False, repr=False, compare=False)
    _last: float = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        times = tuple(_number(t, f"profile time {i}") for i, t in enumerate(self.times))
        values = tuple(_number(v, f"profile value {i}") for i, v in enumerate(self.values))
        if not times:
            raise InvalidInput("a profile needs at least one point")
        if len(times) != len(values):
            raise InvalidInput(f"profile has {len(times)} times but {len(values)} values")
        for i in range(1, len(times)):
            if times[i] < times[i - 1]:
                raise InvalidInput(
                    f"profile times must not decrease: t[{i}] = {times[i]} < t[{i - 1}] = "
                    f"{times[i - 1]}"
                )
            if i >= 2 and times[i] == times[i - 2]:
                raise InvalidInput(f"profile time {times[i]} appears more than twice")
        slopes = tuple(
            (values[i + 1] - values[i]) / (times[i + 1] - times[i])
            if times[i + 1] > times[i]
            else 0.0
            for i in range(len(times) - 1)
        )
        object.__setattr__(self, "times", times)
        object.__setattr__(self, "values", values)
        object.__setattr__(self, "_slopes", slopes)
        object.__setattr__(self, "_end", times[-1])
        object.__setattr__(self, "_last", values[-1])

    # -- construction -----------------------------------------------------------------------

    @classmethod
    def constant(cls, value: float) -> Profile:
        """The same value at all times."""
        return cls((0.0,), (value,))

    @classmethod
    def steps(cls, points: Iterable[tuple[float, float]]) -> Profile:
        """Value ``v_i`` from ``t_i`` on (``[(t0, v0), (t1, v1), ...]``, t strictly increasing).

        Before ``t0`` the profile holds ``v0``.
        """
        pts = [(_number(t, "step time"), _number(v, "step value")) for t, v in points]
        if not pts:
            raise InvalidInput("a step profile needs at least one (t, value) pair")
        times: list[float] = [pts[0][0]]
        values: list[float] = [pts[0][1]]
        for t, v in pts[1:]:
            if t <= times[-1]:
                raise InvalidInput(f"step times must increase strictly: {t} after {times[-1]}")
            times += [t, t]
            values += [values[-1], v]
        return cls(tuple(times), tuple(values))

    @classmethod
    def points(cls, points: Iterable[tuple[float, float]]) -> Profile:
        """Straight lines through ``[(t0, v0), (t1, v1), ...]``; a repeated t makes a step."""
        pts = list(points)
        return cls(tuple(p[0] for p in pts), tuple(p[1] for p in pts))

    @classmethod
    def ramp(cls, t0: float, t1: float, v0: float, v1: float) -> Profile:
        """``v0`` until ``t0``, linear to ``v1`` at ``t1`` (s, t1 > t0), then ``v1``."""
        if not t1 > t0:
            raise InvalidInput(f"a ramp must end after it starts: t0 = {t0}, t1 = {t1}")
        return cls((t0, t1), (v0, v1))

    @classmethod
    def from_data(cls, data: Any) -> Profile:
        """A profile from plain data (see the module docstring for the three forms).

        Raises
        ------
        InvalidInput
            With a message naming the entry and the key at fault.
        """
        if isinstance(data, Profile):
            return data
        if isinstance(data, (int, float)) and not isinstance(data, bool):
            return cls.constant(_number(data, "profile constant"))
        if isinstance(data, Mapping):
            return cls._from_points_table(data)
        if _is_list(data):
            return cls._from_segments(data)
        raise InvalidInput(
            "a profile must be a number, a table with 'points' or a list of segments, got "
            f"{type(data).__name__}"
        )

    @classmethod
    def _from_points_table(cls, data: Mapping[str, Any]) -> Profile:
        unknown = sorted(set(data) - {"points", "ramp"})
        if unknown:
            raise InvalidInput(f"profile: unknown key {unknown[0]!r} (allowed: points, ramp)")
        if "points" not in data:
            raise InvalidInput("profile: missing key 'points'")
        ramp = data.get("ramp", False)
        if not isinstance(ramp, bool):
            raise InvalidInput(f"profile: 'ramp' must be true or false, got {ramp!r}")
        pts = _point_pairs(data["points"])
        for i in range(1, len(pts)):
            if pts[i][0] < pts[i - 1][0] or (not ramp and pts[i][0] == pts[i - 1][0]):
                raise InvalidInput(
                    f"profile point {i}: t = {pts[i][0]} must come after {pts[i - 1][0]}"
                )
        return cls.points(pts) if ramp else cls.steps(pts)

    @classmethod
    def _from_segments(cls, data: Sequence[Any]) -> Profile:
        if not data:
            raise InvalidInput("profile: an empty list of segments")
        times: list[float] = []
        values: list[float] = []
        prev_t = 0.0
        for i, entry in enumerate(data):
            if not isinstance(entry, Mapping):
                raise InvalidInput(f"profile entry {i}: expected a table, got {entry!r}")
            unknown = sorted(set(entry) - {"t", "value", "ramp"})
            if unknown:
                raise InvalidInput(
                    f"profile entry {i}: unknown key {unknown[0]!r} (allowed: t, value, ramp)"
                )
            for key in ("t", "value"):
                if key not in entry:
                    raise InvalidInput(f"profile entry {i}: missing key {key!r}")
            t = _number(entry["t"], f"profile entry {i}: 't'")
            v = _number(entry["value"], f"profile entry {i}: 'value'")
            ramp = _number(entry.get("ramp", 0.0), f"profile entry {i}: 'ramp'")
            if ramp < 0:
                raise InvalidInput(f"profile entry {i}: 'ramp' must be >= 0 s, got {ramp}")
            if i == 0:
                if ramp:
                    raise InvalidInput("profile entry 0 sets the initial value and cannot ramp")
                times.append(t)
                values.append(v)
                prev_t = t
                continue
            if times[-1] - 1e-9 * max(1.0, abs(t)) <= t < times[-1]:
                # 0.2 + 0.1 > 0.3 in floating point: a ramp meant to end exactly where the next
                # entry starts must not be refused for a rounding error.
                times[-1] = t
            if t <= prev_t or t < times[-1]:
                raise InvalidInput(
                    f"profile entry {i}: t = {t} s must come after the previous entry "
                    f"(t = {prev_t} s) and its ramp (ends at {times[-1]} s)"
                )
            if t > times[-1]:
                times.append(t)
                values.append(values[-1])
            # t == times[-1] here means the previous ramp ends at t: a step (ramp 0) or a new
            # ramp can start right there.
            times.append(t + ramp)
            values.append(v)
            prev_t = t
        return cls(tuple(times), tuple(values))

    def to_data(self) -> dict[str, Any]:
        """Plain data that ``from_data`` turns back into this profile."""
        return {
            "points": [[t, v] for t, v in zip(self.times, self.values, strict=True)],
            "ramp": True,
        }

    # -- evaluation -------------------------------------------------------------------------

    def value(self, t: float) -> float:
        """Value at time t (s); right-continuous at steps."""
        # From the last knot on (a constant profile always), the last value without the
        # bisection: bisect_right returns len(times) for exactly these t (and for a NaN).
        if not t < self._end:
            return self._last
        times = self.times
        j = bisect_right(times, t)
        if j == 0:
            return self.values[0]
        # times[j] <= t < times[j+1], so the segment has a positive length.
        j -= 1
        return self.values[j] + self._slopes[j] * (t - times[j])

    @property
    def start(self) -> float:
        """Instant of the first knot, s."""
        return self.times[0]

    @property
    def end(self) -> float:
        """Instant of the last knot, s: the profile is constant from here on."""
        return self.times[-1]
