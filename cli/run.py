"""`drive run`: run the control loop for a scenario or a held speed, and report it.

Without a bus it runs the embedded default: the simulated ECU and dynamometer in this process,
on a python-can virtual bus, in lockstep. With ``-i``/``-c`` (or python-can's configuration)
it runs the host alone against whatever is on that bus: ``drive sim`` in another process, or a
real board, in real time.
"""

from __future__ import annotations

import csv
import io
import math
import signal
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import replace
from pathlib import Path
from typing import Annotated, Any

import can
import typer

from can_protocol.inject import InjectionSpec, parse_injection
from cli import exitcodes
from cli.axes import AxisSpec, axes_or_fail
from cli.busopts import (
    Bitrate,
    BusKwargs,
    Channel,
    DataBitrate,
    Fd,
    Interface,
    KeyFile,
    SpinUs,
    bitrates_or_fail,
    bus_given,
    bus_kwargs_or_fail,
    check_budget_or_fail,
    key_or_fail,
    spin_s_or_fail,
)
from cli.common import (
    NODE,
    SEED,
    BandwidthOpt,
    IMaxOpt,
    JsonOut,
    NodeOpt,
    PeerTimeoutOpt,
    SeedOpt,
    TuningOpt,
    atomic_path,
    atomic_write_text,
    bench_motor_from_option,
    fail,
    in_range_or_fail,
    interrupted,
    out_dir_or_fail,
    path_option,
    periods_or_fail,
    print_json,
    sample_period,
    scenario_or_fail,
    stderr,
    tuned_controller_or_fail,
    write_failed,
)
from cli.plots import plot_run
from drive.axes import OnFault, faulted
from drive.host import HostConfig, HostReport
from drive.inputs import Range
from drive.profile import Profile
from drive.runtime.app import OnBus, build_host, run_drive
from drive.runtime.bus import BUS_ERRORS, BusOpenError
from drive.trace import SIGNALS, Trace
from sim_backend.background import BackgroundConfig, BackgroundNode
from sim_backend.bus_run import BusRunResult, make_nodes, run_axes, run_nodes
from sim_backend.closed_loop import BenchConfig
from sim_backend.dyno import DynoNode
from sim_backend.scenarios import SPEED_RPM, MetricKind, Scenario

FRAMES_LOG = "frames.log"
"""Raw frames of a run (candump -L format; any python-can log format converts from it)."""

Inject = Annotated[
    list[str] | None,
    typer.Option(
        "--inject",
        help="Fault injection KIND=VALUE (repeatable): loss, corrupt, garble, duplicate"
        " (probabilities), delay_us, jitter_us, stall_after_s, encoder_glitch, seed.",
    ),
]

PEER_TIMEOUT = Range(0.0, 10.0, "s", open_lo=True)
"""``--peer-timeout``."""

DECIMATION = Range(0, 1_000_000, integer=True)
"""``--telemetry-decimation`` (0: no telemetry)."""

Background = Annotated[
    float | None,
    typer.Option(
        "--background",
        metavar="PERCENT",
        help="Other devices on the bus at this load, percent (up to 30): standard ids outside"
        " the protocol and J1939-style extended frames, random payloads, seeded by --seed.",
    ),
]

AxisOpt = Annotated[
    list[str] | None,
    typer.Option(
        "--axis",
        metavar="NODE[:MOTOR.toml]",
        help="Drive this node (repeatable: several axes from one host, one bus), with its own"
        " motor file (default --motor). Replaces --node.",
    ),
]
AxesFile = Annotated[
    Path | None,
    typer.Option(
        "--axes",
        help="TOML file with an [axes] table, one [axes.NODE] per axis: motor, controller,"
        " scenario or speed_rpm, seed, inject (docs/axes.md).",
    ),
]
OnFaultOpt = Annotated[
    OnFault,
    typer.Option(
        "--on-fault",
        help="Several axes: a fault on one stops it; stop-all stops the others too (a rig),"
        " stop-axis lets them run on (a fleet test).",
    ),
]

OUTCOME_RANK = ("completed", "stopped", "unstable", "fault")
"""Outcomes from best to worst: the top level of a several-axes run reports the worst axis."""


