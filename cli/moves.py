"""`drive run --mode position`: the move's options, planned and checked against the motor.

Nothing is opened or energised before ``move_scenario_or_fail`` has accepted the move: a
move beyond the motor's speed, current or voltage is refused with one line (exit 2).
docs/running.md, "Position mode".
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import StrEnum
from typing import Annotated, Any

import typer

from can_protocol.errors import InvalidInput
from cli.common import fail
from drive.control import ControllerConfig, check_move
from drive.files import MotorFile
from sim_backend.ecu import EcuConfig
from sim_backend.experiments import Scenario, position_move_of, position_move_scenario


class Mode(StrEnum):
    """What a run commands."""

    VELOCITY = "velocity"
    """A speed reference (a scenario's or ``--speed``): today's mode."""
    POSITION = "position"
    """A position move over the speed loop (``--move-turns`` and the limits)."""


ModeOpt = Annotated[
    Mode,
    typer.Option("--mode", help="velocity (a speed reference) or position (a move)."),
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
    """The position-mode options of `drive run`, as given (None: not given)."""

    mode: Mode = Mode.VELOCITY
    turns: float | None = None
    v_max_rpm: float | None = None
    a_max_rpm_s: float | None = None
    j_max_rpm_s2: float | None = None
    following_error_max_turns: float | None = None

    def given(self) -> list[str]:
        """The move options given, by their flags."""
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
    try:
        check_move(
            sc.move,
            mf.motor,
            cfg.limits.i_q_max,
            mf.inverter.u_dc,
            top_speed_rpm(mf) * math.pi / 30.0,
        )
    except InvalidInput as exc:
        fail(str(exc))
    return sc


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
    try:
        move = position_move_of(
            opts.turns,
            opts.v_max_rpm,
            opts.a_max_rpm_s,
            opts.j_max_rpm_s2,
            opts.following_error_max_turns,
        )
        return position_move_scenario(move, duration)
    except InvalidInput as exc:
        fail(str(exc))


def move_summary(sc: Scenario) -> dict[str, Any]:
    """The move of a position-mode run as the JSON reports it (``move``)."""
    assert sc.move is not None
    move = sc.move
    rpm = 30.0 / math.pi
    lim = move.limits
    return {
        "turns": move.distance / (2.0 * math.pi),
        "v_max_rpm": lim.v_max * rpm,
        "a_max_rpm_s": lim.a_max * rpm,
        "j_max_rpm_s2": lim.j_max * rpm if math.isfinite(lim.j_max) else None,
        "start_s": move.start_s,
        "end_s": move.end_s,
        "following_error_max_turns": move.following_error_max / (2.0 * math.pi),
    }
