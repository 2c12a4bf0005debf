"""The axes of `drive run`: ``--axis NODE[:MOTOR.toml]`` (repeatable) or ``--axes FILE``.

An axes file is TOML with one ``[axes.NODE]`` table per node id; every key is optional, and what
an axis does not say comes from the command line (the seed: ``--seed`` plus the axis's
position). An axis's mode is its own too (``mode`` and the mode's options, named as the flags
of `drive run`), and so is its placement (``placement``, ``host_rate_hz``). The keys and an
example are in docs/axes.md ("Choosing the axes").
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from can_protocol import Placement
from cli.common import NODE, SEED, fail
from cli.moves import Mode, MoveOptions
from drive.files import InputFileError, check_keys, read_toml, table
from sim_backend.experiments import SPEED_RPM

MODE_KEYS = (
    "mode",
    "move_turns",
    "v_max_rpm",
    "a_max_rpm_s",
    "j_max_rpm_s2",
    "following_error_max_turns",
    "following_error_max_rpm",
    "torque_nm",
)
"""An axis's mode and its options, named as `drive run`'s flags (``--move-turns``: move_turns)."""

PLACEMENT_KEYS = ("placement", "host_rate_hz")
"""An axis's placement and, in the drive placement, its host's setpoint rate (``--placement``,
``--host-rate``)."""

AXIS_KEYS = (
    "motor",
    "controller",
    "scenario",
    "speed_rpm",
    "seed",
    "inject",
    *MODE_KEYS,
    *PLACEMENT_KEYS,
)
"""What an ``[axes.N]`` table may say."""


@dataclass(frozen=True)
class AxisPlacement:
    """Where an axis's current loop runs, and the host's setpoint rate in the drive placement
    (None: the default); checked against the run's rate by `drive run` (``placed_or_fail``).
    ``given``: how a refusal names the rate (the option, or the axes file's key)."""

    placement: Placement = Placement.HOST
    host_rate_hz: float | None = None
    given: str = "--host-rate"


@dataclass(frozen=True)
class AxisSpec:
    """One axis of a run, as the options and the axes file give it."""

    node: int
    motor: Path | None
    controller: str
    scenario: str | None
    speed_rpm: float | None
    seed: int
    inject: list[str] | None
    move: MoveOptions = MoveOptions()  # noqa: RUF009 - frozen, shared safely
    placed: AxisPlacement = AxisPlacement()


@dataclass(frozen=True)
class _CommandLine:
    """What the options give an axis that does not say it itself."""

    motor: Path | None
    controller: str
    scenario: str | None
    speed_rpm: float | None
    seed: int
    inject: list[str] | None
    move: MoveOptions
    placed: AxisPlacement


def axes_or_fail(
    axis: list[str] | None,
    axes_file: Path | None,
    *,
    motor: Path | None,
    controller: str,
    scenario: str | None,
    speed_rpm: float | None,
    seed: int,
    inject: list[str] | None,
    move: MoveOptions = MoveOptions(),  # noqa: B008 - frozen, shared safely
    placed: AxisPlacement = AxisPlacement(),
) -> list[AxisSpec]:
    """The axes of ``--axis``/``--axes`` (empty when neither is given), or exit 2 with one
    line: a bad node id, a node given twice, a bad axes file."""
    if axis and axes_file is not None:
        fail("give either --axis or --axes, not both")
    given = _CommandLine(motor, controller, scenario, speed_rpm, seed, inject, move, placed)
    if axes_file is not None:
        specs = _from_file(axes_file, given)
    else:
        specs = [_from_option(text, i, given) for i, text in enumerate(axis or [])]
    nodes = [s.node for s in specs]
    for n in nodes:
        if nodes.count(n) > 1:
            fail(f"node {n} is given twice; every axis needs its own node id")
    return specs


def _from_option(text: str, position: int, given: _CommandLine) -> AxisSpec:
    node_text, sep, motor_text = text.partition(":")
    try:
        node = int(NODE.check(int(node_text), f"--axis {text}: node id"))
    except ValueError as exc:
        if isinstance(exc, InputFileError):
            fail(str(exc))
        fail(f"--axis {text!r}: expected NODE[:MOTOR.toml], NODE a node id in {NODE}")
    if sep and not motor_text:
        fail(f"--axis {text!r}: no motor file after ':'")
    path = Path(motor_text) if motor_text else given.motor
    return AxisSpec(
        node,
        path,
        given.controller,
        given.scenario,
        given.speed_rpm,
        given.seed + position,
        given.inject,
        given.move,
        given.placed,
    )


def _from_file(path: Path, given: _CommandLine) -> list[AxisSpec]:
    data = read_toml(path)
    check_keys(data, "", ("axes",))
    axes = table(data, "axes", required=True)
    assert axes is not None
    if not axes:
        raise InputFileError(f"{path}: [axes] has no axis")
    specs = []
    for position, (key, value) in enumerate(axes.items()):
        where = f"{path}: [axes.{key}]"
        node = _node(key, where)
        if not isinstance(value, dict):
            raise InputFileError(f"{where}: not a table")
        check_keys(value, where, AXIS_KEYS)
        specs.append(_from_table(value, where, node, path.parent, given, position))
    return specs


def _node(key: str, where: str) -> int:
    """The node id of an ``[axes.N]`` table."""
    try:
        return int(NODE.check(int(key), f"{where} node id"))
    except ValueError as exc:
        if isinstance(exc, InputFileError):
            raise
        raise InputFileError(f"{where}: a node id in {NODE}, got {key!r}") from None


def _from_table(
    t: dict[str, Any], where: str, node: int, folder: Path, given: _CommandLine, position: int
) -> AxisSpec:
    """The axis of an ``[axes.N]`` table: its keys, else the options (``folder`` is the axes
    file's, which a motor file is relative to)."""
    if "scenario" in t and "speed_rpm" in t:
        raise InputFileError(f"{where}: give either scenario or speed_rpm, not both")
    # An axis's own scenario, speed or mode stands for what it runs: the options' go.
    own = any(k in t for k in ("scenario", "speed_rpm", *MODE_KEYS))
    return AxisSpec(
        node=node,
        motor=folder / _text(t, where, "motor") if "motor" in t else given.motor,
        controller=_text(t, where, "controller") if "controller" in t else given.controller,
        scenario=_text(t, where, "scenario")
        if "scenario" in t
        else (None if own else given.scenario),
        speed_rpm=SPEED_RPM.check(t["speed_rpm"], f"{where} speed_rpm")
        if "speed_rpm" in t
        else (None if own else given.speed_rpm),
        seed=int(SEED.check(t["seed"], f"{where} seed")) if "seed" in t else given.seed + position,
        inject=_texts(t, where, "inject") if "inject" in t else given.inject,
        move=_mode(t, where) if any(k in t for k in MODE_KEYS) else given.move,
        placed=_placement(t, where, given.placed),
    )


def _placement(t: dict[str, Any], where: str, given: AxisPlacement) -> AxisPlacement:
    """The placement of an ``[axes.N]`` table (the host's unless it says) and its host rate,
    which only the drive placement takes; ``given``, the options', when it says neither."""
    if not any(k in t for k in PLACEMENT_KEYS):
        return given
    names = [p.name.lower() for p in Placement]
    name = t.get("placement", Placement.HOST.name.lower())
    if name not in names:
        raise InputFileError(f"{where} placement: one of {', '.join(names)}, got {name!r}")
    placement = Placement[name.upper()]
    rate = t.get("host_rate_hz")
    if rate is not None:
        if placement is Placement.HOST:
            raise InputFileError(
                f'{where} host_rate_hz is the drive placement\'s; add placement = "drive"'
            )
        if isinstance(rate, bool) or not isinstance(rate, int | float):
            raise InputFileError(f"{where} host_rate_hz: expected a number, got {rate!r}")
        rate = float(rate)
    return AxisPlacement(placement, rate, f"{where} host_rate_hz")


def _mode(t: dict[str, Any], where: str) -> MoveOptions:
    """The mode of an ``[axes.N]`` table and its options (velocity unless it says)."""
    mode = t.get("mode", Mode.VELOCITY.value)
    if mode not in [m.value for m in Mode]:
        raise InputFileError(
            f"{where} mode: one of {', '.join(m.value for m in Mode)}, got {mode!r}"
        )
    numbers = {}
    for key in MODE_KEYS[1:]:
        value = t.get(key)
        if value is not None and (isinstance(value, bool) or not isinstance(value, int | float)):
            raise InputFileError(f"{where} {key}: expected a number, got {value!r}")
        numbers[key] = None if value is None else float(value)
    return MoveOptions(
        Mode(mode),
        turns=numbers["move_turns"],
        v_max_rpm=numbers["v_max_rpm"],
        a_max_rpm_s=numbers["a_max_rpm_s"],
        j_max_rpm_s2=numbers["j_max_rpm_s2"],
        following_error_max_turns=numbers["following_error_max_turns"],
        torque_nm=numbers["torque_nm"],
        following_error_max_rpm=numbers["following_error_max_rpm"],
    )


def _text(t: dict[str, Any], where: str, key: str) -> str:
    value = t[key]
    if not isinstance(value, str) or not value:
        raise InputFileError(f"{where} {key}: expected a non-empty string, got {value!r}")
    return value


def _texts(t: dict[str, Any], where: str, key: str) -> list[str]:
    value = t[key]
    if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
        raise InputFileError(f"{where} {key}: expected a list of strings, got {value!r}")
    return list(value)
