"""`drive run --mode position|torque`: a move's options, planned and checked against the motor;
a torque step's, checked against the current limit.

Nothing is opened or energised before ``move_scenario_or_fail`` (``torque_scenario_or_fail``)
has accepted the move (the torque): a move beyond the motor's speed, current or voltage, a
torque beyond k_t i_max, is refused with one line (exit 2). docs/running.md, "Position mode",
"Torque mode".
"""

from __future__ import annotations

import math
from dataclasses import dataclass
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
from drive.files import MotorFile
from sim_backend.ecu import EcuConfig
from sim_backend.experiments import (
    Scenario,
    TorqueStep,
    position_move_of,
    position_move_scenario,
    torque_step_scenario,
)


class Mode(StrEnum):
    """What a run commands."""

    VELOCITY = "velocity"
    """A speed reference (a scenario's or ``--speed``): today's mode."""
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
    typer.Option("--a-max-rpm-s", help="Position mode: the move's acceleration, r/min/s."),
]
JMaxOpt = Annotated[
    float | None,
    typer.Option(
        "--j-max-rpm-s2",
        help="Position mode: the move's jerk, r/min/s^2 (an S-curve; none: a trapezoid).",
    ),
]
FollowingErrorOpt = Annotated[
    float | None,
    typer.Option(
        "--following-error-max-turns",
        help="Position mode: latch FOLLOWING_ERROR beyond this error, turns (0.25).",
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

    def given(self) -> list[str]:
        """The move options given (not ``--torque-nm``), by their flags."""
        flags = {
            "--move-turns": self.turns,
            "--v-max-rpm": self.v_max_rpm,
            "--a-max-rpm-s": self.a_max_rpm_s,
            "--j-max-rpm-s2": self.j_max_rpm_s2,
            "--following-error-max-turns": self.following_error_max_turns,
        }
        return [flag for flag, value in flags.items() if value is not None]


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
    for the first bad option, a move given in velocity mode, or a move the motor cannot
    make."""
    given = opts.given()
    file_move = scenario is not None and scenario.move is not None
    if opts.mode is Mode.VELOCITY and not file_move:
        if given:
            fail(f"{given[0]} is an option of --mode position")
        return None
    if scenario is not None and not file_move:
        fail(f"--mode position runs a move: scenario {scenario.name} has none")
    if file_move and given:
        fail(f"{given[0]}: the scenario file gives the move")
    sc = scenario if scenario is not None else _options_move(opts, duration)
    assert sc.move is not None
    # A move the motor cannot make is an InvalidInput: one line, exit 2 (cli.exitcodes).
    check_move(
        sc.move, mf.motor, cfg.limits.i_q_max, mf.inverter.u_dc, rpm_to_rad_s(top_speed_rpm(mf))
    )
    return sc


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
        fail(f"{given[0]} is an option of --mode position")
    if scenario is not None or speed_rpm is not None:
        fail("--mode torque runs a torque step (--torque-nm), not --scenario or --speed")
    tau = opts.torque_nm
    if tau is None:
        fail("--mode torque needs --torque-nm")
    k_t, i_max = mf.motor.k_t, cfg.limits.i_q_max
    peak = k_t * i_max
    if not math.isfinite(tau):
        fail(f"--torque-nm must be a finite number of N m, got {tau!r}")
    if abs(tau) > peak:
        fail(
            f"--torque-nm {tau:g} N m is beyond what the current limit gives, k_t i_max = "
            f"{k_t:.4g} N m/A x {i_max:g} A = {peak:.4g} N m"
        )
    step = TorqueStep(tau, k_t * rated_current(mf, i_max))
    if duration is not None and duration <= step.start_s:
        fail(f"--duration {duration:g} s ends before the torque steps at {step.start_s:g} s")
    return torque_step_scenario(step, duration)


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
    }
