"""`drive run`: run the control loop for a scenario or a held speed, and report it.

Without a bus it runs the embedded default: the simulated ECU and dynamometer in this process,
on a python-can virtual bus, in lockstep. With ``-i``/``-c`` (or python-can's configuration)
it runs the host alone against whatever is on that bus: ``drive sim`` in another process, or a
real board, in real time.
"""

from __future__ import annotations

import csv
import os
import signal
import time
from collections.abc import Iterator
from contextlib import contextmanager, suppress
from dataclasses import replace
from pathlib import Path
from typing import Annotated, Any

import can
import typer

from can_protocol.inject import InjectionSpec, parse_injection
from can_protocol.realtime import realtime_process
from can_protocol.runner import run_realtime
from can_protocol.secoc import SecOC
from cli.busopts import (
    Bitrate,
    BusKwargs,
    Channel,
    DataBitrate,
    Fd,
    Interface,
    KeyFile,
    SpinUs,
    bus_given,
    bus_kwargs_or_fail,
    check_budget_or_fail,
    key_or_fail,
    open_bus_or_fail,
    spin_s_or_fail,
)
from cli.common import (
    BandwidthOpt,
    IMaxOpt,
    JsonOut,
    TuningOpt,
    bench_motor_from_option,
    fail,
    print_json,
    sample_period,
    stderr,
    tuned_controller_or_fail,
)
from cli.plots import plot_run
from drive.controller import DriveController
from drive.host import HostConfig, HostNode, HostReport
from drive.profile import Profile
from drive.trace import SIGNALS, Trace
from sim_backend.background import BackgroundConfig, BackgroundNode
from sim_backend.bus_run import run_lockstep
from sim_backend.closed_loop import BenchConfig
from sim_backend.dyno import DynoNode
from sim_backend.scenarios import PAPER_SCENARIOS, MetricKind, Scenario, load_scenario_file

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

Background = Annotated[
    float | None,
    typer.Option(
        "--background",
        metavar="PERCENT",
        help="Other devices on the bus at this load, percent (up to 30): standard ids outside"
        " the protocol and J1939-style extended frames, random payloads, seeded by --seed.",
    ),
]

BUS_ERRORS = (can.CanError, OSError)
"""What a failing bus raises: python-can's errors (bus-off, a send that fails) and the OS's
(the interface went away)."""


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


def resolve_scenario(name: str | None, speed_rpm: float | None, duration: float | None) -> Scenario:
    """The scenario of --scenario NAME|FILE or --speed RPM, with --duration applied."""
    if name is not None and speed_rpm is not None:
        fail("give either --scenario or --speed, not both")
    if duration is not None and not duration > 0:
        fail(f"--duration must be positive, got {duration}")
    if speed_rpm is not None:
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
    name = name or "load_step"
    if name in PAPER_SCENARIOS:
        sc = PAPER_SCENARIOS[name]
    elif Path(name).suffix == ".toml":
        try:
            sc = load_scenario_file(Path(name))
        except ValueError as exc:
            fail(str(exc))
    else:
        choices = ", ".join(PAPER_SCENARIOS)
        fail(f"unknown scenario {name!r}; choose from {choices} or a .toml file")
    return replace(sc, duration=duration) if duration is not None else sc


def write_trace_csv(trace: Trace, path: Path) -> None:
    """The host's signals per period: t, then the telemetry signals."""
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["t", *SIGNALS])
        cols = [trace.t, *(trace[s] for s in SIGNALS)]
        for row in zip(*cols, strict=True):
            w.writerow([f"{v:.6g}" for v in row])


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


