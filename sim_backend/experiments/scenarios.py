"""The paper's experiments as data: reference and load profiles, plant mismatch, metrics.

A scenario says what the bench does (speed reference, dynamometer load, how the true motor
differs from the controller's model) and which figures of merit judge it. Every run starts in
steady state at the scenario's initial speed, with ``settle_s`` for the loops to settle before
anything happens.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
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
    SpeedChange,
    SpeedProfile,
    SpeedRamps,
    TorqueProfile,
    rad_s_to_rpm,
    rpm_to_rad_s,
)
from drive.files import InputFileError, Profile, Range, check_keys, read_toml
from drive.host import Trace
from sim_backend.experiments.metrics import (
    SPEED_CHANGE_KEYS,
    load_step,
    position_hold,
    position_move,
    speed_change,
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
    POSITION_HOLD = "position_hold"
    SPEED_RAMP = "speed_ramp"


EVENTS: dict[MetricKind, tuple[str, ...]] = {
    MetricKind.SPEED_STEP: ("the speed step",),
    MetricKind.LOAD_STEP: ("load on", "load off"),
    MetricKind.RIPPLE: ("the start of the ripple window",),
    MetricKind.POSITION_MOVE: ("the start of the move",),
    MetricKind.TORQUE_STEP: ("the torque step",),
    MetricKind.POSITION_HOLD: ("the start of the move", "load on"),
    MetricKind.SPEED_RAMP: ("the first speed change",),
}
"""What each event of a scenario kind is, in order: their number is the kind's."""

POSITION_KINDS = (MetricKind.POSITION_MOVE, MetricKind.POSITION_HOLD)
"""The kinds that run in position mode (a move)."""

