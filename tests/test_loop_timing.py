"""The host's loop timing: the statistics on synthetic instants, the runner feeding them, the
backlog read past at a loop's start, and the keys ``drive run`` reports (no timed assertion:
the instants are made up, or only counted and ordered)."""

from __future__ import annotations

import json

import can
import pytest

from can_protocol import LAYOUT_OF, Feedback, Identity, Placement, frame_id
from drive.host import HostConfig
from drive.runtime import LoopTiming, run_realtime
from drive.runtime.latency import (
    BIN_US,
    COARSE_US,
    FINE_TOP_US,
    FIRST_ANSWERS,
    HISTOGRAM_EDGES_US,
    TOP_US,
    Durations,
)
from drive.runtime.runner import Frame
from tests.test_runner import ScriptedBus
from tests.udp import requires_msgpack, run_against_sim

FEEDBACK_1 = frame_id(LAYOUT_OF[Feedback].message_type, 1)
IDENTITY_1 = frame_id(LAYOUT_OF[Identity].message_type, 1)


def test_percentiles_are_the_nearest_rank_below_to_one_bin_above() -> None:
    d = Durations()
    for v in range(1, 1001):  # 1 ... 1000 us
        d.add(float(v) - 0.5)
    f = d.figures()
    assert f.count == 1000
    assert f.p50_us == pytest.approx(501.0)  # rank 500 is 500.5 us, in the bin [500, 501)
    assert f.p90_us == pytest.approx(901.0)
    assert f.p99_us == pytest.approx(991.0)
    assert f.p99_9_us == pytest.approx(999.5)  # the last value's bin edge is past the max
    assert f.max_us == pytest.approx(999.5)
    assert f.mean_us == pytest.approx(500.0)
    assert f.p50_us <= f.p90_us <= f.p99_us <= f.p99_9_us <= f.max_us


def test_beyond_the_top_the_largest_value_is_exact_and_negative_ones_count_first() -> None:
    d = Durations()
    for v in (-3.0, -1.0, TOP_US * 3):
        d.add(v)
    f = d.figures()
    assert f.p50_us == pytest.approx(BIN_US)  # the first bin's upper edge
    assert f.p99_9_us == f.max_us == TOP_US * 3
    hist = d.histogram()
    assert hist[0] == 2 and hist[-1] == 1 and sum(hist) == 3


def test_above_the_fine_bins_the_percentiles_are_to_a_coarse_bin() -> None:
    """A loop held up by 150 ms: its median is read to a millisecond, not as the maximum."""
    d = Durations()
    for v in (150_250.0, 150_250.0, 300_000.0):
        d.add(v)
    f = d.figures()
    assert f.p50_us == pytest.approx(151_000.0)  # the coarse bin [150, 151) ms
    assert FINE_TOP_US + COARSE_US <= f.p50_us < f.max_us == 300_000.0
    assert d.histogram()[-1] == 3


def test_an_empty_distribution_has_no_figures() -> None:
    f = Durations().figures()
    assert f.count == 0
    assert (f.p50_us, f.p90_us, f.p99_us, f.p99_9_us, f.max_us, f.mean_us) == (None,) * 6
    assert sum(Durations().histogram()) == 0
    # A loop that answered nothing yet reports valid JSON (the dashboard's allows no NaN).
    report = LoopTiming(1e-3, frozenset({FEEDBACK_1})).report()
    assert report.first.max_us is None
    json.dumps(report.to_dict(), allow_nan=False)


def test_the_histogram_bins_are_half_open_and_add_up() -> None:
    d = Durations()
    for v in (0.0, 24.9, 25.0, 49.0, 50.0, 999.0, 1000.0, 10_000.0, 60_000.0):
        d.add(v)
    hist = d.histogram()
    assert len(hist) == len(HISTOGRAM_EDGES_US) + 1
    assert hist[:3] == [2, 2, 1]  # [0, 25), [25, 50), [50, 100)
    assert hist[HISTOGRAM_EDGES_US.index(500.0) + 1] == 1  # 999 in [500, 1000)
    assert hist[HISTOGRAM_EDGES_US.index(1000.0) + 1] == 1  # 1000 in [1000, 2000)
    assert hist[-1] == 2  # 10 ms and 60 ms
    assert sum(hist) == d.count


