"""A sans-I/O bus monitor: decodes every frame with the DBC and keeps the bus's statistics.

``BusMonitor`` is fed ``(timestamp, arbitration_id, data)`` and returns a ``Record`` (decoded),
a ``Rejection`` or None (filtered out), by exactly the rules of ``codec.Receiver``; it also
keeps, per message and node, the frame count, the time span, the counter gaps and the latest
value of every signal. ``CsvLayout`` turns records into CSV cells. No bus, thread or clock:
``drive dump`` is the runner around it (its CSV and its counting: docs/running.md).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field, fields
from enum import IntEnum
from typing import Any

from .codec import (
    COUNTER_SIGNAL,
    CRC_SIGNAL,
    DATABASE,
    LAYOUTS,
    NO_COUNTER,
    REJECTION_KEYS,
    Decoded,
    Rejection,
    decode,
)
from .dbc import MAX_STANDARD_ID, NODE_BITS, NODE_MASK, check_node
from .e2e import COUNTER_MODULO, CounterCheck, E2EStatus
from .errors import InvalidInput

SignalValue = float | int | IntEnum
"""A decoded signal: float (scaled), int (raw integer) or an enumeration member."""

MESSAGE_NAMES: tuple[str, ...] = tuple(m.name for m in DATABASE.messages)
"""Every message of the DBC, in DBC order."""

FIXED_COLUMNS: tuple[str, ...] = ("timestamp", "message", "node")
"""The first CSV columns, before the signals."""

_NAME_OF_TYPE: dict[int, str] = {layout.message_type: name for name, layout in LAYOUTS.items()}


def signal_names(message: str) -> tuple[str, ...]:
    """The signals of a message in DBC order, E2E ``crc`` and ``counter`` included.

    Raises
    ------
    KeyError
        Unknown message name.
    """
    return tuple(s.name for s in DATABASE.get_message_by_name(message).signals)


def check_message_names(names: Iterable[str]) -> tuple[str, ...]:
    """Return the names, in DBC order and without repeats, if all are DBC messages.

    Raises
    ------
    InvalidInput
        One line naming the unknown message and listing the known ones.
    """
    wanted = list(names)
    for name in wanted:
        if name not in LAYOUTS:
            raise InvalidInput(f"unknown message {name!r}; the DBC has {', '.join(MESSAGE_NAMES)}")
    return tuple(n for n in MESSAGE_NAMES if n in wanted)


@dataclass(frozen=True, slots=True)
class Record:
    """One accepted frame, decoded.

    Attributes
    ----------
    timestamp : float
        The frame's timestamp, s (as given to ``BusMonitor.feed``).
    message : str
        DBC message name.
    node : int
        Node id, 1..15.
    counter : int
        E2E alive counter, 0..15, or ``NO_COUNTER`` (-1) for a message without E2E.
    crc : int or None
        The E2E CRC byte (already checked), None for a message without E2E.
    values : dict of str to SignalValue
        Every signal of the message but ``crc`` and ``counter``, SI units, by DBC name.
    lost : int
        Frames of this message and node known lost just before this one (counter gap).
    """

    timestamp: float
    message: str
    node: int
    counter: int
    crc: int | None
    values: dict[str, SignalValue]
    lost: int = 0


def _zero_rejections() -> dict[str, int]:
    return dict.fromkeys(REJECTION_KEYS, 0)


@dataclass(slots=True)
class MessageStats:
    """What the monitor knows about one message of one node.

    Attributes
    ----------
    message : str
        DBC message name.
    node : int
        Node id.
    frames : int
        Accepted frames.
    first_timestamp, last_timestamp : float or None
        Timestamps of the first and last accepted frame.
    gaps : int
        Counter discontinuities (accepted frames after a loss, and counter jumps beyond
        max_delta).
    lost : int
        Frames known lost from those gaps (a lower bound for jumps beyond max_delta).
    rejected : dict of str to int
        Rejected frames of this message and node by reason (``unknown_id`` is always 0 here:
        such frames belong to no message; see ``BusMonitor.unknown_ids``).
    latest : dict of str to SignalValue
        The latest accepted value of every signal (``counter`` included for E2E messages).
    """

    message: str
    node: int
    frames: int = 0
    first_timestamp: float | None = None
    last_timestamp: float | None = None
    gaps: int = 0
    lost: int = 0
    rejected: dict[str, int] = field(default_factory=_zero_rejections)
    latest: dict[str, SignalValue] = field(default_factory=dict)


@dataclass(frozen=True, slots=True)
class MessageSummary:
    """One message over every node, for a report.

    Attributes
    ----------
    frames : int
        Accepted frames.
    rate_hz : float
        Accepted frames per second of the capture, every node together, Hz: over one span
        for every message (the first to the last frame fed, of any kind), so that the rates
        of one capture compare; 0 before a span.
    gaps, lost : int
        Counter gaps and frames known lost.
    rejected : dict of str to int
        Rejections by reason.
    nodes : tuple of int
        The node ids seen.
    """

    frames: int
    rate_hz: float
    gaps: int
    lost: int
    rejected: dict[str, int]
    nodes: tuple[int, ...]

    @classmethod
    def over(cls, per_node: Sequence[MessageStats], span_s: float) -> MessageSummary:
        """One message's counts of each node summed; its rate over ``span_s``, s."""
        rejected = _zero_rejections()
        for s in per_node:
            for k, v in s.rejected.items():
                rejected[k] += v
        frames = sum(s.frames for s in per_node)
        return cls(
            frames=frames,
            rate_hz=frames / span_s if span_s > 0 else 0.0,
            gaps=sum(s.gaps for s in per_node),
            lost=sum(s.lost for s in per_node),
            rejected=rejected,
            nodes=tuple(sorted(s.node for s in per_node)),
        )


