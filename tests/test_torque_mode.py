"""Torque mode: a torque step judged on the plant's true torque (eq. 2 from its true current)
in both schemes at 10 and 2 kHz; `drive run --mode torque` refuses bad torques (exit 2, one
line, nothing on the bus), and an unloaded shaft that runs away stops on OVERSPEED."""

from __future__ import annotations

import json
import math

import can
import numpy as np
import pytest
from typer.testing import CliRunner

from cli.main import app
from drive.control import MotorParams, Setpoint, SetpointKind, TorqueProfile, preset
from sim_backend.experiments.bus_run import run_lockstep
from sim_backend.experiments.closed_loop import BenchConfig
from sim_backend.experiments.metrics import TORQUE_KEYS
from sim_backend.experiments.scenarios import TorqueStep, torque_step_scenario
from tests.test_bad_input import nothing_sent, refused
from tests.test_json_schema import covered, documented, paths

MOTOR = MotorParams()
RATED = MOTOR.k_t * preset("baseline").limits.i_q_max  # Table 1: 1.05 N m/A x 20 A
ERROR_MAX = {  # % of rated torque, a 50 % step; measured 0.70, 0.10, 4.9, 1.5
    ("baseline", 10_000): 2.0,
    ("improved", 10_000): 2.0,
    ("baseline", 2_000): 7.5,  # a P current loop: no integral action against the rising EMF
    ("improved", 2_000): 2.5,
}
RISE_MAX = {10_000: 3e-3, 2_000: 0.02}  # s; measured 1.6-1.7 ms and 10-14 ms


def test_torque_profile_is_the_current_loop_alone() -> None:
    src = TorqueProfile(lambda t: 2.0 * t)
    cfg = preset("improved")
    ctrl = src.controller(MOTOR, BenchConfig().encoder, BenchConfig().inverter, cfg, 1e-4)
    assert ctrl.outer_loop.kind is SetpointKind.TORQUE
    assert src.setpoints(ctrl)(3.0) == Setpoint.torque(6.0)


@pytest.mark.parametrize(("controller", "rate"), list(ERROR_MAX))
def test_a_torque_step_on_the_true_shaft(controller: str, rate: int) -> None:
    tau = 0.5 * RATED
    step = TorqueStep(tau, RATED)
    sc = torque_step_scenario(step)
    tr = run_lockstep(sc, preset(controller), MOTOR, BenchConfig(T_s=1.0 / rate)).trace
    m = sc.evaluate(tr)
    print(controller, rate, m)
    assert m["torque_error_percent_rated"] < ERROR_MAX[controller, rate]
    # The current cannot rise faster than the DC link's phase voltage over L allows.
    rise_min = 0.9 * MOTOR.L_q * (tau / MOTOR.k_t) / (BenchConfig().inverter.u_dc / math.sqrt(3))
    assert rise_min < m["torque_rise_s"] < RISE_MAX[rate]
    # The true torque is the one that turned the shaft: J dw/dt = tau - B w, integrated.
    assert tr.true_torque_nm is not None and tr.true_speed_rpm is not None
    w = tr.true_speed_rpm * math.pi / 30.0
    k = tr.t >= step.start_s
    gained = float(np.sum(tr.true_torque_nm[k][:-1] - MOTOR.B * w[k][:-1]) / rate / MOTOR.J)
    assert gained == pytest.approx(w[k][-1] - w[k][0], rel=0.02)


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
