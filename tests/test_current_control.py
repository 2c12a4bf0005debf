"""Deadbeat current control and the current disturbance observer against theory.

The closed loop of one axis at standstill (w_e = 0) is linear. Its matrix is identified by
driving the real controller objects with unit states and an exact (zero-order-hold) RL plant,
and its eigenvalues are compared with docs/control.md's analysis: literal eq. 3 with the delay,
z^2 - z + r = 0; two-step prediction, z^2 = 1 - r; with r = L_model / L_true.
"""

from __future__ import annotations

import cmath
import math

import numpy as np
import pytest

from drive.control import (
    BandwidthMode,
    CurrentDisturbanceObserver,
    CurrentObserverTuning,
    DeadbeatCurrentController,
    DelayMode,
    MotorParams,
    ObserverState,
)

T_S = 1e-4
# R near zero makes the loop exactly the textbook one; the real R is checked separately.
IDEAL = MotorParams(R=1e-9)


def plant_step(true: MotorParams, i: float, u: float) -> float:
    """Exact ZOH step of di/dt = (u - R i) / L over one period."""
    x = -true.R * T_S / true.L
    # expm1 keeps (1 - a) / R exact when R is tiny.
    return math.exp(x) * i - math.expm1(x) / true.R * u


def closed_loop_matrix(
    model: MotorParams, true: MotorParams, mode: DelayMode, observer: bool
) -> np.ndarray:
    """The d-axis closed-loop matrix with i_ref = 0, identified column by column.

    State: [i(k), u applied over [k, k+1)] and, with the observer, [z_1(k), z_2(k)].
    """
    n = 4 if observer else 2
    cols = []
    for j in range(n):
        x = [0.0] * n
        x[j] = 1.0
        obs = (
            CurrentDisturbanceObserver(model, CurrentObserverTuning(mode=BandwidthMode.FIXED), T_S)
            if observer
            else None
        )
        cc = DeadbeatCurrentController(model, mode, T_S, obs)
        cc.u_d_prev = x[1]
        if obs is not None:
            obs.state = ObserverState(x[2], 0.0, x[3], 0.0, 1500.0)
        cmd = cc.compute(x[0], 0.0, 0.0, 0.0, 0.0)
        cc.update(cmd, cmd.u_d, cmd.u_q)
        if mode is DelayMode.NONE:
            i_next = plant_step(true, x[0], cmd.u_d)
        else:
            i_next = plant_step(true, x[0], x[1])
        nxt = [i_next, cmd.u_d]
        if obs is not None:
            nxt += [obs.state.z1_d, obs.state.z2_d]
        cols.append(nxt)
    return np.array(cols).T


def spectral_radius(m: np.ndarray) -> float:
    return float(max(abs(np.linalg.eigvals(m))))


def test_literal_eq3_oscillates_at_fs_over_6_with_exact_parameters() -> None:
    m = closed_loop_matrix(IDEAL, IDEAL, DelayMode.LITERAL, observer=False)
    eig = np.linalg.eigvals(m)
    z = eig[np.argmax(abs(eig))]
    assert abs(z) == pytest.approx(1.0, abs=1e-6)
    assert abs(cmath.phase(z)) == pytest.approx(math.pi / 3, abs=1e-6)  # f_s / 6


def test_eq3_without_delay_is_deadbeat() -> None:
    m = closed_loop_matrix(IDEAL, IDEAL, DelayMode.NONE, observer=False)
    assert spectral_radius(m) < 1e-6


@pytest.mark.parametrize("r", [0.5, 1.0, 1.5, 2.0, 4.0])
def test_two_step_prediction_poles_are_z2_equal_1_minus_r(r: float) -> None:
    true = IDEAL.scaled(L=1.0 / r)  # r = L_model / L_true
    m = closed_loop_matrix(IDEAL, true, DelayMode.TWO_STEP, observer=False)
    # Compare characteristic polynomials: at r = 1 the double root at 0 is defective and its
    # computed eigenvalues scatter by sqrt(rounding error).
    np.testing.assert_allclose(np.poly(m), [1.0, 0.0, -(1.0 - r)], atol=1e-9)


