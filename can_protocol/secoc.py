"""Authenticated commands in the manner of AUTOSAR SecOC: a truncated AES-CMAC and freshness.

``Control`` and ``HostHeartbeat`` carry, when the host and the ECU share a 128-bit key
(``drive.dbc``, ``docs/protocol.md``):

- byte 1, bit 4: ``authenticated`` = 1;
- byte 3: ``freshness``, the low 8 bits of the message's 32-bit freshness value (FV);
- bytes 4..7: ``mac``, the first 4 bytes (32 bits, SecOC's truncation keeps the leading bits) of
  AES-128-CMAC (RFC 4493) over the *data to authenticator*: the data ID (the frame's 11-bit
  identifier) as 2 bytes big-endian, payload bytes 1..2 (alive counter and flag, the request or
  state), then the complete FV as 4 bytes big-endian;
- byte 0: the E2E CRC, computed last, over bytes 1..7 (MAC included).

Freshness: each end holds, per (message, node), a 32-bit counter. The sender increments it for
every frame. The receiver keeps the last FV it accepted, ``last``, and reconstructs the FV of a
frame from the 8 bits sent as SecOC does: ``last``'s upper 24 bits with the received low byte if
that byte is above ``last``'s low byte, else the next 256-block; it accepts the frame only if
the MAC verifies with that FV (``VERIFY_ATTEMPTS`` blocks are tried, so that up to 1023 frames
lost in a row are bridged), and then stores it. Every candidate is above ``last``, so a replayed,
reordered or forged frame never verifies: it is rejected, counted (``auth``), never acted on.

Synchronisation: the ECU sends ``FreshnessSync`` (its ``last`` of each authenticated message)
at start and with its cyclic Status; a host sends a message only once it has its sync, and
continues above it (``sync``), never below what it has sent itself. A FreshnessSync is not
authenticated: a forged one can only make the host's frames be rejected (denial of service,
which any node on a CAN bus can cause), never make the ECU accept an old frame.

The cipher is the ``cryptography`` package's; nothing here implements AES or CMAC.
"""

from __future__ import annotations

import hmac
import stat

from cryptography.hazmat.primitives.ciphers import algorithms
from cryptography.hazmat.primitives.cmac import CMAC

from .e2e import e2e_crc
from .errors import InvalidInput

KEY_BYTES = 16
"""AES-128: a 128-bit key per node."""
MAC_BYTES = 4
"""Truncated MAC length: 32 bits, the least SecOC profiles send."""
FRESHNESS_TX_BITS = 8
"""Low bits of the freshness value sent in each frame."""
VERIFY_ATTEMPTS = 4
"""FV blocks of 256 a receiver tries (SecOC's authentication verify attempts)."""
AUTHENTICATED_FLAG = 0x10
"""Byte 1, bit 4: the frame carries a freshness value and a MAC."""
FV_MAX = 0xFFFF_FFFF

_BLOCK = 1 << FRESHNESS_TX_BITS
_LOW = _BLOCK - 1


class KeyFileError(InvalidInput):
    """A key file that cannot be used; ``str(error)`` is one line naming the file."""


def parse_key(text: str, mode: int, source: str) -> bytes:
    """A 128-bit key from a key file's ``text`` and ``mode`` (``st_mode``): 32 hexadecimal
    digits on one line (``#`` comments allowed), in a file only its owner may read or write.

    Raises
    ------
    KeyFileError
        The file is readable or writable by group or others, or holds no valid key.
    """
    if mode & (stat.S_IRWXG | stat.S_IRWXO):
        raise KeyFileError(
            f"key file {source} is accessible by group or others (mode {stat.S_IMODE(mode):04o});"
            f" chmod 600 {source}"
        )
    lines = [ln.split("#", 1)[0].strip() for ln in text.splitlines()]
    lines = [ln for ln in lines if ln]
    try:
        key = bytes.fromhex(lines[0]) if len(lines) == 1 else b""
    except ValueError:
        key = b""
    if len(key) != KEY_BYTES:
        raise KeyFileError(f"key file {source}: expected one line of 32 hexadecimal digits")
    return key


