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
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Annotated, Any

import can
import typer

from can_protocol import Placement
from can_protocol.config import SETPOINT_RATE_MAX_HZ, SETPOINT_RATE_MIN_HZ
from can_protocol.errors import DriveFault
from cli.axes import AxisPlacement, AxisSpec, axes_or_fail
from cli.busopts import (
    NO_BUS,
    AxisRate,
    BusOptions,
    KeyFile,
    bitrates_or_fail,
    bus_error_line,
    channel_or_fail,
    check_axes_budget_or_fail,
    exits_safely,
    key_or_fail,
    spin_s_or_fail,
    with_bus_options,
)
from cli.common import (
    NODE,
    SEED,
    BandwidthOpt,
    HostRateOpt,
    IMaxOpt,
    JsonOut,
    NodeOpt,
    PeerTimeoutOpt,
    PlacementOpt,
    SeedOpt,
    ThermalMode,
    ThermalOpt,
    TuningOpt,
    atomic_path,
    atomic_write_text,
    bench_motor_from_option,
    fail,
    host_config,
    in_range_or_fail,
    motor_name,
    out_dir_or_fail,
    path_option,
    periods_or_fail,
    print_json,
    reading,
    sample_period,
    scenario_or_fail,
    stderr,
    tuned_controller_or_fail,
    write_failed,
)
from cli.moves import (
    AMaxOpt,
    FollowingErrorOpt,
    FollowingErrorRpmOpt,
    JMaxOpt,
    LoadStepOpt,
    Mode,
    ModeOpt,
    MoveOptions,
    MoveTurnsOpt,
    TorqueOpt,
    VMaxOpt,
    file_torque_or_fail,
    mode_summary,
    move_scenario_or_fail,
    speed_within_motor_or_fail,
    torque_scenario_or_fail,
    velocity_scenario_or_fail,
)
from cli.plots import Setting, plot_run
from cli.runview import FramesLog, watched
from drive.api import bus_host, run_drive
from drive.control import RPM_PER_RAD_S, ControllerConfig, Scheme, over_board, resolve
from drive.files import MotorFile, Profile, Range
from drive.host import (
    DIGITS,
    POSITION_DIGITS,
    AxesSupervisor,
    HostConfig,
    HostNode,
    HostReport,
    OnFault,
    Refusal,
    Trace,
    faulted,
    group_sizes,
)
from drive.runtime import (
    BusConfig,
    Dropped,
    LoopTiming,
    OnBus,
    resolve_config,
    unique_virtual_channel,
)
from sim_backend.background import BackgroundConfig, BackgroundNode
from sim_backend.dyno import DynoNode
from sim_backend.experiments import (
    SPEED_RPM,
    BenchConfig,
    BusRunResult,
    MetricKind,
    Scenario,
    StackNodes,
    make_nodes,
    run_axes,
    run_nodes,
)
from sim_backend.inject import InjectionSpec, parse_injection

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
        fail(f"--inject {exc}")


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


def run_scenario(
    move: MoveOptions,
    scenario: str | None,
    speed_rpm: float | None,
    duration: float | None,
    T_s: float,
    mf: MotorFile,
    cfg: ControllerConfig,
) -> Scenario:
    """The scenario of a run's (or an axis's) options: a velocity mode's
    (``resolve_scenario``, ramped by ``velocity_scenario_or_fail``), a position mode's move,
    checked against the motor (``move_scenario_or_fail``), or a torque mode's step
    (``torque_scenario_or_fail``)."""
    step = torque_scenario_or_fail(move, scenario, speed_rpm, mf, cfg, duration)
    if step is not None:
        periods_or_fail(step.duration, T_s)
        return step
    if move.mode is Mode.POSITION and speed_rpm is not None:
        fail("--mode position runs a move, not --speed")
    named = None
    if move.mode is Mode.VELOCITY or scenario is not None:
        named = resolve_scenario(scenario, speed_rpm, duration, T_s)
    sc = move_scenario_or_fail(move, named, mf, cfg, duration)
    if sc is None:  # velocity mode: the one named (a torque file's kind sets it), or its ramp
        assert named is not None
        if named.torque is not None:
            sc = file_torque_or_fail(move, named, mf, cfg)
        else:
            sc = velocity_scenario_or_fail(move, named, speed_rpm, mf, cfg, duration)
            speed_within_motor_or_fail(sc, mf)
    periods_or_fail(sc.duration, T_s)
    return sc


def load_source_or_fail(sc: Scenario, remote: bool, dyno: bool, where: str = "") -> None:
    """Refuse a scenario that loads the shaft on a bus where nothing would apply the load:
    its metrics (a dip, a recovery) would describe a load that never came. The embedded
    bench always has its dynamometer; on a bus, ``--dyno`` commands the bench's."""
    peak = max(abs(v) for v in sc.tau_load.values)
    if remote and not dyno and peak > 0.0:
        fail(
            f"{where}scenario {sc.name} applies a load torque of up to {peak:g} N m, and nothing"
            " on the bus would apply it: add --dyno to command the bench's dynamometer"
            " (`drive sim` has one), or run a scenario without load"
        )


