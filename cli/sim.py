"""`drive sim`: the simulated ECU (motor, inverter, sensors, dynamometer) on a bus.

With ``--node`` repeated, or ``--axes`` (the axes file of `drive run`), one process simulates
one ECU per node, each on its own motor file and seed, behind one bus connection in one loop,
as a board of several axes does. Each ECU times the round trip from its Feedback to the
command answering it (``latency_*_us`` in the summary).

With ``--inject`` the ECU's traffic (both directions) and its encoder are subject to the
faults of ``docs/faults.md``, timed by the wall clock from the start (``stall_after_s``) or,
with ``--lockstep``, by the ECU's own time.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from contextlib import suppress
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any

import can
import typer

from can_protocol import Frame
from can_protocol.errors import DriveFault
from can_protocol.filters import ecu_ids
from can_protocol.secoc import SecOC
from cli import exitcodes
from cli.axes import AxisSpec, axes_or_fail
from cli.busopts import (
    NO_BUS,
    BusOptions,
    KeyFile,
    bus_error_line,
    check_budget_or_fail,
    key_or_fail,
    open_bus_or_fail,
    sigterm_as_interrupt,
    spin_s_or_fail,
    with_bus_options,
)
from cli.common import (
    NODE,
    SEED,
    WALL_DURATION,
    check_output_file,
    fail,
    in_range_or_fail,
    motor_from_option,
    path_option,
    print_json,
    sample_period,
    stderr,
    summary_lines,
)
from cli.run import (
    Background,
    Inject,
    background_from_option,
    injection_from_option,
)
from drive.control import rpm_to_rad_s
from drive.files import Range
from drive.runtime import (
    BUS_ERRORS,
    ECU_SPIN_SHARE,
    Dropped,
    Node,
    SafeStop,
    Segment,
    realtime_process,
    serve,
    spin_for,
)
from sim_backend.bench import MotorBench
from sim_backend.ecu import LOCKSTEP_TIMEOUT_S, EcuConfig, EcuNode, InjectedEcu
from sim_backend.experiments import SPEED_RPM, TrueSpeedLog
from sim_backend.timing import Histogram, TimedEcu

LOCKSTEP_TIMEOUT = Range(0.0, 60.0, "s", open_lo=True)
"""``--lockstep-timeout``."""

SimNodeOpt = Annotated[
    list[int] | None,
    typer.Option(
        "--node",
        help="Node id (1..15; default 1). Repeatable: one ECU per node, a board of several axes"
        " on one bus connection.",
    ),
]
SimAxesFile = Annotated[
    Path | None,
    typer.Option(
        "--axes",
        help="The axes file of drive run (docs/axes.md): one ECU per [axes.NODE], with its"
        " motor, seed and inject (the host's keys are not the ECU's and are ignored).",
    ),
]


@dataclass
class SimAxis:
    """One simulated ECU of the board, the node it is served as, and its timing."""

    ecu: EcuNode
    timed: TimedEcu
    latency: Histogram
    lag: Histogram

    @property
    def injected(self) -> InjectedEcu | None:
        """The ECU's fault injection, if it has one."""
        node = self.timed.node
        return node if isinstance(node, InjectedEcu) else None


class TrueSpeedNode:
    """An axis served as itself, its plant's true speed noted after every tick (``log``)."""

    def __init__(self, axis: SimAxis, log: TrueSpeedLog) -> None:
        self.node, self.ecu, self.log = axis.timed, axis.ecu, log
        self.state = axis.ecu.bench.plant.state

    def on_frame(self, arbitration_id: int, data: bytes, now: float) -> list[Frame]:
        """A frame, to the axis."""
        return self.node.on_frame(arbitration_id, data, now)

    def tick(self, now: float) -> list[Frame]:
        """Time passes for the axis; its speed noted when a sample is due."""
        out = self.node.tick(now)
        self.log.sample(self.ecu, self.state.w_m)
        return out


def true_speed_or_fail(path: Path | None, specs: list[AxisSpec]) -> None:
    """``--true-speed``: one ECU and a file that can be written, or exit 2 with one line."""
    if path is None:
        return
    if len(specs) > 1:
        fail("--true-speed records one ECU: give one node")
    check_output_file(path, "--true-speed")


