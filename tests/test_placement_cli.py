"""`drive run --placement host|drive --host-rate HZ`: checked before anything is energised (one
line, exit 2), and a drive-placement run in lockstep that reports as every run does."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

DRIVE = [sys.executable, "-c", "from cli.main import main; main()"]


def drive_run(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [*DRIVE, "run", *args], capture_output=True, text=True, timeout=300, check=False
    )


SPEED = ["--speed", "100", "--duration", "0.1"]


@pytest.mark.parametrize(
    ("args", "line"),
    [
        ([*SPEED, "--placement", "sideways"], "--placement must be host or drive, got 'sideways'"),
        (
            [*SPEED, "--host-rate", "1000"],
            "--host-rate is the drive placement's; give --placement drive too",
        ),
        (
            [*SPEED, "--placement", "drive", "--host-rate", "50"],
            "--host-rate must lie between 100 and 2000 Hz, got 50",
        ),
        (
            [*SPEED, "--placement", "drive", "--rate", "1000", "--host-rate", "2000"],
            "--host-rate must lie between 100 and 1000 Hz, got 2000",
        ),
        (
            [*SPEED, "--placement", "drive", "--host-rate", "300"],
            "--host-rate must divide --rate 10000 Hz (a whole number of periods), got 300",
        ),
        (
            ["--placement", "drive", "--mode", "torque", "--torque-nm", "1", "--duration", "0.1"],
            "--placement drive runs velocity mode in this version",
        ),
    ],
)
def test_bad_placement_options_give_one_line_and_exit_2(args: list[str], line: str) -> None:
    r = drive_run(*args)
    assert r.returncode == 2, r.stderr
    assert r.stderr.strip().splitlines()[-1] == f"error: {line}"


def test_a_drive_placement_run_completes_at_1khz_over_a_10khz_board() -> None:
    r = drive_run("--placement", "drive", "--speed", "300", "--duration", "0.3", "--json")
    assert r.returncode == 0, r.stderr
    summary = json.loads(r.stdout)
    assert summary["outcome"] == "completed" and summary["faults"] == []
    # Scenario periods are the host's: 1 ms each.
    assert summary["periods"] == 300
