"""Velocity mode with planned ramps: the reference within its limits, the plant's true speed
following it (both schemes, 10 and 2 kHz), the speed following-error limit, speed_ramp scenario
files, bad inputs refused (exit 2, one line, nothing on the bus)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import can
import numpy as np
import pytest
from typer.testing import CliRunner

from can_protocol.errors import InvalidInput
from can_protocol.values import State
from cli.main import app
from drive.control import (
    FOLLOWING_ERROR,
    AdrcSpeedController,
    MotorParams,
    PiSpeedController,
    Scheme,
    Setpoint,
    SpeedGuard,
    preset,
    rpm_to_rad_s,
)
from drive.control.params import EncoderParams, InverterParams
from drive.control.position_control import torque_lag_s
from drive.control.tuning import CurrentLimits, PiSpeedTuning
from drive.files import Profile
from sim_backend.experiments.bus_run import run_lockstep
from sim_backend.experiments.closed_loop import BenchConfig
from sim_backend.experiments.metrics import SPEED_CHANGE_KEYS
from sim_backend.experiments.scenarios import (
    load_scenario_file,
    speed_ramp_scenario,
    speed_ramps_of,
)
from tests.test_bad_input import nothing_sent, refused
from tests.test_json_schema import covered, documented, paths

MOTOR = MotorParams()
A_MAX_RPM_S = 20_000.0
J_MAX_RPM_S2 = 2e6
STEPS = Profile.steps([(0.0, 0.0), (0.02, 1000.0), (0.2, -500.0)])


@pytest.mark.parametrize("j_max", [None, J_MAX_RPM_S2])
def test_the_planned_reference_keeps_to_a_max_and_j_max(j_max: float | None) -> None:
    ramps = speed_ramps_of(STEPS, A_MAX_RPM_S, j_max)
    dt = 1e-5
    t = np.arange(0.0, 0.35, dt)
    v = np.array([ramps.reference(float(x)).v for x in t])
    a = np.array([ramps.reference(float(x)).a for x in t])
    a_max = rpm_to_rad_s(A_MAX_RPM_S)
    assert np.max(np.abs(np.diff(v) / dt)) <= a_max * (1.0 + 1e-9)
    assert np.max(np.abs(a)) <= a_max * (1.0 + 1e-12)
    if j_max is not None:
        assert np.max(np.abs(np.diff(a) / dt)) <= rpm_to_rad_s(j_max) * (1.0 + 1e-6)
    # Each change ends exactly on its speed, and holds it.
    for end, target in zip(ramps.ends_s(), (1000.0, -500.0), strict=True):
        assert ramps.reference(end).v == pytest.approx(rpm_to_rad_s(target), abs=1e-9)
    assert ramps.reference(0.34).v == pytest.approx(rpm_to_rad_s(-500.0), abs=1e-9)


@pytest.mark.parametrize("scheme", [Scheme.BASELINE, Scheme.IMPROVED])
def test_the_torque_fed_forward_is_j_a_and_b_w_but_under_the_eso(scheme: Scheme) -> None:
    ramps = speed_ramps_of(STEPS, A_MAX_RPM_S)
    ctrl = ramps.controller(MOTOR, EncoderParams(), InverterParams(), preset(scheme), 1e-4)
    sp = ramps.setpoints(ctrl)(0.05)  # mid-ramp: a = a_max
    ref = ramps.reference(0.05 + torque_lag_s(ctrl))  # ahead by the torque's lag
    b = MOTOR.B if scheme is Scheme.BASELINE else 0.0  # ADRC's ESO takes B w for its own
    assert sp.kind == "speed"
    assert sp.tau == pytest.approx(MOTOR.J * ref.a + b * ref.v, rel=1e-3)
    assert sp.w_m < ramps.reference(0.05).v  # the estimator's lag under the ramp taken off


def test_without_a_ramp_or_a_limit_velocity_mode_is_todays() -> None:
    sc = load_scenario_file(Path("examples/scenarios/load_step_1000.toml"))
    ctrl = sc.setpoint_source().controller(
        MOTOR, EncoderParams(), InverterParams(), preset("improved"), 1e-4
    )
    assert type(ctrl.outer_loop) is AdrcSpeedController  # no guard, no other weighting


def _ramp_run(controller: str, rate: float, j_max: float | None) -> tuple[dict, object]:
    steps = Profile.steps([(0.0, 0.0), (0.02, 1000.0)])
    sc = speed_ramp_scenario(speed_ramps_of(steps, A_MAX_RPM_S, j_max), steps)
    res = run_lockstep(sc, preset(controller), MOTOR, BenchConfig(T_s=1.0 / rate))
    return sc.speed_changes(res.trace)[0], res


@pytest.mark.parametrize("j_max", [None, J_MAX_RPM_S2])
@pytest.mark.parametrize("rate", [10_000.0, 2_000.0])
@pytest.mark.parametrize("controller", ["baseline", "improved"])
def test_the_true_speed_follows_the_ramp(controller: str, rate: float, j_max: float | None) -> None:
    """0 -> 1000 r/min at 20,000 r/min/s on Table 1's motor, judged on the plant's true speed:
    following error at most 4 % of the change (rms 2 %), overshoot at most 3 %, settled within
    2 r/min before the run's 0.1 s after the ramp is over."""
    change, res = _ramp_run(controller, rate, j_max)
    print(f"\n{controller} at {rate:g} Hz, j_max {j_max}: {change}")
    assert res.host.host_fault is None and res.host.faults == []  # type: ignore[attr-defined]
    assert change["following_error_max_true_rpm"] <= 40.0
    assert change["following_error_rms_true_rpm"] <= 20.0
    assert change["overshoot_true_rpm"] <= 30.0
    assert change["settling_true_s"] < 0.08