FILE_LESS_KINDS = (MetricKind.POSITION_HOLD,)
"""The kinds the command line makes and a scenario file cannot be."""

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
        The move of a position_move or position_hold scenario (position mode; a hold's may
        be of 0 turns), None for the others.
    torque : TorqueStep or None
        The torque of a torque_step scenario (torque mode), None for the others.
    ramp : SpeedRamps or None
        The planned speed changes of a speed_ramp scenario (velocity mode), None for the
        others; ``speed_ref_rpm`` holds their target speeds as steps.
    speed_following_error_max : float or None
        Velocity mode's following-error limit, rad/s (FOLLOWING_ERROR beyond it); None: none.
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
    ramp: SpeedRamps | None = None
    speed_following_error_max: float | None = None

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
        if (self.move is not None) != (self.kind in POSITION_KINDS):
            raise InputFileError(
                f"{where}: a move is what a position_move or position_hold scenario has alone"
            )
        if (self.torque is not None) != (self.kind is MetricKind.TORQUE_STEP):
            raise InputFileError(f"{where}: a torque is what a torque_step scenario has alone")
        if self.torque is not None and self.torque.start_s != self.events[0]:
            raise InputFileError(
                f"{where}: the torque must step at the event, {self.events[0]:g} s"
            )
        self._check_velocity(where)
        if self.move is not None and self.move.start_s != self.events[0]:
            raise InputFileError(f"{where}: the move must start at the event, {self.events[0]:g} s")
        for label, profile, rng in (
            ("speed_ref_rpm", self.speed_ref_rpm, SPEED_RPM),
            ("tau_load", self.tau_load, TORQUE),
        ):
            for v in profile.values:
                rng.check(v, f"{where}: {label} value")

    def _check_velocity(self, where: str) -> None:
        """Refuse speed changes outside a speed_ramp scenario, or not from its event, and a
        speed following-error limit outside velocity mode."""
        if (self.ramp is not None) != (self.kind is MetricKind.SPEED_RAMP):
            raise InputFileError(f"{where}: speed changes are what a speed_ramp scenario has alone")
        if self.ramp is not None and self.ramp.changes[0].start_s != self.events[0]:
            raise InputFileError(
                f"{where}: the first speed change must start at the event, {self.events[0]:g} s"
            )
        if self.speed_following_error_max is not None and (
            self.move is not None or self.torque is not None
        ):
            raise InputFileError(f"{where}: a speed following-error limit is velocity mode's")

    @property
    def initial_speed_rpm(self) -> float:
        """Speed at which the run starts in steady state, r/min."""
        return self.speed_ref_rpm.value(0.0)

    def setpoint_source(self) -> SetpointSource:
        """The axis's mode: the move of a position_move scenario, the torque of a torque_step
        one, the planned speed changes of a speed_ramp one, else its speed profile (both with
        the speed following-error limit)."""
        if self.move is not None:
            return self.move
        if self.torque is not None:
            return self.torque.source()
        fe = self.speed_following_error_max
        if self.ramp is not None:
            return replace(self.ramp, following_error_max=fe)
        return SpeedProfile(self.speed_ref_rpm.value, fe)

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
            if self.kind is MetricKind.POSITION_MOVE:
                return dict(self._position_move(trace, self.move))
            # The move judged up to the load step (its final error: at load on), the hold after.
            t_on = self.events[1]
            out = dict(self._position_move(trace, self.move, t_on))
            out.update(self._position_hold(trace, self.move, t_on))
            return out
        if self.torque is not None:
            return dict(self._torque_step(trace, self.torque))
        if self.ramp is not None:
            return _worst(self.speed_changes(trace))
        (t_from,) = self.events
        return steady_ripple(trace, t_from, self.speed_ref_rpm.value(t_from))

    @staticmethod
    def _position_move(
        trace: Trace, move: PositionMove, until_s: float = math.inf
    ) -> dict[str, float]:
        """The move's figures from the plant's true shaft angle (NaN without one), from the
        record before ``until_s`` (s)."""
        theta = trace.true_theta_m
        if theta is None:
            theta = np.full(len(trace), math.nan)
        before = trace.t < until_s
        t = trace.t[before]
        tr = move.trajectory()
        ref = np.array([tr.at(float(tk) - move.start_s).p for tk in t])
        return position_move(t, theta[before], ref, move.start_s, move.start_s + tr.duration)

    @staticmethod
    def _position_hold(trace: Trace, move: PositionMove, t_on: float) -> dict[str, float]:
        """The hold's figures from the plant's true shaft angle (NaN without one): the
        move's target held against the load from ``t_on``."""
        theta = trace.true_theta_m
        if theta is None:
            theta = np.full(len(trace), math.nan)
        return position_hold(trace.t, theta, move.trajectory().end.p, t_on)

    def speed_changes(self, trace: Trace) -> list[dict[str, float]]:
        """Per planned speed change of a speed_ramp scenario: its start, end, from and to
        speeds (r/min) and its figures (``metrics.speed_change``) from the plant's true shaft
        speed (NaN without one); empty for the other kinds."""
        if self.ramp is None:
            return []
        w = trace.true_speed_rpm
        if w is None:
            w = np.full(len(trace), math.nan)
        ramps = self.ramp
        ref = np.array([rad_s_to_rpm(ramps.reference(float(t)).v) for t in trace.t])
        ends = ramps.ends_s()
        last = float(trace.t[-1]) + 1.0 if len(trace) else math.inf
        nexts = (*(c.start_s for c in ramps.changes[1:]), last)
        before = self.speed_ref_rpm.value(0.0)  # the profile's r/min, not a round trip
        out = []
        for c, end, nxt in zip(ramps.changes, ends, nexts, strict=True):
            to = self.speed_ref_rpm.value(c.start_s)
            figures = speed_change(trace.t, w, ref, (c.start_s, end, nxt), to)
            out.append({"start_s": c.start_s, "end_s": end, "from_rpm": before, "to_rpm": to})
            out[-1].update(figures)
            before = to
        return out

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
    MetricKind.POSITION_HOLD: (),
    MetricKind.SPEED_RAMP: (),  # judged on the true speed already
}
"""The metrics that depend on the speed, reported again from the true shaft speed."""


