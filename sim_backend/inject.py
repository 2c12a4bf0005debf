"""Fault injection on the frames crossing one point of a bus: sans-I/O and seeded.

An ``Injector`` sits where frames cross between a node and the bus and turns each frame into
what really arrives (lost, corrupted, garbled, duplicated, delayed, or nothing once stalled):
``process(frame, now)`` returns ``(deliver_at, frame)`` pairs and the caller delivers them when
due (``DelayLine``). One seeded ``random.Random`` per injector; the kinds, their order per frame
and what each costs the receivers are in docs/faults.md ("Fault injection"). ``parse_injection``
reads ``KIND=VALUE`` texts and refuses a bad one with a one-line ``InvalidInput``.
"""

from __future__ import annotations

import heapq
import math
import random
from collections.abc import Iterable
from dataclasses import dataclass, fields

from can_protocol.codec import Frame
from can_protocol.errors import InvalidInput

PROBABILITY_KINDS = ("loss", "corrupt", "garble", "duplicate", "encoder_glitch")
"""Kinds whose value is a probability in [0, 1] (per frame; per period for encoder_glitch)."""

TIME_KINDS = ("delay_us", "jitter_us", "stall_after_s")
"""Kinds whose value is a non-negative time."""

KINDS = (*PROBABILITY_KINDS, *TIME_KINDS, "seed")
"""Every ``--inject`` kind; also the keys of the injected counters (``seed`` aside)."""

COUNTED_KINDS = tuple(k for k in KINDS if k != "seed")
"""Keys of ``Injector.injected`` and of the ``injected`` object of ``drive run --json``."""


@dataclass(frozen=True)
class InjectionSpec:
    """What to inject (docs/design.md: ``--inject KIND=VALUE``).

    Parameters
    ----------
    loss : float
        Probability that a transmitted frame is lost.
    corrupt : float
        Probability that a transmitted frame arrives with 1 to 3 flipped payload bits.
    garble : float
        Probability that a transmitted frame arrives with a random payload of its length.
    duplicate : float
        Probability that a frame is transmitted twice.
    delay_us : float
        Constant transport delay of every frame, us.
    jitter_us : float
        Extra delay drawn uniformly from [0, jitter_us) per frame, us (frames may reorder).
    stall_after_s : float or None
        The node falls silent (sends nothing more) from this time on, s since its start.
    encoder_glitch : float
        Probability per sampling period of an implausible encoder count jump (a sensor fault,
        applied by the simulated ECU, not by ``Injector``).
    seed : int
        Seed of every random choice.
    """

    loss: float = 0.0
    corrupt: float = 0.0
    garble: float = 0.0
    duplicate: float = 0.0
    delay_us: float = 0.0
    jitter_us: float = 0.0
    stall_after_s: float | None = None
    encoder_glitch: float = 0.0
    seed: int = 0

    def __post_init__(self) -> None:
        for name in PROBABILITY_KINDS:
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and 0.0 <= v <= 1.0):
                raise InvalidInput(f"{name}={v!r}: a probability must lie in [0, 1]")
        for name in ("delay_us", "jitter_us"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0.0):
                raise InvalidInput(f"{name}={v!r}: must be a non-negative number of us")
        s = self.stall_after_s
        if s is not None and not (math.isfinite(s) and s >= 0.0):
            raise InvalidInput(f"stall_after_s={s!r}: must be a non-negative number of s")

    @property
    def on_frames(self) -> bool:
        """Whether anything is injected on frames (everything but ``encoder_glitch``)."""
        return bool(
            self.loss
            or self.corrupt
            or self.garble
            or self.duplicate
            or self.delay_us
            or self.jitter_us
            or self.stall_after_s is not None
        )

    @property
    def active(self) -> bool:
        """Whether anything at all is injected."""
        return self.on_frames or self.encoder_glitch > 0.0


NO_INJECTION = InjectionSpec()


def parse_injection(specs: Iterable[str]) -> InjectionSpec:
    """Read ``KIND=VALUE`` options (repeatable; a later one of a kind wins).

    Raises
    ------
    InvalidInput
        One line naming the option: unknown kind, missing ``=``, not a number, out of range.
    """
    values: dict[str, float | int] = {}
    for spec in specs:
        kind, sep, text = spec.partition("=")
        kind = kind.strip()
        if not sep:
            raise InvalidInput(f"{spec!r}: expected KIND=VALUE, KIND one of {_kinds()}")
        if kind not in KINDS:
            raise InvalidInput(f"{spec!r}: unknown kind {kind!r}; choose from {_kinds()}")
        text = text.strip()
        try:
            if kind == "seed":
                values[kind] = int(text, 0)
            else:
                values[kind] = float(text)
        except ValueError:
            what = "an integer" if kind == "seed" else "a number"
            raise InvalidInput(f"{spec!r}: {text!r} is not {what}") from None
        if kind != "seed" and not math.isfinite(values[kind]):
            raise InvalidInput(f"{spec!r}: {text!r} is not finite")
    return InjectionSpec(**values)  # type: ignore[arg-type]


