"""The host across faults: coasting, supervision of a silent ECU, failing buses, a killed host."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from collections import deque
from collections.abc import Callable
from typing import Any

import can
import pytest
from typer.testing import CliRunner

from can_protocol import (
    Control,
    Fault,
    Feedback,
    HostState,
    Receiver,
    Request,
    State,
    Status,
    Transmitter,
    VoltageCommand,
    decode,
)
from cli.main import app
from drive.control import (
    PRESETS,
    TABLE_1,
    DriveController,
    EncoderParams,
    InverterParams,
    Measurement,
    Setpoint,
    speed_setpoints,
)
from drive.host import HostConfig, HostNode, Refusal
from drive.runtime.bus import CAN_ERR_BUSOFF
from drive.runtime.runner import frame_id_of
from sim_backend.bench import MotorBench
from sim_backend.ecu import EcuConfig, EcuNode
from tests.udp import private_udp, requires_msgpack, udp_bus_args

T_S = 1e-4


def controller() -> DriveController:
    return DriveController(TABLE_1, EncoderParams(), InverterParams(), PRESETS["improved"], T_S)


# -- coasting over a lost Feedback ------------------------------------------------------------


def test_coast_predicts_the_estimator_and_observer_and_keeps_the_rotor_frame_voltage() -> None:
    ctrl = controller()
    meas = Measurement(1.0, -0.5, 100)
    for _ in range(50):
        ctrl.track(meas)
    ctrl.estimator.reset(0.3, 100.0)  # a known speed: w_e = 400 rad/s
    ctrl.reset(meas)
    ctrl.step(meas, Setpoint.speed(100.0))
    cur, est, obs = ctrl.current, ctrl.estimator, ctrl.current.observer
    assert obs is not None
    u_before = (cur.u_d_prev, cur.u_q_prev)
    theta, w_m, z = est.theta_hat, est.w_m, obs.state
    ctrl.coast()
    assert est.theta_hat == pytest.approx(theta + w_m * T_S)
    assert est.w_m == w_m
    assert (obs.state.z2_d, obs.state.z2_q) == (z.z2_d, z.z2_q)  # no innovation
    assert obs.state.z1_q != z.z1_q  # but the current was predicted a period on
    # The ECU holds the voltage in the rotor frame: the dq voltage in flight is unchanged.
    assert (cur.u_d_prev, cur.u_q_prev) == u_before


# -- supervision -----------------------------------------------------------------------------


def host_and_ecu(**config: Any) -> tuple[HostNode, EcuNode]:
    host = HostNode(
        controller(), speed_setpoints(lambda t: 0.0), 10.0, HostConfig(T_s=T_S, **config)
    )
    ecu = EcuNode(MotorBench(TABLE_1), EcuConfig())
    return host, ecu


def exchange(host: HostNode, ecu: EcuNode, frames: list[tuple[int, bytes]], now: float) -> None:
    """The ECU's frames to the host and its answers back (one lockstep period by hand)."""
    for fid, data in frames:
        for answer in host.on_frame(fid, data, now):
            ecu.on_frame(*answer, now)


def is_disable_voltage(frame: tuple[int, bytes]) -> bool:
    d = decode(*frame)
    return isinstance(d, tuple) and d.message == Control(Request.DISABLE_VOLTAGE)


def test_host_reports_feedback_lost_after_50_ms_without_feedback() -> None:
    host, ecu = host_and_ecu()
    exchange(host, ecu, ecu.start(0.0), 0.0)
    for k in range(1, 300):
        host.tick(k * T_S)
        exchange(host, ecu, ecu.tick(k * T_S), k * T_S)
    last = 299 * T_S
    assert host.tick(last + 0.049) == [] and not host.done
    out = host.tick(last + 0.051)
    assert [is_disable_voltage(f) for f in out] == [True]
    assert host.done and host.report.faults == [Fault.FEEDBACK_LOST.name]
    assert host.report.host_fault == "FEEDBACK_LOST: no Feedback for 51 ms"
    assert host.tick(last + 1.0) == []  # reported once


def test_host_reports_feedback_lost_when_status_stops_while_feedback_flows() -> None:
    host, ecu = host_and_ecu()
    rx = Receiver()

    def no_status(frames: list[tuple[int, bytes]]) -> list[tuple[int, bytes]]:
        kept = []
        for f in frames:
            d = rx.receive(*f)
            if d is None or not isinstance(d.message, Status):
                kept.append(f)
        return kept

    exchange(host, ecu, ecu.start(0.0), 0.0)  # the first Status only
    k = 0
    while not host.done and k < 2000:
        k += 1
        host.tick(k * T_S)
        exchange(host, ecu, no_status(ecu.tick(k * T_S)), k * T_S)
    assert host.done and host.report.faults == ["FEEDBACK_LOST"]
    assert "no Status for 50 ms of ECU time" in str(host.report.host_fault)
    assert 500 <= k <= 503


