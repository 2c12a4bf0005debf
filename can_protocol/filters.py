"""Acceptance filters: the identifiers each node of the drive receives, as python-can's
``can_filters`` (exact 11-bit matches; extended frames never pass).

Derived from the DBC's senders and receivers, so that a frame added there is filtered right
without a change here. docs/protocol.md ("Bus and identifiers") states what a filtering node
still counts as foreign.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import TypedDict

from .codec import DATABASE, LAYOUT_OF
from .dbc import MAX_STANDARD_ID, NODE_BITS, check_node
from .messages import GroupSetpoint, group_slot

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


HOST_TYPES = _types(HOST) | _types(ECU, sent_by=HOST) - {LAYOUT_OF[GroupSetpoint].message_type}
"""What the host of a node receives: every frame addressed to the host, and its own commands
to the ECU, which it must hear to find a second master (docs/protocol.md, "One master"), but
``GroupSetpoint``, which no host watches (one host sends it for several nodes)."""

ECU_TYPES = _types(ECU)
"""What the ECU of a node receives: the host's commands, and the bench's ``LoadCommand``."""


_GROUP_TYPE = LAYOUT_OF[GroupSetpoint].message_type


def _addressed(message_type: int, node: int) -> int:
    """The node field of a node's frame of ``message_type``: its group's for ``GroupSetpoint``
    (``group_slot``), else its own."""
    check_node(node)
    return group_slot(node)[0] if message_type == _GROUP_TYPE else node


def _ids(types: frozenset[int], nodes: Iterable[int]) -> frozenset[int]:
    return frozenset((t << NODE_BITS) | _addressed(t, n) for n in nodes for t in types)


def host_ids(nodes: Iterable[int]) -> frozenset[int]:
    """Standard identifiers the host of ``nodes`` receives (one host bus for several axes:
    the union)."""
    return _ids(HOST_TYPES, nodes)


def ecu_ids(nodes: Iterable[int]) -> frozenset[int]:
    """Standard identifiers the ECUs of ``nodes`` receive (the union)."""
    return _ids(ECU_TYPES, nodes)


def _cubes(ids: frozenset[int]) -> set[tuple[int, int]]:
    """The prime implicants of ``ids`` (Quine-McCluskey): the largest (value, mask) pairs
    whose every match is one of ``ids``; a mask's 0 bits are free."""
    cubes = {(i, MAX_STANDARD_ID) for i in ids}
    primes: set[tuple[int, int]] = set()
    while cubes:
        merged, used = set(), set()
        for a in cubes:
            for b in cubes:
                bit = a[0] ^ b[0]
                if a[1] == b[1] and a[0] < b[0] and bit & (bit - 1) == 0:
                    merged.add((a[0], a[1] & ~bit))
                    used |= {a, b}
        primes |= cubes - used
        cubes = merged
    return primes


def _matches(cube: tuple[int, int], fid: int) -> bool:
    return (fid ^ cube[0]) & cube[1] == 0


def can_filters(ids: Iterable[int]) -> list[CanFilter]:
    """python-can acceptance filters that pass exactly the standard frames of ``ids``.

    Identifiers that differ in a few bits share one filter with those bits free in its mask
    (the host of one node: 10 identifiers, 5 filters), so that a board's filter banks, the
    kernel and python-can's test in software have fewer to go through; no filter passes an
    identifier outside ``ids``. ``extended: False`` on each: an extended frame whose low 11
    bits equal one of ``ids`` never passes (SocketCAN sets ``CAN_EFF_FLAG`` in the kernel
    filter's mask for it).
    """
    left = frozenset(ids)
    primes = _cubes(left)
    chosen = []
    while left:  # greedy cover: the cube that takes the most identifiers still left
        best = max(sorted(primes), key=lambda c: sum(_matches(c, i) for i in left))
        chosen.append(best)
        left = frozenset(i for i in left if not _matches(best, i))
    return [{"can_id": v, "can_mask": m, "extended": False} for v, m in sorted(chosen)]
