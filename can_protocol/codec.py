"""The hot-path codec: messages to frames and back, with E2E, precompiled from the DBC.

At import, small functions specialised for every message are generated from the DBC (read with
cantools) and compiled once; ``generated_source(name)`` shows one. Besides ``encode`` and
``decode``, a node's per-period frames go out from field values (``Transmitter.sender``) and
come in as field values (``Receiver.unpack``). Encoding saturates, a NaN raises ``ValueError``,
decoding never raises; how and why is in docs/design.md ("Protocol contract").
"""

from __future__ import annotations

import re
import struct
import typing
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, fields
from enum import Enum, IntEnum
from functools import partial
from types import MappingProxyType
from typing import Any, NamedTuple

from cantools.database import Database
from cantools.database import Message as DbcMessage

from . import e2e
from .dbc import (
    DATA_ID_ATTRIBUTE,
    DEFAULT_NODE,
    MAX_DELTA_ATTRIBUTE,
    MAX_STANDARD_ID,
    NODE_BITS,
    NODE_MASK,
    PROTOCOL_VERSION_ATTRIBUTE,
    check_node,
    load_database,
)
from .messages import MESSAGE_CLASSES, Message

Frame = tuple[int, bytes]
"""One classic CAN frame as the cores exchange it: (arbitration id, payload). An extended
identifier carries ``EXTENDED_FLAG``."""

CRC_SIGNAL = "crc"
COUNTER_SIGNAL = "counter"
SECOC_SIGNALS = ("authenticated", "freshness", "mac")
"""Signals of an authenticated message that ``secoc`` writes: the codec sends them as 0."""
SECOC_LAYOUT = {"authenticated": (12, 1), "freshness": (24, 8), "mac": (32, 32)}
"""Start bit and width of the SecOC signals with a 32-bit MAC (``Control``, ``HostHeartbeat``)."""
SECOC_LAYOUT_24 = {"authenticated": (12, 1), "freshness": (32, 8), "mac": (40, 24)}
"""The same with a 24-bit MAC (``SecuredSetpoint``): the freshness byte moves up one."""

NO_COUNTER = -1
"""``Decoded.counter`` of a message without E2E protection (``LoadCommand``)."""

_RESULT_OK = e2e.RESULT_OK


class Rejection(Enum):
    """Why a frame was rejected; the value is the key of the rejection counters."""

    UNKNOWN_ID = "unknown_id"
    """Extended ID, ID above 0x7FF, node id 0 or a message type that the DBC does not define.

    ``decode`` returns it; a ``Receiver`` counts such frames as ``foreign`` instead (other
    devices' traffic), never as rejections."""
    LENGTH = "length"
    """DLC differs from the DBC's."""
    CRC = "crc"
    """E2E CRC mismatch."""
    COUNTER = "counter"
    """Repeated alive counter or one that jumped by more than max_delta (``Receiver`` only)."""
    VALUE = "value"
    """Correct CRC but an enumerated signal holds a value outside its DBC value table."""
    AUTH = "auth"
    """SecOC: the MAC does not verify with a freshness value newer than the last accepted one
    (a replayed, reordered or forged frame), or the frame is not authenticated where it must
    be. Never returned by ``decode``; counted by the receiver that checks it."""


REJECTION_KEYS: tuple[str, ...] = tuple(r.value for r in Rejection)
"""Keys of ``Receiver.rejected``: crc, counter, length, unknown_id (contract) and value."""

FOREIGN_KEYS: tuple[str, ...] = ("extended_id", "unknown_id", "not_addressed")
"""Keys of ``Receiver.foreign``: frames of other devices, which a node never acts on and which
never count as errors: extended (29-bit) identifiers, standard identifiers outside the DBC
(node 0 or an undefined message type), and the protocol's frames not addressed to this receiver
(another node id, or a message type it does not take)."""


class Decoded(NamedTuple):
    """A frame that passed the codec's checks.

    A NamedTuple rather than a dataclass: it is built for every received frame and tuple
    construction costs about half as much.

    Attributes
    ----------
    message : Message
        The decoded message, SI units.
    node : int
        Node id from the arbitration ID, 1..15.
    counter : int
        E2E alive counter, 0..15, or ``NO_COUNTER`` (-1) for a message without E2E.
    """

    message: Message
    node: int
    counter: int


class Checked(NamedTuple):
    """A frame that passed the codec's checks, not decoded (``Receiver.verify``).

    Attributes
    ----------
    node : int
        Node id from the arbitration ID, 1..15.
    counter : int
        E2E alive counter, 0..15, or ``NO_COUNTER`` (-1) for a message without E2E.
    """

    node: int
    counter: int


@dataclass(frozen=True, slots=True)
class SignalLayout:
    """One signal as the codec uses it, read from the DBC.

    Attributes
    ----------
    name : str
        DBC signal name (= dataclass field name).
    start, length : int
        Little-endian start bit (LSB) and width, bits.
    signed : bool
        Two's complement raw value.
    scale, offset : float
        physical = raw * scale + offset.
    minimum, maximum : float
        Physical range used for saturation: the DBC range intersected with the raw range.
    kind : str
        ``"float"``, ``"int"`` or ``"enum"``, from the dataclass field type; ``"secoc"`` for
        a SecOC signal (sent as 0 by the codec).
    unit : str
        DBC unit string.
    """

    name: str
    start: int
    length: int
    signed: bool
    scale: float
    offset: float
    minimum: float
    maximum: float
    kind: str
    unit: str


