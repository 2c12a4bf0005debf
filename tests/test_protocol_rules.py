"""Rules of docs/protocol.md that `drive conformance` cannot provoke on a board (lockstep,
limits, fault priority, the cycles' first periods, SecOC's freshness), checked on the simulated
ECU frame by frame."""

from __future__ import annotations

import subprocess

import can

from can_protocol import (
    LAYOUT_OF,
    Control,
    Diagnostics,
    Encoder,
    Fault,
    Feedback,
    HostHeartbeat,
    HostState,
    Identity,
    Limits,
    Request,
    State,
    Transmitter,
    frame_id,
)
from can_protocol.e2e import e2e_crc
from can_protocol.secoc import SecOC
from drive.control import TABLE_1
from sim_backend.bench import MotorBench
from sim_backend.ecu import EcuConfig, EcuNode
from tests.test_ecu import enable_lockstep, period, run, send, started
from tests.udp import DRIVE, drive_run, private_udp, requires_msgpack, udp_bus_args

KEY = bytes(range(16))


def test_scheduler_deadlines_count_towards_the_watchdog_a_lockstep_timeout_trips_it() -> None:
    """A deadline (no frame moved in a round) is one missed deadline, as in real time; the
    0.1 s wall-clock timeout (beyond any watchdog's 50 ms) trips WATCHDOG at once."""
    ecu, host = started()
    enable_lockstep(ecu, host)
    for _ in range(ecu.config.watchdog_periods - 1):
        host.take(ecu.deadline(0.0))
    assert ecu.fault is Fault.NONE and ecu.missed_deadlines == ecu.config.watchdog_periods - 1
    host.take(ecu.deadline(0.0))
    assert ecu.fault is Fault.WATCHDOG
    ecu, host = started()
    enable_lockstep(ecu, host)
    host.take(ecu.tick(ecu.config.lockstep_timeout_s))
    assert ecu.fault is Fault.WATCHDOG and ecu.missed_deadlines == 1


def test_heartbeat_timeout_and_a_host_appearing_run_on_ecu_time_not_the_wall_clock() -> None:
    ecu, host = started()
    periods = round(ecu.config.heartbeat_timeout_s / ecu.config.T_s)
    send(ecu, host, host.control(Request.SHUTDOWN))  # a host there, with the drive engaged
    send(ecu, host, host.heartbeat())
    for i in range(periods):
        period(ecu, host, now=10.0 * i)  # hours of wall clock, `periods` of ECU time
    assert ecu.fault is Fault.NONE
    # A heartbeat after a long wall-clock pause but no gap of ECU time: no new announcement.
    n = len(host.info)
    send(ecu, host, host.heartbeat(), now=1e6)
    assert len(host.info) == n
    run(ecu, host, periods + 1)
    assert ecu.fault is Fault.HOST_HEARTBEAT_LOST
    # After a gap of more than heartbeat_timeout / T_s periods a heartbeat is a host appearing.
    n = len(host.info)
    send(ecu, host, host.heartbeat())
    assert [type(m) for m in host.info[n:]] == [Identity, Limits, Encoder]


def test_encoder_limit_is_rounded_up_and_encoder_wins_over_overspeed() -> None:
    # ceil(2 x 109.23) + 1 = 220 counts at 4000 r/min, 16384 counts, 10 kHz: 220 is motion.
    ecu, host = started()
    enable_lockstep(ecu, host)
    ecu.bench.encoder.glitch(220)
    period(ecu, host)
    assert ecu.fault is Fault.OVERSPEED  # beyond 109.23 counts, not beyond 220
    ecu, host = started()
    enable_lockstep(ecu, host)
    ecu.bench.encoder.glitch(221)  # beyond both: ENCODER, the one that says it is not motion
    period(ecu, host)
    assert ecu.fault is Fault.ENCODER


def test_fault_priority_at_one_sample() -> None:
    """WATCHDOG, HOST_HEARTBEAT_LOST, OVERCURRENT, OVER/UNDERVOLTAGE, ENCODER, OVERSPEED: the
    first in this order that holds at one period is the one latched."""
    ecu, host = started()
    enable_lockstep(ecu, host)
    ecu.set_u_dc(720.0)
    ecu.bench.encoder.glitch(221)
    period(ecu, host)
    assert ecu.fault is Fault.OVERVOLTAGE
    ecu, host = started()
    send(ecu, host, host.heartbeat())
    enable_lockstep(ecu, host)
    periods, wd = (
        round(ecu.config.heartbeat_timeout_s / ecu.config.T_s),
        ecu.config.watchdog_periods,
    )
    run(ecu, host, periods + 1 - wd - ecu.k)
    for _ in range(wd):
        host.take(ecu.deadline(0.0))  # the watchdog trips in the same period as the heartbeat
    assert ecu.fault is Fault.WATCHDOG


