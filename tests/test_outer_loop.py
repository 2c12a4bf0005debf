"""The outer loop as a protocol: torque mode without one, another loop plugged in, setpoints at
the host."""

from __future__ import annotations

import math

import pytest

from drive.control import (
    PRESETS,
    DriveController,
    EncoderParams,
    InverterParams,
    Measurement,
    MotorParams,
    OuterCommand,
    OuterLoop,
    PiSpeedController,
    Setpoint,
    SetpointKind,
    park,
)
from drive.host import CommandRefused, HostNode
from sim_backend.bench import MotorBench

T_S = 1e-4
MOTOR = MotorParams()


def closed_loop(
    ctrl: DriveController, setpoint: Setpoint, tau_load: float, n: int, w_m0: float = 0.0
) -> tuple[MotorBench, list[float]]:
    """Run the controller on a simulated motor for ``n`` periods; returns the bench and the true
    q-axis current of every period, A."""
    mb = MotorBench(MOTOR)
    mb.plant.state.w_m = w_m0
    st = mb.plant.state
    delay = ctrl.config.delay_mode.delay_periods
    u_pending = (0.0, 0.0)
    i_q_true = []
    for k in range(n):
        meas = Measurement(*mb.sample())
        if k == 0:
            ctrl.reset(meas, w_m0)
        out = ctrl.step(meas, setpoint)
        i_q_true.append(park(st.i_alpha, st.i_beta, MOTOR.p * st.theta_m)[1])
        u_now = (out.u_alpha, out.u_beta)
        if delay:
            u_now, u_pending = u_pending, u_now
        mb.step(u_now, tau_load, T_S)
    return mb, i_q_true