def injection_from_option(specs: list[str] | None) -> InjectionSpec:
    """The ``--inject`` options, or exit 2 with one line naming the bad one."""
    try:
        return parse_injection(specs or [])
    except ValueError as exc:
        fail(str(exc))


def background_from_option(
    load_percent: float | None, seed: int, node: int, bitrate: int | None = None
) -> BackgroundNode | None:
    """The ``--background`` node, or exit 2 with one line for a load out of range."""
    if load_percent is None:
        return None
    try:
        config = BackgroundConfig(load_percent, bitrate or 1_000_000, seed, node)
    except ValueError as exc:
        fail(f"--background: {exc}")
    return BackgroundNode(config)


def bus_error_line(exc: BaseException) -> str:
    """One line for a bus failure: its type and its message, whitespace folded."""
    detail = " ".join(str(exc).split()) or "no detail"
    return f"CAN bus failed ({type(exc).__name__}: {detail})"


def resolve_scenario(
    name: str | None, speed_rpm: float | None, duration: float | None, T_s: float
) -> Scenario:
    """The scenario of --scenario NAME|FILE or --speed RPM, with --duration applied, and no
    longer than ``MAX_RUN_PERIODS`` periods of ``T_s``."""
    sc = _scenario(name, speed_rpm, duration)
    periods_or_fail(sc.duration, T_s)
    return sc


def _scenario(name: str | None, speed_rpm: float | None, duration: float | None) -> Scenario:
    if name is not None and speed_rpm is not None:
        fail("give either --scenario or --speed, not both")
    if duration is not None:
        in_range_or_fail("--duration", duration, Range(0.0, math.inf, "s", open_lo=True))
    if speed_rpm is not None:
        in_range_or_fail("--speed", speed_rpm, SPEED_RPM)
        length = duration or 1.0
        return Scenario(
            name="hold",
            description=f"hold {speed_rpm:g} r/min",
            duration=length,
            speed_ref_rpm=Profile.constant(speed_rpm),
            tau_load=Profile.constant(0.0),
            kind=MetricKind.RIPPLE,
            events=(min(0.1, 0.5 * length),),
        )
    sc = scenario_or_fail("load_step" if name is None else name)
    if duration is None:
        return sc
    if duration <= sc.events[0]:
        fail(f"--duration {duration:g} s ends before {sc.name}'s first event at {sc.events[0]:g} s")
    try:
        return replace(sc, duration=duration)
    except ValueError as exc:
        fail(f"--duration {duration:g}: {exc}")


def write_trace_csv(trace: Trace, path: Path) -> None:
    """The host's signals per period: t, then the telemetry signals (written atomically)."""
    f = io.StringIO(newline="")
    w = csv.writer(f)
    w.writerow(["t", *SIGNALS])
    cols = [trace.t, *(trace[s] for s in SIGNALS)]
    for row in zip(*cols, strict=True):
        w.writerow([f"{v:.6g}" for v in row])
    atomic_write_text(path, f.getvalue())


def outcome(report: HostReport, metrics: dict[str, Any]) -> str:
    """How a run ended: ``completed``, ``fault`` (the drive or the host faulted) or
    ``unstable`` (no fault, but the scenario's metrics say the loop did not hold)."""
    if faulted(report):
        return "fault"
    if metrics.get("stable") is False:
        return "unstable"
    return "completed"


@contextmanager
def sigterm_as_interrupt() -> Iterator[None]:
    """Treat SIGTERM like Ctrl-C, so that both stop the drive in order."""

    def handler(signum: int, frame: object) -> None:
        raise KeyboardInterrupt

    old = signal.signal(signal.SIGTERM, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, old)


def startup_times(report: HostReport, origin: float) -> dict[str, float | None]:
    """When the first Feedback came and the ECU's identity was checked, s after ``origin``
    (the command's start on a bus, after Python's imports; ECU time 0 in lockstep)."""
    return {
        "first_feedback_s": None
        if report.first_feedback_at is None
        else report.first_feedback_at - origin,
        "identity_s": None if report.identity_at is None else report.identity_at - origin,
    }


