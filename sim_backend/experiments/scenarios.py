"""The paper's experiments as data: reference and load profiles, plant mismatch, metrics.

A scenario says what the bench does (speed reference, dynamometer load, how the true motor
differs from the controller's model) and which figures of merit judge it. Every run starts in
steady state at the scenario's initial speed, with ``settle_s`` for the loops to settle before
anything happens.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import StrEnum
from pathlib import Path
from typing import Any

import numpy as np

from can_protocol.errors import InvalidInput
from drive.control import (
    FOLLOWING_ERROR_DEFAULT,
    MotionLimits,
    MotorParams,
    PositionMove,
    SetpointSource,
    SpeedProfile,
    TorqueProfile,
    rad_s_to_rpm,
    rpm_to_rad_s,
)
from drive.files import InputFileError, Profile, Range, check_keys, read_toml
from drive.host import Trace
from sim_backend.experiments.metrics import (
    load_step,
    position_move,
    speed_step,
    steady_ripple,
    torque_step,
)


class MetricKind(StrEnum):
    """Which figures of merit a scenario reports."""

    SPEED_STEP = "speed_step"
    LOAD_STEP = "load_step"
    RIPPLE = "ripple"
    POSITION_MOVE = "position_move"
    TORQUE_STEP = "torque_step"


EVENTS: dict[MetricKind, tuple[str, ...]] = {
    MetricKind.SPEED_STEP: ("the speed step",),
    MetricKind.LOAD_STEP: ("load on", "load off"),
    MetricKind.RIPPLE: ("the start of the ripple window",),
    MetricKind.POSITION_MOVE: ("the start of the move",),
    MetricKind.TORQUE_STEP: ("the torque step",),
}
"""What each event of a scenario kind is, in order: their number is the kind's."""

DURATION = Range(0.0, 3600.0, "s", open_lo=True)
"""A scenario's length (the command line bounds a run further by its number of periods)."""

SPEED_RPM = Range(-1e5, 1e5, "r/min")
"""Values of a speed reference."""

TORQUE = Range(-1e5, 1e5, "N m")
"""Values of a load torque profile."""

RATIO = Range(0.01, 100.0)
"""A plant/model parameter ratio."""


@dataclass(frozen=True)
class PlantRatios:
    """True plant parameters as ratios of the controller's model (1 = exact)."""

    R: float = 1.0
    L: float = 1.0
    psi_f: float = 1.0
    J: float = 1.0
    B: float = 1.0

    def __post_init__(self) -> None:
        for name in ("R", "L", "psi_f", "J", "B"):
            RATIO.check(getattr(self, name), f"plant ratio {name}")

    def apply(self, motor: MotorParams) -> MotorParams:
        """The true motor for a controller model."""
        return motor.scaled(R=self.R, L=self.L, psi_f=self.psi_f, J=self.J, B=self.B)


TORQUE_START_S = 0.02
"""When the torque of a torque_step scenario steps unless told otherwise, s."""


@dataclass(frozen=True)
class TorqueStep:
    """The torque of a torque_step scenario (torque mode): 0 until ``start_s``, then ``tau_nm``.

    Parameters
    ----------
    tau_nm : float
        The torque reference after the step, N m.
    rated_nm : float
        The motor's rated torque, k_t i_rated, N m: what the error is a percentage of.
    start_s : float
        When it steps, s after the loop starts.
    """

    tau_nm: float
    rated_nm: float
    start_s: float = TORQUE_START_S

    def source(self) -> TorqueProfile:
        """The step as a torque mode's setpoint source."""
        return TorqueProfile(Profile.steps([(0.0, 0.0), (self.start_s, self.tau_nm)]).value)


