"""The whole stack in one process: host, simulated ECU and dynamometer on a python-can bus.

The embedded default of ``drive run`` and the path of ``drive bench control``: the same HostNode
that drives a real board talks, through the codec, E2E and a virtual bus, to an EcuNode around
the MotorBench, in lockstep on the ECU's time (docs/faults.md, "Time in lockstep"). Every frame
can be logged in any python-can format; ``inject`` wraps the ECU in ``InjectedEcu``.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from functools import partial
from operator import attrgetter

import can
import numpy as np

from can_protocol.secoc import SecOC
from drive.api import DriveRun, Embedded, run_drive
from drive.control import ControllerConfig, MotorParams
from drive.host import AxesSupervisor, HostConfig, HostNode, HostReport, OnFault, Trace
from drive.runtime import Node, build_host
from sim_backend.dyno import DynoNode
from sim_backend.ecu import EcuConfig, EcuNode, InjectedEcu
from sim_backend.experiments.closed_loop import BenchConfig, ProbedBench, make_bench
from sim_backend.experiments.scenarios import Scenario
from sim_backend.inject import NO_INJECTION, InjectionSpec, empty_counts


@dataclass(frozen=True)
class FrameCounts:
    """Frames of a run as the host saw them (design.md's ``frames`` object)."""

    sent: int
    received: int
    rejected: dict[str, int]
    foreign: dict[str, int]
    """Other devices' frames, never acted on (``can_protocol.FOREIGN_KEYS``)."""


@dataclass(frozen=True)
class BusRunResult:
    """What a run over the bus produced."""

    trace: Trace
    host: HostReport
    frames: FrameCounts
    ecu_rejected: dict[str, int]
    ecu_foreign: dict[str, int]
    ecu_state: str
    ecu_fault: str
    missed_deadlines: int
    periods: int
    bus_frames: int
    injected: dict[str, int]
    injected_by_direction: dict[str, dict[str, int]]
    late_commands: int = 0
    deadlines: int = 0


@dataclass(frozen=True)
class StackNodes:
    """The nodes of an embedded run, before any bus: what ``run_lockstep`` puts on one."""

    ecu: EcuNode
    ecu_node: EcuNode | InjectedEcu
    """The node on the ECU's bus: the ECU, or the ECU behind fault injection."""
    host: HostNode
    dyno: DynoNode


def make_nodes(
    scenario: Scenario,
    config: ControllerConfig,
    motor: MotorParams,
    bench: BenchConfig | None = None,
    host_config: HostConfig | None = None,
    inject: InjectionSpec = NO_INJECTION,
    ecu_config: EcuConfig | None = None,
    key: bytes | None = None,
) -> StackNodes:
    """The host, the simulated ECU around the bench, and the dynamometer of a scenario
    (parameters as for ``run_lockstep``)."""
    bench = bench or BenchConfig()
    hc = host_config or HostConfig(T_s=bench.T_s, pre_roll_s=bench.pre_roll_s)
    mb = make_bench(scenario, motor, bench)
    ec = ecu_config or EcuConfig.sized_for(bench.inverter, hold_speed_while_disabled=True)
    ecu_secoc = None if key is None else SecOC(key)
    ecu = EcuNode(mb, replace(ec, node_id=hc.node_id, T_s=bench.T_s, lockstep=True), ecu_secoc)
    node = InjectedEcu(ecu, inject) if inject.active else ecu
    host = build_host(
        motor,
        bench.encoder,
        bench.model_inverter,
        config,
        bench.T_s,
        scenario.setpoint_source(),
        scenario.duration,
        hc,
        key,
    )
    # The dynamometer counts Feedback frames: one each host period once enabled.
    dyno = DynoNode(scenario.tau_load.value, hc.period_s, hc.node_id)
    return StackNodes(ecu, node, host, dyno)


def run_lockstep(
    scenario: Scenario,
    config: ControllerConfig,
    motor: MotorParams,
    bench: BenchConfig | None = None,
    *,
    host_config: HostConfig | None = None,
    log: can.Listener | None = None,
    channel: str | None = None,
    inject: InjectionSpec = NO_INJECTION,
    ecu_config: EcuConfig | None = None,
    others: Sequence[Node] = (),
    key: bytes | None = None,
    filtered: bool = True,
) -> BusRunResult:
    """Run a scenario over a virtual bus, host and ECU in lockstep.

    Parameters
    ----------
    others : sequence of Node
        Other devices on the bus, each on a bus of its own (so that the host and the ECU hear
        them): a ``BackgroundNode``, say. They get the ECU's time, as every node does.
    key : bytes or None
        A 128-bit SecOC key shared by the host and the ECU: authenticated commands.
    filtered : bool
        The host's and the ECU's buses pass only the frames they receive (acceptance filters):
        the others' frames never reach them, nor their foreign counts.
    inject : InjectionSpec
        Faults to inject on the ECU's frames (both directions) and encoder.
    ecu_config : EcuConfig or None
        The ECU's limits and timing; node id, T_s and lockstep mode are taken from the run.
    log : can.Listener or None
        Receives every frame on the bus (for example a ``can.Logger`` writing .blf or .log).
    channel : str or None
        Virtual channel; a fresh unique one by default, so runs never hear each other.
    """
    nodes = make_nodes(scenario, config, motor, bench, host_config, inject, ecu_config, key)
    return run_nodes(nodes, log=log, channel=channel, others=others, filtered=filtered)


def run_nodes(
    nodes: StackNodes,
    *,
    log: can.Listener | None = None,
    channel: str | None = None,
    others: Sequence[Node] = (),
    filtered: bool = True,
) -> BusRunResult:
    """Run the nodes of ``make_nodes`` over a virtual bus in lockstep (see ``run_lockstep``).

    Ctrl-C (``KeyboardInterrupt``) anywhere in the run: the host asks for DISABLE_VOLTAGE and
    the lockstep goes on, for at most ``STOP_GRACE_S`` of wall clock, until the ECU reports its
    power stage off; then the interrupt propagates. The log's last Status says so.
    """
    where = Embedded([nodes.ecu_node], [_clock_of(nodes.ecu)], others, channel, filtered=filtered)
    run = run_drive([nodes.host], where, devices=[[nodes.dyno]], log=log)
    return _result(nodes, run)


def _result(nodes: StackNodes, run: DriveRun) -> BusRunResult:
    """What one axis of a finished lockstep run produced."""
    ecu, node, host = nodes.ecu, nodes.ecu_node, nodes.host
    faulty = node if isinstance(node, InjectedEcu) else None
    assert host.recorder is not None
    trace = host.recorder.build()
    if isinstance(ecu.bench, ProbedBench) and host.started_period >= 0:
        k = host.started_period + np.rint(trace.t / host.config.T_s).astype(int)
        # The load the plant felt: the host's trace does not know it (NaN).
        trace = replace(
            trace,
            true_speed_rpm=ecu.bench.true_speed_rpm(k),
            tau_load=ecu.bench.true_load(k),
            true_theta_m=ecu.bench.true_angle(k),
            true_torque_nm=ecu.bench.true_torque(k),
        )
    return BusRunResult(
        trace=trace,
        host=host.report,
        frames=FrameCounts(
            host.report.sent, host.report.received, dict(host.rx.rejected), dict(host.rx.foreign)
        ),
        ecu_rejected=dict(ecu.rejected),
        ecu_foreign=ecu.foreign,
        ecu_state=ecu.state.name,
        ecu_fault=ecu.fault.name,
        missed_deadlines=ecu.missed_deadlines,
        periods=ecu.k,
        bus_frames=run.bus_frames,
        injected=faulty.injected if faulty is not None else empty_counts(),
        injected_by_direction=faulty.injected_by_direction if faulty is not None else {},
        late_commands=ecu.late_commands,
        deadlines=run.deadlines,
    )


def run_axes(
    axes: Sequence[StackNodes],
    *,
    on_fault: OnFault = OnFault.STOP_ALL,
    log: can.Listener | None = None,
    channel: str | None = None,
    others: Sequence[Node] = (),
    filtered: bool = True,
) -> tuple[list[BusRunResult], AxesSupervisor]:
    """Run several axes (each from ``make_nodes``, distinct node ids) on one virtual bus in
    lockstep, one host process serving every axis.

    The simulated ECUs share one bus connection, the hosts and dynamometers another: two buses
    whatever the number of axes, so that the cost per axis stays flat (python-can's virtual
    bus copies every frame once per other bus). Each axis is paced by its own ECU and sees its
    own ECU's time, so that, with the same seeds, an axis puts the same frames on the bus as
    it would alone (``run_nodes``). ``on_fault`` decides whether a fault on one axis stops the
    others (``AxesSupervisor``). Ctrl-C stops every axis as ``run_nodes`` stops one.
    ``filtered``: both buses pass only what their nodes receive (the union over the axes).

    Returns
    -------
    results : list of BusRunResult
        One per axis, in the order of ``axes``; ``bus_frames`` and ``deadlines`` are the bus's.
    supervisor : AxesSupervisor
        Which axes the policy stopped (``stopped_by``).
    """
    clocks = [_clock_of(a.ecu) for a in axes]
    where = Embedded([a.ecu_node for a in axes], clocks, others, channel, filtered=filtered)
    run = run_drive(
        [a.host for a in axes], where, devices=[[a.dyno] for a in axes], on_fault=on_fault, log=log
    )
    return [_result(a, run) for a in axes], run.supervisor


def _clock_of(ecu: EcuNode) -> Callable[[], float]:
    """The ECU's time, t_k, s: its field ``t`` read by C callables, with no Python frame as a
    lambda would have (the lockstep reads it four times a period)."""
    return partial(_TIME_OF, ecu)


_TIME_OF = attrgetter("t")
