"""The drive placement end to end in lockstep: the host's outer loop at its own rate, the ECU's
current loop, the configuration exchange before enable and its refusals.

Judged on the plant's true signals (``ProbedBench``), never on the host's estimates.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import replace

import numpy as np
import pytest

from can_protocol import (
    LAYOUT_OF,
    ConfigValue,
    CurrentSetpoint,
    Encoder,
    Identity,
    Placement,
    frame_id,
)
from can_protocol.config import SETPOINT_HOLD_S, SETPOINT_RAMP_S
from can_protocol.errors import InvalidInput
from drive.control import PRESETS, TABLE_1_LIMITS, MotorParams, park
from drive.host import HostConfig
from sim_backend.ecu import EcuConfig
from sim_backend.experiments import PAPER_SCENARIOS, BenchConfig, make_nodes
from sim_backend.experiments.bus_run import BusRunResult, run_lockstep, run_nodes
from sim_backend.experiments.closed_loop import ProbedBench
from sim_backend.experiments.scenarios import (
    PlantRatios,
    Profile,
    Scenario,
    TorqueStep,
    position_move_of,
    position_move_scenario,
    torque_step_scenario,
)

MOTOR = MotorParams()
RPM = 60.0 / (2.0 * math.pi)


def drive(period_s: float, **kw: object) -> HostConfig:
    return HostConfig(placement=Placement.DRIVE, setpoint_period_s=period_s, **kw)  # type: ignore[arg-type]


def run(
    scenario: str, duration: float, host: HostConfig, **kw: object
) -> tuple[BusRunResult, np.ndarray, np.ndarray]:
    """A lockstep run; the true q current (A) and speed (r/min) of every ECU period from the
    host's start on."""
    sc = replace(PAPER_SCENARIOS[scenario], duration=duration)
    nodes = make_nodes(sc, PRESETS["improved"], MOTOR, BenchConfig(seed=1), host, **kw)  # type: ignore[arg-type]
    result = run_nodes(nodes)
    b = nodes.ecu.bench
    assert isinstance(b, ProbedBench)
    k0 = nodes.host.started_period
    ks = [k for k in sorted(b.true_w_m) if k >= k0] if k0 >= 0 else []
    i_q = [park(b.true_i_ab[k][0], b.true_i_ab[k][1], MOTOR.p * b.true_theta_m[k])[1] for k in ks]
    return result, np.array(i_q), np.array([b.true_w_m[k] * RPM for k in ks])


def test_drive_placement_at_the_ecu_rate_gives_the_host_placement_s_currents() -> None:
    # The paper's load step (300 r/min, a load torque on and off). The board's current loop is
    # the host's DriveController, so the only differences are the setpoint's one period of
    # latency and the frames' quantisation (the host's currents at 5 mA, its voltages at
    # 20 mV; the board's own samples and voltages are not quantised).
    host, i_q_host, w_host = run("load_step", 0.3, HostConfig())
    board, i_q_board, w_board = run("load_step", 0.3, drive(1e-4))
    for r in (host, board):
        assert r.host.faults == [] and r.ecu_fault == "NONE"
    n = min(len(i_q_host), len(i_q_board))
    assert n > 2900
    diff = i_q_host[:n] - i_q_board[:n]
    # Measured: rms 0.051 A on a current of 4.1 A rms, at most 0.30 A; speeds within 2.5 r/min.
    assert np.sqrt(np.mean(diff**2)) < 0.1
    assert np.abs(diff).max() < 0.5
    assert np.abs(w_host[:n] - w_board[:n]).max() < 5.0


def test_drive_placement_at_1khz_holds_a_speed_step_on_table_1_s_motor() -> None:
    # The host's loops designed for 1 ms and the delay they see (rules.outer_delay), the
    # board's at 10 kHz.
    host, _, _ = run("speed_step", 0.4, HostConfig())
    board, _, w = run("speed_step", 0.4, drive(1e-3))
    assert board.host.faults == [] and board.ecu_fault == "NONE"
    assert board.host.running_periods == 400
    # Measured: 400.06 r/min over the last 50 ms of the 400 r/min step, never above 400.4
    # r/min (before the outer-loop rule: 399.4 and 400.2); the host placement 400.0.
    assert abs(w[-500:].mean() - 400.0) < 4.0
    assert w.max() < 404.0
    # A tenth of the frames: Feedback and CurrentSetpoint at 1 kHz (measured 1161 in 10108).
    assert board.bus_frames < host.bus_frames / 5


def test_a_board_without_the_drive_placement_is_refused_before_any_request() -> None:
    r, i_q, _ = run("speed_step", 0.05, drive(1e-3), ecu_config=EcuConfig(placements=1))
    assert r.host.refused == (
        "drive placement: the ECU does not offer it (Identity.placements bit 1 is 0)"
    )
    assert r.ecu_state == "SWITCH_ON_DISABLED" and len(i_q) == 0


