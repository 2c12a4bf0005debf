"""Where a period's time goes: the measurements behind ``drive bench loop``, and their report.

Every figure is a median of several runs (the machines are shared and noisy); each run is the
mean over many calls. Nothing here asserts a speed: tests never time anything. The processes
this harness starts run library code (``host_process``, ``sim_backend.experiments.echo``), never
the CLI.
"""

from __future__ import annotations

import cmath
import math
import multiprocessing
import os
import statistics
import subprocess
import sys
import time
import timeit
from collections.abc import Callable
from dataclasses import dataclass, replace
from multiprocessing.connection import Connection
from typing import Any

import can

from can_protocol import Feedback, VoltageCommand, decode, encode
from can_protocol.budget import BusTraffic, max_control_rate_hz
from can_protocol.codec import Frame, Receiver, Transmitter
from drive.control import (
    PRESETS,
    T_DEAD_DEFAULT,
    TABLE_1,
    DriveController,
    EncoderParams,
    InverterParams,
    Measurement,
    Setpoint,
    rpm_to_rad_s,
    speed_setpoints,
)
from drive.files import Profile
from drive.host import HostConfig, HostNode
from drive.runtime import (
    UDP_MULTICAST_GROUP,
    BusConfig,
    LoopTiming,
    LoopTimingReport,
    SharedFrameMessage,
    bus_reader,
    open_bus,
    open_virtual_buses,
    realtime_process,
    run_realtime,
    to_message,
    unique_virtual_channel,
)
from sim_backend.bench import MotorBench
from sim_backend.ecu import EcuConfig, EcuNode
from sim_backend.experiments.bus_run import StackNodes, make_nodes, run_lockstep
from sim_backend.experiments.closed_loop import run_in_process
from sim_backend.experiments.echo import PING_ID, PONG_ID
from sim_backend.experiments.scenarios import PAPER_SCENARIOS
from sim_backend.plant import PlantState
from sim_backend.timing import TimedEcu

T_S = 1e-4

Reader = Callable[[int], list[can.Message]]
"""A ``bus_reader``."""

_new_tuple = tuple.__new__


def median_us(fn: Callable[[], object], calls: int, repeats: int) -> float:
    """Median over ``repeats`` of the mean time of one call of ``fn``, us."""
    return statistics.median(
        t / calls * 1e6 for t in timeit.repeat(fn, number=calls, repeat=repeats)
    )


def control_step_us(controller: str = "improved", repeats: int = 7) -> float:
    """One DriveController.step: both loops, both observers (improved), the modulation limit."""
    ctrl = DriveController(TABLE_1, EncoderParams(), InverterParams(), PRESETS[controller], T_S)
    meas = Measurement(3.1, -1.2, 4321)
    ctrl.reset(meas, 30.0)
    setpoint = Setpoint.speed(31.4)
    return median_us(lambda: ctrl.step(meas, setpoint), 20_000, repeats)


def codec_roundtrip_us(repeats: int = 7) -> float:
    """Encode and decode one Feedback frame with E2E (CRC-8 and alive counter)."""
    msg = Feedback(i_a=12.345, i_b=-6.789, encoder_count=8191)
    return median_us(lambda: decode(*encode(msg, 7, 1)), 20_000, repeats)


def plant_step_us(repeats: int = 7, periods: int = 20_000) -> float:
    """MotorBench.sample + step at 1000 r/min and 5 A, sensor noise and dead time on."""
    w_m = rpm_to_rad_s(1000.0)
    w_e = TABLE_1.p * w_m
    u_dq = complex(-w_e * TABLE_1.L_q * 5.0, TABLE_1.R * 5.0 + w_e * TABLE_1.psi_f)
    rot = cmath.exp(1j * w_e * T_S)
    tau = TABLE_1.k_t * 5.0 - TABLE_1.B * w_m
    u = u_dq * cmath.exp(0.5j * w_e * T_S)
    seq = []
    for _ in range(periods):
        seq.append((u.real, u.imag))
        u *= rot
    times = []
    for _ in range(repeats):
        bench = MotorBench(
            TABLE_1, inverter=InverterParams(t_dead=2e-6), state=PlantState(0.0, 5.0, w_m, 0.0)
        )

        def run(bench: MotorBench = bench) -> None:
            sample, step = bench.sample, bench.step
            for u_ab in seq:
                sample()
                step(u_ab, tau, T_S)

        times.append(timeit.timeit(run, number=1) / periods * 1e6)
    return statistics.median(times)


