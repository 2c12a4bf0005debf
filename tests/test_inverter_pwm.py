"""The switched inverter (PwmInverter) against the period-averaged one and the compensation."""

from __future__ import annotations

import math

import pytest

from drive.control import InverterParams, dead_time_band, dead_time_error
from sim_backend.bench import MotorBench
from sim_backend.experiments.limit_cycles import LOWL_INVERTER, LOWL_MOTOR
from sim_backend.inverter import Inverter, PwmInverter
from sim_backend.plant import PlantState, PmsmPlant

T_S = 1e-4
DU = LOWL_INVERTER.u_dc * LOWL_INVERTER.t_dead / T_S
"""The dead time's mean voltage on the outrunner's 24 V stage, 0.48 V."""


def _switched(i_alpha: float, i_beta: float, u: tuple[float, float], t_dead: float) -> PmsmPlant:
    plant = PmsmPlant(LOWL_MOTOR, PlantState(i_alpha, i_beta, 0.0, 0.0))
    PwmInverter(InverterParams(LOWL_INVERTER.u_dc, t_dead)).step(plant, u, 0.0, T_S)
    return plant


@pytest.mark.parametrize("i_alpha", [5.0, 0.3, 0.0, -1.0])
def test_without_dead_time_the_switched_period_is_the_averaged_one(i_alpha: float) -> None:
    # The ripple of center-aligned PWM averages out at the carrier's trough: the current at
    # the period's end is the averaged model's to within 1 mA (0.5 mA measured).
    u = (0.5, 0.2)
    inv = PwmInverter(InverterParams(LOWL_INVERTER.u_dc, 0.0))
    switched = PmsmPlant(LOWL_MOTOR, PlantState(i_alpha, 0.0, 0.0, 0.0))
    assert inv.step(switched, u, 0.0, T_S) == pytest.approx(u)
    averaged = PmsmPlant(LOWL_MOTOR, PlantState(i_alpha, 0.0, 0.0, 0.0))
    averaged.step(u, 0.0, T_S)
    assert switched.state.i_alpha == pytest.approx(averaged.state.i_alpha, abs=1e-3)
    assert switched.state.i_beta == pytest.approx(averaged.state.i_beta, abs=1e-3)


@pytest.mark.parametrize("angle_deg", [0.0, 10.0, 50.0, 60.0, 130.0, 180.0, 250.0, 300.0])
def test_the_compensation_cancels_the_switched_error_above_its_band(angle_deg: float) -> None:
    # Every phase current at least 1.3 A, above the rule's 1.0 A band, held by the voltage
    # R i plus the compensation (dead_time_error with the rule's band): the switched
    # inverter's mean error is -du sgn(i_x) per phase, and the compensation takes it back to
    # within 1 %.
    a = math.radians(angle_deg)
    i = (4.0 * math.cos(a), 4.0 * math.sin(a))
    band = dead_time_band(LOWL_MOTOR, LOWL_INVERTER, T_S)
    assert 0.9 < band < 1.1
    e = dead_time_error(i[0], i[1], DU, band)
    plant = PmsmPlant(LOWL_MOTOR, PlantState(i[0], i[1], 0.0, 0.0))
    r = LOWL_MOTOR.R
    u = PwmInverter(LOWL_INVERTER).step(plant, (r * i[0] - e[0], r * i[1] - e[1]), 0.0, T_S)
    assert math.hypot(u[0] - r * i[0], u[1] - r * i[1]) < 0.01 * math.hypot(*e)


@pytest.mark.parametrize("i_alpha", [0.05, 0.2, -0.4])
def test_a_small_current_is_clamped_not_thrown_through_zero(i_alpha: float) -> None:
    # 2 us on 24 V moves a 45 uH phase by 2/3 u_dc t_dead / L = 0.71 A: a smaller current
    # reaches zero inside the blanking interval and stays there, with zero command it decays
    # and never changes sign, and the average model's fixed 0.1 A band throws it through.
    plant = _switched(i_alpha, 0.0, (0.0, 0.0), LOWL_INVERTER.t_dead)
    assert abs(plant.state.i_alpha) < abs(i_alpha)
    assert plant.state.i_alpha * i_alpha >= 0.0
    plain = PmsmPlant(LOWL_MOTOR, PlantState(i_alpha, 0.0, 0.0, 0.0))
    plain.step(Inverter(LOWL_INVERTER).apply((0.0, 0.0), (i_alpha, 0.0), T_S), 0.0, T_S)
    assert plain.state.i_alpha * i_alpha < 0.0


def test_a_saturated_command_is_the_hexagon_and_legs_at_the_rail_do_not_switch() -> None:
    # 30 V along alpha on 24 V is beyond the vertex (16 V): the hexagon's vertex, phase a at
    # duty 1 and b, c at 0, no edge, so no dead-time error whatever the current.
    plant = PmsmPlant(LOWL_MOTOR, PlantState(-2.0, 0.0, 0.0, 0.0))
    u = PwmInverter(LOWL_INVERTER).step(plant, (30.0, 0.0), 0.0, T_S)
    assert u == pytest.approx((2.0 / 3.0 * LOWL_INVERTER.u_dc, 0.0))


def test_the_bench_selects_the_switched_inverter() -> None:
    averaged = MotorBench(LOWL_MOTOR, inverter=LOWL_INVERTER, state=PlantState(0.2, 0.0))
    switched = MotorBench(LOWL_MOTOR, inverter=LOWL_INVERTER, state=PlantState(0.2, 0.0), pwm=True)
    u_avg = averaged.step((0.0, 0.0), 0.0, T_S)
    u_pwm = switched.step((0.0, 0.0), 0.0, T_S)
    assert switched.k == 1 and switched.t == T_S
    assert u_pwm != pytest.approx(u_avg)
    assert switched.plant.state.i_alpha == _switched(0.2, 0.0, (0.0, 0.0), 2e-6).state.i_alpha


def test_rejects_a_bad_period() -> None:
    with pytest.raises(ValueError, match="T_s"):
        PwmInverter(LOWL_INVERTER).step(PmsmPlant(LOWL_MOTOR), (0.0, 0.0), 0.0, 0.0)
