"""One ``GroupSetpoint`` for the drive-placement axes of one group, in place of their
``CurrentSetpoint`` frames (docs/protocol.md, "Group setpoint").

Each axis's host puts its q reference in its slot as it answers its Feedback; the frame goes
out once every axis of the group has put one, or sooner when an axis puts its next one before
the others (their clocks drift, or one has stopped): a slot is never overwritten unsent, and
the frame's ``slots`` names only the fresh ones, so each board's setpoint timeout still applies.
"""

from __future__ import annotations

from collections.abc import Sequence

from can_protocol import Frame, GroupSetpoint, Transmitter, group_slot


class SetpointGroup:
    """The shared sender of one group's ``GroupSetpoint``.

    Parameters
    ----------
    nodes : sequence of int
        The node ids of the axes that take part, all of one group (``group_slot``).

    Raises
    ------
    ValueError
        No node, or nodes of different groups.
    """

    def __init__(self, nodes: Sequence[int]) -> None:
        groups = {group_slot(n)[0] for n in nodes}
        if len(groups) != 1:
            raise ValueError(f"one group's nodes, got {sorted(nodes)}")
        self.group = groups.pop()
        self._send = Transmitter(self.group).sender(GroupSetpoint)
        self._members = 0
        for n in nodes:
            self._members |= self._bit(n)
        self._refs = [0.0] * 4
        self._filled = 0
        self.sent = 0
        """Frames sent."""

    @staticmethod
    def _bit(node_id: int) -> int:
        return 1 << (group_slot(node_id)[1] - 1)

    def put(self, node_id: int, i_q_ref: float) -> list[Frame]:
        """An axis's q reference for its next period, A, its torque feedforward included;
        returns the frames due (none until the group is complete)."""
        bit = self._bit(node_id)
        out = [self._flush()] if self._filled & bit else []
        self._refs[group_slot(node_id)[1] - 1] = i_q_ref
        self._filled |= bit
        if self._filled == self._members:
            out.append(self._flush())
        return out

    def leave(self, node_id: int) -> list[Frame]:
        """An axis that sends no more (its host refused its board): the frame no longer
        waits for its slot; returns it if the others' are all in."""
        self._members &= ~self._bit(node_id)
        if self._filled and self._filled == self._members:
            return [self._flush()]
        return []

    def _flush(self) -> Frame:
        r = self._refs
        frame = self._send(self._filled, r[0], r[1], r[2], r[3])
        self._filled = 0
        self.sent += 1
        return frame
