"""The plant against an independent reference: scipy's solve_ivp on the stationary-frame ODE."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from drive.control import TABLE_1, MotorParams, hexagon_limit, inverse_park, park
from sim_backend.plant import PlantState, PmsmPlant

T_S = 1e-4
I_RATED = 15.0 / TABLE_1.k_t  # 14.3 A: rated torque of Table 1 over k_t
SALIENT = MotorParams(L_d=6.0e-3, L_q=12.0e-3)


def reference_rhs(
    m: MotorParams, u_ab: tuple[float, float], tau_load: float
) -> Callable[[float, np.ndarray], list[float]]:
    """Eqs. 1-2 written in the stationary frame, independently of the plant's rotor-frame form.

    ``d i_ab / dt = e^{j theta_e} (d i_dq / dt + j w_e i_dq)``.
    """
    p = m.p

    def f(_t: float, y: np.ndarray) -> list[float]:
        i_alpha, i_beta, w, th = y
        c, s = math.cos(p * th), math.sin(p * th)
        i_d, i_q = c * i_alpha + s * i_beta, -s * i_alpha + c * i_beta
        u_d, u_q = c * u_ab[0] + s * u_ab[1], -s * u_ab[0] + c * u_ab[1]
        w_e = p * w
        did = (u_d - m.R * i_d + w_e * m.L_q * i_q) / m.L_d
        diq = (u_q - m.R * i_q - w_e * (m.L_d * i_d + m.psi_f)) / m.L_q
        t_e = 1.5 * p * (m.psi_f * i_q + (m.L_d - m.L_q) * i_d * i_q)
        return [
            c * did - s * diq - w_e * (s * i_d + c * i_q),
            s * did + c * diq + w_e * (c * i_d - s * i_q),
            (t_e - tau_load - m.B * w) / m.J,
            w,
        ]

    return f


def reference_step(
    m: MotorParams, y: np.ndarray, u_ab: tuple[float, float], tau_load: float, rtol: float
) -> np.ndarray:
    sol = solve_ivp(
        reference_rhs(m, u_ab, tau_load), (0.0, T_S), y, method="DOP853", rtol=rtol, atol=1e-12
    )
    assert sol.success
    return sol.y[:, -1]


class DqController:
    """Speed PI -> i_q ref (limited), dq current PI with decoupling; just a voltage source."""

    def __init__(self, m: MotorParams) -> None:
        self.m = m
        self.int_w = 0.0
        self.int_d = 0.0
        self.int_q = 0.0

    def voltage(self, plant: PmsmPlant, w_ref: float) -> tuple[float, float]:
        m = self.m
        w = plant.state.w_m
        e_w = w_ref - w
        iq_ref = max(-20.0, min(20.0, 0.5 * e_w + self.int_w))
        if abs(iq_ref) < 20.0:
            self.int_w += 10.0 * e_w * T_S
        i_d, i_q = plant.i_dq
        e_d, e_q = -i_d, iq_ref - i_q
        self.int_d += m.R * 1000.0 * e_d * T_S
        self.int_q += m.R * 1000.0 * e_q * T_S
        w_e = plant.w_e
        u_d = m.L_d * 1000.0 * e_d + self.int_d - w_e * m.L_q * i_q
        u_q = m.L_q * 1000.0 * e_q + self.int_q + w_e * (m.L_d * i_d + m.psi_f)
        u_ab = inverse_park(u_d, u_q, plant.theta_e + 0.5 * w_e * T_S)
        return hexagon_limit(u_ab[0], u_ab[1], 540.0)


@pytest.mark.parametrize(
    ("motor", "duration"), [(TABLE_1, 0.2), (SALIENT, 0.06)], ids=["surface", "salient"]
)
def test_speed_and_load_transient_matches_solve_ivp(motor: MotorParams, duration: float) -> None:
    # 0 -> 1000 r/min at the 20 A current limit, then a 10 N m load step: the plant and the
    # reference see the same zero-order-hold voltages and are never resynchronised.
    plant = PmsmPlant(motor)
    ctrl = DqController(motor)
    y = np.zeros(4)
    w_ref = 1000.0 / 60.0 * 2.0 * math.pi
    t_load = 0.5 * duration
    worst_i = worst_w = 0.0
    peak_w = 0.0
    for k in range(round(duration / T_S)):
        u = ctrl.voltage(plant, w_ref)
        tau = 10.0 if k * T_S >= t_load else 0.0
        plant.step(u, tau, T_S)
        y = reference_step(motor, y, u, tau, rtol=1e-10)
        s = plant.state
        worst_i = max(worst_i, math.hypot(s.i_alpha - y[0], s.i_beta - y[1]))
        worst_w = max(worst_w, abs(s.w_m - y[2]))
        peak_w = max(peak_w, s.w_m)
        d_th = (s.theta_m - y[3] + math.pi) % (2.0 * math.pi) - math.pi
        assert abs(d_th) < 1e-6
    assert peak_w > 0.9 * w_ref  # the transient did happen
    # Required: 0.1 % of rated current. Achieved: about 1.3e-6 of it (surface, closed form)
    # and 4e-10 (salient, RK4); the bound keeps a margin of ten over the worse.
    assert worst_i < 1e-5 * I_RATED
    assert worst_w < 3e-4  # rad/s; achieved 3e-5


@pytest.mark.parametrize("motor", [TABLE_1, SALIENT], ids=["surface", "salient"])
@pytest.mark.parametrize("w0", [0.0, 30.0, 150.0, 400.0])
@pytest.mark.parametrize(
    ("u_ab", "tau"), [((300.0, -100.0), -5.0), ((-250.0, 200.0), 15.0), ((0.0, 0.0), 0.0)]
)
def test_one_period_relative_accuracy(
    motor: MotorParams, w0: float, u_ab: tuple[float, float], tau: float
) -> None:
    # Large currents and voltages: up to 3.5 A of change in the period and 5000 rad/s^2.
    state = PlantState(10.0, -5.0, w0, 1.0)
    plant = PmsmPlant(motor, state)
    plant.step(u_ab, tau, T_S)
    y = reference_step(motor, np.array([10.0, -5.0, w0, 1.0]), u_ab, tau, rtol=1e-13)
    s = plant.state
    assert math.hypot(s.i_alpha - y[0], s.i_beta - y[1]) < 1e-6 * I_RATED
    # Speed relative to what rated torque changes it by in one period (0.5 rad/s).
    assert abs(s.w_m - y[2]) < 1e-6 * 15.0 / motor.J * T_S
    # Electrical angle: i_q moves by psi_f/L = 20 A/rad with it, so 1e-7 rad is 1e-7 rated.
    assert motor.p * abs(s.theta_m - y[3] % (2.0 * math.pi)) < 1e-7


def steady_state_dq(m: MotorParams, w_m: float, i_d: float, i_q: float) -> tuple[float, float]:
    """Eq. 1 with d/dt = 0: the dq voltage that holds (i_d, i_q) at speed w_m."""
    w_e = m.p * w_m
    return m.R * i_d - w_e * m.L_q * i_q, m.R * i_q + w_e * (m.L_d * i_d + m.psi_f)


@pytest.mark.parametrize(
    "motor",
    [TABLE_1.scaled(J=1e6), MotorParams(L_d=6.0e-3, L_q=12.0e-3, J=3e3)],
    ids=["surface", "salient"],
)
@pytest.mark.parametrize(("w_m", "i_d", "i_q"), [(104.7, 0.0, 10.0), (200.0, -8.0, 5.0)])
def test_steady_state_matches_dq_phasor_solution(
    motor: MotorParams, w_m: float, i_d: float, i_q: float
) -> None:
    # A stiff dynamometer holds the speed: the load torque balances T_e + B w and the inertia is
    # huge. The voltage is the dq steady-state phasor rotated to alpha-beta at mid-period and
    # divided by the hold's gain sinc(w_e T / 2) at w_e, so that its fundamental is the phasor.
    # The zero-order hold then adds a ripple of zero mean: in the rotor frame the held voltage
    # lags by w_e (t - T/2) within a period, L di/dt = -j w_e (t - T/2) u_dq, which at the
    # sampling instants is -j w_e u_dq T^2 / 12L (per axis with L_d, L_q): about 3e-5 A here.
    t_s = 1e-5
    u_d, u_q = steady_state_dq(motor, w_m, i_d, i_q)
    w_e = motor.p * w_m
    ripple_d = w_e * u_q * t_s**2 / (12.0 * motor.L_d)
    ripple_q = -w_e * u_d * t_s**2 / (12.0 * motor.L_q)
    t_e = 1.5 * motor.p * (motor.psi_f + (motor.L_d - motor.L_q) * i_d) * i_q
    tau = t_e - motor.B * w_m
    plant = PmsmPlant(motor, PlantState(0.0, 0.0, w_m, 0.0))
    w_e_t = w_e * t_s
    sinc = math.sin(0.5 * w_e_t) / (0.5 * w_e_t)
    worst = 0.0
    for k in range(6000):  # 60 ms = 20 electrical time constants L/R
        th = motor.p * plant.state.theta_m + 0.5 * w_e_t
        u = inverse_park(u_d / sinc, u_q / sinc, th)
        plant.step(u, tau, t_s)
        if k >= 5000:
            m_d, m_q = plant.i_dq
            worst = max(worst, math.hypot(m_d - i_d - ripple_d, m_q - i_q - ripple_q))
    assert math.hypot(ripple_d, ripple_q) > 1e-5  # the correction is not vacuous
    assert worst < 1e-6
    # The 3 ms current rise from zero costs the 3000 kg m^2 rotor about 1e-5 rad/s, no more.
    assert plant.state.w_m == pytest.approx(w_m, abs=1e-4)
    assert plant.torque == pytest.approx(t_e, rel=1e-5)


def test_set_motor_changes_the_true_plant_from_the_next_step() -> None:
    state = PlantState(3.0, -2.0, 50.0, 0.4)
    changed = TABLE_1.scaled(R=2.0, L=1.5)
    a = PmsmPlant(TABLE_1, state)
    a.step((50.0, 20.0), 1.0, T_S)
    a.set_motor(changed)
    b = PmsmPlant(changed, a.state)
    unchanged = PmsmPlant(TABLE_1, a.state)
    for plant in (a, b, unchanged):
        plant.step((50.0, 20.0), 1.0, T_S)
    assert a.motor is changed
    assert a.state == b.state
    assert abs(a.state.i_alpha - unchanged.state.i_alpha) > 1e-3


def test_derived_quantities_and_angle_wrap() -> None:
    plant = PmsmPlant(TABLE_1, PlantState(2.0, 1.0, -300.0, 7.0))
    assert plant.state.theta_m == pytest.approx(7.0 - 2.0 * math.pi)
    i_d, i_q = plant.i_dq
    assert (i_d, i_q) == pytest.approx(park(2.0, 1.0, TABLE_1.p * plant.state.theta_m))
    assert plant.torque == pytest.approx(TABLE_1.k_t * i_q)
    assert plant.w_e == pytest.approx(-1200.0)
    for _ in range(300):  # turning backwards through zero
        plant.step((0.0, 0.0), 0.0, T_S)
        assert 0.0 <= plant.state.theta_m < 2.0 * math.pi
        assert 0.0 <= plant.theta_e < 2.0 * math.pi


def test_load_torque_is_signed_and_subtracted() -> None:
    # At rest without current, only the load acts: J dw/dt = -tau_load (eq. 2).
    for tau in (2.0, -2.0):
        plant = PmsmPlant(TABLE_1)
        plant.step((0.0, 0.0), tau, T_S)
        assert plant.state.w_m == pytest.approx(-tau / TABLE_1.J * T_S, rel=1e-3)


def test_rejects_a_non_positive_period() -> None:
    plant = PmsmPlant(TABLE_1)
    with pytest.raises(ValueError, match="T_s"):
        plant.step((0.0, 0.0), 0.0, 0.0)
    with pytest.raises(ValueError, match="substeps"):
        PmsmPlant(TABLE_1, substeps=0)


SERVO_R = 0.42  # examples/motors/servo_48v_7pp.toml with another L (and J)


def _servo(L: float, J: float = 3.5e-5) -> MotorParams:
    return MotorParams(R=SERVO_R, L_d=L, L_q=L, psi_f=0.0095, p=7, J=J, B=1.5e-5)


def _compare_over_periods(
    m: MotorParams, y0: list[float], u_ab: tuple[float, float], t_s: float, periods: int
) -> tuple[float, float, float]:
    """Worst current and speed error of the plant against solve_ivp, and the peak current."""
    plant = PmsmPlant(m, PlantState(*y0))
    y = np.array(y0)
    rhs = reference_rhs(m, u_ab, 0.0)
    worst_i = worst_w = peak = 0.0
    for _ in range(periods):
        plant.step(u_ab, 0.0, t_s)
        sol = solve_ivp(rhs, (0.0, t_s), y, method="DOP853", rtol=1e-12, atol=1e-13)
        assert sol.success
        y = sol.y[:, -1]
        s = plant.state
        assert math.isfinite(s.i_alpha) and math.isfinite(s.w_m)
        worst_i = max(worst_i, math.hypot(s.i_alpha - y[0], s.i_beta - y[1]))
        worst_w = max(worst_w, abs(s.w_m - y[2]))
        peak = max(peak, math.hypot(y[0], y[1]))
    return worst_i, worst_w, peak


@pytest.mark.parametrize("rate", [300.0, 1000.0, 10000.0])
@pytest.mark.parametrize("tau_over_t", [0.2, 1.0, 5.0, 50.0])
@pytest.mark.parametrize("w_e_t", [0.0, 0.3, 1.0])
@pytest.mark.parametrize("periods", [1, 30])
def test_linear_dq_dynamics_are_exact_at_any_rate(
    rate: float, tau_over_t: float, w_e_t: float, periods: int
) -> None:
    # A rotor too heavy to change speed: eq. 1 alone, linear, which the closed form solves
    # exactly whatever L/R (0.2 to 50 periods) and w_e T_s (up to 1 rad).
    t_s = 1.0 / rate
    m = _servo(SERVO_R * tau_over_t * t_s, J=1e9)
    w_m = w_e_t / (m.p * t_s)
    worst_i, worst_w, peak = _compare_over_periods(
        m, [1.0, -0.5, w_m, 0.3], (2.0, -1.0), t_s, periods
    )
    assert worst_i < 1e-9 * max(peak, 1.0)
    assert worst_w < 1e-9


@pytest.mark.parametrize("rate", [300.0, 1000.0, 10000.0])
@pytest.mark.parametrize("tau_over_t", [0.2, 1.0, 50.0])
@pytest.mark.parametrize("w_e_t", [0.1, 1.0])
def test_servo_with_its_own_inertia_matches_solve_ivp_at_any_rate(
    rate: float, tau_over_t: float, w_e_t: float
) -> None:
    # The low-inertia servo shorted (0 V) while spinning: the back-EMF brakes the rotor within
    # a period at 300 Hz, so the speed is far from constant over one step. 20 periods, never
    # resynchronised; the errors achieved are up to 1.6e-3 of the peak current.
    t_s = 1.0 / rate
    m = _servo(SERVO_R * tau_over_t * t_s)
    w_m = w_e_t / (m.p * t_s)
    worst_i, worst_w, peak = _compare_over_periods(m, [0.0, 0.0, w_m, 0.3], (0.0, 0.0), t_s, 20)
    assert worst_i < 3e-3 * peak
    assert worst_w < 3e-3 * w_m


def test_shorted_servo_at_300_hz_does_not_overcurrent() -> None:
    # Issue's case: L/R a fifth of the 300 Hz period, 300 r/min, enabled at 0 V. The old step
    # gave 49 A then thousands; the exact solution peaks at 1.6 A and decays.
    t_s = 1.0 / 300.0
    m = _servo(SERVO_R * 0.2 * t_s)
    w_m = 300.0 / 60.0 * 2.0 * math.pi
    worst_i, _, peak = _compare_over_periods(m, [0.0, 0.0, w_m, 0.0], (0.0, 0.0), t_s, 10)
    assert peak < 2.0
    assert worst_i < 1e-2 * peak
