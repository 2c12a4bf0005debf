"""Bad options on the command line: one line on stderr, exit code 2, no traceback."""

from __future__ import annotations

import subprocess
import sys

import pytest


@pytest.mark.parametrize(
    ("args", "words"),
    [
        (["run", "--rate", "abc"], "Invalid value for '--rate'"),
        (["run", "--bogus"], "No such option: --bogus"),
        (["nope"], "No such command 'nope'"),
        (["bench", "control", "--scenario", "nope"], "unknown scenario 'nope'"),
        (["run", "--spin-us", "-1"], "--spin-us must be >= 0, got -1"),
        (["sim", "--spin-us", "-5"], "--spin-us must be >= 0, got -5"),
    ],
)
def test_bad_options_give_one_line_and_exit_2(args: list[str], words: str) -> None:
    res = subprocess.run(
        [sys.executable, "-c", "from cli.main import main; main()", *args],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert res.returncode == 2
    lines = [line for line in res.stderr.splitlines() if line.strip()]
    assert len(lines) == 1, res.stderr
    assert words in lines[0]
    assert "Traceback" not in res.stderr


def test_help_still_exits_0() -> None:
    res = subprocess.run(
        [sys.executable, "-c", "from cli.main import main; main()", "--help"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert res.returncode == 0
    assert "commission" in res.stdout
