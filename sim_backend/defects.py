"""Simulated ECUs with one deliberate protocol defect each: what ``drive conformance`` must catch.

``defective_ecu(name, bench, config)`` builds an ``EcuNode`` (with the configuration the defect
needs) behind a ``DefectiveEcu``, a node that rewrites the frames the ECU sends or receives the
way a faulty firmware would. ``DEFECTS`` maps each name to the conformance check that catches
it; the test suite runs every one (``tests/test_conformance.py``).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace

from can_protocol import (
    CONFIG_TABLE,
    LAYOUT_OF,
    ConfigIndex,
    ConfigValue,
    Control,
    CurrentSetpoint,
    Encoder,
    Fault,
    Feedback,
    GroupSetpoint,
    HostHeartbeat,
    Identity,
    Request,
    SecuredSetpoint,
    decode,
    encode,
    table_crc,
)
from can_protocol.dbc import EXTENDED_FLAG, NODE_MASK
from can_protocol.e2e import E2EStatus, e2e_crc
from can_protocol.secoc import SecOC, is_authenticated
from can_protocol.values import ConfigStatus
from sim_backend.bench import MotorBench
from sim_backend.ecu import EcuConfig, EcuNode, Frame, _DriveLoop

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
    """Every frame of ``message`` with a good CRC gets a fresh counter: repeats and jumps
    pass."""

    def __init__(self, message: type = Control) -> None:
        self.message_type = LAYOUT_OF[message].message_type
        self.counter = 0

    def __call__(self, frame: Frame) -> Frame:
        fid, data = frame
        if fid >> 4 != self.message_type or len(data) < 2:
            return frame
        if e2e_crc(fid, data) != data[0]:
            return frame
        body = bytearray(data)
        body[1] = (body[1] & 0xF0) | self.counter
        self.counter = (self.counter + 1) & 0x0F
        body[0] = e2e_crc(fid, body)
        return fid, bytes(body)


_REQUESTS = frozenset(int(r) for r in Request)
_CONTROL = LAYOUT_OF[Control].message_type
_AUTHENTICATED = frozenset((_CONTROL, LAYOUT_OF[HostHeartbeat].message_type))


def _good_crc(frame: Frame) -> bool:
    fid, data = frame
    return len(data) == 8 and e2e_crc(fid, data) == data[0]


def _recrc(fid: int, body: bytearray) -> Frame:
    body[0] = e2e_crc(fid, body)
    return fid, bytes(body)


def _strict_reserved(frame: Frame) -> Frame:
    """Bytes 3..7 of Control and HostHeartbeat without SecOC taken as an error: a frame with
    them nonzero is dropped (its CRC spoilt, so the receiver rejects it)."""
    fid, data = frame
    if (
        fid >> 4 not in _AUTHENTICATED
        or not _good_crc(frame)
        or data[1] & 0x10
        or not any(data[3:])
    ):
        return frame
    return fid, bytes([data[0] ^ 0xFF]) + data[1:]


def _ignores_authenticated(frame: Frame) -> Frame:
    """A keyless ECU that acts on an authenticated command: the flag and SecOC's bytes
    dropped, as if it were an unauthenticated one."""
    fid, data = frame
    if fid >> 4 not in _AUTHENTICATED or not _good_crc(frame) or not data[1] & 0x10:
        return frame
    body = bytearray(data[:3]) + bytearray(5)
    body[1] &= 0x0F
    return _recrc(fid, body)


class _CounterFirst:
    """The alive counter checked before the value table: a Control out of its table that
    repeats the last one passed on reaches the ECU as a repeat (counted ``counter``)."""

    def __init__(self) -> None:
        self.last: int | None = None

    def __call__(self, frame: Frame) -> Frame:
        fid, data = frame
        if fid >> 4 != _CONTROL or not _good_crc(frame):
            return frame
        counter = data[1] & 0x0F
        if data[2] in _REQUESTS:
            self.last = counter
            return frame
        if counter != self.last:
            return frame
        body = bytearray(data)
        body[2] = int(Request.SHUTDOWN)
        return _recrc(fid, body)


class _NodeZeroBroadcast(EcuNode):
    """Takes node 0 for a broadcast to every node."""

    def on_frame(self, arbitration_id: int, data: bytes, now: float) -> list[Frame]:
        if (
            arbitration_id >> 11 == 0
            and arbitration_id & NODE_MASK == 0
            and _good_crc((arbitration_id, data))
        ):
            arbitration_id |= self.config.node_id
            return super().on_frame(*_recrc(arbitration_id, bytearray(data)), now)
        return super().on_frame(arbitration_id, data, now)


class _NoSecondMaster(EcuNode):
    """Never trips SECOND_MASTER."""

    def _trip(self, fault: Fault) -> None:
        if fault is not Fault.SECOND_MASTER:
            super()._trip(fault)


class _DuplicateIsSecondMaster(EcuNode):
    """Takes a bus's duplicate (the whole frame repeated) for a second master too."""

    def _check_second_master(self, fid: int, data: bytes, status: E2EStatus) -> None:
        if status is E2EStatus.REPEATED and self.power_stage_on:
            self._trip(Fault.SECOND_MASTER)
            return
        super()._check_second_master(fid, data, status)


