"""The host's CPU per period for 1, 2 and 4 axes, its bus filtered and not (``drive bench
loop``'s ``axes_cpu``; docs/performance.md).

The bus traffic of each axis count is recorded once from a seeded lockstep run with background
traffic; each repeat then replays what one host process hears of it (every frame but the
hosts' and the dynamometers' own) to fresh hosts through a python-can virtual bus, without
acceptance filters, with them in python-can and with them in the kernel (``Filtering``),
timing only the host's side in CPU time: the bus read, every host's ``on_frame`` and ``tick``.
Nothing here asserts a speed.
"""

from __future__ import annotations

import statistics
import time
from dataclasses import dataclass, replace
from enum import Enum

import can

from can_protocol import DATABASE, Frame
from can_protocol.dbc import NODE_BITS
from can_protocol.filters import HOST, host_ids
from drive.control import PRESETS, TABLE_1
from drive.host import HostConfig, HostNode
from drive.runtime import (
    Dropped,
    frame_id_of,
    open_virtual_buses,
    receive,
    to_message,
    unique_virtual_channel,
)
from sim_backend.background import BackgroundConfig, BackgroundNode
from sim_backend.experiments.bus_run import StackNodes, make_nodes, run_axes
from sim_backend.experiments.closed_loop import BenchConfig
from sim_backend.experiments.scenarios import PAPER_SCENARIOS

AXES = (1, 2, 4)
"""Axis counts measured side by side."""

T_S = 1e-3
"""Control period, s: 1 kHz, classic CAN's rate in the rate matrix."""

BACKGROUND_PERCENT = 30.0
"""Other devices' traffic, percent of 1 Mbit/s: the most ``--background`` offers."""

_OWN_TYPES = frozenset(
    m.frame_id >> NODE_BITS for m in DATABASE.messages if HOST in m.senders or "Bench" in m.senders
)
"""Message types the host process sends itself (its hosts', its dynamometers'): a CAN
controller does not receive its own frames."""


@dataclass(frozen=True)
class Heard:
    """What one host process hears of a recorded run: per period, its time and its frames."""

    nodes: tuple[int, ...]
    periods: list[tuple[float, list[Frame]]]

    @property
    def frames(self) -> int:
        """Frames heard over the run."""
        return sum(len(f) for _, f in self.periods)


class _Recorder(can.Listener):
    """Every frame the lockstep sends, (id with ``EXTENDED_FLAG``, data) by timestamp."""

    def __init__(self) -> None:
        self.by_time: dict[float, list[Frame]] = {}

    def on_message_received(self, msg: can.Message) -> None:
        self.by_time.setdefault(msg.timestamp, []).append((frame_id_of(msg), bytes(msg.data)))


def _axis_nodes(node: int, duration_s: float) -> StackNodes:
    scenario = replace(PAPER_SCENARIOS["load_step"], duration=duration_s)
    bench = BenchConfig(T_s=T_S, seed=node)
    return make_nodes(
        scenario, PRESETS["improved"], TABLE_1, bench, HostConfig(node_id=node, T_s=T_S)
    )


def _hosts(nodes: tuple[int, ...], duration_s: float) -> list[HostNode]:
    """Fresh hosts of the axes, as the recorded run built them."""
    return [_axis_nodes(n, duration_s).host for n in nodes]


def record(axes: int, duration_s: float, seed: int = 0) -> Heard:
    """The traffic of ``axes`` axes (nodes 1..axes) and the background in a seeded lockstep
    run of the load step, as their host process hears it."""
    nodes = tuple(range(1, axes + 1))
    log = _Recorder()
    background = BackgroundNode(BackgroundConfig(BACKGROUND_PERCENT, seed=seed))
    run_axes([_axis_nodes(n, duration_s) for n in nodes], log=log, others=[background])
    own = {(t << NODE_BITS) | n for t in _OWN_TYPES for n in nodes}
    periods = [
        (t, [f for f in frames if f[0] not in own]) for t, frames in sorted(log.by_time.items())
    ]
    return Heard(nodes, periods)