def test_two_step_radius_at_half_and_double_inductance() -> None:
    r_half = spectral_radius(
        closed_loop_matrix(IDEAL, IDEAL.scaled(L=2.0), DelayMode.TWO_STEP, False)
    )
    r_two = spectral_radius(
        closed_loop_matrix(IDEAL, IDEAL.scaled(L=0.5), DelayMode.TWO_STEP, False)
    )
    assert r_half == pytest.approx(math.sqrt(0.5), abs=1e-6)  # r = 0.5: |z| = 0.71
    assert r_two == pytest.approx(1.0, abs=1e-6)  # r = 2: sustained oscillation at f_s / 4


def test_two_step_reaches_reference_in_two_periods_with_real_resistance() -> None:
    motor = MotorParams()
    cc = DeadbeatCurrentController(motor, DelayMode.TWO_STEP, T_S)
    i = 0.0
    u_applied = 0.0
    history = []
    for _ in range(6):
        cmd = cc.compute(i, 0.0, 0.0, 5.0, 0.0)
        cc.update(cmd, cmd.u_d, cmd.u_q)
        i = plant_step(motor, i, u_applied)
        u_applied = cmd.u_d
        history.append(i)
    # i(1) is still the voltage in flight (zero). The model is eq. 12 (forward Euler) and the
    # plant exact, so i(2) falls short by the ratio of the two input gains (R T_s / L = 3.4 %
    # makes it 1.7 %); feedback removes the rest within two more periods.
    x = -motor.R * T_S / motor.L
    euler_shortfall = -math.expm1(x) / motor.R / (T_S / motor.L)
    assert history[0] == 0.0
    assert history[1] == pytest.approx(5.0 * euler_shortfall, rel=1e-9)
    assert max(abs(h - 5.0) for h in history[3:]) < 0.005


@pytest.mark.parametrize("r", [0.5, 1.0, 2.0])
def test_observer_compensated_deadbeat_is_stable_over_mismatch(r: float) -> None:
    true = MotorParams().scaled(L=1.0 / r)
    m = closed_loop_matrix(MotorParams(), true, DelayMode.TWO_STEP, observer=True)
    assert spectral_radius(m) < 0.97


def test_the_papers_current_loops_at_a_quarter_of_the_model_inductance() -> None:
    # Plant L = 0.25x (r = 4): the deadbeat's poles z^2 = 1 - 4 lie at radius sqrt 3 (1.63
    # with Table 1's R), so baseline_paper cannot hold it by construction; the observer
    # (improved_paper) pulls them inside the unit circle (docs/tuning.md).
    bare = closed_loop_matrix(IDEAL, IDEAL.scaled(L=0.25), DelayMode.TWO_STEP, observer=False)
    assert spectral_radius(bare) == pytest.approx(math.sqrt(3.0), rel=1e-6)
    true = MotorParams().scaled(L=0.25)
    assert spectral_radius(closed_loop_matrix(MotorParams(), true, DelayMode.TWO_STEP, False)) > 1.6
    dob = closed_loop_matrix(MotorParams(), true, DelayMode.TWO_STEP, observer=True)
    assert spectral_radius(dob) < 0.95


def test_observer_error_dynamics_double_pole_at_1_minus_wc0_ts() -> None:
    """beta_1 = 2 w_c0 - R / L (docs/control.md, eq. 23): a double pole at 1 - w_c0 T_s."""
    motor = MotorParams()
    w_c0 = 1500.0
    cols = []
    for e1, e2 in ((1.0, 0.0), (0.0, 1.0)):
        obs = CurrentDisturbanceObserver(
            motor, CurrentObserverTuning(mode=BandwidthMode.FIXED), T_S
        )
        # True current 0 following the Euler model exactly; the estimate is off by (e1, e2).
        obs.state = ObserverState(e1, 0.0, e2, 0.0, w_c0)
        nxt, _ = obs.step(0.0, 0.0, 0.0, 0.0, 0.0)
        cols.append([nxt.z1_d, nxt.z2_d])
    eig = np.linalg.eigvals(np.array(cols).T)
    np.testing.assert_allclose(eig, [1.0 - w_c0 * T_S] * 2, atol=2e-3)