def test_latency_jitter_and_first_answers_from_synthetic_instants() -> None:
    timing = LoopTiming.for_hosts([HostConfig(1, 1e-3), HostConfig(2, 1e-3)])
    assert timing.timed_ids == {FEEDBACK_1, frame_id(LAYOUT_OF[Feedback].message_type, 2)}
    # Feedback of node 1 every 1 ms, answered 100 us after it came, but the one of 4 ms at
    # 5.2 ms (1.2 ms late) and so the one of 5 ms at 5.25 ms.
    sent = [k * 1e-3 + 1e-4 for k in range(10)]
    sent[4], sent[5] = 5.2e-3, 5.25e-3
    for k, at in enumerate(sent):
        timing.answered(FEEDBACK_1, k * 1e-3, at)
    r = timing.report()
    assert r.answers == r.latency.count == 10
    assert r.over_period == 1 and r.first.over_period == 1 and r.first.answers == 10
    assert 100.0 <= r.latency.p50_us <= 101.0  # the bin of 100 us
    assert r.latency.max_us == pytest.approx(1200.0) == r.first.max_us
    # Intervals 1, 1, 1, 2.1, 0.05, 0.85, 1, 1, 1 ms: jitter 0 but 1100, 950 and 150 us.
    assert r.jitter.count == 9
    assert r.jitter.max_us == pytest.approx(1100.0)
    assert r.jitter.p50_us == pytest.approx(BIN_US)  # the first bin's edge: most are 0
    assert r.jitter.mean_us == pytest.approx((1100.0 + 950.0 + 150.0) / 9)
    assert sum(r.histogram.latency) == r.answers and sum(r.histogram.jitter) == r.jitter.count
    timing.answered(0x41, 0.0, 0.5)  # a frame of no timed id (a Status): not timed
    assert timing.report().answers == 10
    # A second node's answers have their own intervals: its first brings no jitter.
    timing.answered(frame_id(LAYOUT_OF[Feedback].message_type, 2), 0.0105, 0.0106)
    assert timing.report().jitter.count == 9


def test_only_the_first_answers_are_kept_apart() -> None:
    timing = LoopTiming(1e-3, frozenset({FEEDBACK_1}))
    for k in range(FIRST_ANSWERS + 50):
        timing.answered(FEEDBACK_1, k * 1e-3, k * 1e-3 + (2e-3 if k >= FIRST_ANSWERS else 0.0))
    r = timing.report()
    assert r.first.answers == FIRST_ANSWERS and r.first.over_period == 0
    assert r.over_period == 50


class Answerer:
    """Answers each Feedback of node 1 with one frame, taking ``work_s`` of the scripted
    clock; another frame, unanswered."""

    def __init__(self, clock: list[float], work_s: float) -> None:
        self.clock = clock
        self.work_s = work_s
        self.seen: list[int] = []

    def on_frame(self, arbitration_id: int, data: bytes, now: float) -> list[Frame]:
        self.seen.append(arbitration_id)
        if arbitration_id != FEEDBACK_1:
            return []
        self.clock[0] += self.work_s
        return [(0x21, data)]

    def tick(self, now: float) -> list[Frame]:
        return []


def test_the_runner_times_each_answered_frame_of_the_timed_ids() -> None:
    fb, status = (FEEDBACK_1, bytes(8)), (0x41, bytes(8))
    arrivals = [(k * 1e-3 + 2e-4, fb) for k in range(5)] + [(3.5e-3, status)]
    bus = ScriptedBus([0.0], arrivals)
    node = Answerer(bus.clock, 5e-5)
    timing = LoopTiming(1e-3, frozenset({FEEDBACK_1}))
    with bus:
        run_realtime(
            bus, [node], 1e-3, lambda: bus.clock[0] >= 5e-3, clock=lambda: bus.clock[0],
            timing=timing,
        )  # fmt: skip
    r = timing.report()
    assert node.seen.count(FEEDBACK_1) == 5 and 0x41 in node.seen
    assert r.answers == 5  # the unanswered Status is not timed
    # The scripted bus stamps nothing: from the moment the frame was read, the node's work.
    assert r.latency.max_us == pytest.approx(50.0)
    assert r.jitter.count == 4 and r.jitter.max_us < 1.0
    assert r.backlog_frames == 0