def _worst(changes: list[dict[str, float]]) -> dict[str, float | bool]:
    """The worst of each figure over the speed changes (NaN if any is)."""
    return {
        k: max((c[k] for c in changes), key=lambda x: math.inf if math.isnan(x) else x)
        for k in SPEED_CHANGE_KEYS
    }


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
    "ramp",
    "torque",
)
"""The keys of a scenario file."""

RAMP_KEYS = ("a_max_rpm_s", "j_max_rpm_s2", "following_error_max_rpm")
"""The keys of a scenario file's ``[ramp]`` (speed_ramp; the last two optional)."""

KIND_TABLES = {"move": "position_move", "ramp": "speed_ramp", "torque": "torque_step"}
"""The tables only one kind of scenario file has."""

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


HOLD_LOAD_AFTER_S = 0.05
"""When the load of a position_hold scenario steps on after its move's reference arrives, s:
the move settled (within 20 ms) and a margin."""

HOLD_RUN_S = 0.2
"""How long a position_hold scenario runs after its load steps on, s: the recovery of the
slowest loop (2 kHz) and the record that shows it stays."""


def position_hold_scenario(
    move: PositionMove, load_nm: float, duration: float | None = None
) -> Scenario:
    """The scenario of a move, then its target held against a load step of ``load_nm`` (N m)
    ``HOLD_LOAD_AFTER_S`` after the reference arrives, ``HOLD_RUN_S`` after it (or
    ``duration`` in all, s).

    Raises
    ------
    InvalidInput
        One line: a load that is not a finite number of N m, 0, or beyond the physical range,
        or a duration that ends before the load steps on.
    """
    TORQUE.check(load_nm, "the load step, N m")
    if load_nm == 0.0:
        raise InvalidInput("the load step must not be 0 N m")
    t_on = move.end_s + HOLD_LOAD_AFTER_S
    if duration is not None and duration <= t_on:
        raise InvalidInput(
            f"a duration of {duration:g} s ends before the load steps on at {t_on:g} s"
        )
    turns = move.distance / (2.0 * math.pi)
    return Scenario(
        name="position_hold",
        description=f"move {turns:g} turn, then hold against a {load_nm:g} N m load step",
        duration=t_on + HOLD_RUN_S if duration is None else duration,
        speed_ref_rpm=Profile.constant(0.0),
        tau_load=Profile.steps([(0.0, 0.0), (t_on, load_nm)]),
        kind=MetricKind.POSITION_HOLD,
        events=(move.start_s, t_on),
        move=move,
    )


TORQUE_RUN_S = 0.05
"""How long a torque_step scenario of the command line runs after the step, s: the steady
window (``metrics.TORQUE_STEADY_AFTER_S``) and 10 ms more; short, as an unloaded shaft
accelerates all the while (Table 1's motor at its rated torque reaches 2150 r/min of its
3000)."""


RAMP_SETTLE_S = 0.1
"""How long a speed_ramp scenario of the command line runs after its speed arrives, s."""


def speed_following_error_of(limit_rpm: float | None) -> float | None:
    """Velocity mode's following-error limit in rad/s from r/min (None: none).

    Raises
    ------
    InvalidInput
        One line: a limit that is not a positive number.
    """
    if limit_rpm is None:
        return None
    if not (math.isfinite(limit_rpm) and limit_rpm > 0.0):
        raise InvalidInput(
            f"the speed following-error limit must be a positive number of r/min, got {limit_rpm!r}"
        )
    return rpm_to_rad_s(limit_rpm)


