"""The board left in the host placement after a drive placement check (docs/protocol.md,
"Configuration exchange": committing ``PLACEMENT`` = host leaves it as a version-2 board), so
that the next host, a commissioning one in the host placement, finds it as before."""

from __future__ import annotations

from can_protocol import (
    ConfigOp,
    ConfigRequest,
    ConfigStatus,
    ConfigValue,
    Decoded,
    Frame,
    Transmitter,
    decode,
)
from can_protocol.config import ConfigIndex, Placement, table_crc

RESEND_S = 0.05
"""A request not answered within this is sent again (a frame lost, or the first counter the
board rejects as a jump from the last host's), s."""


class HostPlacementCommit:
    """Sans-I/O: READ every index of the board's table, WRITE ``PLACEMENT`` host, COMMIT the
    CRC-32 of the table read with it; ``done`` once committed, or after ``timeout_s`` (s).

    Parameters
    ----------
    node_id : int
        The board's node id.
    timeout_s : float
        How long it may take, s (``committed`` False then).
    """

    def __init__(self, node_id: int, timeout_s: float = 2.0) -> None:
        self._tx = Transmitter(node_id)
        self._node = node_id
        self._timeout_s = timeout_s
        self._table: dict[ConfigIndex, int] = {}
        self._pending: ConfigRequest | None = None
        self._sent_at: float | None = None
        self._t0: float | None = None
        self.committed = False
        self.error: str | None = None

    @property
    def done(self) -> bool:
        """Committed, or given up (``error`` says why)."""
        return self.committed or self.error is not None

    def _next(self) -> ConfigRequest:
        unread = [i for i in ConfigIndex if i not in self._table]
        if unread:
            return ConfigRequest(ConfigOp.READ, unread[0], 0)
        if self._table[ConfigIndex.PLACEMENT] != Placement.HOST:
            return ConfigRequest(ConfigOp.WRITE, ConfigIndex.PLACEMENT, int(Placement.HOST))
        return ConfigRequest(ConfigOp.COMMIT, 0, table_crc(self._table))

    def _send(self, now: float) -> list[Frame]:
        self._pending = self._next()
        self._sent_at = now
        return [self._tx.encode(self._pending)]

    def on_frame(self, arbitration_id: int, data: bytes, now: float) -> list[Frame]:
        """The board's ``ConfigValue`` to the pending request: the next one."""
        got = decode(arbitration_id, data)
        if self.done or not isinstance(got, Decoded) or got.node != self._node:
            return []
        msg = got.message
        if not isinstance(msg, ConfigValue):
            return []
        pending = self._pending
        if pending is None or msg.op != pending.op or msg.index != pending.index:
            return []
        if msg.status is not ConfigStatus.OK:
            self.error = f"{pending.op.name} {msg.index}: the ECU answered {msg.status.name}"
            return []
        if pending.op is ConfigOp.COMMIT:
            self.committed = True
            return []
        self._table[ConfigIndex(msg.index)] = msg.value
        return self._send(now)

    def tick(self, now: float) -> list[Frame]:
        """The first request, a request sent again, or giving up after ``timeout_s``."""
        if self.done:
            return []
        if self._t0 is None:
            self._t0 = now
            return self._send(now)
        if now - self._t0 > self._timeout_s:
            self.error = f"no answer from the ECU within {self._timeout_s:g} s"
            return []
        assert self._sent_at is not None
        return self._send(now) if now - self._sent_at > RESEND_S else []
