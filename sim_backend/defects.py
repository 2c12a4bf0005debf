"""Simulated ECUs with one deliberate protocol defect each: what ``drive conformance`` must catch.

``defective_ecu(name, bench, config)`` builds an ``EcuNode`` (with the configuration the defect
needs) behind a ``DefectiveEcu``, a node that rewrites the frames the ECU sends or receives the
way a faulty firmware would. ``DEFECTS`` maps each name to the conformance check that catches
it; the test suite runs every one (``tests/test_conformance.py``).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace

from can_protocol import LAYOUT_OF, Control, Encoder, Feedback, Identity, decode, encode
from can_protocol.dbc import EXTENDED_FLAG
from can_protocol.e2e import e2e_crc
from sim_backend.bench import MotorBench
from sim_backend.ecu import EcuConfig, EcuNode, Frame

_Rewrite = Callable[[Frame], Frame]


def _same(frame: Frame) -> Frame:
    return frame


def _crc_over_type(frame: Frame) -> Frame:
    """CRC computed over the message type instead of the whole identifier."""
    fid, data = frame
    return fid, bytes([e2e_crc(fid >> 4, data)]) + data[1:]


def _reencode(cls: type, change: Callable[[object], object]) -> _Rewrite:
    def rewrite(frame: Frame) -> Frame:
        d = decode(*frame)
        if not isinstance(d, tuple) or type(d.message) is not cls:
            return frame
        return encode(change(d.message), d.counter, d.node)  # type: ignore[arg-type]

    return rewrite


def _stuck_counter(frame: Frame) -> Frame:
    """Feedback always sent with alive counter 0."""
    d = decode(*frame)
    if not isinstance(d, tuple) or not isinstance(d.message, Feedback):
        return frame
    return encode(d.message, 0, d.node)


def _strip_extended(frame: Frame) -> Frame:
    """The 29-bit identifier's low 11 bits taken for a standard one."""
    fid, data = frame
    return (fid & 0x7FF, data) if fid & EXTENDED_FLAG else frame


class _Renumber:
    """Every Control frame with a good CRC gets a fresh counter: repeats and jumps pass."""

    def __init__(self) -> None:
        self.counter = 0

    def __call__(self, frame: Frame) -> Frame:
        fid, data = frame
        if fid >> 4 != LAYOUT_OF[Control].message_type or len(data) < 2:
            return frame
        if e2e_crc(fid, data) != data[0]:
            return frame
        body = bytearray(data)
        body[1] = (body[1] & 0xF0) | self.counter
        self.counter = (self.counter + 1) & 0x0F
        body[0] = e2e_crc(fid, body)
        return fid, bytes(body)


@dataclass(frozen=True)
class Defect:
    """A defect: the configuration it needs, the rewrites, and the check that catches it."""

    caught_by: str
    config: dict[str, object]
    tx: Callable[[], _Rewrite] = lambda: _same
    rx: Callable[[], _Rewrite] = lambda: _same


DEFECTS: dict[str, Defect] = {
    "crc_data_id": Defect("frames.crc", {}, tx=lambda: _crc_over_type),
    "counter_stuck": Defect("frames.counter", {}, tx=lambda: _stuck_counter),
    "accepts_repeated_counter": Defect("rx.repeated_counter", {}, rx=_Renumber),
    "acts_on_extended_id": Defect("rx.extended_id", {}, rx=lambda: _strip_extended),
    "no_watchdog": Defect(
        "watchdog.command", {"max_missed_deadlines": 10**6, "watchdog_max_s": 1e3}
    ),
    "no_e2e_fault": Defect("e2e.fault", {"max_consecutive_e2e_errors": 1000}),
    "slow_status": Defect("timing.status_cycle", {"status_period_s": 0.05}),
    "wrong_protocol_version": Defect(
        "identity.protocol_version",
        {},
        tx=lambda: _reencode(Identity, lambda m: replace(m, protocol_version=1)),  # type: ignore[type-var]
    ),
    "wrong_counts_per_rev": Defect(
        "identity.counts_per_rev",
        {},
        tx=lambda: _reencode(
            Encoder,
            lambda m: replace(m, counts_per_rev=m.counts_per_rev // 4),  # type: ignore[attr-defined, type-var]
        ),
    ),
}
"""Every defect by name, with the conformance check that must catch it."""


class DefectiveEcu:
    """An ``EcuNode`` behind a defect's rewrites; a node like the ECU itself."""

    def __init__(self, ecu: EcuNode, defect: Defect) -> None:
        self.ecu = ecu
        self._tx = defect.tx()
        self._rx = defect.rx()

    def _out(self, frames: list[Frame]) -> list[Frame]:
        return [self._tx(f) for f in frames]

    def start(self, now: float) -> list[Frame]:
        """See ``EcuNode.start``."""
        return self._out(self.ecu.start(now))

    def on_frame(self, arbitration_id: int, data: bytes, now: float) -> list[Frame]:
        """See ``EcuNode.on_frame``."""
        return self._out(self.ecu.on_frame(*self._rx((arbitration_id, data)), now))

    def tick(self, now: float) -> list[Frame]:
        """See ``EcuNode.tick``."""
        return self._out(self.ecu.tick(now))

    def deadline(self, now: float) -> list[Frame]:
        """See ``EcuNode.deadline``."""
        return self._out(self.ecu.deadline(now))


def defective_ecu(name: str, bench: MotorBench, config: EcuConfig) -> DefectiveEcu:
    """The ECU with defect ``name`` (a key of ``DEFECTS``)."""
    defect = DEFECTS[name]
    return DefectiveEcu(EcuNode(bench, replace(config, **defect.config)), defect)  # type: ignore[arg-type]