def bus_frame_us(receivers: int = 1, repeats: int = 7) -> float:
    """One frame through python-can's virtual bus as the lockstep moves it: the message built
    (``to_message``, a ``SharedFrameMessage``), ``VirtualBus.send`` (its deep copy, the message
    itself, and a queue put per receiver), and every receiver's read (``bus_reader``), us.

    This is python-can's share of a frame and our least wrapping of it: the part of a lockstep
    period no node code can save. The embedded stack has two buses on the channel (the ECU's,
    and one that the host and the dynamometer share), so each frame is copied to one receiver.
    """
    channel = unique_virtual_channel("perf")
    tx, *rxs = open_virtual_buses(channel, 1 + receivers)
    reads = [bus_reader(rx) for rx in rxs]
    frame = (0x11, bytes(range(8)))
    send = tx.send
    try:

        def one() -> None:
            send(to_message(frame, 0.0, SharedFrameMessage))
            for read in reads:
                read(1)

        return median_us(one, 20_000, repeats)
    finally:
        tx.shutdown()
        for rx in rxs:
            rx.shutdown()


def extra_frames(periods: int, frames_per_period: float) -> list[int]:
    """The frames each of ``periods`` periods carries beyond two, spread evenly, so that the
    periods carry ``frames_per_period`` frames on average (to one frame in all): the running
    total of ``frames_per_period - 2``, rounded down, per period."""
    x = max(0.0, frames_per_period - 2.0)
    return [math.floor((k + 1) * x) - math.floor(k * x) for k in range(periods)]


def parts_together_us(periods: int, frames_per_period: float) -> float:
    """The parts of ``ceiling_periods_per_s`` in one loop with nothing else, us per period.

    Each period samples the plant, sends its Feedback (``Transmitter.sender``) through
    python-can's virtual bus as the lockstep moves a frame (``bus_frame_us``), unpacks it
    (``Receiver.unpack``: CRC and alive counter), runs the control step, sends and unpacks its
    VoltageCommand the same way and steps the plant; Feedback frames are added so that the
    periods carry ``frames_per_period`` frames on average. No node, supervision or scheduler:
    what the parts cost when they share the caches, as in the stack, and not each alone.
    """
    w_m = rpm_to_rad_s(1000.0)
    bench = MotorBench(
        TABLE_1, inverter=InverterParams(t_dead=2e-6), state=PlantState(0.0, 5.0, w_m, 0.0)
    )
    ctrl = DriveController(TABLE_1, EncoderParams(), InverterParams(), PRESETS["improved"], T_S)
    ctrl.reset(_new_tuple(Measurement, bench.sample()), w_m)
    tau = TABLE_1.k_t * 5.0 - TABLE_1.B * w_m
    feedback, voltage = Transmitter().sender(Feedback), Transmitter().sender(VoltageCommand)
    host_rx, ecu_rx = Receiver(accept=(Feedback,)), Receiver(accept=(VoltageCommand,))
    ecu_bus, host_bus = open_virtual_buses(unique_virtual_channel("perf"), 2)
    to_host, to_ecu = bus_reader(host_bus), bus_reader(ecu_bus)
    extra = extra_frames(periods, frames_per_period)

    def trip(bus: can.BusABC, read: Reader, frame: Frame, rx: Receiver) -> tuple[Any, ...]:
        bus.send(to_message(frame, 0.0, SharedFrameMessage))
        msg = read(1)[0]
        fields = rx.unpack(msg.arbitration_id, bytes(msg.data))
        assert fields is not None
        return fields

    setpoint = Setpoint.speed(w_m)

    def run() -> None:
        sample, step, control = bench.sample, bench.step, ctrl.step
        for more in extra:
            i_a, i_b, count, counter = trip(ecu_bus, to_host, feedback(*sample()), host_rx)
            out = control(_new_tuple(Measurement, (i_a, i_b, count)), setpoint)
            u = trip(host_bus, to_ecu, voltage(counter, out.u_alpha, out.u_beta), ecu_rx)
            for _ in range(more):
                trip(ecu_bus, to_host, feedback(i_a, i_b, count), host_rx)
            step(u[1:3], tau, T_S)

    try:
        return timeit.timeit(run, number=1) / periods * 1e6
    finally:
        ecu_bus.shutdown()
        host_bus.shutdown()