def test_speed_guard_latches_beyond_its_limit_and_resets() -> None:
    pi = PiSpeedController(MOTOR, PiSpeedTuning(kp=0.01, ki=0.1), CurrentLimits(), 1e-4)
    guard = SpeedGuard(pi, rpm_to_rad_s(100.0))
    guard.reset(0.0)
    for w_rpm, latched in ((50.0, False), (150.0, True), (0.0, True)):
        sp = Setpoint.speed(rpm_to_rad_s(w_rpm))
        cmd = guard.compute(sp, 0.0, 0.0)
        guard.update(sp, 0.0, 0.0, cmd, cmd.i_q_ref, cmd.i_q_ref)
        assert (guard.fault is not None) is latched
    assert guard.fault is not None and guard.fault.startswith(FOLLOWING_ERROR)
    guard.reset(0.0)
    assert guard.fault is None
    with pytest.raises(InvalidInput, match="following-error"):
        SpeedGuard(pi, math.nan)


OVERLOAD = """kind = "speed_ramp"
duration = 0.3
[speed_ref_rpm]
points = [[0.0, 0.0], [0.02, 1000.0]]
[ramp]
a_max_rpm_s = 20000.0
following_error_max_rpm = 100.0
[tau_load]            # twice what the current limit gives: the shaft stalls
points = [[0.0, 0.0], [0.15, 40.0]]
"""


@pytest.mark.parametrize("controller", ["baseline", "improved"])
def test_an_overloaded_shaft_latches_following_error(tmp_path: Path, controller: str) -> None:
    path = tmp_path / "overload.toml"
    path.write_text(OVERLOAD, encoding="utf-8")
    sc = load_scenario_file(path)
    res = run_lockstep(sc, preset(controller), MOTOR, BenchConfig())
    host = res.host
    assert host.host_fault is not None and host.host_fault.startswith(FOLLOWING_ERROR)
    assert FOLLOWING_ERROR in host.faults
    assert host.final_state in (State.SWITCH_ON_DISABLED, State.READY_TO_SWITCH_ON)
    # The ramp itself ran clean: the trip came with the load, and the drive stopped then.
    t = res.trace.t
    assert t[-1] < 0.2
    assert np.all(np.abs(res.trace.true_speed_rpm[t < 0.15] - 1000.0)[t[t < 0.15] > 0.1] < 20.0)


def test_the_following_error_trip_exits_3_with_one_line(tmp_path: Path) -> None:
    path = tmp_path / "overload.toml"
    path.write_text(OVERLOAD, encoding="utf-8")
    res = CliRunner().invoke(app, ["run", "--scenario", str(path), "--json", "-q"])
    assert res.exit_code == 3, res.output
    out = json.loads(res.stdout)
    assert out["outcome"] == "fault" and out["faults"] == ["FOLLOWING_ERROR"]
    assert out["host_fault"].startswith("FOLLOWING_ERROR: speed following error")
    assert out["ecu"]["fault"] == "NONE"  # the host's fault: the ECU was only switched off
    assert out["ramp"]["following_error_max_rpm"] == 100.0
    errors = [line for line in res.stderr.splitlines() if line.startswith("error:")]
    assert len(errors) == 1 and "FOLLOWING_ERROR" in errors[0]


