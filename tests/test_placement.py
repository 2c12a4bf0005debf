"""The drive placement end to end in lockstep: the host's outer loop at its own rate, the ECU's
current loop, the configuration exchange before enable and its refusals.

Judged on the plant's true signals (``ProbedBench``), never on the host's estimates.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from can_protocol import Placement
from can_protocol.errors import InvalidInput
from drive.control import PRESETS, MotorParams, park
from drive.host import HostConfig
from sim_backend.ecu import EcuConfig
from sim_backend.experiments import PAPER_SCENARIOS, BenchConfig, make_nodes
from sim_backend.experiments.bus_run import BusRunResult, run_nodes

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
    k0 = nodes.host.started_period
    ks = [k for k in sorted(b.true_w_m) if k >= k0] if k0 >= 0 else []
    i_q = [park(*b.true_i_ab[k], MOTOR.p * b.true_theta_m[k])[1] for k in ks]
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
    # The host's loops designed for 1 ms (rate-limited ADRC), the board's at 10 kHz.
    host, _, _ = run("speed_step", 0.4, HostConfig())
    board, _, w = run("speed_step", 0.4, drive(1e-3))
    assert board.host.faults == [] and board.ecu_fault == "NONE"
    assert board.host.running_periods == 400
    # Measured: 399.4 r/min over the last 50 ms of the 400 r/min step (0.15 %), never above
    # 400.2 r/min; the host placement 400.0.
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