@dataclass(frozen=True)
class LockstepFigures:
    """Throughput of the whole stack in lockstep, and of the same run with layers taken out.

    The three runs of a repeat follow each other, so that their differences are measured on
    the same machine state: ``maths_us`` is the controller and the plant alone (the
    in-process loop), ``nodes_us`` adds the codec, E2E, the host's supervision, the ECU and
    the dynamometer (frames handed from node to node, no bus), ``period_us`` adds the
    python-can virtual bus and the scheduler. Medians over the repeats, us per period.
    ``parts_us`` follows them: the parts alone in one loop, at the run's frames per period
    (``parts_together_us``).
    """

    periods_per_s: float
    frames_per_period: float
    runs: list[float]
    period_us: float
    nodes_us: float
    maths_us: float
    parts_us: float


def shuttle(nodes: StackNodes) -> int:
    """``run_lockstep``'s schedule with the bus taken out: frames go from node to node.

    Same order as ``Lockstep`` (the ECU, then the host and the dynamometer; the ECU's
    deadline after a round that moved nothing); returns the periods run.
    """
    ecu, host, dyno = nodes.ecu_node, nodes.host, nodes.dyno
    to_ecu = dyno.start()
    to_host = ecu.start(0.0)
    while not host.done:
        now = nodes.ecu.t
        moved = bool(to_ecu)
        for fid, data in to_ecu:
            to_host += ecu.on_frame(fid, data, now)
        to_ecu = []
        out = ecu.tick(now)
        moved = moved or bool(out) or bool(to_host)
        to_host += out
        for fid, data in to_host:
            to_ecu += host.on_frame(fid, data, now)
            to_ecu += dyno.on_frame(fid, data, now)
        to_host = []
        out = host.tick(now) + dyno.tick(now)
        moved = moved or bool(out)
        to_ecu += out
        if not moved:
            to_host = ecu.deadline(nodes.ecu.t)
    return nodes.ecu.k


def lockstep(duration_s: float = 1.0, repeats: int = 5) -> LockstepFigures:
    """The whole stack in one process: E2E, supervisor, improved controller with both
    observers, telemetry every 10 periods, plant with sensors, python-can virtual bus; the
    same scenario without the bus and without the nodes; and its parts alone in one loop (see
    ``LockstepFigures``)."""
    sc = replace(PAPER_SCENARIOS["load_step"], duration=duration_s)
    config = PRESETS["improved"]
    rates, maths, nodes, together = [], [], [], []
    frames = 0.0
    for _ in range(repeats):
        t0 = time.perf_counter()
        run_in_process(sc, config, TABLE_1)
        t1 = time.perf_counter()
        periods = shuttle(make_nodes(sc, config, TABLE_1))
        t2 = time.perf_counter()
        res = run_lockstep(sc, config, TABLE_1)
        t3 = time.perf_counter()
        # The in-process loop has no handshake: its periods are the scenario's.
        maths.append((t1 - t0) / round(duration_s / T_S) * 1e6)
        nodes.append((t2 - t1) / periods * 1e6)
        rates.append(res.periods / (t3 - t2))
        frames = res.bus_frames / res.periods
        together.append(parts_together_us(res.periods, frames))
    rate = statistics.median(rates)
    return LockstepFigures(
        periods_per_s=rate,
        frames_per_period=frames,
        runs=rates,
        period_us=1e6 / rate,
        nodes_us=statistics.median(nodes),
        maths_us=statistics.median(maths),
        parts_us=statistics.median(together),
    )


