"""The host's CPU per period for 1, 2 and 4 axes, its bus filtered and not (``drive bench
loop``'s ``axes_cpu``; docs/performance.md).

The bus traffic of each axis count is recorded once from a seeded lockstep run with background
traffic; each repeat then replays what one host process hears of it (every frame but the
hosts' and the dynamometers' own) to fresh hosts through a python-can virtual bus, with and
without acceptance filters, timing only the host's side: the bus read, every host's
``on_frame`` and ``tick``. Nothing here asserts a speed.
"""

from __future__ import annotations

import statistics
import time
from dataclasses import dataclass, replace

import can

from can_protocol import DATABASE, Frame
from can_protocol.dbc import NODE_BITS
from can_protocol.filters import HOST, host_ids
from drive.control import PRESETS, TABLE_1
from drive.host import HostConfig, HostNode
from drive.runtime import Dropped, open_virtual_buses, receive, to_message, unique_virtual_channel
from drive.runtime.runner import frame_id_of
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


def host_us_per_period(heard: Heard, duration_s: float, filtered: bool) -> float:
    """One replay: the host process's time per period, us (perf_counter over its read of the
    bus and its hosts' work; the replay's own sends not counted)."""
    hosts = _hosts(heard.nodes, duration_s)
    accept = [None, host_ids(heard.nodes) if filtered else None]
    feeder, bus = open_virtual_buses(unique_virtual_channel("axes-cpu"), 2, accept)
    dropped = Dropped()
    spent = 0.0
    clock = time.perf_counter
    try:
        for now, frames in heard.periods:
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
    """The host's CPU per period by axis count, us, medians over the repeats."""

    filtered_us: dict[int, float]
    unfiltered_us: dict[int, float]
    frames_per_period: dict[int, float]
    passed_per_period: dict[int, float]

    def to_dict(self) -> dict[str, object]:
        """JSON-ready (``axes_cpu`` of docs/json.md)."""
        return {
            "rate_hz": 1.0 / T_S,
            "background_percent": BACKGROUND_PERCENT,
            "axes": {
                str(n): {
                    "filtered_us": self.filtered_us[n],
                    "unfiltered_us": self.unfiltered_us[n],
                    "filtered_us_per_axis": self.filtered_us[n] / n,
                    "unfiltered_us_per_axis": self.unfiltered_us[n] / n,
                    "frames_heard_per_period": self.frames_per_period[n],
                    "frames_passed_per_period": self.passed_per_period[n],
                }
                for n in self.filtered_us
            },
        }


def measure(duration_s: float = 1.0, repeats: int = 5, axes: tuple[int, ...] = AXES) -> AxesCpu:
    """Record each axis count's traffic, then in every repeat replay all of them, filtered and
    not, one after the other (the same machine state for each): the medians."""
    heard = {n: record(n, duration_s) for n in axes}
    times: dict[tuple[int, bool], list[float]] = {(n, f): [] for n in axes for f in (True, False)}
    for _ in range(repeats):
        for n in axes:
            for filtered in (True, False):
                times[n, filtered].append(host_us_per_period(heard[n], duration_s, filtered))
    own = {n: host_ids(heard[n].nodes) for n in axes}
    return AxesCpu(
        filtered_us={n: statistics.median(times[n, True]) for n in axes},
        unfiltered_us={n: statistics.median(times[n, False]) for n in axes},
        frames_per_period={n: heard[n].frames / len(heard[n].periods) for n in axes},
        passed_per_period={
            n: sum(1 for _, fs in heard[n].periods for f, _ in fs if f in own[n])
            / len(heard[n].periods)
            for n in axes
        },
    )