def test_observer_transfer_function_eq23() -> None:
    """Estimation error under a sinusoidal disturbance against E/G = -s / (s + w_c0)^2.

    The plant follows the controller's own Euler model plus a disturbance g (eq. 19); the
    measured error's complex gain must equal the discrete loop's exactly and the continuous
    eq. 23 within the Euler discretisation's bandwidth shift (the double pole 1 - w_c0 T_s sits
    where exp(-w T_s) would put w = 1625 rad/s instead of 1500: about 20 % in gain).
    """
    motor = MotorParams()
    w_c0 = 1500.0
    a_cl = np.array([[1.0 - 2.0 * w_c0 * T_S, T_S], [-(w_c0**2) * T_S, 1.0]])
    for w in (100.0, 500.0, 2000.0):
        obs = CurrentDisturbanceObserver(
            motor, CurrentObserverTuning(mode=BandwidthMode.FIXED), T_S
        )
        obs.reset(0.0, 0.0)
        i = 0.0
        a = 1.0 - motor.R * T_S / motor.L
        n = 20000
        e1 = np.empty(n)
        k = np.arange(n)
        for j in range(n):
            g = math.sin(w * j * T_S)
            e1[j] = obs.state.z1_d - i
            nxt, wf = obs.step(i, 0.0, 0.0, 0.0, 0.0)
            obs.commit(nxt, wf)
            i = a * i + T_S * g
        tail = k > n // 2
        basis = np.exp(1j * w * k[tail] * T_S)
        gain = 2.0 * np.mean(e1[tail] * np.conj(basis))  # complex gain of e1 to sin -> e^{jwt}
        z = cmath.exp(1j * w * T_S)
        # e1(k+1) = a11 e1 + T_s e2, e2(k+1) = e2 - w_c0^2 T_s e1 - (g(k+1) - g(k)).
        disc = np.linalg.solve(z * np.eye(2) - a_cl, np.array([0.0, -(z - 1.0)]))[0]
        # sin(wt) is the real part of -j e^{jwt}: the response phasor carries the same -j.
        expected_disc = disc * (-1j)
        assert abs(gain - expected_disc) < 1e-2 * abs(expected_disc)  # spectral leakage
        s_ = 1j * w
        cont = -s_ / (s_**2 + 2 * w_c0 * s_ + w_c0**2) * (-1j)
        assert abs(gain - cont) < 0.25 * abs(cont)


def test_adaptive_bandwidth_follows_eq29_within_floor_and_ceiling() -> None:
    motor = MotorParams()
    tuning = CurrentObserverTuning()
    obs = CurrentDisturbanceObserver(motor, tuning, T_S)
    w_e_1000 = 4 * 1000 * 2 * math.pi / 60
    # e_max = 1.6 A gives about 1500 rad/s at 1000 r/min (docs/control.md).
    assert obs.bandwidth(w_e_1000) == pytest.approx(1500.0, rel=0.01)
    assert obs.bandwidth(0.0) == tuning.w_c0_min
    assert obs.bandwidth(-1e5) == tuning.w_c0_max
    fixed = CurrentDisturbanceObserver(motor, CurrentObserverTuning(mode=BandwidthMode.FIXED), T_S)
    assert fixed.bandwidth(w_e_1000 * 3) == 1500.0


def test_observer_requires_two_step() -> None:
    obs = CurrentDisturbanceObserver(MotorParams(), CurrentObserverTuning(), T_S)
    with pytest.raises(ValueError, match="two-step"):
        DeadbeatCurrentController(MotorParams(), DelayMode.LITERAL, T_S, obs)
