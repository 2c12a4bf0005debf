"""Torque mode: a torque step judged on the plant's true torque (eq. 2 from its true current)
in both schemes at 10 and 2 kHz, exact and under the mismatch of R 1.4x, psi_f 0.9x and 2 us of
dead time left uncompensated; the flux estimate converges on the plant's psi_f and stays frozen
at standstill; `drive run --mode torque` refuses bad torques (exit 2, one line, nothing on the
bus), and an unloaded shaft that runs away stops on OVERSPEED."""

from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path

import can
import numpy as np
import pytest
from typer.testing import CliRunner

from can_protocol.errors import InvalidInput
from cli.main import app
from drive.control import (
    TABLE_1_LIMITS,
    DriveController,
    EncoderParams,
    InverterParams,
    Measurement,
    MotorParams,
    RatedLimits,
    Setpoint,
    SetpointKind,
    TorqueProfile,
    park,
    preset,
)
from drive.files import MotorFileError, format_motor_file, load_motor_file, parse_motor_file
from sim_backend.bench import MotorBench
from sim_backend.experiments.bus_run import run_lockstep
from sim_backend.experiments.closed_loop import BenchConfig
from sim_backend.experiments.metrics import TORQUE_KEYS
from sim_backend.experiments.scenarios import PlantRatios, TorqueStep, torque_step_scenario
from tests.test_bad_input import GOOD, ROOT, nothing_sent, refused
from tests.test_json_schema import covered, documented, paths

MOTOR = MotorParams()
RATED = MOTOR.k_t * TABLE_1_LIMITS.rated_current  # Table 1: 1.05 N m/A x 14.3 A = 15 N m
ERROR_MAX = 2.0
"""% of rated torque, steady (issue 26, point 4)."""
RISE_MAX = {10_000: 4e-3, 2_000: 0.02}  # s; measured 1.5-3.5 ms and 7.5-17.5 ms
MISMATCH = PlantRatios(R=1.4, psi_f=0.9)
PLANT_T_DEAD = 2e-6
"""The bench inverter's dead time, s, which the controller is not told of."""


def test_torque_profile_is_the_current_loop_alone() -> None:
    src = TorqueProfile(lambda t: 2.0 * t)
    cfg = preset("improved")
    ctrl = src.controller(MOTOR, BenchConfig().encoder, BenchConfig().inverter, cfg, 1e-4)
    assert ctrl.outer_loop.kind is SetpointKind.TORQUE
    assert src.setpoints(ctrl)(3.0) == Setpoint.torque(6.0)


@pytest.mark.parametrize("rate", [10_000, 2_000])
@pytest.mark.parametrize("controller", ["baseline", "improved"])
def test_a_torque_step_on_the_true_shaft(controller: str, rate: int) -> None:
    tau = 0.5 * RATED
    step = TorqueStep(tau, RATED)
    sc = torque_step_scenario(step)
    tr = run_lockstep(sc, preset(controller), MOTOR, BenchConfig(T_s=1.0 / rate)).trace
    m = sc.evaluate(tr)
    print(controller, rate, m)
    assert m["torque_error_percent_rated"] < ERROR_MAX
    # The current cannot rise faster than the DC link's phase voltage over L allows.
    rise_min = 0.9 * MOTOR.L_q * (tau / MOTOR.k_t) / (BenchConfig().inverter.u_dc / math.sqrt(3))
    assert rise_min < m["torque_rise_s"] < RISE_MAX[rate]
    # The true torque is the one that turned the shaft: J dw/dt = tau - B w, integrated.
    assert tr.true_torque_nm is not None and tr.true_speed_rpm is not None
    w = tr.true_speed_rpm * math.pi / 30.0
    k = tr.t >= step.start_s
    gained = float(np.sum(tr.true_torque_nm[k][:-1] - MOTOR.B * w[k][:-1]) / rate / MOTOR.J)
    assert gained == pytest.approx(w[k][-1] - w[k][0], rel=0.02)