def mean_tail(xs: list[float]) -> float:
    tail = xs[len(xs) // 2 :]
    return sum(tail) / len(tail)


@pytest.mark.parametrize("preset", ["baseline", "improved"])
@pytest.mark.parametrize("tau", [2.0, -1.5])
def test_torque_mode_the_true_current_follows_the_torque_over_k_t(preset: str, tau: float) -> None:
    ctrl = DriveController(
        MOTOR, EncoderParams(), InverterParams(), PRESETS[preset], T_S, outer_loop=None
    )
    assert ctrl.outer_loop.kind is SetpointKind.TORQUE
    # The dynamometer takes the torque the motor makes, which keeps the speed in range.
    _, i_q = closed_loop(ctrl, Setpoint.torque(tau), tau, 2000, 50.0)
    assert mean_tail(i_q) == pytest.approx(tau / MOTOR.k_t, rel=0.02)


def test_torque_mode_stops_at_the_current_limit() -> None:
    ctrl = DriveController(
        MOTOR, EncoderParams(), InverterParams(), PRESETS["improved"], T_S, outer_loop=None
    )
    i_q_max = ctrl.config.limits.i_q_max
    for sign in (1.0, -1.0):
        cmd = ctrl.outer_loop.compute(Setpoint.torque(sign * 10.0 * i_q_max * MOTOR.k_t), 0.0, 0.0)
        assert cmd.i_q_ref == sign * i_q_max


class ProportionalSpeed:
    """A speed loop that is not the project's: i_q = gain (w* - w), limited; it counts calls."""

    kind = SetpointKind.SPEED

    def __init__(self, gain: float, i_q_max: float) -> None:
        self.gain = gain
        self.i_q_max = i_q_max
        self.computed = 0
        self.applied: list[float] = []

    def reset(self, w_m: float, i_q: float = 0.0) -> None:
        del w_m, i_q

    def compute(self, setpoint: Setpoint, theta_m: float, w_m: float) -> OuterCommand:
        del theta_m
        self.computed += 1
        i_q = self.gain * (setpoint.w_m - w_m)
        return OuterCommand(max(-self.i_q_max, min(self.i_q_max, i_q)), i_q, 0.0)

    def update(
        self,
        setpoint: Setpoint,
        theta_m: float,
        w_m: float,
        cmd: OuterCommand,
        i_q_applied: float,
        i_q: float,
    ) -> None:
        del setpoint, theta_m, w_m, cmd, i_q
        self.applied.append(i_q_applied)


def test_another_outer_loop_plugs_in_through_the_protocol() -> None:
    loop = ProportionalSpeed(gain=2.0, i_q_max=10.0)
    outer: OuterLoop = loop
    ctrl = DriveController(
        MOTOR, EncoderParams(), InverterParams(), PRESETS["improved"], T_S, outer_loop=outer
    )
    assert ctrl.outer_loop is loop
    w_ref = 60.0
    mb, _ = closed_loop(ctrl, Setpoint.speed(w_ref), 0.0, 4000)
    # A P loop keeps a steady error against friction: B w / (gain k_t) of the reference.
    steady_error = MOTOR.B * w_ref / (loop.gain * MOTOR.k_t)
    assert mb.plant.state.w_m == pytest.approx(w_ref - steady_error, rel=0.02)
    assert loop.computed == len(loop.applied) == 4000
    assert max(loop.applied) == pytest.approx(loop.i_q_max)


@pytest.mark.parametrize("preset", ["baseline", "improved"])
def test_a_speed_setpoints_torque_is_a_feedforward(preset: str) -> None:
    ctrl = DriveController(MOTOR, EncoderParams(), InverterParams(), PRESETS[preset], T_S)
    ctrl.reset(Measurement(0.0, 0.0, 0), 10.0)
    speed = ctrl.outer_loop
    plain = speed.compute(Setpoint.speed(12.0), 0.0, 10.0).i_q_ref
    fed = speed.compute(Setpoint.speed(12.0, tau_ff=1.0), 0.0, 10.0).i_q_ref
    assert fed - plain == pytest.approx(1.0 / MOTOR.k_t)


def host(torque_mode: bool = False) -> HostNode:
    outer_loop = None if torque_mode else "scheme"
    ctrl = DriveController(
        MOTOR, EncoderParams(), InverterParams(), PRESETS["improved"], T_S, outer_loop
    )
    return HostNode(ctrl, lambda t: Setpoint.speed(0.0), 1.0)


def test_the_host_holds_a_setpoint_of_its_controllers_kind() -> None:
    h = host()
    h.speed_limit_rpm = 1000.0
    h.set_setpoint(Setpoint.speed(50.0))
    assert h.setpoint(3.0) == Setpoint.speed(50.0)
    with pytest.raises(CommandRefused, match="a torque setpoint, but the controller takes speed"):
        h.set_setpoint(Setpoint.torque(1.0))
    with pytest.raises(CommandRefused, match="beyond the limit"):
        h.set_setpoint(Setpoint.speed(200.0))
    with pytest.raises(CommandRefused, match="finite"):
        h.set_setpoint(Setpoint.speed(math.nan))
    assert h.setpoint(3.0) == Setpoint.speed(50.0)
    torque = host(torque_mode=True)
    torque.set_setpoint(Setpoint.torque(1.0))
    assert torque.setpoint(0.0).tau == 1.0


def test_a_new_configuration_keeps_the_outer_loop_as_given() -> None:
    def ctrl(outer_loop: OuterLoop | None) -> DriveController:
        return DriveController(
            MOTOR, EncoderParams(), InverterParams(), PRESETS["improved"], T_S, outer_loop
        )

    assert ctrl(None).with_config(PRESETS["baseline"]).outer_loop.kind is SetpointKind.TORQUE
    mine = ProportionalSpeed(1.0, 1.0)
    assert ctrl(mine).with_config(PRESETS["baseline"]).outer_loop is mine
    scheme = DriveController(MOTOR, EncoderParams(), InverterParams(), PRESETS["improved"], T_S)
    assert isinstance(scheme.with_config(PRESETS["baseline"]).outer_loop, PiSpeedController)
