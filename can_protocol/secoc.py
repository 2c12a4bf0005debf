"""Authenticated commands in the manner of AUTOSAR SecOC: a truncated AES-CMAC and freshness.

``Control`` and ``HostHeartbeat`` carry, when the host and the ECU share a 128-bit key, a
flag, the low byte of a 32-bit freshness value and the first 4 bytes of AES-128-CMAC
(``SecuredSetpoint`` the first 3); the receiver reconstructs the freshness
(``VERIFY_ATTEMPTS`` blocks) and accepts only a frame whose MAC verifies above the last one
accepted. The layout, the freshness rules, ``FreshnessSync`` and a worked example are in
docs/protocol.md ("Authenticated commands (SecOC)"). The cipher is the ``cryptography``
package's.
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
"""Truncated MAC length of ``Control`` and ``HostHeartbeat``: 32 bits."""
SETPOINT_MAC_BYTES = 3
"""Truncated MAC length of ``SecuredSetpoint``: 24 bits (SecOC profile 1's), which leaves
room for a 16-bit current reference."""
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


def freshness_byte(mac_bytes: int = MAC_BYTES) -> int:
    """The payload byte of the freshness value's low byte: the one before the MAC, which ends
    the 8-byte frame."""
    return 7 - mac_bytes


def data_to_authenticator(
    data_id: int, payload: bytes | bytearray, fv: int, mac_bytes: int = MAC_BYTES
) -> bytes:
    """What the MAC covers: data ID (2 bytes), the payload bytes from 1 up to the freshness
    byte (1..2 with a 4-byte MAC, 1..3 with 3), the full FV (4 bytes)."""
    covered = bytes(payload[1 : freshness_byte(mac_bytes)])
    return data_id.to_bytes(2, "big") + covered + fv.to_bytes(4, "big")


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

    def mac(
        self, data_id: int, payload: bytes | bytearray, fv: int, mac_bytes: int = MAC_BYTES
    ) -> bytes:
        """The truncated MAC (``mac_bytes`` long) of a frame with freshness ``fv``."""
        message = data_to_authenticator(data_id, payload, fv, mac_bytes)
        return cmac(self._key, message)[:mac_bytes]

    def protect(self, data_id: int, payload: bytes, mac_bytes: int = MAC_BYTES) -> bytes:
        """Authenticate an encoded frame (8 bytes, SecOC signals 0) with the next FV; its MAC
        is ``mac_bytes`` long.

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
        at = freshness_byte(mac_bytes)
        frame[at] = fv & _LOW
        frame[at + 1 : 8] = self.mac(data_id, frame, fv, mac_bytes)
        frame[0] = e2e_crc(data_id, frame)
        return bytes(frame)

    def verify(self, data_id: int, payload: bytes | bytearray, mac_bytes: int = MAC_BYTES) -> bool:
        """Accept a received frame (CRC already checked) if its MAC verifies with a FV above
        the last accepted one; then that FV is the last accepted. Never raises."""
        fv = self.fresh_fv(data_id, payload, self.accepted.get(data_id, 0), mac_bytes)
        if fv is None:
            return False
        self.accepted[data_id] = fv
        return True

    def fresh_fv(
        self, data_id: int, payload: bytes | bytearray, last: int, mac_bytes: int = MAC_BYTES
    ) -> int | None:
        """The FV above ``last`` with which a frame's MAC verifies (``VERIFY_ATTEMPTS`` blocks
        tried), or None: what a receiver whose last accepted FV is ``last`` would accept.
        Nothing is stored; never raises."""
        if len(payload) != 8 or not payload[1] & AUTHENTICATED_FLAG:
            return None
        at = freshness_byte(mac_bytes)
        candidate = reconstruct(last, payload[at])
        received = bytes(payload[at + 1 : 8])
        for _ in range(VERIFY_ATTEMPTS):
            if candidate > FV_MAX:
                return None
            if hmac.compare_digest(self.mac(data_id, payload, candidate, mac_bytes), received):
                return candidate
            candidate += _BLOCK
        return None

    def sync(self, data_id: int, fv: int) -> None:
        """The receiver reported ``fv`` as its last accepted: send above it from now on."""
        self.sent[data_id] = max(self.sent.get(data_id, 0), fv)


def is_authenticated(payload: bytes | bytearray) -> bool:
    """Whether a frame of an authenticated message says it carries a MAC (byte 1, bit 4)."""
    return len(payload) > 1 and bool(payload[1] & AUTHENTICATED_FLAG)