@dataclass(frozen=True)
class RealtimeFigures:
    """Host and ECU in two processes on loopback, the ECU on the wall clock."""

    rate_hz: float
    periods: int
    missed_deadlines: int
    late_commands: int
    latency_us: list[float]
    latency_p50_us: float
    latency_p99_us: float
    latency_max_us: float
    setup: dict[str, str]
    feedback_lag_p50_us: float
    feedback_lag_p99_us: float
    """How late after its boundary a Feedback left: the deadline is the next boundary, so
    this eats into the round trip's budget."""
    ecu_periods: int
    """Periods the ECU ran, the handshake included (``periods``: those with the power stage
    on, each with a latency)."""
    ecu_fault: str
    """The fault that ended the run early, or NONE."""
    host_loop: LoopTimingReport | None = None
    """The host's own loop timing (``LoopTiming``), None if its process sent none back."""


def measuring_ecu(T_s: float, speed_rpm: float, ride_through_limits: bool = False) -> EcuNode:
    """The free-running ECU of the real-time benchmarks (Table 1 motor, seed 0), at speed.

    It counts every missed deadline and never trips on them, nor on a lost watchdog or
    heartbeat: the benchmark measures, the tests test the watchdog.

    Parameters
    ----------
    T_s : float
        Control period, s.
    speed_rpm : float
        Shaft speed the bench starts at, r/min.
    ride_through_limits : bool
        Also never trip on overcurrent or overspeed: a host that runs late on a loaded
        machine drives the currents up, and the benchmark measures its loop, not the limits.
    """
    bench = MotorBench(TABLE_1, seed=0)
    bench.plant.state.w_m = rpm_to_rad_s(speed_rpm)
    cfg = EcuConfig(
        T_s=T_s,
        lockstep=False,
        hold_speed_while_disabled=True,
        max_missed_deadlines=10**9,
        watchdog_max_s=1e9,
        heartbeat_timeout_s=1e9,
    )
    if ride_through_limits:
        cfg = replace(cfg, i_max=1e4, overspeed_rpm=2e4)
    return EcuNode(bench, cfg)


