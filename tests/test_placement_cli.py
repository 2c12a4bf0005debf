"""`drive run --placement host|drive --host-rate HZ`: checked before anything is energised (one
line, exit 2), and a drive-placement run in lockstep that reports as every run does."""

from __future__ import annotations

import json

import pytest
from typer.testing import CliRunner, Result

from cli.main import app


def drive_run(*args: str) -> Result:
    """``drive run`` in this process: the checks and the runs are the command's own, without
    a Python start-up and the imports per case (4-5 s each on a loaded machine)."""
    return CliRunner().invoke(app, ["run", *args])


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
            [*SPEED, "--placement", "drive", "--host-rate", "100", "--bandwidth", "speed=100"],
            "tuning speed = 100 rad/s exceeds what a current loop of 3000 rad/s and a 100 Hz"
            " outer loop's delay of 15.5 ms supports: at most 25.83",
        ),
    ],
)
def test_bad_placement_options_give_one_line_and_exit_2(args: list[str], line: str) -> None:
    r = drive_run(*args)
    assert r.exit_code == 2, r.output
    assert r.stderr.strip().splitlines()[-1] == f"error: {line}"


def test_rates_below_the_motor_s_electrical_rate_are_accepted_in_the_drive_placement() -> None:
    # Table 1's motor needs 673 Hz for its current loop: the board's, at 10 kHz here; the
    # host's outer loop is designed for its own 250 Hz (drive.control.rules.outer_delay).
    r = drive_run(
        "--placement",
        "drive",
        "--host-rate",
        "250",
        "--speed",
        "100",
        "--duration",
        "0.3",
        "--json",
    )
    assert r.exit_code == 0, r.output
    summary = json.loads(r.stdout)
    assert summary["outcome"] == "completed" and summary["faults"] == []
    assert summary["periods"] == 75


@pytest.mark.parametrize(
    ("mode", "metric", "limit"),
    [
        (
            ["--mode", "torque", "--torque-nm", "3", "--duration", "0.3"],
            "torque_error_percent_rated",
            2.0,
        ),
        (
            [
                "--mode",
                "position",
                "--move-turns",
                "1",
                "--v-max-rpm",
                "600",
                "--a-max-rpm-s",
                "6000",
            ],
            "final_error_turn",
            0.001,
        ),
    ],
)
def test_torque_and_position_modes_run_in_the_drive_placement(
    mode: list[str], metric: str, limit: float
) -> None:
    # Measured at 1 kHz over a 10 kHz board: torque 0.24 % of rated; the move's final error
    # 3.6e-5 turn (following error at most 0.00094 turn).
    r = drive_run("--placement", "drive", *mode, "--json")
    assert r.exit_code == 0, r.output
    summary = json.loads(r.stdout)
    assert summary["outcome"] == "completed" and summary["faults"] == []
    assert abs(summary["metrics"][metric]) < limit


def test_a_drive_placement_run_completes_at_1khz_over_a_10khz_board() -> None:
    r = drive_run("--placement", "drive", "--speed", "300", "--duration", "0.3", "--json")
    assert r.exit_code == 0, r.output
    summary = json.loads(r.stdout)
    assert summary["outcome"] == "completed" and summary["faults"] == []
    # Scenario periods are the host's: 1 ms each.
    assert summary["periods"] == 300
