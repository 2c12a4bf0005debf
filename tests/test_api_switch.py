"""Bumpless mode switching while enabled (HostNode.switch_mode through drive.api.switch), judged
on the plant's true q current and speed, both schemes at 10 and 2 kHz, in lockstep.

Under a 1 N m load (about 0.95 A of holding current) the chain velocity -> torque -> velocity
-> (ramp to 0) -> position -> velocity -> torque -> position -> torque: at each switch the true
i_q over the next 5 ms stays within SWITCH_BOUND_A of its mean over the 50 periods before, and
the true speed within SPEED_BOUND_RPM. A new loop started from zero current would step by the
whole holding current.
"""

from __future__ import annotations

import math

import pytest

from can_protocol.values import HostState
from drive.api import ModeCommand, idle_host, make_move, make_torque, make_velocity, switch
from drive.control import PRESETS, MotorParams
from drive.files import Profile
from drive.host import HostConfig, HostNode
from drive.runtime import Lockstep, open_virtual_buses, unique_virtual_channel
from sim_backend.experiments import BenchConfig, idle_scenario, make_nodes

SWITCH_BOUND_A = 0.5
"""Largest deviation of the true i_q after a switch, A (observed at most 0.37 A, 10 kHz ADRC)."""
SPEED_BOUND_RPM = 3.0
"""Largest deviation of the true speed over 5 ms after a switch, r/min (observed 2.2)."""
LOAD_NM = 1.0
MOTOR = MotorParams()


def hold_torque(host: HostNode) -> ModeCommand:
    """Torque mode at the torque that holds the shaft as it turns now: the load and the
    friction (what the speed or position loop gave through its integrator; torque mode
    delivers the torque it is given, whatever the current loop's own error)."""
    return make_torque(LOAD_NM + MOTOR.B * host.controller.estimator.w_m)


def hold_speed(host: HostNode) -> ModeCommand:
    """Velocity mode at the speed the drive turns at now."""
    return make_velocity(rad_s=host.controller.estimator.w_m)


HOLD_POSITION = make_move(0.0, v_max_rpm=600.0, a_max_rpm_s=1000.0)
"""Hold where the shaft is (braked gently from the speed it creeps at, if any)."""

CHAIN = [
    ("velocity -> torque", hold_torque),
    ("torque -> velocity", hold_speed),
    ("velocity -> position", None),  # after a ramp to 0
    ("position -> velocity", lambda h: make_velocity(0.0)),
    ("velocity -> torque at rest", hold_torque),
    ("torque -> position", lambda h: HOLD_POSITION),  # the shaft may creep: braked
    ("position -> torque", hold_torque),
]


@pytest.mark.parametrize("rate_hz", [10_000.0, 2_000.0])
@pytest.mark.parametrize("preset", ["baseline", "improved"])
def test_switching_modes_while_enabled_does_not_step_the_true_current(
    preset: str, rate_hz: float
) -> None:
    T_s = 1.0 / rate_hz
    bench = BenchConfig(T_s=T_s)
    hc = HostConfig(T_s=T_s, pre_roll_s=bench.pre_roll_s)
    nodes = make_nodes(idle_scenario(), PRESETS[preset], MOTOR, bench, host_config=hc)
    host, ecu, dyno = idle_host(nodes.host), nodes.ecu, nodes.dyno
    b = ecu.bench
    buses = open_virtual_buses(unique_virtual_channel("switch"), 2)
    sched = Lockstep(
        buses, [ecu, (host, dyno)], timestamp=lambda: ecu.t, node_clock=lambda: ecu.t, pacer=ecu
    )
    sched.start([ecu.start(0.0), dyno.start()])

    def run_for(seconds: float) -> None:
        end = ecu.t + seconds
        sched.run(lambda: ecu.t >= end)

    def true_i_q(k: int) -> float:
        i_alpha, i_beta = b.true_i_ab[k]
        theta_e = MOTOR.p * b.true_theta_m[k]
        return -math.sin(theta_e) * i_alpha + math.cos(theta_e) * i_beta

    try:
        host.request_enable()
        run_for(0.05)
        assert host.state is HostState.RUNNING
        dyno.tau_load = Profile.constant(LOAD_NM).value
        switch(host, make_velocity(1000.0, accel_rpm_s=20_000.0))
        run_for(0.2)
        window = round(0.005 / T_s)
        for name, command in CHAIN:
            if command is None:
                switch(host, make_velocity(0.0, accel_rpm_s=20_000.0))
                run_for(0.2)
                command = lambda h: HOLD_POSITION  # noqa: E731
            k = ecu.k
            switch(host, command(host))
            run_for(0.03)  # short: a torque held at rest lets the shaft creep
            before = sum(true_i_q(i) for i in range(k - 50, k)) / 50
            jump = max(abs(true_i_q(i) - before) for i in range(k, k + window))
            w_0 = b.true_w_m[k - 1]
            dw = max(abs(b.true_w_m[i] - w_0) for i in range(k, k + window))
            assert jump <= SWITCH_BOUND_A, f"{name}: i_q stepped {jump:.3f} A from {before:.3f}"
            assert dw * 30.0 / math.pi <= SPEED_BOUND_RPM, f"{name}: speed moved {dw:.3f} rad/s"
        assert host.report.faults == []
    finally:
        for bus in buses:
            bus.shutdown()


def test_a_move_entered_at_speed_brakes_from_that_speed_then_moves() -> None:
    """The reference of a move entered at speed starts at the present angle and speed and ends
    the distance beyond where it stopped, at rest; beyond the move's v_max it is refused."""
    from can_protocol.errors import InvalidInput
    from drive.api import mode_source

    move = make_move(1.0, v_max_rpm=600.0, a_max_rpm_s=20_000.0)
    source = mode_source(move, 30.0)
    traj = source.trajectory()  # type: ignore[attr-defined]
    start, end = traj.at(0.0), traj.at(traj.duration)
    assert (start.p, start.v) == (0.0, 30.0)
    brake = 30.0**2 / (2.0 * move.limits.a_max)
    assert end.p == pytest.approx(brake + 2.0 * math.pi, rel=1e-12) and end.v == 0.0
    with pytest.raises(InvalidInput, match="beyond v_max"):
        mode_source(move, 100.0)
