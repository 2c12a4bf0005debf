"""The runners: the frame message they send, and when the real-time loop polls or blocks."""

from __future__ import annotations

import copy
from dataclasses import replace

import can
import pytest

from can_protocol import EXTENDED_FLAG
from drive.control import PRESETS, TABLE_1
from drive.runtime import unique_virtual_channel, virtual_buses
from drive.runtime.runner import (
    Frame,
    FrameMessage,
    SharedFrameMessage,
    bus_reader,
    run_realtime,
    to_message,
)
from sim_backend.experiments import PAPER_SCENARIOS, make_nodes, run_lockstep
from sim_backend.experiments.echo import PING_ID, PONG_ID, EchoNode
from sim_backend.experiments.perf import PingNode, shuttle

# -- FrameMessage ----------------------------------------------------------------------------

SLOTS = [n for n in can.Message.__slots__ if n != "__weakref__"]


def test_frame_message_deep_copy_is_complete_and_independent() -> None:
    msg = to_message((0x123, bytes(range(8))), 1.5)
    msg.channel = "vcan0"
    dup = copy.deepcopy(msg)
    assert type(dup) is FrameMessage and dup is not msg
    assert dup.equals(msg, timestamp_delta=0.0)  # every field, the channel included
    assert [getattr(dup, n) for n in SLOTS] == [getattr(msg, n) for n in SLOTS]
    dup.data[0] = 0xFF
    assert msg.data[0] == 0  # the payload was copied, not shared
    # The same copy as python-can's own, only cheaper.
    assert can.Message.__deepcopy__(msg, {}).equals(msg.__deepcopy__({}), timestamp_delta=0.0)


def test_a_shared_frame_reaches_every_receiver_as_the_one_message_a_copy_would_equal() -> None:
    with virtual_buses(unique_virtual_channel("shared"), 3) as (tx, a, b):
        tx.send(to_message((0x21, b"\x01\x02\x03"), 2.0, FrameMessage))
        copies = [a.recv(0.0), b.recv(0.0)]
        sent = to_message((0x21, b"\x01\x02\x03"), 2.0, SharedFrameMessage)
        tx.send(sent)
        shared = [a.recv(0.0), b.recv(0.0)]
    assert copies[0] is not copies[1]
    assert shared[0] is sent and shared[1] is sent  # no copy made
    for copy_, one in zip(copies, shared, strict=True):
        assert copy_ is not None and one is not None
        assert one.equals(copy_, timestamp_delta=0.0)  # what each receiver reads is the same
        assert type(one) is SharedFrameMessage


@pytest.mark.parametrize("fid", [0x123, 0x18FF_0001 | EXTENDED_FLAG])
def test_to_message_builds_what_can_message_builds(fid: int) -> None:
    extended = fid >= EXTENDED_FLAG
    want = can.Message(
        arbitration_id=fid & ~EXTENDED_FLAG,
        data=b"\x01\x02\x03",
        is_extended_id=extended,
        timestamp=2.5,
    )
    got = to_message((fid, b"\x01\x02\x03"), 2.5)
    assert got.equals(want, timestamp_delta=0.0)
    assert [getattr(got, n) for n in SLOTS] == [getattr(want, n) for n in SLOTS]


def test_virtual_bus_delivers_frame_messages_unchanged() -> None:
    channel = unique_virtual_channel("frame")
    tx = can.Bus(interface="virtual", channel=channel, preserve_timestamps=True)
    rx = can.Bus(interface="virtual", channel=channel, preserve_timestamps=True)
    try:
        tx.send(to_message((0x21, b"\x01\x02\x03"), 2.0))
        got = rx.recv(1.0)
    finally:
        tx.shutdown()
        rx.shutdown()
    assert got is not None and isinstance(got, FrameMessage)
    assert (got.arbitration_id, bytes(got.data), got.timestamp) == (0x21, b"\x01\x02\x03", 2.0)
    assert not got.is_extended_id and got.is_rx