class _AnswersRemembered(EcuNode):
    """A second answer to a Feedback is a second master whenever it comes, also after the
    period of that Feedback is over (no time condition)."""

    def __init__(self, *args: object, **kwargs: object) -> None:
        super().__init__(*args, **kwargs)  # type: ignore[arg-type]
        self._answered: dict[int, int] = {}

    def _on_voltage(
        self, feedback_counter: int, u_alpha: float, u_beta: float, counter: int, now: float
    ) -> list[Frame]:
        recent = {self.k % 16, (self.k - 1) % 16}
        self._answered = {fc: c for fc, c in self._answered.items() if fc in recent}
        if self._answered.setdefault(feedback_counter, counter) != counter:
            self._trip(Fault.SECOND_MASTER)
            return self._status_if_changed()
        return super()._on_voltage(feedback_counter, u_alpha, u_beta, counter, now)


class _NotModulo16(EcuNode):
    """ "Older than the latest" compared without the modulo: an answer naming Feedback
    k + 1 mod 16 (15 periods old) passes for the answer to k."""

    def _on_voltage(
        self, feedback_counter: int, u_alpha: float, u_beta: float, counter: int, now: float
    ) -> list[Frame]:
        if feedback_counter == (self.k + 1) % 16:
            feedback_counter = self.k % 16
        return super()._on_voltage(feedback_counter, u_alpha, u_beta, counter, now)


class _FixedStatusPhase(EcuNode):
    """The cyclic Status at periods k that are multiples of the cycle, whatever went out on
    event in between (the cycle does not restart)."""

    def _send_status(self, out: list[Frame]) -> None:
        last = self._last_status_k
        super()._send_status(out)
        if self.k % self._status_every:
            self._last_status_k = last


_SETPOINT = LAYOUT_OF[CurrentSetpoint].message_type


def _setpoint_bit_4_is_auth(frame: Frame) -> Frame:
    """Byte 1 bit 4 of ``CurrentSetpoint`` taken for ``authenticated``, as in ``Control``: a
    keyless ECU drops such a frame (its CRC spoilt, so the receiver rejects it)."""
    fid, data = frame
    if fid >> 4 != _SETPOINT or not _good_crc(frame) or not data[1] & 0x10:
        return frame
    return fid, bytes([data[0] ^ 0xFF]) + data[1:]


class _AnySlot(EcuNode):
    """Takes a ``GroupSetpoint`` that carries any slot for one of its own."""

    def __init__(self, bench: MotorBench, config: EcuConfig) -> None:
        super().__init__(bench, config)
        self._slot_bit = 0b1111


