"""The exact model of a period where the rotor turns far in it: against the plant, and the
current law that solves it against eq. 12's on a held shaft (judged on the plant's currents)."""

from __future__ import annotations

import math
from dataclasses import replace

import pytest

from drive.control import (
    CurrentDisturbanceObserver,
    CurrentObserverTuning,
    DeadbeatCurrentController,
    DelayMode,
    MotorParams,
)
from drive.control.discretisation import EXACT_ROTATION, exact_period
from drive.files import load_motor_file
from sim_backend.plant import PlantState, PmsmPlant
from tests.test_modes_motors import MOTORS_DIR

SERVO = load_motor_file(MOTORS_DIR / "servo_48v_7pp.toml").motor
"""The 48 V servo: at 2000 r/min and 2 kHz it turns w_e T_s = 0.73 electrical rad a period."""
HELD = replace(SERVO, J=1e6)
"""The same motor on a shaft no torque moves in a period (a dynamometer's)."""
W_M = 2000.0 * math.pi / 30.0


def _rotate(x: float, y: float, angle: float) -> tuple[float, float]:
    c, s = math.cos(angle), math.sin(angle)
    return c * x - s * y, s * x + c * y


@pytest.mark.parametrize("salient", [False, True], ids=["surface", "interior"])
@pytest.mark.parametrize("rate", [10_000, 2_000])
def test_a_period_is_the_plants(salient: bool, rate: int) -> None:
    """The plant's currents after a period of held stationary voltage, its rotor-frame value
    at the middle of the period given, are the model's, to 1e-6 A (the interior plant is RK4)."""
    motor = replace(HELD, L_q=2.0 * HELD.L_d) if salient else HELD
    T_s = 1.0 / rate
    theta_m = 0.3
    w_e = motor.p * W_M
    i0 = (1.5, -4.0)
    u = (3.0, 11.0)
    plant = PmsmPlant(motor, substeps=256)
    theta_e = motor.p * theta_m
    plant.reset(PlantState(*_rotate(*i0, theta_e), W_M, theta_m))
    plant.step(_rotate(*u, theta_e + 0.5 * w_e * T_s), 0.0, T_s)
    model = exact_period(motor.R, motor.L_d, motor.L_q, motor.psi_f, w_e, T_s)
    i1 = model.predict(*i0, *u)
    assert plant.i_dq == pytest.approx(i1, abs=1e-6)
    # And solved back for the voltage.
    assert model.solve(*i1, *i0) == pytest.approx(u, rel=1e-9)


def test_the_interior_form_is_the_surface_closed_form_at_equal_inductances() -> None:
    closed = exact_period(0.42, 4.5e-4, 4.5e-4, 0.0095, 1466.0, 5e-4)
    general = exact_period(0.42, 4.5e-4, 4.5e-4 * (1.0 + 1e-12), 0.0095, 1466.0, 5e-4)
    assert general == pytest.approx(closed, abs=1e-9)


def _hold(ctrl: DeadbeatCurrentController, i_q_ref: float, periods: int) -> tuple[float, float]:
    """The plant's rotor-frame currents after ``periods`` under the law, the shaft held at
    2000 r/min: each voltage applied over the period after its sample, turned to the middle of
    it, as ``DriveController`` does."""
    T_s = ctrl.T_s
    w_e = SERVO.p * W_M
    plant = PmsmPlant(HELD)
    plant.reset(PlantState(w_m=W_M))
    ctrl.reset(0.0, 0.0, w_e)
    u_ab = (0.0, 0.0)
    for _ in range(periods):
        i_d, i_q = plant.i_dq
        theta_e = plant.theta_e
        cmd = ctrl.compute(i_d, i_q, w_e, 0.0, i_q_ref)
        ctrl.update(cmd, cmd.u_d, cmd.u_q)
        plant.step(u_ab, 0.0, T_s)
        u_ab = _rotate(cmd.u_d, cmd.u_q, theta_e + 1.5 * w_e * T_s)
    return plant.i_dq


@pytest.mark.parametrize("observer", [False, True], ids=["baseline", "improved"])
@pytest.mark.parametrize("rate", [4_000, 2_000])
def test_the_law_reaches_its_reference_on_a_shaft_turning_far_in_a_period(
    observer: bool, rate: int
) -> None:
    """At w_e T_s = 0.37 and 0.73 rad a period (f_s / f_e 17 and 8.6, below 20) the law on the
    exact model holds 5 A on i_q and 0 on i_d within 5 mA, the baseline's rule-based loop
    (alpha_c T_s = 0.3) as the observer's. Eq. 12's left the baseline at i_q 5.56 A, i_d 2.28 A
    at 2 kHz."""
    T_s = 1.0 / rate
    assert SERVO.p * W_M * T_s > EXACT_ROTATION
    obs = None
    if observer:
        w_c0 = 0.12 / T_s
        tuning = CurrentObserverTuning(w_c0_min=w_c0, w_c0_max=0.25 / T_s)
        obs = CurrentDisturbanceObserver(SERVO, tuning, T_s)
    ctrl = DeadbeatCurrentController(SERVO, DelayMode.TWO_STEP, T_s, obs, 0.3 / T_s)
    i_d, i_q = _hold(ctrl, 5.0, rate // 10)
    assert abs(i_q - 5.0) < 5e-3 and abs(i_d) < 5e-3, (i_d, i_q)


def test_below_the_threshold_the_law_is_eq_12() -> None:
    """Table 1's motor at 10 kHz and 1000 r/min (f_s / f_e 150): eq. 12's voltage, to the bit,
    which the exact model's differs from."""
    motor, T_s = MotorParams(), 1e-4
    w_e = motor.p * 1000.0 * math.pi / 30.0
    ctrl = DeadbeatCurrentController(motor, DelayMode.TWO_STEP, T_s, None, 3000.0)
    ctrl.u_d_prev, ctrl.u_q_prev = -2.0, 80.0
    cmd = ctrl.compute(0.1, 4.0, w_e, 0.0, 5.0)
    i0 = (
        ctrl._a_d * 0.1 + ctrl._b_d * (-2.0 + w_e * motor.L_q * 4.0),
        ctrl._a_q * 4.0 + ctrl._b_q * (80.0 - w_e * (motor.L_d * 0.1 + motor.psi_f)),
    )
    u_q = ctrl._k_q * (5.0 - i0[1]) + motor.R * i0[1] + w_e * (motor.L_d * i0[0] + motor.psi_f)
    assert cmd.u_q == u_q
    exact = ctrl._compute_exact(0.1, 4.0, w_e, w_e, 0.0, 5.0)
    assert exact.u_q != pytest.approx(cmd.u_q, abs=1e-6)