def realtime(
    rate_hz: float = 2000.0,
    periods: int = 20_000,
    channel: str | None = None,
    ecu_cpu: int | None = None,
    host_spin_us: float = 1e3,
    ecu_spin_us: float = 150.0,
    ecu_fifo: bool = True,
    speed_rpm: float = 300.0,
) -> RealtimeFigures:
    """The ECU here in real time, the host (``host_process``, what ``drive run`` runs) in
    another process, both on ``udp_multicast`` over an interface-local IPv6 group.

    Latency is measured at the ECU, from sending Feedback k to receiving the VoltageCommand
    that answers it: both processes, the kernel's loopback and the codec in between.

    Parameters
    ----------
    host_spin_us, ecu_spin_us : float
        Busy-wait windows of the two runners (``--spin-us``), us. The defaults are what this
        machine allows: a blocked process wakes up 50-300 us late here (an idle vCPU halts),
        so the host polls all the time (its tick is 1 ms); but two processes that poll all
        the time exceed the virtual machine's CPU quota, and the hypervisor then stops the
        whole machine for up to 100 ms in every 100 ms (``scheduling_gaps(busy_cpus=2)``).
        The ECU therefore polls only within 150 us of each boundary and for 150 us after
        each Feedback, while its answer is due.
    ecu_fifo : bool
        Run the ECU under SCHED_FIFO. A SCHED_FIFO loop that polls all the time is throttled
        by the kernel (``sched_rt_runtime_us``: 50 ms stopped every second); one that polls
        in windows stays under the limit.
    speed_rpm : float
        Speed the host holds (the bench starts there). The latency does not depend on it;
        whether the loop rides through a burst of missed deadlines does.
    """
    group = channel or UDP_MULTICAST_GROUP
    T_s = 1.0 / rate_hz
    duration = periods * T_s
    ecu = measuring_ecu(T_s, speed_rpm)
    timed = TimedEcu(ecu)
    ctx = multiprocessing.get_context("spawn")
    host_loop, host_end = ctx.Pipe(duplex=False)
    host = ctx.Process(
        target=host_process, args=(group, rate_hz, duration, speed_rpm, host_spin_us, host_end)
    )
    host.start()
    host_end.close()
    bus = open_bus(BusConfig("udp_multicast", group))
    clock = time.monotonic
    try:
        with realtime_process(cpu=ecu_cpu, fifo_priority=10 if ecu_fifo else None) as setup:

            def stop() -> bool:
                timed.measuring = ecu.power_stage_on
                return not host.is_alive()

            t_0 = clock()
            first = timed.note(ecu.start(t_0), t_0)
            run_realtime(
                bus,
                [timed],
                T_s,
                stop,
                clock=clock,
                first_frames=first,
                start=t_0,
                spin_s=ecu_spin_us * 1e-6,
                await_s=ecu_spin_us * 1e-6,
                rx_timestamps=True,
            )
    finally:
        bus.shutdown()
        if host.is_alive():
            host.kill()
        host.join()
    loop = host_loop.recv() if host_loop.poll() else None
    host_loop.close()
    lat = sorted(timed.latencies_us)
    lag = sorted(timed.feedback_lag_us)
    return RealtimeFigures(
        rate_hz=rate_hz,
        periods=len(lat),
        missed_deadlines=ecu.missed_deadlines,
        late_commands=ecu.late_commands,
        latency_us=lat,
        latency_p50_us=percentile(lat, 0.5),
        latency_p99_us=percentile(lat, 0.99),
        latency_max_us=percentile(lat, 1.0),
        setup=setup,
        feedback_lag_p50_us=percentile(lag, 0.5),
        feedback_lag_p99_us=percentile(lag, 0.99),
        ecu_periods=ecu.k,
        ecu_fault=ecu.fault.name,
        host_loop=loop,
    )


def host_process(
    group: str,
    rate_hz: float,
    duration_s: float,
    speed_rpm: float,
    spin_us: float,
    report: Connection | None = None,
) -> None:
    """The host of ``realtime``, in a process of its own: what ``drive run -i udp_multicast
    --speed RPM --telemetry-decimation 0 --peer-timeout 10 --spin-us N`` runs, built here from
    the library (Table 1 on the control bench's inverter, the improved preset), but under
    SCHED_OTHER (its default spin polls all the time, which SCHED_FIFO's throttling would
    stop); its loop's timing (``LoopTimingReport``) goes back through ``report`` at the end.

    Its peer timeouts are 10 s, so it counts every stall and rides through it, as the ECU of
    ``realtime`` does: the benchmark measures the loop, the supervision is tested.
    """
    T_s = 1.0 / rate_hz
    controller = DriveController(
        TABLE_1, EncoderParams(), InverterParams(t_dead=T_DEAD_DEFAULT), PRESETS["improved"], T_s
    )
    config = HostConfig(
        T_s=T_s, telemetry_decimation=0, feedback_timeout_s=10.0, status_timeout_s=10.0
    )
    host = HostNode(
        controller, speed_setpoints(Profile.constant(speed_rpm).value), duration_s, config
    )
    bus = open_bus(BusConfig("udp_multicast", group))
    timing = LoopTiming.for_hosts([config])
    try:
        # The lowest core, as ``drive run`` takes it (the ECU here takes the highest).
        with realtime_process(cpu=min(os.sched_getaffinity(0)), fifo_priority=None):
            run_realtime(
                bus,
                [host],
                1e-3,
                lambda: host.done,
                spin_s=spin_us * 1e-6,
                rx_period_s=T_s if spin_us else None,
                timing=timing,
                discard_backlog=True,
            )
    finally:
        bus.shutdown()
        if report is not None:
            report.send(timing.report())
            report.close()


