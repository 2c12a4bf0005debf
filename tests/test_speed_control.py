"""The speed loop: ADRC observers against their transfer functions, the PI's anti-windup,
and the encoder speed estimator."""

from __future__ import annotations

import cmath
import math

import numpy as np
import pytest
from scipy.linalg import expm

from drive.control import (
    AdrcSpeedController,
    AdrcSpeedTuning,
    CurrentLimits,
    MotorParams,
    OuterCommand,
    PiSpeedController,
    PiSpeedTuning,
    Setpoint,
    SpeedEstimator,
    SpeedEstimatorTuning,
    SpeedObserverKind,
    continuous_observer,
    rpm_to_rad_s,
)

T_S = 1e-4
W0 = 300.0
MOTOR = MotorParams()


def g_eq9(s: complex) -> complex:
    """Observer 1, z_s2 / w_m (eq. 9)."""
    return (2 * W0 * s**2 + W0**2 * s) / (s**2 + 4 * W0 * s + W0**2)


def g_eq10(s: complex) -> complex:
    """Conventional LESO, z_2 / w_m (eq. 10)."""
    return W0**2 * s / (s**2 + 2 * W0 * s + W0**2)


def g_coupled(s: complex, c: float) -> complex:
    """h / w_m of the coupled observer 2 (eq. 7), derived by hand with u = 0.

    s z_1 = 2 w0 e_1 + h, h = c Z + (1 - c) w0^2 e_1 / s, Z = G9 w, e_1 = w - z_1.
    """
    z = g_eq9(s)
    e1 = (s - c * z) / (s + 2 * W0 + (1 - c) * W0**2 / s)
    return c * z + (1 - c) * W0**2 * e1 / s


def measured_response(tuning: AdrcSpeedTuning, w: float) -> complex:
    """Complex gain from a sinusoidal measured speed to h, driving the real object (u = 0)."""
    ctrl = AdrcSpeedController(MOTOR, tuning, CurrentLimits(), T_S)
    ctrl.reset(0.0)
    n = round(40 * 2 * math.pi / w / T_S)
    k = np.arange(n)
    h = np.empty(n)
    wm = np.cos(w * k * T_S)
    cmd = OuterCommand(0.0, 0.0, 0.0)
    for j in range(n):
        h[j] = ctrl.h(wm[j])
        ctrl.update(Setpoint.speed(0.0), 0.0, wm[j], cmd, 0.0, 0.0)
    tail = k >= n // 2
    return complex(2.0 * np.mean(h[tail] * np.exp(-1j * w * k[tail] * T_S)))


@pytest.mark.parametrize(
    ("tuning", "reference"),
    [
        (AdrcSpeedTuning(weight=1.0), g_eq9),
        (AdrcSpeedTuning(observer=SpeedObserverKind.LESO), g_eq10),
        (AdrcSpeedTuning(weight=0.5), lambda s: g_coupled(s, 0.5)),
        (AdrcSpeedTuning(weight=0.25), lambda s: g_coupled(s, 0.25)),
    ],
    ids=["observer1-eq9", "leso-eq10", "coupled-0.5", "coupled-0.25"],
)
@pytest.mark.parametrize("w", [30.0, 300.0, 1000.0])
def test_observer_frequency_response(tuning: AdrcSpeedTuning, reference, w: float) -> None:
    got = measured_response(tuning, w)
    want = reference(1j * w)
    # The zero-order hold on the sampled speed delays it by half a period: w T_s / 2 rad.
    assert abs(got - want) <= (0.01 + w * T_S) * abs(want)


def test_coupled_observer_tracks_the_disturbance_with_unit_dc_gain() -> None:
    # With w' = f (u = 0), h / f = H(s) / s; its DC gain is 1 (docs/control.md).
    for c in (0.0, 0.5, 1.0):
        s = 1j * 1e-3
        assert abs(g_coupled(s, c) / s - 1.0) < 1e-4


