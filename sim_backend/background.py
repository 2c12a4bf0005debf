"""Other devices on the drive's bus: a background-traffic node, sans-I/O like the others.

``BackgroundNode`` puts other devices' traffic on the bus at a chosen load (standard frames
outside the protocol and J1939-style extended ones, some aliasing the drive's identifiers), from
one seeded generator, so that the stack is tested as it will run: every one of these frames must
be foreign to the host and the ECU. What it sends is in docs/running.md (``--background``); time
is the ``now`` of ``tick``.
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass

from can_protocol import (
    EXTENDED_FLAG,
    LAYOUT_OF,
    Control,
    Frame,
    HostHeartbeat,
    Rejection,
    VoltageCommand,
    decode,
    frame_id,
)
from can_protocol.budget import classic_frame_bits
from can_protocol.errors import InvalidInput

MAX_LOAD_PERCENT = 30.0
"""Highest background load offered: what a busy shared bus carries besides a drive."""

J1939_PGNS = (0xF004, 0xF003, 0xFEF1, 0xFEEE, 0xFEF2)
"""EEC1, EEC2, CCVS, ET1, LFE: broadcasts found on most J1939 buses."""

FOREIGN_STANDARD_IDS: tuple[int, ...] = tuple(
    i for i in range(0x800) if decode(i, b"") is Rejection.UNKNOWN_ID
)
"""Every standard identifier that is not one of the protocol's (for any node)."""


@dataclass(frozen=True)
class BackgroundConfig:
    """Traffic of the other devices.

    Parameters
    ----------
    load_percent : float
        Bus load of the background traffic, percent of ``bitrate`` (0 < load <= 30).
    bitrate : int
        Nominal bitrate the load refers to, bit/s (a virtual or UDP bus has none of its own).
    seed : int
        Seed of the frame generator.
    node_id : int
        The drive's node id, whose identifiers the traffic imitates without using them.
    """

    load_percent: float
    bitrate: int = 1_000_000
    seed: int = 0
    node_id: int = 1

    def __post_init__(self) -> None:
        if not (math.isfinite(self.load_percent) and 0 < self.load_percent <= MAX_LOAD_PERCENT):
            raise InvalidInput(
                f"background load must lie in (0, {MAX_LOAD_PERCENT:g}] %, got {self.load_percent}"
            )
        if self.bitrate <= 0:
            raise InvalidInput(f"bitrate must be positive, got {self.bitrate}")


class BackgroundNode:
    """Other devices' frames at a chosen bus load; hears nothing, sends on time.

    Parameters
    ----------
    config : BackgroundConfig
        Load, bitrate, seed and the drive's node id.

    Attributes
    ----------
    sent : int
        Frames sent so far.
    bits : int
        Their worst-case length in bits, all together.
    """

    def __init__(self, config: BackgroundConfig) -> None:
        self.config = config
        self._rng = random.Random(config.seed)
        self._bit_time = 100.0 / (config.load_percent * config.bitrate)  # bus s per frame bit
        node = config.node_id
        low = [i for i in FOREIGN_STANDARD_IDS if i & 0xF == node]
        # The drive's node nibble on foreign types: one in two standard frames.
        self._standard = (FOREIGN_STANDARD_IDS, tuple(low))
        self._aliases = tuple(
            frame_id(LAYOUT_OF[c].message_type, node)
            for c in (Control, VoltageCommand, HostHeartbeat)
        )
        self._next: float | None = None
        self.sent = 0
        self.bits = 0

    def start(self) -> list[Frame]:
        """Nothing before the first tick, which sets the origin of the schedule."""
        return []

    def on_frame(self, arbitration_id: int, data: bytes, now: float) -> list[Frame]:
        """Other devices do not answer the drive."""
        del arbitration_id, data, now
        return []

    def tick(self, now: float) -> list[Frame]:
        """The frames due by ``now``."""
        if self._next is None:
            self._next = now
        out: list[Frame] = []
        while self._next <= now:
            frame, bits = self._frame()
            out.append(frame)
            self.sent += 1
            self.bits += bits
            self._next += bits * self._bit_time
        return out

    def _frame(self) -> tuple[Frame, int]:
        rng = self._rng
        if rng.random() < 0.5:
            ids = self._standard[rng.random() < 0.5]
            n = rng.randint(0, 8)
            fid = ids[rng.randrange(len(ids))]
            return (fid, rng.randbytes(n)), classic_frame_bits(n)
        priority = rng.choice((3, 6))
        pgn = J1939_PGNS[rng.randrange(len(J1939_PGNS))]
        fid = (priority << 26) | (pgn << 8) | rng.randrange(254)
        if rng.random() < 0.5:
            fid = (fid & ~0x7FF) | self._aliases[rng.randrange(len(self._aliases))]
        return (fid | EXTENDED_FLAG, rng.randbytes(8)), classic_frame_bits(8, extended=True)