def write_trace_csv(trace: Trace, path: Path) -> None:
    """The host's signals per period, ``Trace.columns`` (written atomically); an empty cell
    where a period has no value (a column of another mode)."""
    f = io.StringIO(newline="")
    w = csv.writer(f)
    cols = trace.columns()
    w.writerow(cols)
    formats = [f"{{:.{POSITION_DIGITS.get(name, DIGITS)}g}}".format for name in cols]
    for row in zip(*cols.values(), strict=True):
        w.writerow(["" if math.isnan(v) else f(v) for f, v in zip(formats, row, strict=True)])
    atomic_write_text(path, f.getvalue())


def refusal_line(report: HostReport, drive: str, bus: OnBus | None) -> str:
    """The host's refusal to enable ``drive`` in one line, naming ``--key`` first when a mixed
    SecOC configuration is the cause; when no ECU answered, the bus it listened on and what to
    check."""
    if report.refusal is Refusal.NO_ECU:
        return no_ecu_line(bus, str(report.refused))
    line = f"refused to enable {drive}: {report.refused}"
    return f"--key: {line}" if report.refusal is Refusal.KEY else line


def no_ecu_line(bus: OnBus | None, detail: str) -> str:
    """Nothing answered on ``bus``: the bus listened on, ``detail`` (what did not come), and
    what to check, in one line."""
    return (
        f"no ECU answered on {bus_name(bus)} ({detail}): is `drive sim` or the board running,"
        " on the same interface, channel, port and bitrate, with that node id?"
    )


def bus_name(bus: OnBus | None) -> str:
    """The bus as a user named it (python-can's configuration filling in the rest): interface,
    channel, and the port and bitrate when set."""
    if bus is None:
        return "the embedded virtual bus"
    cfg = resolve_config(bus.config)  # resolved once already: it opened
    name = f"{cfg.get('interface')} channel {cfg.get('channel')}"
    if "port" in bus.config.options:
        name += f" port {bus.config.options['port']}"
    if cfg.get("bitrate"):
        name += f" at {cfg['bitrate']} bit/s"
    return name


def outcome(report: HostReport, metrics: dict[str, Any]) -> str:
    """How a run ended: ``completed``, ``fault`` (the drive or the host faulted) or
    ``unstable`` (no fault, but the scenario's metrics say the loop did not hold)."""
    if faulted(report):
        return "fault"
    if metrics.get("stable") is False:
        return "unstable"
    return "completed"


def ended_badly(summary: dict[str, Any]) -> DriveFault:
    """The error a run that did not complete ends with (exit 3): how it ended, and the
    faults of its report, in one line."""
    faults = ", ".join(summary.get("faults") or [])
    detail = summary.get("host_fault") or faults
    return DriveFault(f"the run ended {summary['outcome']}" + (f": {detail}" if detail else ""))


def startup_times(report: HostReport, origin: float) -> dict[str, float | None]:
    """When the first Feedback came and the ECU's identity was checked, s after ``origin``
    (the command's start on a bus, after Python's imports; ECU time 0 in lockstep)."""
    return {
        "first_feedback_s": None
        if report.first_feedback_at is None
        else report.first_feedback_at - origin,
        "identity_s": None if report.identity_at is None else report.identity_at - origin,
    }