@dataclass(frozen=True, slots=True)
class MonitorSummary:
    """Totals of a monitoring session (see ``BusMonitor.summary``).

    Attributes
    ----------
    received : int
        Frames fed.
    accepted, ignored : int
        Frames decoded and frames left out by the filters.
    rejected : dict of str to int
        Rejections by reason: ``crc``, ``counter``, ``length``, ``unknown_id``, ``value``.
    foreign : dict of str to int
        Other devices' frames: ``extended_id`` (29-bit) and ``unknown_id`` (standard, outside
        the DBC); never rejections.
    gaps, lost : int
        Counter gaps and frames known lost, every message and node.
    messages : dict of str to MessageSummary
        Per message selected by the filters or seen (accepted or rejected), in DBC order.
    unknown_ids : dict of int to int
        Foreign frames by arbitration ID (-1 for all extended IDs).
    first_timestamp, last_timestamp : float or None
        Span of the frames fed.
    ecu_counters : dict of int to dict of str to int
        Per ECU node, what its receiver counted over the capture (``DiagnosticsTally``).
    """

    received: int
    accepted: int
    ignored: int
    rejected: dict[str, int]
    foreign: dict[str, int]
    gaps: int
    lost: int
    messages: dict[str, MessageSummary]
    unknown_ids: dict[int, int]
    first_timestamp: float | None
    last_timestamp: float | None
    ecu_counters: dict[int, dict[str, int]] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-ready form.

        ``frames_per_message`` lists every selected message (0 when none was seen);
        ``messages`` details only the messages that were accepted or rejected at least once.
        """
        return {
            "frames": {
                "received": self.received,
                "accepted": self.accepted,
                "ignored": self.ignored,
                "rejected": dict(self.rejected),
                "foreign": dict(self.foreign),
            },
            "frames_per_message": {k: m.frames for k, m in self.messages.items()},
            "counter_gaps": {"gaps": self.gaps, "lost": self.lost},
            "messages": {
                k: {
                    "frames": m.frames,
                    "rate_hz": m.rate_hz,
                    "gaps": m.gaps,
                    "lost": m.lost,
                    "rejected": dict(m.rejected),
                    "nodes": list(m.nodes),
                }
                for k, m in self.messages.items()
                if m.frames or any(m.rejected.values())
            },
            "unknown_ids": {f"0x{k:03X}": v for k, v in sorted(self.unknown_ids.items())},
            "first_timestamp": self.first_timestamp,
            "last_timestamp": self.last_timestamp,
            "ecu_counters": {str(k): dict(v) for k, v in sorted(self.ecu_counters.items())},
        }


_DIAGNOSTICS_MODULI: dict[str, int] = {
    s.name: 1 << s.length
    for s in LAYOUTS["Diagnostics"].signals
    if s.name not in (CRC_SIGNAL, COUNTER_SIGNAL)
}
"""The free-running counters of ``Diagnostics`` and their moduli (256; 16 for rejected_value)."""


class DiagnosticsTally:
    """What an ECU's receiver counted while the monitor listened, from its ``Diagnostics``.

    The frame's counters run modulo 256 (16 for ``rejected_value``) since the ECU started;
    the tally adds the difference of each frame to the previous one, so it holds the ECU's
    counts over the capture, however long, as long as no more than 255 of a kind happen
    between two frames (100 ms apart).
    """

    __slots__ = ("_last", "counts")

    def __init__(self) -> None:
        self._last: dict[str, int] | None = None
        self.counts: dict[str, int] = dict.fromkeys(_DIAGNOSTICS_MODULI, 0)

    def feed(self, values: Mapping[str, SignalValue]) -> None:
        """Take one Diagnostics frame's decoded values."""
        now = {k: int(values[k]) for k in _DIAGNOSTICS_MODULI}
        if self._last is not None:
            for k, modulus in _DIAGNOSTICS_MODULI.items():
                self.counts[k] += (now[k] - self._last[k]) % modulus
        self._last = now