@dataclass(frozen=True)
class Scenario:
    """One experiment.

    Parameters
    ----------
    name : str
        Key in the bench's JSON.
    description : str
        One line, with the paper figure it reproduces.
    duration : float
        Length of the run, s.
    speed_ref_rpm : Profile
        Mechanical speed reference over time, r/min.
    tau_load : Profile
        Dynamometer load torque over time, N m.
    kind : MetricKind
        Which metrics judge it.
    plant : PlantRatios
        True motor relative to the model.
    events : tuple of float
        Times the metrics refer to: the speed step; load on and off; the ripple window's start;
        the move's start. A run may end before them (a short test run): their figures are then
        unknown.
    move : PositionMove or None
        The move of a position_move scenario (position mode), None for the others.
    torque : TorqueStep or None
        The torque of a torque_step scenario (torque mode), None for the others.
    """

    name: str
    description: str
    duration: float
    speed_ref_rpm: Profile
    tau_load: Profile
    kind: MetricKind
    plant: PlantRatios = field(default_factory=PlantRatios)
    events: tuple[float, ...] = ()
    move: PositionMove | None = None
    torque: TorqueStep | None = None

    def __post_init__(self) -> None:
        """Refuse a scenario that cannot run to its figures: a duration that is not finite,
        positive and bounded, events that do not match the kind or lie outside the run,
        profiles beyond the physical ranges.

        Raises
        ------
        InvalidInput
            One line naming the scenario and the field.
        """
        where = f"scenario {self.name}"
        DURATION.check(self.duration, f"{where}: duration")
        if not isinstance(self.kind, MetricKind):
            raise InputFileError(f"{where}: kind {self.kind!r} is not a MetricKind")
        names = EVENTS[self.kind]
        if len(self.events) != len(names):
            raise InputFileError(
                f"{where}: a {self.kind.value} scenario has {len(names)} event(s)"
                f" ({', '.join(names)}), got {len(self.events)}"
            )
        previous = -math.inf
        for name, t in zip(names, self.events, strict=True):
            t = Range(0.0, math.inf, "s").check(t, f"{where}: event {name}")
            if t <= previous:
                raise InputFileError(f"{where}: event {name} at {t:g} s must follow the previous")
            previous = t
        if (self.move is not None) != (self.kind is MetricKind.POSITION_MOVE):
            raise InputFileError(f"{where}: a move is what a position_move scenario has alone")
        if (self.torque is not None) != (self.kind is MetricKind.TORQUE_STEP):
            raise InputFileError(f"{where}: a torque is what a torque_step scenario has alone")
        if self.torque is not None and self.torque.start_s != self.events[0]:
            raise InputFileError(
                f"{where}: the torque must step at the event, {self.events[0]:g} s"
            )
        if self.move is not None and self.move.start_s != self.events[0]:
            raise InputFileError(f"{where}: the move must start at the event, {self.events[0]:g} s")
        for label, profile, rng in (
            ("speed_ref_rpm", self.speed_ref_rpm, SPEED_RPM),
            ("tau_load", self.tau_load, TORQUE),
        ):
            for v in profile.values:
                rng.check(v, f"{where}: {label} value")

    @property
    def initial_speed_rpm(self) -> float:
        """Speed at which the run starts in steady state, r/min."""
        return self.speed_ref_rpm.value(0.0)

    def setpoint_source(self) -> SetpointSource:
        """The axis's mode: the move of a position_move scenario, the torque of a torque_step
        one, else its speed profile."""
        if self.move is not None:
            return self.move
        if self.torque is not None:
            return self.torque.source()
        return SpeedProfile(self.speed_ref_rpm.value)

    def evaluate(self, trace: Trace) -> dict[str, float | bool]:
        """The scenario's figures of merit for a run's trace.

        The design's keys (``dip_rpm``, ``overshoot_rpm``, ...) judge the host's own speed
        estimate, as on a real bench. Where the trace has the plant's true shaft speed, the
        speed metrics are computed from it too, under the same names with ``_true`` before the
        unit (``dip_true_rpm``, ``recovery_true_s``, ...).
        """
        out = self._evaluate(trace)
        if trace.true_speed_rpm is not None:
            true = self._evaluate(trace.with_true_speed())
            for key in TRUE_SPEED_KEYS[self.kind]:
                out[true_key(key)] = true[key]
        return out

    def _evaluate(self, trace: Trace) -> dict[str, float | bool]:
        if self.kind is MetricKind.SPEED_STEP:
            (t_step,) = self.events
            return dict(speed_step(trace, t_step, self.speed_ref_rpm.value(t_step)))
        if self.kind is MetricKind.LOAD_STEP:
            t_on, t_off = self.events
            return dict(load_step(trace, t_on, t_off, self.speed_ref_rpm.value(t_on)))
        if self.move is not None:
            return dict(self._position_move(trace, self.move))
        if self.torque is not None:
            return dict(self._torque_step(trace, self.torque))
        (t_from,) = self.events
        return steady_ripple(trace, t_from, self.speed_ref_rpm.value(t_from))

    @staticmethod
    def _position_move(trace: Trace, move: PositionMove) -> dict[str, float]:
        """The move's figures from the plant's true shaft angle (NaN without one)."""
        theta = trace.true_theta_m
        if theta is None:
            theta = np.full(len(trace), math.nan)
        tr = move.trajectory()
        ref = np.array([tr.at(float(t) - move.start_s).p for t in trace.t])
        return position_move(trace.t, theta, ref, move.start_s, move.start_s + tr.duration)

    @staticmethod
    def _torque_step(trace: Trace, step: TorqueStep) -> dict[str, float]:
        """The step's figures from the plant's true torque (NaN without one)."""
        tau = trace.true_torque_nm
        if tau is None:
            tau = np.full(len(trace), math.nan)
        return torque_step(trace.t, tau, step.tau_nm, step.start_s, step.rated_nm)