def test_a_configuration_the_board_refuses_is_refused_and_nothing_is_enabled() -> None:
    # 1.05 ms is not a whole number of the board's 100 us periods: its answer is OUT_OF_RANGE.
    r, i_q, _ = run("speed_step", 0.05, drive(1.05e-3))
    assert r.host.refused == (
        "configuration: the ECU answered SETPOINT_PERIOD = 0 (OUT_OF_RANGE), this host wrote 1050"
    )
    assert r.ecu_state == "SWITCH_ON_DISABLED" and len(i_q) == 0


def test_a_configuration_outside_the_table_is_refused_before_any_frame() -> None:
    with pytest.raises(InvalidInput, match=r"^configuration SETPOINT_TIMEOUT = 2.0 s is outside"):
        run("speed_step", 0.05, drive(1e-3, setpoint_timeout_s=2.0))


def test_a_host_that_stops_sending_setpoints_gets_the_reaction_in_the_documented_time() -> None:
    # The host runs on (heartbeat, Control) but its CurrentSetpoint frames stop at 0.1 s.
    sc = replace(PAPER_SCENARIOS["load_step"], duration=0.4)
    nodes = make_nodes(sc, PRESETS["improved"], MOTOR, BenchConfig(seed=1), drive(1e-3))
    host, ecu = nodes.host, nodes.ecu
    setpoint_id = frame_id(LAYOUT_OF[CurrentSetpoint].message_type, 1)
    last_setpoint_k: list[int] = []
    host_on_frame = host.on_frame

    def silent_after(fid: int, data: bytes, now: float) -> list[tuple[int, bytes]]:
        out = host_on_frame(fid, data, now)
        if host.t < 0.1:
            if any(f == setpoint_id for f, _ in out):
                last_setpoint_k.append(ecu.k)
            return out
        return [(f, d) for f, d in out if f != setpoint_id]

    host.on_frame = silent_after  # type: ignore[method-assign, assignment]
    seen: list[tuple[int, str, bool]] = []
    ecu_tick, ecu_deadline = nodes.ecu_node.tick, nodes.ecu_node.deadline

    Step = Callable[[float], list[tuple[int, bytes]]]

    def watch(step: Step) -> Step:
        def stepped(now: float) -> list[tuple[int, bytes]]:
            out = step(now)
            seen.append((ecu.k, ecu.fault.name, ecu.u_ab_applied is not None))
            return out

        return stepped

    nodes.ecu_node.tick = watch(ecu_tick)  # type: ignore[method-assign, assignment]
    nodes.ecu_node.deadline = watch(ecu_deadline)  # type: ignore[method-assign, assignment]
    r = run_nodes(nodes)
    assert r.ecu_fault == "SETPOINT_TIMEOUT" and r.ecu_state == "FAULT"
    assert "SETPOINT_TIMEOUT" in r.host.faults
    tripped = min(k for k, fault, _ in seen if fault == "SETPOINT_TIMEOUT")
    off = min(k for k, fault, on in seen if fault == "SETPOINT_TIMEOUT" and not on)
    timeout = round(HostConfig().setpoint_timeout_s / 1e-4)
    # The last setpoint took effect at the ECU period it arrived in; the trip comes
    # timeout + 1 periods later, the power stage off 12 ms (120 periods) after the trip.
    assert tripped == last_setpoint_k[-1] + timeout + 1
    assert off - tripped == round((SETPOINT_RAMP_S + SETPOINT_HOLD_S) / 1e-4)


@pytest.mark.parametrize("placement", ["host", "drive"])
def test_a_version_2_board_works_in_the_host_placement_only(placement: str) -> None:
    sc = replace(PAPER_SCENARIOS["speed_step"], duration=0.05)
    hc = HostConfig() if placement == "host" else drive(1e-3)
    host = make_nodes(sc, PRESETS["improved"], MOTOR, BenchConfig(seed=1), hc).host
    # What a version-2 board announces: its capability bits are reserved, 0.
    why = host.check_identity(Identity(2, 20, 1e-4, 0.05), Encoder(16384, 4000.0))
    if placement == "host":
        assert why is None
    else:
        assert why == (
            "drive placement: the ECU speaks protocol version 2, which has no drive placement"
            " (version 3 has)"
        )


def test_a_board_that_never_answers_the_configuration_is_refused_after_the_connect_timeout() -> (
    None
):
    sc = replace(PAPER_SCENARIOS["speed_step"], duration=0.05)
    nodes = make_nodes(
        sc, PRESETS["improved"], MOTOR, BenchConfig(seed=1), drive(1e-3, connect_timeout_s=0.2)
    )
    answer_id = frame_id(LAYOUT_OF[ConfigValue].message_type, 1)
    ecu_on_frame = nodes.ecu_node.on_frame

    def mute(fid: int, data: bytes, now: float) -> list[tuple[int, bytes]]:
        return [(f, d) for f, d in ecu_on_frame(fid, data, now) if f != answer_id]

    nodes.ecu_node.on_frame = mute  # type: ignore[method-assign, assignment]
    r = run_nodes(nodes)
    assert r.host.refused == "configuration: no answer from the ECU within 0.2 s (at PLACEMENT)"
    assert r.ecu_state == "SWITCH_ON_DISABLED" and r.host.running_periods == 0


