"""Field weakening on a motor whose characteristic current psi_f / L is below its current limit
(MTPV), and under a load step, judged on the plant's true speed and currents."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
import pytest

from drive.control import (
    PRESETS,
    ControllerConfig,
    CurrentLimits,
    DriveController,
    EncoderParams,
    InverterParams,
    Measurement,
    MotorParams,
)
from drive.files import Profile
from sim_backend.experiments import BenchConfig, MetricKind, Scenario
from sim_backend.experiments.closed_loop import make_bench

LOW_FLUX = MotorParams(R=0.3, L_d=2e-3, L_q=2e-3, psi_f=0.01, p=4, J=1e-4, B=1e-5)
"""A 48 V motor of little magnet and much inductance: psi_f / L = 5 A against i_max = 15 A, so
field weakening reaches any speed along the MTPV line (no-load base speed 6600 r/min, 2100 at
the current limit)."""
I_MAX = 15.0
INVERTER = InverterParams(u_dc=48.0, t_dead=0.0)
T_S = 1e-4
TOP_RPM = 12_000.0
"""The end of the ramp: w_e T_s = 0.5 rad a period (f_s / f_e 12.5), where the exact model of a
period holds."""
RAMP = (0.05, 0.25, 4000.0, TOP_RPM)
"""The ramp asks 0.42 N m (7 A); the voltage leaves 2.6 A on the MTPV line at its end."""
LOAD_ON_S, LOAD_OFF_S = 0.5, 0.65
LOAD_NM = 0.08
"""Half the torque the voltage leaves at 12,000 r/min on the MTPV line (k_t 0.06 N m/A, i_q at
most 2.6 A there)."""


@dataclass(frozen=True)
class TrueRun:
    """The plant's truth at every sample, and the current loop's references there, A."""

    t: np.ndarray
    speed_rpm: np.ndarray
    i_d: np.ndarray
    i_q: np.ndarray
    i_d_ref: np.ndarray
    i_q_ref: np.ndarray


def true_run(
    config: ControllerConfig, motor: MotorParams, sc: Scenario, bench: BenchConfig
) -> TrueRun:
    """The scenario in process (the voltage applied a period after its sample), recording the
    plant's speed and rotor-frame currents (its true motor is ``sc.plant`` on ``motor``)."""
    T_s = bench.T_s
    mb = make_bench(sc, motor, bench)
    ctrl = sc.setpoint_source().controller(motor, bench.encoder, bench.model_inverter, config, T_s)
    setpoint = sc.setpoint_source().setpoints(ctrl)
    for _ in range(round(bench.pre_roll_s / T_s)):
        sample = mb.sample()
        ctrl.track(Measurement(sample.i_a, sample.i_b, sample.encoder_count))
        mb.step_open(0.0, T_s, hold_speed=True)
    rows = []
    u_pending = (0.0, 0.0)
    st = mb.plant.state
    p = mb.plant.motor.p
    for k in range(round(sc.duration / T_s)):
        t = k * T_s
        meas = Measurement(*mb.sample())
        if k == 0:
            ctrl.reset(meas)
        th = p * st.theta_m
        c, s = math.cos(th), math.sin(th)
        i_d, i_q = c * st.i_alpha + s * st.i_beta, -s * st.i_alpha + c * st.i_beta
        i_d_ref = ctrl.i_d_ref
        out = ctrl.step(meas, setpoint(t))
        rows.append((t, st.w_m, i_d, i_q, i_d_ref, out.i_q_ref))
        u_now, u_pending = u_pending, (out.u_alpha, out.u_beta)
        mb.step(u_now, sc.tau_load.value(t), T_s)
    t, w, i_d, i_q, i_d_ref, i_q_ref = np.array(rows).T
    return TrueRun(t, w * 30.0 / math.pi, i_d, i_q, i_d_ref, i_q_ref)


def _scenario() -> Scenario:
    return Scenario(
        name="mtpv_load_step",
        description=f"4000 -> {TOP_RPM:g} r/min, then {LOAD_NM} N m",
        duration=0.8,
        speed_ref_rpm=Profile.ramp(*RAMP),
        tau_load=Profile.steps([(0.0, 0.0), (LOAD_ON_S, LOAD_NM), (LOAD_OFF_S, 0.0)]),
        kind=MetricKind.LOAD_STEP,
        events=(LOAD_ON_S, LOAD_OFF_S),
    )


@pytest.mark.parametrize("scheme", ["baseline", "improved"])
def test_field_weakening_along_mtpv_holds_a_load_step_at_12000_rpm(scheme: str) -> None:
    """4000 -> 12,000 r/min in a ramp steeper than the voltage carries there, then 0.08 N m
    on and off: i_d reaches the characteristic current -psi_f / L and passes it by at most
    0.5 A, the true current stays within i_max, and from 0.45 s, load step included, the true
    speed stays within 1 % of 12,000 r/min. Without MTPV (floor -0.9 i_max) the voltage-saturated
    current loop loses i_q: the shaft ran on to 15,000 r/min."""
    config = replace(PRESETS[scheme], limits=CurrentLimits(i_q_max=I_MAX))
    bench = BenchConfig(T_s=T_S, inverter=INVERTER, encoder=EncoderParams())
    run = true_run(config, LOW_FLUX, _scenario(), bench)
    i_char = LOW_FLUX.psi_f / LOW_FLUX.L_d
    assert -i_char - 0.5 < np.min(run.i_d) < -0.9 * i_char
    assert np.max(np.hypot(run.i_d, run.i_q)) < I_MAX
    held = run.t >= 0.45
    assert np.max(np.abs(run.speed_rpm[held] - TOP_RPM)) < 0.01 * TOP_RPM


def test_the_floor_is_the_characteristic_current_only_where_it_is_below_the_limit() -> None:
    """Table 1's 20.6 A is above 0.9 x 20 A: its floor stays -18 A, as before MTPV."""
    for motor, floor in ((LOW_FLUX, -5.0), (MotorParams(), -18.0)):
        ctrl = DriveController(
            motor, EncoderParams(), INVERTER, replace(PRESETS["baseline"],
            limits=CurrentLimits(i_q_max=I_MAX if motor is LOW_FLUX else 20.0)), T_S
        )  # fmt: skip
        assert ctrl._i_d_min == pytest.approx(floor)