def speed_ramps_of(
    speed_ref_rpm: Profile, a_max_rpm_s: float, j_max_rpm_s2: float | None = None
) -> SpeedRamps:
    """The planned speed changes of a step profile (r/min): one ramp to each step's speed at
    its time, within a_max (r/min/s) and j_max (r/min/s^2; None: a trapezoid); v_max is the
    largest speed (the motor's top speed is checked apart, ``SpeedRamps.check``).

    Raises
    ------
    InvalidInput
        One line: a profile that is not steps, no change, a limit that is not a positive
        number, a change that begins before the one before it has ended.
    """
    times, values = speed_ref_rpm.times, speed_ref_rpm.values
    changes = []
    for i in range(1, len(times)):
        if times[i] > times[i - 1] and values[i] != values[i - 1]:
            raise InvalidInput(
                "speed_ref_rpm of a speed_ramp scenario must be steps (its ramps are planned "
                f"from a_max), got a slope from {times[i - 1]:g} s to {times[i]:g} s"
            )
        if times[i] == times[i - 1] and values[i] != values[i - 1]:
            changes.append(SpeedChange(times[i], rpm_to_rad_s(values[i])))
    j = math.inf if j_max_rpm_s2 is None else rpm_to_rad_s(j_max_rpm_s2)
    v_max = rpm_to_rad_s(max(abs(v) for v in values))
    return SpeedRamps(
        rpm_to_rad_s(values[0]),
        tuple(changes),
        MotionLimits(v_max, rpm_to_rad_s(a_max_rpm_s), j),
    )


def speed_ramp_scenario(
    ramps: SpeedRamps,
    speed_ref_rpm: Profile,
    speed_following_error_max: float | None = None,
    duration: float | None = None,
) -> Scenario:
    """The scenario of planned speed changes (``speed_ref_rpm``: their steps, r/min), no load:
    ``RAMP_SETTLE_S`` after the last speed arrives (or ``duration`` in all, s)."""
    last = ramps.changes[-1]
    return Scenario(
        name="speed_ramp",
        description=(
            f"ramp {rad_s_to_rpm(ramps.initial):g} -> {rad_s_to_rpm(last.speed):g} r/min at "
            f"{rad_s_to_rpm(ramps.limits.a_max):g} r/min/s"
        ),
        duration=ramps.ends_s()[-1] + RAMP_SETTLE_S if duration is None else duration,
        speed_ref_rpm=speed_ref_rpm,
        tau_load=Profile.constant(0.0),
        kind=MetricKind.SPEED_RAMP,
        events=(ramps.changes[0].start_s,),
        ramp=ramps,
        speed_following_error_max=speed_following_error_max,
    )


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
    optional ``[plant]`` table of ratios; a position_move has ``[move]``, a torque_step
    ``[torque]`` (in place of the speed profile), a speed_ramp ``[ramp]`` (docs/inputs.md).
    Every key is checked; unknown ones are refused.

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


def _kind(data: dict[str, Any]) -> str:
    """A scenario file's kind, its keys checked: every key known, a kind's own table in no
    other kind, ``duration`` and what the kind runs (its table, else ``[speed_ref_rpm]``)."""
    check_keys(data, "", SCENARIO_KEYS)
    kind = data.get("kind", "ripple")
    for key, owner in KIND_TABLES.items():
        if key in data and kind != owner:
            raise InputFileError(f"[{key}]: only a {owner} scenario has one, not a {kind!r}")
    owned = {v: k for k, v in KIND_TABLES.items() if k != "ramp"}  # in place of a speed
    for key in ("duration", owned.get(kind, "speed_ref_rpm")):
        if key not in data:
            raise InputFileError(f"missing key {key!r}")
    # A position hold's load follows its move: `drive run --mode position --load-step-nm`.
    kinds = [k.value for k in MetricKind if k not in FILE_LESS_KINDS]
    if kind not in kinds:
        raise InputFileError(f"kind: must be one of {', '.join(kinds)}, got {kind!r}")
    return str(kind)