@with_bus_options(realtime=True)
def run(
    controller: Annotated[
        str,
        typer.Option(
            "--controller",
            help="baseline, improved, baseline_2dof, baseline_robust (rule-based), baseline_paper,"
            " improved_paper.",
        ),
    ] = "improved",
    scenario: Annotated[
        str | None, typer.Option("--scenario", help="A paper scenario's name or a TOML file.")
    ] = None,
    speed: Annotated[
        float | None,
        typer.Option(
            "--speed",
            help="Hold this speed, r/min (instead of a scenario); --a-max-rpm-s: ramp to it.",
        ),
    ] = None,
    duration: Annotated[float | None, typer.Option("--duration", help="Run time, s.")] = None,
    rate: Annotated[float, typer.Option("--rate", help="Control rate, Hz.")] = 10_000.0,
    motor: Annotated[Path | None, typer.Option("--motor", help="Motor file (TOML).")] = None,
    out: Annotated[
        str | None,
        typer.Option(
            "--out",
            help="Write DIR/frames.log (raw frames), DIR/trace.csv (host trace) and DIR/run.png.",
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
    bus: BusOptions = NO_BUS,
    tuning: TuningOpt = None,
    bandwidth: BandwidthOpt = None,
    i_max: IMaxOpt = None,
    thermal: ThermalOpt = ThermalMode.OFF,
    mode: ModeOpt = Mode.VELOCITY,
    move_turns: MoveTurnsOpt = None,
    v_max_rpm: VMaxOpt = None,
    a_max_rpm_s: AMaxOpt = None,
    j_max_rpm_s2: JMaxOpt = None,
    following_error_max_turns: FollowingErrorOpt = None,
    torque_nm: TorqueOpt = None,
    load_step_nm: LoadStepOpt = None,
    following_error_max_rpm: FollowingErrorRpmOpt = None,
    quiet: Annotated[
        bool,
        typer.Option(
            "--quiet", "-q", help="No progress display (off anyway when stderr is no terminal)."
        ),
    ] = False,
    placement: PlacementOpt = Placement.HOST,
    host_rate: HostRateOpt = None,
) -> None:
    """Run the control loop for a scenario and report its metrics.

    With no bus given, against the embedded simulated ECU on a virtual bus, in lockstep.
    """
    t_command = time.monotonic()  # the origin of the start-up times on a bus
    plan = plan_run(
        controller=controller,
        scenario=scenario,
        speed=speed,
        duration=duration,
        rate=rate,
        motor=motor,
        seed=seed,
        telemetry_decimation=telemetry_decimation,
        node=node,
        axis=axis,
        axes_file=axes_file,
        peer_timeout=peer_timeout,
        inject=inject,
        background=background,
        key_file=key_file,
        bus=bus,
        tune=(tuning, bandwidth, i_max, thermal),
        dyno=dyno,
        quiet=quiet,
        placement=(placement, host_rate),
        move=MoveOptions(
            mode,
            turns=move_turns,
            v_max_rpm=v_max_rpm,
            a_max_rpm_s=a_max_rpm_s,
            j_max_rpm_s2=j_max_rpm_s2,
            following_error_max_turns=following_error_max_turns,
            torque_nm=torque_nm,
            load_step_nm=load_step_nm,
            following_error_max_rpm=following_error_max_rpm,
        ),
    )
    if plan.axes:
        run_several(
            plan,
            duration,
            (tuning, bandwidth, i_max, thermal),
            on_fault=on_fault,
            dyno=dyno,
            out=out,
            json_out=json_out,
            t_command=t_command,
        )
        return
    stack = build_one(plan, dyno)
    out_dir = out_dir_or_fail("--out", path_option("--out", out))
    where = "embedded simulated ECU (lockstep)" if plan.bus is None else "the bus (real time)"
    stderr.print(
        f"running {plan.scenario.name} ({plan.scenario.description}) with {controller} on {where}"
    )
    inverter = plan.motor_file.inverter
    if not plan.motor_file.t_dead_given:  # say which dead time the drive compensates
        stderr.print(
            f"dead time {inverter.t_dead * 1e6:g} us assumed for u_dc = {inverter.u_dc:g} V"
        )
    ran = execute_one(plan, stack, out_dir)
    for warning in ran.report.warnings:
        stderr.print(f"warning: {warning}")
    if ran.report.refused is not None:  # nothing was energised: bad input, one line
        fail(refusal_line(ran.report, "the drive", plan.bus))
    metrics = plan.scenario.evaluate(ran.trace) if len(ran.trace) > 2 else {}
    ended = outcome(ran.report, metrics)
    if out_dir is not None:
        write_outputs(out_dir, ran.trace, f"{plan.scenario.name} / {controller}", plan)
    summary = {
        **run_summary(
            controller,
            plan.scenario,
            ran.report,
            ended,
            (ran.rejected, ran.foreign),
            ran.injected,
            ran.missed,
            metrics,
        ),
        "bus_load_percent": plan.bus_load_percent,
        "warnings": ran.report.warnings,
        "dead_time": {"t_dead_s": inverter.t_dead, "assumed": not plan.motor_file.t_dead_given},
        "startup": startup_times(ran.report, t_command if plan.bus is not None else 0.0),
        "out_dir": str(out_dir) if out_dir is not None else None,
        **ran.extra,
    }
    summary.update(mode_summary(plan.scenario, ran.trace))
    report_run(summary, json_out, plan.host_config.T_s)
    if ended != "completed":
        raise ended_badly(summary)


@dataclass(frozen=True, kw_only=True)
class RunPlan:
    """Every input of a `drive run`, checked: nothing is opened or energised yet.

    Attributes
    ----------
    controller : str
        The controller's name (``--controller``).
    scenario : Scenario
        What to run (``--scenario`` or ``--speed``, with ``--duration``).
    motor_file : MotorFile
        The motor, encoder and inverter (``--motor``).
    controller_config : ControllerConfig
        The controller, tuned (``--tuning``, ``--bandwidth``, ``--i-max``).
    injection : InjectionSpec
        The embedded ECU's fault injection (``--inject``).
    host_config : HostConfig
        The host's node id, period, telemetry and timeouts.
    axes : list of AxisSpec
        The axes of ``--axis``/``--axes``; empty for one axis (the other fields).
    background_node : BackgroundNode or None
        The embedded bus's other devices (``--background``).
    background_percent : float or None
        Their load, percent.
    key : bytes or None
        The SecOC key (``--key``).
    bus : OnBus or None
        The bus to run on in real time, or None for the embedded simulated ECU.
    bus_load_percent : float or None
        The planned bus load of a bitrate-limited bus, percent.
    seed : int
        The embedded bench's seed.
    channel : str
        The bus's channel, as the frames log names it (embedded: the virtual bus's).
    quiet : bool
        No progress display.
    motor_name : str
        The motor as the figures name it (``motor_name``).
    """

    controller: str
    scenario: Scenario
    motor_file: MotorFile
    controller_config: ControllerConfig
    injection: InjectionSpec
    host_config: HostConfig
    axes: list[AxisSpec]
    background_node: BackgroundNode | None
    background_percent: float | None
    key: bytes | None
    bus: OnBus | None
    bus_load_percent: float | None
    seed: int
    channel: str
    quiet: bool
    motor_name: str = "Table 1 motor"

    def setting(self) -> Setting:
        """What the run's figure says about it: motor, rate and bus."""
        if self.bus is None:
            where = "embedded virtual bus (lockstep)"
        else:
            interface = self.bus.config.interface
            where = f"{interface or 'python-can default'} {self.channel} (real time)"
        u_dc = self.motor_file.inverter.u_dc
        return Setting(self.motor_name, u_dc, 1.0 / self.host_config.T_s, where)

    def load_estimate(self, trace: Trace) -> Any:
        """The host's load torque estimate over the run, N m, as TelemetryObserver carries it
        (from the ESO's f_hat); None for the PI, which has none."""
        if self.controller_config.scheme is not Scheme.IMPROVED:
            return None
        w_m = trace["speed_rpm"] / RPM_PER_RAD_S
        return self.motor_file.motor.load_torque(trace["f_hat"], w_m)


def plan_run(
    *,
    controller: str,
    scenario: str | None,
    speed: float | None,
    duration: float | None,
    rate: float,
    motor: Path | None,
    seed: int,
    telemetry_decimation: int,
    node: int,
    axis: list[str] | None,
    axes_file: Path | None,
    peer_timeout: float,
    inject: list[str] | None,
    background: float | None,
    key_file: Path | None,
    bus: BusOptions,
    tune: tuple[Path | None, list[str] | None, float | None, ThermalMode],
    dyno: bool,
    quiet: bool,
    placement: tuple[Placement, float | None] = (Placement.HOST, None),
    move: MoveOptions = MoveOptions(),  # noqa: B008 - frozen, shared safely
) -> RunPlan:
    """Check every option and file of `drive run`, before anything is opened or energised;
    exit 2 with one line for the first bad one."""
    spec = injection_from_option(inject)
    spin_s = spin_s_or_fail(bus.spin_us)
    mf = bench_motor_from_option(motor)
    T_s = sample_period(rate)
    cfg = tuned_controller_or_fail(controller, mf, T_s, *tune)
    sc = run_scenario(move, scenario, speed, duration, T_s, mf, cfg)
    in_range_or_fail("--telemetry-decimation", telemetry_decimation, DECIMATION)
    in_range_or_fail("--node", node, NODE)
    in_range_or_fail("--peer-timeout", peer_timeout, PEER_TIMEOUT)
    in_range_or_fail("--seed", seed, SEED)
    bitrates_or_fail(bus.bitrate, bus.data_bitrate)
    remote = bus.given()
    if remote and spec.active:
        fail("--inject acts on the embedded simulated ECU; on a bus, give it to `drive sim`")
    if remote and background is not None:
        fail("--background simulates the embedded ECU's bus; on a bus, give it to `drive sim`")
    config = bus.config_or_fail()
    if config.options and not remote:
        fail("--bus-kwargs are options of a bus (-i/-c); the embedded ECU has none to take them")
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
        move=move,
        placed=AxisPlacement(*placement),
    )
    if axes and node != 1:
        fail("give --node for one axis, or --axis/--axes for several, not both")
    others = background_from_option(background, seed, axes[0].node if axes else node)
    load = None
    channel_name = unique_virtual_channel("run")
    plain = host_config(node, T_s, telemetry_decimation, peer_timeout)
    hc, placed = placed_axes_or_fail(plain, placement, rate, axes)
    if not axes:
        outer_or_fail(hc, cfg, mf)
    if remote:
        channel_name = channel_or_fail(config)
        load = axes_budget_or_fail(
            config, placed, axes, authenticated=key is not None, thermal=cfg.thermal is not None
        )
    load_source_or_fail(sc, remote, dyno)
    return RunPlan(
        controller=controller,
        scenario=sc,
        motor_file=mf,
        controller_config=cfg,
        injection=spec,
        host_config=hc,
        axes=axes,
        background_node=others,
        background_percent=background,
        key=key,
        bus=OnBus(config, spin_s) if remote else None,
        bus_load_percent=load,
        seed=seed,
        channel=channel_name,
        quiet=quiet,
        motor_name=motor_name(motor),
    )


def placed_axes_or_fail(
    plain: HostConfig,
    placement: tuple[Placement, float | None],
    rate: float,
    axes: list[AxisSpec],
) -> tuple[HostConfig, list[HostConfig]]:
    """The run's host configuration and each axis's in its placement (``placed_or_fail``).
    One axis: the options' placement. Several: each axis's own (``plan_axis``), the options'
    the default, and the run's configuration ``plain``."""
    if not axes:
        hc = placed_or_fail(plain, *placement, "--host-rate", rate)
        return hc, [hc]
    return plain, [placed_or_fail(plain, *_placed(a), rate) for a in axes]


def axes_budget_or_fail(
    config: BusConfig,
    placed: list[HostConfig],
    axes: list[AxisSpec],
    authenticated: bool,
    thermal: bool = False,
) -> float | None:
    """The bus load of the axes (``check_axes_budget_or_fail``), the drive-placement axes of
    one group at one rate sharing a GroupSetpoint (``group_sizes``), or exit 2 with one line."""
    # One axis without --axes: the run's configuration, its node id in it.
    nodes = (
        [replace(c, node_id=a.node) for c, a in zip(placed, axes, strict=True)] if axes else placed
    )
    grouped = group_sizes(nodes, authenticated=authenticated)
    return check_axes_budget_or_fail(
        config,
        [axis_rate(c, g, thermal) for c, g in zip(placed, grouped, strict=True)],
        authenticated=authenticated,
    )


def axis_rate(hc: HostConfig, grouped: int = 1, thermal: bool = False) -> AxisRate:
    """An axis's share of the bus (``check_axes_budget_or_fail``): Feedback frames per second
    (in the drive placement at the setpoint rate), telemetry every N of its periods (four
    frames, five with ``thermal``: ``TelemetryThermal``), the axes sharing its GroupSetpoint."""
    n = hc.telemetry_decimation
    telemetry_hz = (5.0 if thermal else 4.0) / hc.period_s / n if n else 0.0
    return AxisRate(hc.placement.name.lower(), 1.0 / hc.period_s, telemetry_hz, grouped)


def _placed(axis: AxisSpec) -> tuple[Placement, float | None, str]:
    """An axis's placement, host rate and the name a refusal gives the rate."""
    return axis.placed.placement, axis.placed.host_rate_hz, axis.placed.given


def placed_or_fail(
    hc: HostConfig,
    placement: Placement,
    host_rate: float | None,
    given: str,
    rate: float,
) -> HostConfig:
    """The host's configuration in its placement. ``--host-rate`` (an axis's ``given``) must
    lie in 100..2000 Hz, at most ``--rate``, and divide it: the ECU sends Feedback every
    ``rate / host_rate`` periods, a whole number (not rounded: the rate asked is the rate run).
    """
    if placement is Placement.HOST:
        if host_rate is not None:
            fail("--host-rate is the drive placement's; give --placement drive too")
        return hc
    hz = 1000.0 if host_rate is None else host_rate
    if not (math.isfinite(hz) and SETPOINT_RATE_MIN_HZ <= hz <= min(SETPOINT_RATE_MAX_HZ, rate)):
        fail(
            f"{given} must lie between {SETPOINT_RATE_MIN_HZ:g} and"
            f" {min(SETPOINT_RATE_MAX_HZ, rate):g} Hz, got {hz:g}"
        )
    n = rate / hz
    if abs(n - round(n)) > 1e-9:
        fail(f"{given} must divide --rate {rate:g} Hz (a whole number of periods), got {hz:g}")
    return replace(hc, placement=Placement.DRIVE, setpoint_period_s=round(n) / rate)


def outer_or_fail(hc: HostConfig, cfg: ControllerConfig, mf: MotorFile) -> None:
    """In the drive placement, the outer loop the rules design for the host's rate over the
    board's current loop (``over_board``); a bandwidth it cannot have is one line, exit 2."""
    if hc.placement is Placement.DRIVE:
        if cfg.thermal is not None:
            fail("--thermal tracks R and psi_f in the host's current loop: give --placement host")
        resolve(over_board(cfg, mf.motor, mf.encoder, hc.T_s), mf.motor, mf.encoder, hc.period_s)


@dataclass(frozen=True)
class RemoteStack:
    """The host of one axis on a real bus, and the bench's dynamometer (``--dyno``)."""

    host: HostNode
    dyno: DynoNode | None


def build_one(plan: RunPlan, dyno: bool) -> StackNodes | RemoteStack:
    """The nodes of a one-axis run: the whole embedded stack, or the host (and the
    dynamometer) for a bus; exit 2 with one line for a drive that cannot be built."""
    T_s, mf, hc = plan.host_config.T_s, plan.motor_file, plan.host_config
    try:  # e.g. a motor and a rate for which the ECU's encoder check is ambiguous
        if plan.bus is None:
            bench = BenchConfig(
                T_s=T_s,
                inverter=mf.inverter,
                encoder=mf.encoder,
                seed=plan.seed,
                thermal=mf.thermal,
            )
            return make_nodes(
                plan.scenario,
                plan.controller_config,
                mf.motor,
                bench,
                hc,
                plan.injection,
                key=plan.key,
            )
        # The dynamometer counts Feedback frames: one each host period once enabled.
        dn = DynoNode(plan.scenario.tau_load.value, hc.period_s, hc.node_id) if dyno else None
        host = bus_host(
            mf,
            plan.controller_config,
            hc,
            plan.scenario.setpoint_source(),
            plan.scenario.duration,
            plan.key,
        )
        return RemoteStack(host, dn)
    except ValueError as exc:
        fail(f"cannot {'control' if plan.bus is not None else 'simulate'} this drive: {exc}")


@dataclass(frozen=True)
class OneRun:
    """What a one-axis run produced, as the summary needs it."""

    report: HostReport
    trace: Trace
    rejected: dict[str, int]
    foreign: dict[str, int]
    missed: int
    injected: dict[str, int]
    extra: dict[str, Any]
    """The keys only an embedded run has (``ecu``, ``injected_by_direction``, ...)."""


def execute_one(plan: RunPlan, stack: StackNodes | RemoteStack, out_dir: Path | None) -> OneRun:
    """Run one axis to its end (``serving``)."""

    def interrupted_line() -> str:
        ecu_state = stack.ecu.state if isinstance(stack, StackNodes) else stack.host.ecu_state
        said = ecu_state.name if ecu_state is not None else "nothing"
        return f"DISABLE_VOLTAGE sent; the ECU reports {said}"

    with serving(plan, [stack.host], out_dir, interrupted_line) as log:
        if isinstance(stack, StackNodes):
            return _run_embedded(plan, stack, log)
        runs, _ = _run_on_bus(plan, [stack], OnFault.STOP_ALL, log)
        return runs[0]


@contextmanager
def serving(
    plan: RunPlan,
    hosts: Sequence[HostNode],
    out_dir: Path | None,
    interrupted_line: Callable[[], str],
) -> Iterator[can.Listener | None]:
    """The block that runs ``hosts`` to their end, given the listener of every frame: the
    frames logged into ``out_dir``, the progress shown; Ctrl-C or SIGTERM: every power stage
    off, then exit 130 with ``interrupted_line()``; a failing bus: exit 2."""
    periods = max(round(h.duration_s / h.config.T_s) for h in hosts)
    with (
        frames_log(out_dir, plan.channel, [h.config.node_id for h in hosts]) as log,
        exits_safely(interrupted_line, stopped_line),
        watched(log, hosts, periods, plan.quiet) as listener,
    ):
        yield listener


def stopped_line(exc: BaseException) -> str:
    """A bus failure in one line, the power stage off by then."""
    return f"{bus_error_line(exc)}; stopped, DISABLE_VOLTAGE requested"


def _run_embedded(plan: RunPlan, nodes: StackNodes, log: can.Listener | None) -> OneRun:
    """One axis against the embedded simulated ECU, in lockstep."""
    others = plan.background_node
    res = run_nodes(nodes, log=log, channel=plan.channel, others=[] if others is None else [others])
    extra: dict[str, Any] = {
        "ecu": {
            "final_state": res.ecu_state,
            "fault": res.ecu_fault,
            "rejected": res.ecu_rejected,
            "foreign": res.ecu_foreign,
            "late_commands": res.late_commands,
        },
        "injected_by_direction": res.injected_by_direction,
    }
    if others is not None:
        extra["background"] = {"load_percent": plan.background_percent, "frames": others.sent}
    return _axis_run(res, res.injected if plan.injection.active else {}, extra)


def _run_on_bus(
    plan: RunPlan,
    stacks: Sequence[StackNodes | RemoteStack],
    on_fault: OnFault,
    log: can.Listener | None,
) -> tuple[list[OneRun], AxesSupervisor]:
    """The axes against whatever is on the bus, in real time, with their dynamometers."""
    assert plan.bus is not None
    hosts = [s.host for s in stacks]
    dynos = [[s.dyno] if isinstance(s, RemoteStack) and s.dyno else [] for s in stacks]
    ran = run_drive(hosts, plan.bus, devices=dynos, on_fault=on_fault, log=log, say=stderr.print)
    return [_host_run(h, ran.dropped, ran.loop_timing) for h in hosts], ran.supervisor


def _host_run(host: HostNode, dropped: Dropped, timing: LoopTiming | None) -> OneRun:
    """What a host on a bus saw of its axis (no ECU of ours to ask), what the bus's reader
    dropped, and the loop's timing."""
    assert host.recorder is not None
    return OneRun(
        host.report,
        host.recorder.build(),
        host.rx.rejected,
        host.rx.foreign,
        host.report.missed_deadlines,
        {},
        {"dropped": dropped.to_dict()}
        | ({} if timing is None else {"loop_timing": timing.report().to_dict()}),
    )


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
        "late_commands": report.late_commands,
        "coasted_periods": report.coasted_periods,
        "metrics": metrics,
    }