def cmac(key: bytes, message: bytes) -> bytes:
    """AES-128-CMAC (RFC 4493) of ``message``: 16 bytes."""
    c = CMAC(algorithms.AES(key))
    c.update(message)
    return c.finalize()


def data_to_authenticator(data_id: int, payload: bytes | bytearray, fv: int) -> bytes:
    """What the MAC covers: data ID (2 bytes), payload bytes 1..2, the full FV (4 bytes)."""
    return data_id.to_bytes(2, "big") + bytes(payload[1:3]) + fv.to_bytes(4, "big")


def reconstruct(last: int, low: int) -> int:
    """The first candidate FV of a frame carrying ``low`` after ``last`` was accepted."""
    candidate = (last & ~_LOW) | low
    return candidate if low > last & _LOW else candidate + _BLOCK


class SecOC:
    """One end's SecOC state for one key: the freshness of each authenticated message.

    The same object serves a sender (``protect``) and a receiver (``verify``); the host and the
    ECU each hold one.

    Parameters
    ----------
    key : bytes
        The node's 128-bit key.

    Attributes
    ----------
    sent, accepted : dict of int to int
        Per frame ID: the last FV sent, and the last FV accepted (0: none).
    """

    __slots__ = ("_key", "accepted", "sent")

    def __init__(self, key: bytes) -> None:
        if len(key) != KEY_BYTES:
            raise InvalidInput(f"a SecOC key has {KEY_BYTES} bytes, got {len(key)}")
        self._key = bytes(key)
        self.sent: dict[int, int] = {}
        self.accepted: dict[int, int] = {}

    def mac(self, data_id: int, payload: bytes | bytearray, fv: int) -> bytes:
        """The truncated MAC of a frame with freshness ``fv``."""
        return cmac(self._key, data_to_authenticator(data_id, payload, fv))[:MAC_BYTES]

    def protect(self, data_id: int, payload: bytes) -> bytes:
        """Authenticate an encoded frame (8 bytes, SecOC signals 0) with the next FV.

        Raises
        ------
        OverflowError
            When the 32-bit freshness is used up: the key must be replaced.
        """
        fv = self.sent.get(data_id, 0) + 1
        if fv > FV_MAX:
            raise OverflowError("SecOC freshness value exhausted: provision a new key")
        self.sent[data_id] = fv
        frame = bytearray(payload)
        frame[1] |= AUTHENTICATED_FLAG
        frame[3] = fv & _LOW
        frame[4:8] = self.mac(data_id, frame, fv)
        frame[0] = e2e_crc(data_id, frame)
        return bytes(frame)

    def verify(self, data_id: int, payload: bytes | bytearray) -> bool:
        """Accept a received frame (CRC already checked) if its MAC verifies with a FV above
        the last accepted one; then that FV is the last accepted. Never raises."""
        fv = self.fresh_fv(data_id, payload, self.accepted.get(data_id, 0))
        if fv is None:
            return False
        self.accepted[data_id] = fv
        return True

    def fresh_fv(self, data_id: int, payload: bytes | bytearray, last: int) -> int | None:
        """The FV above ``last`` with which a frame's MAC verifies (``VERIFY_ATTEMPTS`` blocks
        tried), or None: what a receiver whose last accepted FV is ``last`` would accept.
        Nothing is stored; never raises."""
        if len(payload) != 8 or not payload[1] & AUTHENTICATED_FLAG:
            return None
        candidate = reconstruct(last, payload[3])
        received = bytes(payload[4:8])
        for _ in range(VERIFY_ATTEMPTS):
            if candidate > FV_MAX:
                return None
            if hmac.compare_digest(self.mac(data_id, payload, candidate), received):
                return candidate
            candidate += _BLOCK
        return None

    def sync(self, data_id: int, fv: int) -> None:
        """The receiver reported ``fv`` as its last accepted: send above it from now on."""
        self.sent[data_id] = max(self.sent.get(data_id, 0), fv)


def is_authenticated(payload: bytes | bytearray) -> bool:
    """Whether a frame of an authenticated message says it carries a MAC (byte 1, bit 4)."""
    return len(payload) > 1 and bool(payload[1] & AUTHENTICATED_FLAG)
