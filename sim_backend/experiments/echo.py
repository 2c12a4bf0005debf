"""The far end of the transport benchmark: answers every ping frame at once, nothing else.

``drive bench loop`` measures the real-time round trip of the whole stack (Feedback to the
VoltageCommand that answers it). Its floor is what the same runner, python-can and the kernel
cost with no control law, no codec and no plant in between: this node in one process, a pinger
(``sim_backend.experiments.perf.PingNode``) in the other, the same ``run_realtime`` loop on both
sides.

Run as ``python -m sim_backend.experiments.echo GROUP DURATION_S SPIN_US`` (``udp_multicast``).
"""

from __future__ import annotations

import os
import sys
import time

from drive.runtime import BusConfig, Frame, open_bus, realtime_process, run_realtime

PING_ID = 0x7E0
"""Identifier of a ping: outside the drive's identifiers, so no drive node acts on it."""
PONG_ID = 0x7E8
"""Identifier of the answer; its payload is the ping's."""


class EchoNode:
    """Answers each ping frame with a pong frame carrying the same payload."""

    def on_frame(self, arbitration_id: int, data: bytes, now: float) -> list[Frame]:
        """A ping in, its pong out; anything else is ignored."""
        del now
        return [(PONG_ID, data)] if arbitration_id == PING_ID else []

    def tick(self, now: float) -> list[Frame]:
        """Nothing happens on time alone."""
        del now
        return []


def main(argv: list[str]) -> int:
    """Echo on a udp_multicast group for a while (see the module docstring)."""
    group, duration_s, spin_us = argv[0], float(argv[1]), float(argv[2])
    bus = open_bus(BusConfig("udp_multicast", group))
    end = time.monotonic() + duration_s
    try:
        # The host's core, as ``drive run`` takes it; SCHED_OTHER like the host.
        with realtime_process(cpu=min(os.sched_getaffinity(0)), fifo_priority=None):
            run_realtime(
                bus,
                [EchoNode()],
                1e-3,
                lambda: time.monotonic() >= end,
                spin_s=spin_us * 1e-6,
            )
    finally:
        bus.shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