def report_run(summary: dict[str, Any], json_out: bool, T_s: float) -> None:
    """The summary as one JSON object (full precision), or as lines for a terminal, each
    number rounded to its resolution (``reading``; times to the control period ``T_s``)."""
    if json_out:
        print_json(summary)
        return
    for k, v in summary["metrics"].items():
        typer.echo(f"{k:>20}: {reading(k, v, T_s)}")
    typer.echo(
        f"{'final_state':>20}: {summary['final_state']}  faults: {summary['faults'] or 'none'}"
    )
    if summary["host_fault"] is not None:
        typer.echo(f"{'host_fault':>20}: {summary['host_fault']}")
    if summary["injected"]:
        injected = ", ".join(f"{kind} {n}" for kind, n in summary["injected"].items())
        typer.echo(f"{'injected':>20}: {injected}")
    typer.echo(f"{'missed_deadlines':>20}: {summary['missed_deadlines']}")
    typer.echo(f"{'late_commands':>20}: {summary['late_commands']}")
    typer.echo(f"{'outcome':>20}: {summary['outcome']}")
    for axis in summary.get("axes", []):
        stopped = f", stopped by node {axis['stopped_by']}" if axis["stopped_by"] else ""
        typer.echo(
            f"{'node ' + str(axis['node']):>20}: {axis['outcome']}{stopped}, {axis['final_state']},"
            f" faults: {axis['faults'] or 'none'}"
        )


