"""Fault injection in the embedded lockstep run: what each fault does to the whole stack."""

from __future__ import annotations

import json
from dataclasses import replace

import can
import pytest
from typer.testing import CliRunner

from can_protocol import Control, Frame, HostState, Request, decode
from can_protocol.codec import Rejection
from cli.main import app
from drive.control import PRESETS, DriveController, MotorParams
from sim_backend.ecu import EcuConfig
from sim_backend.experiments import (
    PAPER_SCENARIOS,
    BusRunResult,
    StackNodes,
    make_nodes,
    run_lockstep,
    run_nodes,
)
from sim_backend.inject import InjectionSpec

MOTOR = MotorParams()
LOAD_STEP = PAPER_SCENARIOS["load_step"]
SHORT = replace(LOAD_STEP, duration=0.3)
ECU = EcuConfig(hold_speed_while_disabled=True)


class Collect(can.Listener):
    def __init__(self) -> None:
        self.frames: list[tuple[float, int, bytes]] = []

    def on_message_received(self, msg: can.Message) -> None:
        self.frames.append((msg.timestamp, msg.arbitration_id, bytes(msg.data)))


def lockstep(spec: InjectionSpec, scenario: object = SHORT, **kw: object) -> BusRunResult:
    return run_lockstep(scenario, PRESETS["improved"], MOTOR, inject=spec, **kw)  # type: ignore[arg-type]


def test_every_corrupted_frame_is_rejected_exactly_once() -> None:
    res = lockstep(InjectionSpec(corrupt=0.03, seed=4))
    crc = res.frames.rejected["crc"] + res.ecu_rejected["crc"]
    assert res.injected["corrupt"] > 100
    assert crc == res.injected["corrupt"]
    by_dir = res.injected_by_direction
    assert res.frames.rejected["crc"] == by_dir["ecu_tx"]["corrupt"]
    assert res.ecu_rejected["crc"] == by_dir["ecu_rx"]["corrupt"]
    assert res.ecu_fault == "NONE" and res.host.faults == []


