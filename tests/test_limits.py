"""Real-drive limits: DC link from Status, current circle, voltage priority, field weakening,
dead-time compensation (in-process closed loop, seeded)."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from benchmarks.drive_limits import base_speed_rpm
from drive.control import (
    PRESETS,
    CurrentLimits,
    DriveController,
    EncoderParams,
    InverterParams,
    Measurement,
    MotorParams,
    Setpoint,
)
from drive.files import Profile
from sim_backend.experiments import PAPER_SCENARIOS, BenchConfig, run_in_process

MOTOR = MotorParams()
RULE_BASED = ["baseline", "improved"]


@pytest.mark.parametrize("controller", RULE_BASED)
def test_field_weakening_reaches_1p3x_base_speed_at_5_nm(controller: str) -> None:
    base = base_speed_rpm(MOTOR, 540.0, 5.0)
    target = 1.3 * base
    sc = replace(
        PAPER_SCENARIOS["nominal_1000"],
        speed_ref_rpm=Profile.ramp(0.05, 0.35, 0.8 * base, target),
        duration=0.6,
    )
    tr = run_in_process(sc, PRESETS[controller], MOTOR, BenchConfig())
    tail = tr.t >= 0.45
    assert np.mean(tr.true_speed_rpm[tail]) == pytest.approx(target, abs=2.0)
    assert np.mean(tr["i_d"][tail]) < -3.0  # weakened: the magnet's flux alone is too much
    assert np.max(np.hypot(tr["i_d"], tr["i_q"])) < CurrentLimits().i_q_max


@pytest.mark.parametrize("controller", RULE_BASED)
def test_the_current_vector_stays_in_its_circle(controller: str) -> None:
    # 200 -> 1500 r/min asks for more than 8 A; the circle of 8 A holds, with sensor noise.
    cfg = replace(PRESETS[controller], limits=CurrentLimits(i_q_max=8.0))
    sc = replace(
        PAPER_SCENARIOS["speed_step"],
        speed_ref_rpm=Profile.steps([(0.0, 200.0), (0.05, 1500.0)]),
        duration=0.15,
    )
    tr = run_in_process(sc, cfg, MOTOR, BenchConfig())
    assert 0.99 * 8.0 <= np.max(np.abs(tr["i_q_ref"])) <= 8.0
    assert np.max(np.hypot(tr["i_d"], tr["i_q"])) < 8.0 + 0.3


@pytest.mark.parametrize("controller", [*RULE_BASED, "improved_paper"])
@pytest.mark.parametrize("scenario", ["load_step_200", "nominal_1000"])
def test_dead_time_compensation_keeps_the_id_ripple_within_1p5x(
    controller: str, scenario: str
) -> None:
    sc = PAPER_SCENARIOS[scenario]
    pp = [
        sc.evaluate(run_in_process(sc, PRESETS[controller], MOTOR, BenchConfig(inverter=inv)))[
            "id_pp_a"
        ]
        for inv in (InverterParams(t_dead=0.0), BenchConfig().inverter)
    ]
    assert BenchConfig().inverter.t_dead == 1.5e-6
    assert pp[1] <= 1.5 * pp[0]


def test_the_measured_dc_link_bounds_every_voltage() -> None:
    ctrl = DriveController(MOTOR, EncoderParams(), InverterParams(), PRESETS["improved"], 1e-4)
    ctrl.reset(Measurement(0.0, 0.0, 0))
    ctrl.set_u_dc(48.0)
    ctrl.set_u_dc(0.0)  # an implausible reading is ignored
    assert ctrl.u_dc == 48.0
    for k in range(50):
        out = ctrl.step(Measurement(0.0, 0.0, 10 * k), Setpoint.speed(300.0))
        assert math.hypot(out.u_d, out.u_q) <= 48.0 / math.sqrt(3) + 1e-9
        assert math.hypot(out.u_alpha, out.u_beta) <= 2.0 / 3.0 * 48.0 + 1e-9
    assert ctrl.saturated