@pytest.mark.parametrize("share", [0.25, 0.5, 1.0])
@pytest.mark.parametrize("rate", [10_000, 2_000])
@pytest.mark.parametrize("controller", ["baseline", "improved"])
def test_the_true_torque_holds_under_the_mismatch(controller: str, rate: int, share: float) -> None:
    """Within 2 % of rated torque with R 1.4x, psi_f 0.9x and 2 us of dead time the controller
    does not compensate (before: 8 to 33 %), the free shaft below its 3000 r/min."""
    sc = replace(torque_step_scenario(TorqueStep(share * RATED, RATED)), plant=MISMATCH)
    bench = BenchConfig(
        T_s=1.0 / rate,
        inverter=InverterParams(t_dead=PLANT_T_DEAD),
        controller_inverter=InverterParams(t_dead=0.0),
    )
    res = run_lockstep(sc, preset(controller), MOTOR, bench)
    m = sc.evaluate(res.trace)
    print(controller, rate, share, m)
    assert res.ecu_fault == "NONE"
    assert m["torque_error_percent_rated"] < ERROR_MAX
    assert m["torque_rise_s"] < RISE_MAX[rate]
    assert res.trace.true_speed_rpm is not None
    assert float(np.max(res.trace.true_speed_rpm)) < TABLE_1_LIMITS.speed_max_rpm


def torque_run(
    tau: float, plant: MotorParams, rate: int, duration: float
) -> tuple[DriveController, MotorBench]:
    """Torque mode on ``plant`` (the controller's model: Table 1), 2 us of dead time in the
    bench's inverter and none in the controller's; returns the controller and the bench at the
    end."""
    T_s = 1.0 / rate
    ctrl = TorqueProfile(lambda t: tau).controller(
        MOTOR, EncoderParams(), InverterParams(t_dead=0.0), preset("improved"), T_s
    )
    mb = MotorBench(plant, inverter=InverterParams(t_dead=PLANT_T_DEAD))
    u_pending = (0.0, 0.0)
    for k in range(round(duration * rate)):
        meas = Measurement(*mb.sample())
        if k == 0:
            ctrl.reset(meas)
        out = ctrl.step(meas, Setpoint.torque(tau))
        u_now, u_pending = u_pending, (out.u_alpha, out.u_beta)
        mb.step(u_now, 0.0, T_s)
    return ctrl, mb


@pytest.mark.parametrize("rate", [10_000, 2_000])
def test_the_flux_estimate_converges_on_the_plants(rate: int) -> None:
    plant = MISMATCH.apply(MOTOR)
    ctrl, _ = torque_run(0.5 * RATED, plant, rate, 0.07)
    assert ctrl.flux is not None
    # From the model's, 11 % above, to within 2 % (measured 1.3 % at 10 kHz, 0.7 % at 2 kHz).
    assert ctrl.flux.psi_f == pytest.approx(plant.psi_f, rel=0.02)


def test_the_flux_estimate_is_frozen_at_standstill() -> None:
    """A rotor held (100 times the inertia: 2 r/min after 50 ms at rated torque) gives the
    voltage no back-EMF: psi_f is the model's to the bit, and the torque 10 % short, as the
    plant's psi_f is 0.9x the model's; the current loop is still exact."""
    plant = replace(MISMATCH.apply(MOTOR), J=100.0 * MOTOR.J)
    ctrl, mb = torque_run(RATED, plant, 10_000, 0.05)
    assert ctrl.flux is not None
    assert ctrl.flux.psi_f == MOTOR.psi_f
    st = mb.plant.state
    assert abs(st.w_m * MOTOR.p) < ctrl.flux.w_e_min
    i_q = park(st.i_alpha, st.i_beta, plant.p * st.theta_m)[1]
    assert 1.5 * plant.p * plant.psi_f * i_q == pytest.approx(0.9 * RATED, rel=0.01)


def test_the_json_reports_the_torque_figures() -> None:
    res = CliRunner().invoke(app, ["run", "--mode", "torque", "--torque-nm", "-5", "--json", "-q"])
    assert res.exit_code == 0, res.output
    out = json.loads(res.stdout)
    assert out["outcome"] == "completed"
    assert set(TORQUE_KEYS) <= set(out["metrics"])
    assert out["metrics"]["torque_error_percent_rated"] < 2.0
    assert out["torque"]["torque_nm"] == -5.0
    assert out["torque"]["rated_nm"] == pytest.approx(RATED)
    keys, _ = documented("run")
    assert {p for p in paths(out) if not any(covered(p, k) for k in keys)} == set()


