"""Every ``drive`` line of the README's command blocks runs as written (on the embedded simulated
ECU), with the exit code and the error line the README shows; the ones that need a real
interface, a second process or minutes are listed, with why, in ``SKIPPED``."""

from __future__ import annotations

import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
README = (ROOT / "README.md").read_text(encoding="utf-8")

SKIPPED: dict[str, str] = {
    "drive run -i socketcan -c can0 --rate 2000 --speed 100": "needs a 10 kHz board on can0",
    "drive sim -i socketcan -c vcan0 --initial-speed 300": "needs vcan0 (root)",
    "drive run -i socketcan -c vcan0 --rate 2000 --scenario load_step --dyno": "needs vcan0",
    "drive sim -i udp_multicast -c ff11:7079:7468:6f6e:6465:6d6f:6d63:6173 --bus-kwargs"
    " port=47311 --initial-speed 300": "a background process (tests/test_isolation_process.py)",
    "drive run -i udp_multicast -c ff11:7079:7468:6f6e:6465:6d6f:6d63:6173 --bus-kwargs"
    " port=47311 --scenario load_step --dyno --json": "needs the drive sim above",
    "drive dump -i socketcan -c can0 --out telemetry.csv --log frames.blf --duration 10": (
        "needs can0"
    ),
    "drive plot telemetry.csv": "plots the CSV of the dump above",
    "drive dashboard": "serves until Ctrl-C (tests/test_dashboard.py runs it with --duration)",
}
"""README command -> why it is not run here."""


def readme_commands() -> list[tuple[str, int, str | None]]:
    """(command, exit code, error line) of every ``drive`` line of the README's ``` blocks.

    A line shown as ``$ drive ...`` followed by ``error: ...`` must exit 2 with that line last
    on stderr; any other must exit 0. ``.venv/bin/`` prefixes, ``&`` and comments are dropped.
    """
    found = []
    for block in re.findall(r"^```[^\n]*\n(.*?)^```", README, re.S | re.M):
        lines = block.splitlines()
        for i, line in enumerate(lines):
            command = line.split(" #")[0].strip().removeprefix("$ ").removesuffix("&").strip()
            command = command.removeprefix(".venv/bin/")
            if not command.startswith("drive "):
                continue
            shown = lines[i + 1] if i + 1 < len(lines) else ""
            error = shown if shown.startswith("error:") else None
            found.append((command, 2 if error else 0, error))
    return found


COMMANDS = readme_commands()


def test_the_skip_list_names_readme_commands_only() -> None:
    assert set(SKIPPED) <= {command for command, _, _ in COMMANDS}
    assert len(COMMANDS) > len(SKIPPED)


@pytest.fixture(scope="module")
def cwd(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One directory for the whole README, in order (a later line may read an earlier's
    output), with the repository's examples where the README finds them."""
    where = tmp_path_factory.mktemp("readme")
    (where / "examples").symlink_to(ROOT / "examples")
    return where


@pytest.mark.parametrize(
    ("command", "code", "error"),
    [c for c in COMMANDS if c[0] not in SKIPPED],
    ids=[c[0][:60] for c in COMMANDS if c[0] not in SKIPPED],
)
def test_readme_command_runs_as_written(
    command: str, code: int, error: str | None, cwd: Path
) -> None:
    args = shlex.split(command)[1:]
    env = {**os.environ, "COLUMNS": "100"}
    res = subprocess.run(
        [sys.executable, "-m", "cli.main", *args],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=300,
        env=env,
    )
    assert res.returncode == code, res.stderr[-2000:]
    assert "Traceback" not in res.stderr
    if error is not None:
        assert res.stderr.splitlines()[-1] == error