def test_a_ramp_from_the_command_line_reports_each_change() -> None:
    args = ["--mode", "velocity", "--speed", "800", "--a-max-rpm-s", "20000"]
    res = CliRunner().invoke(app, ["run", *args, "--j-max-rpm-s2", "2e6", "--json", "-q"])
    assert res.exit_code == 0, res.output
    out = json.loads(res.stdout)
    assert out["outcome"] == "completed" and out["scenario"] == "speed_ramp"
    (change,) = out["speed_changes"]
    assert (change["from_rpm"], change["to_rpm"]) == (0.0, 800.0)
    assert set(SPEED_CHANGE_KEYS) <= set(change) and set(SPEED_CHANGE_KEYS) <= set(out["metrics"])
    assert change["following_error_max_true_rpm"] < 20.0
    assert out["ramp"] == {
        "a_max_rpm_s": 20000.0,
        "j_max_rpm_s2": 2e6,
        "following_error_max_rpm": None,
    }
    keys, _ = documented("run")
    assert {p for p in paths(out) if not any(covered(p, k) for k in keys)} == set()


def test_a_speed_ramp_scenario_file_runs_every_change() -> None:
    path = "examples/scenarios/speed_ramp.toml"
    res = CliRunner().invoke(app, ["run", "--scenario", path, "--json", "-q"])
    assert res.exit_code == 0, res.output
    out = json.loads(res.stdout)
    changes = out["speed_changes"]
    assert [(c["from_rpm"], c["to_rpm"]) for c in changes] == [(0.0, 1500.0), (1500.0, -500.0)]
    for c in changes:
        assert c["following_error_max_true_rpm"] < 30.0 and c["settling_true_s"] < 0.05


SPEED = ["--mode", "velocity", "--speed", "1000"]
BAD = [
    ([*SPEED, "--a-max-rpm-s", "5e6"], ["A", "current limit"]),
    ([*SPEED, "--a-max-rpm-s", "nan"], ["a_max"]),
    ([*SPEED, "--a-max-rpm-s", "-3"], ["a_max"]),
    ([*SPEED, "--a-max-rpm-s", "20000", "--j-max-rpm-s2", "0"], ["j_max"]),
    (["--mode", "velocity", "--speed", "9000", "--a-max-rpm-s", "2e4"], ["v_max", "r/min"]),
    (["--a-max-rpm-s", "20000"], ["--a-max-rpm-s", "--speed"]),
    ([*SPEED, "--j-max-rpm-s2", "2e6"], ["--j-max-rpm-s2", "--a-max-rpm-s"]),
    ([*SPEED, "--a-max-rpm-s", "2e4", "--duration", "0.05"], ["--duration", "ramp"]),
    ([*SPEED, "--following-error-max-rpm", "0"], ["following-error"]),
    ([*SPEED, "--following-error-max-rpm", "-inf"], ["following-error"]),
    ([*SPEED, "--v-max-rpm", "1000"], ["--v-max-rpm", "--mode position"]),
    (
        [
            "--mode",
            "position",
            "--move-turns",
            "1",
            "--v-max-rpm",
            "1000",
            "--a-max-rpm-s",
            "2e4",
            "--following-error-max-rpm",
            "50",
        ],
        ["--following-error-max-rpm", "--mode velocity"],
    ),
    (["--mode", "torque", "--torque-nm", "2", "--a-max-rpm-s", "2e4"], ["--a-max-rpm-s"]),
]


@pytest.mark.parametrize(("args", "words"), BAD)
def test_bad_ramps_are_refused_before_anything_runs(
    channel: tuple[str, can.BusABC], args: list[str], words: list[str]
) -> None:
    name, bus = channel
    refused(CliRunner().invoke(app, ["run", *args, "-i", "virtual", "-c", name]), *words)
    nothing_sent(bus)