def _kinds() -> str:
    return ", ".join(KINDS)


def spec_dict(spec: InjectionSpec) -> dict[str, float | int | None]:
    """The spec as plain values (for JSON summaries)."""
    return {f.name: getattr(spec, f.name) for f in fields(spec)}


def empty_counts() -> dict[str, int]:
    """Injected counters, all zero, keyed by kind."""
    return dict.fromkeys(COUNTED_KINDS, 0)


def add_counts(*counts: dict[str, int]) -> dict[str, int]:
    """Sum injected counters per kind."""
    total = empty_counts()
    for c in counts:
        for k, v in c.items():
            total[k] = total.get(k, 0) + v
    return total


class Injector:
    """Faults on the frames crossing one point; per-kind counters in ``injected``.

    Parameters
    ----------
    spec : InjectionSpec
        What to inject.
    stream : int
        Distinguishes the injectors of one run (transmit and receive side), so that each has
        its own random sequence from the one seed.

    Attributes
    ----------
    injected : dict of str to int
        Per kind: frames lost, corrupted, garbled, duplicated (extra copies), delayed,
        jittered, and suppressed by the stall. ``encoder_glitch`` stays 0 here.
    """

    __slots__ = ("_delay", "_jitter", "_rng", "injected", "spec")

    def __init__(self, spec: InjectionSpec, stream: int = 0) -> None:
        self.spec = spec
        # Integer seeding is stable across Python versions and processes (no hash salt).
        self._rng = random.Random(spec.seed * 64 + stream)
        self._delay = spec.delay_us * 1e-6
        self._jitter = spec.jitter_us * 1e-6
        self.injected = empty_counts()

    def stalled(self, now: float) -> bool:
        """Whether the node has fallen silent at time ``now`` (s since its start)."""
        s = self.spec.stall_after_s
        return s is not None and now >= s

    def process(self, frame: Frame, now: float) -> list[tuple[float, Frame]]:
        """What becomes of one frame sent at ``now`` (s): ``(deliver_at, frame)`` pairs.

        An empty list: the frame is lost. Delivery times are ``now`` plus the delay and
        jitter; the caller delivers the frames in ``deliver_at`` order when due.
        """
        spec = self.spec
        counts = self.injected
        if self.stalled(now):
            counts["stall_after_s"] += 1
            return []
        rnd = self._rng.random
        copies = 1
        if spec.duplicate and rnd() < spec.duplicate:
            copies = 2
            counts["duplicate"] += 1
        out: list[tuple[float, Frame]] = []
        fid, data = frame
        for _ in range(copies):
            if spec.loss and rnd() < spec.loss:
                counts["loss"] += 1
                continue
            payload = data
            if spec.garble and rnd() < spec.garble:
                counts["garble"] += 1
                payload = self._rng.randbytes(len(data))
            elif spec.corrupt and rnd() < spec.corrupt and data:
                counts["corrupt"] += 1
                payload = self._flip(data)
            at = now
            if self._delay:
                at += self._delay
                counts["delay_us"] += 1
            if self._jitter:
                at += self._jitter * rnd()
                counts["jitter_us"] += 1
            out.append((at, (fid, payload)))
        return out

    def _flip(self, data: bytes) -> bytes:
        rng = self._rng
        n = rng.randint(1, 3)
        buf = bytearray(data)
        # Distinct positions: two flips of one bit would cancel and corrupt nothing.
        for bit in rng.sample(range(8 * len(buf)), min(n, 8 * len(buf))):
            buf[bit >> 3] ^= 1 << (bit & 7)
        return bytes(buf)


class DelayLine:
    """Frames waiting for their delivery time, released in time order (ties: arrival order)."""

    __slots__ = ("_heap", "_seq")

    def __init__(self) -> None:
        self._heap: list[tuple[float, int, Frame]] = []
        self._seq = 0

    def __len__(self) -> int:
        return len(self._heap)

    def push(self, at: float, frame: Frame) -> None:
        """Hold ``frame`` until ``at``."""
        heapq.heappush(self._heap, (at, self._seq, frame))
        self._seq += 1

    def pop_due(self, before: float, inclusive: bool = True) -> list[tuple[float, Frame]]:
        """Release the frames due at ``before`` (``at <= before``; ``<`` if not inclusive)."""
        heap = self._heap
        out: list[tuple[float, Frame]] = []
        while heap and (heap[0][0] <= before if inclusive else heap[0][0] < before):
            at, _, frame = heapq.heappop(heap)
            out.append((at, frame))
        return out