def test_an_unloaded_shaft_that_runs_away_stops_on_overspeed() -> None:
    args = ["run", "--mode", "torque", "--torque-nm", "20", "--duration", "1", "--json", "-q"]
    res = CliRunner().invoke(app, args)
    assert res.exit_code == 3, res.output
    out = json.loads(res.stdout)
    assert out["outcome"] == "fault"
    assert out["faults"] == ["OVERSPEED"]


TORQUE = ["--mode", "torque", "--torque-nm"]
BAD = [
    ([*TORQUE, "21.5"], ["k_t i_max", "21 N m"]),
    ([*TORQUE, "-30"], ["k_t i_max"]),
    ([*TORQUE, "5", "--i-max", "4"], ["4.2 N m"]),
    ([*TORQUE, "nan"], ["finite"]),
    ([*TORQUE, "inf"], ["finite"]),
    (["--mode", "torque"], ["needs --torque-nm"]),
    (["--torque-nm", "3"], ["--mode torque"]),
    ([*TORQUE, "3", "--speed", "100"], ["--speed"]),
    ([*TORQUE, "3", "--scenario", "speed_step"], ["--scenario"]),
    ([*TORQUE, "3", "--move-turns", "1"], ["--move-turns"]),
    ([*TORQUE, "3", "--duration", "0.01"], ["before the torque steps"]),
]


@pytest.mark.parametrize(("args", "words"), BAD)
def test_bad_torques_are_refused_before_anything_runs(
    channel: tuple[str, can.BusABC], args: list[str], words: list[str]
) -> None:
    name, bus = channel
    refused(CliRunner().invoke(app, ["run", *args, "-i", "virtual", "-c", name]), *words)
    nothing_sent(bus)


LIMITS = "[limits]\ni_max = 20.0\nspeed_max_rpm = 3000.0\n"


def test_the_rated_torque_is_the_motors_not_the_peak() -> None:
    """Table 1: 15 N m at 14.3 A, k_t i_max = 21 N m is the 20 A peak."""
    mf = load_motor_file(ROOT / "examples" / "motors" / "paper_table1.toml")
    assert mf.limits == TABLE_1_LIMITS
    assert mf.motor.k_t * mf.limits.rated_current == pytest.approx(15.015)
    assert parse_motor_file(format_motor_file(mf)) == mf
    without = parse_motor_file(GOOD + LIMITS)
    assert without.limits is not None and without.limits.i_rated is None
    assert without.limits.rated_current == 20.0  # the motor states no rating below its peak


@pytest.mark.parametrize(
    ("value", "words"),
    [
        ("25.0", ["i_rated", "exceeds i_max"]),
        ("0", ["i_rated"]),
        ("-14.3", ["i_rated"]),
        ("nan", ["i_rated"]),
        ("inf", ["i_rated"]),
        ('"14.3 A"', ["i_rated"]),
    ],
)
def test_a_bad_rated_current_is_refused_before_anything_runs(
    tmp_path: Path, channel: tuple[str, can.BusABC], value: str, words: list[str]
) -> None:
    path = tmp_path / "motor.toml"
    path.write_text(GOOD + LIMITS + f"i_rated = {value}\n", encoding="utf-8")
    with pytest.raises(MotorFileError):
        load_motor_file(path)
    name, bus = channel
    args = ["run", "--motor", str(path), *TORQUE, "3", "-i", "virtual", "-c", name]
    refused(CliRunner().invoke(app, args), str(path), "[limits]", *words)
    nothing_sent(bus)


@pytest.mark.parametrize("i_rated", [0.0, -1.0, math.nan, 20.5])
def test_rated_limits_check_the_rated_current(i_rated: float) -> None:
    with pytest.raises(InvalidInput, match="i_rated"):
        RatedLimits(20.0, 3000.0, i_rated)