def test_a_backlog_at_the_start_is_read_past_but_the_newest_of_each_id() -> None:
    fb = (FEEDBACK_1, bytes(8))
    said_once = (IDENTITY_1, bytes(8))
    # Twenty Feedback and one Identity queued before the loop starts at 0, then one a period.
    queued = [(-0.03 + k * 1e-3, fb) for k in range(20)]
    arrivals = [*queued[:5], (-0.025, said_once), *queued[5:], (5e-4, fb), (1.5e-3, fb)]
    bus = ScriptedBus([0.0], arrivals)
    node = Answerer(bus.clock, 0.0)
    timing = LoopTiming(1e-3, frozenset({FEEDBACK_1}))
    with bus:
        run_realtime(
            bus, [node], 1e-3, lambda: bus.clock[0] >= 2e-3, clock=lambda: bus.clock[0],
            timing=timing, discard_backlog=True,
        )  # fmt: skip
    assert timing.backlog == 19  # the older Feedback; their newest and the Identity go on
    assert node.seen == [IDENTITY_1, FEEDBACK_1, FEEDBACK_1, FEEDBACK_1]


def test_without_discarding_the_backlog_every_frame_is_handed_out() -> None:
    fb = (FEEDBACK_1, bytes(8))
    bus = ScriptedBus([0.0], [(-0.01 + k * 1e-3, fb) for k in range(5)])
    node = Answerer(bus.clock, 0.0)
    with bus:
        run_realtime(bus, [node], 1e-3, lambda: bus.clock[0] >= 1e-3, clock=lambda: bus.clock[0])
    assert len(node.seen) == 5


def test_the_runner_maps_the_bus_timestamp_onto_its_clock() -> None:
    """A frame stamped by the bus (the kernel, on the epoch clock) 300 us before it was read:
    the latency runs from the stamp, not from the read."""
    import time as time_

    class Stamped(ScriptedBus):
        def recv(self, timeout: float | None = None) -> can.Message | None:
            msg = super().recv(timeout)
            if msg is not None:
                msg.timestamp = time_.time() - 3e-4
            return msg

    bus = Stamped([0.0], [(2e-4, (FEEDBACK_1, bytes(8)))])
    timing = LoopTiming(1e-3, frozenset({FEEDBACK_1}))
    with bus:
        run_realtime(
            bus, [Answerer(bus.clock, 0.0)], 1e-3, lambda: bus.clock[0] >= 1e-3,
            clock=time_.monotonic, timing=timing,
        )  # fmt: skip
    assert timing.report().latency.max_us >= 300.0  # the stamp's 300 us at least


@requires_msgpack
def test_drive_run_on_a_bus_reports_its_loop_timing_consistently() -> None:
    host, _, sim_err = run_against_sim(
        ["--realtime", "--rate", "1000", "--json"],
        ["--rate", "1000", "--speed", "300", "--duration", "0.2", "--json"],
    )
    assert host.returncode in (0, 3), host.stderr + sim_err  # a loaded machine may fault
    lt = json.loads(host.stdout)["loop_timing"]
    assert lt["period_us"] == pytest.approx(1000.0)
    assert lt["answers"] >= 200 and lt["answers"] == lt["latency"]["count"]
    assert lt["jitter"]["count"] == lt["answers"] - 1  # one ECU: every answer but the first
    for key in ("latency", "jitter"):
        f = lt[key]
        assert f["p50_us"] <= f["p90_us"] <= f["p99_us"] <= f["p99_9_us"] <= f["max_us"]
        assert sum(lt["histogram"][key]) == f["count"]
    assert lt["histogram"]["edges_us"] == list(HISTOGRAM_EDGES_US)
    assert lt["first"]["answers"] == FIRST_ANSWERS
    assert lt["first"]["over_period"] <= lt["over_period"] <= lt["answers"]
    assert lt["backlog_frames"] >= 0