@pytest.mark.parametrize("filtered", [False, True])
def test_the_lockstep_reads_a_virtual_bus_as_recv_would(filtered: bool) -> None:
    """Past ``recv`` on a bus without filters (the queue at once); through it, filters applied,
    on one with."""
    with virtual_buses(unique_virtual_channel("filters"), 2) as (a, b):
        if filtered:
            b.set_filters([{"can_id": 0x10, "can_mask": 0x7FF, "extended": False}])
        read = bus_reader(b)
        heard = []
        for fid in (0x10, 0x20):
            a.send(to_message((fid, b"\x01"), 0.0))
            heard.append([msg.arbitration_id for msg in read(2)])
        for fid in (0x30, 0x31, 0x32):
            a.send(to_message((fid, b"\x01"), 0.0))
        # At most as many as asked for, in the queue's order; the rest stays queued.
        heard.append([msg.arbitration_id for msg in read(2)])
        heard.append([msg.arbitration_id for msg in read(2)])
    if filtered:
        assert heard == [[0x10], [], [], []]
    else:
        assert heard == [[0x10], [0x20], [0x30, 0x31], [0x32]]


# -- run_realtime: when it polls and when it blocks ------------------------------------------


class ScriptedBus(can.BusABC):
    """A bus on a simulated clock: ``recv`` advances the clock by the timeout it is given,
    unless a scripted frame comes first; every timeout asked for is recorded. (``recv``
    itself, not ``_recv_internal``: ``BusABC.recv`` re-waits on the real clock.)"""

    def __init__(self, clock: list[float], arrivals: list[tuple[float, Frame]]) -> None:
        super().__init__(channel="scripted")
        self.clock = clock
        self.arrivals = sorted(arrivals)
        self.timeouts: list[tuple[float, float]] = []
        self.sent: list[tuple[float, int]] = []

    def recv(self, timeout: float | None = None) -> can.Message | None:
        now = self.clock[0]
        self.timeouts.append((now, timeout if timeout is not None else float("inf")))
        wait = max(timeout or 0.0, 1e-6)  # any call takes a little time
        if self.arrivals and self.arrivals[0][0] <= now + wait:
            at, (fid, data) = self.arrivals.pop(0)
            self.clock[0] = max(now, at)
            return can.Message(arbitration_id=fid, data=data, is_extended_id=False)
        self.clock[0] = now + wait
        return None

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.sent.append((self.clock[0], msg.arbitration_id))


class Ticker:
    """Sends one frame at every tick."""

    def on_frame(self, arbitration_id: int, data: bytes, now: float) -> list[Frame]:
        return []

    def tick(self, now: float) -> list[Frame]:
        return [(0x10, b"")]


def drive(bus: ScriptedBus, until: float, **kwargs: float) -> None:
    """Run a ticking node on the scripted bus until the simulated time ``until`` (the loop
    checks ``stop`` once per wait, so a tick due at the wait's end still happens)."""
    clock = bus.clock
    with bus:
        run_realtime(
            bus, [Ticker()], 1e-3, lambda: clock[0] >= until, clock=lambda: clock[0], **kwargs
        )


def test_without_spin_the_loop_blocks_until_each_tick() -> None:
    bus = ScriptedBus([0.0], [])
    drive(bus, 0.0035)
    assert all(t > 0 for _, t in bus.timeouts)  # never a poll
    assert [round(at * 1e3, 6) for at, _ in bus.sent] == [1.0, 2.0, 3.0, 4.0]


def test_spin_polls_only_in_the_tail_before_each_tick() -> None:
    bus = ScriptedBus([0.0], [])
    drive(bus, 0.0025, spin_s=2e-4)
    for now, timeout in bus.timeouts:
        phase = now % 1e-3
        if timeout == 0.0:
            assert phase >= 0.8e-3 - 1e-9  # polling: within 200 us of the tick
        else:
            assert timeout == pytest.approx(1e-3 - 2e-4 - phase, abs=1e-9)


def test_await_polls_after_sending_until_the_answer_window_closes() -> None:
    bus = ScriptedBus([0.0], [])
    drive(bus, 0.0019, await_s=3e-4)
    sent_at = bus.sent[0][0]
    polls = [now for now, t in bus.timeouts if t == 0.0]
    assert polls and min(polls) >= sent_at and max(polls) < sent_at + 3e-4 + 1e-5
    blocks = [now for now, t in bus.timeouts if t > 0.0 and now > sent_at]
    assert blocks and min(blocks) >= sent_at + 3e-4  # then it blocks until the next tick


