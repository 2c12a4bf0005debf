"""The position loop: multi-turn count, its rule, the following-error fault, and moves against
the plant's true shaft angle."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from can_protocol.values import State
from drive.control import (
    FOLLOWING_ERROR,
    MotorParams,
    PiSpeedController,
    PositionLoop,
    PositionTuning,
    Setpoint,
    preset,
)
from drive.control.position_control import speed_bandwidth
from drive.control.rules import POSITION_PER_SPEED, position_gain
from drive.control.tuning import CurrentLimits, PiSpeedTuning
from sim_backend.experiments.bus_run import run_lockstep
from sim_backend.experiments.closed_loop import BenchConfig
from sim_backend.experiments.scenarios import position_move_of, position_move_scenario

TURN = 2.0 * math.pi
MOTOR = MotorParams()


def _loop(counts: int, fe_max: float = 1e9) -> PositionLoop:
    pi = PiSpeedController(MOTOR, PiSpeedTuning(kp=0.01, ki=0.1), CurrentLimits(), 1e-4)
    return PositionLoop(
        pi, counts, PositionTuning(k_p=50.0, following_error_max=fe_max, speed_max=1e3)
    )


def _period(loop: PositionLoop, count: int, counts: int, sp: Setpoint) -> None:
    theta = count % counts * (TURN / counts)  # what DriveController passes: within a turn
    cmd = loop.compute(sp, theta, 0.0)
    loop.update(sp, theta, 0.0, cmd, cmd.i_q_ref, cmd.i_q_ref)


@pytest.mark.parametrize("direction", [1, -1])
def test_a_2_20_count_encoder_over_10000_turns_keeps_one_count(direction: int) -> None:
    n = 2**20
    loop = _loop(n)
    loop.reset(0.0)
    step = direction * (n // 3 + 7)  # under half a turn a period
    total = 0
    start = 12345
    sp = Setpoint.position(0.0)
    _period(loop, start, n, sp)
    while abs(total) < 10_000 * n:
        total += step
        _period(loop, start + total, n, sp)
    assert loop.count == total  # integer: no count lost or gained
    # One count further is one count of angle, at 10,000 turns as at the start.
    before = loop.theta_m
    _period(loop, start + total + direction, n, sp)
    assert loop.theta_m - before == pytest.approx(direction * TURN / n, rel=1e-6)
    assert abs(loop.theta_m) > 10_000 * TURN


def test_following_error_beyond_the_limit_latches() -> None:
    n = 16384
    loop = _loop(n, fe_max=0.1)
    loop.reset(0.0)
    _period(loop, 0, n, Setpoint.position(0.05))
    assert loop.fault is None
    _period(loop, 0, n, Setpoint.position(0.2))
    assert loop.fault is not None and loop.fault.startswith(FOLLOWING_ERROR)
    _period(loop, 0, n, Setpoint.position(0.0))
    assert loop.fault is not None  # latched: only a reset clears it
    loop.reset(0.0)
    assert loop.fault is None


def test_position_gain_follows_the_speed_loop_rule() -> None:
    move = position_move_of(1.0, 1000.0, 10_000.0)
    for name in ("baseline", "improved"):
        for rate in (10_000.0, 2_000.0):
            ctrl = move.controller(
                MOTOR, BenchConfig().encoder, BenchConfig().inverter, preset(name), 1 / rate
            )
            loop = ctrl.outer_loop
            assert isinstance(loop, PositionLoop)
            alpha_s = speed_bandwidth(ctrl.config, MOTOR)
            assert loop.tuning.k_p == position_gain(alpha_s) == POSITION_PER_SPEED * alpha_s
            assert alpha_s == ctrl.config.rule.speed  # type: ignore[union-attr]


def _move_run(controller: str, rate: float, **kw: float) -> tuple[dict[str, float | bool], object]:
    move = position_move_of(10.0, 2000.0, 20_000.0, 400_000.0, **kw)
    sc = position_move_scenario(move)
    res = run_lockstep(sc, preset(controller), MOTOR, BenchConfig(T_s=1.0 / rate))
    return sc.evaluate(res.trace), res


@pytest.mark.parametrize("rate", [10_000.0, 2_000.0])
@pytest.mark.parametrize("controller", ["baseline", "improved"])
def test_ten_turn_s_curve_move_against_the_true_shaft(controller: str, rate: float) -> None:
    """The bench's move on Table 1's motor: the figures are reported; what must hold
    physically is asserted with margin (arrives, no runaway, the error bounded)."""
    m, res = _move_run(controller, rate)
    print(f"\n{controller} at {rate:g} Hz: {m}")
    assert res.host.host_fault is None and res.host.faults == []  # type: ignore[attr-defined]
    assert abs(m["final_error_turn"]) < 0.005
    assert m["following_error_max_turn"] < 0.05
    assert m["overshoot_turn"] < 0.05
    trace = res.trace  # type: ignore[attr-defined]
    assert np.nanmax(np.abs(trace.true_speed_rpm)) < 1.2 * 2000.0
    assert abs(trace.true_theta_m[-1] / TURN - 10.0) < 0.005


def test_a_following_error_beyond_its_limit_stops_the_drive() -> None:
    m, res = _move_run("improved", 10_000.0, following_error_max_turns=1e-5)
    host = res.host  # type: ignore[attr-defined]
    assert host.host_fault is not None and host.host_fault.startswith(FOLLOWING_ERROR)
    assert FOLLOWING_ERROR in host.faults
    assert host.final_state in (State.SWITCH_ON_DISABLED, State.READY_TO_SWITCH_ON)
    # Stopped early: the shaft never got near the target.
    assert not res.trace.true_theta_m[-1] > 9.0 * TURN  # type: ignore[attr-defined]
    del m


def test_move_scenario_refuses_bad_moves() -> None:
    from can_protocol.errors import InvalidInput

    for args in ((math.nan, 2000.0, 20_000.0), (10.0, 0.0, 20_000.0), (10.0, 2000.0, -1.0)):
        with pytest.raises(InvalidInput):
            position_move_of(*args)
    with pytest.raises(InvalidInput, match="following-error"):
        position_move_of(1.0, 1.0, 1.0, following_error_max_turns=0.0)
    move = position_move_of(1.0, 1000.0, 10_000.0)
    with pytest.raises(InvalidInput, match="start at the event"):
        replace(position_move_scenario(move), events=(0.5,))


def test_a_move_runs_in_process_and_in_a_sweep_point() -> None:
    """The in-process reference and a sweep's point run the move in position mode too (not
    the scenario's speed reference of 0): the shaft arrives, and a sweep calls it stable."""
    from sim_backend.experiments.closed_loop import run_in_process
    from sim_backend.experiments.metrics import POSITION_KEYS
    from sim_backend.experiments.sweep import run_point

    sc = position_move_scenario(position_move_of(2.0, 1000.0, 20_000.0))
    m = sc.evaluate(run_in_process(sc, preset("baseline"), MOTOR))
    assert abs(m["final_error_turn"]) < 0.005
    point = run_point(sc, {"L": 1.5}, "baseline")
    assert set(POSITION_KEYS) <= set(point.metrics)
    assert point.metrics["stable"] is True
    assert abs(point.metrics["final_error_turn"]) < 0.005


