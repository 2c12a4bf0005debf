"""One `drive sim`, hosts coming and going: `drive run` in other processes over udp_multicast.

Findings (issue 24): a second `drive run` against the same `drive sim` found the
HOST_HEARTBEAT_LOST that the first run's clean exit had latched (real time) or had its first
answer rejected on the alive counter and stopped with FEEDBACK_LOST (lockstep); a `drive run`
on a bus with nothing on it was a drive fault after 5 s; and three identical lockstep runs
across processes gave three dips, as the host joined at whichever period the ECU's timeouts
had reached.
"""

from __future__ import annotations

import json
import signal
import subprocess
import threading
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import can
import pytest

from can_protocol import Frame
from drive.api import run_drive
from drive.control import PRESETS, TABLE_1, EncoderParams, InverterParams
from drive.host import HostConfig
from drive.runtime import (
    BusConfig,
    OnBus,
    build_host,
    run_realtime,
    unique_virtual_channel,
)
from sim_backend.bench import MotorBench
from sim_backend.dyno import DynoNode
from sim_backend.ecu import EcuConfig, EcuNode
from sim_backend.experiments import PAPER_SCENARIOS
from tests.udp import (
    DRIVE,
    ROOT,
    drive_run,
    private_udp,
    requires_msgpack,
    udp_bus_args,
    wait_for,
)


