"""A simulated ECU's punctuality, measured from inside: when each Feedback leaves, and when
its answer (the host's VoltageCommand) comes back.

``drive sim --json`` reports these figures, and ``drive bench loop`` uses them; the clock is the
``now`` the runner hands in (nothing here reads one).
"""

from __future__ import annotations

import math
from collections.abc import Callable

from can_protocol import LAYOUT_OF, Feedback, VoltageCommand, decode, encode, frame_id
from sim_backend.ecu import EcuNode, InjectedEcu


class TimedEcu:
    """An ECU node that notes when each Feedback leaves and when its answer arrives.

    Parameters
    ----------
    ecu : EcuNode
        The ECU whose Feedback and answers are timed.
    node : EcuNode or InjectedEcu or None
        What the frames pass through (the ECU behind its fault injection, say): the times
        are then those of the bus. Default: ``ecu``.
    latency, lag : callable or None
        Where each latency and each Feedback lag goes, us (a ``Histogram``'s ``add`` for a
        run of any length). Default: the lists ``latencies_us`` and ``feedback_lag_us``.
    """

    def __init__(
        self,
        ecu: EcuNode,
        node: EcuNode | InjectedEcu | None = None,
        latency: Callable[[float], None] | None = None,
        lag: Callable[[float], None] | None = None,
    ) -> None:
        self.ecu = ecu
        self.node: EcuNode | InjectedEcu = ecu if node is None else node
        self.measuring = False
        self.latencies_us: list[float] = []
        self.feedback_lag_us: list[float] = []
        """How long after its boundary each Feedback left (the runner's punctuality)."""
        self._latency = latency or self.latencies_us.append
        self._lag = lag or self.feedback_lag_us.append
        self._sent_at: dict[int, float] = {}
        node_id = ecu.config.node_id
        self._feedback_id = encode(Feedback(0.0, 0.0, 0), 0, node_id)[0]
        # Only this node's commands are decoded: on a bus of several axes the others' would
        # answer Feedback counters of their own.
        self._voltage_id = frame_id(LAYOUT_OF[VoltageCommand].message_type, node_id)

    def note(self, frames: list[tuple[int, bytes]], now: float) -> list[tuple[int, bytes]]:
        """Stamp the Feedback frames about to be sent."""
        for fid, data in frames:
            if fid == self._feedback_id:
                self._sent_at[data[1] & 0x0F] = now  # the alive counter's nibble
                if self.measuring:
                    self._lag((now - self.ecu.sampled_at) * 1e6)
        return frames

    def start(self, now: float) -> list[tuple[int, bytes]]:
        """Start the node, stamping its first Feedback."""
        return self.note(self.node.start(now), now)

    def on_frame(self, arbitration_id: int, data: bytes, now: float) -> list[tuple[int, bytes]]:
        """Time the answer, then hand the frame to the ECU."""
        if self.measuring and arbitration_id == self._voltage_id:
            res = decode(arbitration_id, data)
            if isinstance(res, tuple) and isinstance(res.message, VoltageCommand):
                t0 = self._sent_at.pop(res.message.feedback_counter, None)
                if t0 is not None:
                    self._latency((now - t0) * 1e6)
        return self.note(self.node.on_frame(arbitration_id, data, now), now)

    def tick(self, now: float) -> list[tuple[int, bytes]]:
        """Time passes for the ECU."""
        return self.note(self.node.tick(now), now)


class Histogram:
    """Counts of values in bins of ``width`` from 0 (beyond ``top``: the last bin), and the
    largest exactly: quantiles of a run of any length in bounded memory.

    Parameters
    ----------
    width, top : float
        Bin width and the top of the binned range, in the values' unit.
    """

    def __init__(self, width: float = 5.0, top: float = 100_000.0) -> None:
        self.width = width
        self._counts = [0] * (math.ceil(top / width) + 1)
        self._last = len(self._counts) - 1
        self.count = 0
        self.max = -math.inf

    def add(self, value: float) -> None:
        """Count one value (a negative one in the first bin)."""
        self._counts[min(max(int(value / self.width), 0), self._last)] += 1
        self.count += 1
        if value > self.max:
            self.max = value

    def quantile(self, q: float) -> float:
        """The upper edge of the bin holding the q-quantile (nearest rank below, as
        ``percentile``), at most the largest value; NaN if empty."""
        if not self.count:
            return math.nan
        rank = min(self.count - 1, int(q * self.count))
        seen = 0
        for i, n in enumerate(self._counts):
            seen += n
            if seen > rank:  # the last bin has no upper edge: beyond the top, the largest
                return self.max if i == self._last else min((i + 1) * self.width, self.max)
        return self.max