def _scenario(data: dict[str, Any], path: Path) -> Scenario:
    kind = _kind(data)
    if kind == "speed_ramp":
        return _speed_ramp(data, path)
    plant = _plant(data)
    events = data.get("events", [0.0])
    if not isinstance(events, list):
        raise InputFileError(f"events: must be a list of times in s, got {events!r}")
    sc = Scenario(
        move=_move(data.get("move"), events[0]) if kind == "position_move" else None,
        torque=_torque(data.get("torque"), events[0]) if kind == "torque_step" else None,
        name=_text(data, "name", path.stem),
        description=_text(data, "description", f"from {path.name}"),
        duration=DURATION.check(data["duration"], "duration"),
        speed_ref_rpm=Profile.from_data(data.get("speed_ref_rpm", {"points": [[0.0, 0.0]]})),
        tau_load=Profile.from_data(data.get("tau_load", {"points": [[0.0, 0.0]]})),
        kind=MetricKind(kind),
        plant=plant,
        events=tuple(Range(0.0, math.inf, "s").check(t, "events") for t in events),
    )
    if sc.events[-1] >= sc.duration:
        raise InputFileError(
            f"events: the last one ({sc.events[-1]:g} s) must come before the end of the run"
            f" (duration {sc.duration:g} s)"
        )
    return sc


def _speed_ramp(data: dict[str, Any], path: Path) -> Scenario:
    """A speed_ramp scenario file: the steps of ``[speed_ref_rpm]`` planned within ``[ramp]``;
    its event is the first change (no ``events`` key)."""
    if "events" in data:
        raise InputFileError("events: a speed_ramp scenario's event is its first speed change")
    ramp = data.get("ramp")
    if not isinstance(ramp, dict):
        raise InputFileError("[ramp]: missing, or not a table")
    check_keys(ramp, "[ramp]", RAMP_KEYS)
    if "a_max_rpm_s" not in ramp:
        raise InputFileError("[ramp]: missing key 'a_max_rpm_s'")
    values = {k: _number(ramp[k], f"[ramp] {k}") for k in RAMP_KEYS if k in ramp}
    fe = speed_following_error_of(values.pop("following_error_max_rpm", None))
    profile = Profile.from_data(data["speed_ref_rpm"])
    sc = speed_ramp_scenario(
        speed_ramps_of(profile, **values), profile, fe, DURATION.check(data["duration"], "duration")
    )
    plant = _plant(data)
    assert sc.ramp is not None
    if sc.ramp.ends_s()[-1] >= sc.duration:
        raise InputFileError(
            f"duration: {sc.duration:g} s ends before the last speed change arrives at "
            f"{sc.ramp.ends_s()[-1]:g} s"
        )
    return replace(
        sc,
        name=_text(data, "name", path.stem),
        description=_text(data, "description", f"from {path.name}"),
        tau_load=Profile.from_data(data.get("tau_load", {"points": [[0.0, 0.0]]})),
        plant=plant,
    )


def _plant(data: dict[str, Any]) -> PlantRatios:
    """A scenario file's ``[plant]`` ratios."""
    plant = data.get("plant", {})
    if not isinstance(plant, dict):
        raise InputFileError("[plant]: not a table")
    check_keys(plant, "[plant]", ("R", "L", "psi_f", "J", "B"))
    return PlantRatios(**{k: RATIO.check(v, f"[plant] {k}") for k, v in plant.items()})


def _torque(data: Any, start_s: Any) -> TorqueStep:
    """A scenario file's ``[torque]``; its rated torque is the motor's, NaN until `drive run`
    binds the file to one (``cli.moves.file_torque_or_fail``)."""
    if not isinstance(data, dict):
        raise InputFileError("[torque]: not a table")
    check_keys(data, "[torque]", ("torque_nm",))
    if "torque_nm" not in data:
        raise InputFileError("[torque]: missing key 'torque_nm'")
    tau = TORQUE.check(_number(data["torque_nm"], "[torque] torque_nm"), "[torque] torque_nm")
    return TorqueStep(tau, math.nan, Range(0.0, math.inf, "s").check(start_s, "events"))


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
