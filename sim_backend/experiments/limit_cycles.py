"""Limit cycles at no load: a scheme holding a constant speed on the switched inverter.

A run holds the speed with no load on ``PwmInverter`` (the dead time at every edge, not the
compensation's own model) and reports the true speed's peak-to-peak and the largest line of the
true current's spectrum (docs/control.md, "Dead-time compensation"; docs/json.md,
``limit_cycle_lowl``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from drive.control import ControllerConfig, EncoderParams, InverterParams, MotorParams
from drive.files import Profile
from sim_backend.experiments.closed_loop import BenchConfig, make_bench, run_in_process
from sim_backend.experiments.scenarios import MetricKind, Scenario

LOWL_MOTOR = MotorParams(R=0.1, L_d=45e-6, L_q=45e-6, psi_f=0.005, p=11, J=3e-5, B=5e-6)
"""A 24 V, 45 uH, 11-pole-pair outrunner (100 mohm, k_t = 0.083 N m/A, J = 3e-5 kg m^2)."""
LOWL_INVERTER = InverterParams(u_dc=24.0, t_dead=2e-6)
"""Its MOSFET stage with a long dead time: 2 us on 24 V."""


@dataclass(frozen=True)
class LimitCycle:
    """What a no-load hold shows after it settled.

    Attributes
    ----------
    speed_pp_true_rpm : float
        Peak-to-peak of the plant's true speed, r/min.
    current_line_max_a : float
        Largest line of the amplitude spectrum of the true i_d and i_q (Hann window, DC
        excluded), A.
    line_hz : float
        Where that line is, Hz.
    """

    speed_pp_true_rpm: float
    current_line_max_a: float
    line_hz: float


def current_line_max(i_dq: np.ndarray, T_s: float) -> tuple[float, float]:
    """The largest spectral line of the rows of ``i_dq`` (A, one row per signal), DC excluded:
    its amplitude (A) and frequency (Hz). A Hann window, its coherent gain taken out, so that a
    sine of amplitude a reads about a wherever it falls between bins."""
    n = i_dq.shape[1]
    w = np.hanning(n)
    x = (i_dq - i_dq.mean(axis=1, keepdims=True)) * w
    spec = 2.0 * np.abs(np.fft.rfft(x, axis=1)) / w.sum()
    spec[:, :2] = 0.0  # DC and the window's leak of it
    k = int(np.argmax(spec.max(axis=0)))
    return float(spec[:, k].max()), k / (n * T_s)


def limit_cycle(
    config: ControllerConfig,
    speed_rpm: float,
    motor: MotorParams = LOWL_MOTOR,
    inverter: InverterParams = LOWL_INVERTER,
    *,
    T_s: float = 1e-4,
    duration_s: float = 0.25,
    settle_s: float = 0.1,
    pwm: bool = True,
) -> LimitCycle:
    """Hold ``speed_rpm`` with no load for ``duration_s`` and judge what follows ``settle_s``.

    The controller's model is the true motor and inverter (the dead time known exactly): what
    is left is the compensation against an inverter it does not model.
    """
    scenario = Scenario(
        name="limit_cycle",
        description="no-load hold",
        duration=duration_s,
        speed_ref_rpm=Profile.constant(speed_rpm),
        tau_load=Profile.constant(0.0),
        kind=MetricKind.RIPPLE,
        events=(settle_s,),
    )
    bench = BenchConfig(T_s=T_s, inverter=inverter, encoder=EncoderParams(), pwm=pwm)
    probed = make_bench(scenario, motor, bench)
    k0 = probed.k + round(settle_s / T_s)
    run_in_process(scenario, config, motor, bench, probed)
    ks = range(k0, probed.k)
    w = np.array([probed.true_w_m[k] for k in ks])
    i_ab = np.array([probed.true_i_ab[k] for k in ks]).T
    th = motor.p * np.array([probed.true_theta_m[k] for k in ks])
    c, s = np.cos(th), np.sin(th)
    i_dq = np.vstack((c * i_ab[0] + s * i_ab[1], c * i_ab[1] - s * i_ab[0]))
    line, hz = current_line_max(i_dq, T_s)
    return LimitCycle(float(np.ptp(w)) * 30.0 / math.pi, line, hz)


LOWL_SPEEDS_RPM = (0.0, 200.0)
"""The no-load speeds the low-inductance check holds."""


@dataclass(frozen=True)
class LimitCycleCell:
    """One scheme at one speed of a limit-cycle check, with what it showed."""

    scheme: str
    speed_rpm: float
    result: LimitCycle


def limit_cycle_cells(
    configs: dict[str, ControllerConfig],
    motor: MotorParams = LOWL_MOTOR,
    inverter: InverterParams = LOWL_INVERTER,
    T_s: float = 1e-4,
) -> list[LimitCycleCell]:
    """``limit_cycle`` of every scheme at every speed of ``LOWL_SPEEDS_RPM``."""
    return [
        LimitCycleCell(name, speed, limit_cycle(config, speed, motor, inverter, T_s=T_s))
        for name, config in configs.items()
        for speed in LOWL_SPEEDS_RPM
    ]
