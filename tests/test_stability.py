"""The run's stability verdict against the plant's true speed: a load step the host was not
told about is a disturbance, not instability; a speed the loop cannot hold is instability."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from cli.common import tuned_controller_or_fail
from drive.files import Profile, load_motor_file
from sim_backend.dyno import DynoNode
from sim_backend.experiments import BenchConfig, MetricKind, Scenario, make_nodes, run_nodes
from tests.udp import ROOT

SERVO = load_motor_file(ROOT / "examples" / "motors" / "servo_48v_7pp.toml")
RATE = 4000.0
HOLD = Scenario(
    name="hold",
    description="hold 300 r/min",
    duration=1.0,
    speed_ref_rpm=Profile.constant(300.0),
    tau_load=Profile.constant(0.0),
    kind=MetricKind.RIPPLE,
    events=(0.1,),
)


def hold_with_hidden_load(
    steps: list[tuple[float, float]], fault: str = "NONE"
) -> tuple[dict, np.ndarray]:
    """``drive run --speed 300`` of the servo while the dynamometer follows ``steps``, which the
    host's scenario does not announce: the metrics and the plant's true speed in the window.
    The run ends in ``fault`` on both sides (NONE: none)."""
    T_s = 1.0 / RATE
    cfg = tuned_controller_or_fail("improved", SERVO, T_s)
    bench = BenchConfig(T_s=T_s, inverter=SERVO.inverter, encoder=SERVO.encoder, seed=1)
    nodes = make_nodes(HOLD, cfg, SERVO.motor, bench)
    nodes = replace(nodes, dyno=DynoNode(Profile.steps(steps).value, T_s, 1))
    result = run_nodes(nodes)
    assert result.host.faults == ([] if fault == "NONE" else [fault])
    assert result.ecu_fault == fault
    trace = result.trace
    assert trace.true_speed_rpm is not None
    return HOLD.evaluate(trace), trace.true_speed_rpm[trace.t >= HOLD.events[0]]


@pytest.mark.parametrize(
    "steps",
    [
        [(0.0, 0.0), (0.6, 0.25), (0.8, 0.0)],  # on and off in the window's second half
        [(0.0, 0.0), (0.5, 0.25), (0.9, 0.0)],  # removed in the window's last part
        [(0.0, 0.0), (0.15, 0.25)],  # applied and kept
    ],
    ids=["step_on_off", "late_off", "step_kept"],
)
def test_an_unannounced_load_step_is_not_instability(steps: list[tuple[float, float]]) -> None:
    m, true_rpm = hold_with_hidden_load(steps)
    # The plant says the loop held: a dip of hundreds of r/min, recovered, the mean on target.
    assert 300.0 - true_rpm.min() > 100.0
    assert abs(true_rpm.mean() - 300.0) < 0.01 * 300.0
    assert abs(true_rpm[-200:].mean() - 300.0) < 2.0
    assert m["stable"] is True


def test_a_constant_load_run_is_stable() -> None:
    m, true_rpm = hold_with_hidden_load([(0.0, 0.1)])
    assert np.std(true_rpm) < 5.0
    assert m["stable"] is True


def test_a_load_beyond_the_current_limit_is_unstable() -> None:
    # 1.8 N m against k_t i_max = 1.5 N m: the current saturates and the speed runs away,
    # backwards past the ECU's overspeed trip (0.04 s after the step; with eq. 12's model at
    # f_s / f_e below 20 the current loop had let i_q reach 33 A, twice the limit, whose torque
    # held the runaway near -3000 r/min).
    m, true_rpm = hold_with_hidden_load([(0.0, 0.0), (0.15, 1.8)], "OVERSPEED")
    assert true_rpm[-1] < 0.0
    assert m["stable"] is False