@dataclass(frozen=True)
class TransportFigures:
    """Round trip of the runner, python-can and the kernel alone: a ping and its echo."""

    rate_hz: float
    pings: int
    lost: int
    over_period: int
    latency_us: list[float]
    latency_p50_us: float
    latency_p99_us: float
    latency_max_us: float


class PingNode:
    """Sends a ping every tick, ``limit`` in all, and times their echoes
    (``sim_backend.experiments.echo``).

    Parameters
    ----------
    limit : int
        Pings to send.
    linger_s : float
        How long after the last ping ``done`` waits for its echo, s.
    """

    def __init__(self, limit: int, linger_s: float = 0.05) -> None:
        self.limit = limit
        self.linger_s = linger_s
        self.latencies_us: list[float] = []
        self.sent = 0
        self._sent_at: dict[int, float] = {}
        self._last_at = math.inf

    def done(self, now: float) -> bool:
        """All pings sent, and the last one's echo had ``linger_s`` to come back."""
        return self.sent >= self.limit and now - self._last_at >= self.linger_s

    def tick(self, now: float) -> list[tuple[int, bytes]]:
        """One ping, numbered in its payload, until the limit."""
        if self.sent >= self.limit:
            return []
        self.sent += 1
        self._sent_at[self.sent] = self._last_at = now
        return [(PING_ID, self.sent.to_bytes(8, "little"))]

    def on_frame(self, arbitration_id: int, data: bytes, now: float) -> list[tuple[int, bytes]]:
        """Time an echo."""
        if arbitration_id == PONG_ID:
            t0 = self._sent_at.pop(int.from_bytes(data, "little"), None)
            if t0 is not None:
                self.latencies_us.append((now - t0) * 1e6)
        return []


def percentile(sorted_values: list[float], q: float) -> float:
    """The q-quantile of sorted values (nearest rank below; 1.0: the largest), NaN if there
    are none."""
    if not sorted_values:
        return math.nan
    return sorted_values[min(len(sorted_values) - 1, int(q * len(sorted_values)))]


def transport(
    rate_hz: float = 2000.0,
    pings: int = 20_000,
    host_spin_us: float = 1e3,
    ecu_spin_us: float = 150.0,
    ecu_fifo: bool = True,
    channel: str | None = None,
) -> TransportFigures:
    """Ping-pong between this process and an echo process over ``udp_multicast``.

    The same runner, settings and cores as ``realtime`` (this side as the ECU, the echo as the
    host), with nothing to compute: the floor under the whole stack's latency.
    """
    group = channel or UDP_MULTICAST_GROUP
    T_s = 1.0 / rate_hz
    spin = ecu_spin_us * 1e-6
    duration = pings * T_s
    echo = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "sim_backend.experiments.echo",
            group,
            f"{duration + 3.0:g}",
            f"{host_spin_us:g}",
        ]
    )
    bus = open_bus(BusConfig("udp_multicast", group))
    node = PingNode(pings)
    try:
        time.sleep(1.0)  # the echo's bus is open
        with realtime_process(fifo_priority=10 if ecu_fifo else None):
            run_realtime(
                bus,
                [node],
                T_s,
                lambda: node.done(time.monotonic()),
                spin_s=spin,
                await_s=spin,
                rx_timestamps=True,
            )
    finally:
        bus.shutdown()
        echo.kill()
        echo.wait()
    lat = sorted(node.latencies_us)
    return TransportFigures(
        rate_hz=rate_hz,
        pings=node.sent,
        lost=node.sent - len(lat),
        over_period=sum(1 for x in lat if x > T_s * 1e6),
        latency_us=lat,
        latency_p50_us=percentile(lat, 0.5),
        latency_p99_us=percentile(lat, 0.99),
        latency_max_us=percentile(lat, 1.0),
    )


