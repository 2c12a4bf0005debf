"""`drive commission` against `drive sim` in another process, over udp_multicast.

The true motor (a 48 V servo, 7 pole pairs, its parameters moved off its example file, an
8192-count encoder at -2.1 rad, 2 us of inverter dead time) exists only in the simulator's
process; the commissioning process sees frames. Each test run uses a group of its
own on an interface-local IPv6 address (ff11::, never IPv4) and a UDP port of its own
(``--bus-kwargs port=N``, ``tests/udp.py``), so that it never hears other runs on the machine:
Linux hands a socket bound to a port the datagrams of every group joined on that port.

Then the round trip: the motor file written drives the paper's speed step on the true plant
with metrics close to those of the true parameters, and so does the servo's own load step (a
quarter of its peak torque, as in ``drive bench control --matrix``: the paper's 5 N m is beyond
the servo).
"""

from __future__ import annotations

import json
import math
import signal
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

from drive.files import load_motor_file, save_motor_file
from tests.test_commission import (
    OFFSET_TOL,
    TARGETS,
    assert_round_trip,
    example,
    motor_scenarios,
)
from tests.udp import private_udp, requires_msgpack, udp_bus_args, wait_for

pytestmark = requires_msgpack

ROOT = Path(__file__).resolve().parents[1]
DRIVE = [sys.executable, "-m", "cli.main"]
TRUE = example("servo_48v_7pp", -2.1, 8192, R=0.8, L=1.25, psi_f=1.1, J=0.8, B=1.3)
LIMITS = ["--max-current", "12", "--max-speed", "1000"]
RATE_HZ = 2000
"""A rate a classic CAN bus carries (at most 2.9 kHz at 80 % load at 1 Mbit/s)."""
LOCKSTEP_TIMEOUT_S = 0.5
"""drive sim's lockstep timeout: a machine under load can stall a process for 0.1 s."""


@dataclass(frozen=True)
class AgainstSim:
    """A ``drive commission --json`` run against ``drive sim --lockstep --json`` in another
    process: the commission's exit code, stdout and stderr, and the simulator's summary."""

    returncode: int
    stdout: str
    stderr: str
    sim: dict[str, Any]


def commission_against_sim(sim_args: list[str], commission_args: list[str]) -> AgainstSim:
    """``drive sim`` (lockstep at ``RATE_HZ``, with ``sim_args``) started on a private
    udp_multicast group and waited for, ``drive commission`` (``commission_args``) run to its
    end against it, the simulator stopped (SIGINT) and its summary read."""
    group, port, env = private_udp()
    bus = udp_bus_args(group, port)
    sim_opts = ["--lockstep", "--lockstep-timeout", str(LOCKSTEP_TIMEOUT_S), "--rate", str(RATE_HZ)]
    sim = subprocess.Popen(
        [*DRIVE, "sim", *bus, *sim_args, "--duration", "120", "--json", *sim_opts],
        cwd=ROOT,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        bufsize=0,
    )
    try:
        assert sim.stderr is not None
        wait_for(sim.stderr, "running", 30.0)
        host = subprocess.run(
            [*DRIVE, "commission", *bus, "--rate", str(RATE_HZ), *commission_args, "--json"],
            cwd=ROOT,
            env=env,
            capture_output=True,
            text=True,
            timeout=120,
        )
    finally:
        if sim.poll() is None:
            sim.send_signal(signal.SIGINT)
        try:
            sim_out, sim_err = sim.communicate(timeout=20)
        finally:
            if sim.poll() is None:
                sim.kill()
                sim.communicate()
    assert "Traceback" not in host.stderr
    assert "Traceback" not in sim_err.decode(), sim_err
    return AgainstSim(host.returncode, host.stdout, host.stderr, json.loads(sim_out))


@pytest.fixture(scope="module")
def over_the_bus(tmp_path_factory: pytest.TempPathFactory) -> tuple[dict, dict, Path]:
    """Commission TRUE over udp_multicast, the host driving every period (``--identify
    host``; the board's own identification is the drive placement test's): (commission JSON,
    sim JSON, found file)."""
    tmp = tmp_path_factory.mktemp("commission")
    true_file, found_file = tmp / "TRUE.toml", tmp / "FOUND.toml"
    save_motor_file(true_file, TRUE)
    # `drive sim` as a user starts it, in lockstep and without --free-shaft. Finding (issue 24,
    # item 3): its dynamometer held the shaft whenever the power stage was off, and the
    # coast-down stopped with "the rotor does not slow down"; it lets go at the first enable.
    run = commission_against_sim(
        ["--motor", str(true_file)],
        ["--pole-pairs", "7", "--counts-per-rev", "8192", *LIMITS, "--identify", "host",
         "--out", str(found_file)],
    )  # fmt: skip
    assert run.returncode == 0, run.stderr
    summary = json.loads(run.stdout)
    assert summary["identified_on"] == "host"
    return summary, run.sim, found_file