def test_load_step_with_1pct_corruption_and_0p2pct_loss_is_close_to_clean(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """The numbers of docs/faults.md: dip and rise within 1 r/min of the clean run, recovery
    within 5 ms, i_d ripple within 0.05 A; without coasting over lost Feedback the same faults
    cost far more, which is what the coasting is for."""
    spec = InjectionSpec(corrupt=0.01, loss=0.002, seed=1)
    clean = LOAD_STEP.evaluate(lockstep(InjectionSpec(), LOAD_STEP).trace)
    res = lockstep(spec, LOAD_STEP)
    assert res.ecu_fault == "NONE" and res.host.faults == []
    assert res.ecu_state == "SWITCH_ON_DISABLED"
    assert res.injected["loss"] > 5 and res.injected["corrupt"] > 50
    assert res.missed_deadlines > 0 and res.host.coasted_periods > 0  # both sides held
    got = LOAD_STEP.evaluate(res.trace)
    assert got["dip_rpm"] == pytest.approx(clean["dip_rpm"], abs=1.0)
    assert got["rise_rpm"] == pytest.approx(clean["rise_rpm"], abs=1.0)
    assert got["recovery_s"] == pytest.approx(clean["recovery_s"], abs=5e-3)
    assert got["id_pp_a"] == pytest.approx(clean["id_pp_a"], abs=0.05)
    monkeypatch.setattr(DriveController, "coast", lambda self: None)
    blind = LOAD_STEP.evaluate(lockstep(spec, LOAD_STEP).trace)
    # With the rule-based preset (filtered reference, alpha_c below deadbeat) the dip barely
    # moves without coasting; the cost shows as a speed that never settles back in the band.
    assert not blind["recovery_s"] <= clean["recovery_s"] + 5e-3


def test_faulty_runs_are_reproducible_from_the_seed() -> None:
    spec = InjectionSpec(
        loss=0.005,
        corrupt=0.005,
        garble=0.002,
        duplicate=0.005,
        jitter_us=60,
        encoder_glitch=0.0,
        seed=11,
    )
    sc = replace(SHORT, duration=0.1)
    logs = []
    for seed in (11, 11, 12):
        log = Collect()
        res = lockstep(replace(spec, seed=seed), sc, log=log)
        logs.append((log.frames, res.injected))
        assert res.ecu_fault == "NONE"
    assert logs[0] == logs[1]
    assert logs[0][0] != logs[2][0]
    assert all(v > 0 for k, v in logs[0][1].items() if k in ("loss", "corrupt", "duplicate"))


def test_a_silent_ecu_trips_watchdog_and_the_host_reports_feedback_lost() -> None:
    stall = 0.1  # ECU time, s: the ECU is running with its power stage on by then
    res = lockstep(InjectionSpec(stall_after_s=stall))
    assert res.ecu_fault == "WATCHDOG"
    assert res.host.faults == ["FEEDBACK_LOST"]
    assert res.host.host_fault is not None and "no Feedback for" in res.host.host_fault
    # The ECU kept simulating with its answers gone: power off after 20 missed periods.
    assert res.missed_deadlines == ECU.watchdog_periods == 20
    # The host stopped after its Feedback timeout: 50 ms of ECU time after the last one.
    assert res.periods * 1e-4 == pytest.approx(stall + 0.05, abs=2.5e-4)


class OvervoltageAtTheStop:
    """A device that hears the bus, takes down the host's requests, and puts the ECU's DC link
    out of range for the sample whose Feedback ends the scenario: the host asks for
    DISABLE_VOLTAGE with its answer, and hears of the fault in the Status after it."""

    def __init__(self, nodes: StackNodes) -> None:
        self.ecu, self.host = nodes.ecu, nodes.host
        self.requests: list[Request] = []

    def on_frame(self, arbitration_id: int, data: bytes, now: float) -> list[Frame]:
        d = decode(arbitration_id, data)
        if not isinstance(d, Rejection) and isinstance(d.message, Control):
            self.requests.append(Request(d.message.request))
        k0, T_s = self.host.started_period, self.host.config.T_s
        # The host's scenario time of the ECU's next Feedback, as the host counts it.
        if k0 >= 0 and (self.ecu.k + 1 - k0) * T_s >= self.host.duration_s:
            self.ecu.set_u_dc(800.0)
        return []

    def tick(self, now: float) -> list[Frame]:
        return []


def test_a_fault_while_the_host_stops_is_left_latched_for_the_operator() -> None:
    nodes = make_nodes(
        replace(LOAD_STEP, duration=0.05), PRESETS["improved"], MOTOR, ecu_config=ECU
    )
    bus = OvervoltageAtTheStop(nodes)
    res = run_nodes(nodes, others=[bus])
    assert bus.requests[-1] is Request.DISABLE_VOLTAGE  # the stop, and nothing after it
    assert Request.FAULT_RESET not in bus.requests
    assert (res.ecu_state, res.ecu_fault) == ("FAULT", "OVERVOLTAGE")
    assert res.host.faults == ["OVERVOLTAGE"] and nodes.host.state is HostState.FAULT


@pytest.mark.parametrize(("delay_us", "fault"), [(30.0, "NONE"), (60.0, "WATCHDOG")])
def test_a_round_trip_longer_than_a_period_makes_every_command_late(
    delay_us: float, fault: str
) -> None:
    """Feedback and command are each delayed: 2 x 30 us fits in 100 us, 2 x 60 us does not."""
    res = lockstep(InjectionSpec(delay_us=delay_us), replace(SHORT, duration=0.1))
    assert res.ecu_fault == fault
    if fault == "NONE":
        assert res.missed_deadlines == 0 and res.late_commands == 0
    else:
        assert res.late_commands >= 20 and "WATCHDOG" in res.host.faults


def test_jitter_makes_some_commands_late_the_ecu_holds_and_nothing_trips() -> None:
    res = lockstep(InjectionSpec(jitter_us=80, seed=2), replace(SHORT, duration=0.2))
    assert res.ecu_fault == "NONE" and res.host.faults == []
    # Round trip U(0, 80) + U(0, 80) us > 100 us: 28 % of the commands.
    running = res.host.running_periods
    assert 0.2 * running < res.late_commands < 0.36 * running
    assert 0.2 * running < res.missed_deadlines <= res.late_commands  # (power on only)


def test_duplicates_and_garbage_are_rejected_and_harmless() -> None:
    res = lockstep(InjectionSpec(duplicate=0.05, garble=0.01, seed=3))
    assert res.ecu_fault == "NONE" and res.host.faults == []
    rejected = sum(res.frames.rejected.values()) + sum(res.ecu_rejected.values())
    # Each duplicate and each garbled copy is one rejection, unless a garbled copy was the
    # first of a duplicate (then its intact twin is accepted) or passed the CRC (1 in 256).
    assert res.injected["duplicate"] > 200 and res.injected["garble"] > 30
    assert res.injected["duplicate"] <= rejected
    assert rejected <= res.injected["duplicate"] + res.injected["garble"]


def test_encoder_glitch_trips_encoder_and_is_reported_in_drive_run() -> None:
    res = CliRunner().invoke(
        app,
        [
            *("run", "--speed", "300", "--duration", "0.2", "--json"),
            *("--inject", "encoder_glitch=0.002", "--inject", "seed=5"),
        ],
    )
    assert res.exit_code == 3, res.output  # the drive faulted
    summary = json.loads(res.stdout)
    assert summary["outcome"] == "fault"
    assert summary["faults"] == ["ENCODER"]
    assert summary["final_state"] == "FAULT"
    assert summary["injected"]["encoder_glitch"] >= 1
    assert summary["ecu"]["fault"] == "ENCODER"


@pytest.mark.parametrize(
    ("scenario", "config", "faults"),
    [
        ("load_step", {"i_max": 4.0}, ["OVERCURRENT"]),
        ("speed_step", {"overspeed_rpm": 350.0}, ["OVERSPEED"]),
        ("load_step", {"u_dc_max": 500.0}, ["OVERVOLTAGE"]),
        ("load_step", {"u_dc_min": 600.0}, ["UNDERVOLTAGE"]),
    ],
)
def test_limits_trip_their_faults_and_the_host_reports_them(
    scenario: str, config: dict[str, float], faults: list[str]
) -> None:
    """A limit violated while running stops the run; one violated before the start is reset
    once and, as it persists, stops the host instead of a reset loop."""
    sc = replace(PAPER_SCENARIOS[scenario], duration=0.6)
    res = lockstep(InjectionSpec(), sc, ecu_config=replace(ECU, **config))
    assert res.ecu_state == "FAULT"
    assert res.host.faults == faults
    assert res.ecu_fault == faults[-1]
    # The reset before the start is a warning: it was not this run's fault, its return is.
    reset = [w for w in res.host.warnings if "latched before the start" in w]
    assert reset == (
        [f"{faults[0]} was latched before the start; reset"]
        if config.keys() & {"u_dc_max", "u_dc_min"}
        else []
    )


def test_drive_run_json_reports_injected_and_rejected_per_kind_and_reason() -> None:
    res = CliRunner().invoke(
        app,
        [
            *("run", "--scenario", "load_step", "--duration", "0.2", "--json"),
            *("--inject", "corrupt=0.02", "--inject", "loss=0.01", "--inject", "seed=1"),
        ],
    )
    assert res.exit_code == 0, res.output
    s = json.loads(res.stdout)
    assert set(s["injected"]) >= {
        "loss",
        "corrupt",
        "garble",
        "duplicate",
        "delay_us",
        "jitter_us",
        "stall_after_s",
        "encoder_glitch",
    }
    assert s["injected"]["corrupt"] == s["frames"]["rejected"]["crc"] + s["ecu"]["rejected"]["crc"]
    assert s["injected"]["loss"] > 0 and s["faults"] == []
    assert s["missed_deadlines"] > 0 and s["coasted_periods"] > 0