def test_under_adrc_the_torque_feedforward_takes_back_what_the_eso_sees() -> None:
    """With an observer lag the friction goes forward as its change over the lag and the
    torque's lead (the estimate goes through the current loop too), B a (lag + lead), and
    the torque less the acceleration's change over the estimator's lag, seen that late;
    without one (the PI) J a + B v."""
    from drive.control.position_control import position_setpoints
    from drive.control.trajectory import MotionLimits, plan_move

    traj = plan_move(0.0, 20.0, MotionLimits(100.0, 1000.0, 2e5))
    lead, tau_w, lag = 1e-3, 1.2e-3, 6e-3
    pi = position_setpoints(traj, MOTOR, 0.0, lead, tau_w)
    adrc = position_setpoints(traj, MOTOR, 0.0, lead, tau_w, lag)
    J, B = MOTOR.J, MOTOR.B
    for t in (0.002, 0.004, 0.05, traj.duration - 0.003):
        s = traj.at(t + lead)
        assert pi(t).tau == pytest.approx(J * s.a + B * s.v)
        jerk_seen = traj.at(t - lag).a - traj.at(t - lag - tau_w).a
        assert adrc(t).tau == pytest.approx(J * (s.a - jerk_seen) + B * (lag + lead) * s.a)
        assert pi(t).w_m == adrc(t).w_m == pytest.approx(traj.at(t).v - tau_w * traj.at(t).a)
    # At constant acceleration, long after the jerk: J a + B a (lag + lead) alone.
    t_flat = 0.03
    assert traj.at(t_flat - lag - tau_w).a == traj.at(t_flat + lead).a
    assert adrc(t_flat).tau == pytest.approx((J + B * (lag + lead)) * traj.at(t_flat).a)