def run(
    controller: Annotated[
        str,
        typer.Option(
            "--controller", help="baseline, improved (rule-based), baseline_paper, improved_paper."
        ),
    ] = "improved",
    scenario: Annotated[
        str | None, typer.Option("--scenario", help="A paper scenario's name or a TOML file.")
    ] = None,
    speed: Annotated[
        float | None,
        typer.Option("--speed", help="Hold this speed, r/min (instead of a scenario)."),
    ] = None,
    duration: Annotated[float | None, typer.Option("--duration", help="Run time, s.")] = None,
    rate: Annotated[float, typer.Option("--rate", help="Control rate, Hz.")] = 10_000.0,
    motor: Annotated[Path | None, typer.Option("--motor", help="Motor file (TOML).")] = None,
    out: Annotated[
        str | None,
        typer.Option(
            "--out", help="Write raw frames, host trace, telemetry CSV and a plot to DIR."
        ),
    ] = None,
    json_out: JsonOut = False,
    seed: SeedOpt = 0,
    telemetry_decimation: Annotated[
        int, typer.Option("--telemetry-decimation", help="Telemetry every N periods (0: off).")
    ] = 10,
    node: NodeOpt = 1,
    axis: AxisOpt = None,
    axes_file: AxesFile = None,
    on_fault: OnFaultOpt = OnFault.STOP_ALL,
    peer_timeout: PeerTimeoutOpt = 0.05,
    dyno: Annotated[
        bool,
        typer.Option("--dyno/--no-dyno", help="On a bus: command the bench's load profile too."),
    ] = False,
    inject: Inject = None,
    background: Background = None,
    key_file: KeyFile = None,
    interface: Interface = None,
    channel: Channel = None,
    bitrate: Bitrate = None,
    fd: Fd = False,
    data_bitrate: DataBitrate = None,
    bus_kwargs: BusKwargs = None,
    spin_us: SpinUs = 0.0,
    tuning: TuningOpt = None,
    bandwidth: BandwidthOpt = None,
    i_max: IMaxOpt = None,
) -> None:
    """Run the control loop for a scenario and report its metrics.

    With no bus given, against the embedded simulated ECU on a virtual bus, in lockstep.
    """
    t_command = time.monotonic()  # the origin of the start-up times on a bus
    # Every option and file is checked before anything is opened or energised.
    spec = injection_from_option(inject)
    spin_s = spin_s_or_fail(spin_us)
    mf = bench_motor_from_option(motor)
    T_s = sample_period(rate)
    sc = resolve_scenario(scenario, speed, duration, T_s)
    cfg = tuned_controller_or_fail(controller, mf, T_s, tuning, bandwidth, i_max)
    in_range_or_fail("--telemetry-decimation", telemetry_decimation, DECIMATION)
    in_range_or_fail("--node", node, NODE)
    in_range_or_fail("--peer-timeout", peer_timeout, PEER_TIMEOUT)
    in_range_or_fail("--seed", seed, SEED)
    bitrates_or_fail(bitrate, data_bitrate)
    telemetry_fps = 4.0 * rate / telemetry_decimation if telemetry_decimation else 0.0
    remote = bus_given(interface, channel)
    if remote and spec.active:
        fail("--inject acts on the embedded simulated ECU; on a bus, give it to `drive sim`")
    if remote and background is not None:
        fail("--background simulates the embedded ECU's bus; on a bus, give it to `drive sim`")
    options = bus_kwargs_or_fail(bus_kwargs)
    key = key_or_fail(key_file)
    axes = axes_or_fail(
        axis,
        path_option("--axes", str(axes_file)) if axes_file is not None else None,
        motor=motor,
        controller=controller,
        scenario=scenario,
        speed_rpm=speed,
        seed=seed,
        inject=inject,
    )
    if axes and node != 1:
        fail("give --node for one axis, or --axis/--axes for several, not both")
    others = background_from_option(background, seed, axes[0].node if axes else node)
    load = None
    if remote:
        load = check_budget_or_fail(
            interface,
            channel,
            bitrate,
            fd,
            data_bitrate,
            rate,
            telemetry_fps,
            options,
            authenticated=key is not None,
            nodes=max(1, len(axes)),
        )
    hc = HostConfig(
        node_id=node,
        T_s=T_s,
        telemetry_decimation=telemetry_decimation,
        feedback_timeout_s=peer_timeout,
        status_timeout_s=peer_timeout,
    )
    if axes:
        run_several(
            axes,
            hc,
            duration,
            (tuning, bandwidth, i_max),
            on_fault=on_fault,
            dyno=dyno,
            others=others,
            key=key,
            bus=OnBus(interface, channel, bitrate, fd, data_bitrate, options, spin_s)
            if remote
            else None,
            out=out,
            json_out=json_out,
            load=load,
            t_command=t_command,
        )
        return
    try:  # e.g. a motor and a rate for which the ECU's encoder check is ambiguous
        if remote:
            dn = DynoNode(sc.tau_load.value, T_s, node) if dyno else None
            host = build_host(
                mf.motor,
                mf.encoder,
                mf.inverter,
                cfg,
                T_s,
                sc.speed_ref_rpm.value,
                sc.duration,
                hc,
                key,
            )
        else:
            bench = BenchConfig(T_s=T_s, inverter=mf.inverter, encoder=mf.encoder, seed=seed)
            nodes = make_nodes(sc, cfg, mf.motor, bench, hc, spec, key=key)
    except ValueError as exc:
        fail(f"cannot {'control' if remote else 'simulate'} this drive: {exc}")
    out_dir = out_dir_or_fail("--out", path_option("--out", out))
    where = "embedded simulated ECU (lockstep)" if not remote else "the bus (real time)"
    stderr.print(f"running {sc.name} ({sc.description}) with {controller} on {where}")
    injected: dict[str, Any] = {}
    extra: dict[str, Any] = {}
    with frames_log(out_dir) as log:
        try:
            with sigterm_as_interrupt():
                if not remote:
                    res = run_nodes(nodes, log=log, others=[] if others is None else [others])
                    report, trace, rx_rejected = res.host, res.trace, res.frames.rejected
                    rx_foreign = res.frames.foreign
                    missed = res.missed_deadlines
                    injected = res.injected if spec.active else {}
                    extra = {
                        "ecu": {
                            "state": res.ecu_state,
                            "fault": res.ecu_fault,
                            "rejected": res.ecu_rejected,
                            "foreign": res.ecu_foreign,
                            "late_commands": res.late_commands,
                        },
                        "injected_by_direction": res.injected_by_direction,
                    }
                    if others is not None:
                        extra["background"] = {"load_percent": background, "frames": others.sent}
                else:
                    on_bus = OnBus(interface, channel, bitrate, fd, data_bitrate, options, spin_s)
                    devices = [[] if dn is None else [dn]]
                    run_drive([host], on_bus, devices=devices, log=log, say=stderr.print)
                    assert host.recorder is not None
                    report, trace = host.report, host.recorder.build()
                    rx_rejected, missed = host.rx.rejected, host.report.missed_deadlines
                    rx_foreign = host.rx.foreign
        except KeyboardInterrupt:
            ecu_state = nodes.ecu.state if not remote else host.ecu_state
            said = ecu_state.name if ecu_state is not None else "nothing"
            interrupted(f"DISABLE_VOLTAGE sent; the ECU reports {said}")
        except BusOpenError as exc:
            fail(str(exc))
        except BUS_ERRORS as exc:
            fail(f"{bus_error_line(exc)}; stopped, DISABLE_VOLTAGE requested")
    for warning in report.warnings:
        stderr.print(f"warning: {warning}")
    if report.refused is not None:  # nothing was energised: bad input, one line
        fail(f"refused to enable the drive: {report.refused}")
    metrics = sc.evaluate(trace) if len(trace) > 2 else {}
    ended = outcome(report, metrics)
    if out_dir is not None:
        write_outputs(out_dir, trace, f"{sc.name} / {controller}")
    summary = {
        **run_summary(
            controller, sc, report, ended, (rx_rejected, rx_foreign), injected, missed, metrics
        ),
        "bus_load_percent": load,
        "warnings": report.warnings,
        "startup": startup_times(report, t_command if remote else 0.0),
        "out_dir": str(out_dir) if out_dir is not None else None,
        **extra,
    }
    report_run(summary, json_out)
    if ended != "completed":
        raise typer.Exit(exitcodes.FAULT)


