"""drive.api: the example runs; the face drives `drive sim` in another process over
udp_multicast (twice against the same sim: nothing is left latched) and the embedded drive;
bad commands are refused with one line and change nothing."""

from __future__ import annotations

import re
import subprocess
import sys
import time
from collections.abc import Callable

import pytest

from can_protocol.errors import CannotRun, InvalidInput
from drive.api import Drive, DriveState, make_move, make_velocity
from drive.control import PRESETS, MotorParams
from drive.runtime import BusConfig
from sim_backend.experiments import BenchConfig, embedded_drive, make_nodes, run_nodes
from sim_backend.experiments.embedded import RECORD_S, idle_scenario
from tests.test_lifecycle_process import start_sim
from tests.udp import ROOT, private_udp, requires_msgpack, udp_bus_args

WAIT_S = 30.0
"""Bound of every wait for the drive (a loaded machine runs a lockstep sim slower than real
time; nothing here measures speed)."""


def until(drive: Drive, cond: Callable[[DriveState], bool], what: str) -> DriveState:
    """Let the drive run until ``cond`` holds of its state (raising on any fault)."""
    end = time.monotonic() + WAIT_S
    while not cond(state := drive.wait(0.01)):
        assert time.monotonic() < end, f"{what}: not within {WAIT_S:g} s: {state}"
    return state


def exercise(drive: Drive) -> None:
    """Enable, each mode with a switch while enabled, read the state, stop."""
    state = drive.enable()
    assert state.cia402_state == "OPERATION_ENABLED" and state.mode == "speed"
    drive.velocity(300.0, accel_rpm_s=6000.0)
    until(drive, lambda s: abs(s.speed_rpm - 300.0) < 15.0 and s.t_s > 0.2, "300 r/min")
    drive.torque(0.0)
    assert drive.state().mode == "torque"
    drive.velocity(0.0, accel_rpm_s=6000.0)
    state = until(drive, lambda s: abs(s.speed_rpm) < 5.0, "at rest")
    assert state.mode == "speed"
    start = state.position_turn
    drive.move(0.5, v_max_rpm=300.0, a_max_rpm_s=6000.0)
    state = until(
        drive,
        lambda s: abs(s.position_turn - start - 0.5) < 0.01 and abs(s.speed_rpm) < 5.0,
        "moved half a turn",
    )
    assert state.mode == "position"
    assert state.faults == () and state.host_fault is None
    drive.disable()
    until(drive, lambda s: s.cia402_state == "SWITCH_ON_DISABLED", "disabled")


def test_the_example_runs() -> None:
    out = subprocess.run(
        [sys.executable, "examples/api_move.py"],
        capture_output=True,
        text=True,
        cwd=ROOT,
        env={"PYTHONPATH": str(ROOT)},
        timeout=120,
    )
    assert out.returncode == 0, out.stderr
    moved = re.search(r"moved (\S+) turn", out.stdout)
    assert moved is not None, out.stdout
    assert float(moved.group(1)) == pytest.approx(2.0, abs=1e-3)  # paced to the wall clock


def test_the_embedded_drive_through_the_face() -> None:
    with embedded_drive(rate_hz=2000.0) as drive:
        exercise(drive)
        assert not drive.ecu.power_stage_on
    assert not drive.ecu.power_stage_on  # closed: the power stage off before the bus


def test_bad_commands_are_refused_with_one_line() -> None:
    for bad in (
        lambda: make_velocity(float("nan")),
        lambda: make_velocity(100.0, rad_s=1.0),
        lambda: make_move(1.0, v_max_rpm=-1.0, a_max_rpm_s=100.0),
        lambda: make_move(None, v_max_rpm=1.0, a_max_rpm_s=100.0),
    ):
        with pytest.raises(InvalidInput) as info:
            bad()
        assert "\n" not in str(info.value)
    with embedded_drive(rate_hz=2000.0, speed_limit_rpm=1000.0) as drive:
        drive.enable()
        with pytest.raises(InvalidInput, match="beyond the limit"):
            drive.velocity(5000.0)
        with pytest.raises(InvalidInput, match="beyond the motor"):
            drive.move(1.0, v_max_rpm=90_000.0, a_max_rpm_s=1000.0)
        assert drive.state().mode == "speed"  # nothing changed


def test_a_closed_drive_refuses_calls() -> None:
    drive = embedded_drive(rate_hz=2000.0)
    with pytest.raises(CannotRun, match="not running"):
        drive.state()


@requires_msgpack
def test_the_face_drives_a_sim_in_another_process_twice() -> None:
    group, port, env = private_udp()
    sim = start_sim(udp_bus_args(group, port), env, "--rate", "2000", "--lockstep-timeout", "1.0")
    try:
        for _ in range(2):
            config = BusConfig("udp_multicast", group, options={"port": port})
            with Drive.on_bus(config, rate_hz=2000.0, peer_timeout_s=1.0) as drive:
                exercise(drive)
    finally:
        sim.terminate()
        sim.communicate(timeout=30)


def test_an_embedded_drive_keeps_a_bounded_record_of_the_plant() -> None:
    """A drive may run for hours: its bench keeps the true signals of the last second only
    (before, four entries a period without end)."""
    with embedded_drive(rate_hz=2000.0) as drive:
        assert drive.bench.keep == round(RECORD_S * 2000.0)
    nodes = make_nodes(idle_scenario(0.05), PRESETS["improved"], MotorParams(), BenchConfig())
    bench = nodes.ecu.bench
    bench.keep = 100
    run_nodes(nodes)
    assert 0 < len(bench.true_w_m) <= 100 and len(bench.true_tau_load) <= 100
    assert max(bench.true_w_m) - min(bench.true_w_m) == 99  # the last 100 periods


def test_an_unknown_preset_is_refused_with_one_line() -> None:
    """Embedded or on a bus, the one preset lookup (before: a KeyError from embedded_drive)."""
    with pytest.raises(InvalidInput, match="unknown controller 'nope'; choose from"):
        embedded_drive(preset="nope")
    with pytest.raises(InvalidInput, match="unknown controller 'nope'"):
        Drive.on_bus(BusConfig("virtual", "api-preset"), preset="nope")
