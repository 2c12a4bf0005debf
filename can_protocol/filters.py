"""Acceptance filters: the identifiers each node of the drive receives, as python-can's
``can_filters`` (exact 11-bit matches; extended frames never pass).

Derived from the DBC's senders and receivers, so that a frame added there is filtered right
without a change here. docs/protocol.md ("Bus and identifiers") states what a filtering node
still counts as foreign.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import TypedDict

from .codec import DATABASE
from .dbc import MAX_STANDARD_ID, NODE_BITS, check_node

HOST = "Host"
ECU = "Ecu"
"""DBC node names of the host and the ECU."""


class CanFilter(TypedDict):
    """One python-can acceptance filter (``can.typechecking.CanFilterExtended``'s keys): a
    frame passes when ``id & can_mask == can_id & can_mask`` and its IDE bit is ``extended``."""

    can_id: int
    can_mask: int
    extended: bool


def _types(received_by: str, sent_by: str | None = None) -> frozenset[int]:
    """Message types the DBC's node ``received_by`` receives, or with ``sent_by`` those that
    ``sent_by`` sends to it."""
    return frozenset(
        m.frame_id >> NODE_BITS
        for m in DATABASE.messages
        if received_by in m.receivers and (sent_by is None or sent_by in m.senders)
    )


HOST_TYPES = _types(HOST) | _types(ECU, sent_by=HOST)
"""What the host of a node receives: every frame addressed to the host, and its own commands
to the ECU, which it must hear to find a second master (docs/protocol.md, "One master")."""

ECU_TYPES = _types(ECU)
"""What the ECU of a node receives: the host's commands, and the bench's ``LoadCommand``."""


def _ids(types: frozenset[int], nodes: Iterable[int]) -> frozenset[int]:
    return frozenset((t << NODE_BITS) | check_node(n) for n in nodes for t in types)


def host_ids(nodes: Iterable[int]) -> frozenset[int]:
    """Standard identifiers the host of ``nodes`` receives (one host bus for several axes:
    the union)."""
    return _ids(HOST_TYPES, nodes)


def ecu_ids(nodes: Iterable[int]) -> frozenset[int]:
    """Standard identifiers the ECUs of ``nodes`` receive (the union)."""
    return _ids(ECU_TYPES, nodes)


def can_filters(ids: Iterable[int]) -> list[CanFilter]:
    """python-can acceptance filters that pass exactly the standard frames of ``ids``.

    ``extended: False`` on each: an extended frame whose low 11 bits equal one of ``ids``
    never passes (SocketCAN sets ``CAN_EFF_FLAG`` in the kernel filter's mask for it).
    """
    return [
        {"can_id": fid, "can_mask": MAX_STANDARD_ID, "extended": False} for fid in sorted(set(ids))
    ]