def run_summary(
    controller: str,
    sc: Scenario,
    report: HostReport,
    ended: str,
    rx: tuple[dict[str, int], dict[str, int]],
    injected: dict[str, int],
    missed: int,
    metrics: dict[str, Any],
) -> dict[str, Any]:
    """The summary of one axis (design.md's keys, ``controller`` to ``metrics``); ``rx`` is
    the host's rejected and foreign frame counts."""
    return {
        "controller": controller,
        "scenario": sc.name,
        "outcome": ended,
        "periods": report.running_periods,
        "final_state": report.final_state.name if report.final_state is not None else None,
        "faults": report.faults,
        "host_fault": report.host_fault,
        "frames": {
            "sent": report.sent,
            "received": report.received,
            "rejected": rx[0],
            "foreign": rx[1],
        },
        "injected": injected,
        "missed_deadlines": missed,
        "coasted_periods": report.coasted_periods,
        "metrics": metrics,
    }


def report_run(summary: dict[str, Any], json_out: bool) -> None:
    """The summary as one JSON object, or as lines for a terminal."""
    if json_out:
        print_json(summary)
        return
    for k, v in summary["metrics"].items():
        typer.echo(f"{k:>20}: {v}")
    typer.echo(
        f"{'final_state':>20}: {summary['final_state']}  faults: {summary['faults'] or 'none'}"
    )
    if summary["host_fault"] is not None:
        typer.echo(f"{'host_fault':>20}: {summary['host_fault']}")
    if summary["injected"]:
        typer.echo(f"{'injected':>20}: {summary['injected']}")
    typer.echo(f"{'outcome':>20}: {summary['outcome']}")
    for axis in summary.get("axes", []):
        stopped = f", stopped by node {axis['stopped_by']}" if axis["stopped_by"] else ""
        typer.echo(
            f"{'node ' + str(axis['node']):>20}: {axis['outcome']}{stopped}, {axis['final_state']},"
            f" faults: {axis['faults'] or 'none'}"
        )


