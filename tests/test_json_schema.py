"""Each command's ``--json`` object has exactly the keys docs/json.md lists for it (cheap
options: short runs on the embedded simulated ECU)."""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any

import pytest
from typer.testing import CliRunner

from cli.main import app

DOC = (Path(__file__).resolve().parent.parent / "docs" / "json.md").read_text(encoding="utf-8")


def documented(command: str) -> tuple[set[str], set[str]]:
    """(every key, the optional ones) of the section ``## drive COMMAND``."""
    section = DOC.split(f"\n## drive {command}\n", 1)[1].split("\n## ", 1)[0]
    keys: set[str] = set()
    optional: set[str] = set()
    for line in section.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) < 3 or not cells[0].startswith("`"):
            continue
        names = set(re.findall(r"`([^`]+)`", cells[0]))
        keys |= names
        if cells[2].startswith("Only"):
            optional |= names
    return keys, optional


def paths(obj: Any, prefix: str = "") -> set[str]:
    """The dotted key paths of a JSON object; ``[]`` for the objects of a list."""
    if isinstance(obj, dict) and obj:
        out: set[str] = set()
        for key, value in obj.items():
            out |= paths(value, f"{prefix}.{key}" if prefix else key)
        return out
    if isinstance(obj, list) and obj and isinstance(obj[0], dict):
        return set().union(*(paths(item, prefix + "[]") for item in obj))
    return {prefix}


def covered(path: str, key: str) -> bool:
    """``path`` is ``key`` or lies under a wildcard ``key`` (``a.*``, ``a.*.*``)."""
    if "*" not in key:
        return path == key
    pattern = re.escape(key).replace(r"\*", r"[^.]+")
    stem = key.split(".*")[0]
    return path == stem or re.fullmatch(pattern + r"(\..+)?", path) is not None


SWEEP = ["-p", "L=0.5:2.0:2", "-p", "R=0.8:1.5:2", "--duration", "0.12", "--local"]
COMMANDS: dict[str, list[str]] = {
    "run": ["run", "--speed", "300", "--duration", "0.05"],
    "sim": ["sim", "--duration", "0.1"],
    "commission": ["commission", "--pole-pairs", "4"],
    "dump": ["dump", "-i", "virtual", "-c", "test-json-schema-dump", "--duration", "0.05"],
    "bench control": [
        "bench",
        "control",
        "--scenario",
        "speed_step",
        "--no-margins",
        "--no-limit-cycle-lowl",
        "--no-thermal",
    ],
    "bench loop": ["bench", "loop", "--no-realtime", "--repeats", "1", "--lockstep-s", "0.05"],
    "sweep": ["sweep", "--scenario", "inductance_2x", *SWEEP],
    "conformance": ["conformance"],
}


@pytest.mark.parametrize("command", list(COMMANDS))
def test_the_json_keys_are_the_documented_ones(command: str, tmp_path: Path) -> None:
    args = COMMANDS[command]
    if command == "commission":
        args = [*args, "--out", str(tmp_path / "motor.toml")]
    result = CliRunner().invoke(app, [*args, "--json"])
    assert result.exit_code == 0, result.output
    found = paths(json.loads(result.stdout))
    keys, optional = documented(command)
    undocumented = {p for p in found if not any(covered(p, k) for k in keys)}
    assert undocumented == set()
    absent = {k for k in keys - optional if not any(covered(p, k) for p in found)}
    assert absent == set()


def test_decode_json_keys_are_the_documented_ones(tmp_path: Path) -> None:
    runner = CliRunner()
    out = tmp_path / "run"
    ran = runner.invoke(app, ["run", "--speed", "300", "--duration", "0.02", "--out", str(out)])
    assert ran.exit_code == 0, ran.output
    result = runner.invoke(app, ["decode", str(out / "frames.log"), "--json"])
    assert result.exit_code == 0, result.output
    found = paths(json.loads(result.stdout))
    keys, optional = documented("decode")
    assert {p for p in found if not any(covered(p, k) for k in keys)} == set()
    assert {k for k in keys - optional if not any(covered(p, k) for p in found)} == set()
