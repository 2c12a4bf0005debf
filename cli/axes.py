"""The axes of `drive run`: ``--axis NODE[:MOTOR.toml]`` (repeatable) or ``--axes FILE``.

An axes file is TOML with one ``[axes.NODE]`` table per node id; every key is optional, and what
an axis does not say comes from the command line (the seed: ``--seed`` plus the axis's
position). The keys and an example are in docs/axes.md ("Choosing the axes").
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from cli.common import NODE, SEED, fail
from drive.files import InputFileError, check_keys, read_toml, table
from sim_backend.experiments import SPEED_RPM

AXIS_KEYS = ("motor", "controller", "scenario", "speed_rpm", "seed", "inject")
"""What an ``[axes.N]`` table may say."""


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
) -> list[AxisSpec]:
    """The axes of ``--axis``/``--axes`` (empty when neither is given), or exit 2 with one
    line: a bad node id, a node given twice, a bad axes file."""
    if axis and axes_file is not None:
        fail("give either --axis or --axes, not both")
    if axes_file is not None:
        specs = _from_file(axes_file, motor, controller, scenario, speed_rpm, seed, inject)
    else:
        specs = [
            _from_option(text, i, motor, controller, scenario, speed_rpm, seed, inject)
            for i, text in enumerate(axis or [])
        ]
    nodes = [s.node for s in specs]
    for n in nodes:
        if nodes.count(n) > 1:
            fail(f"node {n} is given twice; every axis needs its own node id")
    return specs


def _from_option(
    text: str,
    position: int,
    motor: Path | None,
    controller: str,
    scenario: str | None,
    speed_rpm: float | None,
    seed: int,
    inject: list[str] | None,
) -> AxisSpec:
    node_text, sep, motor_text = text.partition(":")
    try:
        node = int(NODE.check(int(node_text), f"--axis {text}: node id"))
    except ValueError as exc:
        if isinstance(exc, InputFileError):
            fail(str(exc))
        fail(f"--axis {text!r}: expected NODE[:MOTOR.toml], NODE a node id in {NODE}")
    if sep and not motor_text:
        fail(f"--axis {text!r}: no motor file after ':'")
    path = Path(motor_text) if motor_text else motor
    return AxisSpec(node, path, controller, scenario, speed_rpm, seed + position, inject)


def _from_file(
    path: Path,
    motor: Path | None,
    controller: str,
    scenario: str | None,
    speed_rpm: float | None,
    seed: int,
    inject: list[str] | None,
) -> list[AxisSpec]:
    data = read_toml(path)
    check_keys(data, "", ("axes",))
    axes = table(data, "axes", required=True)
    assert axes is not None
    if not axes:
        raise InputFileError(f"{path}: [axes] has no axis")
    specs = []
    for position, (key, value) in enumerate(axes.items()):
        where = f"{path}: [axes.{key}]"
        try:
            node = int(NODE.check(int(key), f"{where} node id"))
        except ValueError as exc:
            if isinstance(exc, InputFileError):
                raise
            raise InputFileError(f"{where}: a node id in {NODE}, got {key!r}") from None
        if not isinstance(value, dict):
            raise InputFileError(f"{where}: not a table")
        check_keys(value, where, AXIS_KEYS)
        if "scenario" in value and "speed_rpm" in value:
            raise InputFileError(f"{where}: give either scenario or speed_rpm, not both")
        own = "scenario" in value or "speed_rpm" in value
        specs.append(
            AxisSpec(
                node=node,
                motor=path.parent / _text(value, where, "motor") if "motor" in value else motor,
                controller=_text(value, where, "controller")
                if "controller" in value
                else controller,
                scenario=_text(value, where, "scenario")
                if "scenario" in value
                else (None if own else scenario),
                speed_rpm=SPEED_RPM.check(value["speed_rpm"], f"{where} speed_rpm")
                if "speed_rpm" in value
                else (None if own else speed_rpm),
                seed=int(SEED.check(value["seed"], f"{where} seed"))
                if "seed" in value
                else seed + position,
                inject=_texts(value, where, "inject") if "inject" in value else inject,
            )
        )
    return specs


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