def test_discrete_poles_are_the_continuous_ones_mapped_by_exp() -> None:
    tuning = AdrcSpeedTuning()
    a, _, _, _ = continuous_observer(MOTOR.b0, tuning)
    continuous = np.sort(np.linalg.eigvals(a).real)
    # Observer 1: -w0 (2 +- sqrt 3); observer 2 with weight 0.5: -w0 (1 +- sqrt 0.5).
    expected = np.sort(
        [
            -W0 * (2 + math.sqrt(3)),
            -W0 * (2 - math.sqrt(3)),
            -W0 * (1 + math.sqrt(0.5)),
            -W0 * (1 - math.sqrt(0.5)),
        ]
    )
    np.testing.assert_allclose(continuous, expected, rtol=1e-9)
    ctrl = AdrcSpeedController(MOTOR, tuning, CurrentLimits(), T_S)
    ad = np.array(ctrl._ad)
    np.testing.assert_allclose(
        np.sort(np.linalg.eigvals(ad).real), np.exp(expected * T_S), rtol=1e-9
    )
    np.testing.assert_allclose(ad, expm(a * T_S), rtol=1e-12, atol=1e-12)


def _mechanical_loop(ctrl, w_ref: float, tau_load: float, n: int) -> tuple[float, float]:
    """Closed speed loop on J w' = k_t i_q - tau - B w with an ideal current loop."""
    w = w_ref
    ctrl.reset(w)
    cmd = None
    for _ in range(n):
        cmd = ctrl.compute(Setpoint.speed(w_ref), 0.0, w)
        ctrl.update(Setpoint.speed(w_ref), 0.0, w, cmd, cmd.i_q_ref, cmd.i_q_ref)
        w += T_S * (MOTOR.k_t * cmd.i_q_ref - tau_load - MOTOR.B * w) / MOTOR.J
    assert cmd is not None
    return w, cmd.f_hat


@pytest.mark.parametrize("kind", list(SpeedObserverKind))
def test_adrc_rejects_a_constant_load_without_steady_error(kind: SpeedObserverKind) -> None:
    ctrl = AdrcSpeedController(MOTOR, AdrcSpeedTuning(observer=kind), CurrentLimits(), T_S)
    w_ref = rpm_to_rad_s(300.0)
    w, f_hat = _mechanical_loop(ctrl, w_ref, 5.0, 5000)
    assert w == pytest.approx(w_ref, abs=1e-3)
    f_true = -(5.0 + MOTOR.B * w_ref) / MOTOR.J
    assert f_hat == pytest.approx(f_true, rel=1e-3)


def test_pi_rejects_a_constant_load_and_does_not_wind_up() -> None:
    limits = CurrentLimits(i_q_max=10.0)
    pi = PiSpeedController(MOTOR, PiSpeedTuning(), limits, T_S)
    w_ref = rpm_to_rad_s(300.0)
    w, _ = _mechanical_loop(pi, w_ref, 5.0, 20000)
    assert w == pytest.approx(w_ref, abs=1e-3)
    # 0.5 s pinned at the limit by an impossible reference...
    pi.reset(0.0)
    for _ in range(5000):
        cmd = pi.compute(Setpoint.speed(1000.0), 0.0, 0.0)
        pi.update(Setpoint.speed(1000.0), 0.0, 0.0, cmd, cmd.i_q_ref, 0.0)
    assert cmd.i_q_ref == limits.i_q_max
    # ...and the output leaves the limit the moment the error changes sign.
    cmd = pi.compute(Setpoint.speed(0.0), 0.0, 1.0)
    assert cmd.i_q_ref < 0.0


def test_speed_estimator_tracks_constant_speed_and_has_a_double_pole() -> None:
    tuning = SpeedEstimatorTuning()
    est = SpeedEstimator(tuning, T_S)
    est.reset(0.0)
    w = 50.0
    counts = 16384
    for k in range(4000):
        theta = w * k * T_S
        quantised = (
            math.floor(theta % (2 * math.pi) / (2 * math.pi) * counts) * 2 * math.pi / counts
        )
        out = est.update(quantised)
    assert out == pytest.approx(w, abs=0.5)
    # Linear loop matrix of [theta_hat, w_hat] on a zero input: (z - (1 - w_b T_s))^2.
    a = np.array([[1 - 2 * tuning.bandwidth * T_S, T_S], [-(tuning.bandwidth**2) * T_S, 1.0]])
    np.testing.assert_allclose(np.poly(a), np.poly([1 - tuning.bandwidth * T_S] * 2), atol=1e-12)
    est2 = SpeedEstimator(tuning, T_S)
    est2.reset(0.0)
    cols = []
    for x0 in ((1e-3, 0.0), (0.0, 1e-3)):
        est2.theta_hat, est2.w_m = x0[0] % (2 * math.pi), x0[1]
        est2.update(0.0)
        th = est2.theta_hat if est2.theta_hat < math.pi else est2.theta_hat - 2 * math.pi
        cols.append([th / 1e-3, est2.w_m / 1e-3])
    np.testing.assert_allclose(np.array(cols).T, a, atol=1e-9)


