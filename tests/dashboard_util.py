"""The embedded dashboard of ``drive dashboard`` in this process, and a listener on its bus."""

from __future__ import annotations

import threading
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field

import can

from can_protocol import Control, LoadCommand, Message, TelemetrySpeed, decode
from cli.web.live import EmbeddedDrive, FrameRing, KeepAlive
from cli.web.server import Dashboard, ServerThread, Source
from drive.control import EncoderParams, MotorParams
from drive.files import MotorFile
from drive.runtime import unique_virtual_channel


@dataclass
class BusListener:
    """A python-can bus on the embedded drive's channel: what really went on the bus."""

    bus: can.BusABC
    messages: list[Message] = field(default_factory=list)

    def poll(self) -> list[Message]:
        """Decode what arrived since the last poll (Control, LoadCommand, TelemetrySpeed)."""
        while (msg := self.bus.recv(0.0)) is not None:
            res = decode(msg.arbitration_id, bytes(msg.data))
            if isinstance(res, tuple) and isinstance(
                res.message, (Control, LoadCommand, TelemetrySpeed)
            ):
                self.messages.append(res.message)
        return self.messages

    def requests(self) -> list[str]:
        """The CiA 402 requests seen in Control frames, by name, in order."""
        from can_protocol.values import Request

        return [Request(m.request).name for m in self.poll() if isinstance(m, Control)]


@dataclass
class Running:
    url: str
    drive: EmbeddedDrive
    listener: BusListener
    dashboard: Dashboard


@contextmanager
def embedded_dashboard(
    rate_hz: float = 2000.0, keepalive_timeout_s: float = 5.0
) -> Iterator[Running]:
    """``drive dashboard`` without a bus: server and loop threads, plus a bus listener.

    The keep-alive's timeout is longer than the dashboard's 1 s by default: on a loaded
    machine a browser can stall for a second, and the rule itself is tested with a clock of
    the test's own (test_dashboard.py).
    """
    ring = FrameRing()
    keepalive = KeepAlive(keepalive_timeout_s)
    mf = MotorFile(MotorParams(), EncoderParams())
    channel = unique_virtual_channel("dash")
    drive = EmbeddedDrive(mf, "improved", 1.0 / rate_hz, 0, ring, keepalive, 3000.0, channel)
    info = {"rate": f"{rate_hz:g} Hz"}
    source = Source(ring, "simulated", drive.node, keepalive, 1, drive.true_speed, info)
    app = Dashboard(source)
    listen = can.Bus(interface="virtual", channel=channel)
    stop = threading.Event()
    loop = threading.Thread(target=drive.run, args=(stop,), daemon=True)
    try:
        with ServerThread(app) as server:
            loop.start()
            yield Running(server.url, drive, BusListener(listen), app)
            stop.set()
            loop.join(10.0)
    finally:
        stop.set()
        listen.shutdown()
    assert drive.error is None, drive.error