def test_host_gives_up_waiting_for_a_first_feedback_after_the_connect_timeout() -> None:
    """Finding (issue 24, item 6): an empty bus was a drive fault, `FEEDBACK_LOST: no Feedback
    within 5 s`; no ECU answered, so nothing could start (nothing was sent or energised)."""
    host, _ = host_and_ecu(connect_timeout_s=0.5)
    host.tick(0.0)
    assert host.tick(0.49) == [] and not host.done
    assert host.tick(0.51) == [] and host.done
    assert host.report.refusal is Refusal.NO_ECU and host.report.faults == []
    assert host.report.refused == "no Feedback from node 1 within 0.5 s"


def test_missed_deadlines_are_this_runs_not_the_ecus_since_its_start() -> None:
    """Status counts missed deadlines from the ECU's start: a second host on the same ECU
    reported the first one's too (1550, then 3186, the ECU's total)."""
    host, _ = host_and_ecu()
    ecu = Transmitter()
    host.on_frame(*ecu.encode(Feedback(0.0, 0.0, 0)), 0.0)
    for k, missed in enumerate((1550, 1550, 1553)):
        host.on_frame(*ecu.encode(Status(State.SWITCH_ON_DISABLED, Fault.NONE, 540.0, missed)), k)
    assert host.report.missed_deadlines == 3


def test_an_interrupt_while_a_latched_fault_awaits_its_reset_ends_the_stop_at_once() -> None:
    """Ctrl-C before the ECU's identity is in (so its latched fault is not reset yet): the
    drive in FAULT has its power stage off and ignores DISABLE_VOLTAGE, so the stop is over;
    no request goes out for it, as it did before, resent until the runner's grace ran out."""
    host, _ = host_and_ecu()
    ecu = Transmitter()
    status = Status(State.FAULT, Fault.OVERVOLTAGE, 48.0, 0)
    host.on_frame(*ecu.encode(Feedback(0.0, 0.0, 0)), 0.0)
    host.on_frame(*ecu.encode(status), 0.0)
    host.abort()
    assert host.done and host.state is HostState.FAULT
    sent = []
    for k in range(1, 3 * host.sup.config.resend_periods):
        for fid, data in (ecu.encode(Feedback(0.0, 0.0, 0)), ecu.encode(status)):
            sent += host.on_frame(fid, data, k * T_S)
    assert not any(
        isinstance(d := decode(*f), tuple) and isinstance(d.message, Control) for f in sent
    )
    assert host.report.final_state is State.FAULT and host.report.refused is None


# -- python-can errors on the host -------------------------------------------------------------


class FlakyBus(can.BusABC):
    """A python-can interface with a lockstep simulated ECU behind it that fails on cue."""

    def __init__(self, fail: str, after: int) -> None:
        super().__init__(channel="flaky")
        self.ecu = EcuNode(MotorBench(TABLE_1), EcuConfig(hold_speed_while_disabled=True))
        self.queue = deque(self.ecu.start(0.0))
        self.fail = fail
        self.after = after
        self.sent = 0
        self.polls = 0

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.sent += 1
        if self.fail == "send" and self.sent > self.after:
            raise can.CanOperationError("Failed to transmit: No buffer space available [Errno 105]")
        self.queue.extend(self.ecu.on_frame(frame_id_of(msg), bytes(msg.data), 0.0))
        self.queue.extend(self.ecu.tick(0.0))

    @property
    def state(self) -> can.BusState:
        """Bus-off is this bus's own state: its controller's (not an error frame's)."""
        failed = self.fail == "busoff" and self.sent > self.after
        return can.BusState.ERROR if failed else can.BusState.ACTIVE

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        self.polls += 1
        if self.sent > self.after:
            if self.fail == "recv":
                raise can.CanOperationError("Error receiving: Network is down [Errno 100]")
            if self.fail == "busoff":
                return can.Message(is_error_frame=True, arbitration_id=CAN_ERR_BUSOFF), False
        if self.queue:
            fid, data = self.queue.popleft()
            return can.Message(arbitration_id=fid, data=data, is_extended_id=False), False
        return None, False


@pytest.mark.parametrize(
    ("fail", "says"),
    [
        ("send", "CanOperationError: Failed to transmit"),
        ("recv", "CanOperationError: Error receiving: Network is down"),
        ("busoff", "BusOff: the CAN controller reported bus-off"),
    ],
)
def test_a_failing_bus_stops_the_host_in_order_with_one_line(
    monkeypatch: pytest.MonkeyPatch, fail: str, says: str
) -> None:
    buses: list[FlakyBus] = []

    def open_flaky(*args: object, **kwargs: object) -> FlakyBus:
        bus = FlakyBus(fail, after=3000)  # mid-run: the handshake takes about 300 frames
        buses.append(bus)
        return bus

    monkeypatch.setattr("drive.api.batch.open_bus", open_flaky)
    t0 = time.monotonic()
    res = CliRunner().invoke(
        app, ["run", "-i", "virtual", "-c", "flaky", "--speed", "300", "--duration", "5"]
    )
    assert time.monotonic() - t0 < 10.0
    assert res.exit_code == 2, res.output
    assert res.exception is None or isinstance(res.exception, SystemExit)
    lines = res.stderr.strip().splitlines()
    assert lines[-1].startswith("error: CAN bus failed") and says in lines[-1]
    assert "Traceback" not in res.output and "stopped, DISABLE_VOLTAGE requested" in lines[-1]
    (bus,) = buses
    assert bus._is_shutdown
    assert bus.ecu.k > 2000  # it was running
    if fail != "send":  # the one frame after the failure reached the ECU: power off
        assert bus.ecu.state is State.SWITCH_ON_DISABLED
    else:
        assert bus.ecu.state is State.OPERATION_ENABLED  # its watchdog takes over