@contextmanager
def frames_log(
    out_dir: Path | None, channel: str, nodes: Sequence[int]
) -> Iterator[can.Listener | None]:
    """The raw frames of the run to ``out_dir/frames.log`` (atomically, kept when the run is
    interrupted or fails: they show how it ended), or None without ``--out``: named with
    ``channel``, the frames this process sends for ``nodes`` marked transmitted
    (``FramesLog``)."""
    if out_dir is None:
        yield None
        return
    path = out_dir / FRAMES_LOG
    try:
        with atomic_path(path, keep_on_error=True) as tmp:
            log = FramesLog(can.Logger(str(tmp)), channel, nodes)
            try:
                yield log
            finally:
                log.stop()
    except OSError as exc:
        write_failed(path, exc)


def write_outputs(
    out_dir: Path, trace: Trace, title: str, plan: RunPlan, with_log: bool = True
) -> None:
    """``trace.csv`` and ``run.png`` (titled with ``plan.setting``, the load torque with the
    host's estimate) into ``out_dir``, each atomically, or exit 2 (``with_log``: the frames
    log is there too, says the message)."""
    path = out_dir / "trace.csv"
    try:
        write_trace_csv(trace, path)
        if len(trace) > 2:
            path = out_dir / "run.png"
            with atomic_path(path) as tmp:
                plot_run(trace, title, tmp, plan.setting(), plan.load_estimate(trace))
    except OSError as exc:
        write_failed(path, exc)
    log = f"{FRAMES_LOG}, " if with_log else ""
    stderr.print(f"wrote {out_dir}/{{{log}trace.csv, run.png}}")


