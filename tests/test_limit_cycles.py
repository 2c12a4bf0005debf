"""No limit cycles at no load on low-inductance motors: the dead-time rule against the switched
inverter (a few cells here; the grid is ``drive bench control``'s ``limit_cycle_lowl`` and
docs/control.md's table)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from drive.control import PRESETS, InverterParams, MotorParams, dead_time_band
from drive.control.controller import EdgeRipple
from drive.control.transforms import dead_time_error
from sim_backend.experiments.limit_cycles import (
    LOWL_INVERTER,
    LOWL_MOTOR,
    current_line_max,
    limit_cycle,
)

SPEED_PP_MAX_RPM = 5.0
LINE_MAX_A = 0.1


def test_the_rule_sizes_the_band_for_the_motor_and_keeps_table_1s() -> None:
    # u_dc t_dead / L = 1.07 A on the outrunner (less R's decay over the period), and Table
    # 1's motor keeps the 0.1 A it always had (its rule gives 0.095 A with 1.5 us).
    band = dead_time_band(LOWL_MOTOR, LOWL_INVERTER, 1e-4)
    assert band == pytest.approx(24.0 * 2e-6 / 45e-6, rel=0.15)
    assert dead_time_band(LOWL_MOTOR, LOWL_INVERTER, 5e-4) < band
    assert dead_time_band(MotorParams(), InverterParams(t_dead=1.5e-6), 1e-4) == 0.1
    assert dead_time_band(LOWL_MOTOR, InverterParams(u_dc=24.0), 1e-4) == 0.1


@pytest.mark.parametrize("speed_rpm", [0.0, 200.0])
@pytest.mark.parametrize("scheme", ["improved", "baseline"])
def test_no_limit_cycle_on_the_outrunner(scheme: str, speed_rpm: float) -> None:
    # 200 r/min measured: improved 3.3 r/min p-p, 0.055 A at 6 f_e; baseline 2.5, 0.054.
    lc = limit_cycle(PRESETS[scheme], speed_rpm)
    assert lc.speed_pp_true_rpm < SPEED_PP_MAX_RPM, lc
    assert lc.current_line_max_a < LINE_MAX_A, lc


@pytest.mark.parametrize("scheme", ["improved", "baseline"])
def test_no_limit_cycle_at_standstill_on_20_uh(scheme: str) -> None:
    motor = replace(LOWL_MOTOR, R=0.044, L_d=20e-6, L_q=20e-6)
    lc = limit_cycle(PRESETS[scheme], 0.0, motor, InverterParams(u_dc=48.0, t_dead=2e-6))
    assert lc.speed_pp_true_rpm < SPEED_PP_MAX_RPM, lc
    assert lc.current_line_max_a < LINE_MAX_A, lc


@pytest.mark.parametrize("scheme", ["improved", "baseline"])
def test_no_limit_cycle_where_the_ripple_is_wider_than_the_band(scheme: str) -> None:
    # 24 V with 1 us on 45 uH: a 0.53 A band inside an ampere of PWM ripple at 200 r/min.
    # Measured: 0.53 r/min p-p, 0.006 A (improved), 0.46, 0.009 (baseline); with the
    # reference's sign alone 24.9 r/min, 0.43 A at 176 Hz and 12.4, 0.20 A.
    lc = limit_cycle(PRESETS[scheme], 200.0, inverter=InverterParams(u_dc=24.0, t_dead=1e-6))
    assert lc.speed_pp_true_rpm < SPEED_PP_MAX_RPM, lc
    assert lc.current_line_max_a < LINE_MAX_A, lc


def test_the_edge_currents_take_the_ripple() -> None:
    ripple = EdgeRipple(u_dc=24.0, T_s=1e-4, L=45e-6)
    # No command, no ripple: the reference's sign, as the plain compensation.
    assert ripple(0.0, 0.0, 0.3, -0.2, 0.48, 0.53) == pytest.approx(
        dead_time_error(0.3, -0.2, 0.48, 0.53), abs=1e-12
    )
    # 1.15 V at no load: 0.37-0.51 A of ripple at the edges, so a 0.2 A current has one sign
    # at its rising edge and the other at its falling one and the two errors cancel.
    e_alpha, e_beta = ripple(0.0, 1.15, 0.2, 0.0, 0.48, 0.1)
    assert abs(e_alpha) < 1e-9 and abs(e_beta) < 1e-9
    assert abs(dead_time_error(0.2, 0.0, 0.48, 0.1)[0]) > 0.3


def test_the_fixed_band_limit_cycles_on_the_switched_inverter() -> None:
    # The old fixed 0.1 A band, same cell: 54.8 r/min p-p, 0.76 A at 153 Hz.
    config = PRESETS["improved"]
    config = replace(config, current=replace(config.current, dead_time_band=0.1))
    lc = limit_cycle(config, 200.0)
    assert lc.speed_pp_true_rpm > 10.0 * SPEED_PP_MAX_RPM
    assert lc.current_line_max_a > 5.0 * LINE_MAX_A


def test_the_line_is_a_sines_amplitude_between_bins() -> None:
    t = np.arange(2000) * 1e-4
    x = np.vstack((0.3 + 0.07 * np.sin(2 * np.pi * 217.3 * t), 0.02 * np.cos(2 * np.pi * 50 * t)))
    line, hz = current_line_max(x, 1e-4)
    assert line == pytest.approx(0.07, rel=0.2)
    assert hz == pytest.approx(217.3, abs=5.0)