def _field_names(message: str) -> tuple[str, ...]:
    return tuple(f.name for f in fields(LAYOUTS[message].cls))


class BusMonitor:
    """Decode and account for every frame of a bus; sans-I/O.

    Parameters
    ----------
    messages : iterable of str, optional
        DBC message names to decode; all by default. Frames of other known messages are
        ignored (counted in ``ignored``), as ``Receiver`` does.
    node : int or iterable of int, optional
        Only the frames of this node, or of these nodes (several axes; 1..15); every node by
        default.

    Attributes
    ----------
    messages : tuple of str
        The selected messages, DBC order.
    nodes : frozenset of int or None
        The node filter.
    stats : dict of (str, int) to MessageStats
        Per (message, node), in order of first appearance.
    rejected : dict of str to int
        Every rejection by reason (contract keys ``crc``, ``counter``, ``length``,
        ``unknown_id``, plus ``value``); ``unknown_id`` stays 0: such frames are foreign.
    foreign : dict of str to int
        Other devices' frames by kind: ``extended_id``, ``unknown_id`` (as ``Receiver``).
    unknown_ids : dict of int to int
        Foreign frames by arbitration ID (-1 for extended IDs).
    ecu : dict of int to DiagnosticsTally
        Per ECU node, its receiver's counts over the capture (from its ``Diagnostics``).
    received, accepted, ignored, gaps, lost : int
        Totals.

    Raises
    ------
    InvalidInput
        Unknown message name or invalid node id.
    """

    def __init__(
        self, messages: Iterable[str] | None = None, node: int | Iterable[int] | None = None
    ) -> None:
        self.messages = MESSAGE_NAMES if messages is None else check_message_names(messages)
        nodes = (node,) if isinstance(node, int) else node
        self.nodes = None if nodes is None else frozenset(check_node(n) for n in nodes)
        self._accept = frozenset(LAYOUTS[m].message_type for m in self.messages)
        self._fields = {m: _field_names(m) for m in MESSAGE_NAMES}
        self._checks: dict[int, CounterCheck] = {}
        self.stats: dict[tuple[str, int], MessageStats] = {}
        self.rejected: dict[str, int] = _zero_rejections()
        self.foreign: dict[str, int] = {"extended_id": 0, "unknown_id": 0}
        self.unknown_ids: dict[int, int] = {}
        self.ecu: dict[int, DiagnosticsTally] = {}
        self.received = 0
        self.accepted = 0
        self.ignored = 0
        self.gaps = 0
        self.lost = 0
        self.first_timestamp: float | None = None
        self.last_timestamp: float | None = None

    def _stats(self, message: str, node: int) -> MessageStats:
        key = (message, node)
        s = self.stats.get(key)
        if s is None:
            s = self.stats[key] = MessageStats(message, node)
        return s

    def _reject(self, reason: Rejection, stats: MessageStats | None) -> Rejection:
        self.rejected[reason.value] += 1
        if stats is not None:
            stats.rejected[reason.value] += 1
        return reason

    def feed(
        self,
        timestamp: float,
        arbitration_id: int,
        data: bytes | bytearray | memoryview,
        is_extended_id: bool = False,
    ) -> Record | Rejection | None:
        """Take one frame. Never raises.

        Parameters
        ----------
        timestamp : float
            The frame's time, s (any origin; only differences matter for rates).
        arbitration_id : int
            The frame's identifier.
        data : bytes-like
            The payload.
        is_extended_id : bool
            29-bit identifier (never ours: a foreign frame).

        Returns
        -------
        Record or Rejection or None
            The decoded frame if accepted; the reason if rejected (``UNKNOWN_ID`` for a
            foreign frame, which is counted in ``foreign``, not in ``rejected``); None if the
            filters leave it out.
        """
        self.received += 1
        if self.first_timestamp is None:
            self.first_timestamp = timestamp
        self.last_timestamp = timestamp
        if is_extended_id or not 0 <= arbitration_id <= MAX_STANDARD_ID:
            return self._foreign("extended_id", -1)
        message_type = arbitration_id >> NODE_BITS
        node = arbitration_id & NODE_MASK
        name = _NAME_OF_TYPE.get(message_type)
        if name is None or node == 0:
            return self._foreign("unknown_id", arbitration_id)
        if message_type not in self._accept or (self.nodes is not None and node not in self.nodes):
            self.ignored += 1
            return None
        stats = self._stats(name, node)
        result = decode(arbitration_id, data)
        if isinstance(result, Rejection):
            return self._reject(result, stats)
        return self._accept_frame(timestamp, arbitration_id, bytes(data[:1]), result, stats)

    def _foreign(self, kind: str, key: int) -> Rejection:
        self.foreign[kind] += 1
        self.unknown_ids[key] = self.unknown_ids.get(key, 0) + 1
        return Rejection.UNKNOWN_ID

    def _accept_frame(
        self,
        timestamp: float,
        arbitration_id: int,
        crc_byte: bytes,
        decoded: Decoded,
        stats: MessageStats,
    ) -> Record | Rejection:
        lost = 0
        counter = decoded.counter
        if counter != NO_COUNTER:
            check = self._checks.get(arbitration_id)
            if check is None:
                check = self._checks[arbitration_id] = CounterCheck(
                    LAYOUTS[stats.message].max_delta
                )
            previous = check.last
            verdict = check.check(counter)
            if verdict.status is E2EStatus.WRONG_SEQUENCE and previous is not None:
                stats.gaps += 1
                self.gaps += 1
                missing = (counter - previous - 1) % COUNTER_MODULO
                stats.lost += missing
                self.lost += missing
            if not verdict.accepted:
                return self._reject(Rejection.COUNTER, stats)
            lost = verdict.lost
            if lost:
                stats.gaps += 1
                self.gaps += 1
                stats.lost += lost
                self.lost += lost
        message = decoded.message
        values: dict[str, SignalValue] = {
            f: getattr(message, f) for f in self._fields[stats.message]
        }
        self.accepted += 1
        stats.frames += 1
        if stats.first_timestamp is None:
            stats.first_timestamp = timestamp
        stats.last_timestamp = timestamp
        if counter != NO_COUNTER:
            stats.latest["counter"] = counter
        stats.latest.update(values)
        if stats.message == "Diagnostics":
            self.ecu.setdefault(decoded.node, DiagnosticsTally()).feed(values)
        return Record(
            timestamp=timestamp,
            message=stats.message,
            node=decoded.node,
            counter=counter,
            crc=crc_byte[0] if counter != NO_COUNTER else None,
            values=values,
            lost=lost,
        )

    def summary(self) -> MonitorSummary:
        """The totals so far, per message over every node, in DBC order."""
        messages: dict[str, MessageSummary] = {}
        first, last = self.first_timestamp, self.last_timestamp
        span = last - first if first is not None and last is not None else 0.0
        for name in MESSAGE_NAMES:
            per_node = [s for (m, _), s in self.stats.items() if m == name]
            if per_node or name in self.messages:
                messages[name] = MessageSummary.over(per_node, span)
        return MonitorSummary(
            received=self.received,
            accepted=self.accepted,
            ignored=self.ignored,
            rejected=dict(self.rejected),
            foreign=dict(self.foreign),
            gaps=self.gaps,
            lost=self.lost,
            messages=messages,
            unknown_ids=dict(self.unknown_ids),
            first_timestamp=self.first_timestamp,
            last_timestamp=self.last_timestamp,
            ecu_counters={n: dict(t.counts) for n, t in self.ecu.items()},
        )