def _busy(duration_s: float, cpu: int) -> None:
    """Keep a core busy for a while (a second polling process, for ``scheduling_gaps``)."""
    os.sched_setaffinity(0, {cpu})
    end = time.monotonic() + duration_s
    while time.monotonic() < end:
        pass


def scheduling_gaps(
    duration_s: float = 5.0, busy_cpus: int = 1, cpu: int | None = None
) -> dict[str, float]:
    """How long a Python loop that never blocks is kept off its core.

    The loop only reads the clock; every gap above 100 us between two reads is time the kernel
    or the hypervisor took. No runner, bus or syscall: a floor under every real-time figure.
    With ``busy_cpus=2`` another process spins on the other core meanwhile, as two polling
    runners would.
    """
    gaps: list[float] = []
    others = [
        multiprocessing.get_context("spawn").Process(target=_busy, args=(duration_s + 0.5, c))
        for c in range(busy_cpus - 1)
    ]
    for p in others:
        p.start()
    try:
        with realtime_process(cpu=cpu, fifo_priority=None):
            clock = time.monotonic
            prev = clock()
            end = prev + duration_s
            while prev < end:
                now = clock()
                if now - prev > 1e-4:
                    gaps.append((now - prev) * 1e6)
                prev = now
    finally:
        for p in others:
            p.join()
    return {
        "duration_s": duration_s,
        "busy_cpus": busy_cpus,
        "gaps_over_100us": len(gaps),
        "gaps_over_500us": sum(1 for g in gaps if g > 500.0),
        "max_gap_us": max(gaps, default=0.0),
        "time_lost_percent": 100.0 * sum(gaps) * 1e-6 / duration_s,
    }


def histogram(
    latencies_us: list[float],
    edges_us: tuple[float, ...] = (25.0, 50.0, 100.0, 150.0, 200.0, 300.0, 500.0, 1000.0, 2000.0),
) -> dict[str, int]:
    """Counts of latencies per bin, keyed by the bin's upper edge ("<=50", ..., ">2000")."""
    counts = {f"<={e:g}": 0 for e in edges_us}
    counts[f">{edges_us[-1]:g}"] = 0
    for x in latencies_us:
        for e in edges_us:
            if x <= e:
                counts[f"<={e:g}"] += 1
                break
        else:
            counts[f">{edges_us[-1]:g}"] += 1
    return counts


@dataclass(frozen=True)
class PartCosts:
    """Each part of a period measured alone, us: a call of each, or one frame for the codec
    and the bus (``control_step_us``, ``codec_roundtrip_us``, ``plant_step_us``,
    ``bus_frame_us``)."""

    control_us: float
    codec_us: float
    plant_us: float
    bus_us: float


def breakdown(parts: PartCosts, ls: LockstepFigures) -> dict[str, float]:
    """A lockstep period split into its parts as measured alone, the codec and the bus once
    per frame; ``supervisor_and_rest_us`` is what the parts leave of the period (the host's
    and the ECU's supervision, the scheduler, and what the caches cost in place), us."""
    out = parts_us(parts, ls.frames_per_period)
    out["supervisor_and_rest_us"] = ls.period_us - sum(out.values())
    return {"period_us": ls.period_us, **out}


def parts_us(parts: PartCosts, frames_per_period: float) -> dict[str, float]:
    """What a period's parts cost alone, us: one control step and one plant step, the codec
    and the bus once per frame."""
    return {
        "control_us": parts.control_us,
        "plant_us": parts.plant_us,
        "codec_us": parts.codec_us * frames_per_period,
        "bus_us": parts.bus_us * frames_per_period,
    }


