"""The per-period code inlines transforms for speed: each copy equals the function it copies,
bit for bit, on any input (an edit of one side only fails here)."""

from __future__ import annotations

import math

from hypothesis import given, settings
from hypothesis import strategies as st

from drive.control import (
    PRESETS,
    T_DEAD_DEFAULT,
    AdrcSpeedController,
    AdrcSpeedTuning,
    CurrentLimits,
    DriveController,
    EncoderParams,
    InverterParams,
    Measurement,
    MotorParams,
    Setpoint,
    SpeedObserverKind,
    clarke,
    dead_time_error,
    hexagon_limit,
    inverse_clarke,
    inverse_park,
    park,
    rpm_to_rad_s,
    speed_setpoints,
)
from drive.control.transforms import INV_SQRT3, TWO_THIRDS

T_S = 1e-4
CURRENT = st.floats(-200.0, 200.0)
VOLTAGE = st.floats(-1000.0, 1000.0)


@st.composite
def stepped(draw: st.DrawFn) -> tuple[DriveController, float, Measurement]:
    """A controller a few periods into a run (any pole pairs, encoder, dead time, preset), the
    i_d reference it holds, and the next measurement."""
    p = draw(st.integers(1, 8))
    cpr = draw(st.sampled_from([1024, 4096, 16384, 1 << 20]))
    encoder = EncoderParams(cpr, draw(st.floats(-math.pi, math.pi)))
    inverter = InverterParams(t_dead=draw(st.sampled_from([0.0, T_DEAD_DEFAULT])))
    motor = MotorParams(p=p)
    preset = draw(st.sampled_from(["baseline", "improved"]))
    ctrl = DriveController(motor, encoder, inverter, PRESETS[preset], T_S)
    counts = st.integers(0, cpr - 1)
    ctrl.reset(Measurement(0.0, 0.0, draw(counts)), draw(st.floats(-300.0, 300.0)))
    setpoint = Setpoint.speed(draw(st.floats(-300.0, 300.0)))
    for _ in range(draw(st.integers(0, 3))):
        ctrl.step(Measurement(draw(CURRENT), draw(CURRENT), draw(counts)), setpoint)
    return ctrl, ctrl.i_d_ref, Measurement(draw(CURRENT), draw(CURRENT), draw(counts))


@settings(max_examples=300, deadline=None)
@given(stepped(), st.floats(-300.0, 300.0))
def test_step_computes_what_the_transforms_compute(case, w_ref: float) -> None:
    ctrl, i_d_ref, meas = case
    out = ctrl.step(meas, Setpoint.speed(w_ref))
    theta_e = ctrl.encoder.theta_e(meas.encoder_count, ctrl.motor.p)
    assert out.theta_e == theta_e
    assert (out.i_d, out.i_q) == park(*clarke(meas.i_a, meas.i_b), theta_e)
    # The voltage is turned to the middle of its application period (``step``'s theta_u).
    w_e = ctrl.motor.p * ctrl.estimator.w_m
    theta_u = theta_e + ctrl.config.delay_mode.angle_advance * ctrl.T_s * w_e
    u = inverse_park(out.u_d, out.u_q, theta_u)
    if ctrl.inverter.t_dead:
        e = dead_time_error(
            *inverse_park(i_d_ref, out.i_q_ref, theta_u),
            ctrl.u_dc * (ctrl.inverter.t_dead / ctrl.T_s),
            ctrl.config.current.dead_time_band,
        )
        u = hexagon_limit(u[0] - e[0], u[1] - e[1], ctrl.u_dc)
    assert (out.u_alpha, out.u_beta) == u


@given(VOLTAGE, VOLTAGE, st.floats(1.0, 1000.0))
def test_hexagon_limit_is_inverse_clarke_and_the_phase_span(
    u_alpha: float, u_beta: float, u_dc: float
) -> None:
    phases = inverse_clarke(u_alpha, u_beta)
    span = max(phases) - min(phases)
    want = (u_alpha, u_beta)
    if span > u_dc:
        want = (u_alpha * (u_dc / span), u_beta * (u_dc / span))
    assert hexagon_limit(u_alpha, u_beta, u_dc) == want


@given(CURRENT, CURRENT, st.floats(0.0, 50.0), st.floats(0.01, 5.0))
def test_dead_time_error_is_inverse_clarke_and_a_clamped_sign(
    i_alpha: float, i_beta: float, du: float, band: float
) -> None:
    k = 1.0 / band
    s_a, s_b, s_c = (max(-1.0, min(1.0, i * k)) for i in inverse_clarke(i_alpha, i_beta))
    want = (-du * TWO_THIRDS * (s_a - 0.5 * (s_b + s_c)), -du * INV_SQRT3 * (s_b - s_c))
    assert dead_time_error(i_alpha, i_beta, du, band) == want


@given(
    st.lists(st.floats(-1e3, 1e3), min_size=4, max_size=4),
    st.floats(-300.0, 300.0),
    st.floats(-300.0, 300.0),
    st.sampled_from(list(SpeedObserverKind)),
)
def test_adrc_compute_uses_h(x: list[float], w_m: float, w_ref: float, kind) -> None:
    adrc = AdrcSpeedController(MotorParams(), AdrcSpeedTuning(observer=kind), CurrentLimits(), T_S)
    adrc.x = x
    assert adrc.compute(Setpoint.speed(w_ref), 0.0, w_m).f_hat == adrc.h(w_m)


@given(st.floats(-1e5, 1e5), st.floats(0.0, 10.0))
def test_speed_setpoints_convert_as_rpm_to_rad_s(speed_rpm: float, t: float) -> None:
    assert speed_setpoints(lambda _: speed_rpm)(t) == Setpoint.speed(rpm_to_rad_s(speed_rpm))