def test_rx_period_polls_from_the_tail_before_the_next_frame_due() -> None:
    ping = (0x20, b"\x00")
    bus = ScriptedBus([0.0], [(1e-4, ping), (6e-4, ping)])
    drive(bus, 0.0009, spin_s=1e-4, rx_period_s=5e-4)
    # After the frame at 100 us the loop blocks until 500 us (100 us before the next one is
    # due at 600 us), then polls; the frame at 600 us is taken at once.
    after_first = [(now, t) for now, t in bus.timeouts if 1e-4 <= now < 5e-4 - 1e-9]
    assert after_first and all(t > 0 for _, t in after_first)
    assert after_first[0][1] == pytest.approx(5e-4 - 1e-4, abs=1e-9)
    assert any(t == 0.0 and 5e-4 - 1e-9 <= now < 6e-4 for now, t in bus.timeouts)


# -- the benchmark harnesses -----------------------------------------------------------------


def test_shuttle_runs_the_same_loop_as_the_bus() -> None:
    """The no-bus breakdown compares like with like: the same frames, in the same order, give
    the host the same trace bit for bit."""
    sc = replace(PAPER_SCENARIOS["load_step"], duration=0.05)
    cfg = PRESETS["improved"]
    nodes = make_nodes(sc, cfg, TABLE_1)
    periods = shuttle(nodes)
    res = run_lockstep(sc, cfg, TABLE_1)
    assert periods == res.periods
    assert nodes.host.recorder is not None
    alone, over_bus = nodes.host.recorder.build(), res.trace
    for name in over_bus.signals:
        assert (alone[name] == over_bus[name]).all(), name


def test_echo_answers_pings_only_and_the_pinger_times_them() -> None:
    echo, ping = EchoNode(), PingNode(limit=1, linger_s=0.01)
    (frame,) = ping.tick(1.0)
    assert ping.tick(1.0005) == [] and not ping.done(1.005) and ping.done(1.01)
    assert frame[0] == PING_ID
    assert echo.on_frame(0x11, frame[1], 1.0) == []  # drive traffic: ignored
    (pong,) = echo.on_frame(*frame, 1.0)
    assert pong == (PONG_ID, frame[1])
    ping.on_frame(*pong, 1.000125)
    ping.on_frame(*pong, 1.0003)  # a duplicate echo is not timed twice
    assert ping.latencies_us == [pytest.approx(125.0)]


def test_ticks_fall_on_the_boundaries_of_the_given_start() -> None:
    bus = ScriptedBus([0.0], [])
    clock = bus.clock
    with bus:
        run_realtime(
            bus,
            [Ticker()],
            1e-3,
            lambda: clock[0] >= 0.0025,
            clock=lambda: clock[0],
            start=-3e-4,  # an ECU started 300 us before the runner
        )
    assert [round(at * 1e3, 6) for at, _ in bus.sent] == [0.7, 1.7, 2.7]


def test_a_long_stall_skips_whole_periods_and_keeps_the_phase() -> None:
    bus = ScriptedBus([0.0], [])
    clock = bus.clock
    stalled = [False]

    class Staller(Ticker):
        def tick(self, now: float) -> list[Frame]:
            if not stalled[0]:
                stalled[0] = True
                clock[0] += 0.2503  # the process was away for 250 ticks
            return super().tick(now)

    with bus:
        run_realtime(bus, [Staller()], 1e-3, lambda: clock[0] >= 0.2545, clock=lambda: clock[0])
    ticks = [at * 1e3 for at, _ in bus.sent]
    # Over 100 ticks behind: no catching up tick by tick, but back on the 1 ms grid at once.
    assert len(ticks) < 10
    assert all(min(t % 1.0, 1.0 - t % 1.0) < 1e-6 for t in ticks[-3:])


def test_interrupts_between_rounds_hold_sigint_and_sigterm_for_the_caller() -> None:
    import os
    import signal

    from drive.runtime.runner import interrupts_between_rounds

    before = signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)
    with interrupts_between_rounds() as interrupted:
        assert not interrupted()
        os.kill(os.getpid(), signal.SIGINT)  # no KeyboardInterrupt here, in the middle
        os.kill(os.getpid(), signal.SIGTERM)
        assert interrupted()
    assert (signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)) == before