def run_remote(
    host: HostNode,
    dyno: DynoNode | None,
    bus: can.BusABC,
    log: can.Listener | None,
    spin_s: float = 0.0,
) -> None:
    """Serve the host (and the bench's dynamometer) on a real-time bus until done.

    Ctrl-C asks the ECU to switch its power stage off and waits, briefly, for it to say so.
    ``spin_s`` is the runner's busy-wait window before each tick and each Feedback due (see
    ``run_realtime``).
    """
    nodes = [host] if dyno is None else [host, dyno]
    first = [] if dyno is None else dyno.start()
    monitor = log.on_message_received if log is not None else None
    try:
        # The host takes the lowest core, an ECU simulated on this machine the highest.
        with realtime_process(cpu=min(os.sched_getaffinity(0)), fifo_priority=None) as applied:
            stderr.print(f"real time: {', '.join(applied.values())}")
            run_realtime(
                bus,
                nodes,
                1e-3,
                lambda: host.done,
                first_frames=first,
                monitor=monitor,
                spin_s=spin_s,
                rx_period_s=host.config.T_s if spin_s else None,
            )
    except BUS_ERRORS:
        # The bus is failing: one best-effort DISABLE_VOLTAGE (the ECU's watchdog switches
        # the power stage off anyway when the commands stop), then let the caller report.
        for frame in host.stop_request():
            try:
                bus.send(can.Message(arbitration_id=frame[0], data=frame[1], is_extended_id=False))
            except BUS_ERRORS:
                break
        raise
    except KeyboardInterrupt:
        stderr.print("interrupted: switching the power stage off")
        host.abort()
        deadline = time.monotonic() + 0.5
        run_realtime(
            bus,
            [host],
            1e-3,
            lambda: host.done or time.monotonic() > deadline,
            monitor=monitor,
        )
        raise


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
        Path | None,
        typer.Option(
            "--out", help="Write raw frames, host trace, telemetry CSV and a plot to DIR."
        ),
    ] = None,
    json_out: JsonOut = False,
    seed: Annotated[int, typer.Option("--seed", help="Sensor-noise seed (embedded ECU).")] = 0,
    telemetry_decimation: Annotated[
        int, typer.Option("--telemetry-decimation", help="Telemetry every N periods (0: off).")
    ] = 10,
    node: Annotated[int, typer.Option("--node", help="Node id of the axis (1..15).")] = 1,
    peer_timeout: Annotated[
        float,
        typer.Option(
            "--peer-timeout",
            help="No Feedback (wall clock) or Status (ECU time) for this long: FEEDBACK_LOST, s.",
        ),
    ] = 0.05,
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
    spec = injection_from_option(inject)
    spin_s = spin_s_or_fail(spin_us)
    mf = bench_motor_from_option(motor)
    sc = resolve_scenario(scenario, speed, duration)
    T_s = sample_period(rate)
    cfg = tuned_controller_or_fail(controller, mf, T_s, tuning, bandwidth, i_max)
    if telemetry_decimation < 0:
        fail(f"--telemetry-decimation must be >= 0, got {telemetry_decimation}")
    if not 1 <= node <= 15:
        fail(f"--node must lie in 1..15, got {node}")
    telemetry_fps = 4.0 * rate / telemetry_decimation if telemetry_decimation else 0.0
    remote = bus_given(interface, channel)
    if remote and spec.active:
        fail("--inject acts on the embedded simulated ECU; on a bus, give it to `drive sim`")
    if remote and background is not None:
        fail("--background simulates the embedded ECU's bus; on a bus, give it to `drive sim`")
    others = background_from_option(background, seed, node)
    options = bus_kwargs_or_fail(bus_kwargs)
    key = key_or_fail(key_file)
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
        )
    if not peer_timeout > 0:
        fail(f"--peer-timeout must be positive, got {peer_timeout}")
    hc = HostConfig(
        node_id=node,
        T_s=T_s,
        telemetry_decimation=telemetry_decimation,
        feedback_timeout_s=peer_timeout,
        status_timeout_s=peer_timeout,
    )
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
    log = can.Logger(str(out / FRAMES_LOG)) if out is not None else None
    where = "embedded simulated ECU (lockstep)" if not remote else "the bus (real time)"
    stderr.print(f"running {sc.name} ({sc.description}) with {controller} on {where}")
    summary: dict[str, Any]
    injected: dict[str, Any] = {}
    extra: dict[str, Any] = {}
    try:
        with sigterm_as_interrupt():
            if not remote:
                bench = BenchConfig(T_s=T_s, inverter=mf.inverter, encoder=mf.encoder, seed=seed)
                res = run_lockstep(
                    sc,
                    cfg,
                    mf.motor,
                    bench,
                    host_config=hc,
                    log=log,
                    inject=spec,
                    others=[] if others is None else [others],
                    key=key,
                )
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
                bus = open_bus_or_fail(interface, channel, bitrate, fd, data_bitrate, options)
                try:
                    ctrl = DriveController(mf.motor, mf.encoder, mf.inverter, cfg, T_s)
                    secoc = None if key is None else SecOC(key)
                    host = HostNode(ctrl, sc.speed_ref_rpm.value, sc.duration, hc, secoc=secoc)
                    dn = DynoNode(sc.tau_load.value, T_s, node) if dyno else None
                    run_remote(host, dn, bus, log, spin_s)
                finally:
                    # A bus that already failed may fail to close too: reported below.
                    with suppress(*BUS_ERRORS):
                        bus.shutdown()
                assert host.recorder is not None
                report, trace, rx_rejected = host.report, host.recorder.build(), host.rx.rejected
                rx_foreign = host.rx.foreign
                missed = report.missed_deadlines
    except KeyboardInterrupt:
        fail("interrupted; the power stage was switched off")
    except BUS_ERRORS as exc:
        fail(f"{bus_error_line(exc)}; stopped, DISABLE_VOLTAGE requested")
    finally:
        if log is not None:
            log.stop()
    for warning in report.warnings:
        stderr.print(f"warning: {warning}")
    if report.refused is not None:  # nothing was energised: bad input, one line
        fail(f"refused to enable the drive: {report.refused}")
    metrics = sc.evaluate(trace) if len(trace) > 2 else {}
    if out is not None:
        write_trace_csv(trace, out / "trace.csv")
        if len(trace) > 2:
            plot_run(trace, f"{sc.name} / {controller}", out / "run.png")
        stderr.print(f"wrote {out}/{{{FRAMES_LOG}, trace.csv, run.png}}")
    summary = {
        "controller": controller,
        "scenario": sc.name,
        "periods": report.running_periods,
        "final_state": report.final_state.name if report.final_state is not None else None,
        "faults": report.faults,
        "host_fault": report.host_fault,
        "frames": {
            "sent": report.sent,
            "received": report.received,
            "rejected": rx_rejected,
            "foreign": rx_foreign,
        },
        "injected": injected,
        "missed_deadlines": missed,
        "coasted_periods": report.coasted_periods,
        "metrics": metrics,
        "bus_load_percent": load,
        "warnings": report.warnings,
        "startup": startup_times(report, t_command if remote else 0.0),
        "out_dir": str(out) if out is not None else None,
        **extra,
    }
    if json_out:
        print_json(summary)
        return
    for k, v in metrics.items():
        typer.echo(f"{k:>20}: {v}")
    typer.echo(f"{'final_state':>20}: {summary['final_state']}  faults: {report.faults or 'none'}")
    if report.host_fault is not None:
        typer.echo(f"{'host_fault':>20}: {report.host_fault}")
    if injected:
        typer.echo(f"{'injected':>20}: {injected}")