class Filtering(Enum):
    """Where the frames no host of the process receives are dropped."""

    NONE = "unfiltered"
    """Nowhere: every frame read and handed to every host (``--no-filters``)."""
    PYTHON_CAN = "filtered"
    """In python-can's ``recv`` (``virtual``, ``udp_multicast``): each still read."""
    KERNEL = "kernel_filtered"
    """Before the process (SocketCAN's filters in the kernel): never read."""


def host_us_per_period(heard: Heard, duration_s: float, filtering: Filtering) -> float:
    """One replay: the host process's CPU time per period, us (``time.process_time`` over its
    read of the bus and its hosts' work; the replay's own sends not counted)."""
    hosts = _hosts(heard.nodes, duration_s)
    own = host_ids(heard.nodes)
    accept = [None, own if filtering is Filtering.PYTHON_CAN else None]
    feeder, bus = open_virtual_buses(unique_virtual_channel("axes-cpu"), 2, accept)
    kernel = filtering is Filtering.KERNEL
    dropped = Dropped()
    spent = 0.0
    clock = time.process_time
    try:
        for now, heard_now in heard.periods:
            frames = [f for f in heard_now if f[0] in own] if kernel else heard_now
            for frame in frames:
                feeder.send(to_message(frame, now))
            t0 = clock()
            # As run_realtime: each frame read with ``receive`` and handed to every host, each
            # read of one the filters drop returning None (python-can's recv tests them).
            for _ in frames:
                msg = receive(bus, 0.0, dropped)
                if msg is not None:
                    fid, data = frame_id_of(msg), bytes(msg.data)
                    for host in hosts:
                        host.on_frame(fid, data, now)
            for host in hosts:
                host.tick(now)
            spent += clock() - t0
    finally:
        feeder.shutdown()
        bus.shutdown()
    return spent / len(heard.periods) * 1e6


@dataclass(frozen=True)
class AxesCpu:
    """The host's CPU per period, us, medians over the repeats, by filtering and axis count;
    the frames per period it hears unfiltered and that its filters pass, by axis count."""

    cpu_us: dict[Filtering, dict[int, float]]
    heard_per_period: dict[int, float]
    passed_per_period: dict[int, float]

    def to_dict(self) -> dict[str, object]:
        """JSON-ready (``axes_cpu`` of docs/json.md)."""
        axes: dict[str, dict[str, float]] = {}
        for n in self.heard_per_period:
            figures = axes[str(n)] = {}
            for how, by_axes in self.cpu_us.items():
                figures[f"{how.value}_us"] = by_axes[n]
                figures[f"{how.value}_us_per_axis"] = by_axes[n] / n
            figures["frames_heard_per_period"] = self.heard_per_period[n]
            figures["frames_passed_per_period"] = self.passed_per_period[n]
        return {"rate_hz": 1.0 / T_S, "background_percent": BACKGROUND_PERCENT, "axes": axes}


def measure(duration_s: float = 1.0, repeats: int = 5, axes: tuple[int, ...] = AXES) -> AxesCpu:
    """Record each axis count's traffic, then in every repeat replay all of them, each way of
    filtering one after the other (the same machine state for each): the medians."""
    heard = {n: record(n, duration_s) for n in axes}
    times: dict[tuple[Filtering, int], list[float]] = {(f, n): [] for f in Filtering for n in axes}
    for _ in range(repeats):
        for n in axes:
            for how in Filtering:
                times[how, n].append(host_us_per_period(heard[n], duration_s, how))
    own = {n: host_ids(heard[n].nodes) for n in axes}
    return AxesCpu(
        cpu_us={how: {n: statistics.median(times[how, n]) for n in axes} for how in Filtering},
        heard_per_period={n: heard[n].frames / len(heard[n].periods) for n in axes},
        passed_per_period={
            n: sum(1 for _, fs in heard[n].periods for f, _ in fs if f in own[n])
            / len(heard[n].periods)
            for n in axes
        },
    )