TRUE_SPEED_KEYS: dict[MetricKind, tuple[str, ...]] = {
    MetricKind.SPEED_STEP: ("overshoot_rpm", "settling_s", "rise_s"),
    MetricKind.LOAD_STEP: ("dip_rpm", "rise_rpm", "recovery_s"),
    MetricKind.RIPPLE: ("speed_pp_rpm", "speed_error_rpm"),
    MetricKind.POSITION_MOVE: (),
    MetricKind.TORQUE_STEP: (),
}
"""The metrics that depend on the speed, reported again from the true shaft speed."""


def true_key(key: str) -> str:
    """The name of a speed metric computed from the true shaft speed: dip_rpm -> dip_true_rpm."""
    name, _, unit = key.rpartition("_")
    return f"{name}_true_{unit}"


def _ripple(name: str, description: str, plant: PlantRatios) -> Scenario:
    return Scenario(
        name=name,
        description=description,
        duration=0.3,
        speed_ref_rpm=Profile.constant(1000.0),
        tau_load=Profile.constant(5.0),
        kind=MetricKind.RIPPLE,
        plant=plant,
        events=(0.1,),
    )


def _load_step(name: str, description: str, speed_rpm: float) -> Scenario:
    return Scenario(
        name=name,
        description=description,
        duration=0.5,
        speed_ref_rpm=Profile.constant(speed_rpm),
        tau_load=Profile.steps([(0.0, 0.0), (0.1, 5.0), (0.3, 0.0)]),
        kind=MetricKind.LOAD_STEP,
        events=(0.1, 0.3),
    )


PAPER_SCENARIOS: dict[str, Scenario] = {
    s.name: s
    for s in (
        Scenario(
            name="speed_step",
            description="speed step 200 -> 400 r/min, no load (Fig. 9)",
            duration=0.35,
            speed_ref_rpm=Profile.steps([(0.0, 200.0), (0.05, 400.0)]),
            tau_load=Profile.constant(0.0),
            kind=MetricKind.SPEED_STEP,
            events=(0.05,),
        ),
        _load_step("load_step", "5 N m applied and removed at 300 r/min (Fig. 10)", 300.0),
        _load_step("load_step_200", "5 N m applied and removed at 200 r/min (Fig. 11)", 200.0),
        _ripple(
            "inductance_2x",
            "1000 r/min, 5 N m, plant L twice the model's (Fig. 7)",
            PlantRatios(L=2.0),
        ),
        _ripple(
            "inductance_0p5x",
            "1000 r/min, 5 N m, plant L half the model's (model L doubled)",
            PlantRatios(L=0.5),
        ),
        _ripple(
            "resistance_2x", "1000 r/min, 5 N m, plant R twice the model's", PlantRatios(R=2.0)
        ),
        _ripple(
            "flux_0p8x", "1000 r/min, 5 N m, plant psi_f 0.8 of the model's", PlantRatios(psi_f=0.8)
        ),
        _ripple("nominal_1000", "1000 r/min, 5 N m, exact parameters", PlantRatios()),
    )
}