def run_several(
    plan: RunPlan,
    duration: float | None,
    tune: tuple[Path | None, list[str] | None, float | None, ThermalMode],
    *,
    on_fault: OnFault,
    dyno: bool,
    out: str | None,
    json_out: bool,
    t_command: float,
) -> None:
    """`drive run` with several axes: every input checked, then one loop serving them all,
    on the embedded bus (lockstep) or on the plan's bus (real time); the summary of the worst
    axis at the top, with ``"axes"``, one entry per axis."""
    plans = [plan_axis(plan, a, duration, tune, dyno) for a in plan.axes]
    stacks = [build_one(p, dyno) for p in plans]
    out_dir = out_dir_or_fail("--out", path_option("--out", out))
    where = "embedded simulated ECUs (lockstep)" if plan.bus is None else "the bus (real time)"
    nodes = ", ".join(str(p.host_config.node_id) for p in plans)
    stderr.print(f"running {len(plans)} axes (nodes {nodes}) on {where}")
    runs, supervisor = execute_axes(plan, stacks, on_fault, out_dir)
    entries = [
        axis_entry(p, ran, stopped_by, out_dir, t_command if plan.bus is not None else 0.0)
        for p, ran, stopped_by in zip(plans, runs, supervisor.stopped_by, strict=True)
    ]
    worst = max(entries, key=lambda e: OUTCOME_RANK.index(e["outcome"]))
    summary = {
        **{k: v for k, v in worst.items() if k not in ("stopped_by",)},
        "bus_load_percent": plan.bus_load_percent,
        "on_fault": on_fault.value,
        "out_dir": str(out_dir) if out_dir is not None else None,
        "axes": entries,
    }
    report_run(summary, json_out, plan.host_config.T_s)
    if worst["outcome"] != "completed":
        raise ended_badly(summary)


