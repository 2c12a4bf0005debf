"""The host's own loop timing: latency (a Feedback's reception to the answer sent) and jitter
(how far the interval between two answers strays from the period), as percentiles and a
histogram in memory of a fixed size.

Sans-I/O: ``LoopTiming.answered`` takes the instants, s, on one clock; the real-time runner
(``run_realtime``) reads the clock and feeds them. docs/performance.md says what the figures
mean.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import asdict, dataclass, field
from itertools import pairwise

import numpy as np

from can_protocol import LAYOUT_OF, Feedback, frame_id
from drive.host import HostConfig

BIN_US = 1.0
"""Width of the fine bins the percentiles are read from below ``FINE_TOP_US``, us."""
FINE_TOP_US = 20_000.0
"""Top of the fine bins, us: above it, bins of ``COARSE_US``."""
COARSE_US = 1_000.0
"""Width of the bins above ``FINE_TOP_US``, us (a loop held up by seconds)."""
TOP_US = 10_000_000.0
"""Top of the coarse bins, us; a larger value counts in the last bin (the maximum is exact)."""
HISTOGRAM_EDGES_US = (25.0, 50.0, 100.0, 200.0, 300.0, 500.0, 1000.0, 2000.0, 5000.0, 10_000.0)
"""Edges of the reported histogram's bins, us: [0, 25), [25, 50), ..., [10000, inf)."""
FIRST_ANSWERS = 100
"""How many of a loop's first answers ``LoopTiming`` keeps apart: its warm-up."""


@dataclass(frozen=True)
class Figures:
    """A distribution of durations, us: its count, percentiles (nearest rank below, to a bin
    above: ``BIN_US``, ``COARSE_US`` above ``FINE_TOP_US``), maximum and mean (exact); None
    without a value (JSON's null)."""

    count: int
    p50_us: float | None
    p90_us: float | None
    p99_us: float | None
    p99_9_us: float | None
    max_us: float | None
    mean_us: float | None


class Durations:
    """Counts of durations in bins of ``BIN_US`` from 0 to ``FINE_TOP_US``, of ``COARSE_US``
    from there to ``TOP_US``, and one beyond; the largest and the sum exact: percentiles of a
    run of any length. A value below 0 counts in the first bin."""

    def __init__(self) -> None:
        fine = np.arange(1, round(FINE_TOP_US / BIN_US) + 1) * BIN_US
        coarse = FINE_TOP_US + np.arange(1, round((TOP_US - FINE_TOP_US) / COARSE_US) + 1) * (
            COARSE_US
        )
        self._upper = np.concatenate([fine, coarse, [math.inf]])  # each bin's upper edge
        self._fine = len(fine)
        self._last = len(self._upper) - 1
        self._counts = np.zeros(len(self._upper), dtype=np.int64)
        self.count = 0
        self.max_us = -math.inf
        self.total_us = 0.0

    def add(self, value_us: float) -> None:
        """Count one duration, us."""
        if value_us < FINE_TOP_US:
            i = max(int(value_us / BIN_US), 0)
        else:
            i = min(self._fine + int((value_us - FINE_TOP_US) / COARSE_US), self._last)
        self._counts[i] += 1
        self.count += 1
        self.total_us += value_us
        if value_us > self.max_us:
            self.max_us = value_us

    def _quantiles(self, cumulative: np.ndarray, qs: list[float]) -> list[float]:
        """The upper edge of the bin holding each q-quantile, at most the largest value, us
        (``count`` > 0; the last bin has no upper edge: there, the largest value)."""
        out = []
        for q in qs:
            rank = min(self.count - 1, int(q * self.count))
            i = int(np.searchsorted(cumulative, rank, side="right"))
            out.append(min(float(self._upper[i]), self.max_us))
        return out

    def histogram(self, edges_us: Iterable[float] = HISTOGRAM_EDGES_US) -> list[int]:
        """Counts in [0, e_0), [e_0, e_1), ..., [e_last, inf) (edges on bin edges); they add
        up to ``count``."""
        upper = self._upper
        cuts = [0, *(int(np.searchsorted(upper, e, side="right")) for e in edges_us), len(upper)]
        return [int(self._counts[a:b].sum()) for a, b in pairwise(cuts)]

    def figures(self) -> Figures:
        """The percentiles, maximum and mean."""
        if not self.count:
            return Figures(0, None, None, None, None, None, None)
        p50, p90, p99, p99_9 = self._quantiles(np.cumsum(self._counts), [0.5, 0.9, 0.99, 0.999])
        return Figures(
            count=self.count,
            p50_us=p50,
            p90_us=p90,
            p99_us=p99,
            p99_9_us=p99_9,
            max_us=self.max_us,
            mean_us=self.total_us / self.count,
        )