SCENARIO_KEYS = (
    "name",
    "description",
    "duration",
    "kind",
    "events",
    "speed_ref_rpm",
    "tau_load",
    "plant",
    "move",
)
"""The keys of a scenario file."""

MOVE_KEYS = ("turns", "v_max_rpm", "a_max_rpm_s", "j_max_rpm_s2", "following_error_max_turns")
"""The keys of a scenario file's ``[move]`` (position_move; the last two optional)."""

MOVE_SETTLE_S = 0.1
"""How long a position_move scenario of the command line runs after its reference arrives, s."""

MOVE_START_S = 0.02
"""When the move of a position_move scenario of the command line starts, s: the position is
held at 0 until then."""


def position_move_of(
    turns: float,
    v_max_rpm: float,
    a_max_rpm_s: float,
    j_max_rpm_s2: float | None = None,
    following_error_max_turns: float | None = None,
    start_s: float = MOVE_START_S,
) -> PositionMove:
    """A move in the command line's units: turns, r/min, r/min/s, r/min/s^2 (None: a
    trapezoid), turns; planned once here so that a bad one is refused before anything runs.

    Raises
    ------
    InvalidInput
        One line: a value that is not a finite number, a limit that is not positive.
    """
    fe = (
        FOLLOWING_ERROR_DEFAULT
        if following_error_max_turns is None
        else (2.0 * math.pi * following_error_max_turns)
    )
    if not (math.isfinite(fe) and fe > 0.0):
        raise InvalidInput(
            f"the following-error limit must be a positive number of turns, got "
            f"{following_error_max_turns!r}"
        )
    j = math.inf if j_max_rpm_s2 is None else rpm_to_rad_s(j_max_rpm_s2)
    limits = MotionLimits(rpm_to_rad_s(v_max_rpm), rpm_to_rad_s(a_max_rpm_s), j)
    move = PositionMove(2.0 * math.pi * turns, limits, start_s, fe)
    move.trajectory()
    return move


def position_move_scenario(move: PositionMove, duration: float | None = None) -> Scenario:
    """The scenario of one move: the shaft at rest, the move, ``MOVE_SETTLE_S`` to settle
    (or ``duration`` in all, s)."""
    turns = move.distance / (2.0 * math.pi)
    v_rpm = rad_s_to_rpm(move.limits.v_max)
    return Scenario(
        name="position_move",
        description=f"move {turns:g} turn at up to {v_rpm:g} r/min",
        duration=move.end_s + MOVE_SETTLE_S if duration is None else duration,
        speed_ref_rpm=Profile.constant(0.0),
        tau_load=Profile.constant(0.0),
        kind=MetricKind.POSITION_MOVE,
        events=(move.start_s,),
        move=move,
    )


TORQUE_RUN_S = 0.05
"""How long a torque_step scenario of the command line runs after the step, s: the steady
window (``metrics.TORQUE_STEADY_AFTER_S``) and 10 ms more; short, as an unloaded shaft
accelerates all the while (Table 1's motor at its rated torque reaches 2150 r/min of its
3000)."""


def torque_step_scenario(step: TorqueStep, duration: float | None = None) -> Scenario:
    """The scenario of one torque step: the shaft at rest and unloaded, the step,
    ``TORQUE_RUN_S`` after it (or ``duration`` in all, s)."""
    return Scenario(
        name="torque_step",
        description=f"torque step 0 -> {step.tau_nm:g} N m, no load",
        duration=step.start_s + TORQUE_RUN_S if duration is None else duration,
        speed_ref_rpm=Profile.constant(0.0),
        tau_load=Profile.constant(0.0),
        kind=MetricKind.TORQUE_STEP,
        events=(step.start_s,),
        torque=step,
    )


