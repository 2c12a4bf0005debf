"""Integral action in the baseline's current loop: no steady current error under a plant
resistance twice the model's (judged on the plant's true currents), and a reference step
followed as without it when the model is exact."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from typer.testing import CliRunner

from cli.main import app
from drive.control import (
    PRESETS,
    DeadbeatCurrentController,
    DelayMode,
    EncoderParams,
    InverterParams,
    MotorParams,
)
from drive.control.controller import DriveController
from drive.control.tuning import CurrentLoopTuning
from drive.files import Profile
from sim_backend.experiments import BenchConfig, MetricKind, PlantRatios, Scenario
from sim_backend.plant import PlantState, PmsmPlant
from tests.test_mtpv import true_run

MOTOR = MotorParams()
STEADY_S = 0.2
"""Where the steady window starts; the run ends 0.1 s later."""


def _held_load(plant: PlantRatios) -> Scenario:
    """Table 1's 5 N m held at 300 r/min (the paper's load step's level), the plant's R as
    given."""
    return Scenario(
        name="held_load",
        description="5 N m at 300 r/min",
        duration=STEADY_S + 0.1,
        speed_ref_rpm=Profile.constant(300.0),
        tau_load=Profile.constant(5.0),
        kind=MetricKind.RIPPLE,
        plant=plant,
        events=(STEADY_S,),
    )


def _current_error_rms(integral: bool, rate: int) -> float:
    """The rms of |i_dq - i_dq_ref| over the steady window, true currents, plant R 2x, A."""
    base = PRESETS["baseline"]
    config = replace(base, current=replace(base.current, integral=integral))
    run = true_run(config, MOTOR, _held_load(PlantRatios(R=2.0)), BenchConfig(T_s=1.0 / rate))
    w = run.t >= STEADY_S
    err = np.hypot(run.i_d - run.i_d_ref, run.i_q - run.i_q_ref)[w]
    return float(np.sqrt(np.mean(err**2)))


@pytest.mark.parametrize("rate", [10_000, 2_000])
def test_no_steady_current_error_under_twice_the_resistance(rate: int) -> None:
    """Below 0.1 A rms with integral action; without it the loop's stiffness leaves the
    extra R i (14 V at 4.8 A) as a current error well above."""
    assert _current_error_rms(True, rate) < 0.1
    assert _current_error_rms(False, rate) > 0.3


def _step(motor_plant: MotorParams, integral: bool) -> list[tuple[float, float]]:
    """The plant's currents, shaft held at rest, under the rule-based baseline loop at 10 kHz
    asked 0 -> 5 A on i_q: one sample a period over 30 periods."""
    T_s = 1e-4
    ctrl = DeadbeatCurrentController(MOTOR, DelayMode.TWO_STEP, T_s, None, 0.3 / T_s, integral)
    plant = PmsmPlant(replace(motor_plant, J=1e6))
    plant.reset(PlantState())
    ctrl.reset(0.0, 0.0)
    u_ab = (0.0, 0.0)
    out = []
    for _ in range(30):
        i_d, i_q = plant.i_dq
        out.append((i_d, i_q))
        cmd = ctrl.compute(i_d, i_q, 0.0, 0.0, 5.0)
        ctrl.update(cmd, cmd.u_d, cmd.u_q)
        plant.step(u_ab, 0.0, T_s)
        u_ab = (cmd.u_d, cmd.u_q)  # at rest the rotor frame is the stationary one
    return out


def test_a_reference_step_with_an_exact_model_is_followed_as_without_integral_action() -> None:
    """The integral sees only what the model misses: with the plant the model, the step's
    currents are those without it to 1e-9 A; with R 2x it takes the error back (within 0.5 %
    of 5 A by 30 periods, against 9 % without)."""
    assert np.allclose(_step(MOTOR, True), _step(MOTOR, False), atol=1e-9)
    r2 = MOTOR.scaled(R=2.0)
    assert abs(_step(r2, True)[-1][1] - 5.0) < 0.025
    assert abs(_step(r2, False)[-1][1] - 5.0) > 0.4


def test_the_improved_scheme_keeps_its_observer_for_integral_action() -> None:
    """``integral`` is the baseline's: with the observer the law has that instead."""
    base = PRESETS["improved"]
    config = replace(base, current=CurrentLoopTuning(integral=True))
    ctrl = DriveController(MOTOR, EncoderParams(), InverterParams(), config, 1e-4)
    assert ctrl.current.observer is not None and not ctrl.current.integral


def test_the_2dof_preset_is_the_baseline_with_integral_action() -> None:
    two, base = PRESETS["baseline_2dof"], PRESETS["baseline"]
    assert two.current.integral and not base.current.integral
    assert replace(two, current=base.current) == base


def test_the_drive_placement_refuses_integral_action_in_one_line() -> None:
    """The configuration table has no index for it: the board would run without it."""
    args = ["run", "--controller", "baseline_2dof", "--placement", "drive", "--speed", "300"]
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 2
    assert result.stderr.strip().splitlines() == [
        "error: the drive placement's board has no integral action in its current loop: choose"
        " baseline or improved, or the host placement"
    ]