def test_the_cycles_first_periods() -> None:
    """Identity, Limits, Encoder at k = 0 and every 1 s; Diagnostics first at k = 100 ms / T_s."""
    ecu, host = started(EcuConfig(T_s=1e-3))
    assert [type(m) for m in host.info] == [Identity, Limits, Encoder]
    run(ecu, host, 99)
    assert not any(isinstance(m, Diagnostics) for m in host.info)
    run(ecu, host, 1)
    assert isinstance(host.info[-1], Diagnostics) and ecu.k == 100
    run(ecu, host, 900)
    assert [type(m) for m in host.info[-4:]] == [Diagnostics, Identity, Limits, Encoder]


def test_a_valid_mac_with_a_rejected_counter_uses_up_its_freshness_value() -> None:
    ecu = EcuNode(MotorBench(TABLE_1, seed=2), EcuConfig(), SecOC(KEY))
    ecu.start(0.0)
    tx, sec = Transmitter(1), SecOC(KEY)
    fid, data = tx.encode(Control(Request.SHUTDOWN))
    ecu.on_frame(fid, sec.protect(fid, data), 0.0)
    assert ecu.state is State.READY_TO_SWITCH_ON
    # The same alive counter again, with a fresh FV and a valid MAC: the counter rejects it ...
    repeat = sec.protect(fid, data)
    ecu.on_frame(fid, repeat, 0.0)
    assert ecu.rejected["counter"] == 1 and ecu.secoc is not None
    assert ecu.secoc.accepted[fid] == 2  # ... but its FV is used up: a replay of it is `auth`
    ecu.on_frame(fid, repeat, 0.0)
    assert ecu.rejected["auth"] == 1 and ecu.state is State.READY_TO_SWITCH_ON


def test_reserved_bytes_of_a_heartbeat_without_secoc_are_ignored() -> None:
    ecu, host = started()
    fid, data = Transmitter(1).encode(HostHeartbeat(HostState.RUNNING))
    body = bytearray(data)
    body[3:8] = b"\x5a" * 5
    body[0] = e2e_crc(fid, body)
    send(ecu, host, (fid, bytes(body)))  # accepted: the first heartbeat, the ECU announces
    assert sum(ecu.rejected.values()) == 0
    assert [type(m) for m in host.info[-3:]] == [Identity, Limits, Encoder]


@requires_msgpack
def test_a_keyless_sim_goes_on_after_an_authenticated_command_from_another_process() -> None:
    """Finding (`drive conformance`'s `rx.authenticated_without_key` over udp_multicast): one
    authenticated `Control` from any node stopped a `drive sim` without a key ("mixed
    configuration"), and every check after it failed. It is an `auth` rejection; the ECU goes
    on, and the next host runs."""
    group, port, env = private_udp()
    bus_args = udp_bus_args(group, port)
    sim = subprocess.Popen(
        [*DRIVE, "sim", *bus_args, "--duration", "60", "--lockstep-timeout", "1.0"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        env=env,
        text=True,
    )
    try:
        with can.Bus(interface="udp_multicast", channel=group, port=port) as bus:
            feedback = frame_id(LAYOUT_OF[Feedback].message_type, 1)
            msg = bus.recv(30.0)
            while msg is not None and msg.arbitration_id != feedback:
                msg = bus.recv(30.0)
            assert msg is not None, "drive sim sent no Feedback within 30 s"
            fid, data = Transmitter(1).encode(Control(Request.SHUTDOWN))
            signed = SecOC(KEY).protect(fid, data)
            bus.send(can.Message(arbitration_id=fid, data=signed, is_extended_id=False))
        host = drive_run(
            bus_args, env, "--peer-timeout", "1.0", "--speed", "100", "--duration", "0.1"
        )
    finally:
        sim.terminate()
        _, sim_err = sim.communicate(timeout=20)
    assert "mixed configuration" not in sim_err, sim_err
    assert host.returncode == 0, host.stderr