def _decimals(scale: float) -> int:
    for d in range(10):
        scaled = scale * 10**d
        if math.isclose(scaled, round(scaled), rel_tol=0.0, abs_tol=1e-9):
            return d
    return 10


def _formatter(kind: str, scale: float) -> Callable[[SignalValue], str]:
    if kind == "enum":
        return lambda v: v.name if isinstance(v, IntEnum) else str(v)
    if kind == "float":
        spec = f".{_decimals(scale)}f"
        return lambda v: format(v, spec)
    return str


_FORMATTERS: dict[str, dict[str, Callable[[SignalValue], str]]] = {
    name: {s.name: _formatter(s.kind, s.scale) for s in layout.signals}
    for name, layout in LAYOUTS.items()
}


def format_value(message: str, signal: str, value: SignalValue) -> str:
    """A signal's value as text: enum by name, scaled float with its resolution's decimals.

    Raises
    ------
    KeyError
        Unknown message or signal.
    """
    return _FORMATTERS[message][signal](value)


class CsvLayout:
    """Columns and cells of the decoded-signals CSV.

    Parameters
    ----------
    messages : sequence of str, optional
        The messages the file may hold (DBC names); all by default. The signal columns are
        the union of their signals in DBC order.

    Attributes
    ----------
    columns : tuple of str
        ``timestamp``, ``message``, ``node``, then the signal names.
    """

    def __init__(self, messages: Sequence[str] | None = None) -> None:
        selected = MESSAGE_NAMES if messages is None else check_message_names(messages)
        signals: list[str] = []
        for name in selected:
            for s in signal_names(name):
                if s not in signals:
                    signals.append(s)
        self.columns: tuple[str, ...] = FIXED_COLUMNS + tuple(signals)
        index = {c: i for i, c in enumerate(self.columns)}
        self._plan: dict[str, tuple[tuple[int, str, Callable[[SignalValue], str]], ...]] = {
            name: tuple(
                (index[f], f, _FORMATTERS[name][f]) for f in _field_names(name) if f in index
            )
            for name in selected
        }
        self._crc = index.get("crc")
        self._counter = index.get("counter")

    def cells(self, record: Record) -> list[str]:
        """The CSV cells of one record, aligned with ``columns``.

        Raises
        ------
        KeyError
            The record's message is not one of the layout's.
        """
        plan = self._plan[record.message]
        row = [""] * len(self.columns)
        row[0] = f"{record.timestamp:.6f}"
        row[1] = record.message
        row[2] = str(record.node)
        if record.counter != NO_COUNTER:
            if self._counter is not None:
                row[self._counter] = str(record.counter)
            if self._crc is not None and record.crc is not None:
                row[self._crc] = str(record.crc)
        values: Mapping[str, SignalValue] = record.values
        for i, name, fmt in plan:
            row[i] = fmt(values[name])
        return row