def test_the_dashboard_shows_a_bus_drives_loop_timing_and_none_in_lockstep() -> None:
    from cli.web.live import BusDrive, FrameRing, KeepAlive, SupervisedHost, host_for
    from drive.control import EncoderParams, MotorParams
    from drive.files import MotorFile
    from drive.host import HostConfig
    from drive.runtime import unique_virtual_channel

    mf = MotorFile(MotorParams(), EncoderParams())
    host = host_for(mf, "improved", 1e-3, HostConfig(T_s=1e-3))
    with can.Bus(interface="virtual", channel=unique_virtual_channel("timing")) as bus:
        drive = BusDrive(bus, host, FrameRing(), KeepAlive(), 1000.0, "improved")
        drive.loop.timing.answered(FEEDBACK_1, 0.0, 2e-4)
        shown = drive.node.snapshot()["loop_timing"]
    assert shown["answers"] == 1 and shown["latency"]["max_us"] == pytest.approx(200.0)
    assert shown["period_us"] == pytest.approx(1000.0)
    assert SupervisedHost(host, KeepAlive()).snapshot()["loop_timing"] is None


def test_under_sched_fifo_the_default_spin_leaves_the_period_half_free(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    from drive.runtime import realtime

    monkeypatch.setattr(realtime, "wakeup_lateness_s", lambda: 400e-6)  # a late machine
    monkeypatch.setattr(realtime, "_under_fifo", lambda: False)
    assert realtime.spin_for(None, 1e-3, realtime.HOST_SPIN_SHARE)[0] == pytest.approx(1e-3)
    monkeypatch.setattr(realtime, "_under_fifo", lambda: True)
    spin, _ = realtime.spin_for(None, 1e-3, realtime.HOST_SPIN_SHARE)
    assert spin == pytest.approx(realtime.FIFO_SPIN_SHARE * 1e-3)
    assert realtime.spin_for(2e-4, 1e-3, realtime.HOST_SPIN_SHARE) == (2e-4, "--spin-us")
    # Given, it is kept, but a spin that leaves the loop too little sleep is said to be risky.
    spin, how = realtime.spin_for(1e-3, 1e-3, realtime.HOST_SPIN_SHARE)
    assert spin == 1e-3 and "throttled" in how


def test_a_frame_late_by_more_than_the_spin_is_waited_for_blocked() -> None:
    """A silent peer does not keep the loop polling: after the frame at 100 us the next is
    due at 600 us; the loop polls from 500 us to 700 us, then blocks until the tick's tail."""
    bus = ScriptedBus([0.0], [(1e-4, (FEEDBACK_1, bytes(8)))])
    clock = bus.clock
    with bus:
        run_realtime(
            bus, [Answerer(clock, 0.0)], 1e-3, lambda: clock[0] >= 0.0019,
            clock=lambda: clock[0], spin_s=1e-4, rx_period_s=5e-4,
        )  # fmt: skip
    polls = [now for now, t in bus.timeouts if t == 0.0 and now < 9e-4 - 1e-9]
    assert polls and min(polls) >= 5e-4 - 1e-9 and max(polls) <= 7e-4 + 1e-9
    # Then one wait blocked from 700 us to the tick's tail at 900 us.
    assert any(
        abs(now - 7e-4) < 2e-6 and t == pytest.approx(2e-4, abs=2e-6) for now, t in bus.timeouts
    )


def test_each_host_is_timed_against_its_own_period() -> None:
    # Node 1 in the drive placement answers every 1 ms over a 4 kHz board; node 2 in the host
    # placement every 0.25 ms. 0.5 ms after its Feedback is in time for the first only, and
    # node 1's intervals of 1 ms are no jitter.
    fb2 = frame_id(LAYOUT_OF[Feedback].message_type, 2)
    drive = HostConfig(1, 2.5e-4, placement=Placement.DRIVE, setpoint_period_s=1e-3)
    timing = LoopTiming.for_hosts([drive, HostConfig(2, 2.5e-4)])
    assert timing.period_s == 2.5e-4
    for k in range(4):
        timing.answered(FEEDBACK_1, k * 1e-3, k * 1e-3 + 5e-4)
        timing.answered(fb2, k * 2.5e-4, k * 2.5e-4 + 5e-4)
    r = timing.report()
    assert r.over_period == 4 and r.first.over_period == 4
    assert r.jitter.count == 6 and r.jitter.max_us == pytest.approx(0.0, abs=1e-6)