def load_scenario_file(path: Path) -> Scenario:
    """A scenario from a TOML file (UTF-8).

    The file holds ``name``, ``duration`` (s), ``kind`` (speed_step, load_step or ripple),
    ``events`` (s: one for speed_step and ripple, two for load_step), ``[speed_ref_rpm]`` and
    ``[tau_load]`` profiles (``points = [[t, v], ...]``, optionally ``ramp = true``) and an
    optional ``[plant]`` table of ratios. Every key is checked; unknown ones are refused.

    Raises
    ------
    InvalidInput
        With one line naming the file and the problem.
    """
    try:
        return _scenario(read_toml(path), path)
    except (TypeError, ValueError) as exc:
        message = " ".join(str(exc).split())
        prefix = "" if message.startswith(str(path)) else f"scenario file {path}: "
        raise InputFileError(f"{prefix}{message}") from None


def find_scenario(name: str) -> Scenario:
    """A paper scenario by name, or a scenario file: a name that ends in ``.toml``.

    Raises
    ------
    InvalidInput
        One line: an unknown name and the names there are, or what is wrong with the file
        (``InputFileError``).
    """
    if name in PAPER_SCENARIOS:
        return PAPER_SCENARIOS[name]
    if Path(name).suffix == ".toml":
        return load_scenario_file(Path(name))
    raise InvalidInput(
        f"unknown scenario {name!r}; choose from {', '.join(PAPER_SCENARIOS)} or a .toml file"
    )


def _text(data: dict[str, Any], key: str, default: str) -> str:
    value = data.get(key, default)
    if not isinstance(value, str) or not value.strip():
        raise InputFileError(f"{key}: must be a non-empty string, got {value!r}")
    return value


def _scenario(data: dict[str, Any], path: Path) -> Scenario:
    check_keys(data, "", SCENARIO_KEYS)
    kind = data.get("kind", "ripple")
    for key in ("duration", "move" if kind == "position_move" else "speed_ref_rpm"):
        if key not in data:
            raise InputFileError(f"missing key {key!r}")
    # A torque step's rated torque is the motor's: `drive run --mode torque` makes it.
    kinds = [k.value for k in MetricKind if k is not MetricKind.TORQUE_STEP]
    if kind not in kinds:
        raise InputFileError(f"kind: must be one of {', '.join(kinds)}, got {kind!r}")
    plant = data.get("plant", {})
    if not isinstance(plant, dict):
        raise InputFileError("[plant]: not a table")
    check_keys(plant, "[plant]", ("R", "L", "psi_f", "J", "B"))
    events = data.get("events", [0.0])
    if not isinstance(events, list):
        raise InputFileError(f"events: must be a list of times in s, got {events!r}")
    sc = Scenario(
        move=_move(data.get("move"), events[0]) if kind == "position_move" else None,
        name=_text(data, "name", path.stem),
        description=_text(data, "description", f"from {path.name}"),
        duration=DURATION.check(data["duration"], "duration"),
        speed_ref_rpm=Profile.from_data(data.get("speed_ref_rpm", {"points": [[0.0, 0.0]]})),
        tau_load=Profile.from_data(data.get("tau_load", {"points": [[0.0, 0.0]]})),
        kind=MetricKind(kind),
        plant=PlantRatios(**{k: RATIO.check(v, f"[plant] {k}") for k, v in plant.items()}),
        events=tuple(Range(0.0, math.inf, "s").check(t, "events") for t in events),
    )
    if sc.events[-1] >= sc.duration:
        raise InputFileError(
            f"events: the last one ({sc.events[-1]:g} s) must come before the end of the run"
            f" (duration {sc.duration:g} s)"
        )
    return sc


def _move(data: Any, start_s: float) -> PositionMove:
    """A scenario file's ``[move]``."""
    if not isinstance(data, dict):
        raise InputFileError("[move]: not a table")
    check_keys(data, "[move]", MOVE_KEYS)
    for key in MOVE_KEYS[:3]:
        if key not in data:
            raise InputFileError(f"[move]: missing key {key!r}")
    values = {k: _number(data[k], f"[move] {k}") for k in MOVE_KEYS if k in data}
    return position_move_of(**values, start_s=Range(0.0, math.inf, "s").check(start_s, "events"))


def _number(value: Any, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise InputFileError(f"{where}: must be a number, got {value!r}")
    return float(value)