def served_axes(axes: list[SimAxis], log: TrueSpeedLog, path: Path | None) -> list[Node]:
    """The axes as the board serves them: the one axis recorded in ``log`` with a path."""
    if path is None:
        return [a.timed for a in axes]
    return [TrueSpeedNode(axes[0], log)]


def write_true_speed(log: TrueSpeedLog, path: Path | None) -> None:
    """``--true-speed``: the log as CSV (docs/json.md), if asked for."""
    if path is not None:
        log.write_csv(path)


class Board:
    """Several axes behind one CAN controller, as on a dual-axis board: each axis gets every
    frame from the bus and none hears the others' (a controller does not receive its own)."""

    def __init__(self, nodes: Sequence[Node]) -> None:
        self.nodes = tuple(nodes)

    def on_frame(self, arbitration_id: int, data: bytes, now: float) -> list[Frame]:
        """A frame from the bus, to every axis."""
        return [f for n in self.nodes for f in n.on_frame(arbitration_id, data, now)]

    def tick(self, now: float) -> list[Frame]:
        """Time passes for every axis."""
        return [f for n in self.nodes for f in n.tick(now)]


@with_bus_options(realtime=True)
def sim(
    lockstep: Annotated[
        bool,
        typer.Option(
            "--lockstep/--realtime",
            help="Advance on each answer (as fast as the host allows) or on the wall clock.",
        ),
    ] = True,
    rate: Annotated[float, typer.Option("--rate", help="Sampling rate, Hz.")] = 10_000.0,
    motor: Annotated[
        Path | None, typer.Option("--motor", help="The simulated motor's TRUE parameters (TOML).")
    ] = None,
    initial_speed: Annotated[
        float,
        typer.Option(
            "--initial-speed",
            help="Speed the dynamometer holds until the power stage is first enabled, r/min"
            " (then it lets go: the rotor coasts while the power stage is off).",
        ),
    ] = 0.0,
    free_shaft: Annotated[
        bool,
        typer.Option(
            "--free-shaft",
            help="No dynamometer: with the power stage off the rotor coasts under its own"
            " friction from the start, instead of being held at --initial-speed until the"
            " power stage is first enabled.",
        ),
    ] = False,
    node: SimNodeOpt = None,
    axes_file: SimAxesFile = None,
    duration: Annotated[
        float | None, typer.Option("--duration", help="Stop after S seconds of wall clock.")
    ] = None,
    seed: Annotated[
        int, typer.Option("--seed", help="Sensor-noise seed (of each further node: plus one).")
    ] = 0,
    json_out: Annotated[
        bool, typer.Option("--json", help="Print a JSON summary on stdout when stopped.")
    ] = False,
    lockstep_timeout: Annotated[
        float,
        typer.Option(
            "--lockstep-timeout",
            help="Lockstep: advance anyway after this long without an answer, s (WATCHDOG"
            " if powered). Raise it on a loaded machine, where a process can stall 0.1 s.",
        ),
    ] = LOCKSTEP_TIMEOUT_S,
    inject: Inject = None,
    background: Background = None,
    key_file: KeyFile = None,
    true_speed: Annotated[
        Path | None,
        typer.Option(
            "--true-speed",
            help="Write the plant's true shaft speed, the load and the power stage's state to"
            " this CSV when stopped, about every millisecond (one ECU only).",
        ),
    ] = None,
    bus: BusOptions = NO_BUS,
) -> None:
    """Run the simulated ECU and dynamometer on a bus until stopped (Ctrl-C or --duration)."""
    spin_s = spin_s_or_fail(bus.spin_us)
    T_s = sample_period(rate)
    specs = sim_axes_or_fail(node, axes_file, motor, seed, inject)
    in_range_or_fail("--initial-speed", initial_speed, SPEED_RPM)
    if duration is not None:
        in_range_or_fail("--duration", duration, WALL_DURATION)
    in_range_or_fail("--lockstep-timeout", lockstep_timeout, LOCKSTEP_TIMEOUT)
    config = bus.config_or_fail()
    key = key_or_fail(key_file)
    others = background_from_option(background, seed, specs[0].node, bus.bitrate)
    # The per-period frames of every axis (and the background) must fit whatever the host
    # adds; refused before the bus opens.
    check_budget_or_fail(
        config, rate, 0.0, background or 0.0, authenticated=key is not None, nodes=len(specs)
    )
    timing = {  # every ECU's; its motor file sizes its limits
        "T_s": T_s,
        "lockstep": lockstep,
        "lockstep_timeout_s": lockstep_timeout,
        "hold_speed_while_disabled": not free_shaft,
        "hold_until_enabled": True,
    }
    true_speed_or_fail(true_speed, specs)
    axes = [sim_axis(s, initial_speed, key, timing) for s in specs]
    mode = "lockstep" if lockstep else f"real time at {rate:g} Hz"
    names = ", ".join(str(s.node) for s in specs)
    log = TrueSpeedLog(every=max(1, round(1e-3 / T_s)))
    board = Board(served_axes(axes, log, true_speed))
    # The ECUs hear the other devices they share the bus with, as on a real bus.
    served: Node = board if others is None else Segment([board, others])
    opened = open_bus_or_fail(config, ecu_ids(s.node for s in specs))
    stderr.print(f"simulated ECU node {names} running ({mode}); Ctrl-C stops it")
    t_end = None if duration is None else time.monotonic() + duration
    error = None
    stopped = False
    dropped = Dropped()
    try:
        with sigterm_as_interrupt():
            serve_ecus(opened, served, axes, (T_s, lockstep, spin_s), t_end, dropped)
    except KeyboardInterrupt:
        stderr.print("stopped")
        stopped = True
    except BUS_ERRORS as exc:
        error = bus_error_line(exc)
    finally:
        with suppress(*BUS_ERRORS):  # a failed bus may fail to close as well
            opened.shutdown()
        write_true_speed(log, true_speed)
    report_sim(axes, stopped, others.sent if others is not None else 0, dropped, json_out)
    exit_sim(axes, stopped, error)