RAMP_FILE = """kind = "speed_ramp"
duration = 0.3
[speed_ref_rpm]
points = [[0.0, 0.0], [0.02, 1000.0]]
[ramp]
a_max_rpm_s = 20000.0
"""
BAD_FILES = [
    (RAMP_FILE + "foo = 1\n", ["[ramp]", "foo"]),
    (RAMP_FILE.replace("a_max_rpm_s", "a_max"), ["[ramp]", "a_max"]),
    (RAMP_FILE.replace("a_max_rpm_s = 20000.0", 'a_max_rpm_s = "fast"'), ["a_max_rpm_s", "number"]),
    (RAMP_FILE.replace("[ramp]\na_max_rpm_s = 20000.0\n", ""), ["[ramp]"]),
    (RAMP_FILE.replace('"speed_ramp"', '"ripple"'), ["[ramp]", "speed_ramp"]),
    (RAMP_FILE.replace("duration = 0.3", "duration = 0.3\nevents = [0.02]"), ["events"]),
    (RAMP_FILE.replace("[0.02, 1000.0]]", "[0.02, 1000.0]]\nramp = true"), ["steps"]),
    (RAMP_FILE.replace("[0.02, 1000.0]]", "[0.02, 1000.0], [0.03, 0.0]]"), ["begins before"]),
    (RAMP_FILE.replace("duration = 0.3", "duration = 0.05"), ["duration"]),
    (RAMP_FILE.replace("[0.02, 1000.0]]", "[0.02, 0.0]]"), ["speed change"]),
    (RAMP_FILE + "following_error_max_rpm = 0\n", ["following-error"]),
    (RAMP_FILE.replace("20000.0", "5e6"), ["A", "current limit"]),
    (
        'kind = "ripple"\nduration = 0.3\n[speed_ref_rpm]\npoints = [[0.0, 100.0]]\n'
        "[move]\nturns = 1\n",
        ["[move]", "position_move"],
    ),
]


def test_two_axes_in_different_modes_on_their_true_signals() -> None:
    """examples/axes/modes.toml: node 1 a 5-turn move (position), node 2 a ramp to 900 r/min
    (velocity), on one bus; each judged on its plant's true angle or speed."""
    res = CliRunner().invoke(app, ["run", "--axes", "examples/axes/modes.toml", "--json", "-q"])
    assert res.exit_code == 0, res.output
    out = json.loads(res.stdout)
    one, two = out["axes"]
    assert (one["node"], one["scenario"], two["node"], two["scenario"]) == (
        1,
        "position_move",
        2,
        "speed_ramp",
    )
    assert one["outcome"] == two["outcome"] == "completed"
    assert one["move"]["turns"] == 5.0 and "speed_changes" not in one
    assert abs(one["metrics"]["final_error_turn"]) < 0.001
    assert one["metrics"]["following_error_max_turn"] < 0.01
    (change,) = two["speed_changes"]
    assert change["to_rpm"] == 900.0 and "move" not in two
    assert change["following_error_max_true_rpm"] < 10.0
    assert change["settling_true_s"] < 0.05
    keys, _ = documented("run")
    assert {p for p in paths(out) if not any(covered(p, k) for k in keys)} == set()


AXES_FILE = """[axes.1]
motor = "{motor}"
mode = "position"
move_turns = 1.0
v_max_rpm = 1000.0
a_max_rpm_s = 20000.0

[axes.2]
motor = "{motor}"
speed_rpm = 500
"""
BAD_AXES = [
    ('mode = "position"', 'mode = "servo"', ["[axes.1] mode", "servo"]),
    ("move_turns = 1.0", 'move_turns = "one"', ["[axes.1] move_turns", "number"]),
    ("speed_rpm = 500", "speed_rpm = 500\nmove_turns = 2.0", ["--move-turns", "--mode position"]),
    ("speed_rpm = 500", "speed_rpm = 500\na_max_rpm_s = 5e6", ["current limit"]),
    ("speed_rpm = 500", "speed_rpm = 500\nramp_rpm_s = 10.0", ["ramp_rpm_s"]),
    ("move_turns = 1.0", "move_turns = 1.0\nspeed_rpm = 100", ["--speed"]),
]


@pytest.mark.parametrize(("old", "new", "words"), BAD_AXES)
def test_bad_axis_modes_are_refused(
    tmp_path: Path, channel: tuple[str, can.BusABC], old: str, new: str, words: list[str]
) -> None:
    name, bus = channel
    motor = Path("examples/axes/joint1.toml").resolve()
    path = tmp_path / "axes.toml"
    path.write_text(AXES_FILE.format(motor=motor).replace(old, new, 1), encoding="utf-8")
    args = ["run", "--axes", str(path), "--speed", "100", "-i", "virtual", "-c", name]
    refused(CliRunner().invoke(app, args), *words)
    nothing_sent(bus)