def _clamps_group_slots(frame: Frame) -> Frame:
    """A ``GroupSetpoint`` slot beyond the board's limit saturated to 1 A, and acted on,
    where it must be refused."""
    d = decode(*frame)
    if not isinstance(d, tuple) or not isinstance(d.message, GroupSetpoint):
        return frame
    m = d.message
    refs = [max(-1.0, min(1.0, r)) for r in (m.i_q_ref_1, m.i_q_ref_2, m.i_q_ref_3, m.i_q_ref_4)]
    return encode(GroupSetpoint(m.slots, *refs), d.counter, d.node)


class _NoSetpointTimeout(EcuNode):
    """Never trips ``SETPOINT_TIMEOUT``: a silent host leaves the current loop running."""

    def _setpoint_timeout(self, drive: _DriveLoop) -> None:
        drive.setpoint_k = self._k


class _SetpointTimeoutNoRamp(EcuNode):
    """``SETPOINT_TIMEOUT`` switches the power stage off at once, without the ramp to 0 A."""

    def _setpoint_timeout(self, drive: _DriveLoop) -> None:
        self._trip(Fault.SETPOINT_TIMEOUT)


class _EnablesUnconfigured(EcuNode):
    """Enables in the drive placement without an OK commit."""

    def _may_enable(self) -> bool:
        return True


class _IgnoresCommitCrc(EcuNode):
    """``COMMIT`` configures the board whatever CRC-32 the host sent."""

    def _commit(self, crc: int) -> ConfigValue:
        if len(self._table) == len(ConfigIndex):
            crc = table_crc(self._table)
        return super()._commit(crc)


class _WritesWhileEnabled(EcuNode):
    """Takes a configuration write with the power stage on (not ``LOCKED``)."""

    def _check_write(self, index: ConfigIndex, raw: int) -> ConfigStatus:
        status = super()._check_write(index, raw)
        if status is ConfigStatus.LOCKED and CONFIG_TABLE[index].accepts(raw):
            return ConfigStatus.OK
        return status


_SECURED = LAYOUT_OF[SecuredSetpoint].message_type


class _ActsOnUnauthenticated(EcuNode):
    """With a key, takes a ``SecuredSetpoint`` with ``authenticated`` = 0 as if it verified."""

    def _authentic(self, fid: int, data: bytes) -> bool:
        return (fid >> 4 == _SECURED and not is_authenticated(data)) or super()._authentic(
            fid, data
        )


class _MacUnchecked(EcuNode):
    """With a key, takes any ``SecuredSetpoint`` with ``authenticated`` = 1: the MAC not
    verified."""

    def _authentic(self, fid: int, data: bytes) -> bool:
        return (fid >> 4 == _SECURED and is_authenticated(data)) or super()._authentic(fid, data)


class _AcceptsReplayed(EcuNode):
    """With a key, takes again a ``SecuredSetpoint`` it once verified: no freshness."""

    def __init__(self, bench: MotorBench, config: EcuConfig, secoc: SecOC | None = None) -> None:
        super().__init__(bench, config, secoc)
        self._verified: set[bytes] = set()

    def _authentic(self, fid: int, data: bytes) -> bool:
        if fid >> 4 != _SECURED:
            return super()._authentic(fid, data)
        if super()._authentic(fid, data):
            self._verified.add(bytes(data))
            return True
        return bytes(data) in self._verified


class _ActsOnPlain(EcuNode):
    """With a key, still takes ``CurrentSetpoint``."""

    def _authentic(self, fid: int, data: bytes) -> bool:
        return fid >> 4 == _SETPOINT or super()._authentic(fid, data)


@dataclass(frozen=True)
class Defect:
    """A defect: the configuration it needs, the rewrites, the ECU's behaviour, and the check
    that catches it; ``keyed``: a board with a SecOC key, judged by the keyed session."""

    caught_by: str
    config: dict[str, object]
    tx: Callable[[], _Rewrite] = lambda: _same
    rx: Callable[[], _Rewrite] = lambda: _same
    ecu: type[EcuNode] = EcuNode
    keyed: bool = False