def exit_sim(axes: list[SimAxis], stopped: bool, error: str | None) -> None:
    """Exit 2 with ``error`` (the bus failed), 130 when stopped, 3 when an ECU faulted."""
    if error is not None:
        fail(error)
    if stopped:
        raise typer.Exit(exitcodes.INTERRUPTED)
    faulted = [
        f"node {a.ecu.config.node_id}: {a.ecu.fault.name}"
        for a in axes
        if a.ecu.fault.name != "NONE"
    ]
    if faulted:
        raise DriveFault(f"the simulated ECU faulted ({', '.join(faulted)})")


def serve_ecus(
    bus: can.BusABC,
    served: Node,
    axes: list[SimAxis],
    timing: tuple[float, bool, float | None],
    t_end: float | None,
    dropped: Dropped,
) -> None:
    """The ECUs (``served``) on ``bus`` until ``t_end`` on the monotonic clock (None: until
    stopped); ``timing``: the period ``T_s`` in s, lockstep, the busy-wait window in s (None:
    measured). Every way out (the end, Ctrl-C, SIGTERM, a failing bus) switches the power
    stages off, and the last Status of each on the bus says so (past any injection)."""
    T_s, lockstep, spin_s = timing
    with realtime_process(fifo_priority=None if lockstep else 10):
        if lockstep:  # no deadline to meet: it waits for each answer (0 unless given)
            spin_s = spin_s or 0.0
        else:
            in_process = isinstance(bus, can.interfaces.virtual.VirtualBus)
            spin_s, how = spin_for(spin_s, T_s, ECU_SPIN_SHARE, in_process=in_process)
            stderr.print(f"real time: spin {spin_s * 1e6:.0f} us ({how})")

        def power_off() -> list[Frame]:
            return [f for a in axes for f in a.ecu.power_off()]

        t_0 = time.monotonic()
        serve(
            bus,
            [served],
            LOCKSTEP_TIMEOUT_S / 10 if lockstep else T_s,
            lambda: t_end is not None and time.monotonic() >= t_end,
            SafeStop(request=power_off, last_words=power_off, at_end=True),
            dropped=dropped,
            first_frames=[f for a in axes for f in a.timed.start(t_0)],
            start=t_0,
            tick_after_frame=lockstep,
            spin_s=spin_s,
            await_s=spin_s,
            rx_timestamps=not lockstep,
        )


