"""The simulated plant heats: the thermal network, R and psi_f following it, the motor file's
``[thermal]`` table and its refusals, and no change without it."""

from __future__ import annotations

import math
from pathlib import Path

import can
import numpy as np
import pytest
from scipy.integrate import solve_ivp
from typer.testing import CliRunner

from cli.main import app
from drive.control import TABLE_1, ThermalParams, inverse_park
from drive.files import load_motor_file, parse_motor_file
from sim_backend.bench import MotorBench
from sim_backend.experiments import BenchConfig, embedded_drive, idle_scenario, make_bench
from sim_backend.plant import PlantState, PmsmPlant
from sim_backend.thermal import HeatedPlant, ThermalNetwork, ThermalState
from tests.test_bad_input import GOOD, nothing_sent, refused

ROOT = Path(__file__).resolve().parent.parent

# Time constants of seconds, not minutes: tests heat a motor within a run.
FAST = ThermalParams(
    r_th_winding=0.5, c_th_winding=2.0, r_th_coupling=1.0, r_th_rotor=2.0, c_th_rotor=3.0
)


def test_the_network_matches_solve_ivp_over_periods_of_changing_losses() -> None:
    net = ThermalNetwork(FAST, ThermalState(60.0, 40.0))
    a, b, t_amb = net.a_matrix, net.b_matrix, FAST.t_ambient_c
    x = np.array([60.0 - t_amb, 40.0 - t_amb])
    periods = [(0.1, 200.0, 0.0), (0.37, 0.0, 50.0), (1e-4, 900.0, 10.0), (2.0, 0.0, 0.0)]
    for T_s, p_w, p_r in periods:
        net.step(p_w, p_r, T_s)
        u = b @ np.array([p_w, p_r])
        sol = solve_ivp(lambda _t, y, u=u: a @ y + u, (0.0, T_s), x, rtol=1e-11, atol=1e-12)
        x = sol.y[:, -1]
        assert net.state.t_winding_c - t_amb == pytest.approx(x[0], abs=1e-8)
        assert net.state.t_rotor_c - t_amb == pytest.approx(x[1], abs=1e-8)


def test_the_steady_rise_is_the_loss_times_the_thermal_resistance() -> None:
    p_w = 120.0
    net = ThermalNetwork(FAST)
    # The winding sees r_th_winding in parallel with the path through the rotor.
    r_path = FAST.r_th_coupling + FAST.r_th_rotor
    r_eq = FAST.r_th_winding * r_path / (FAST.r_th_winding + r_path)
    assert net.steady_rise(p_w) == pytest.approx(
        (p_w * r_eq, p_w * r_eq * FAST.r_th_rotor / r_path), rel=1e-12
    )
    slow = max(net.time_constants())
    for _ in range(round(20 * slow / 0.05)):
        net.step(p_w, 0.0, 0.05)
    assert net.state.t_winding_c - FAST.t_ambient_c == pytest.approx(p_w * r_eq, rel=1e-6)
    # A loss in the rotor alone heats it by its own resistance in parallel with the other path.
    r_rotor = FAST.r_th_rotor * (FAST.r_th_coupling + FAST.r_th_winding)
    r_rotor /= FAST.r_th_rotor + FAST.r_th_coupling + FAST.r_th_winding
    assert net.steady_rise(0.0, 10.0)[1] == pytest.approx(10.0 * r_rotor, rel=1e-12)


def test_r_and_psi_f_follow_the_temperatures_and_the_current_follows_r() -> None:
    """A d-axis voltage at standstill: no torque, the copper heats, R rises and the current
    settles to u_d / R(T) of the plant's winding temperature."""
    plant = HeatedPlant(TABLE_1, FAST)
    u_d, T_s = 20.0, 1e-4
    u_ab = inverse_park(u_d, 0.0, 0.0)
    for _ in range(round(3.0 / T_s)):
        plant.step(u_ab, 0.0, T_s)
    th = plant.network.state
    assert th.t_winding_c > FAST.t_ambient_c + 20.0
    assert th.t_rotor_c > FAST.t_ambient_c + 2.0
    r_hot, psi_hot = plant.motor.R, plant.motor.psi_f
    assert r_hot == FAST.resistance(TABLE_1.R, th.t_winding_c)
    assert psi_hot == FAST.flux_linkage(TABLE_1.psi_f, th.t_rotor_c)
    rise_r = r_hot / TABLE_1.R - 1.0
    assert rise_r == pytest.approx(0.00393 * (th.t_winding_c - 25.0), rel=1e-12)
    rise_psi = psi_hot / TABLE_1.psi_f - 1.0
    assert rise_psi == pytest.approx(-0.001 * (th.t_rotor_c - 25.0))
    i_d, i_q = plant.i_dq
    assert i_d == pytest.approx(u_d / r_hot, rel=2e-3)  # the heating moves it 1e-4 a period
    assert abs(i_q) < 1e-9
    assert abs(plant.state.w_m) < 1e-9
    # Back at zero current it cools towards ambient: R comes back down.
    for _ in range(round(1.0 / T_s)):
        plant.step_open(0.0, T_s)
    assert FAST.resistance(TABLE_1.R, FAST.t_ambient_c) < plant.motor.R < r_hot


