"""Conformance test of an ECU against docs/protocol.md: a host node that judges what it hears.

``ConformanceNode`` is a sans-I/O node like ``HostNode`` (``on_frame``, ``tick``, ``done``): it
plays a host that follows a script (``_script``), sends deliberately bad frames, stops answering
to trip the watchdogs, and ends every check as one ``CheckResult`` with the number measured. Its
phases, its checks and why it is safe on a real drive (rotor at rest) are docs/protocol.md's
("Conformance test"). It keeps its own alive counters, so it goes on judging an ECU whose
counters are wrong; on the ECU's own time in lockstep its verdicts are deterministic. With a
key (``ConformanceConfig.key``) it runs the keyed session instead (``KEYED_CHECKS``).
"""

from __future__ import annotations

import itertools
import math
import operator
from collections import deque
from collections.abc import Callable, Generator
from dataclasses import asdict, dataclass, field

from can_protocol import (
    COMPATIBLE_VERSIONS,
    LAYOUT_OF,
    PLACEMENT_BITS,
    PROTOCOL_VERSION,
    SCHEME_BITS,
    ConfigIndex,
    ConfigRequest,
    ConfigValue,
    Control,
    CurrentScheme,
    CurrentSetpoint,
    Decoded,
    Diagnostics,
    Encoder,
    Feedback,
    Frame,
    FreshnessSync,
    GroupSetpoint,
    HostHeartbeat,
    Identity,
    Limits,
    Message,
    Placement,
    Rejection,
    SecuredSetpoint,
    Status,
    Transmitter,
    VoltageCommand,
    decode,
    encode,
    frame_id,
    group_slot,
    table_crc,
)
from can_protocol.cia402 import AUTOMATIC, TRANSITIONS
from can_protocol.codec import LAYOUTS
from can_protocol.config import SETPOINT_HOLD_S, SETPOINT_RAMP_S, as_int32
from can_protocol.dbc import EXTENDED_FLAG
from can_protocol.e2e import e2e_crc
from can_protocol.errors import InvalidInput
from can_protocol.monitor import DiagnosticsTally
from can_protocol.secoc import SETPOINT_MAC_BYTES, SecOC
from can_protocol.values import ConfigOp, ConfigStatus, Fault, HostState, Request, State
from drive.control import (
    PRESETS,
    DriveController,
    EncoderParams,
    MotorParams,
    setup_of,
    table_of,
)
from drive.files import MotorFile
from drive.host import next_request_towards

ECU_MESSAGES = (Feedback, Status, Identity, Limits, Encoder, Diagnostics, ConfigValue)
"""What an ECU sends."""

MAX_WATCHDOG_S = 0.05
"""Longest command watchdog the protocol allows: watchdog_periods * T_s."""
HEARTBEAT_TIMEOUT_RANGE_S = (0.02, 0.1)
"""Allowed ``Identity.heartbeat_timeout``: at least two heartbeat periods, at most 100 ms."""
E2E_FAULT_AFTER = 10
"""Consecutive rejected frames that trip ``E2E`` (docs/protocol.md)."""
HEARTBEAT_PERIOD_S = 0.01
CYCLE_TOLERANCE = 1.5
"""A cyclic frame's longest gap may be this many times its DBC cycle time."""
SETPOINT_STIMULI = 4
"""Bad ``CurrentSetpoint`` frames sent per setpoint timeout: fewer than ``E2E_FAULT_AFTER``
in a row, so that a conforming ECU trips ``SETPOINT_TIMEOUT``, not ``E2E``."""
UNKNOWN_CONFIG_INDEX = 200
BAD_CONFIG_OP = 9
"""A ``ConfigRequest.op`` outside its value table."""
VERSION_3_CHECKS = (
    "config.write_readback",
    "config.out_of_range",
    "config.unknown_index",
    "config.bad_op",
    "config.commit_mismatch",
    "config.enable_unconfigured",
    "config.commit",
    "config.locked",
    "setpoint.timeout",
    "setpoint.reaction",
    "setpoint.rx.bad_crc",
    "setpoint.rx.wrong_dlc",
    "setpoint.rx.repeated_counter",
    "setpoint.rx.skipped_counter",
    "setpoint.rx.reserved_bit",
    "group.accepted",
    "group.stale",
    "group.other_slot",
    "group.bad_crc",
    "group.out_of_range",
    "setpoint.rx.counted",
)
"""The checks of the drive placement, run on a board of version 3 with its capability bit
(the ``group.*`` ones only on a board that announces ``Encoder.group_setpoint``)."""
GROUP_CHECKS = tuple(n for n in VERSION_3_CHECKS if n.startswith("group."))
AUTH_STIMULI = ("unauthenticated", "bad_mac", "replayed", "plain")
"""The bad setpoints of the keyed session, each in place of the valid ``SecuredSetpoint``."""
KEYED_CHECKS = (
    "secoc.handshake",
    "setpoint.auth.accepted",
    *(f"setpoint.auth.{n}" for n in AUTH_STIMULI),
    "setpoint.auth.counted",
)
"""The checks of the keyed session (``ConformanceConfig.key``): a board with the same key."""
UNKEYED_CHECKS = (
    "start.feedback_and_status",
    "identity.announced",
    "identity.protocol_version",
    "identity.control_period",
    "identity.counts_per_rev",
    "limits.plausible",
    "limits.watchdog_bounds",
    "state.initial",
    "rx.bad_crc",
    "rx.wrong_dlc",
    "rx.extended_id",
    "rx.unknown_id",
    "rx.bad_value",
    "rx.node_zero",
    "rx.authenticated_without_key",
    "rx.repeated_counter",
    "rx.skipped_counter",
    "rx.counter_resync",
    "rx.value_before_counter",
    "rx.reserved_bytes",
    "state.transitions",
    "state.refused_request",
    "timing.missed_deadlines",
    "timing.late_command_boundary",
    "timing.stale_answers",
    "second_master.duplicate",
    "second_master.repeated_counter",
    "fault.reaction.second_master.repeated_counter",
    "fault.reset.second_master.repeated_counter",
    "second_master.second_answer",
    "fault.reaction.second_master.second_answer",
    "fault.reset.second_master.second_answer",
    "watchdog.command",
    "fault.reaction.watchdog",
    "fault.reset.watchdog",
    "watchdog.heartbeat",
    "fault.reaction.heartbeat",
    "fault.reset.heartbeat",
    "e2e.fault",
    "fault.reaction.e2e",
    "fault.reset.e2e",
    "rx.counted",
    "identity.capabilities",
    *VERSION_3_CHECKS,
    "frames.crc",
    "frames.length",
    "frames.counter",
    "timing.status_cycle",
    "timing.diagnostics_cycle",
    "timing.status_phase",
)
"""Every check of the session without a key, in the order a board of version 3 runs them."""
NEEDS_KEY = "needs --key"
KEYED_SESSION = "keyed session: run drive conformance without --key for it"


@dataclass(frozen=True)
class ConformanceConfig:
    """What to expect and how long to wait.

    Parameters
    ----------
    node_id : int
        The ECU's node id.
    T_s : float or None
        Expected control period, s; None accepts the announced one.
    counts_per_rev : int or None
        Expected encoder counts per turn (a motor file's); None accepts the announced one.
    connect_timeout_s : float
        Time for the first Feedback and Status to arrive, s.
    settle_s : float
        Time given to the ECU to react to a frame (or to show that it does not), s.
    observe_s : float
        Listening time before the first stimulus, s (cycle times and counters).
    enable_s : float
        Time in ``OPERATION_ENABLED`` at each visit of the state walk, s.
    motor_file : MotorFile or None
        The model the drive placement's configuration table carries (None: Table 1's).
    setpoint_timeout_s : float
        ``SETPOINT_TIMEOUT`` written to the board, s.
    key : bytes or None
        The board's SecOC key: the keyed session (``KEYED_CHECKS`` only) instead of the
        checks of a board without one.
    """

    node_id: int = 1
    T_s: float | None = None
    counts_per_rev: int | None = None
    connect_timeout_s: float = 2.0
    settle_s: float = 0.02
    observe_s: float = 0.05
    enable_s: float = 0.002
    motor_file: MotorFile | None = None
    setpoint_timeout_s: float = 0.02
    key: bytes | None = None


@dataclass(frozen=True)
class CheckResult:
    """One verdict.

    Attributes
    ----------
    name : str
        Dotted name of the check (``rx.bad_crc``).
    passed : bool
        Whether the ECU conforms.
    measured : str
        What was measured, with units.
    expected : str
        What the protocol requires.
    """

    name: str
    passed: bool
    measured: str
    expected: str

    def to_dict(self) -> dict[str, object]:
        """JSON-ready form."""
        return {
            "name": self.name,
            "passed": self.passed,
            "measured": self.measured,
            "expected": self.expected,
        }


@dataclass(frozen=True)
class Skipped:
    """A check not run, and why.

    Attributes
    ----------
    name : str
        Dotted name of the check.
    reason : str
        Why it does not apply to this board.
    """

    name: str
    reason: str

    def to_dict(self) -> dict[str, object]:
        """JSON-ready form."""
        return {"name": self.name, "reason": self.reason}


@dataclass(frozen=True)
class _Wait:
    until: Callable[[], bool]
    timeout_s: float


@dataclass
class _Stream:
    """Alive-counter account of one ECU message: frames, and steps other than +1."""

    frames: int = 0
    bad_steps: int = 0
    last: int | None = None
    times: list[float] = field(default_factory=list)

    def take(self, counter: int, now: float) -> None:
        if self.last is not None and (counter - self.last) % 16 != 1:
            self.bad_steps += 1
        self.last = counter
        self.frames += 1
        self.times.append(now)

    def longest_gap(self) -> float:
        t = self.times
        return max((b - a for a, b in itertools.pairwise(t)), default=math.inf)


Script = Generator[_Wait, bool, None]