def sim_axes_or_fail(
    node: list[int] | None,
    axes_file: Path | None,
    motor: Path | None,
    seed: int,
    inject: list[str] | None,
) -> list[AxisSpec]:
    """The ECUs to simulate: ``--node`` (repeatable, default 1) or ``--axes``, each node's
    motor file, seed (``--seed`` plus its position unless the file says) and injection; or
    exit 2 with one line."""
    if node and axes_file is not None:
        fail("give either --node or --axes, not both")
    in_range_or_fail("--seed", seed, SEED)
    for n in node or []:
        in_range_or_fail("--node", n, NODE)
    return axes_or_fail(
        [str(n) for n in node or [1]] if axes_file is None else None,
        path_option("--axes", str(axes_file)) if axes_file is not None else None,
        motor=motor,
        controller="",  # the host's: not the ECU's
        scenario=None,
        speed_rpm=None,
        seed=seed,
        inject=inject,
    )


def sim_axis(
    spec: AxisSpec,
    initial_speed: float,
    key: bytes | None,
    timing: dict[str, Any],
) -> SimAxis:
    """One axis's ECU on its own motor bench and seed, behind its fault injection, timed."""
    injection = injection_from_option(spec.inject)
    mf = motor_from_option(spec.motor)
    bench = MotorBench(
        mf.motor, inverter=mf.inverter, encoder=mf.encoder, seed=spec.seed, thermal=mf.thermal
    )
    bench.plant.state.w_m = rpm_to_rad_s(initial_speed)
    try:
        config = EcuConfig.sized_for(mf.inverter, mf.limits, node_id=spec.node, **timing)
        ecu = EcuNode(bench, config, None if key is None else SecOC(key))
    except ValueError as exc:  # e.g. a rate so low that the encoder check is ambiguous
        fail(f"--rate {1.0 / timing['T_s']:g} Hz: {exc}")
    latency, lag = Histogram(), Histogram()
    node_ = InjectedEcu(ecu, injection) if injection.active else ecu
    timed = TimedEcu(ecu, node_, latency=latency.add, lag=lag.add)
    timed.measuring = True
    return SimAxis(ecu, timed, latency, lag)


def axis_summary(axis: SimAxis, stopped: bool) -> dict[str, Any]:
    """What one ECU reports (docs/json.md): its state, counters and timing."""
    ecu, injected = axis.ecu, axis.injected
    ended = "fault" if ecu.fault.name != "NONE" else "completed"
    entry = {
        "outcome": "interrupted" if stopped else ended,
        "periods": ecu.k,
        "final_state": ecu.state.name,
        "fault": ecu.fault.name,
        "power_stage_on": ecu.power_stage_on,
        "missed_deadlines": ecu.missed_deadlines,
        "late_commands": ecu.late_commands,
        "rejected": ecu.rejected,
        "foreign": ecu.foreign,
        "injected": injected.injected if injected is not None else {},
        "injected_by_direction": injected.injected_by_direction if injected is not None else {},
        "answers_timed": axis.latency.count,
        "latency_p50_us": axis.latency.quantile(0.5),
        "latency_p99_us": axis.latency.quantile(0.99),
        "latency_max_us": axis.latency.max if axis.latency.count else math.nan,
    }
    if not ecu.config.lockstep:  # a lockstep ECU's periods are not on the wall clock
        entry["feedback_lag_p50_us"] = axis.lag.quantile(0.5)
        entry["feedback_lag_p99_us"] = axis.lag.quantile(0.99)
    return entry


def report_sim(
    axes: list[SimAxis], stopped: bool, background_frames: int, dropped: Dropped, json_out: bool
) -> None:
    """The summary: one ECU's, or with several the worst's (a faulted one, else the first)
    with its ``node``, and ``axes``, one entry per ECU; the frames the bus's reader dropped."""
    entries = [axis_summary(a, stopped) for a in axes]
    bus = {"background_frames": background_frames, "dropped": dropped.to_dict()}
    if len(axes) == 1:
        summary = {**entries[0], **bus}
    else:
        entries = [{"node": a.ecu.config.node_id, **e} for a, e in zip(axes, entries, strict=True)]
        worst = next((e for e in entries if e["fault"] != "NONE"), entries[0])
        summary = {**worst, **bus, "axes": entries}
    if json_out:
        print_json(summary)
    else:
        for line in summary_lines({k: v for k, v in summary.items() if k != "axes"}):
            stderr.print(line, highlight=False, soft_wrap=True)
        for e in summary.get("axes", []):
            stderr.print(f"node {e['node']}:", highlight=False)
            for line in summary_lines({k: v for k, v in e.items() if k != "node"}):
                stderr.print(f"  {line}", highlight=False, soft_wrap=True)