@contextmanager
def frames_log(out_dir: Path | None) -> Iterator[can.Listener | None]:
    """The raw frames of the run to ``out_dir/frames.log`` (atomically, kept when the run is
    interrupted or fails: they show how it ended), or None without ``--out``."""
    if out_dir is None:
        yield None
        return
    path = out_dir / FRAMES_LOG
    try:
        with atomic_path(path, keep_on_error=True) as tmp:
            log = can.Logger(str(tmp))
            try:
                yield log
            finally:
                log.stop()
    except OSError as exc:
        write_failed(path, exc)


def write_outputs(out_dir: Path, trace: Trace, title: str, with_log: bool = True) -> None:
    """``trace.csv`` and ``run.png`` into ``out_dir``, each atomically, or exit 2 (``with_log``:
    the frames log is there too, says the message)."""
    path = out_dir / "trace.csv"
    try:
        write_trace_csv(trace, path)
        if len(trace) > 2:
            path = out_dir / "run.png"
            with atomic_path(path) as tmp:
                plot_run(trace, title, tmp)
    except OSError as exc:
        write_failed(path, exc)
    log = f"{FRAMES_LOG}, " if with_log else ""
    stderr.print(f"wrote {out_dir}/{{{log}trace.csv, run.png}}")


def run_several(
    axes: list[AxisSpec],
    hc: HostConfig,
    duration: float | None,
    tune: tuple[Path | None, list[str] | None, float | None],
    *,
    on_fault: OnFault,
    dyno: bool,
    others: BackgroundNode | None,
    key: bytes | None,
    bus: OnBus | None,
    out: str | None,
    json_out: bool,
    load: float | None,
    t_command: float,
) -> None:
    """`drive run` with several axes: every input checked, then one loop serving them all,
    on the embedded bus (lockstep) or on ``bus`` (real time); the summary of the worst axis
    at the top, with ``"axes"``, one entry per axis."""
    T_s = hc.T_s
    plans = []
    for a in axes:
        mf = bench_motor_from_option(a.motor)
        sc = resolve_scenario(a.scenario, a.speed_rpm, duration, T_s)
        cfg = tuned_controller_or_fail(a.controller, mf, T_s, *tune)
        spec = injection_from_option(a.inject)
        if bus is not None and spec.active:
            fail("--inject acts on the embedded simulated ECU; on a bus, give it to `drive sim`")
        plans.append((a, mf, sc, cfg, spec, replace(hc, node_id=a.node)))
    try:
        if bus is None:
            stacks = [
                make_nodes(
                    sc,
                    cfg,
                    mf.motor,
                    BenchConfig(T_s=T_s, inverter=mf.inverter, encoder=mf.encoder, seed=a.seed),
                    ahc,
                    spec,
                    key=key,
                )
                for a, mf, sc, cfg, spec, ahc in plans
            ]
            hosts = [st.host for st in stacks]
        else:
            hosts = [
                build_host(
                    mf.motor,
                    mf.encoder,
                    mf.inverter,
                    cfg,
                    T_s,
                    sc.speed_ref_rpm.value,
                    sc.duration,
                    ahc,
                    key,
                )
                for a, mf, sc, cfg, spec, ahc in plans
            ]
            dynos = [
                [DynoNode(sc.tau_load.value, T_s, a.node)] if dyno else [] for a, _, sc, *_ in plans
            ]
    except ValueError as exc:
        fail(f"cannot {'control' if bus is not None else 'simulate'} this drive: {exc}")
    out_dir = out_dir_or_fail("--out", path_option("--out", out))
    where = "embedded simulated ECUs (lockstep)" if bus is None else "the bus (real time)"
    stderr.print(
        f"running {len(axes)} axes (nodes {', '.join(str(a.node) for a in axes)}) on {where}"
    )
    results: list[BusRunResult] = []
    with frames_log(out_dir) as log:
        try:
            with sigterm_as_interrupt():
                if bus is None:
                    results, supervisor = run_axes(
                        stacks,
                        on_fault=on_fault,
                        log=log,
                        others=[] if others is None else [others],
                    )
                else:
                    supervisor = run_drive(
                        hosts, bus, devices=dynos, on_fault=on_fault, log=log, say=stderr.print
                    ).supervisor
        except KeyboardInterrupt:
            said = [
                f"{h.config.node_id}: {h.ecu_state.name if h.ecu_state is not None else 'nothing'}"
                for h in hosts
            ]
            interrupted(f"DISABLE_VOLTAGE sent; the ECUs report {', '.join(said)}")
        except BusOpenError as exc:
            fail(str(exc))
        except BUS_ERRORS as exc:
            fail(f"{bus_error_line(exc)}; stopped, DISABLE_VOLTAGE requested")
    entries = []
    for i, ((a, _, sc, _, spec, _), host) in enumerate(zip(plans, hosts, strict=True)):
        report = host.report
        for warning in report.warnings:
            stderr.print(f"warning: node {a.node}: {warning}")
        if report.refused is not None:
            fail(f"refused to enable the drive of node {a.node}: {report.refused}")
        if bus is None:
            res = results[i]
            trace, missed, rx = res.trace, res.missed_deadlines, res.frames
            counts = (rx.rejected, rx.foreign)
            injected = res.injected if spec.active else {}
            extra = {"ecu": {"state": res.ecu_state, "fault": res.ecu_fault}}
        else:
            assert host.recorder is not None
            trace, missed = host.recorder.build(), report.missed_deadlines
            counts = (dict(host.rx.rejected), dict(host.rx.foreign))
            injected, extra = {}, {}
        metrics = sc.evaluate(trace) if len(trace) > 2 else {}
        ended = outcome(report, metrics)
        stopped_by = supervisor.stopped_by[i]
        if ended == "completed" and stopped_by is not None:
            ended = "stopped"
        if out_dir is not None:
            try:
                (out_dir / f"node{a.node}").mkdir(exist_ok=True)
            except OSError as exc:
                write_failed(out_dir / f"node{a.node}", exc)
            title = f"node {a.node}: {sc.name} / {a.controller}"
            write_outputs(out_dir / f"node{a.node}", trace, title, with_log=False)
        entries.append(
            {
                "node": a.node,
                **run_summary(a.controller, sc, report, ended, counts, injected, missed, metrics),
                "warnings": report.warnings,
                "stopped_by": stopped_by,
                "startup": startup_times(report, t_command if bus is not None else 0.0),
                **extra,
            }
        )
    worst = max(entries, key=lambda e: OUTCOME_RANK.index(e["outcome"]))
    summary = {
        **{k: v for k, v in worst.items() if k not in ("stopped_by",)},
        "bus_load_percent": load,
        "on_fault": on_fault.value,
        "out_dir": str(out_dir) if out_dir is not None else None,
        "axes": entries,
    }
    report_run(summary, json_out)
    if worst["outcome"] != "completed":
        raise typer.Exit(exitcodes.FAULT)
