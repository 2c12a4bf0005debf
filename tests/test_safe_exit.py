"""Safe on every exit: `drive sim` and `drive run` switch the power stage off on every way out
(SIGINT, SIGTERM, a failing bus, the end of the run) and the last Status on the bus says so."""

from __future__ import annotations

import json
import os
import signal
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

import can
import pytest
from typer.testing import CliRunner

from can_protocol import Decoded, State, Status, decode
from cli.main import app
from drive.control import (
    PRESETS,
    TABLE_1,
    DriveController,
    EncoderParams,
    InverterParams,
    speed_setpoints,
)
from drive.host import HostConfig, HostNode
from drive.runtime import run_realtime, unique_virtual_channel
from sim_backend.bench import MotorBench
from sim_backend.dyno import DynoNode
from sim_backend.ecu import EcuConfig, EcuNode

T_S = 1e-4


@pytest.fixture(autouse=True)
def python_sigint() -> Iterator[None]:
    """Python's own SIGINT handler (KeyboardInterrupt) during each test: a handler another test
    of the session left behind swallowed the signal, and the run went on to its end (both
    SIGINT cases, in full runs only)."""
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


def statuses(frames: list[can.Message]) -> list[Status]:
    """Every Status among the frames, in order."""
    out = []
    for m in frames:
        d = decode(m.arbitration_id, bytes(m.data))
        if isinstance(d, Decoded) and isinstance(d.message, Status):
            out.append(d.message)
    return out


@contextmanager
def bus_tap(channel: str) -> Iterator[list[can.Message]]:
    """Every frame on a virtual channel, collected by a thread while the block runs."""
    bus = can.Bus(interface="virtual", channel=channel)
    frames: list[can.Message] = []
    stop = threading.Event()

    def collect() -> None:
        while not stop.is_set():
            msg = bus.recv(timeout=0.01)
            if msg is not None:
                frames.append(msg)

    t = threading.Thread(target=collect, daemon=True)
    t.start()
    try:
        yield frames
    finally:
        stop.set()
        t.join(5)
        while (msg := bus.recv(timeout=0.0)) is not None:
            frames.append(msg)
        bus.shutdown()


def when_enabled(frames: list[can.Message], then: Callable[[], None]) -> threading.Thread:
    """A thread that calls ``then`` once the ECU's Status says OPERATION_ENABLED."""

    def watch() -> None:
        seen = 0  # frames already looked at: each poll decodes only the new ones
        for _ in range(12000):  # 120 s: a loaded machine can take long to enable
            new = frames[seen:]
            seen += len(new)
            if any(s.state is State.OPERATION_ENABLED for s in statuses(new)):
                then()
                return
            threading.Event().wait(0.01)

    t = threading.Thread(target=watch, daemon=True)
    t.start()
    return t


@contextmanager
def host_thread(channel: str) -> Iterator[HostNode]:
    """A host holding 100 r/min for a long time, in a thread, on a virtual channel."""
    ctrl = DriveController(TABLE_1, EncoderParams(), InverterParams(), PRESETS["improved"], T_S)
    host = HostNode(
        ctrl,
        speed_setpoints(lambda t: 100.0),
        60.0,
        HostConfig(T_s=T_S, feedback_timeout_s=5.0, status_timeout_s=5.0),
    )
    bus = can.Bus(interface="virtual", channel=channel)
    stop = threading.Event()
    t = threading.Thread(
        target=run_realtime,
        args=(bus, [host], 1e-3, lambda: stop.is_set() or host.done),
        daemon=True,
    )
    t.start()
    try:
        yield host
    finally:
        stop.set()
        t.join(10)
        bus.shutdown()


def sim_args(channel: str, *extra: str) -> list[str]:
    return ["sim", "-i", "virtual", "-c", channel, "--lockstep-timeout", "5", "--json", *extra]


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_drive_sim_stopped_by_a_signal_switches_off_and_says_so(signum: int) -> None:
    channel = unique_virtual_channel("safe-sim")
    with bus_tap(channel) as frames, host_thread(channel):
        watcher = when_enabled(frames, lambda: os.kill(os.getpid(), signum))
        res = CliRunner().invoke(app, sim_args(channel, "--duration", "60"))
        watcher.join(5)
    assert res.exit_code == 130, res.output
    seen = statuses(frames)
    assert any(s.state is State.OPERATION_ENABLED for s in seen)  # it was running
    assert seen[-1].state is State.SWITCH_ON_DISABLED
    summary = json.loads(res.stdout)
    assert summary["outcome"] == "interrupted"
    assert summary["final_state"] == "SWITCH_ON_DISABLED" and not summary["power_stage_on"]