def plan_axis(
    plan: RunPlan,
    axis: AxisSpec,
    duration: float | None,
    tune: tuple[Path | None, list[str] | None, float | None, ThermalMode],
    dyno: bool,
) -> RunPlan:
    """One axis of a several-axes run, its own inputs checked: the run's plan with the
    axis's node, motor, scenario, controller, seed and injection."""
    T_s = plan.host_config.T_s
    mf = bench_motor_from_option(axis.motor)
    cfg = tuned_controller_or_fail(axis.controller, mf, T_s, *tune)
    sc = run_scenario(axis.move, axis.scenario, axis.speed_rpm, duration, T_s, mf, cfg)
    spec = injection_from_option(axis.inject)
    if plan.bus is not None and spec.active:
        fail("--inject acts on the embedded simulated ECU; on a bus, give it to `drive sim`")
    load_source_or_fail(sc, plan.bus is not None, dyno, f"node {axis.node}: ")
    placed = placed_or_fail(plan.host_config, *_placed(axis), 1.0 / T_s)
    hc = replace(placed, node_id=axis.node)
    outer_or_fail(hc, cfg, mf)
    return replace(
        plan,
        controller=axis.controller,
        scenario=sc,
        motor_file=mf,
        controller_config=cfg,
        injection=spec,
        host_config=hc,
        seed=axis.seed,
        motor_name=motor_name(axis.motor),
    )