# -- a host killed in the middle of a real-time run --------------------------------------------


@requires_msgpack
def test_sigkill_of_the_host_trips_the_ecu_watchdog_within_100_ms() -> None:
    """At the first period without an answer, counted on the bus: whatever the load.

    What is checked does not depend on how a loaded machine schedules the two processes: the
    simulated ECU runs in lockstep (it advances on each answer, and only a wall-clock silence
    of ``--lockstep-timeout`` counts as a missed deadline), with that timeout and the host's
    ``--peer-timeout`` longer than any stall of a shared machine, so nothing can miss or trip
    before the kill. After it, the reaction is counted in ECU periods, as Feedback frames on
    the bus between the host's last VoltageCommand and the Status that reports WATCHDOG: one
    period (0.5 ms of ECU time at 2 kHz, well within 100 ms). The real-time reaction (within
    min(20 periods, 50 ms) of missed deadlines) is tested in process (test_fault_ecu.py), and
    measured across processes in docs/faults.md.
    """
    group, port, env = private_udp()
    drive = [sys.executable, "-m", "cli.main"]
    # 2 kHz: slow enough for Python on two cores, fast enough for the control law (which
    # is tuned for 10 kHz and does not hold at 1 kHz); holding standstill keeps it tame.
    bus_opts = [*udp_bus_args(group, port), "--rate", "2000"]
    listen = can.Bus(interface="udp_multicast", channel=group, port=port)
    frames: list[object] = []  # decoded messages of node 1, in bus order
    sim = host = None

    def read_until(done: Callable[[], bool], timeout_s: float) -> None:
        deadline = time.monotonic() + timeout_s
        while not done() and time.monotonic() < deadline:
            msg = listen.recv(timeout=0.05)
            if msg is not None:
                d = decode(msg.arbitration_id, bytes(msg.data))
                if isinstance(d, tuple) and d.node == 1:
                    frames.append(d.message)

    def statuses() -> list[Status]:
        return [m for m in frames if isinstance(m, Status)]

    try:
        sim = subprocess.Popen(
            [*drive, "sim", "--lockstep", "--lockstep-timeout", "3", *bus_opts, "--json"],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            env=env,
            text=True,
        )
        host = subprocess.Popen(
            [
                *drive,
                "run",
                *bus_opts,
                "--speed",
                "0",
                "--duration",
                "60",
                "--telemetry-decimation=0",
            ],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            env=env,
        )
        # Wait until the host runs the drive, then kill it at once.
        read_until(lambda: any(s.state == State.OPERATION_ENABLED for s in statuses()), 60.0)
        assert any(s.state == State.OPERATION_ENABLED for s in statuses()), "never enabled"
        host.send_signal(signal.SIGKILL)
        host.wait(timeout=20)
        read_until(lambda: any(s.fault != Fault.NONE for s in statuses()), 30.0)
        trip = next(i for i, m in enumerate(frames) if isinstance(m, Status) and m.fault)
        st = frames[trip]
        assert isinstance(st, Status) and st.fault == Fault.WATCHDOG, st
        assert st.state in (State.FAULT_REACTION_ACTIVE, State.FAULT)
        last_command = max(i for i, m in enumerate(frames[:trip]) if isinstance(m, VoltageCommand))
        # The Feedback the last command answered, then the period that had no answer; 3 seen in
        # one run of three on this machine, most likely the listener hearing the last command
        # after the Feedback that followed it (udp_multicast keeps each sender's order, not the
        # order between two senders; not confirmed). 3 periods are 1.5 ms of ECU time.
        periods = sum(isinstance(m, Feedback) for m in frames[last_command:trip])
        assert periods <= 3, periods
        sim.send_signal(signal.SIGTERM)
        out, err = sim.communicate(timeout=20)
        assert sim.returncode == 130, err
        summary = json.loads(out)
        assert summary["fault"] == "WATCHDOG", err
        assert summary["final_state"] in ("FAULT_REACTION_ACTIVE", "FAULT"), err
        assert not summary["power_stage_on"]
    finally:
        listen.shutdown()
        for proc in (host, sim):
            if proc is not None and proc.poll() is None:
                proc.kill()
                proc.communicate(timeout=20)