def ceiling_periods_per_s(parts: PartCosts, frames_per_period: float) -> float:
    """The lockstep's rate if nothing but its parts cost time (no supervision, no scheduler,
    no cache misses), periods/s: a bound on this machine that no work on the rest can pass.

    Each part is timed alone, in a loop of its own where its code and data stay in the caches:
    the parts in one loop (``parts_together_us``) already cost more than this sum.
    """
    return 1e6 / sum(parts_us(parts, frames_per_period).values())


def breakdown_in_situ(ls: LockstepFigures) -> dict[str, float]:
    """The same period split by taking layers out, run after run (``LockstepFigures``), us:
    a part costs more in the stack than alone, where its code and data stay in the caches."""
    return {
        "period_us": ls.period_us,
        "control_and_plant_us": ls.maths_us,
        "codec_e2e_nodes_us": ls.nodes_us - ls.maths_us,
        "bus_and_scheduler_us": ls.period_us - ls.nodes_us,
    }


def bus_limits_hz() -> dict[str, float]:
    """The highest control rate of one axis at 100 % bus load, Hz, on three buses: the
    physical limit beside the lockstep figures."""
    buses = {
        "classic_1mbit": BusTraffic(rate_hz=1.0, bitrate=1_000_000),
        "classic_500kbit": BusTraffic(rate_hz=1.0, bitrate=500_000),
        "fd_1_5mbit": BusTraffic(rate_hz=1.0, bitrate=1_000_000, fd=True, data_bitrate=5_000_000),
    }
    return {name: max_control_rate_hz(bus, limit_percent=100.0) for name, bus in buses.items()}


def report(
    parts: PartCosts,
    ls: LockstepFigures,
    rt: RealtimeFigures | None = None,
    floor: TransportFigures | None = None,
    gaps: dict[str, dict[str, float]] | None = None,
) -> dict[str, object]:
    """``drive bench loop --json``: the keys of docs/json.md, from the figures measured."""
    out: dict[str, object] = {
        "lockstep_periods_per_s": ls.periods_per_s,
        "lockstep_runs": ls.runs,
        "control_step_us": parts.control_us,
        "codec_roundtrip_us": parts.codec_us,
        "plant_step_us": parts.plant_us,
        "bus_frame_us": parts.bus_us,
        "frames_per_period": ls.frames_per_period,
        "breakdown_us_per_period": breakdown(parts, ls),
        "breakdown_in_situ_us_per_period": breakdown_in_situ(ls),
        "ceiling_periods_per_s": ceiling_periods_per_s(parts, ls.frames_per_period),
        "parts_together_periods_per_s": 1e6 / ls.parts_us,
        "nodes_without_bus_periods_per_s": 1e6 / ls.nodes_us,
        "bus_limit_hz_at_100_percent": bus_limits_hz(),
    }
    if rt is not None:
        out["realtime"] = {
            "rate_hz": rt.rate_hz,
            "periods": rt.periods,
            "missed_deadlines": rt.missed_deadlines,
            "late_commands": rt.late_commands,
            "latency_p50_us": rt.latency_p50_us,
            "latency_p99_us": rt.latency_p99_us,
            "latency_max_us": rt.latency_max_us,
            "setup": rt.setup,
            "feedback_lag_p50_us": rt.feedback_lag_p50_us,
            "feedback_lag_p99_us": rt.feedback_lag_p99_us,
            "ecu_periods": rt.ecu_periods,
            "ecu_fault": rt.ecu_fault,
            "histogram_us": histogram(rt.latency_us),
        }
        if rt.host_loop is not None:
            out["loop_timing"] = rt.host_loop.to_dict()
    if floor is not None:
        out["transport"] = {
            "rate_hz": floor.rate_hz,
            "pings": floor.pings,
            "lost": floor.lost,
            "over_period": floor.over_period,
            "latency_p50_us": floor.latency_p50_us,
            "latency_p99_us": floor.latency_p99_us,
            "latency_max_us": floor.latency_max_us,
        }
    if gaps is not None:
        out["scheduling_gaps"] = gaps
    return out