def held_load_step(duration: float) -> Scenario:
    """The paper's load step (5 N m at 300 r/min) held to 0.2 s before the end: a slow host
    rate's loop needs longer than the paper's 0.2 s to take the load back."""
    return replace(
        PAPER_SCENARIOS["load_step"],
        duration=duration,
        tau_load=Profile.steps([(0.0, 0.0), (0.1, 5.0), (duration - 0.2, 0.0)]),
        events=(0.1, duration - 0.2),
    )


@pytest.mark.parametrize(
    ("controller", "rate_hz"), [("improved", 250), ("baseline", 250), ("improved", 100)]
)
def test_host_rates_below_the_motor_s_electrical_rate_hold_the_load_step(
    controller: str, rate_hz: int
) -> None:
    # Table 1's motor needs 673 Hz for a current loop; the board's runs at 10 kHz and the
    # host's outer loop is designed for its own rate and delay (rules.outer_delay), where it
    # was refused before. Measured over the last 50 ms before the load comes off (true speed):
    # improved 250 Hz 0.26 %, baseline 250 Hz 0.02 %, improved 100 Hz 0.52 %.
    sc = held_load_step(1.2)
    nodes = make_nodes(sc, PRESETS[controller], MOTOR, BenchConfig(seed=1), drive(1.0 / rate_hz))
    r = run_nodes(nodes)
    assert r.host.faults == [] and r.ecu_fault == "NONE"
    b = nodes.ecu.bench
    assert isinstance(b, ProbedBench)
    k0 = nodes.host.started_period
    off = k0 + round(sc.events[1] / 1e-4)
    w = np.array([b.true_w_m[k] * RPM for k in range(off - 500, off)])
    assert [b.true_tau_load[k] for k in (off - 500, off - 1)] == [5.0, 5.0]
    assert abs(w.mean() - 300.0) < 3.0


@pytest.mark.parametrize("controller", ["baseline", "improved"])
def test_torque_mode_in_the_drive_placement_holds_the_true_torque(controller: str) -> None:
    # The host sends the torque as the setpoint's tau_ff, the board's torque-mode loop
    # (CURRENT_MODE torque) makes it a current. Measured at 1 kHz, exact model: 0.13-0.38 % of
    # rated (0.13-1.25 % with the model's k_t alone).
    rated = MOTOR.k_t * TABLE_1_LIMITS.rated_current
    for share in (0.25, 1.0):
        sc = torque_step_scenario(TorqueStep(share * rated, rated))
        res = run_lockstep(sc, PRESETS[controller], MOTOR, BenchConfig(), host_config=drive(1e-3))
        assert res.ecu_fault == "NONE" and res.host.faults == []
        assert sc.evaluate(res.trace)["torque_error_percent_rated"] < 2.0


@pytest.mark.parametrize("controller", ["baseline", "improved"])
def test_the_boards_torque_mode_holds_the_true_torque_under_a_mismatched_plant(
    controller: str,
) -> None:
    # Plant R 1.4x, psi_f 0.9x. The table's CURRENT_MODE torque builds the board's loop as the
    # host's torque-mode controller (its flux estimate corrects k_t). Measured at 1 kHz:
    # 0.69 and 1.21 % of rated at 25 % and 100 %; with the model's k_t (CURRENT_MODE current)
    # 2.54-3.16 % and 10.14-12.59 %.
    rated = MOTOR.k_t * TABLE_1_LIMITS.rated_current
    for share in (0.25, 1.0):
        step = torque_step_scenario(TorqueStep(share * rated, rated))
        sc = replace(step, plant=PlantRatios(R=1.4, psi_f=0.9))
        res = run_lockstep(sc, PRESETS[controller], MOTOR, BenchConfig(), host_config=drive(1e-3))
        assert res.ecu_fault == "NONE" and res.host.faults == []
        assert sc.evaluate(res.trace)["torque_error_percent_rated"] < 2.0


def test_a_position_move_in_the_drive_placement_ends_on_its_target() -> None:
    # PositionLoop over the speed loop at 1 kHz; judged on the plant's true angle. Measured:
    # final 3.6e-5 turn, following error at most 0.00094 turn (host placement 0.00032; 0.0078
    # with the torque feedforward's lead of a current loop at 1 ms).
    sc = position_move_scenario(position_move_of(1.0, 600.0, 6000.0))
    res = run_lockstep(sc, PRESETS["improved"], MOTOR, BenchConfig(), host_config=drive(1e-3))
    assert res.ecu_fault == "NONE" and res.host.faults == []
    m = sc.evaluate(res.trace)
    assert abs(m["final_error_turn"]) < 0.001
    assert m["following_error_max_turn"] < 0.002