def test_commission_over_udp_multicast_meets_the_targets(
    over_the_bus: tuple[dict, dict, Path],
) -> None:
    summary, ecu, found_file = over_the_bus
    keys = {"R_ohm", "L_h", "psi_f_wb", "J_kgm2", "B_nms", "encoder_offset_rad", "motor_file"}
    assert keys <= summary.keys()
    m = TRUE.motor
    truth = {"R": m.R, "L": m.L, "psi_f": m.psi_f, "J": m.J, "B": m.B}
    got = {
        "R": summary["R_ohm"],
        "L": summary["L_h"],
        "psi_f": summary["psi_f_wb"],
        "J": summary["J_kgm2"],
        "B": summary["B_nms"],
    }
    for name, tol in TARGETS.items():
        assert abs(got[name] / truth[name] - 1.0) < tol, (name, got, truth)
    offset_error = math.remainder(summary["encoder_offset_rad"] - TRUE.encoder.offset, 2 * math.pi)
    assert abs(offset_error) < OFFSET_TOL
    # The file says what the JSON says, rounded (6 digits, the offset to 1e-6 rad).
    assert summary["motor_file"] == str(found_file)
    found = load_motor_file(found_file)
    assert pytest.approx(got["R"], rel=5e-6) == found.motor.R
    assert pytest.approx(got["L"], rel=5e-6) == found.motor.L
    assert found.motor.p == 7 and found.encoder.counts_per_rev == 8192
    assert abs(found.encoder.offset - summary["encoder_offset_rad"]) <= 5e-7
    # Both sides agree the run ended cleanly, power stage off.
    assert summary["final_state"] == "SWITCH_ON_DISABLED"
    assert ecu["final_state"] == "SWITCH_ON_DISABLED"
    assert ecu["fault"] == "NONE"
    assert ecu["missed_deadlines"] == 0
    # Never beyond the limits given.
    seen, limits = summary["seen"], summary["limits"]
    assert seen["i_max_a"] <= limits["i_max_a"]
    assert seen["speed_max_rpm"] <= limits["speed_max_rpm"]
    assert seen["u_max_v"] <= limits["u_max_v"]


def test_round_trip_with_the_file_found_over_the_bus(
    over_the_bus: tuple[dict, dict, Path],
) -> None:
    _, _, found_file = over_the_bus
    assert_round_trip(load_motor_file(found_file), TRUE, motor_scenarios(TRUE))


CHECK_ARGS = [
    *("--max-current", "3", "--placement", "drive", "--host-rate", "500"),
    *("--peer-timeout", str(LOCKSTEP_TIMEOUT_S)),
]
"""The Table 1 motor at 2 kHz, then the drive placement's check with the host at 500 Hz; a
loaded machine can stall the lockstep simulator past the default 50 ms (FEEDBACK_LOST)."""


def test_commission_in_the_drive_placement_over_udp_multicast(tmp_path: Path) -> None:
    # The Table 1 motor in `drive sim` (lockstep at 2 kHz), identified over the bus by the
    # host (against a lockstep simulator the board's identification, paced by the host's
    # heartbeat, overspeeds now and then in its rotate step: 1128 r/min of a 1000 r/min limit,
    # one run in three; tests/test_commission_board.py covers it in lockstep), then the board's
    # drive placement configured from the model found and held at 300 r/min with the host at
    # 500 Hz: on a bus the check sees what a host sees, the encoder's speed.
    args = [*CHECK_ARGS, "--identify", "host", "--out", str(tmp_path / "found.toml")]
    run = commission_against_sim([], args)
    assert run.returncode == 0, run.stderr
    summary = json.loads(run.stdout)
    assert summary["identified_on"] == "host"
    check = summary["drive_placement"]
    assert check["judged_on"] == "encoder" and check["speed_error_true_rpm"] is None
    # 0.3 s at 500 Hz: 150 setpoint periods, configured, no fault, within 1 % on the encoder
    # (measured -0.81 %, 13.7 r/min peak to peak), the power stage off after.
    assert (check["host_rate_hz"], check["periods"]) == (500.0, 150)
    assert check["refused"] is None and check["faults"] == [] and check["passed"] is True
    assert abs(check["speed_error_percent"]) <= 1.0
    assert check["final_state"] == "SWITCH_ON_DISABLED"
    assert "drive placement at 500 Hz: held 300 r/min with an encoder-speed error" in run.stderr
    assert run.sim["fault"] == "NONE" and run.sim["power_stage_on"] is False