def start_sim(bus: list[str], env: dict[str, str], *args: str) -> subprocess.Popen[str]:
    sim = subprocess.Popen(
        [*DRIVE, "sim", *bus, "--duration", "120", "--json", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        env=env,
        cwd=ROOT,
        text=True,
    )
    assert sim.stderr is not None
    wait_for(sim.stderr, "Ctrl-C stops it", 60.0)
    return sim


def interrupt(sim: subprocess.Popen[str]) -> tuple[int, dict[str, Any]]:
    """Ctrl-C to `drive sim`: its exit code and JSON summary."""
    sim.send_signal(signal.SIGINT)
    out, _ = sim.communicate(timeout=30)
    return sim.returncode, json.loads(out)


def hosts_one_after_the_other(sim_args: list[str], run_args: list[str]) -> tuple:
    """`drive sim` with ``sim_args``, two `drive run` against it in turn, Ctrl-C to the sim:
    the two hosts' JSON summaries, the sim's exit code and its JSON summary."""
    group, port, env = private_udp()
    bus = udp_bus_args(group, port)
    sim = start_sim(bus, env, *sim_args)
    try:
        args = ["--speed", "100", "--duration", "0.2", "--json", "--peer-timeout", "1.0"]
        runs = [drive_run(bus, env, *args, *run_args) for _ in range(2)]
    finally:
        code, ecu = interrupt(sim)
    return [json.loads(r.stdout) for r in runs], [r.returncode for r in runs], code, ecu


@requires_msgpack
def test_a_second_lockstep_host_finds_the_ecu_ready_after_a_clean_exit() -> None:
    """The ECU waits 2 s for an answer, the host 1 s for a Feedback: a first answer rejected
    on its alive counter made the second host give up before the ECU moved on."""
    summaries, codes, code, ecu = hosts_one_after_the_other(
        ["--lockstep", "--lockstep-timeout", "2.0"], []
    )
    for summary in summaries:
        assert summary["faults"] == [] and summary["host_fault"] is None, summary
        assert summary["warnings"] == [] and summary["final_state"] == "SWITCH_ON_DISABLED"
    assert codes == [0, 0]
    # The hosts left cleanly: nothing latched, and Ctrl-C is an interruption (130).
    assert code == 130
    assert ecu["fault"] == "NONE" and ecu["final_state"] == "SWITCH_ON_DISABLED"


@requires_msgpack
def test_a_host_leaving_a_realtime_ecu_cleanly_latches_nothing() -> None:
    """Real time at 1 kHz: a loaded machine may still end a run in WATCHDOG (late answers,
    another matter), and a fault of a run is latched; what a clean exit left was
    HOST_HEARTBEAT_LOST, found by the next host."""
    summaries, _, code, ecu = hosts_one_after_the_other(
        ["--realtime", "--rate", "1000"], ["--rate", "1000"]
    )
    heartbeat = "HOST_HEARTBEAT_LOST"
    for summary in summaries:
        assert not any(heartbeat in f for f in summary["faults"]), summary["faults"]
        assert not any(heartbeat in w for w in summary["warnings"]), summary["warnings"]
    assert code == 130 and ecu["fault"] != heartbeat
    if summaries[0]["faults"] == []:  # a clean first run leaves nothing to reset
        assert summaries[1]["warnings"] == []


@requires_msgpack
def test_drive_run_on_a_bus_with_nothing_on_it_says_no_ecu_answered() -> None:
    group, port, env = private_udp()
    res = drive_run(udp_bus_args(group, port), env, "--speed", "100", "--duration", "0.1")
    assert res.returncode == 2, res.stderr
    errors = [line for line in res.stderr.splitlines() if line.startswith("error:")]
    assert errors == [
        f"error: no ECU answered on udp_multicast channel {group} port {port} (no Feedback from"
        " node 1 within 5 s): is `drive sim` or the board running, on the same interface,"
        " channel, port and bitrate, with that node id?"
    ]
    assert "FEEDBACK_LOST" not in res.stderr + res.stdout


@requires_msgpack
@pytest.mark.parametrize(
    ("command", "detail"),
    [
        # it was a verdict of 2 passed, 4 failed (exit 3) on checks that had nothing to check
        (["conformance"], "no Feedback or Status of node 1 within 2 s"),
        # it was "no frame from the ECU within 3 s", naming no bus
        (["commission", "--out", "motor.toml"], "no frame from the ECU within 3 s"),
    ],
)
def test_a_command_on_a_bus_with_nothing_on_it_says_no_ecu_answered(
    command: list[str], detail: str, tmp_path: Path
) -> None:
    group, port, env = private_udp()
    res = subprocess.run(
        [*DRIVE, *command, *udp_bus_args(group, port)],
        capture_output=True,
        text=True,
        env=env,
        cwd=tmp_path,
        timeout=120,
    )
    assert res.returncode == 2, res.stderr
    errors = [line for line in res.stderr.splitlines() if line.startswith("error:")]
    assert len(errors) == 1 and errors[0].startswith(
        f"error: no ECU answered on udp_multicast channel {group} port {port} ({detail})"
    ), res.stderr
    assert "passed" not in res.stdout
    assert not (tmp_path / "motor.toml").exists()


@requires_msgpack
def test_lockstep_across_processes_repeats_to_the_bit_with_the_dynamometer(
    tmp_path: Path,
) -> None:
    """Three runs, the host started 0, 1.2 and 2.4 s later after the sim each time (more than
    the ECU's lockstep timeout apart): one run, to the last bit of the trace and the dip."""
    results = []
    for delay in (0.0, 1.2, 2.4):
        group, port, env = private_udp()
        bus = udp_bus_args(group, port)
        sim = start_sim(
            bus, env, "--lockstep", "--lockstep-timeout", "1.0", "--initial-speed", "300"
        )
        out = tmp_path / f"run{delay}"
        try:
            time.sleep(delay)
            res = drive_run(
                bus,
                env,
                *("--scenario", "load_step", "--duration", "0.2", "--dyno"),
                *("--peer-timeout", "1.0", "--json", "--out", str(out)),
            )
        finally:
            interrupt(sim)
        assert res.returncode == 0, res.stderr
        summary = json.loads(res.stdout)
        results.append((summary["metrics"], (out / "trace.csv").read_bytes()))
    (metrics, trace), *others = results
    assert metrics["dip_rpm"] > 0.0
    for other_metrics, other_trace in others:
        assert other_metrics == metrics  # the dip and every other metric, to the last bit
        assert other_trace == trace


class StepsRecorded:
    """A lockstep ECU on a bus that notes the load torque of every step it takes."""

    def __init__(self, ecu: EcuNode) -> None:
        self.ecu = ecu
        self.tau_of_step: dict[int, float] = {}  # k: the torque over [t_k, t_(k+1))

    def on_frame(self, arbitration_id: int, data: bytes, now: float) -> list[Frame]:
        return self.ecu.on_frame(arbitration_id, data, now)

    def tick(self, now: float) -> list[Frame]:
        k, tau = self.ecu.k, self.ecu.tau_load
        out = self.ecu.tick(now)
        if self.ecu.k > k:
            self.tau_of_step[k] = tau
        return out


def test_a_load_command_acts_over_the_step_of_the_feedback_it_was_computed_on() -> None:
    """The rule of docs/protocol.md (Lockstep): `drive run --dyno` sends the LoadCommand before
    the host's answer to the same Feedback, so a lockstep ECU on a bus steps with it over
    [t_k, t_(k+1)), as in one process. Finding (issue 24, item 8): it went out after the
    answer, on which the ECU had already stepped, and acted one period later."""
    sc = replace(PAPER_SCENARIOS["load_step"], duration=0.15)
    T_s = 1e-4
    channel = unique_virtual_channel("load-order")
    ecu = StepsRecorded(EcuNode(MotorBench(TABLE_1), EcuConfig(lockstep_timeout_s=1.0)))
    bus = can.Bus(interface="virtual", channel=channel)
    stop = threading.Event()
    sim = threading.Thread(
        target=run_realtime,
        args=(bus, [ecu], 1e-2, stop.is_set),
        kwargs={"first_frames": ecu.ecu.start(0.0), "tick_after_frame": True},
        daemon=True,
    )
    host = build_host(
        TABLE_1,
        EncoderParams(),
        InverterParams(),
        PRESETS["improved"],
        T_s,
        sc.setpoint_source(),
        sc.duration,
        HostConfig(T_s=T_s, feedback_timeout_s=5.0),
    )
    dyno = DynoNode(sc.tau_load.value, T_s)
    sim.start()
    try:
        run_drive([host], OnBus(BusConfig("virtual", channel)), devices=[[dyno]])
    finally:
        stop.set()
        sim.join(10)
        bus.shutdown()
    assert host.report.faults == [] and host.started_period >= 0
    on = next(n for n in range(10**5) if sc.tau_load.value(n * T_s) != sc.tau_load.value(0.0))
    # The host joined at Feedback 0 (repeated until answered): its periods are the ECU's.
    k_on = host.started_period + on  # the Feedback on which the dynamometer computed it
    assert ecu.tau_of_step[k_on] == sc.tau_load.value(on * T_s) != ecu.tau_of_step[k_on - 1]