@dataclass(frozen=True)
class Histogram:
    """Counts of latency and jitter in the bins [0, e_0), ..., [e_last, inf) of ``edges_us``."""

    edges_us: list[float]
    latency: list[int]
    jitter: list[int]


@dataclass(frozen=True)
class FirstAnswers:
    """The loop's first answers (up to ``FIRST_ANSWERS``): how many, how many left more than a
    period after their frame, and the latest, us (None without an answer)."""

    answers: int
    over_period: int
    max_us: float | None


@dataclass(frozen=True)
class LoopTimingReport:
    """What ``LoopTiming`` measured (the ``loop_timing`` key of docs/json.md)."""

    period_us: float
    answers: int
    over_period: int
    latency: Figures
    jitter: Figures
    histogram: Histogram
    first: FirstAnswers
    backlog_frames: int

    def to_dict(self) -> dict[str, object]:
        """JSON-ready (no NaN: a figure without a value is None), nested as the fields are."""
        return asdict(self)


@dataclass
class LoopTiming:
    """A real-time loop's own latency and jitter.

    Parameters
    ----------
    period_s : float
        The period of the timed frames, s: the shortest of ``periods`` where it has any.
    timed_ids : frozenset of int
        Identifiers of the frames whose answers are timed (``for_hosts``: each host's
        Feedback).
    periods : dict of int to float
        A timed identifier's own period where it is not ``period_s``, s (``for_hosts``: the
        host's, which in the drive placement is its setpoint period, not the board's).

    Attributes
    ----------
    latency : Durations
        A timed frame's reception to its answer sent, us.
    jitter : Durations
        Per identifier, |the interval from the answer before - the period|, us.
    over_period : int
        Answers that left more than a period after their frame came.
    first_us : list of float
        The latencies of the loop's first ``FIRST_ANSWERS`` answers, us, in order.
    backlog : int
        Frames the loop found queued at its start and read past (``run_realtime``'s
        ``discard_backlog``).
    """

    period_s: float
    timed_ids: frozenset[int]
    periods: dict[int, float] = field(default_factory=dict)
    latency: Durations = field(default_factory=Durations)
    jitter: Durations = field(default_factory=Durations)
    over_period: int = 0
    first_us: list[float] = field(default_factory=list)
    backlog: int = 0
    _last_answer: dict[int, float] = field(default_factory=dict, repr=False)
    _first_over: int = field(default=0, repr=False)

    @classmethod
    def for_hosts(cls, hosts: Iterable[HostConfig]) -> LoopTiming:
        """The timing of these hosts: their ECUs' Feedback is timed, each against its host's
        period (``HostConfig.period_s``: in the drive placement the setpoint period)."""
        fb = LAYOUT_OF[Feedback].message_type
        periods = {frame_id(fb, h.node_id): h.period_s for h in hosts}
        if not periods:
            raise ValueError("LoopTiming.for_hosts needs at least one host")
        return cls(min(periods.values()), frozenset(periods), periods)

    def answered(self, arbitration_id: int, received_at: float, sent_at: float) -> None:
        """A frame that came at ``received_at`` was answered at ``sent_at``, s: timed if it is
        one of ``timed_ids``."""
        if arbitration_id not in self.timed_ids:
            return
        period_s = self.periods.get(arbitration_id, self.period_s)
        late_us = (sent_at - received_at) * 1e6
        self.latency.add(late_us)
        over = late_us > period_s * 1e6
        self.over_period += over
        if len(self.first_us) < FIRST_ANSWERS:
            self.first_us.append(late_us)
            self._first_over += over
        last = self._last_answer.get(arbitration_id)
        if last is not None:
            self.jitter.add(abs(sent_at - last - period_s) * 1e6)
        self._last_answer[arbitration_id] = sent_at

    def report(self) -> LoopTimingReport:
        """What the loop measured so far."""
        period_us = self.period_s * 1e6
        first = self.first_us
        return LoopTimingReport(
            period_us=period_us,
            answers=self.latency.count,
            over_period=self.over_period,
            latency=self.latency.figures(),
            jitter=self.jitter.figures(),
            histogram=Histogram(
                list(HISTOGRAM_EDGES_US), self.latency.histogram(), self.jitter.histogram()
            ),
            first=FirstAnswers(len(first), self._first_over, max(first, default=None)),
            backlog_frames=self.backlog,
        )