def execute_axes(
    plan: RunPlan,
    stacks: Sequence[StackNodes | RemoteStack],
    on_fault: OnFault,
    out_dir: Path | None,
) -> tuple[list[OneRun], AxesSupervisor]:
    """Run every axis in one loop to its end (``serving``), the fault policy applied."""
    hosts = [s.host for s in stacks]

    def interrupted_line() -> str:
        said = [
            f"{h.config.node_id}: {h.ecu_state.name if h.ecu_state is not None else 'nothing'}"
            for h in hosts
        ]
        return f"DISABLE_VOLTAGE sent; the ECUs report {', '.join(said)}"

    with serving(plan, hosts, out_dir, interrupted_line) as log:
        if plan.bus is None:
            return _run_axes_embedded(plan, stacks, on_fault, log)
        return _run_on_bus(plan, stacks, on_fault, log)


def _run_axes_embedded(
    plan: RunPlan,
    stacks: Sequence[StackNodes | RemoteStack],
    on_fault: OnFault,
    log: can.Listener | None,
) -> tuple[list[OneRun], AxesSupervisor]:
    """Every axis against its embedded simulated ECU, in lockstep on one bus."""
    others = plan.background_node
    results, supervisor = run_axes(
        [s for s in stacks if isinstance(s, StackNodes)],
        on_fault=on_fault,
        log=log,
        channel=plan.channel,
        others=[] if others is None else [others],
    )
    # axis_entry drops the injected faults when none were asked for.
    runs = [
        _axis_run(r, r.injected, {"ecu": {"final_state": r.ecu_state, "fault": r.ecu_fault}})
        for r in results
    ]
    return runs, supervisor


def _axis_run(res: BusRunResult, injected: dict[str, int], extra: dict[str, Any]) -> OneRun:
    """One axis of an embedded (lockstep) run, with its injected faults and the keys only an
    embedded run has."""
    return OneRun(
        res.host,
        res.trace,
        res.frames.rejected,
        res.frames.foreign,
        res.missed_deadlines,
        injected,
        extra,
    )


def axis_entry(
    plan: RunPlan, ran: OneRun, stopped_by: int | None, out_dir: Path | None, origin: float
) -> dict[str, Any]:
    """One axis's entry of ``"axes"`` (its trace and plot written into ``out_dir/nodeN``);
    exit 2 if its ECU was refused."""
    node, report = plan.host_config.node_id, ran.report
    for warning in report.warnings:
        stderr.print(f"warning: node {node}: {warning}")
    if report.refused is not None:
        fail(refusal_line(report, f"the drive of node {node}", plan.bus))
    metrics = plan.scenario.evaluate(ran.trace) if len(ran.trace) > 2 else {}
    ended = outcome(report, metrics)
    if ended == "completed" and stopped_by is not None:
        ended = "stopped"
    if out_dir is not None:
        try:
            (out_dir / f"node{node}").mkdir(exist_ok=True)
        except OSError as exc:
            write_failed(out_dir / f"node{node}", exc)
        title = f"node {node}: {plan.scenario.name} / {plan.controller}"
        write_outputs(out_dir / f"node{node}", ran.trace, title, plan, with_log=False)
    injected = ran.injected if plan.injection.active else {}
    counts = (ran.rejected, ran.foreign)
    return {
        "node": node,
        **run_summary(
            plan.controller, plan.scenario, report, ended, counts, injected, ran.missed, metrics
        ),
        "warnings": report.warnings,
        "stopped_by": stopped_by,
        "startup": startup_times(report, origin),
        **mode_summary(plan.scenario, ran.trace),
        **ran.extra,
    }
