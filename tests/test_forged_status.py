"""A Status the ECU never sent: the host that believes in a fault commands the power stage off.

Another node sends one ``Status(FAULT, OVERCURRENT)`` of the drive's node, with the next alive
counter and a correct CRC, while the drive runs. Without a key the host cannot tell it from the
ECU's own; what matters is what it does next: DISABLE_VOLTAGE (``FAULT_STOP_FRAMES`` times)
before it leaves, so that the drive is not left energised with nobody commanding it until the
ECU's watchdog. In process (lockstep) and across processes (udp_multicast).
"""

from __future__ import annotations

import subprocess
import threading
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

import can

from can_protocol import Control, Decoded, Frame, State, Status, decode, encode
from can_protocol.values import Fault, Request
from drive.control import PRESETS, TABLE_1
from drive.host import FAULT_STOP_FRAMES
from sim_backend.experiments import PAPER_SCENARIOS, run_lockstep
from tests.udp import DRIVE, drive_run, private_udp, requires_msgpack, udp_bus_args

STATUS_ID = 0x041
CONTROL_ID = 0x031
FORGED = Status(State.FAULT, Fault.OVERCURRENT, 48.0, 0)


def forged_status(last: dict[int, bytes]) -> Frame:
    """A ``Status(FAULT, OVERCURRENT)`` that follows the ECU's last one (``last``: the last
    payload of each identifier heard): its next alive counter."""
    return encode(FORGED, (last[STATUS_ID][1] & 0x0F) + 1, 1)


def is_disable_voltage(fid: int, data: bytes) -> bool:
    d = decode(fid, data)
    return (
        fid == CONTROL_ID
        and isinstance(d, Decoded)
        and isinstance(d.message, Control)
        and d.message.request is Request.DISABLE_VOLTAGE
    )


class Forger:
    """Another node on the bus: one forged frame, ``make(the last payload of each identifier
    heard)`` (by default a fault Status), once the drive has run for ``after_s``."""

    def __init__(
        self, after_s: float, make: Callable[[dict[int, bytes]], Frame] = forged_status
    ) -> None:
        self.after_s = after_s
        self.make = make
        self.last: dict[int, bytes] = {}
        self.enabled_at: float | None = None
        self.sent: Frame | None = None

    def on_frame(self, arbitration_id: int, data: bytes, now: float) -> list[Frame]:
        self.last[arbitration_id] = data
        if arbitration_id == STATUS_ID:
            d = decode(arbitration_id, data)
            enabled = isinstance(d, Decoded) and d.message.state is State.OPERATION_ENABLED
            if enabled and self.enabled_at is None:
                self.enabled_at = now
        return []

    def tick(self, now: float) -> list[Frame]:
        if self.sent or self.enabled_at is None:
            return []
        if now - self.enabled_at < self.after_s:
            return []
        self.sent = self.make(self.last)
        return [self.sent]


class Collect(can.Listener):
    def __init__(self) -> None:
        self.frames: list[tuple[int, bytes]] = []

    def on_message_received(self, msg: can.Message) -> None:
        self.frames.append((msg.arbitration_id, bytes(msg.data)))


def test_a_forged_fault_status_makes_the_host_command_the_power_stage_off() -> None:
    forger = Forger(after_s=0.02)
    log = Collect()
    sc = replace(PAPER_SCENARIOS["load_step"], duration=0.3)
    res = run_lockstep(sc, PRESETS["improved"], TABLE_1, log=log, others=[forger])
    assert forger.sent is not None
    at = log.frames.index(forger.sent)
    off = [f for f in log.frames[at:] if is_disable_voltage(*f)]
    assert len(off) >= FAULT_STOP_FRAMES  # from the host, after the forged Status
    assert "OVERCURRENT" in res.host.faults  # what it was told: it cannot know better
    assert res.ecu_fault == "NONE"  # the ECU never faulted ...
    assert res.ecu_state == "SWITCH_ON_DISABLED"  # ... and was switched off by the host


@requires_msgpack
def test_a_forged_fault_status_across_processes_is_answered_by_disable_voltage(
    tmp_path: Path,
) -> None:
    group, port, env = private_udp()
    bus_args = udp_bus_args(group, port)
    sim = subprocess.Popen(
        [*DRIVE, "sim", *bus_args, "--duration", "60"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        env=env,
        text=True,
    )
    tap = can.Bus(interface="udp_multicast", channel=group, port=port)
    frames: list[tuple[int, bytes]] = []
    forged: list[Frame] = []
    stop = threading.Event()

    def forge() -> None:
        enabled = 0
        last: dict[int, bytes] = {}
        while not stop.is_set():
            msg = tap.recv(timeout=0.05)
            if msg is None:
                continue
            frames.append((msg.arbitration_id, bytes(msg.data)))
            last[msg.arbitration_id] = bytes(msg.data)
            if msg.arbitration_id != STATUS_ID or forged:
                continue
            d = decode(msg.arbitration_id, bytes(msg.data))
            if isinstance(d, Decoded) and d.message.state is State.OPERATION_ENABLED:
                enabled += 1
                if enabled == 3:  # a few cyclic Status into the run
                    forged.append(forged_status(last))
                    tap.send(
                        can.Message(
                            arbitration_id=STATUS_ID, data=forged[0][1], is_extended_id=False
                        )
                    )

    watcher = threading.Thread(target=forge, daemon=True)
    watcher.start()
    try:
        host = drive_run(
            bus_args, env, "--peer-timeout", "1.0", "--speed", "100", "--duration", "1", "--json"
        )
    finally:
        stop.set()
        watcher.join(5)
        tap.shutdown()
        sim.terminate()
        sim.communicate(timeout=30)
    assert forged, host.stderr
    at = frames.index(forged[0])
    after = frames[at:]
    assert sum(is_disable_voltage(*f) for f in after) >= FAULT_STOP_FRAMES, host.stderr
    assert host.returncode == 3, host.stderr
    states = [
        d.message.state
        for fid, data in after
        if fid == STATUS_ID and data != forged[0][1]
        for d in [decode(fid, data)]
        if isinstance(d, Decoded)
    ]
    assert states and states[-1] is State.SWITCH_ON_DISABLED  # the sim's drive, switched off