DEFECTS: dict[str, Defect] = {
    "crc_data_id": Defect("frames.crc", {}, tx=lambda: _crc_over_type),
    "counter_stuck": Defect("frames.counter", {}, tx=lambda: _stuck_counter),
    "accepts_repeated_counter": Defect("rx.repeated_counter", {}, rx=_Renumber),
    "accepts_stale_setpoint": Defect(
        "setpoint.rx.repeated_counter", {}, rx=lambda: _Renumber(CurrentSetpoint)
    ),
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
    "acts_on_node_zero": Defect("rx.node_zero", {}, ecu=_NodeZeroBroadcast),
    "acts_on_authenticated_without_key": Defect(
        "rx.authenticated_without_key", {}, rx=lambda: _ignores_authenticated
    ),
    "counter_before_value": Defect("rx.value_before_counter", {}, rx=_CounterFirst),
    "rejects_reserved_bytes": Defect("rx.reserved_bytes", {}, rx=lambda: _strict_reserved),
    "no_second_master": Defect("second_master.second_answer", {}, ecu=_NoSecondMaster),
    "duplicate_is_second_master": Defect(
        "second_master.duplicate", {}, ecu=_DuplicateIsSecondMaster
    ),
    "second_answer_any_time": Defect("timing.stale_answers", {}, ecu=_AnswersRemembered),
    "feedback_counter_not_modulo_16": Defect("timing.stale_answers", {}, ecu=_NotModulo16),
    "status_cycle_fixed_phase": Defect("timing.status_phase", {}, ecu=_FixedStatusPhase),
    "capabilities_lie": Defect(
        "identity.capabilities",
        {"schemes": 1},  # baseline only, announced with the observer
        tx=lambda: _reencode(Identity, lambda m: replace(m, schemes=3)),  # type: ignore[type-var]
    ),
    "enables_unconfigured": Defect("config.enable_unconfigured", {}, ecu=_EnablesUnconfigured),
    "ignores_commit_crc": Defect("config.commit_mismatch", {}, ecu=_IgnoresCommitCrc),
    "writes_while_enabled": Defect("config.locked", {}, ecu=_WritesWhileEnabled),
    "no_setpoint_timeout": Defect("setpoint.timeout", {}, ecu=_NoSetpointTimeout),
    "setpoint_timeout_no_ramp": Defect("setpoint.reaction", {}, ecu=_SetpointTimeoutNoRamp),
    "group_any_slot": Defect("group.other_slot", {}, ecu=_AnySlot),
    "group_accepts_stale": Defect("group.stale", {}, rx=lambda: _Renumber(GroupSetpoint)),
    "group_clamps_out_of_range": Defect("group.out_of_range", {}, rx=lambda: _clamps_group_slots),
    "setpoint_reserved_bit_is_auth": Defect(
        "setpoint.rx.reserved_bit", {}, rx=lambda: _setpoint_bit_4_is_auth
    ),
    "acts_on_unauthenticated_setpoint": Defect(
        "setpoint.auth.unauthenticated", {}, ecu=_ActsOnUnauthenticated, keyed=True
    ),
    "setpoint_mac_unchecked": Defect("setpoint.auth.bad_mac", {}, ecu=_MacUnchecked, keyed=True),
    "acts_on_replayed_setpoint": Defect(
        "setpoint.auth.replayed", {}, ecu=_AcceptsReplayed, keyed=True
    ),
    "keyed_acts_on_plain_setpoint": Defect("setpoint.auth.plain", {}, ecu=_ActsOnPlain, keyed=True),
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


def defective_ecu(
    name: str, bench: MotorBench, config: EcuConfig, secoc: SecOC | None = None
) -> DefectiveEcu:
    """The ECU with defect ``name`` (a key of ``DEFECTS``), with ``secoc``'s key if given."""
    defect = DEFECTS[name]
    cfg = replace(config, **defect.config)  # type: ignore[arg-type]
    ecu = defect.ecu(bench, cfg) if secoc is None else defect.ecu(bench, cfg, secoc)
    return DefectiveEcu(ecu, defect)