@dataclass(frozen=True, slots=True)
class MessageLayout:
    """One message as the codec uses it, read from the DBC.

    Attributes
    ----------
    name : str
        DBC message name (= class name).
    cls : type
        The message dataclass.
    message_type : int
        Type number, ID bits 10..4.
    dlc : int
        Payload length, bytes.
    e2e : bool
        CRC in byte 0 and alive counter in byte 1 bits 0..3.
    max_delta : int
        Largest accepted counter step (0 when not protected).
    secoc : bool
        Carries SecOC's ``authenticated`` flag, ``freshness`` and ``mac`` (``secoc.py``).
    signals : tuple of SignalLayout
        The message's signals, E2E signals included, by start bit.
    mac_bytes : int
        SecOC's truncated MAC length, bytes (4, or 3 for ``SecuredSetpoint``); 0 without.
    cycle_time_s : float or None
        The DBC's ``GenMsgCycleTime``, s; None for frames sent every period or on event.
    """

    name: str
    cls: type
    message_type: int
    dlc: int
    e2e: bool
    max_delta: int
    secoc: bool
    signals: tuple[SignalLayout, ...]
    mac_bytes: int = 0
    cycle_time_s: float | None = None

    def frame_id(self, node_id: int = DEFAULT_NODE) -> int:
        """Arbitration ID (= E2E data ID) of this message for a node."""
        return (self.message_type << NODE_BITS) | check_node(node_id)


_STRUCT_CODES = {(8, False): "B", (8, True): "b", (16, False): "H", (16, True): "h"}
_STRUCT_CODES.update({(32, False): "I", (32, True): "i"})
_SIZES = {"B": 1, "b": 1, "x": 1, "H": 2, "h": 2, "I": 4, "i": 4}


def _raw_range(length: int, signed: bool) -> tuple[int, int]:
    if signed:
        return -(1 << (length - 1)), (1 << (length - 1)) - 1
    return 0, (1 << length) - 1


def _field_kinds(cls: type) -> dict[str, tuple[str, type[IntEnum] | None]]:
    hints = typing.get_type_hints(cls)
    kinds: dict[str, tuple[str, type[IntEnum] | None]] = {}
    for f in fields(cls):
        t = hints[f.name]
        if isinstance(t, type) and issubclass(t, IntEnum):
            kinds[f.name] = ("enum", t)
        elif t is int:
            kinds[f.name] = ("int", None)
        elif t is float:
            kinds[f.name] = ("float", None)
        else:
            raise TypeError(f"{cls.__name__}.{f.name}: unsupported field type {t!r}")
    return kinds


def _signal_layout(sig: Any, kind: str) -> SignalLayout:
    if sig.byte_order != "little_endian":
        raise ValueError(f"signal {sig.name}: only little-endian signals are supported")
    raw_lo, raw_hi = _raw_range(sig.length, sig.is_signed)
    scale, offset = sig.scale, sig.offset
    lo, hi = raw_lo * scale + offset, raw_hi * scale + offset
    if sig.minimum is not None:
        lo = max(lo, sig.minimum)
    if sig.maximum is not None:
        hi = min(hi, sig.maximum)
    return SignalLayout(
        name=sig.name,
        start=sig.start,
        length=sig.length,
        signed=sig.is_signed,
        scale=scale,
        offset=offset,
        minimum=lo,
        maximum=hi,
        kind=kind,
        unit=sig.unit or "",
    )


def _protection(msg: DbcMessage, field_names: set[str]) -> tuple[bool, bool]:
    """Whether a message has E2E and SecOC, checked against its dataclass's fields.

    The DBC must hold the fields and exactly the protection signals: both E2E signals or
    none, all SecOC signals or none, and SecOC only with E2E.
    """
    names = {s.name for s in msg.signals}
    e2e_protected = CRC_SIGNAL in names
    if e2e_protected != (COUNTER_SIGNAL in names):
        raise ValueError(f"{msg.name}: E2E needs both a crc and a counter signal")
    secoc = set(SECOC_SIGNALS) <= names
    if not secoc and names & set(SECOC_SIGNALS):
        raise ValueError(f"{msg.name}: SecOC needs all of {', '.join(SECOC_SIGNALS)}")
    if secoc and not e2e_protected:
        raise ValueError(f"{msg.name}: SecOC needs E2E protection")
    expected = names - {CRC_SIGNAL, COUNTER_SIGNAL} - (set(SECOC_SIGNALS) if secoc else set())
    if expected != field_names:
        raise ValueError(
            f"{msg.name}: DBC signals {sorted(expected)} != fields {sorted(field_names)}"
        )
    return e2e_protected, secoc


def _signal_layouts(
    msg: DbcMessage, kinds: Mapping[str, tuple[str, type[IntEnum] | None]], secoc: bool
) -> tuple[SignalLayout, ...]:
    """A message's signals by start bit, each with its kind (E2E signals are ``"int"``)."""
    signals = []
    placed = {s.name: (s.start, s.length) for s in msg.signals if s.name in SECOC_LAYOUT}
    if secoc and placed not in (SECOC_LAYOUT, SECOC_LAYOUT_24):
        raise ValueError(
            f"{msg.name}: SecOC signals are {SECOC_LAYOUT} or {SECOC_LAYOUT_24}, got {placed}"
        )
    for sig in sorted(msg.signals, key=lambda s: s.start):
        if secoc and sig.name in SECOC_LAYOUT:
            kind = "secoc"
        else:
            kind = kinds[sig.name][0] if sig.name in kinds else "int"
        signals.append(_signal_layout(sig, kind))
    return tuple(signals)


