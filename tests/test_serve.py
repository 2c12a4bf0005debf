"""The one way nodes run and stop (``drive.runtime.app.serve``, ``serve_in_lockstep``), the bus
configuration they open (``BusConfig``) and the bus options every command declares once."""

from __future__ import annotations

import inspect

import can
import pytest

from can_protocol import Frame
from cli.app import load_command
from drive.runtime import (
    BusConfig,
    Lockstep,
    SafeStop,
    resolve_config,
    serve,
    serve_in_lockstep,
    unique_virtual_channel,
    virtual_buses,
)

STOP = (0x7F0, b"\x00")
"""The frame a node's stop request sends (any frame the test can tell apart)."""

LAST = (0x7F1, b"\x01")
"""The frame it sends, best effort, when the bus fails."""


class Walker:
    """A node that, once asked to stop, needs ``rounds`` ticks to report its power stage off,
    and can be made to raise on its ``tick`` (an interrupt or a failure landing in the run)."""

    def __init__(self, rounds: int, raise_on_tick: BaseException | None = None) -> None:
        self.rounds = rounds
        self.raise_on_tick = raise_on_tick
        self.asked = 0
        self.ticks_after = 0
        self.ticks = 0

    @property
    def off(self) -> bool:
        """Whether it reports its power stage off."""
        return self.asked > 0 and self.ticks_after >= self.rounds

    def request(self) -> list[Frame]:
        self.asked += 1
        return [STOP]

    def on_frame(self, arbitration_id: int, data: bytes, now: float) -> list[Frame]:
        return []

    def tick(self, now: float) -> list[Frame]:
        self.ticks += 1
        if self.asked:
            self.ticks_after += 1
        elif self.raise_on_tick is not None and self.ticks >= 3:
            raise self.raise_on_tick
        return []


def stop_of(node: Walker, grace_s: float, at_end: bool = False) -> SafeStop:
    """The walker's stop: its request, until it is off, ``LAST`` as the last words."""
    return SafeStop(
        request=node.request,
        off=lambda: node.off,
        grace_s=grace_s,
        last_words=lambda: [LAST],
        at_end=at_end,
    )


def sent_ids(bus: can.BusABC) -> list[int]:
    """The identifiers of the frames ``bus`` heard, in order."""
    ids = []
    while (msg := bus.recv(0.05)) is not None:
        ids.append(msg.arbitration_id)
    return ids


def test_an_interrupt_stops_the_power_stage_first_then_propagates() -> None:
    channel = unique_virtual_channel("serve")
    node = Walker(rounds=5, raise_on_tick=KeyboardInterrupt())
    with virtual_buses(channel, 2) as (bus, spy):
        with pytest.raises(KeyboardInterrupt):
            serve(bus, [node], 1e-3, lambda: False, stop_of(node, grace_s=2.0))
        assert node.asked == 1 and node.off  # served on until the power stage was off
        assert sent_ids(spy) == [STOP[0]]


def test_a_failure_sends_the_last_words_and_no_wind_down() -> None:
    channel = unique_virtual_channel("serve")
    node = Walker(rounds=5, raise_on_tick=can.CanOperationError("bus-off"))
    with virtual_buses(channel, 2) as (bus, spy):
        with pytest.raises(can.CanOperationError):
            serve(bus, [node], 1e-3, lambda: False, stop_of(node, grace_s=2.0))
        assert node.asked == 0
        assert sent_ids(spy) == [LAST[0]]


@pytest.mark.parametrize("at_end", [True, False])
def test_at_end_stops_the_normal_end_too_and_only_with_it(at_end: bool) -> None:
    channel = unique_virtual_channel("serve")
    node = Walker(rounds=3)
    with virtual_buses(channel, 2) as (bus, spy):
        stop = stop_of(node, grace_s=2.0, at_end=at_end)
        serve(bus, [node], 1e-3, lambda: node.ticks >= 2, stop)
        assert node.off is at_end
        assert sent_ids(spy) == ([STOP[0]] if at_end else [])


def test_lockstep_interrupt_sends_the_request_and_winds_down() -> None:
    channel = unique_virtual_channel("serve")
    node = Walker(rounds=4, raise_on_tick=KeyboardInterrupt())
    pacer = Walker(rounds=0)
    sent: list[list[Frame]] = []
    with virtual_buses(channel, 2) as buses:
        sched = Lockstep(buses, [pacer, node], timestamp=lambda: 0.0)
        sched.start([[(0x100, b"")], []])
        with pytest.raises(KeyboardInterrupt):
            serve_in_lockstep(sched, lambda: False, stop_of(node, grace_s=2.0), sent.append)
    assert sent == [[STOP]]
    assert node.off


def test_bus_config_gives_only_what_was_given() -> None:
    assert BusConfig().given() == {}
    assert BusConfig("udp_multicast", options={"port": 43113}).given() == {
        "interface": "udp_multicast",
        "port": 43113,
    }
    assert BusConfig(fd=True, data_bitrate=2_000_000).given() == {
        "fd": True,
        "data_bitrate": 2_000_000,
    }
    assert resolve_config(BusConfig("virtual", "serve-x"))["channel"] == "serve-x"


@pytest.mark.parametrize("name", ["run", "sim", "commission", "conformance", "dashboard"])
def test_every_command_takes_the_bus_options_as_one(name: str) -> None:
    """The six bus options, with the same help, in one object (``BusOptions``): no command
    lists them again."""
    module = __import__(f"cli.{name}", fromlist=[name])
    function = inspect.unwrap(getattr(module, name))
    assert "bus" in inspect.signature(function).parameters
    options = {p.name: p for p in load_command(name).params}
    reference = {p.name: p for p in load_command("run").params}
    for option in ("interface", "channel", "bitrate", "fd", "data_bitrate", "bus_kwargs"):
        assert options[option].opts == reference[option].opts
        assert options[option].help == reference[option].help


@pytest.mark.parametrize(("name", "spin_us"), [("run", None), ("sim", None), ("dashboard", 0.0)])
def test_a_command_in_real_time_takes_spin_us_after_the_bus_options(
    name: str, spin_us: float | None
) -> None:
    names = [p.name for p in load_command(name).params]
    at = names.index("bus_kwargs")
    assert names[at - 5 : at + 2] == [
        "interface",
        "channel",
        "bitrate",
        "fd",
        "data_bitrate",
        "bus_kwargs",
        "spin_us",
    ]
    assert load_command(name).params[at + 1].default == spin_us