class ConformanceNode:
    """A host that tests an ECU against the protocol; sans-I/O.

    Parameters
    ----------
    config : ConformanceConfig
        Expectations and waiting times.
    """

    def __init__(self, config: ConformanceConfig | None = None) -> None:
        self.config = cfg = config or ConformanceConfig()
        self.node = cfg.node_id
        self.results: list[CheckResult] = []
        self.skipped: list[Skipped] = []
        self.config_answers: list[ConfigValue] = []
        self._tx = Transmitter(cfg.node_id)
        self._ids = {
            frame_id(LAYOUT_OF[c].message_type, cfg.node_id): c.__name__ for c in ECU_MESSAGES
        }
        self._control_id = frame_id(LAYOUT_OF[Control].message_type, cfg.node_id)
        self._ctl_last: int | None = None  # the ECU's Control counter, as a conforming ECU keeps it
        self._out: list[Frame] = []
        self.streams: dict[str, _Stream] = {c.__name__: _Stream() for c in ECU_MESSAGES}
        self.rejected: dict[str, int] = {r.value: 0 for r in Rejection}
        self.latest: dict[str, object] = {}
        # The ECU's counts summed frame to frame: exact across the counters' wrap at 256 (16).
        self._diagnostics = DiagnosticsTally()
        self.status_log: list[tuple[float, int, State, Fault, int]] = []
        # The ECU's period of each Status, from the Feedback alive counters (modulo 16).
        self._status_periods: list[tuple[int, State, Fault]] = []
        self._status_configured: list[int] = []  # Status.configured of each, in order
        self.feedbacks = 0
        self._period = 0
        self.max_count = 0
        self._fb_counter: int | None = None
        self._answering = True
        self._skip = 0
        self._once: str | None = None  # one answer sent another way (``_answer``)
        self._heartbeat = True
        self._next_beat: float | None = None
        self._beat_at: float | None = None
        self._t0: float | None = None
        self._first_beat: float | None = None
        self._announced_at: float | None = None
        self._sent_bad_crc = 0  # bad-CRC frames of the E2E check, for the Diagnostics check
        self._late_sent = 1  # deliberately late answers, for the Diagnostics check
        self._rejected_counter = 0  # repeated VoltageCommand counters, for the same
        # Drive placement: the Feedback answered with CurrentSetpoint frames (counter of the last
        # one the ECU took or resynchronised to, the bytes and the period of the last valid one),
        # or with a stimulus every ``_sp_every`` Feedback; ConfigRequest's own counter.
        self._setpoints = False
        self._sp_last: int | None = None
        self._sp_frame: Frame | None = None
        self._sp_period = 0
        self._sp_stimulus: Callable[[], list[Frame]] | None = None
        self._sp_every = 1
        self._sp_wait = 0
        self._group, self._slot = group_slot(self.node)
        self._gp_last: int | None = None  # GroupSetpoint's alive counter, and its last frame
        self._gp_frame: Frame | None = None
        self._gp_beyond_a = 0.0  # group.out_of_range's reference, A
        self._cfg_last: int | None = None
        self._v3_sent = {"crc": 0, "length": 0, "counter": 0, "value": 0}
        # Keyed session: the kit's SecOC state (synced by the ECU's FreshnessSync), the last 16
        # valid SecuredSetpoint frames (the oldest carries the alive counter the ECU expects
        # next, the one after it the next: replays that only the freshness refuses),
        # CurrentSetpoint's own counter.
        self._secoc = None if cfg.key is None else SecOC(cfg.key)
        self._sync_id = frame_id(LAYOUT_OF[FreshnessSync].message_type, cfg.node_id)
        self._synced: set[int] = set()
        self._sp_recorded: deque[Frame] = deque(maxlen=16)
        self._plain_counter = 0
        self._sa_sent = 0  # bad setpoints sent in the current stimulation (``_sa_due``)
        self._script: Script = self._run()
        self._wait: _Wait | None = None
        self._wait_until = 0.0
        self._now = 0.0
        self.done = False

    # -- node interface ------------------------------------------------------------------

    def on_frame(self, arbitration_id: int, data: bytes, now: float) -> list[Frame]:
        """Take one frame from the bus; return the frames to send."""
        self._now = now
        self._start(now)
        name = self._ids.get(arbitration_id)
        if arbitration_id == self._sync_id and self._secoc is not None:
            self._on_sync(decode(arbitration_id, data))
        elif name is not None:
            result = decode(arbitration_id, data)
            if isinstance(result, Rejection):
                self.rejected[result.value] += 1
            else:
                self._observe(name, result.message, result.counter, now)
        self._resume(now)
        return self._flush()

    def tick(self, now: float) -> list[Frame]:
        """Time passes: heartbeats and timeouts."""
        self._now = now
        self._start(now)
        if (
            self._heartbeat
            and self._next_beat is not None
            and now >= self._next_beat
            and self._may_send(HostHeartbeat)
        ):
            self._send(HostHeartbeat(HostState.HANDSHAKE))
            self._beat_at = now
            if self._first_beat is None:
                self._first_beat = now
            self._next_beat = now + HEARTBEAT_PERIOD_S
        self._resume(now)
        return self._flush()

    # -- observation ---------------------------------------------------------------------

    def _start(self, now: float) -> None:
        if self._t0 is None:
            self._t0 = now
            self._next_beat = now

    def _observe(self, name: str, msg: object, counter: int, now: float) -> None:
        self.streams[name].take(counter, now)
        self.latest[name] = msg
        if isinstance(msg, Feedback):
            self.feedbacks += 1
            if self._fb_counter is not None:
                self._period += (counter - self._fb_counter) % 16
            self.max_count = max(self.max_count, msg.encoder_count)
            self._fb_counter = counter
            self._answer(counter)
        elif isinstance(msg, Diagnostics):
            self._diagnostics.feed(asdict(msg))
        elif isinstance(msg, ConfigValue):
            self.config_answers.append(msg)
        elif isinstance(msg, Status):
            self.status_log.append(
                (now, self.feedbacks, msg.state, msg.fault, msg.missed_deadlines)
            )
            self._status_periods.append((self._period, msg.state, msg.fault))
            self._status_configured.append(msg.configured)
        elif (
            isinstance(msg, (Identity, Limits, Encoder))
            and self._announced_at is None
            and all(c.__name__ in self.latest for c in (Identity, Limits, Encoder))
        ):
            self._announced_at = now

    def _answer(self, counter: int) -> None:
        """Answer ``Feedback`` k (alive counter ``counter``) with 0 V; ``_once`` sends this one
        answer another way: ``late`` (first an answer to k - 1), ``stale`` (first a second answer
        to k - 1 and one to k + 1 mod 16, 15 periods old), ``duplicate`` (the answer twice, byte
        for byte), ``same_counter`` (then a frame with its alive counter and other content),
        ``double`` (two answers to k with consecutive alive counters)."""
        if not self._answering:
            return
        if self._skip:
            self._skip -= 1
            return
        if self._setpoints:
            self._answer_setpoint()
            return
        once, self._once = self._once, None
        if once in ("late", "stale"):
            self._send(VoltageCommand((counter - 1) % 16, 0.0, 0.0))  # answers the one before
        if once == "stale":
            self._send(VoltageCommand((counter + 1) % 16, 0.0, 0.0))
        self._send(VoltageCommand(counter, 0.0, 0.0))
        answer = self._out[-1]
        if once == "duplicate":
            self._out.append(answer)
        elif once == "same_counter":
            other = VoltageCommand((counter - 1) % 16, 0.0, 0.0)
            self._out.append(encode(other, answer[1][1] & 0x0F, self.node))
        elif once == "double":
            self._send(VoltageCommand(counter, 0.0, 0.0))

    @property
    def state(self) -> State | None:
        """The ECU's state in its latest Status."""
        return self.status_log[-1][2] if self.status_log else None

    @property
    def fault(self) -> Fault:
        """The ECU's fault in its latest Status."""
        return self.status_log[-1][3] if self.status_log else Fault.NONE

    def _states_since(self, mark: int) -> list[State]:
        return [s for _, _, s, _, _ in self.status_log[mark:]]

    # -- sending -------------------------------------------------------------------------

    def _send(self, message: Message) -> None:
        self._out.append(self._protected(self._tx.encode(message)))

    def _protected(self, frame: Frame) -> Frame:
        """A ``Control`` or ``HostHeartbeat`` frame authenticated in the keyed session."""
        fid, data = frame
        if self._secoc is None or fid >> 4 not in _SECURED_COMMANDS:
            return frame
        return fid, self._secoc.protect(fid, data)

    def _may_send(self, message: type[Message]) -> bool:
        """Without a key always; with one once the ECU's ``FreshnessSync`` for it came."""
        fid = frame_id(LAYOUT_OF[message].message_type, self.node)
        return self._secoc is None or fid in self._synced

    def _on_sync(self, decoded: Decoded | Rejection) -> None:
        """The ECU's ``FreshnessSync``: send above it (any value, without the host's bound
        against a forged sync: the kit judges a board on a bench, not a run to protect)."""
        if isinstance(decoded, Rejection):
            self.rejected[decoded.value] += 1
            return
        msg = decoded.message
        if isinstance(msg, FreshnessSync) and self._secoc is not None:
            fid = frame_id(msg.data_type, self.node)
            self._secoc.sync(fid, msg.freshness_value)
            self._synced.add(fid)

    def _flush(self) -> list[Frame]:
        out, self._out = self._out, []
        return out

    def _control_frame(
        self,
        request: int,
        counter: int,
        fid: int | None = None,
        tail: bytes = b"",
        authenticated: bool = False,
    ) -> Frame:
        """A ``Control`` frame with a correct CRC for ``fid`` (this node's by default): bytes
        3..7 (SecOC's, 0 when it is off) from ``tail``, byte 1 bit 4 ``authenticated``."""
        fid = self._control_id if fid is None else fid
        body = bytearray(LAYOUT_OF[Control].dlc)
        body[1] = (counter & 0x0F) | (0x10 if authenticated else 0)
        body[2] = request
        body[3 : 3 + len(tail)] = tail
        body[0] = e2e_crc(fid, body)
        return fid, bytes(body)

    def _next_ctl(self) -> int:
        return 0 if self._ctl_last is None else (self._ctl_last + 1) % 16

    def _control(self, request: Request) -> None:
        """A valid Control frame with the counter a conforming ECU expects next."""
        c = self._next_ctl()
        self._out.append(self._protected(self._control_frame(request, c)))
        self._ctl_last = c

    # -- waiting -------------------------------------------------------------------------

    def _resume(self, now: float) -> None:
        while not self.done:
            if self._wait is not None:
                satisfied = self._wait.until()
                if not satisfied and now < self._wait_until:
                    return
                value = satisfied
            else:
                value = True
            try:
                self._wait = (
                    self._script.send(value) if self._wait is not None else next(self._script)
                )
            except StopIteration:
                self.done = True
                self._wait = None
                return
            self._wait_until = now + self._wait.timeout_s

    def _settle(self, seconds: float | None = None) -> _Wait:
        return _Wait(lambda: False, self.config.settle_s if seconds is None else seconds)

    def _check(self, name: str, passed: bool, measured: str, expected: str) -> None:
        self.results.append(CheckResult(name, passed, measured, expected))

    def _request(self, request: Request, want: State) -> Generator[_Wait, bool, bool]:
        """Send a request; wait for ``want`` (or its automatic successor) in a Status."""
        mark = len(self.status_log)
        self._control(request)
        after = AUTOMATIC.get(want)

        def reached() -> bool:
            seen = self._states_since(mark)
            return want in seen or (after is not None and after in seen)

        return (yield _Wait(reached, self.config.settle_s))

    def _state_moved_from(self, state: State) -> Callable[[], bool]:
        return lambda: self.state is not state

    def _goto(self, target: State) -> Generator[_Wait, bool, bool]:
        """Walk the ECU to a steady state with the handshake of ``next_request_towards``."""
        for _ in range(6):
            state = self.state
            if state is target:
                return True
            if state is None:
                return False
            request = next_request_towards(state, target)
            if request is None:  # transient: it moves on by itself
                ok = yield _Wait(self._state_moved_from(state), self.config.settle_s)
            else:
                nxt = TRANSITIONS.get((state, request), state)
                ok = yield from self._request(request, nxt)
            if not ok:
                return False
        return self.state is target

    def _unchanged_after(self, frames: list[Frame]) -> Generator[_Wait, bool, list[State]]:
        """Send frames, wait ``settle_s``; the states reported meanwhile."""
        mark = len(self.status_log)
        self._out.extend(frames)
        yield self._settle()
        return self._states_since(mark)

    # -- the script ----------------------------------------------------------------------

    def _run(self) -> Script:
        if self._secoc is not None:
            yield from self._keyed_session()
            self.skipped.extend(Skipped(n, KEYED_SESSION) for n in UNKEYED_CHECKS)
            return
        yield from self._tests()
        self._frame_checks()  # also when the tests stopped early: they may tell why
        self.skipped.extend(Skipped(n, NEEDS_KEY) for n in KEYED_CHECKS)

    def _tests(self) -> Script:
        cfg = self.config
        ok = yield _Wait(
            lambda: self.feedbacks > 0 and self.state is not None, cfg.connect_timeout_s
        )
        t0 = self._t0 or 0.0
        self._check(
            "start.feedback_and_status",
            ok,
            f"{1e3 * (self._now - t0):.1f} ms" if ok else "none",
            f"Feedback and Status within {cfg.connect_timeout_s:g} s",
        )
        if not ok:
            return
        announced = yield _Wait(lambda: self._announced_at is not None, 1.5)
        yield from self._identity_checks(announced)
        ident = self.latest.get("Identity")
        T_s = ident.T_s if isinstance(ident, Identity) and ident.T_s > 0 else (cfg.T_s or 1e-4)
        diag0 = yield from self._fresh_diagnostics(wait_s=max(cfg.observe_s, 0.15))
        self._check(
            "state.initial",
            self.state is State.SWITCH_ON_DISABLED,
            str(self.state.name if self.state else None),
            "SWITCH_ON_DISABLED",
        )
        if self.state is State.FAULT:
            yield from self._request(Request.FAULT_RESET, State.SWITCH_ON_DISABLED)
        sent = yield from self._receiver_rules()
        yield from self._state_walk()
        yield from self._deadlines(T_s)
        yield from self._second_master(T_s)
        yield from self._command_watchdog(T_s)
        yield from self._heartbeat_watchdog(T_s)
        yield from self._e2e_fault()
        diag1 = yield from self._fresh_diagnostics(wait_s=0.25)
        self._counted(diag0, diag1, sent)
        yield from self._version_3(T_s)
        yield from self._goto(State.SWITCH_ON_DISABLED)

    def _identity_checks(self, announced: bool) -> Generator[_Wait, bool, None]:
        """What the ECU announces (Identity, Limits, Encoder), against what it does."""
        self._announced_check(announced)
        ident, limits, enc = (self.latest.get(n) for n in ("Identity", "Limits", "Encoder"))
        if not (
            isinstance(ident, Identity) and isinstance(limits, Limits) and isinstance(enc, Encoder)
        ):
            return
        self._check(
            "identity.protocol_version",
            ident.protocol_version in COMPATIBLE_VERSIONS,
            str(ident.protocol_version),
            f"{PROTOCOL_VERSION}, or {' or '.join(str(v) for v in COMPATIBLE_VERSIONS[:-1])}"
            " (host placement only: the checks of the drive placement skipped)",
        )
        yield from self._control_period_check(ident)
        self._counts_per_rev_check(enc)
        self._limits_checks(ident, limits, enc)

    def _announced_check(self, announced: bool) -> None:
        since = self._first_beat if self._first_beat is not None else (self._t0 or 0.0)
        self._check(
            "identity.announced",
            announced,
            f"{1e3 * ((self._announced_at or self._now) - since):.1f} ms after the first"
            " HostHeartbeat"
            if announced
            else "missing: "
            + ", ".join(n for n in ("Identity", "Limits", "Encoder") if n not in self.latest),
            "Identity, Limits and Encoder within 1.5 s of a host's first HostHeartbeat",
        )

    def _control_period_check(self, ident: Identity) -> Generator[_Wait, bool, None]:
        """The announced period against the configured one and the Feedback period as the
        runner's clock sees it, over the frames so far."""
        cfg = self.config
        yield self._settle(cfg.observe_s)
        times = self.streams["Feedback"].times
        measured = (times[-1] - times[0]) / (len(times) - 1) if len(times) > 1 else math.nan
        want = cfg.T_s if cfg.T_s is not None else ident.T_s
        ok = abs(ident.T_s - want) <= 1e-6 and abs(measured - ident.T_s) <= 0.01 * ident.T_s
        self._check(
            "identity.control_period",
            ok,
            f"announced {ident.T_s * 1e6:.0f} us, Feedback every {measured * 1e6:.1f} us",
            f"{want * 1e6:.0f} us"
            + ("" if cfg.T_s is not None else " (as announced)")
            + ", Feedback within 1 % of it",
        )

    def _counts_per_rev_check(self, enc: Encoder) -> None:
        cfg = self.config
        want_cpr = cfg.counts_per_rev if cfg.counts_per_rev is not None else enc.counts_per_rev
        self._check(
            "identity.counts_per_rev",
            enc.counts_per_rev == want_cpr and self.max_count < enc.counts_per_rev,
            f"announced {enc.counts_per_rev}, largest encoder_count {self.max_count}",
            f"{want_cpr}"
            + ("" if cfg.counts_per_rev is not None else " (as announced)")
            + ", every encoder_count below it",
        )

    def _limits_checks(self, ident: Identity, limits: Limits, enc: Encoder) -> None:
        """The announced limits: plausible against the measured DC link, watchdogs in bounds."""
        status = self.latest.get("Status")
        u_dc = status.u_dc if isinstance(status, Status) else math.nan
        self._check(
            "limits.plausible",
            limits.i_max > 0 and enc.speed_max_rpm > 0 and limits.u_dc_min < u_dc < limits.u_dc_max,
            f"i_max {limits.i_max:g} A, speed_max {enc.speed_max_rpm:g} r/min,"
            f" u_dc {u_dc:g} V in {limits.u_dc_min:g}..{limits.u_dc_max:g} V",
            "positive limits, the measured DC link inside the window",
        )
        wd_s = ident.watchdog_periods * ident.T_s
        lo, hi = HEARTBEAT_TIMEOUT_RANGE_S
        self._check(
            "limits.watchdog_bounds",
            ident.watchdog_periods >= 1
            and wd_s <= MAX_WATCHDOG_S + 1e-9
            and lo <= ident.heartbeat_timeout <= hi,
            f"watchdog {ident.watchdog_periods} periods ({1e3 * wd_s:g} ms), heartbeat timeout"
            f" {1e3 * ident.heartbeat_timeout:g} ms",
            f"watchdog 1 period .. {1e3 * MAX_WATCHDOG_S:g} ms, heartbeat timeout"
            f" {1e3 * lo:g}..{1e3 * hi:g} ms",
        )

    def _fresh_diagnostics(self, wait_s: float) -> Generator[_Wait, bool, dict[str, int] | None]:
        """The ECU's counts (``Diagnostics`` summed since the first one heard) at the next
        Diagnostics frame, if one comes within ``wait_s``, else None."""
        n = self.streams["Diagnostics"].frames
        yield _Wait(lambda: self.streams["Diagnostics"].frames > n, wait_s)
        return dict(self._diagnostics.counts) if self.streams["Diagnostics"].frames > n else None

    def _receiver_rules(self) -> Generator[_Wait, bool, dict[str, int]]:
        """Bad frames in SWITCH_ON_DISABLED (power stage off): none may be acted on."""
        sent = {"crc": 0, "length": 0, "unknown_id": 0, "counter": 0, "value": 0, "auth": 0}
        shutdown = int(Request.SHUTDOWN)
        fid = self._control_id

        def stimulus(name: str, frame: Frame, kind: str, expected: str) -> Script:
            counter = frame[1][1] & 0x0F
            states = yield from self._unchanged_after([frame])
            sent[kind] += 1
            acted = State.READY_TO_SWITCH_ON in states
            self._check(
                f"rx.{name}",
                not acted,
                "acted on: " + " -> ".join(s.name for s in states) if acted else "not acted on",
                expected,
            )
            if acted:  # it took the frame, counter and all; back to where the next one expects it
                self._ctl_last = counter
                yield from self._goto(State.SWITCH_ON_DISABLED)

        good = self._control_frame(shutdown, self._next_ctl())
        yield from stimulus(
            "bad_crc", (fid, bytes([good[1][0] ^ 0x5A]) + good[1][1:]), "crc", "rejected"
        )
        # A DLC a classic bus carries (7), other than the table's 8.
        yield from stimulus("wrong_dlc", (fid, good[1][:-1]), "length", "rejected")
        yield from stimulus("extended_id", (fid | EXTENDED_FLAG, good[1]), "unknown_id", "ignored")
        unknown = self._unknown_id()
        yield from stimulus("unknown_id", (unknown, bytes(8)), "unknown_id", "rejected")
        bad_value = self._control_frame(0xEE, self._next_ctl())
        yield from stimulus("bad_value", bad_value, "value", "rejected (no such request)")
        node_zero = self._control_frame(
            shutdown,
            self._next_ctl(),
            fid=LAYOUT_OF[Control].message_type << 4,  # node 0
        )
        yield from stimulus("node_zero", node_zero, "unknown_id", "ignored (node 0: foreign)")
        status = self.latest.get("Status")
        if isinstance(status, Status) and not status.authentication:
            signed = self._control_frame(
                shutdown, self._next_ctl(), tail=bytes(range(1, 6)), authenticated=True
            )
            yield from stimulus(
                "authenticated_without_key",
                signed,
                "auth",
                "rejected (auth: this ECU has no key), the counter check unmoved",
            )
        # Counters: one accepted frame, a repeat of its counter, then a jump beyond max_delta.
        ok = yield from self._request(Request.SHUTDOWN, State.READY_TO_SWITCH_ON)
        c = self._ctl_last if self._ctl_last is not None else 0
        states = yield from self._unchanged_after(
            [self._control_frame(int(Request.DISABLE_VOLTAGE), c)]
        )
        sent["counter"] += 1
        self._check(
            "rx.repeated_counter",
            ok and State.SWITCH_ON_DISABLED not in states,
            "acted on" if State.SWITCH_ON_DISABLED in states else "not acted on",
            "rejected (the counter of the last accepted Control)",
        )
        yield from self._goto(State.SWITCH_ON_DISABLED)
        jump = (self._next_ctl() + 1) % 16  # delta 2 > Control's max_delta 1
        states = yield from self._unchanged_after([self._control_frame(shutdown, jump)])
        sent["counter"] += 1
        self._check(
            "rx.skipped_counter",
            State.READY_TO_SWITCH_ON not in states,
            "acted on" if State.READY_TO_SWITCH_ON in states else "not acted on",
            "rejected (counter jumped by 2, Control's max_delta is 1)",
        )
        if State.READY_TO_SWITCH_ON in states:
            self._ctl_last = jump
            yield from self._goto(State.SWITCH_ON_DISABLED)
        else:
            self._ctl_last = jump  # a conforming ECU resynchronises to the rejected counter
            ok = yield from self._request(Request.SHUTDOWN, State.READY_TO_SWITCH_ON)
            self._check(
                "rx.counter_resync",
                ok,
                "accepted" if ok else "rejected",
                "the frame after a jump is accepted (counter compared with the rejected one)",
            )
            yield from self._goto(State.SWITCH_ON_DISABLED)
        # Out of its value table and repeating the last accepted counter: the first failing
        # rule (the value table) names the rejection.
        last = self._ctl_last if self._ctl_last is not None else 0
        before = yield from self._fresh_diagnostics(wait_s=0.25)
        states = yield from self._unchanged_after([self._control_frame(0xEE, last)])
        sent["value"] += 1
        after = yield from self._fresh_diagnostics(wait_s=0.25)
        if before is None or after is None:
            counted = "no Diagnostics frame"
        else:
            counted = (
                f"value +{after['rejected_value'] - before['rejected_value']},"
                f" counter +{after['rejected_counter'] - before['rejected_counter']}"
            )
        self._check(
            "rx.value_before_counter",
            State.READY_TO_SWITCH_ON not in states and counted == "value +1, counter +0",
            counted,
            "value +1, counter +0, not acted on (the first failing rule names the rejection)",
        )
        yield from self._reserved_bytes()
        return sent

    def _reserved_bytes(self) -> Script:
        """Without SecOC, bytes 3..7 of ``Control`` are reserved: ignored on reception."""
        mark = len(self.status_log)
        last, c = self._ctl_last, self._next_ctl()
        self._out.append(self._control_frame(int(Request.SHUTDOWN), c, tail=b"\x5a" * 5))
        self._ctl_last = c
        ok = yield _Wait(
            lambda: State.READY_TO_SWITCH_ON in self._states_since(mark), self.config.settle_s
        )
        if not ok:
            self._ctl_last = last  # not taken: the ECU still expects c
        self._check(
            "rx.reserved_bytes",
            ok,
            "acted on" if ok else "not acted on",
            "acted on (bytes 3..7 nonzero without SecOC are reserved, ignored on reception)",
        )
        yield from self._goto(State.SWITCH_ON_DISABLED)

    def _unknown_id(self) -> int:
        used = {layout.message_type for layout in LAYOUTS.values()}
        free = max(t for t in range(0x10, 0x70) if t not in used)
        return frame_id(free, self.node)

    def _state_walk(self) -> Script:
        """Every transition of the table reachable with requests, each from its own state."""
        edges = [
            (s, r, n)
            for (s, r), n in TRANSITIONS.items()
            if s not in (State.FAULT, State.QUICK_STOP_ACTIVE)
        ]
        failed = []
        for state, request, nxt in edges:
            if not (yield from self._goto(state)):
                failed.append(f"{state.name} unreachable")
                continue
            if state is State.OPERATION_ENABLED:
                yield self._settle(self.config.enable_s)
            ok = yield from self._request(request, nxt)
            if not ok:
                failed.append(f"{state.name} + {request.name} -> {self.state}")
        refused = yield from self._refused_request()
        self._check(
            "state.transitions",
            not failed,
            f"{len(edges) - len(failed)} of {len(edges)}" + (f"; {failed[0]}" if failed else ""),
            "every (state, request) of the table leads to its next state",
        )
        self._check(
            "state.refused_request",
            refused,
            "state unchanged" if refused else "acted on",
            "ENABLE_OPERATION in SWITCH_ON_DISABLED is ignored",
        )

    def _refused_request(self) -> Generator[_Wait, bool, bool]:
        yield from self._goto(State.SWITCH_ON_DISABLED)
        mark = len(self.status_log)
        self._control(Request.ENABLE_OPERATION)
        yield self._settle()
        return all(s is State.SWITCH_ON_DISABLED for s in self._states_since(mark))

    def _enable(self) -> Generator[_Wait, bool, bool]:
        return (yield from self._goto(State.OPERATION_ENABLED))

    def _missed_now(self) -> int:
        return self.status_log[-1][4] if self.status_log else 0

    def _next_status(self) -> Generator[_Wait, bool, None]:
        n = len(self.status_log)
        yield _Wait(lambda: len(self.status_log) > n, 0.05)

    def _deadlines(self, T_s: float) -> Script:
        """Unanswered periods with the power stage on are missed deadlines, one each; a late
        answer counts as late and its boundary as missed."""
        if not (yield from self._enable()):
            self._check("timing.missed_deadlines", False, "could not enable", "-")
            return
        yield from self._next_status()
        before = self._missed_now()
        self._skip = 3
        yield _Wait(lambda: self._skip == 0, 0.05)
        yield self._settle(2 * T_s)
        yield from self._next_status()
        missed = self._missed_now() - before
        self._check(
            "timing.missed_deadlines",
            missed == 3,
            f"+{missed} for 3 unanswered periods",
            "+3 (one per period entered without a valid answer, power stage on)",
        )
        before = self._missed_now()
        self._skip = 1
        self._once = "late"
        yield _Wait(lambda: self._once is None, 0.05)
        yield self._settle(2 * T_s)
        yield from self._next_status()
        missed = self._missed_now() - before
        self._check(
            "timing.late_command_boundary",
            missed == 1,
            f"+{missed} missed deadline for one late answer",
            "+1 (the boundary the late answer missed); the late answer itself counts in"
            " Diagnostics.late_commands",
        )
        yield from self._stale_answers(T_s)
        yield from self._goto(State.SWITCH_ON_DISABLED)

    def _stale_answers(self, T_s: float) -> Script:
        """A second answer to the previous ``Feedback`` and one 15 periods old (modulo 16),
        each before the answer to the latest: both late, neither a second master (the count of
        missed deadlines is fresh: the check before ended on a Status)."""
        before, mark = self._missed_now(), len(self.status_log)
        self._once = "stale"
        yield _Wait(lambda: self._once is None, 0.05)
        yield self._settle(2 * T_s)
        yield from self._next_status()
        missed = self._missed_now() - before
        faults = [f.name for _, _, _, f, _ in self.status_log[mark:] if f is not Fault.NONE]
        self._check(
            "timing.stale_answers",
            missed == 0 and not faults,
            f"+{missed} missed deadlines, faults {faults or 'none'}",
            "+0, no fault: an answer naming another Feedback than the latest (modulo 16) is"
            " late, also after an answer to it in time; the answer to the latest is applied",
        )
        self._late_sent += 2

    def _second_master(self, T_s: float) -> Script:
        """Power stage on: a byte-identical repeat of the answer is a duplicate (no fault); a
        frame with its alive counter and other content, and a second answer to the same
        ``Feedback`` with another alive counter, are a second master's."""
        for once, name, fault in (
            ("duplicate", "second_master.duplicate", False),
            ("same_counter", "second_master.repeated_counter", True),
            ("double", "second_master.second_answer", True),
        ):
            if not (yield from self._enable()):
                self._check(name, False, "could not enable", "-")
                return
            # Two answers to one Feedback are a second master's only in time: a real-time host
            # that missed the boundary meanwhile tries again (up to three times).
            for _ in range(3 if once == "double" else 1):
                before, mark = self._missed_now(), len(self.status_log)
                self._once = once
                yield _Wait(lambda: self._once is None, 0.05)

                def tripped(mark: int = mark) -> bool:
                    log = self.status_log[mark:]
                    return any(f is Fault.SECOND_MASTER for _, _, _, f, _ in log)

                ok = yield _Wait(tripped, self.config.settle_s)
                if ok or self._missed_now() == before:
                    break
            self._rejected_counter += once != "double"
            self._check(
                name,
                ok == fault,
                "SECOND_MASTER" if ok else "no fault",
                ("SECOND_MASTER" if fault else "no fault")
                + {
                    "duplicate": " (a repeat of the whole frame, byte for byte)",
                    "same_counter": " (the last accepted alive counter, another byte)",
                    "double": " (two answers to one Feedback, alive counters c and c + 1)",
                }[once],
            )
            if ok:
                yield from self._fault_reaction(mark, name)
        yield from self._goto(State.SWITCH_ON_DISABLED)

    def _command_watchdog(self, T_s: float) -> Script:
        ident = self.latest.get("Identity")
        periods = ident.watchdog_periods if isinstance(ident, Identity) else 20
        if not (yield from self._enable()):
            self._check("watchdog.command", False, "could not enable", "-")
            return
        start = self.feedbacks
        self._answering = False
        mark = len(self.status_log)

        def tripped() -> bool:
            return any(f is Fault.WATCHDOG for _, _, _, f, _ in self.status_log[mark:])

        ok = yield _Wait(tripped, (2 * periods + 10) * T_s + self.config.settle_s)
        self._answering = True
        at = next((k for _, k, _, f, _ in self.status_log[mark:] if f is Fault.WATCHDOG), None)
        n = None if at is None else at - start - 1  # Feedback start was answered
        self._check(
            "watchdog.command",
            ok and n is not None and abs(n - periods) <= 1,
            f"WATCHDOG after {n} unanswered periods" if n is not None else "no WATCHDOG",
            f"WATCHDOG after {periods} (announced) +-1",
        )
        yield from self._fault_reaction(mark, "watchdog")

    def _fault_reaction(self, mark: int, what: str) -> Script:
        """After a fault: FAULT_REACTION_ACTIVE, FAULT one period later, ENABLE_OPERATION
        refused, FAULT_RESET back to SWITCH_ON_DISABLED."""
        yield _Wait(lambda: self.state is State.FAULT, self.config.settle_s)
        log = self.status_log[mark:]
        fra = next((k for _, k, s, _, _ in log if s is State.FAULT_REACTION_ACTIVE), None)
        flt = next((k for _, k, s, _, _ in log if s is State.FAULT), None)
        n = None if fra is None or flt is None else flt - fra
        self._check(
            f"fault.reaction.{what}",
            n == 1,
            f"FAULT {n} period(s) after FAULT_REACTION_ACTIVE"
            if n is not None
            else "states " + " -> ".join(s.name for _, _, s, _, _ in log[:4]),
            "FAULT_REACTION_ACTIVE (power stage off), FAULT one period later",
        )
        if self.state is State.FAULT:
            mark2 = len(self.status_log)
            self._control(Request.ENABLE_OPERATION)
            yield self._settle()
            latched = all(s is State.FAULT for s in self._states_since(mark2))
            ok = yield from self._request(Request.FAULT_RESET, State.SWITCH_ON_DISABLED)
            self._check(
                f"fault.reset.{what}",
                latched and ok,
                f"latched against ENABLE_OPERATION: {latched}; FAULT_RESET: {self.state}",
                "latched until FAULT_RESET, which leads to SWITCH_ON_DISABLED",
            )
        yield from self._goto(State.SWITCH_ON_DISABLED)

    def _heartbeat_watchdog(self, T_s: float) -> Script:
        ident = self.latest.get("Identity")
        timeout = ident.heartbeat_timeout if isinstance(ident, Identity) else 0.05
        # Supervised only once a host has taken the drive out of SWITCH_ON_DISABLED: there a
        # silent host has left, which is no fault (docs/protocol.md).
        yield from self._goto(State.READY_TO_SWITCH_ON)
        mark = len(self.status_log)
        self._heartbeat = False
        last = self._beat_at if self._beat_at is not None else self._now

        def lost() -> bool:
            return any(f is Fault.HOST_HEARTBEAT_LOST for _, _, _, f, _ in self.status_log[mark:])

        ok = yield _Wait(lost, 3 * timeout + self.config.settle_s)
        at = next(
            (t for t, _, _, f, _ in self.status_log[mark:] if f is Fault.HOST_HEARTBEAT_LOST), None
        )
        self._heartbeat = True
        self._next_beat = self._now
        gap = None if at is None else at - last
        slack = max(2 * T_s, 0.005)
        self._check(
            "watchdog.heartbeat",
            ok and gap is not None and timeout <= gap + 1e-9 <= timeout + slack + 1e-9,
            f"HOST_HEARTBEAT_LOST {1e3 * gap:.1f} ms after the last HostHeartbeat"
            if gap is not None
            else "no HOST_HEARTBEAT_LOST",
            f"after {1e3 * timeout:g} ms (announced) .. +{1e3 * slack:g} ms",
        )
        yield self._settle(2 * HEARTBEAT_PERIOD_S)
        yield from self._fault_reaction(mark, "heartbeat")

    def _e2e_fault(self) -> Script:
        yield from self._goto(State.SWITCH_ON_DISABLED)
        good = self._control_frame(int(Request.SHUTDOWN), self._next_ctl())
        bad = (self._control_id, bytes([good[1][0] ^ 0x33]) + good[1][1:])
        mark = len(self.status_log)
        self._out.extend([bad] * (E2E_FAULT_AFTER - 1))
        yield self._settle()
        early = any(f is Fault.E2E for _, _, _, f, _ in self.status_log[mark:])
        mark = len(self.status_log)
        self._out.extend([bad] * E2E_FAULT_AFTER)

        def tripped() -> bool:
            return any(f is Fault.E2E for _, _, _, f, _ in self.status_log[mark:])

        ok = yield _Wait(tripped, self.config.settle_s)
        self._sent_bad_crc = 2 * E2E_FAULT_AFTER - 1
        self._check(
            "e2e.fault",
            ok and not early,
            f"{E2E_FAULT_AFTER - 1} rejected in a row: {'E2E' if early else 'no fault'};"
            f" {E2E_FAULT_AFTER}: {'E2E' if ok else 'no fault'}",
            f"E2E after {E2E_FAULT_AFTER} consecutive rejected frames, not before",
        )
        if ok:
            yield from self._fault_reaction(mark, "e2e")

    def _counted(
        self, before: dict[str, int] | None, after: dict[str, int] | None, sent: dict[str, int]
    ) -> None:
        if before is None or after is None:
            self._check(
                "rx.counted", False, "no Diagnostics frame", "Diagnostics every 100 ms (DBC)"
            )
            return
        want = {
            "rejected_crc": sent["crc"] + self._sent_bad_crc,
            "rejected_length": sent["length"],
            "foreign": sent["unknown_id"],
            "rejected_counter": sent["counter"] + self._rejected_counter,
            "rejected_value": sent["value"],
            "late_commands": self._late_sent,
            "lost_frames": 0,
        }
        got = {name: after[name] - before[name] for name in want}
        # In real time a host's answers can also be late by themselves: at least the one. A
        # board's acceptance filters may keep the foreign stimuli from its receiver: at most.
        agrees = {"late_commands": operator.ge, "foreign": operator.le}
        wrong = [
            f"{k} +{got[k]} (sent {want[k]})"
            for k in want
            if not agrees.get(k, operator.eq)(got[k], want[k])
        ]
        self._check(
            "rx.counted",
            not wrong,
            ", ".join(f"{k.removeprefix('rejected_')} +{v}" for k, v in got.items())
            if not wrong
            else "; ".join(wrong),
            "Diagnostics counts every stimulus once, by kind (late_commands: at least the"
            " deliberate one; in real time an answer can be late by itself; foreign: at most"
            " the foreign ones, which acceptance filters may drop)",
        )

    def _frame_checks(self) -> None:
        """Over the whole run: CRC, length, counters and cycle times of the ECU's frames."""
        total = sum(s.frames for s in self.streams.values())
        self._check(
            "frames.crc",
            self.rejected["crc"] == 0,
            f"{self.rejected['crc']} bad CRC of {total + self.rejected['crc']}",
            "0 (CRC8H2F over the frame id and bytes 1..DLC-1)",
        )
        self._check(
            "frames.length",
            self.rejected["length"] == 0 and self.rejected["value"] == 0,
            f"{self.rejected['length']} wrong DLC, {self.rejected['value']} out-of-table values",
            "0",
        )
        bad = {n: s.bad_steps for n, s in self.streams.items() if s.bad_steps}
        self._check(
            "frames.counter",
            not bad and total > 0,
            ", ".join(f"{n} {v}" for n, v in bad.items()) + " steps other than +1"
            if bad
            else (f"every step +1 over {total} frames" if total else "no frame decoded"),
            "alive counter +1 per frame of each message, wrapping 15 -> 0",
        )
        for name in ("Status", "Diagnostics"):
            cycle = LAYOUTS[name].cycle_time_s or 0.0
            gap = self.streams[name].longest_gap()
            self._check(
                f"timing.{name.lower()}_cycle",
                gap <= CYCLE_TOLERANCE * cycle,
                f"longest gap {1e3 * gap:.1f} ms",
                f"<= {CYCLE_TOLERANCE:g} x {1e3 * cycle:g} ms (GenMsgCycleTime)",
            )
        self._status_phase()

    def _status_phase(self) -> None:
        """A cyclic ``Status`` (one that repeats the state, the fault and ``configured`` of the
        one before) comes exactly one cycle of periods after the previous ``Status`` of either
        kind; a multiple of it if ``Status`` frames were lost on the way."""
        ident = self.latest.get("Identity")
        if not isinstance(ident, Identity) or ident.T_s <= 0:
            return
        cycle = max(1, round((LAYOUTS["Status"].cycle_time_s or 0.0) / ident.T_s))
        log = [(*p, c) for p, c in zip(self._status_periods, self._status_configured, strict=True)]
        gaps = [b - a for (a, *was), (b, *now) in itertools.pairwise(log) if was == now]
        wrong = sorted({g for g in gaps if g <= 0 or g % cycle})
        self._check(
            "timing.status_phase",
            bool(gaps) and not wrong,
            f"{len(gaps)} cyclic Status, gaps off the cycle: {wrong[:5]} periods"
            if wrong
            else f"{len(gaps)} cyclic Status, each {cycle} periods after the Status before",
            f"{cycle} periods after the previous Status, cyclic or on event",
        )

    # -- protocol version 3: the drive placement ------------------------------------------

    def _version_3(self, T_s: float) -> Script:
        """The capability bits; on a board of version 3 with the drive placement, the
        configuration exchange, the setpoint timeout and the receiver rules on
        ``CurrentSetpoint`` (docs/protocol.md, "Drive placement"), then the board left in the
        host placement."""
        ident = self.latest.get("Identity")
        if not isinstance(ident, Identity):
            return
        drive = bool(ident.placements & PLACEMENT_BITS[Placement.DRIVE])
        if ident.protocol_version < 3 or not drive:
            self._capabilities_check(ident, [])
            reason = (
                f"protocol version {ident.protocol_version}: no drive placement"
                if ident.protocol_version < 3
                else "Identity announces no drive placement (placements bit 1)"
            )
            self.skipped.extend(Skipped(n, reason) for n in VERSION_3_CHECKS)
            return
        yield from self._goto(State.SWITCH_ON_DISABLED)
        wrong = yield from self._capability_probes(ident)
        self._capabilities_check(ident, wrong)
        try:
            table = self._table(ident, T_s)
        except (InvalidInput, ValueError) as e:
            for name in VERSION_3_CHECKS:
                self._check(name, False, f"no configuration table: {e}", "-")
            return
        before = yield from self._fresh_diagnostics(wait_s=0.25)
        configured = yield from self._config_checks(table, T_s)
        if configured:
            yield from self._setpoint_checks(T_s)
            after = yield from self._fresh_diagnostics(wait_s=0.25)
            self._v3_counted(before, after)
        else:
            for name in VERSION_3_CHECKS[VERSION_3_CHECKS.index("config.locked") :]:
                self._check(name, False, "not configured", "an OK commit before")
        yield from self._leave_drive_placement(table)

    def _capabilities_check(self, ident: Identity, wrong: list[str]) -> None:
        drive = bool(ident.placements & PLACEMENT_BITS[Placement.DRIVE])
        if ident.protocol_version < 3:
            bits_ok = ident.placements == 0 and ident.schemes == 0
            expected = "placements 0, schemes 0 (version 2: host placement only)"
        else:
            bits_ok = ident.placements != 0 and (ident.schemes != 0) == drive
            expected = (
                "placements not 0, schemes not 0 exactly with the drive placement; each"
                " PLACEMENT and SCHEME written answered OK if announced, else UNSUPPORTED"
            )
        self._check(
            "identity.capabilities",
            bits_ok and not wrong,
            f"placements {ident.placements}, schemes {ident.schemes}"
            + (f"; {'; '.join(wrong)}" if wrong else ""),
            expected,
        )

    def _capability_probes(self, ident: Identity) -> Generator[_Wait, bool, list[str]]:
        """Every placement and scheme written: OK where announced, UNSUPPORTED elsewhere."""
        wrong = []
        probes = (
            (ConfigIndex.PLACEMENT, ident.placements, PLACEMENT_BITS),
            (ConfigIndex.SCHEME, ident.schemes, SCHEME_BITS),
        )
        for index, bits, members in probes:
            for member, bit in members.items():
                want = ConfigStatus.OK if bits & bit else ConfigStatus.UNSUPPORTED
                ans = yield from self._config(ConfigOp.WRITE, index, int(member))
                if ans is None or ans.status is not want:
                    wrong.append(f"{index.name} {member.name}: {_said(ans)}")
        return wrong

    def _table(self, ident: Identity, T_s: float) -> dict[ConfigIndex, int]:
        """The table written: the motor file's model, the best scheme announced, setpoints
        every ECU period (Feedback every period, as in the host placement)."""
        mf = self.config.motor_file or MotorFile(MotorParams(), EncoderParams())
        observer = ident.schemes & SCHEME_BITS[CurrentScheme.OBSERVER]
        preset = PRESETS["improved" if observer else "baseline"]
        ctrl = DriveController(mf.motor, mf.encoder, mf.inverter, preset, T_s)
        setup = setup_of(ctrl, Placement.DRIVE, T_s, self.config.setpoint_timeout_s)
        return table_of(setup)

    def _config_frame(self, op: int, index: int, value: int) -> Frame:
        """A ``ConfigRequest`` with the next counter (``op`` may lie outside its table)."""
        c = 0 if self._cfg_last is None else (self._cfg_last + 1) % 16
        fid, data = encode(ConfigRequest(ConfigOp.READ, index, value), c, self.node)
        body = bytearray(data)
        body[1] = (body[1] & 0x0F) | (op << 4)
        body[0] = e2e_crc(fid, body)
        return fid, bytes(body)

    def _config(
        self, op: int, index: int = 0, value: int = 0
    ) -> Generator[_Wait, bool, ConfigValue | None]:
        """One ``ConfigRequest``; its answer, if one comes within ``settle_s``."""
        n = len(self.config_answers)
        frame = self._config_frame(op, index, value)
        self._out.append(frame)
        if op in _CONFIG_OPS:  # a value rejection leaves the counter check where it was
            self._cfg_last = frame[1][1] & 0x0F
        ok = yield _Wait(lambda: len(self.config_answers) > n, self.config.settle_s)
        return self.config_answers[n] if ok else None

    def _configured_now(self) -> Generator[_Wait, bool, int]:
        """``Status.configured`` of the next Status."""
        yield from self._next_status()
        status = self.latest.get("Status")
        return status.configured if isinstance(status, Status) else -1

    def _config_checks(
        self, table: dict[ConfigIndex, int], T_s: float
    ) -> Generator[_Wait, bool, bool]:
        """Power stage off: write and read back the table, bad writes, a wrong commit, the
        enable refused, the commit; whether the board is configured at the end."""
        yield from self._write_readback(table)
        yield from self._bad_writes(table, T_s)
        crc = table_crc(table)
        ans = yield from self._config(ConfigOp.COMMIT, value=as_int32(crc + 1))
        configured = yield from self._configured_now()
        self._check(
            "config.commit_mismatch",
            ans is not None
            and ans.status is ConfigStatus.MISMATCH
            and ans.value == crc
            and configured == 0,
            f"{_said(ans)}, Status.configured {configured}",
            f"MISMATCH with the ECU's CRC-32 {crc}, Status.configured 0",
        )
        ok = yield from self._goto(State.SWITCHED_ON)
        mark = len(self.status_log)
        self._control(Request.ENABLE_OPERATION)
        yield self._settle()
        states = self._states_since(mark)
        self._check(
            "config.enable_unconfigured",
            ok and State.OPERATION_ENABLED not in states,
            "acted on" if State.OPERATION_ENABLED in states else "not acted on",
            "ENABLE_OPERATION ignored while the drive placement is written, not committed",
        )
        yield from self._goto(State.SWITCH_ON_DISABLED)
        ans = yield from self._config(ConfigOp.COMMIT, value=crc)
        configured = yield from self._configured_now()
        done = ans is not None and ans.status is ConfigStatus.OK and ans.value == crc
        self._check(
            "config.commit",
            done and configured == 1,
            f"{_said(ans)}, Status.configured {configured}",
            f"OK with the CRC-32 {crc}, Status.configured 1",
        )
        return done and configured == 1

    def _write_readback(self, table: dict[ConfigIndex, int]) -> Script:
        bad = []
        for op in (ConfigOp.WRITE, ConfigOp.READ):
            for index, raw in table.items():
                ans = yield from self._config(op, index, raw if op is ConfigOp.WRITE else 0)
                if not (
                    ans is not None
                    and ans.status is ConfigStatus.OK
                    and ans.index == index
                    and ans.value == raw
                ):
                    bad.append(f"{op.name} {index.name} {raw}: {_said(ans)}")
        n = 2 * len(table)
        self._check(
            "config.write_readback",
            not bad,
            f"{n - len(bad)} of {n} answered OK with the value written"
            + (f"; {bad[0]}" if bad else ""),
            f"every index ({len(table)}), WRITE and READ: OK, the value written",
        )

    def _bad_writes(self, table: dict[ConfigIndex, int], T_s: float) -> Script:
        """Out-of-range writes (the value held unchanged), an unknown index, an op outside
        its value table (rejected: no answer)."""
        wrong = []
        cases = (
            (ConfigIndex.R, -5),
            (ConfigIndex.POLE_PAIRS, 0),
            (ConfigIndex.SETPOINT_PERIOD, round(1.5 * T_s * 1e6)),  # not whole periods
        )
        for index, raw in cases:
            ans = yield from self._config(ConfigOp.WRITE, index, raw)
            back = yield from self._config(ConfigOp.READ, index)
            if ans is None or ans.status is not ConfigStatus.OUT_OF_RANGE:
                wrong.append(f"{index.name} {raw}: {_said(ans)}")
            if back is None or back.value != table[index]:
                wrong.append(f"{index.name} read back: {_said(back)}")
        self._check(
            "config.out_of_range",
            not wrong,
            "; ".join(wrong) or "OUT_OF_RANGE each, the value held unchanged",
            "OUT_OF_RANGE (R -5 uOhm, POLE_PAIRS 0, SETPOINT_PERIOD 1.5 periods), the value"
            " held unchanged",
        )
        w = yield from self._config(ConfigOp.WRITE, UNKNOWN_CONFIG_INDEX, 1)
        r = yield from self._config(ConfigOp.READ, UNKNOWN_CONFIG_INDEX)
        self._check(
            "config.unknown_index",
            all(a is not None and a.status is ConfigStatus.UNKNOWN_INDEX for a in (w, r)),
            f"WRITE {_said(w)}, READ {_said(r)}",
            f"UNKNOWN_INDEX for index {UNKNOWN_CONFIG_INDEX}, WRITE and READ",
        )
        ans = yield from self._config(BAD_CONFIG_OP, ConfigIndex.R)
        self._v3_sent["value"] += 1
        self._check(
            "config.bad_op",
            ans is None,
            _said(ans),
            f"no answer (op {BAD_CONFIG_OP} is outside its value table: rejected, value)",
        )

    def _setpoint_checks(self, T_s: float) -> Script:
        """Power stage on, 0 A: a write and a commit locked; the setpoint timeout and its
        reaction; bad ``CurrentSetpoint`` frames, each in place of the valid ones, which must
        not keep the drive from its timeout (or, for a reserved bit, must)."""
        self._setpoints = True
        yield from self._locked()
        timeout = max(1, round(self.config.setpoint_timeout_s / T_s))
        n, mark = yield from self._stimulate(self._sp_silence, T_s)
        at = _first_fault(self._status_periods[mark:])
        state = None if at is None else self._status_periods[mark + at][1]
        self._check(
            "setpoint.timeout",
            self._in_time(n, timeout, T_s) and state is State.FAULT_REACTION_ACTIVE,
            f"SETPOINT_TIMEOUT {n} periods after the last setpoint, in {state.name}"
            if n is not None and state is not None
            else "no SETPOINT_TIMEOUT",
            f"SETPOINT_TIMEOUT in FAULT_REACTION_ACTIVE {timeout + 1} periods after the last"
            f" setpoint ({1e3 * self.config.setpoint_timeout_s:g} ms written)"
            + self._in_time_range(T_s),
        )
        yield from self._reaction(mark, n, T_s)
        stimuli = (
            ("bad_crc", self._sp_bad_crc, "crc"),
            ("wrong_dlc", self._sp_wrong_dlc, "length"),
            ("repeated_counter", self._sp_repeat, "counter (a byte-identical repeat)"),
            ("skipped_counter", self._sp_skip, "counter (jumps of 3, max_delta 2)"),
        )
        for name, stimulus, kind in stimuli:
            yield from self._refused(f"setpoint.rx.{name}", stimulus, kind, T_s)
        yield from self._acted_on(
            "setpoint.rx.reserved_bit",
            self._sp_reserved,
            "byte 1 bit 4 (Control's authenticated) is reserved in CurrentSetpoint, which has"
            " no SecOC",
            T_s,
        )
        yield from self._group_checks(T_s)

    def _refused(
        self, name: str, stimulus: Callable[[], list[Frame]], kind: str, T_s: float
    ) -> Script:
        """``stimulus`` in place of the valid setpoints must not hold off the timeout."""
        timeout = max(1, round(self.config.setpoint_timeout_s / T_s))
        n, _ = yield from self._stimulate(stimulus, T_s)
        self._check(
            name,
            self._in_time(n, timeout, T_s),
            f"SETPOINT_TIMEOUT {n} periods after the last valid setpoint"
            if n is not None
            else "acted on: no SETPOINT_TIMEOUT",
            f"rejected ({kind}): SETPOINT_TIMEOUT {timeout + 1} periods after the last"
            f" valid setpoint{self._in_time_range(T_s)}, as without it",
        )
        yield from self._recover(T_s)

    def _acted_on(
        self, name: str, stimulus: Callable[[], list[Frame]], why: str, T_s: float
    ) -> Script:
        """``stimulus`` in place of the valid setpoints must hold off the timeout."""
        n, _ = yield from self._stimulate(stimulus, T_s, accepted=True)
        self._check(
            name,
            n is None,
            "acted on" if n is None else f"rejected: SETPOINT_TIMEOUT after {n} periods",
            f"acted on: {why}; no SETPOINT_TIMEOUT over 3 timeouts",
        )
        yield from self._recover(T_s)

    def _group_checks(self, T_s: float) -> Script:
        """``GroupSetpoint`` in place of ``CurrentSetpoint`` (docs/protocol.md, "Group
        setpoint"): this node's slot acted on; another slot's, a repeat, a bad CRC and a
        reference beyond ``Limits.i_max`` not."""
        enc, limits = self.latest.get("Encoder"), self.latest.get("Limits")
        if not isinstance(enc, Encoder) or not enc.group_setpoint:
            reason = "Encoder announces no GroupSetpoint (group_setpoint 0)"
            self.skipped.extend(Skipped(n, reason) for n in GROUP_CHECKS)
            return
        g, s = self._group, self._slot
        yield from self._acted_on(
            "group.accepted", self._gp_valid, f"slot {s} of group {g}, 0 A, bit {s - 1} set", T_s
        )
        other = s % 4 + 1
        # The repeat first: of the frame group.accepted ended on.
        stimuli = [
            ("group.stale", self._gp_repeat, "counter (a byte-identical repeat)"),
            ("group.other_slot", self._gp_other, f"slot {other} only, 0 A in slot {s}"),
            ("group.bad_crc", self._gp_bad_crc, "crc"),
        ]
        for name, stimulus, kind in stimuli:
            yield from self._refused(name, stimulus, kind, T_s)
        beyond = min(limits.i_max + 1.0, 63.96875) if isinstance(limits, Limits) else 0.0
        if not isinstance(limits, Limits) or beyond <= limits.i_max:
            self.skipped.append(Skipped("group.out_of_range", "Limits.i_max at the frame's range"))
            return
        self._gp_beyond_a = beyond
        yield from self._refused(
            "group.out_of_range", self._gp_beyond, f"{beyond:g} A beyond Limits.i_max", T_s
        )

    @staticmethod
    def _late_periods(T_s: float) -> int:
        """How many periods after the Feedback it answers a setpoint may land (real time: the
        host's latency, as the heartbeat check allows it)."""
        return max(1, round(max(2 * T_s, 0.005) / T_s))

    def _in_time(self, n: int | None, timeout: int, T_s: float) -> bool:
        return n is not None and timeout <= n <= timeout + 1 + self._late_periods(T_s)

    def _in_time_range(self, T_s: float) -> str:
        return f" -1 .. +{self._late_periods(T_s)} (the setpoint's latency)"

    def _locked(self) -> Script:
        """A write and a commit with the power stage on: both LOCKED (the board configured
        again if one was taken)."""
        if not (yield from self._enable()):
            self._check("config.locked", False, "could not enable", "-")
            return
        index = ConfigIndex.R
        held = yield from self._config(ConfigOp.READ, index)
        w = yield from self._config(ConfigOp.WRITE, index, held.value if held else 0)
        c = yield from self._config(ConfigOp.COMMIT)
        self._check(
            "config.locked",
            all(a is not None and a.status is ConfigStatus.LOCKED for a in (w, c)),
            f"WRITE {_said(w)}, COMMIT {_said(c)}",
            "LOCKED, both (power stage on)",
        )
        yield from self._recover(0.05)

    def _stimulate(
        self, stimulus: Callable[[], list[Frame]], T_s: float, accepted: bool = False
    ) -> Generator[_Wait, bool, tuple[int | None, int]]:
        """Enabled, 0 A setpoints, then ``stimulus`` every quarter of the timeout in place of
        them: the periods from the last valid setpoint to ``SETPOINT_TIMEOUT`` (None: none
        within two timeouts, three if ``accepted``) and the Status mark it started at."""
        mark = len(self.status_log)
        if not (yield from self._enable()):
            return None, mark
        yield self._settle(5 * T_s)
        timeout = max(1, round(self.config.setpoint_timeout_s / T_s))
        mark = len(self.status_log)
        self._sp_every = max(1, timeout // SETPOINT_STIMULI)
        self._sp_wait = 1
        self._sp_stimulus = stimulus
        p0 = self._sp_period

        def tripped() -> bool:
            return _first_fault(self._status_periods[mark:]) is not None

        window = (3 if accepted else 2) * self.config.setpoint_timeout_s + self.config.settle_s
        yield _Wait(tripped, window)
        self._sp_stimulus = None
        at = _first_fault(self._status_periods[mark:])
        return (None if at is None else self._status_periods[mark + at][0] - p0), mark

    def _reaction(self, mark: int, n: int | None, T_s: float) -> Script:
        """``SETPOINT_TIMEOUT``'s reaction: ``FAULT`` (power stage off) after the ramp and
        the hold; reset."""
        reaction = round((SETPOINT_RAMP_S + SETPOINT_HOLD_S) / T_s)
        yield _Wait(lambda: self.state is State.FAULT, (reaction + 10) * T_s + self.config.settle_s)
        log = self._status_periods[mark:]
        at = _first_fault(log)
        off = next((p for p, s, _ in log if s is State.FAULT), None)
        m = None if at is None or off is None else off - log[at][0]
        self._check(
            "setpoint.reaction",
            m is not None and abs(m - reaction) <= 1,
            f"FAULT {m} periods ({1e3 * m * T_s:.1f} ms) after SETPOINT_TIMEOUT, power stage"
            f" off {(n or 0) + m} periods ({1e3 * ((n or 0) + m) * T_s:.1f} ms) after the last"
            " setpoint"
            if m is not None
            else "no SETPOINT_TIMEOUT"
            if at is None
            else "no FAULT",
            f"FAULT {reaction} periods +-1 after it ({1e3 * SETPOINT_RAMP_S:g} ms ramp to 0 A,"
            f" {1e3 * SETPOINT_HOLD_S:g} ms hold, power stage on throughout)",
        )
        yield from self._recover(T_s)

    def _recover(self, T_s: float) -> Script:
        """Back to ``SWITCH_ON_DISABLED``: a fault reaction waited out, a fault reset."""
        reaction = (SETPOINT_RAMP_S + SETPOINT_HOLD_S) + 10 * T_s + self.config.settle_s
        if self.state is State.FAULT_REACTION_ACTIVE:
            yield _Wait(lambda: self.state is not State.FAULT_REACTION_ACTIVE, reaction)
        if self.state is State.FAULT:
            yield from self._request(Request.FAULT_RESET, State.SWITCH_ON_DISABLED)
        yield from self._goto(State.SWITCH_ON_DISABLED)

    def _v3_counted(self, before: dict[str, int] | None, after: dict[str, int] | None) -> None:
        if before is None or after is None:
            self._check(
                "setpoint.rx.counted", False, "no Diagnostics frame", "Diagnostics every 100 ms"
            )
            return
        got = {k: after[f"rejected_{k}"] - before[f"rejected_{k}"] for k in self._v3_sent}
        self._check(
            "setpoint.rx.counted",
            got == self._v3_sent,
            ", ".join(f"{k} +{v}" for k, v in got.items()),
            ", ".join(f"{k} +{v}" for k, v in self._v3_sent.items())
            + " (each bad CurrentSetpoint and ConfigRequest counted once, by kind)",
        )

    def _leave_drive_placement(self, table: dict[ConfigIndex, int]) -> Script:
        """The board left as found: the host placement committed."""
        self._setpoints = False
        host = {**table, ConfigIndex.PLACEMENT: int(Placement.HOST)}
        yield from self._config(ConfigOp.WRITE, ConfigIndex.PLACEMENT, int(Placement.HOST))
        yield from self._config(ConfigOp.COMMIT, value=table_crc(host))

    # -- CurrentSetpoint frames and stimuli -------------------------------------------------

    def _setpoint_frame(self, counter: int) -> Frame:
        return encode(CurrentSetpoint(0.0, 0.0, 0.0), counter, self.node)

    def _sp_next(self) -> int:
        return 0 if self._sp_last is None else (self._sp_last + 1) % 16

    def _answer_setpoint(self) -> None:
        """A 0 A setpoint answers the Feedback; a stimulus every ``_sp_every`` in its place."""
        stimulus = self._sp_stimulus
        if stimulus is None:
            self._sp_last = self._sp_next()
            self._sp_frame = self._valid_setpoint(self._sp_last)
            self._out.append(self._sp_frame)
            self._sp_period = self._period
            return
        self._sp_wait -= 1
        if self._sp_wait <= 0:
            self._sp_wait = self._sp_every
            self._out.extend(stimulus())

    def _sp_silence(self) -> list[Frame]:
        return []

    def _sp_bad_crc(self) -> list[Frame]:
        fid, data = self._setpoint_frame(self._sp_next())
        self._v3_sent["crc"] += 1
        return [(fid, bytes([data[0] ^ 0x5A]) + data[1:])]

    def _sp_wrong_dlc(self) -> list[Frame]:
        fid, data = self._setpoint_frame(self._sp_next())
        self._v3_sent["length"] += 1
        return [(fid, data[:-1])]

    def _sp_repeat(self) -> list[Frame]:
        assert self._sp_frame is not None  # a valid setpoint went before
        self._v3_sent["counter"] += 1
        return [self._sp_frame]

    def _sp_skip(self) -> list[Frame]:
        self._sp_last = (self._sp_next() + 2) % 16  # a conforming ECU resynchronises to it
        self._v3_sent["counter"] += 1
        return [self._setpoint_frame(self._sp_last)]

    def _sp_reserved(self) -> list[Frame]:
        self._sp_last = self._sp_next()
        fid, data = self._setpoint_frame(self._sp_last)
        body = bytearray(data)
        body[1] |= 0x10
        body[0] = e2e_crc(fid, body)
        return [(fid, bytes(body))]

    def _valid_setpoint(self, counter: int) -> Frame:
        """The 0 A setpoint: ``SecuredSetpoint`` authenticated (and recorded) in the keyed
        session, else ``CurrentSetpoint``."""
        if self._secoc is None:
            return self._setpoint_frame(counter)
        frame = self._secured(counter)
        self._sp_recorded.append(frame)
        return frame

    def _secured(self, counter: int) -> Frame:
        fid, data = encode(SecuredSetpoint(0.0), counter, self.node)
        assert self._secoc is not None  # the keyed session's
        return fid, self._secoc.protect(fid, data, SETPOINT_MAC_BYTES)

    # -- the keyed session ---------------------------------------------------------------

    def _keyed_session(self) -> Script:
        """A board with the kit's key: the authenticated walk to ``OPERATION_ENABLED`` in the
        drive placement, valid ``SecuredSetpoint`` frames held, then each bad kind in their
        place (docs/protocol.md, "Conformance test", the keyed session)."""
        ident = yield from self._keyed_board()
        if ident is None:
            return
        T_s = ident.T_s
        table = self._table(ident, T_s)
        if not (yield from self._keyed_configure(table)):
            return
        self._setpoints = True
        before = yield from self._fresh_diagnostics(wait_s=0.25)
        yield from self._keyed_accepted(T_s)
        stimuli = (
            ("unauthenticated", self._sa_unauthenticated, "auth: authenticated = 0, no MAC"),
            ("bad_mac", self._sa_bad_mac, "auth: a MAC bit changed, the CRC right"),
            ("replayed", self._sa_replayed, "auth: a valid frame sent again, its counter due"),
            ("plain", self._sa_plain, "auth: CurrentSetpoint to a board with a key"),
        )
        for name, stimulus, kind in stimuli:
            self._sa_sent = 0
            yield from self._refused(f"setpoint.auth.{name}", stimulus, kind, T_s)
        after = yield from self._fresh_diagnostics(wait_s=0.25)
        self._auth_counted(before, after)
        yield from self._leave_drive_placement(table)

    def _keyed_board(self) -> Generator[_Wait, bool, Identity | None]:
        """The board's announcement, if it holds a key and has the drive placement; else
        every keyed check failed with the reason, and None."""
        cfg = self.config
        ids = {frame_id(LAYOUT_OF[c].message_type, self.node) for c in (Control, HostHeartbeat)}
        ok = yield _Wait(
            lambda: self.feedbacks > 0 and self.state is not None and ids <= self._synced,
            cfg.connect_timeout_s,
        )
        announced = ok and (yield _Wait(lambda: self._announced_at is not None, 1.5))
        ident, status = self.latest.get("Identity"), self.latest.get("Status")
        if not ok:
            why = (
                "no Feedback, Status and FreshnessSync of Control and HostHeartbeat"
                f" within {cfg.connect_timeout_s:g} s"
            )
        elif not announced or not isinstance(ident, Identity):
            why = "no Identity, Limits and Encoder"
        elif not isinstance(status, Status) or not status.authentication:
            why = "Status.authentication 0: the board has no key"
        elif ident.protocol_version < 3 or not ident.placements & PLACEMENT_BITS[Placement.DRIVE]:
            why = "Identity announces no drive placement"
        else:
            return ident
        for name in KEYED_CHECKS:
            self._check(name, False, why, "a board of version 3 with the kit's key")
        return None

    def _keyed_configure(self, table: dict[ConfigIndex, int]) -> Generator[_Wait, bool, bool]:
        """The drive placement's table written and committed, ``SecuredSetpoint``'s freshness
        synced; else every keyed check failed."""
        yield from self._goto(State.SWITCH_ON_DISABLED)
        for index, raw in table.items():
            yield from self._config(ConfigOp.WRITE, index, raw)
        ans = yield from self._config(ConfigOp.COMMIT, value=table_crc(table))
        secured = frame_id(LAYOUT_OF[SecuredSetpoint].message_type, self.node)
        synced = yield _Wait(lambda: secured in self._synced, self.config.settle_s)
        if ans is not None and ans.status is ConfigStatus.OK and synced:
            return True
        for name in KEYED_CHECKS:
            measured = f"COMMIT {_said(ans)}, SecuredSetpoint synced {synced}"
            self._check(name, False, measured, "COMMIT OK, a FreshnessSync of SecuredSetpoint")
        return False

    def _keyed_accepted(self, T_s: float) -> Script:
        """The authenticated walk to ``OPERATION_ENABLED``, then three setpoint timeouts of
        valid ``SecuredSetpoint`` frames, one a period: no fault."""
        enabled = yield from self._enable()
        self._check(
            "secoc.handshake",
            enabled,
            f"{self.state.name if self.state else None} reached"
            if enabled
            else f"stopped in {self.state.name if self.state else None}",
            "OPERATION_ENABLED by authenticated Control and HostHeartbeat (drive placement)",
        )
        mark = len(self.status_log)
        yield self._settle(3 * self.config.setpoint_timeout_s)
        faults = {f.name for _, _, _, f, _ in self.status_log[mark:] if f is not Fault.NONE}
        held = enabled and not faults and self.state is State.OPERATION_ENABLED
        self._check(
            "setpoint.auth.accepted",
            held,
            f"{self.state.name if self.state else None}, faults {sorted(faults) or 'none'}",
            "acted on: OPERATION_ENABLED, no fault over 3 setpoint timeouts",
        )
        yield from self._recover(T_s)

    def _auth_counted(self, before: dict[str, int] | None, after: dict[str, int] | None) -> None:
        """The bad setpoints are ``auth`` rejections, which ``Diagnostics`` does not carry: none
        counted under another kind."""
        kinds = ("crc", "length", "counter", "value")
        got = (
            None
            if before is None or after is None
            else {k: after[f"rejected_{k}"] - before[f"rejected_{k}"] for k in kinds}
        )
        self._check(
            "setpoint.auth.counted",
            got is not None and not any(got.values()),
            "no Diagnostics frame"
            if got is None
            else ", ".join(f"{k} +{v}" for k, v in got.items()),
            ", ".join(f"{k} +0" for k in kinds)
            + " (each bad setpoint an auth rejection, which Diagnostics does not count)",
        )

    def _sa_due(self) -> int:
        """How many bad setpoints went before this one in place of the valid ones: each
        carries the alive counter after the one before, so a board that takes them takes
        every one (a conforming board checks the MAC first, and never moves its counter)."""
        i, self._sa_sent = self._sa_sent, self._sa_sent + 1
        return i

    def _sa_unauthenticated(self) -> list[Frame]:
        counter = (self._sp_next() + self._sa_due()) % 16
        return [encode(SecuredSetpoint(0.0), counter, self.node)]

    def _sa_bad_mac(self) -> list[Frame]:
        fid, data = self._secured((self._sp_next() + self._sa_due()) % 16)
        body = bytearray(data)
        body[7] ^= 0x01
        body[0] = e2e_crc(fid, body)
        return [(fid, bytes(body))]

    def _sa_replayed(self) -> list[Frame]:
        return [self._sp_recorded[self._sa_due()]]

    def _sa_plain(self) -> list[Frame]:
        frame = encode(CurrentSetpoint(0.0, 0.0, 0.0), self._plain_counter, self.node)
        self._plain_counter = (self._plain_counter + 1) % 16
        return [frame]

    # -- GroupSetpoint stimuli --------------------------------------------------------------

    def _group_frame(self, slots: int, i_q_ref: float = 0.0) -> Frame:
        """The next ``GroupSetpoint`` of this node's group, ``i_q_ref`` in its slot."""
        self._gp_last = 0 if self._gp_last is None else (self._gp_last + 1) % 16
        refs = [0.0] * 4
        refs[self._slot - 1] = i_q_ref
        return encode(GroupSetpoint(slots, *refs), self._gp_last, self._group)

    def _gp_valid(self) -> list[Frame]:
        self._gp_frame = self._group_frame(1 << (self._slot - 1))
        return [self._gp_frame]

    def _gp_other(self) -> list[Frame]:
        return [self._group_frame(1 << (self._slot % 4))]

    def _gp_repeat(self) -> list[Frame]:
        if self._gp_frame is None:
            # No valid frame of group.accepted to repeat (over a bus, a lockstep board's
            # setpoint timeout can end that check before its first stimulus): one, then its
            # repeats.
            return self._gp_valid()
        self._v3_sent["counter"] += 1
        return [self._gp_frame]

    def _gp_bad_crc(self) -> list[Frame]:
        fid, data = self._group_frame(1 << (self._slot - 1))
        self._gp_last = None if self._gp_last is None else (self._gp_last - 1) % 16
        self._v3_sent["crc"] += 1
        return [(fid, bytes([data[0] ^ 0x5A]) + data[1:])]

    def _gp_beyond(self) -> list[Frame]:
        return [self._group_frame(1 << (self._slot - 1), self._gp_beyond_a)]

    def stop_frames(self) -> list[Frame]:
        """A ``DISABLE_VOLTAGE`` to send when the test is interrupted, and the script ended."""
        self.done = True
        self._control(Request.DISABLE_VOLTAGE)
        return self._flush()

    @property
    def passed(self) -> bool:
        """Whether every check passed (and there was at least one)."""
        return bool(self.results) and all(r.passed for r in self.results)


_CONFIG_OPS = frozenset(int(o) for o in ConfigOp)
_SECURED_COMMANDS = frozenset(LAYOUT_OF[c].message_type for c in (Control, HostHeartbeat))


def _said(answer: ConfigValue | None) -> str:
    return "no answer" if answer is None else f"{answer.status.name} {answer.value}"


def _first_fault(log: list[tuple[int, State, Fault]]) -> int | None:
    """Index of the first ``SETPOINT_TIMEOUT`` in a log of (period, state, fault)."""
    return next((i for i, (_, _, f) in enumerate(log) if f is Fault.SETPOINT_TIMEOUT), None)
