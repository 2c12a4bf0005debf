"""The simulated inverter: SVM hexagon limit and the dead-time voltage error."""

from __future__ import annotations

import math
from dataclasses import replace

import pytest
from hypothesis import given
from hypothesis import strategies as st

from drive.control import InverterParams, MotorParams
from sim_backend.bench import MotorBench
from sim_backend.inverter import Inverter
from sim_backend.plant import PmsmPlant

T_S = 1e-4
U_DC = 540.0


def test_commands_inside_the_hexagon_pass_unchanged() -> None:
    inv = Inverter(InverterParams(u_dc=U_DC))
    # Just inside the hexagon at a vertex direction (2/3 u_dc), outside the inscribed circle.
    for u in [(0.0, 0.0), (100.0, -200.0), (359.0, 0.0), (0.0, 311.0)]:
        assert inv.apply(u, (5.0, 0.0), T_S) == u


@pytest.mark.parametrize(
    ("angle", "radius"),
    [(0.0, 2.0 / 3.0 * U_DC), (math.pi / 6.0, U_DC / math.sqrt(3.0)), (math.pi / 3.0, 360.0)],
)
def test_commands_outside_are_scaled_onto_the_hexagon(angle: float, radius: float) -> None:
    # Vertex at 0 and pi/3 (2/3 u_dc = 360 V), mid-edge at pi/6 (u_dc / sqrt 3 = 311.8 V).
    inv = Inverter(InverterParams(u_dc=U_DC))
    u_a, u_b = inv.apply((1000.0 * math.cos(angle), 1000.0 * math.sin(angle)), (0.0, 0.0), T_S)
    assert math.hypot(u_a, u_b) == pytest.approx(radius)
    assert math.atan2(u_b, u_a) == pytest.approx(angle)


def test_dead_time_error_opposes_a_phase_a_current() -> None:
    # i along phase a: i_a > 0, i_b = i_c < 0, so the pole errors are (-d, +d, +d) with
    # d = u_dc t_dead / T_s, and their Clarke transform is -4/3 d along alpha.
    inv = Inverter(InverterParams(u_dc=U_DC, t_dead=2e-6))
    d = U_DC * 2e-6 / T_S
    u = inv.apply((100.0, 50.0), (10.0, 0.0), T_S)
    assert u == pytest.approx((100.0 - 4.0 / 3.0 * d, 50.0))
    u = inv.apply((100.0, 50.0), (-10.0, 0.0), T_S)
    assert u == pytest.approx((100.0 + 4.0 / 3.0 * d, 50.0))


def test_dead_time_error_fades_near_zero_current() -> None:
    inv = Inverter(InverterParams(u_dc=U_DC, t_dead=2e-6), current_band=0.1)
    assert inv.apply((10.0, 20.0), (0.0, 0.0), T_S) == pytest.approx((10.0, 20.0))
    e_half = inv.dead_time_phase_errors((0.05, 0.0), T_S)
    e_full = inv.dead_time_phase_errors((1.0, 0.0), T_S)
    assert e_half[0] == pytest.approx(0.5 * e_full[0])


@given(
    st.floats(0.2, 50.0),
    st.floats(0.0, 2.0 * math.pi),
    st.floats(-200.0, 200.0),
    st.floats(-200.0, 200.0),
)
def test_dead_time_error_always_absorbs_power(
    i_mag: float, i_angle: float, u_alpha: float, u_beta: float
) -> None:
    # Whatever the current's direction, the error vector points against it (the blanking
    # interval lets the current choose the diode, which always costs voltage).
    inv = Inverter(InverterParams(u_dc=U_DC, t_dead=2e-6))
    i = (i_mag * math.cos(i_angle), i_mag * math.sin(i_angle))
    u = inv.apply((u_alpha, u_beta), i, T_S)
    err = (u[0] - u_alpha, u[1] - u_beta)
    assert err[0] * i[0] + err[1] * i[1] < 0.0
    # Amplitude between 4/3 d (current along a phase) and cos 30 deg of it (mid-sector); a phase
    # inside its fade band only blends two neighbouring six-step vectors, so stays in there too.
    d = U_DC * 2e-6 / T_S
    mag = math.hypot(*err)
    assert 4.0 / 3.0 * d * math.sqrt(3.0) / 2.0 * (1 - 1e-9) <= mag <= 4.0 / 3.0 * d * (1 + 1e-9)


def test_rejects_bad_arguments() -> None:
    with pytest.raises(ValueError, match="current_band"):
        Inverter(InverterParams(), current_band=0.0)
    with pytest.raises(ValueError, match="T_s"):
        Inverter(InverterParams(t_dead=1e-6)).apply((0.0, 0.0), (1.0, 0.0), 0.0)


OUTRUNNER = MotorParams(R=0.05, L_d=50e-6, L_q=50e-6, psi_f=0.0035, p=14, J=1e-5, B=5e-6)
"""examples/motors/outrunner_24v_14pp.toml: 50 mohm, 50 uH on 24 V."""


@pytest.mark.parametrize("rate", [2000.0, 10000.0])
@pytest.mark.parametrize("i_alpha0", [0.02, -0.05, 0.3])
def test_dead_time_damps_a_small_current_on_a_low_inductance_motor(
    rate: float, i_alpha0: float
) -> None:
    # 2 us on 24 V moves a 50 uH phase by about u_dc t_dead / L = 0.96 A per interval. With a
    # 0.1 A band the error held over a period threw 20 mA to about -0.5 A, and back, for ever;
    # the band sized for the motor lets it decay, by at least half every period.
    bench = MotorBench(OUTRUNNER, inverter=InverterParams(u_dc=24.0, t_dead=2e-6))
    T_s = 1.0 / rate
    assert bench.inverter.band(T_s) > 0.5
    bench.plant.state.i_alpha = i_alpha0
    i_before = i_alpha0
    for _ in range(8):
        bench.step((0.0, 0.0), 0.0, T_s)
        i_now = bench.plant.state.i_alpha
        assert abs(i_now) <= 0.5 * abs(i_before) + 1e-12, (i_before, i_now)
        i_before = i_now
    # The 0.1 A band alone, for comparison: the current does not decay.
    plain = Inverter(InverterParams(u_dc=24.0, t_dead=2e-6))
    plant = PmsmPlant(OUTRUNNER)
    plant.state.i_alpha = 0.02
    for _ in range(8):
        u = plain.apply((0.0, 0.0), (plant.state.i_alpha, plant.state.i_beta), T_s)
        plant.step(u, 0.0, T_s)
    assert abs(plant.state.i_alpha) > 0.1


def test_the_band_stays_where_it_is_wide_enough_already() -> None:
    # Table 1 on 540 V with 1.5 us needs 0.064 A at 10 kHz and 0.067 A at 1 kHz: 0.1 A stays.
    inv = Inverter(InverterParams(t_dead=1.5e-6), motor=MotorParams())
    assert inv.band(1e-4) == inv.band(1e-3) == 0.1
    inv.set_motor(replace(MotorParams(), L_d=1e-3, L_q=1e-3))
    assert inv.band(1e-4) > 0.1
    assert Inverter(InverterParams(), motor=OUTRUNNER).band(5e-4) == 0.1  # no dead time