def _e2e_max_delta(msg: DbcMessage, signals: tuple[SignalLayout, ...]) -> int:
    """The largest counter step of an E2E-protected message, its E2E layout checked."""
    by_name = {s.name: s for s in signals}
    crc, ctr = by_name[CRC_SIGNAL], by_name[COUNTER_SIGNAL]
    if (crc.start, crc.length, ctr.start, ctr.length) != (0, 8, 8, 4):
        raise ValueError(f"{msg.name}: E2E needs crc at bits 0..7 and counter at bits 8..11")
    attributes = msg.dbc.attributes if msg.dbc is not None else {}
    data_id = attributes[DATA_ID_ATTRIBUTE].value if DATA_ID_ATTRIBUTE in attributes else -1
    if data_id != msg.frame_id:
        raise ValueError(f"{msg.name}: {DATA_ID_ATTRIBUTE} must equal the frame ID")
    max_delta = 0
    if MAX_DELTA_ATTRIBUTE in attributes:
        max_delta = int(attributes[MAX_DELTA_ATTRIBUTE].value)
    e2e.CounterCheck(max_delta)  # validates the range at import
    return max_delta


def _message_layout(msg: DbcMessage, cls: type) -> MessageLayout:
    kinds = _field_kinds(cls)
    e2e_protected, secoc = _protection(msg, set(kinds))
    signals = _signal_layouts(msg, kinds, secoc)
    return MessageLayout(
        name=msg.name,
        cls=cls,
        message_type=msg.frame_id >> NODE_BITS,
        dlc=msg.length,
        e2e=e2e_protected,
        max_delta=_e2e_max_delta(msg, signals) if e2e_protected else 0,
        secoc=secoc,
        signals=signals,
        mac_bytes=next((s.length // 8 for s in signals if s.name == "mac"), 0),
        cycle_time_s=msg.cycle_time / 1000.0 if msg.cycle_time else None,
    )


class _Piece(NamedTuple):
    """Bits ``[at_signal, at_signal + bits)`` of a signal, at bit ``at_slot`` of a slot."""

    signal: SignalLayout
    at_slot: int
    at_signal: int
    bits: int


class _Slot(NamedTuple):
    """A struct field of the payload: one aligned signal, one byte holding sub-byte signals (or
    the first bits of an unsigned signal that runs on), or the aligned rest of such a signal."""

    code: str
    pieces: tuple[_Piece, ...]

    @property
    def signals(self) -> tuple[SignalLayout, ...]:
        return tuple(p.signal for p in self.pieces)


def _slots(layout: MessageLayout) -> list[_Slot]:
    slots: list[_Slot] = []
    byte = 0
    signals = list(layout.signals)
    carry: list[_Piece] = []  # the last bits of a signal begun in the byte before
    while byte < layout.dlc:
        first = signals[0] if signals else None
        if (
            not carry
            and first is not None
            and first.start == 8 * byte
            and first.length in (8, 16, 32)
        ):
            piece = _Piece(first, 0, 0, first.length)
            slots.append(_Slot(_STRUCT_CODES[(first.length, first.signed)], (piece,)))
            signals.pop(0)
            byte += first.length // 8
            continue
        for slot in _byte_slots(layout.name, signals, byte, carry):
            slots.append(slot)
            byte += _SIZES[slot.code]
    if signals or carry:
        raise ValueError(f"{layout.name}: signals beyond the DLC: {[s.name for s in signals]}")
    return slots


def _byte_slots(
    name: str, signals: list[SignalLayout], byte: int, carry: list[_Piece]
) -> list[_Slot]:
    """The slot of a byte that no aligned signal starts at, taking its signals off ``signals``,
    followed by the aligned rest of a signal that runs on, if one does.

    ``carry`` holds the low bits of this byte that an unsigned signal aligned on the byte
    before runs into (a 12-bit field: byte, then a nibble); it is emptied here and refilled
    with such a signal's rest for the next byte."""
    inside: list[_Piece] = list(carry)
    carry.clear()
    rest: list[_Slot] = []
    while signals and signals[0].start // 8 == byte:
        s = signals.pop(0)
        shift = s.start % 8
        if shift == 0 and 8 < s.length < 16 and not s.signed and not inside:
            # An unsigned signal from this byte into the low bits of the next one.
            inside.append(_Piece(s, 0, 0, 8))
            carry.append(_Piece(s, 0, 8, s.length - 8))
            break
        if (s.start + s.length - 1) // 8 == byte and not s.signed:
            inside.append(_Piece(s, shift, 0, s.length))
            continue
        # An unsigned signal from inside this byte up to the end of 1, 2 or 4 more bytes
        # (e.g. a 20-bit count after a 4-bit counter, or a 24-bit MAC from a byte's start):
        # its head here, its rest aligned.
        head = 8 - shift
        if s.signed or (shift == 0 and inside) or (s.length - head) not in (8, 16, 32):
            raise ValueError(f"{name}.{s.name}: unsupported (unaligned) layout")
        inside.append(_Piece(s, shift, 0, head))
        tail = s.length - head
        rest = [_Slot(_STRUCT_CODES[(tail, False)], (_Piece(s, 0, head, tail),))]
    return [_Slot("B" if inside else "x", tuple(inside)), *rest]


def _clamp_lines(var: str, lo: object, hi: object) -> list[str]:
    return [f"    if {var} > {hi!r}: {var} = {hi!r}", f"    elif {var} < {lo!r}: {var} = {lo!r}"]


def _raw_expr(s: SignalLayout, var: str) -> str:
    """Physical -> raw of a float field, written as cantools computes it (identical results)."""
    if s.scale == 1 and s.offset == 0:
        return f"round({var})"
    if s.offset == 0:
        return f"round({var} / {s.scale!r})"
    return f"round(({var} - {s.offset!r}) / {s.scale!r})"


def _phys_expr(s: SignalLayout, raw: str) -> str:
    if s.kind != "float":
        return raw
    if s.offset == 0:
        return f"{raw} * {float(s.scale)!r}"
    return f"{raw} * {float(s.scale)!r} + {float(s.offset)!r}"


def _crc_expr(layout: MessageLayout, slots: list[_Slot], values: list[str | None]) -> str:
    """The E2E CRC register of a frame, before the final XOR, from its struct fields' values.

    One term per field (``e2e.crc_terms``: ``_P<after>`` for a byte, ``_W<after>`` for a 16-bit
    word, two words for 32 bits) and the start register's (``_S<n>[fid]``), where a generic
    CRC would take one table step per byte after unpacking them. ``values[i]`` is the
    expression of slot i's raw value; None for an encoder's padding, whose zero bytes add
    nothing. Slot 0 is the CRC itself.
    """
    n = layout.dlc - 1
    terms = [f"_S{n}[fid]"]
    at = 1
    for slot, value in zip(slots[1:], values[1:], strict=True):
        size = _SIZES[slot.code]
        after = n - (at + size - 1)  # bytes after the field's last
        if value is not None:
            if size == 1:
                terms.append(f"_P{after}[{value}]")
            elif size == 2:
                terms.append(f"_W{after}[{value}]")
            else:
                terms.append(f"_W{after + 2}[{value} & 65535] ^ _W{after}[{value} >> 16]")
        at += size
    return " ^ ".join(terms)


def _crc_table(name: str) -> tuple[int, ...]:
    """A table that ``_crc_expr`` names: ``_P<after>``, ``_W<after>`` or ``_S<n>``."""
    kind, number = name[1], int(name[2:])
    if kind == "S":
        terms = e2e.crc_terms(number - 1)
        return tuple(terms[s] for s in _START)
    return e2e.crc_terms(number, 2 if kind == "W" else 1)


def _raw_lines(s: SignalLayout, value_of: str) -> list[str]:
    """An encoder's lines that set a signal's raw value ``r_<start>``: clamped and scaled."""
    var = f"r_{s.start}"
    if s.name == COUNTER_SIGNAL:
        return [f"    {var} = counter & 15"]
    if s.kind == "secoc":
        return [f"    {var} = 0"]
    lo, hi = (s.minimum, s.maximum) if s.kind == "float" else _int_range(s)
    lines = [f"    {var} = {value_of.format(s.name)}", *_clamp_lines(var, lo, hi)]
    if s.kind == "float":
        lines.append(f"    {var} = {_raw_expr(s, var)}")
    return lines


def _piece_expr(p: _Piece) -> str:
    """A piece's bits of its signal's raw value, moved to their place in the slot."""
    part = f"r_{p.signal.start}"
    if p.at_signal:
        part = f"({part} >> {p.at_signal})"
    elif p.bits < p.signal.length:
        part = f"({part} & {(1 << p.bits) - 1})"
    return f"({part} << {p.at_slot})" if p.at_slot else part


def _encoder_lines(layout: MessageLayout, slots: list[_Slot], value_of: str) -> list[str]:
    """The body of an encoder: clamp, scale and pack the fields, then the CRC.

    ``value_of`` formats a field name into the expression that reads its value; ``counter`` and
    ``fid`` are in scope: the same body serves ``_encode_`` (from a message) and ``_send_``
    (from the field values).
    """
    name = layout.name
    lines = []
    pack_args = []
    crc_values: list[str | None] = [None]
    for slot in slots[1:] if layout.e2e else slots:
        if slot.code == "x":
            crc_values.append(None)
            continue
        for p in slot.pieces:
            if p.at_signal == 0:  # a signal's first piece: its raw value, once
                lines += _raw_lines(p.signal, value_of)
        arg = " | ".join(_piece_expr(p) for p in slot.pieces)
        if layout.e2e and not arg.isidentifier():  # read twice: by the CRC and by pack
            lines.append(f"    a_{len(crc_values)} = {arg}")
            arg = f"a_{len(crc_values)}"
        pack_args.append(arg)
        crc_values.append(arg)
    if layout.e2e:
        lines += [
            f"    crc = {_crc_expr(layout, slots, crc_values)} ^ 255",
            f"    return fid, _PACK_{name}(crc, {', '.join(pack_args)})",
        ]
    else:
        lines.append(f"    return fid, _PACK_{name}({', '.join(pack_args)})")
    return lines


class _Decoding(NamedTuple):
    """The body of a decoder, in the parts that its variants (decode, fields, check) share.

    Attributes
    ----------
    length : list of str
        The length test.
    unpack : list of str
        One struct call for every field (the CRC and, with E2E, padding included, which the
        CRC covers), then the CRC test.
    enums : list of str
        The enumerations' lookups, each returning the ``Rejection`` of a value not in the table.
    values : dict of str to str
        The expression of each field's value, by field name.
    counter : str
        The expression of the alive counter.
    """

    length: list[str]
    unpack: list[str]
    enums: list[str]
    values: dict[str, str]
    counter: str


def _grouped(expr: str) -> str:
    """An expression in parentheses unless it is one name or number."""
    return f"({expr})" if " " in expr else expr


def _piece_raw(i: int, slot: _Slot, p: _Piece) -> str:
    """A piece's bits as unpacked into ``v<i>``, taken out of a byte that holds several."""
    raw = f"v{i}"
    if slot.code == "B" and p.bits < 8:
        shifted = f"(v{i} >> {p.at_slot})" if p.at_slot else raw
        raw = f"{shifted} & {(1 << p.bits) - 1}"
    return raw


def _field_values(
    layout: MessageLayout, slots: list[_Slot]
) -> tuple[list[str], dict[str, str], str]:
    """The enumeration lookups, each field's value and the alive counter of a decoder."""
    lines = []
    values: dict[str, str] = {}
    counter_expr = str(NO_COUNTER)
    split: dict[str, str] = {}
    for i, slot in enumerate(slots):
        if slot.code == "x" or (layout.e2e and i == 0):
            continue
        for p in slot.pieces:
            s = p.signal
            raw = _piece_raw(i, slot, p)
            if p.bits < s.length:
                # A signal in two slots: its head (this byte), then its rest (the next slot).
                if p.at_signal == 0:
                    split[s.name] = raw
                    continue
                raw = f"({split.pop(s.name)}) | ({_grouped(raw)} << {p.at_signal})"
            if s.name == COUNTER_SIGNAL:
                counter_expr = _grouped(raw)
            elif s.kind == "secoc":
                continue
            elif s.kind == "enum":
                lines += [
                    f"    e_{s.name} = _ENUM_{layout.name}_{s.name}.get({raw})",
                    f"    if e_{s.name} is None:",
                    "        return _VALUE",
                ]
                values[s.name] = f"e_{s.name}"
            else:
                values[s.name] = _phys_expr(s, _grouped(raw))
    return lines, values, counter_expr


def _decoding(layout: MessageLayout, slots: list[_Slot]) -> _Decoding:
    """The parts of a message's decoders (see ``_Decoding``)."""
    length = [f"    if len(data) != {layout.dlc}:", "        return _LENGTH"]
    if layout.e2e:
        unpack_vars = ["crc", *(f"v{i}" for i in range(1, len(slots)))]
    else:
        unpack_vars = [f"v{i}" for i, slot in enumerate(slots) if slot.code != "x"]
    target = ", ".join(unpack_vars) + ("," if len(unpack_vars) == 1 else "")
    unpack = [f"    {target} = _UNPACK_{layout.name}(data)"]
    if layout.e2e:
        crc = _crc_expr(layout, slots, list(unpack_vars))
        unpack += [f"    if {crc} ^ 255 != crc:", "        return _CRC"]
    return _Decoding(length, unpack, *_field_values(layout, slots))


def _generate(layout: MessageLayout) -> str:
    """Python source of one message's generated functions.

    ``_encode_<name>(m, counter, node)`` and ``_send_<name>(alive, fid, *fields)`` (the field
    values in field order and the arbitration ID; advances the ``AliveCounter`` ``alive``)
    encode. ``_decode_<name>(fid, data)`` returns a ``Decoded``, ``_fields_<name>`` the field
    values followed by the alive counter, ``_check_<name>`` a ``Checked``; each returns the
    ``Rejection`` instead if the frame fails.
    """
    slots = _slots(layout)
    name = layout.name
    field_names = [f.name for f in fields(layout.cls)]
    params = ", ".join(f"f_{f}" for f in field_names)
    body = _decoding(layout, slots)
    decode = [*body.length, *body.unpack, *body.enums]
    # Checking: the same tests (length, CRC, enumerations), without building the message
    # (without enumerations, checking ends with the CRC; without E2E, it unpacks nothing).
    if any(s.kind == "enum" for s in layout.signals):
        check = decode
    else:
        check = [*body.length, *body.unpack] if layout.e2e else body.length
    node_counter = f"fid & {NODE_MASK}, {body.counter}"
    lines = [
        f"def _encode_{name}(m, counter, node):",
        "    if not 0 < node < 16:",
        "        raise ValueError(f'node id must be in 1..15, got {node!r}')",
        f"    fid = {layout.message_type << NODE_BITS} | node",
        *_encoder_lines(layout, slots, "m.{}"),
        "",
        "",
        # A Transmitter's sender, bound to its checked node's arbitration ID.
        f"def _send_{name}(alive, fid, {params}):",
        "    counter = alive.value",
        "    alive.value = (counter + 1) & 15",
        *_encoder_lines(layout, slots, "f_{}"),
        "",
        "",
        # The instance is built as pickle does, through object.__new__ and the slot
        # descriptors: a frozen dataclass's __init__ goes through object.__setattr__ per field
        # and costs twice as much. The message classes have no __post_init__, so the result is
        # the same object. The NamedTuples are built by tuple.__new__, without their
        # Python-level __new__.
        f"def _decode_{name}(fid, data):",
        *decode,
        f"    o = _new(_CLS_{name})",
        *(f"    _SET_{name}_{f}(o, {body.values[f]})" for f in field_names),
        f"    return _tuple_new(_Decoded, (o, {node_counter}))",
        "",
        "",
        f"def _fields_{name}(fid, data):",
        *decode,
        f"    return {', '.join(body.values[f] for f in field_names)}, {body.counter}",
        "",
        "",
        f"def _check_{name}(fid, data):",
        *check,
        f"    return _tuple_new(_Checked, ({node_counter}))",
    ]
    return "\n".join(lines) + "\n"


def _int_range(s: SignalLayout) -> tuple[int, int]:
    raw_lo, raw_hi = _raw_range(s.length, s.signed)
    # A DBC range narrower than the raw field also limits what is sent.
    lo = max(raw_lo, round((s.minimum - s.offset) / s.scale))
    hi = min(raw_hi, round((s.maximum - s.offset) / s.scale))
    return lo, hi


_Encoder = Callable[[Any, int, int], tuple[int, bytes]]
_Sender = Callable[..., tuple[int, bytes]]
_Decoder = Callable[[int, Any], Decoded | Rejection]
_Unpacker = Callable[[int, Any], tuple[Any, ...] | Rejection]
_Checker = Callable[[int, Any], Checked | Rejection]


class _Compiled(NamedTuple):
    """The generated functions of every message: by class, or by message type (None where the
    DBC defines no message)."""

    layouts: dict[str, MessageLayout]
    encoders: dict[type, _Encoder]
    senders: dict[type, _Sender]
    decoders: list[_Decoder | None]
    unpackers: list[_Unpacker | None]
    checkers: list[_Checker | None]
    sources: dict[str, str]


def _enum_tables(msg: DbcMessage, cls: type) -> dict[str, dict[int, IntEnum]]:
    """Raw value -> member of each enumerated field, by field name, checked against the DBC."""
    tables = {}
    for f_name, (kind, enum_cls) in _field_kinds(cls).items():
        if kind == "enum" and enum_cls is not None:
            dbc_choices: Mapping[int, object] = msg.get_signal_by_name(f_name).choices or {}
            table = {int(v): enum_cls(int(v)) for v in dbc_choices}
            wanted = {int(e): e.name for e in enum_cls}
            if {k: str(v) for k, v in dbc_choices.items()} != wanted:
                raise ValueError(f"{msg.name}.{f_name}: DBC VAL_ table != {enum_cls.__name__}")
            tables[f_name] = table
    return tables


def _namespace(layout: MessageLayout, slots: list[_Slot], msg: DbcMessage) -> dict[str, Any]:
    """The globals of a message's generated functions, but for the CRC tables."""
    name, cls = layout.name, layout.cls
    codes = "".join(s.code for s in slots)
    namespace: dict[str, Any] = {
        "_LENGTH": Rejection.LENGTH,
        "_CRC": Rejection.CRC,
        "_VALUE": Rejection.VALUE,
        "_Decoded": Decoded,
        "_Checked": Checked,
        f"_CLS_{name}": cls,
        "_new": object.__new__,
        "_tuple_new": tuple.__new__,
        f"_PACK_{name}": struct.Struct("<" + codes).pack,
        f"_UNPACK_{name}": struct.Struct(
            "<" + (codes.replace("x", "B") if layout.e2e else codes)
        ).unpack,
    }
    for f_name in _field_kinds(cls):
        namespace[f"_SET_{name}_{f_name}"] = getattr(cls, f_name).__set__
    for f_name, table in _enum_tables(msg, cls).items():
        namespace[f"_ENUM_{name}_{f_name}"] = table
    return namespace


def _compile(db: Database) -> _Compiled:
    classes = {cls.__name__: cls for cls in MESSAGE_CLASSES}
    if {m.name for m in db.messages} != set(classes):
        raise ValueError("DBC messages and message classes differ")
    types = (MAX_STANDARD_ID >> NODE_BITS) + 1
    out = _Compiled({}, {}, {}, [None] * types, [None] * types, [None] * types, {})
    crc_tables: dict[str, tuple[int, ...]] = {}  # shared by the messages
    for msg in db.messages:
        cls = classes[msg.name]
        layout = _message_layout(msg, cls)
        if out.decoders[layout.message_type] is not None:
            raise ValueError(f"{msg.name}: message type {layout.message_type} used twice")
        namespace = _namespace(layout, _slots(layout), msg)
        source = _generate(layout)
        for table in set(re.findall(r"\b_[PWS]\d+\b", source)):
            if table not in crc_tables:
                crc_tables[table] = _crc_table(table)
            namespace[table] = crc_tables[table]
        exec(compile(source, f"<can_protocol.codec:{msg.name}>", "exec"), namespace)
        out.layouts[msg.name] = layout
        out.encoders[cls] = namespace[f"_encode_{msg.name}"]
        out.senders[cls] = namespace[f"_send_{msg.name}"]
        out.decoders[layout.message_type] = namespace[f"_decode_{msg.name}"]
        out.unpackers[layout.message_type] = namespace[f"_fields_{msg.name}"]
        out.checkers[layout.message_type] = namespace[f"_check_{msg.name}"]
        out.sources[msg.name] = source
    return out


# CRC register after each possible data ID (= arbitration ID).
_START: tuple[int, ...] = tuple(e2e.crc_start(i) for i in range(MAX_STANDARD_ID + 1))

DATABASE: Database = load_database()
"""The shipped DBC (node 1), loaded once; treat as read-only."""

_compiled = _compile(DATABASE)
_layouts, _ENCODERS, _SENDERS, _SOURCES = (
    _compiled.layouts,
    _compiled.encoders,
    _compiled.senders,
    _compiled.sources,
)
_DECODERS: tuple[_Decoder | None, ...] = tuple(_compiled.decoders)
_UNPACKERS: tuple[_Unpacker | None, ...] = tuple(_compiled.unpackers)
_CHECKERS: tuple[_Checker | None, ...] = tuple(_compiled.checkers)
_LAYOUT_OF_TYPE: dict[int, MessageLayout] = {v.message_type: v for v in _layouts.values()}

LAYOUTS: Mapping[str, MessageLayout] = MappingProxyType(_layouts)
"""Every message's layout by name, as read from the DBC."""

LAYOUT_OF: Mapping[type, MessageLayout] = MappingProxyType({v.cls: v for v in _layouts.values()})
"""Every message's layout by message class."""


def _protocol_version(db: Database) -> int:
    if db.dbc is None or PROTOCOL_VERSION_ATTRIBUTE not in db.dbc.attributes:
        raise ValueError(f"the DBC has no {PROTOCOL_VERSION_ATTRIBUTE} network attribute")
    return int(db.dbc.attributes[PROTOCOL_VERSION_ATTRIBUTE].value)


PROTOCOL_VERSION: int = _protocol_version(DATABASE)
"""The protocol version of the shipped DBC (network attribute ``ProtocolVersion``), which an
ECU announces in ``Identity.protocol_version``."""

COMPATIBLE_VERSIONS: tuple[int, ...] = (2, PROTOCOL_VERSION)
"""The versions a host takes: version 3 only added frames and bits a version-2 board leaves
at 0, and a version-2 board works in the host placement (docs/protocol.md, Changelog)."""


def generated_source(name: str) -> str:
    """The generated encode/decode source of a message, for reading and debugging."""
    return _SOURCES[name]


def encode(message: Message, counter: int = 0, node: int = DEFAULT_NODE) -> Frame:
    """Encode a message into one classic CAN frame, E2E included.

    Parameters
    ----------
    message : Message
        Any message dataclass. Values outside a signal's range saturate to the range.
    counter : int
        E2E alive counter, taken modulo 16; ignored for ``LoadCommand``. ``Transmitter`` keeps
        it for you.
    node : int
        Node id, 1..15.

    Returns
    -------
    tuple of (int, bytes)
        The 11-bit arbitration ID and the payload (length = the DBC's DLC).

    Raises
    ------
    TypeError
        ``message`` is not a protocol message.
    ValueError
        Invalid node id, or a NaN in a float field.
    """
    encoder = _ENCODERS.get(type(message))
    if encoder is None:
        raise TypeError(f"not a protocol message: {type(message).__name__}")
    return encoder(message, counter, node)


def decode(
    arbitration_id: int, data: bytes | bytearray | memoryview, is_extended_id: bool = False
) -> Decoded | Rejection:
    """Decode one frame and check its length and CRC. Never raises.

    Parameters
    ----------
    arbitration_id : int
        The frame's identifier.
    data : bytes-like
        The payload.
    is_extended_id : bool
        Whether the frame uses a 29-bit identifier (never ours).

    Returns
    -------
    Decoded or Rejection
        The message with its node id and alive counter, or why it was rejected
        (``UNKNOWN_ID``, ``LENGTH``, ``CRC``, ``VALUE``). The counter sequence is not checked
        here: that needs state, see ``Receiver``.
    """
    if is_extended_id or not 0 <= arbitration_id <= MAX_STANDARD_ID:
        return Rejection.UNKNOWN_ID
    decoder = _DECODERS[arbitration_id >> NODE_BITS]
    if decoder is None or not arbitration_id & NODE_MASK:
        return Rejection.UNKNOWN_ID
    return decoder(arbitration_id, data)


class Transmitter:
    """Sender side of one node: encodes messages with a per-message alive counter.

    Parameters
    ----------
    node : int
        Node id, 1..15.
    """

    __slots__ = ("_counters", "node")

    def __init__(self, node: int = DEFAULT_NODE) -> None:
        self.node = check_node(node)
        self._counters = {cls: e2e.AliveCounter() for cls in MESSAGE_CLASSES}

    def encode(self, message: Message) -> Frame:
        """Encode ``message`` with the next alive counter of its type (see ``encode``)."""
        counter = self._counters.get(type(message))
        if counter is None:
            raise TypeError(f"not a protocol message: {type(message).__name__}")
        return _ENCODERS[type(message)](message, counter.next(), self.node)

    def sender(self, message_class: type[Message]) -> Callable[..., Frame]:
        """A function that sends a ``message_class`` given its field values, in field order.

        ``sender(Feedback)(i_a, i_b, encoder_count)`` returns the frame that ``encode`` gives
        for ``Feedback(i_a, i_b, encoder_count)``, and advances the same alive counter. For a
        node's cyclic frames: no message is built only to be taken apart again.

        Raises
        ------
        TypeError
            ``message_class`` is not a protocol message.
        """
        counter = self._counters.get(message_class)
        if counter is None:
            raise TypeError(f"not a protocol message: {message_class.__name__}")
        fid = LAYOUT_OF[message_class].frame_id(self.node)
        return partial(_SENDERS[message_class], counter, fid)

    def next_counter(self, message_class: type[Message]) -> int:
        """The counter the next message of ``message_class`` will carry (0..15)."""
        return self._counters[message_class].value


class Receiver:
    """Receiver side: decodes, filters, checks E2E per (message, node) and counts rejections.

    Only frames of this receiver's message types and node, with standard identifiers, take part
    in E2E supervision. Every other frame is foreign (counted in ``foreign`` by kind, never
    decoded, never an error): an extended identifier (``is_extended_id`` or ``EXTENDED_FLAG``
    in ``arbitration_id``, whatever its low 11 bits), a standard identifier outside the DBC,
    another node's frame or a type not in ``accept``: on a shared bus that is other devices'
    normal traffic. Every frame of its own is either returned (accepted) or rejected and
    counted by reason in ``rejected``; a rejected frame is never returned.

    Parameters
    ----------
    node : int or None
        Node id whose frames to receive, or None for every node (a bus monitor).
    accept : iterable of message classes, optional
        The message types to receive; all by default.

    Attributes
    ----------
    rejected : dict of str to int
        Rejections by reason: ``crc``, ``counter``, ``length``, ``unknown_id`` (always 0: such
        frames are foreign), ``value``.
    foreign : dict of str to int
        Frames not for this receiver, by kind (``FOREIGN_KEYS``).
    accepted, ignored, lost, rejections : int
        Accepted frames, frames not addressed to this receiver (``foreign["not_addressed"]``),
        frames known lost from counter gaps the E2E tolerance accepted (``OK_SOME_LOST``), and
        all rejections together.
    last : E2EResult or Rejection or None
        Verdict on the last frame not ignored.
    """

    __slots__ = (
        "_accept",
        "_routes",
        "accepted",
        "foreign",
        "last",
        "lost",
        "node",
        "rejected",
        "rejections",
    )

    def __init__(
        self, node: int | None = DEFAULT_NODE, accept: Iterable[type[Message]] | None = None
    ) -> None:
        self.node = None if node is None else check_node(node)
        classes = MESSAGE_CLASSES if accept is None else tuple(accept)
        self._accept = frozenset(LAYOUT_OF[c].message_type for c in classes)
        # What to do with each standard identifier seen so far: the foreign kind to count, or
        # the message type with its alive-counter check (a ``CounterCheck``, None without
        # E2E). Decided once per identifier, not per frame.
        self._routes: dict[int, str | tuple[int, e2e.CounterCheck | None]] = {}
        self.rejected: dict[str, int] = dict.fromkeys(REJECTION_KEYS, 0)
        self.foreign: dict[str, int] = dict.fromkeys(FOREIGN_KEYS, 0)
        self.accepted = 0
        self.rejections = 0
        self.lost = 0
        self.last: e2e.E2EResult | Rejection | None = None

    def reset(self) -> None:
        """Forget every alive counter (the next frame of each message resynchronises)."""
        self._routes.clear()

    def _route(
        self, arbitration_id: int, is_extended_id: bool
    ) -> str | tuple[int, e2e.CounterCheck | None]:
        """The route of an identifier (see ``_routes``), kept if it is a standard one."""
        if is_extended_id or not 0 <= arbitration_id <= MAX_STANDARD_ID:
            return "extended_id"  # not kept: the extended identifiers are many
        message_type = arbitration_id >> NODE_BITS
        route: str | tuple[int, e2e.CounterCheck | None]
        if _DECODERS[message_type] is None or not arbitration_id & NODE_MASK:
            route = "unknown_id"
        elif message_type not in self._accept or (
            self.node is not None and arbitration_id & NODE_MASK != self.node
        ):
            route = "not_addressed"
        else:
            layout = _LAYOUT_OF_TYPE[message_type]
            route = message_type, e2e.CounterCheck(layout.max_delta) if layout.e2e else None
        self._routes[arbitration_id] = route
        return route

    def receive(
        self,
        arbitration_id: int,
        data: bytes | bytearray | memoryview,
        is_extended_id: bool = False,
        _codec: tuple[Any, ...] = _DECODERS,
    ) -> Decoded | None:
        """Take one frame from the bus. Never raises.

        ``_codec`` is internal: ``verify`` and ``unpack`` pass the checkers or the unpackers
        that stand in for the decoders (one function, not three copies of the filtering and
        E2E rules). Each returns its result with the alive counter last.

        Returns
        -------
        Decoded or None
            The frame if accepted; None if foreign or rejected (see ``foreign``, ``rejected``
            and ``last``).
        """
        # Filter before decoding: other devices' traffic is neither decoded nor checked. An
        # extended identifier is never in ``_routes``, whatever its low bits.
        route = None if is_extended_id else self._routes.get(arbitration_id)
        if route is None:
            route = self._route(arbitration_id, is_extended_id)
        if isinstance(route, str):
            self.foreign[route] += 1
            return None
        message_type, check = route
        result = _codec[message_type](arbitration_id, data)
        if isinstance(result, Rejection):
            self._reject(result)
            return None
        if check is not None:
            counter = result[-1]  # 0..15
            last = check._last
            if last >= 0 and counter == (last + 1) & 15:
                # CounterCheck.check's verdict on the next counter, inline: every frame.
                check._last = counter
                self.last = _RESULT_OK
            else:
                verdict = check.check(counter)
                self.last = verdict
                # Identity first: ``accepted`` hashes an Enum, which costs a Python call.
                if verdict is not _RESULT_OK:
                    if not verdict.accepted:
                        self.rejected[Rejection.COUNTER.value] += 1
                        self.rejections += 1
                        return None
                    self.lost += verdict.lost
        else:
            self.last = _RESULT_OK
        self.accepted += 1
        return result

    def unpack(
        self, arbitration_id: int, data: bytes | bytearray | memoryview
    ) -> tuple[Any, ...] | None:
        """Take one frame from the bus as ``receive`` does, checks and counts included, and
        return its message's field values without building the message: for a node that
        takes the values apart at once. Never raises.

        Returns
        -------
        tuple or None
            The field values in field order, then the alive counter (``NO_COUNTER`` without
            E2E): ``(i_a, i_b, encoder_count, counter)`` for a ``Feedback``; None if the frame
            is foreign or rejected.
        """
        return self.receive(arbitration_id, data, False, _UNPACKERS)

    def verify(self, arbitration_id: int, data: bytes | bytearray | memoryview) -> bool:
        """Take one frame from the bus as ``receive`` does, checks and counts included, without
        decoding it: for a node that needs only to know that a frame came, and how many of
        its kind were lost (``last``). Never raises.

        Returns
        -------
        bool
            Whether the frame was accepted.
        """
        return self.receive(arbitration_id, data, False, _CHECKERS) is not None

    @property
    def ignored(self) -> int:
        """Frames of the protocol not addressed to this receiver (another node, another type)."""
        return self.foreign["not_addressed"]

    def reject(self, reason: Rejection) -> None:
        """Count a rejection found outside the codec (``Rejection.AUTH``: SecOC)."""
        self._reject(reason)

    def _reject(self, reason: Rejection) -> None:
        self.last = reason
        self.rejected[reason.value] += 1
        self.rejections += 1