def test_speed_estimator_wraps_across_the_encoder_zero() -> None:
    est = SpeedEstimator(SpeedEstimatorTuning(), T_S)
    est.reset(2 * math.pi - 0.01, 100.0)
    out = est.update(0.0)  # 0.01 rad later, across the wrap
    assert abs(out - 100.0) < 50.0
    assert cmath.isfinite(out)


def eso_response_to_a_current_loop(
    tuning: AdrcSpeedTuning, w: float, alpha: float, fed_measured: bool
) -> tuple[complex, complex]:
    """h per unit of a sinusoidal i_q reference through a current loop G = alpha / (s + alpha)
    on w' = b0 i_q (no disturbance): the ESO fed the current that flows or the reference.

    Returns the measured complex gain and G(j w)."""
    ctrl = AdrcSpeedController(MOTOR, tuning, CurrentLimits(), T_S)
    ctrl.reset(0.0)
    g = alpha / (1j * w + alpha)
    n = round(40 * 2 * math.pi / w / T_S)
    k = np.arange(n)
    rot = np.exp(1j * w * k * T_S)
    i_ref = rot.real
    i_q = (g * rot).real
    speed = (MOTOR.b0 * g / (1j * w) * rot).real
    h = np.empty(n)
    cmd = OuterCommand(0.0, 0.0, 0.0)
    for j in range(n):
        h[j] = ctrl.h(speed[j])
        i_q_fed = i_q[j] if fed_measured else i_ref[j]
        ctrl.update(Setpoint.speed(0.0), 0.0, speed[j], cmd, i_ref[j], i_q_fed)
    tail = k >= n // 2
    return complex(2.0 * np.mean(h[tail] * np.conj(rot[tail]))), g


@pytest.mark.parametrize("w", [100.0, 600.0])
def test_eso_fed_the_reference_takes_the_current_loops_lag_for_a_load(w: float) -> None:
    # LESO: h / u = -b0 w0^2 / (s + w0)^2 (derived by hand from eq. 10's observer with w = 0).
    # With no disturbance, fed the current that flows, h is zero at every frequency; fed the
    # reference, h = H_u(s) (1 - G(s)): the lag of a slow current loop (alpha = 600 rad/s, a
    # plant L four times the model's) appears as a disturbance, and the loop answers it.
    tuning = AdrcSpeedTuning(observer=SpeedObserverKind.LESO)
    h_u = -MOTOR.b0 * W0**2 / (1j * w + W0) ** 2
    got_ref, g = eso_response_to_a_current_loop(tuning, w, 600.0, fed_measured=False)
    want = h_u * (1.0 - g)
    # h is the small difference of the speed path and the current path: the current's
    # zero-order hold (half a period) errs by w T_s / 2 of the current path, |H_u|.
    assert abs(got_ref - want) <= (0.01 + w * T_S) * abs(h_u)
    assert abs(want) > 0.1 * abs(h_u)
    got_meas, _ = eso_response_to_a_current_loop(tuning, w, 600.0, fed_measured=True)
    assert abs(got_meas) <= (0.01 + w * T_S) * abs(h_u * g)
    # The paper's dual ESO has the same property: fed what flows, nothing is a disturbance.
    dual, _ = eso_response_to_a_current_loop(AdrcSpeedTuning(), w, 600.0, fed_measured=True)
    assert abs(dual) <= (0.01 + w * T_S) * abs(h_u * g)
