"""The ECU's deadline, its watchdog bound in real time, and nodes that never raise on any frame."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from can_protocol import LAYOUTS, Fault, Request, State
from drive.control import (
    PRESETS,
    TABLE_1,
    DriveController,
    EncoderParams,
    InverterParams,
    speed_setpoints,
)
from drive.host import HostNode
from sim_backend.bench import MotorBench
from sim_backend.dyno import DynoNode
from sim_backend.ecu import EcuConfig, EcuNode, InjectedEcu
from sim_backend.inject import InjectionSpec
from tests.test_ecu import HANDSHAKE, enable_lockstep, period, send, started


def test_lockstep_deadline_holds_the_last_voltage_and_trips_after_the_watchdog_count() -> None:
    ecu, host = started()
    enable_lockstep(ecu, host)
    v = (20.0, -5.0)
    period(ecu, host, v)
    period(ecu, host, v)  # v is now applied
    for n in range(1, 20):
        host.take(ecu.deadline(0.0))  # the answer was lost
        assert ecu.missed_deadlines == n and ecu.fault is Fault.NONE
        # Held: the same magnitude, turned with the rotor (see test_ecu for the angle).
        assert math.hypot(*ecu.u_ab_applied) == pytest.approx(math.hypot(*v))
    period(ecu, host, (0.0, 0.0))  # an answer in time resets the streak
    for _ in range(19):
        host.take(ecu.deadline(0.0))
    assert ecu.fault is Fault.NONE
    host.take(ecu.deadline(0.0))
    assert ecu.fault is Fault.WATCHDOG and not ecu.power_stage_on
    assert host.status[-1].fault == Fault.WATCHDOG


def test_deadline_with_power_stage_off_advances_without_a_miss_and_is_a_no_op_in_real_time() -> (
    None
):
    ecu, host = started()
    host.take(ecu.deadline(0.0))
    assert ecu.k == 1 and ecu.missed_deadlines == 0 and ecu.fault is Fault.NONE
    rt, _ = started(EcuConfig(lockstep=False))
    assert rt.deadline(0.0) == [] and rt.k == 0


RATES_HZ = [100.0, 400.0, 1000.0, 2000.0, 10_000.0, 100_000.0]
WATCHDOG_PERIODS = {100.0: 5, 400.0: 20, 1000.0: 20, 2000.0: 20, 10_000.0: 20, 100_000.0: 20}


@pytest.mark.parametrize("rate", RATES_HZ)
def test_realtime_watchdog_switches_the_power_stage_off_within_100_ms(rate: float) -> None:
    """docs/faults.md's table: from the last command in time to the power stage off."""
    ts = 1.0 / rate
    # Below ~300 Hz one period at 4000 r/min is more than half a turn of the encoder.
    config = EcuConfig(lockstep=False, T_s=ts, overspeed_rpm=4000.0 if rate > 300 else 1000.0)
    assert config.watchdog_periods == WATCHDOG_PERIODS[rate]
    ecu, host = started(config)
    now = 0.0
    for request in HANDSHAKE:
        send(ecu, host, host.control(request), now=now + 0.3 * ts)
        send(ecu, host, host.answer(), now=now + 0.4 * ts)
        now = (ecu.k + 1.0) * ts + 1e-9
        host.take(ecu.tick(now))
    assert ecu.state is State.OPERATION_ENABLED
    for _ in range(5):
        last_command = (ecu.k + 0.5) * ts
        send(ecu, host, host.answer((5.0, 0.0)), now=last_command)
        host.take(ecu.tick((ecu.k + 1.0) * ts + 1e-9))
    assert ecu.missed_deadlines == 0
    # The host falls silent; the runner ticks every period.
    off_at = None
    for _ in range(10 * WATCHDOG_PERIODS[rate]):
        now = (ecu.k + 1.0) * ts + 1e-9
        host.take(ecu.tick(now))
        if not ecu.power_stage_on:
            off_at = now
            break
    assert off_at is not None and ecu.fault is Fault.WATCHDOG
    elapsed = off_at - last_command
    assert elapsed <= 0.1
    assert elapsed == pytest.approx((config.watchdog_periods + 0.5) * ts, abs=1e-6)
    assert host.status[-1].fault == Fault.WATCHDOG
    assert host.status[-1].state == State.FAULT_REACTION_ACTIVE


def test_fault_reset_after_watchdog_recovers() -> None:
    ecu, host = started()
    enable_lockstep(ecu, host)
    for _ in range(20):
        host.take(ecu.deadline(0.0))
    assert ecu.fault is Fault.WATCHDOG
    period(ecu, host)
    send(ecu, host, host.control(Request.FAULT_RESET))
    assert (ecu.state, ecu.fault) == (State.SWITCH_ON_DISABLED, Fault.NONE)
    enable_lockstep(ecu, host)
    assert ecu.power_stage_on


# -- no node raises on any frame ---------------------------------------------------------------

IDS = st.one_of(
    st.integers(0, 0x7FF),
    st.builds(
        lambda layout, node: layout.frame_id(node),
        st.sampled_from(list(LAYOUTS.values())),
        st.integers(1, 15),
    ),
    st.integers(0x800, 2**29),
)


def nodes() -> list[object]:
    ctrl = DriveController(TABLE_1, EncoderParams(), InverterParams(), PRESETS["improved"], 1e-4)
    ecu_a = EcuNode(MotorBench(TABLE_1), EcuConfig())
    ecu_b = InjectedEcu(
        EcuNode(MotorBench(TABLE_1), EcuConfig(lockstep=False)),
        InjectionSpec(loss=0.1, corrupt=0.2, garble=0.1, duplicate=0.1, jitter_us=50, seed=1),
    )
    ecu_a.start(0.0)
    ecu_b.start(0.0)
    return [
        ecu_a,
        ecu_b,
        HostNode(ctrl, speed_setpoints(lambda t: 300.0), 1.0),
        DynoNode(lambda t: 1.0, 1e-4),
    ]


@settings(max_examples=150, deadline=None)
@given(frames=st.lists(st.tuples(IDS, st.binary(max_size=64)), min_size=1, max_size=30))
def test_every_node_takes_any_frame_without_raising(frames: list[tuple[int, bytes]]) -> None:
    for node in nodes():
        for k, (fid, data) in enumerate(frames):
            out = node.on_frame(fid, data, 1e-4 * k)  # type: ignore[attr-defined]
            assert isinstance(out, list)
            node.tick(1e-4 * k)  # type: ignore[attr-defined]
