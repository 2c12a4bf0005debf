"""The host's side of GroupSetpoint: one frame per period for the axes of a group, never a
slot overwritten unsent, only fresh slots named (drive.host.group)."""

from __future__ import annotations

import pytest

from can_protocol import Decoded, GroupSetpoint, decode, group_slot
from can_protocol.codec import Frame
from drive.host import SetpointGroup


def sent(frames: list[Frame]) -> list[GroupSetpoint]:
    out = []
    for frame in frames:
        d = decode(*frame)
        assert isinstance(d, Decoded) and isinstance(d.message, GroupSetpoint)
        out.append(d.message)
    return out


def test_nodes_map_to_groups_of_four_and_their_slots() -> None:
    assert [group_slot(n) for n in (1, 4, 5, 8, 13, 15)] == [
        (1, 1),
        (1, 4),
        (2, 1),
        (2, 4),
        (4, 1),
        (4, 3),
    ]
    with pytest.raises(ValueError, match="one group's nodes"):
        SetpointGroup([4, 5])


def test_the_frame_goes_out_once_every_axis_put_its_reference() -> None:
    g = SetpointGroup([5, 6, 8])  # group 2, slots 1, 2 and 4
    assert g.put(5, 1.0) == [] and g.put(8, -2.0) == []
    (frame,) = g.put(6, 0.5)
    assert frame[0] == 0x0C2
    assert sent([frame]) == [GroupSetpoint(0b1011, 1.0, 0.5, 0.0, -2.0)]


def test_an_axis_ahead_of_the_others_sends_the_frame_with_the_fresh_slots_only() -> None:
    g = SetpointGroup([1, 2])
    assert g.put(1, 1.0) == []
    # Axis 1's next period before axis 2's: its first reference goes out, not overwritten.
    assert sent(g.put(1, 1.5)) == [GroupSetpoint(0b0001, 1.0, 0.0, 0.0, 0.0)]
    assert sent(g.put(2, 3.0)) == [GroupSetpoint(0b0011, 1.5, 3.0, 0.0, 0.0)]
    assert g.sent == 2


def test_a_refused_axis_leaves_and_the_others_no_longer_wait_for_it() -> None:
    g = SetpointGroup([1, 2, 3])
    assert g.put(1, 1.0) == [] and g.put(2, 2.0) == []
    assert sent(g.leave(3)) == [GroupSetpoint(0b0011, 1.0, 2.0, 0.0, 0.0)]
    assert g.put(1, 0.0) == []
    assert sent(g.put(2, 0.0)) == [GroupSetpoint(0b0011, 0.0, 0.0, 0.0, 0.0)]