def test_drive_sim_at_the_end_of_its_duration_switches_off_and_says_so() -> None:
    channel = unique_virtual_channel("safe-sim")
    with bus_tap(channel) as frames, host_thread(channel):
        res = CliRunner().invoke(app, sim_args(channel, "--duration", "1.5"))
    assert res.exit_code == 0, res.output
    seen = statuses(frames)
    assert any(s.state is State.OPERATION_ENABLED for s in seen)
    assert seen[-1].state is State.SWITCH_ON_DISABLED
    assert json.loads(res.stdout)["final_state"] == "SWITCH_ON_DISABLED"


class FailingRecvBus(can.BusABC):
    """A virtual bus whose receive side fails (the interface went away) once the drive runs;
    sending still works, so the last Status can be seen."""

    def __init__(self, channel: str, frames: list[can.Message]) -> None:
        super().__init__(channel=channel)
        self.inner = can.Bus(interface="virtual", channel=channel)
        self.frames = frames

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.inner.send(msg, timeout)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        if any(s.state is State.OPERATION_ENABLED for s in statuses(list(self.frames))):
            raise can.CanOperationError("Error receiving: Network is down [Errno 100]")
        return self.inner.recv(timeout), False

    def shutdown(self) -> None:
        self.inner.shutdown()
        super().shutdown()


def test_drive_sim_on_a_failing_bus_switches_off_and_says_so(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    channel = unique_virtual_channel("safe-sim")
    with bus_tap(channel) as frames, host_thread(channel):
        monkeypatch.setattr("cli.sim.open_bus_or_fail", lambda *a: FailingRecvBus(channel, frames))
        res = CliRunner().invoke(app, sim_args(channel, "--duration", "60"))
    assert res.exit_code == 2, res.output
    assert "Network is down" in res.stderr.strip().splitlines()[-1]
    seen = statuses(frames)
    assert any(s.state is State.OPERATION_ENABLED for s in seen)
    assert seen[-1].state is State.SWITCH_ON_DISABLED


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_drive_run_embedded_interrupted_switches_off_and_says_so(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, signum: int
) -> None:
    """The signal lands in the middle of the lockstep, at 0.2 s of the run."""
    tick = DynoNode.tick
    sent = []

    def tick_and_signal(self: DynoNode, now: float) -> list[tuple[int, bytes]]:
        if now > 0.2 and not sent:
            sent.append(now)
            os.kill(os.getpid(), signum)
        return tick(self, now)

    monkeypatch.setattr(DynoNode, "tick", tick_and_signal)
    out = tmp_path / "out"
    res = CliRunner().invoke(app, ["run", "--speed", "300", "--duration", "5", "--out", str(out)])
    assert res.exit_code == 130, res.output
    assert res.stderr.strip().splitlines()[-1] == (
        "interrupted: DISABLE_VOLTAGE sent; the ECU reports SWITCH_ON_DISABLED"
    )
    with can.LogReader(str(out / "frames.log")) as reader:
        seen = statuses(list(reader))
    assert any(s.state is State.OPERATION_ENABLED for s in seen)
    assert seen[-1].state is State.SWITCH_ON_DISABLED


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_drive_run_on_a_bus_interrupted_switches_off_and_says_so(signum: int) -> None:
    channel = unique_virtual_channel("safe-run")
    ecu = EcuNode(MotorBench(TABLE_1), EcuConfig(lockstep=True, lockstep_timeout_s=5.0))
    bus = can.Bus(interface="virtual", channel=channel)
    stop = threading.Event()
    sim = threading.Thread(
        target=run_realtime,
        args=(bus, [ecu], 1e-2, stop.is_set),
        kwargs={"first_frames": ecu.start(0.0), "tick_after_frame": True},
        daemon=True,
    )
    with bus_tap(channel) as frames:
        sim.start()
        try:
            watcher = when_enabled(frames, lambda: os.kill(os.getpid(), signum))
            args = ["run", "-i", "virtual", "-c", channel, "--speed", "100", "--duration", "60"]
            res = CliRunner().invoke(app, [*args, "--peer-timeout", "5"])
            watcher.join(5)
        finally:
            stop.set()
            sim.join(10)
            bus.shutdown()
    assert res.exit_code == 130, res.output
    seen = statuses(frames)
    assert any(s.state is State.OPERATION_ENABLED for s in seen)
    assert seen[-1].state is State.SWITCH_ON_DISABLED
    assert ecu.state is State.SWITCH_ON_DISABLED