def test_a_sweep_runs_a_speed_ramp_file() -> None:
    path = "examples/scenarios/speed_ramp.toml"
    args = ["sweep", "--scenario", path, "-p", "J=1.2", "--controller", "improved", "--local"]
    res = CliRunner().invoke(app, [*args, "--json"])
    assert res.exit_code == 0, res.output
    (point,) = json.loads(res.stdout)["points"]
    assert point["metrics"]["completed"] and point["metrics"]["stable"]
    assert set(SPEED_CHANGE_KEYS) <= set(point["metrics"])
    assert point["metrics"]["following_error_max_true_rpm"] < 30.0


def test_the_limit_holds_on_a_speed_profile_too() -> None:
    """Without a ramp: the load step's dip (about 35 r/min on the true speed) trips a 5 r/min
    limit and stays within a 60 r/min one."""
    args = ["run", "--scenario", "load_step", "--json", "-q", "--following-error-max-rpm"]
    tripped = CliRunner().invoke(app, [*args, "5"])
    assert tripped.exit_code == 3, tripped.output
    assert json.loads(tripped.stdout)["host_fault"].startswith(FOLLOWING_ERROR)
    held = CliRunner().invoke(app, [*args, "60"])
    assert held.exit_code == 0, held.output
    assert json.loads(held.stdout)["faults"] == []


TORQUE_FILE = """name = "step10"
kind = "torque_step"
duration = 0.07
events = [0.02]
[torque]
torque_nm = 10.0
"""


def test_a_scenario_file_gives_a_torque_step(tmp_path: Path) -> None:
    """The file's step runs as `--mode torque --torque-nm` does, bound to the motor's rated
    torque: the same figures from the plant's true torque."""
    path = tmp_path / "torque.toml"
    path.write_text(TORQUE_FILE, encoding="utf-8")
    res = CliRunner().invoke(app, ["run", "--scenario", str(path), "--json", "-q"])
    assert res.exit_code == 0, res.output
    out = json.loads(res.stdout)
    args = ["run", "--mode", "torque", "--torque-nm", "10", "--duration", "0.07", "--json", "-q"]
    flags = json.loads(CliRunner().invoke(app, args).stdout)
    assert out["scenario"] == "step10"
    assert out["torque"] == flags["torque"]
    assert out["metrics"] == flags["metrics"]
    assert out["metrics"]["torque_error_percent_rated"] < 2.0


BAD_TORQUE_FILES = [
    (TORQUE_FILE.replace("[torque]\ntorque_nm = 10.0\n", ""), ["torque"]),
    (TORQUE_FILE.replace("torque_nm = 10.0", "torque_nm = 50.0"), ["torque_nm", "k_t i_max"]),
    (TORQUE_FILE.replace("torque_nm = 10.0", "tau = 1.0"), ["[torque]", "tau"]),
    (TORQUE_FILE.replace("torque_nm = 10.0", 'torque_nm = "ten"'), ["torque_nm", "number"]),
    (TORQUE_FILE.replace('"torque_step"', '"ripple"'), ["[torque]", "torque_step"]),
]


@pytest.mark.parametrize(("text", "words"), BAD_FILES + BAD_TORQUE_FILES)
def test_bad_ramp_and_torque_files_are_refused_naming_the_key(
    tmp_path: Path, channel: tuple[str, can.BusABC], text: str, words: list[str]
) -> None:
    name, bus = channel
    path = tmp_path / "bad.toml"
    path.write_text(text, encoding="utf-8")
    args = ["run", "--scenario", str(path), "-i", "virtual", "-c", name]
    refused(CliRunner().invoke(app, args), *words)
    nothing_sent(bus)


def test_a_torque_file_takes_no_mode_option_and_no_sweep(tmp_path: Path) -> None:
    path = tmp_path / "torque.toml"
    path.write_text(TORQUE_FILE, encoding="utf-8")
    runner = CliRunner()
    for extra in (["--a-max-rpm-s", "2e4"], ["--following-error-max-rpm", "5"]):
        res = runner.invoke(app, ["run", "--scenario", str(path), *extra])
        refused(res, extra[0], "the scenario file gives the torque")
    sweep = ["sweep", "--scenario", str(path), "-p", "J=1.0", "--local"]
    refused(runner.invoke(app, sweep), "torque step")
