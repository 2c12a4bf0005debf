"""`drive run --mode velocity|position|torque`: a speed ramp's or a move's options, planned and
checked against the motor; a torque step's, checked against the current limit.

Nothing is opened or energised before ``velocity_scenario_or_fail``, ``move_scenario_or_fail``
or ``torque_scenario_or_fail`` has accepted the ramp, the move or the torque: one beyond the
motor's speed, current or voltage, a torque beyond k_t i_max, is refused with one line (exit
2). docs/running.md, "Velocity mode", "Position mode", "Torque mode".
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from enum import StrEnum
from typing import Annotated, Any

import typer

from cli.common import fail
from drive.control import (
    TABLE_1,
    TABLE_1_LIMITS,
    ControllerConfig,
    check_move,
    rad_s_to_rpm,
    rpm_to_rad_s,
)
from drive.files import MotorFile, Profile
from drive.host import Trace
from sim_backend.ecu import EcuConfig
from sim_backend.experiments import (
    MOVE_START_S,
    MetricKind,
    Scenario,
    TorqueStep,
    position_hold_scenario,
    position_move_of,
    position_move_scenario,
    speed_following_error_of,
    speed_ramp_scenario,
    speed_ramps_of,
    torque_step_scenario,
)


class Mode(StrEnum):
    """What a run commands."""

    VELOCITY = "velocity"
    """A speed reference (a scenario's or ``--speed``), ramped with ``--a-max-rpm-s``."""
    POSITION = "position"
    """A position move over the speed loop (``--move-turns`` and the limits)."""
    TORQUE = "torque"
    """A torque step, no outer loop (``--torque-nm``)."""


ModeOpt = Annotated[
    Mode,
    typer.Option(
        "--mode", help="velocity (a speed reference), position (a move) or torque (a step)."
    ),
]
TorqueOpt = Annotated[
    float | None,
    typer.Option(
        "--torque-nm",
        help="Torque mode: step the torque to this, N m (signed, within k_t i_max; unloaded).",
    ),
]
MoveTurnsOpt = Annotated[
    float | None,
    typer.Option("--move-turns", help="Position mode: turn the shaft this far, turns (signed)."),
]
VMaxOpt = Annotated[
    float | None, typer.Option("--v-max-rpm", help="Position mode: the move's top speed, r/min.")
]
AMaxOpt = Annotated[
    float | None,
    typer.Option(
        "--a-max-rpm-s",
        help="The move's acceleration, or velocity mode's: ramp from rest to --speed, r/min/s.",
    ),
]
JMaxOpt = Annotated[
    float | None,
    typer.Option(
        "--j-max-rpm-s2",
        help="The move's or the ramp's jerk, r/min/s^2 (an S-curve; none: a trapezoid).",
    ),
]
FollowingErrorRpmOpt = Annotated[
    float | None,
    typer.Option(
        "--following-error-max-rpm",
        help="Velocity mode: latch FOLLOWING_ERROR beyond this speed error, r/min (none).",
    ),
]
FollowingErrorOpt = Annotated[
    float | None,
    typer.Option(
        "--following-error-max-turns",
        help="Position mode: latch FOLLOWING_ERROR beyond this error, turns (0.25).",
    ),
]

LoadStepOpt = Annotated[
    float | None,
    typer.Option(
        "--load-step-nm",
        help="Position mode: after the move, hold its target against a load step of this, "
        "N m (signed; reports deviation_peak_mrad and recovery_s).",
    ),
]


@dataclass(frozen=True)
class MoveOptions:
    """The position- and torque-mode options of `drive run`, as given (None: not given)."""

    mode: Mode = Mode.VELOCITY
    turns: float | None = None
    v_max_rpm: float | None = None
    a_max_rpm_s: float | None = None
    j_max_rpm_s2: float | None = None
    following_error_max_turns: float | None = None
    torque_nm: float | None = None
    load_step_nm: float | None = None
    following_error_max_rpm: float | None = None

    def given(self, flags: tuple[str, ...] | None = None) -> list[str]:
        """The move and ramp options given (not ``--torque-nm``), by their flags; only those
        of ``flags`` if given."""
        values = {
            "--move-turns": self.turns,
            "--v-max-rpm": self.v_max_rpm,
            "--a-max-rpm-s": self.a_max_rpm_s,
            "--j-max-rpm-s2": self.j_max_rpm_s2,
            "--following-error-max-turns": self.following_error_max_turns,
            "--load-step-nm": self.load_step_nm,
            "--following-error-max-rpm": self.following_error_max_rpm,
        }
        return [
            flag
            for flag, value in values.items()
            if value is not None and (flags is None or flag in flags)
        ]


POSITION_ONLY = (
    "--move-turns",
    "--v-max-rpm",
    "--following-error-max-turns",
    "--load-step-nm",
)
"""The options of position mode alone (its --a-max-rpm-s and --j-max-rpm-s2 ramp a speed in
velocity mode)."""
RAMP = ("--a-max-rpm-s", "--j-max-rpm-s2")
"""The options of a velocity-mode ramp."""
VELOCITY_ONLY = ("--following-error-max-rpm",)
"""The options of velocity mode alone."""


def top_speed_rpm(mf: MotorFile) -> float:
    """The motor's top speed, r/min: its file's ``[limits]``, or else the one the simulated
    ECU's overspeed trip is sized for (3/4 of it)."""
    if mf.limits is not None:
        return mf.limits.speed_max_rpm
    return 0.75 * EcuConfig().overspeed_rpm


def move_scenario_or_fail(
    opts: MoveOptions,
    scenario: Scenario | None,
    mf: MotorFile,
    cfg: ControllerConfig,
    duration: float | None,
) -> Scenario | None:
    """The position_move scenario of the options or of the scenario file given (whose kind
    sets the mode), checked against the motor; None in velocity mode. Exit 2 with one line
    for the first bad option, a move given in velocity mode, a run that ends before the move
    arrives, a move the motor cannot make, or a motor file without the encoder's count."""
    file_move = scenario is not None and scenario.move is not None
    if opts.mode is Mode.VELOCITY and not file_move:
        return None
    if opts.given(VELOCITY_ONLY):
        fail(f"{opts.given(VELOCITY_ONLY)[0]} is an option of --mode velocity")
    given = opts.given()
    if scenario is not None and not file_move:
        fail(f"--mode position runs a move: scenario {scenario.name} has none")
    if file_move and given:
        fail(f"{given[0]}: the scenario file gives the move")
    sc = scenario if scenario is not None else _options_move(opts, duration)
    assert sc.move is not None
    if sc.duration < sc.move.end_s:  # a run that cannot reach the target: no figures
        length = (
            f"--duration {duration:g} s"
            if duration is not None
            else f"scenario {sc.name}'s duration of {sc.duration:g} s"
        )
        fail(f"{length} ends before the move arrives at {sc.move.end_s:g} s")
    # A move the motor cannot make is an InvalidInput: one line, exit 2 (cli.exitcodes).
    check_move(
        sc.move, mf.motor, cfg.limits.i_q_max, mf.inverter.u_dc, rpm_to_rad_s(top_speed_rpm(mf))
    )
    if not mf.counts_given:
        fail(
            "--mode position counts the shaft in encoder counts: the motor file's [encoder] "
            "must give counts_per_rev (16384 is only assumed)"
        )
    return sc


def speed_within_motor_or_fail(sc: Scenario, mf: MotorFile) -> None:
    """Exit 2 with one line for a speed reference beyond the motor's top speed
    (``top_speed_rpm``): the drive would trip OVERSPEED, or run the motor past its rating."""
    peak = max(abs(v) for v in sc.speed_ref_rpm.values)
    top = top_speed_rpm(mf)
    if peak > top:
        fail(
            f"scenario {sc.name}'s speed reference reaches {peak:g} r/min, beyond the motor's "
            f"top speed of {top:g} r/min"
        )


def velocity_scenario_or_fail(
    opts: MoveOptions,
    scenario: Scenario,
    speed_rpm: float | None,
    mf: MotorFile,
    cfg: ControllerConfig,
    duration: float | None,
) -> Scenario:
    """Velocity mode's scenario: the one named (``--scenario`` or ``--speed``) as it stands,
    or, with ``--a-max-rpm-s``, a ramp from rest to ``--speed``; with
    ``--following-error-max-rpm`` its limit. A speed_ramp scenario (the file's or the ramp's)
    is checked against the motor. Exit 2 with one line for a position-mode option, a ramp
    without ``--speed`` or beside a file's, a limit that is not a positive number, or a ramp
    the motor cannot make."""
    if opts.given(POSITION_ONLY):
        fail(f"{opts.given(POSITION_ONLY)[0]} is an option of --mode position")
    ramp = opts.given(RAMP)
    sc = scenario
    if ramp:
        if speed_rpm is None:
            fail(f"{ramp[0]} in velocity mode ramps from rest to --speed: give --speed")
        if opts.a_max_rpm_s is None:
            fail("--j-max-rpm-s2 in velocity mode needs --a-max-rpm-s")
        steps = Profile.steps([(0.0, 0.0), (MOVE_START_S, speed_rpm)])
        ramps = speed_ramps_of(steps, opts.a_max_rpm_s, opts.j_max_rpm_s2)
        if duration is not None and duration <= ramps.ends_s()[-1]:
            fail(
                f"--duration {duration:g} s ends before the ramp arrives at "
                f"{ramps.ends_s()[-1]:g} s"
            )
        sc = speed_ramp_scenario(ramps, steps, duration=duration)
    if opts.following_error_max_rpm is not None:
        fe = speed_following_error_of(opts.following_error_max_rpm)
        sc = replace(sc, speed_following_error_max=fe)
    if sc.ramp is not None:
        # A ramp the motor cannot make is an InvalidInput: one line, exit 2 (cli.exitcodes).
        sc.ramp.check(
            mf.motor, cfg.limits.i_q_max, mf.inverter.u_dc, rpm_to_rad_s(top_speed_rpm(mf))
        )
    return sc


def ramp_summary(sc: Scenario) -> dict[str, Any]:
    """The planned speed changes of a velocity-mode ramp as the JSON reports them (``ramp``)."""
    assert sc.ramp is not None
    lim = sc.ramp.limits
    fe = sc.speed_following_error_max
    return {
        "a_max_rpm_s": rad_s_to_rpm(lim.a_max),
        "j_max_rpm_s2": rad_s_to_rpm(lim.j_max) if math.isfinite(lim.j_max) else None,
        "following_error_max_rpm": rad_s_to_rpm(fe) if fe is not None else None,
    }


def torque_scenario_or_fail(
    opts: MoveOptions,
    scenario: str | None,
    speed_rpm: float | None,
    mf: MotorFile,
    cfg: ControllerConfig,
    duration: float | None,
) -> Scenario | None:
    """The torque_step scenario of ``--mode torque --torque-nm``; None in the other modes.
    Exit 2 with one line for ``--torque-nm`` in another mode, a scenario, a speed or a move
    option in torque mode, no ``--torque-nm``, a torque that is not finite or beyond what the
    current limit gives (k_t i_max), or a run that ends before the step."""
    if opts.mode is not Mode.TORQUE:
        if opts.torque_nm is not None:
            fail("--torque-nm is an option of --mode torque")
        return None
    given = opts.given()
    if given:
        fail(f"{given[0]} is not an option of --mode torque")
    if scenario is not None or speed_rpm is not None:
        fail("--mode torque runs a torque step (--torque-nm), not --scenario or --speed")
    tau = opts.torque_nm
    if tau is None:
        fail("--mode torque needs --torque-nm")
    rated = _rated_or_fail(tau, "--torque-nm", mf, cfg)
    step = TorqueStep(tau, rated)
    if duration is not None and duration <= step.start_s:
        fail(f"--duration {duration:g} s ends before the torque steps at {step.start_s:g} s")
    return torque_step_scenario(step, duration)


def mode_summary(sc: Scenario, trace: Trace) -> dict[str, Any]:
    """What the JSON reports of a run's mode beside its metrics: a position move's ``move``, a
    torque step's ``torque``, a ramp's ``ramp`` and ``speed_changes`` (from ``trace``'s true
    speed); nothing for a speed profile."""
    out: dict[str, Any] = {}
    if sc.move is not None:
        out["move"] = move_summary(sc)
    if sc.torque is not None:
        out["torque"] = torque_summary(sc)
    if sc.ramp is not None:
        out["ramp"] = ramp_summary(sc)
        out["speed_changes"] = sc.speed_changes(trace)
    return out


def file_torque_or_fail(
    opts: MoveOptions, scenario: Scenario, mf: MotorFile, cfg: ControllerConfig
) -> Scenario:
    """A torque_step scenario file bound to the motor: its rated torque k_t i_rated. Exit 2 with
    one line for a mode option beside it (the file gives the torque) or a torque beyond the
    rated one."""
    assert scenario.torque is not None
    given = [*opts.given(), *(["--torque-nm"] if opts.torque_nm is not None else [])]
    if given:
        fail(f"{given[0]}: the scenario file gives the torque")
    step = scenario.torque
    rated = _rated_or_fail(step.tau_nm, "[torque] torque_nm", mf, cfg)
    return replace(scenario, torque=replace(step, rated_nm=rated))


def _rated_or_fail(tau: float, what: str, mf: MotorFile, cfg: ControllerConfig) -> float:
    """The motor's rated torque k_t i_rated (``rated_current``), N m; exit 2 with one line if
    ``tau`` (N m) is not finite or beyond what the current limit gives, k_t i_max."""
    k_t, i_max = mf.motor.k_t, cfg.limits.i_q_max
    peak = k_t * i_max
    if not math.isfinite(tau):
        fail(f"{what} must be a finite number of N m, got {tau!r}")
    if abs(tau) > peak:
        fail(
            f"{what} {tau:g} N m is beyond what the current limit gives, k_t i_max = "
            f"{k_t:.4g} N m/A x {i_max:g} A = {peak:.4g} N m"
        )
    return k_t * rated_current(mf, i_max)


def rated_current(mf: MotorFile, i_max: float) -> float:
    """The motor's rated current, A: its file's ``[limits] i_rated`` (or, without one, its
    ``i_max``); Table 1's 14.3 A without a file; else the current limit ``i_max`` (A)."""
    limits = mf.limits
    if limits is None and mf.motor == TABLE_1:
        limits = TABLE_1_LIMITS
    return i_max if limits is None else limits.rated_current


def torque_summary(sc: Scenario) -> dict[str, float]:
    """The torque step of a torque-mode run as the JSON reports it (``torque``)."""
    assert sc.torque is not None
    step = sc.torque
    return {"torque_nm": step.tau_nm, "rated_nm": step.rated_nm, "start_s": step.start_s}


def _options_move(opts: MoveOptions, duration: float | None) -> Scenario:
    """The move of the command line's options (``--move-turns`` and the limits)."""
    missing = [
        flag
        for flag, value in (
            ("--move-turns", opts.turns),
            ("--v-max-rpm", opts.v_max_rpm),
            ("--a-max-rpm-s", opts.a_max_rpm_s),
        )
        if value is None
    ]
    if missing:
        fail(f"--mode position needs {', '.join(missing)}")
    assert opts.turns is not None and opts.v_max_rpm is not None
    assert opts.a_max_rpm_s is not None
    move = position_move_of(
        opts.turns,
        opts.v_max_rpm,
        opts.a_max_rpm_s,
        opts.j_max_rpm_s2,
        opts.following_error_max_turns,
    )
    if opts.load_step_nm is not None:
        return position_hold_scenario(move, opts.load_step_nm, duration)
    return position_move_scenario(move, duration)


def move_summary(sc: Scenario) -> dict[str, Any]:
    """The move of a position-mode run as the JSON reports it (``move``)."""
    assert sc.move is not None
    move = sc.move
    lim = move.limits
    return {
        "turns": move.distance / (2.0 * math.pi),
        "v_max_rpm": rad_s_to_rpm(lim.v_max),
        "a_max_rpm_s": rad_s_to_rpm(lim.a_max),
        "j_max_rpm_s2": rad_s_to_rpm(lim.j_max) if math.isfinite(lim.j_max) else None,
        "start_s": move.start_s,
        "end_s": move.end_s,
        "following_error_max_turns": move.following_error_max / (2.0 * math.pi),
        **(
            {"load_step_nm": sc.tau_load.value(sc.events[1]), "load_on_s": sc.events[1]}
            if sc.kind is MetricKind.POSITION_HOLD
            else {}
        ),
    }