def test_set_motor_on_a_heated_plant_replaces_the_reference_motor() -> None:
    plant = HeatedPlant(TABLE_1, FAST, network_state=ThermalState(125.0, 75.0))
    r_hot = plant.motor.R
    assert r_hot == pytest.approx(TABLE_1.R * 1.393)
    plant.set_motor(TABLE_1.scaled(R=2.0))
    r_ref, r_hot, psi_hot = plant.reference_motor.R, plant.motor.R, plant.motor.psi_f
    assert r_ref == 2.0 * TABLE_1.R
    assert r_hot == pytest.approx(2.0 * TABLE_1.R * 1.393)
    assert psi_hot == pytest.approx(TABLE_1.psi_f * 0.95)


def test_the_probe_records_the_true_temperatures_r_and_psi_f() -> None:
    scenario = idle_scenario(0.1)
    mb = make_bench(scenario, TABLE_1, BenchConfig(thermal=FAST))
    assert isinstance(mb.plant, HeatedPlant)
    u_ab = inverse_park(0.0, 60.0, mb.plant.theta_e)
    for _ in range(50):
        mb.sample()
        mb.step(u_ab, 0.0, 1e-4)
    k = np.arange(50)
    true = mb.true_thermal(k)
    assert np.all(np.diff(true.t_winding_c) > 0)
    assert true.R[-1] == pytest.approx(FAST.resistance(TABLE_1.R, true.t_winding_c[-1]))
    assert true.psi_f[-1] == pytest.approx(FAST.flux_linkage(TABLE_1.psi_f, true.t_rotor_c[-1]))
    torque = mb.true_torque(k)
    assert torque[-1] != 0.0 and np.all(np.isfinite(torque))
    # An isothermal plant leaves no temperatures.
    cold = make_bench(scenario, TABLE_1, BenchConfig())
    cold.sample()
    assert math.isnan(cold.true_thermal(np.arange(1)).t_winding_c[0])


def test_without_thermal_the_plant_is_the_isothermal_one() -> None:
    mf = load_motor_file(ROOT / "motor.toml")
    assert mf.thermal is None
    assert type(MotorBench(mf.motor, thermal=mf.thermal).plant) is PmsmPlant
    assert type(make_bench(idle_scenario(0.1), mf.motor, BenchConfig()).plant) is PmsmPlant


def test_a_heated_plant_at_the_reference_temperature_steps_as_the_isothermal_one() -> None:
    """At t_ref the heated plant's first period is the isothermal plant's, float for float."""
    state = PlantState(i_alpha=1.0, i_beta=-2.0, w_m=50.0, theta_m=0.3)
    cold, hot = PmsmPlant(TABLE_1, state), HeatedPlant(TABLE_1, FAST, state)
    cold.step((30.0, 40.0), 1.0, 1e-4)
    hot.step((30.0, 40.0), 1.0, 1e-4)
    assert hot.state == cold.state
    assert hot.motor.R > TABLE_1.R


THERMAL = "[thermal]\nr_th_winding = 0.2\nc_th_winding = 900.0\nt_warning_c = 110\n"


def test_the_thermal_table_is_read_with_its_defaults() -> None:
    mf = parse_motor_file(GOOD + THERMAL)
    assert mf.thermal == ThermalParams(r_th_winding=0.2, c_th_winding=900.0, t_warning_c=110.0)


BAD_THERMAL = [
    ("r_th_winding = -0.1", ["[thermal] r_th_winding", "must be positive"]),
    ("c_th_rotor = 0", ["[thermal] c_th_rotor", "must be positive"]),
    ("c_th_winding = nan", ["[thermal] c_th_winding", "not finite"]),
    ("t_warning_c = 160", ["[thermal] t_warning_c", "not below t_max_c = 155 C"]),
    ("t_warning_c = 130\nt_max_c = 130", ["t_warning_c", "not below t_max_c = 130 C"]),
    ("t_ref_c = 40\nt_warning_c = 30", ["t_warning_c", "not above t_ref_c = 40 C"]),
    ("alpha_psi = 0.001", ["[thermal] alpha_psi", "must lie in"]),
    ("alpha_cu = -0.004", ["[thermal] alpha_cu", "must be positive"]),
    ("t_ambient_c = inf", ["[thermal] t_ambient_c", "not finite"]),
    ("r_th = 1", ["[thermal] r_th", "unknown key"]),
]


@pytest.mark.parametrize(("line", "names"), BAD_THERMAL)
def test_bad_thermal_parameters_are_refused_with_one_line_exit_2(
    tmp_path: Path, channel: tuple[str, can.BusABC], line: str, names: list[str]
) -> None:
    path = tmp_path / "motor.toml"
    path.write_text(GOOD + "[thermal]\n" + line + "\n")
    name, bus = channel
    for command in ("run", "sim"):
        args = [command, "--motor", str(path), "-i", "virtual", "-c", name, "--duration", "1"]
        refused(CliRunner().invoke(app, args), str(path), *names)
    nothing_sent(bus)


def test_a_motor_file_with_thermal_heats_the_embedded_drive() -> None:
    heated = embedded_drive(parse_motor_file(GOOD + THERMAL), rate_hz=2000.0)
    assert isinstance(heated.bench.plant, HeatedPlant)
    assert heated.bench.plant.network.params.r_th_winding == 0.2
    plain = embedded_drive(parse_motor_file(GOOD), rate_hz=2000.0)
    assert type(plain.bench.plant) is PmsmPlant
