"""Position-mode quality on Table 1's motor against the plant's true angle: the bench's move
(targets: settling within 20 ms to 0.001 turn, overshoot at most 0.0005 turn, final error at
most 0.0002 turn), the hold against a load step, the PD comparison, the bench's modes key."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from typer.testing import CliRunner

from cli.bench import modes_json
from cli.main import app
from drive.control import MotorParams, preset
from drive.control.pd_position import ProportionalSpeedLoop
from drive.control.position_control import PositionLoop
from drive.control.rules import POSITION_PER_SPEED
from drive.host.node import _has_eso
from sim_backend.experiments.closed_loop import BenchConfig, run_in_process
from sim_backend.experiments.metrics import HOLD_KEYS, POSITION_KEYS, position_hold
from sim_backend.experiments.mode_bench import ModeBench
from sim_backend.experiments.scenarios import position_hold_scenario, position_move_of
from tests.test_bad_input import refused

MOTOR = MotorParams()
BENCH = ModeBench()  # 10 turns, 2000 r/min, 20,000 r/min/s, 400,000 r/min/s^2
TURN = 2.0 * math.pi


def _move(scheme: str, rate: float, setup: ModeBench = BENCH) -> dict[str, float | bool]:
    sc = setup.move()
    return sc.evaluate(run_in_process(sc, preset(scheme), MOTOR, BenchConfig(T_s=1.0 / rate)))


@pytest.mark.parametrize("scheme", ["baseline", "improved"])
def test_the_move_meets_the_targets_at_10_khz_with_margin(scheme: str) -> None:
    m = _move(scheme, 10_000.0)
    assert m["settling_s"] <= 0.02
    assert m["overshoot_turn"] <= 0.5 * 0.0005  # before: 0.000495 turn (improved)
    assert abs(m["final_error_turn"]) <= 0.5 * 0.0002
    assert m["following_error_max_turn"] < 0.0002  # before: 0.000502 (improved)


# At 2 kHz both schemes meet the targets since the current law takes the back-EMF of the
# accelerating shaft, its prediction that of its own period, and the torque is led by the
# discrete loops' lag (docs/control.md, "Back-EMF of an accelerating shaft", "Position loop").
@pytest.mark.parametrize("scheme", ["baseline", "improved"])
def test_the_move_meets_the_targets_at_2_khz(scheme: str) -> None:
    m = _move(scheme, 2_000.0)
    assert m["settling_s"] <= 0.02
    assert m["overshoot_turn"] <= 0.0005  # before: 0.0050 turn (improved)
    assert abs(m["final_error_turn"]) <= 0.0002
    # before: 0.0061 (improved), 0.0015 (baseline); sensor-noise seeds 1-3 give 0.0014 at most
    assert m["following_error_max_turn"] < {"baseline": 0.002, "improved": 0.001}[scheme]


def test_at_2_khz_the_current_follows_its_reference_under_the_planned_acceleration() -> None:
    """The improved scheme's true current against its reference, lagged by the current loop's
    d + 1 / g periods, at the move's full acceleration (5 ms after its corners): the current
    law's prediction takes the EMF of its own period. Before, the observer took the half
    period of EMF the shared speed left over for a disturbance, and the current fell 0.14 A
    short (of 7 A) accelerating and overshot 0.15 A braking, where ADRC's ESO, fed the
    measured current, could not see it."""
    sc, T_s = BENCH.move(), 1.0 / 2_000.0
    bench = BenchConfig(T_s=T_s)
    source = sc.setpoint_source()
    ctrl = source.controller(MOTOR, bench.encoder, bench.inverter, preset("improved"), T_s)
    lag = (ctrl.config.delay_mode.delay_periods + 1.0 / ctrl.current.gain) * T_s
    run = run_in_process(sc, preset("improved"), MOTOR, bench)
    assert run.true_torque_nm is not None
    error = run.true_torque_nm / MOTOR.k_t - np.interp(run.t - lag, run.t, run.signals["i_q_ref"])
    traj, a_max = source.trajectory(), source.limits.a_max
    a = np.array([traj.at(t - source.start_s).a for t in run.t])
    a_before = np.array([traj.at(t - source.start_s - 0.005).a for t in run.t])
    for sign in (1.0, -1.0):
        phase = (sign * a == a_max) & (sign * a_before == a_max)
        assert phase.sum() > 50
        assert abs(np.mean(error[phase])) < 0.05


def test_hold_metrics_from_an_angle() -> None:
    t = np.arange(0.0, 0.1, 1e-3)
    band = TURN * 0.001
    dev = np.where(t >= 0.02, 3.0 * band * np.exp(-(t - 0.02) / 0.01), 0.0)
    m = position_hold(t, 1.0 - dev, 1.0, 0.02)
    assert m["deviation_peak_mrad"] == pytest.approx(3e3 * band)
    # Back within the band when 3 exp(-x / 10 ms) <= 1: x = 10 ms ln 3, on the next sample.
    assert m["recovery_s"] == pytest.approx(math.ceil(10 * math.log(3.0)) * 1e-3, abs=1e-9)
    assert math.isnan(position_hold(t, 1.0 - 3.0 * band + 0.0 * t, 1.0, 0.02)["recovery_s"])
    assert position_hold(t, 1.0 + 0.0 * t, 1.0, 0.02) == {
        "deviation_peak_mrad": 0.0,
        "recovery_s": 0.0,
    }
    assert all(math.isnan(v) for v in position_hold(t, t, 1.0, 0.5).values())


@pytest.mark.parametrize(
    ("rate", "peak", "recovery"), [(10_000.0, 25.0, 0.03), (2_000.0, 250, 0.2)]
)
def test_a_held_position_recovers_from_a_5_nm_load_step(
    rate: float, peak: float, recovery: float
) -> None:
    sc = BENCH.hold()
    for scheme in ("baseline", "improved"):
        run = run_in_process(sc, preset(scheme), MOTOR, BenchConfig(T_s=1.0 / rate))
        m = sc.evaluate(run)
        assert set(HOLD_KEYS) <= set(m)
        # The peak is where the true angle is furthest off, and it comes back.
        assert run.true_theta_m is not None
        on = run.t >= sc.events[1]
        assert m["deviation_peak_mrad"] == pytest.approx(1e3 * np.max(np.abs(run.true_theta_m[on])))
        assert 1.0 < m["deviation_peak_mrad"] < peak
        assert 0.0 < m["recovery_s"] < recovery
        assert abs(m["final_error_turn"]) < 0.0002  # held before the load came


def test_the_plain_pd_does_not_recover_from_a_load() -> None:
    """The comparison's point: no integral action, a steady deviation tau / (J alpha_s k_p)
    outside the band."""
    sc = ModeBench(pd=True).hold()
    ctrl = sc.setpoint_source().controller(
        MOTOR, BenchConfig().encoder, BenchConfig().inverter, preset("baseline"), 1e-4
    )
    loop = ctrl.outer_loop
    assert isinstance(loop, PositionLoop) and isinstance(loop.speed_loop, ProportionalSpeedLoop)
    m = sc.evaluate(run_in_process(sc, preset("baseline"), MOTOR, BenchConfig()))
    alpha_s = loop.tuning.k_p / POSITION_PER_SPEED
    steady = 5.0 / (MOTOR.J * alpha_s * loop.tuning.k_p)
    assert math.isnan(m["recovery_s"])
    assert m["deviation_peak_mrad"] > 1e3 * steady


def test_the_host_estimates_the_load_under_a_position_loop_over_adrc() -> None:
    move = position_move_of(1.0, 1000.0, 10_000.0)
    enc, inv = BenchConfig().encoder, BenchConfig().inverter
    for scheme, eso in (("improved", True), ("baseline", False)):
        ctrl = move.controller(MOTOR, enc, inv, preset(scheme), 1e-4)
        assert _has_eso(ctrl) is eso
        assert _has_eso(ctrl.with_config(preset(scheme))) is eso


def test_a_load_step_is_refused_where_it_cannot_be_held() -> None:
    move = position_move_of(1.0, 1000.0, 10_000.0)
    for load in (0.0, math.nan, 1e9):
        with pytest.raises(ValueError):
            position_hold_scenario(move, load)
    for args in (
        ["--load-step-nm", "5"],
        ["--mode", "torque", "--torque-nm", "1", "--load-step-nm", "5"],
    ):
        refused(CliRunner().invoke(app, ["run", *args, "-q"]), "--load-step-nm")


def test_drive_run_reports_the_hold() -> None:
    res = CliRunner().invoke(
        app,
        [
            "run",
            *("--mode", "position", "--move-turns", "0.5", "--v-max-rpm", "1000"),
            *("--a-max-rpm-s", "20000", "--load-step-nm", "-5", "--json", "-q"),
        ],
    )
    assert res.exit_code == 0, res.output
    out = json.loads(res.stdout)
    assert set(HOLD_KEYS) | set(POSITION_KEYS) <= set(out["metrics"])
    assert out["move"]["load_step_nm"] == -5.0
    assert out["move"]["load_on_s"] == pytest.approx(out["move"]["end_s"] + 0.05)
    assert 1.0 < out["metrics"]["deviation_peak_mrad"] < 25.0
    assert 0.0 < out["metrics"]["recovery_s"] < 0.03


def test_the_bench_modes_key() -> None:
    fast = ModeBench(turns=1.0, torque_fractions=(0.5,), rates_hz=(10_000.0, 2_000.0))
    out = modes_json(fast)
    assert set(out) == {"setup", "baseline", "improved"}
    assert out["setup"]["move"]["turns"] == 1.0
    assert out["setup"]["rated_torque_nm"] == pytest.approx(MOTOR.k_t * 14.3)  # 15 N m
    for scheme in ("baseline", "improved"):
        assert set(out[scheme]) == {"10000", "2000"}
        for figures in out[scheme].values():
            assert set(figures) == {"position_move", "position_hold", "torque"}
            assert set(figures["position_move"]) == set(POSITION_KEYS)
            assert set(figures["position_hold"]) == set(HOLD_KEYS)
            assert set(figures["torque"]) == {"error_percent_rated", "rise_s"}
            assert figures["position_hold"]["deviation_peak_mrad"] > 1.0
            assert math.isfinite(figures["torque"]["error_percent_rated"])
    res = CliRunner().invoke(
        app,
        [
            "bench",
            "control",
            "--json",
            "-s",
            "speed_step",
            "--controller",
            "baseline",
            "--no-margins",
            "--no-limit-cycle-lowl",
            "--no-thermal",
        ],
    )
    assert res.exit_code == 0, res.output
    bench = json.loads(res.stdout)
    assert {"scenarios", "motor", "controllers", "path", "modes"} <= set(bench)
    assert set(bench["modes"]["improved"]["2000"]) == {"position_move", "position_hold", "torque"}
    res = CliRunner().invoke(
        app,
        [
            "bench",
            "control",
            "--json",
            "-s",
            "speed_step",
            "--controller",
            "baseline",
            "--no-modes",
            "--no-margins",
            "--no-limit-cycle-lowl",
            "--no-thermal",
        ],
    )
    assert "modes" not in json.loads(res.stdout)
