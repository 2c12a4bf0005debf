"""`drive commission`: identify the motor over the bus and write its motor file.

Without a bus it commissions the embedded simulated ECU (in this process, on a python-can
virtual bus, in lockstep), whose motor is ``--sim-motor`` (Table 1 by default). With
``-i``/``-c`` (or python-can's configuration) it runs against whatever is on that bus: ``drive
sim`` in another process, or a real board. Either way the power stage is switched off
(DISABLE_VOLTAGE) before the command exits, on success, on an error and on Ctrl-C. With
``--placement drive`` the board's drive placement is then configured from the model found and
checked with a speed hold (``drive_placement_check``; docs/running.md): judged on the plant's
true speed against the embedded ECU, on the host's encoder estimate on a bus.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn
from rich.table import Table

from can_protocol import Placement
from can_protocol.errors import CannotRun, DriveFault
from can_protocol.filters import host_ids
from cli.busopts import (
    NO_BUS,
    BusOptions,
    check_budget_or_fail,
    exits_safely,
    open_bus_or_fail,
    with_bus_options,
)
from cli.common import (
    SEED,
    HostRateOpt,
    JsonOut,
    PeerTimeoutOpt,
    PlacementOpt,
    SeedOpt,
    atomic_write_text,
    check_output_file,
    fail,
    host_config,
    in_range_or_fail,
    motor_from_option,
    print_json,
    progress_bar,
    sample_period,
    stderr,
    tuned_controller_or_fail,
)
from cli.run import PEER_TIMEOUT, no_ecu_line, placed_or_fail
from drive.api import bus_host, run_drive
from drive.commission import (
    METHODS,
    CommissionConfig,
    CommissionLimits,
    CommissionNode,
    CommissionResult,
    HostPlacementCommit,
    IdentifyAt,
)
from drive.control import ControllerConfig, TuningError, check_rate
from drive.files import THERMAL_RANGES, MotorFile, Profile, format_motor_file
from drive.host import HostConfig, HostReport, Trace
from drive.runtime import (
    HOST_FIFO_PRIORITY,
    BusConfig,
    OnBus,
    SafeStop,
    realtime_process,
    serve,
)
from sim_backend.experiments import (
    BenchConfig,
    MetricKind,
    PlantRatios,
    Scenario,
    commission_simulated,
    make_nodes,
    run_nodes,
)

STOP_GRACE_S = 0.5
EMBEDDED_STOP_GRACE_S = 3.0
"""Wall clock the embedded lockstep gets to walk the ECU off after Ctrl-C: it needs a few
hundred periods, which a loaded machine can take a second or two to compute."""
"""After Ctrl-C, how long to wait for the ECU to report its power stage off, s."""

UNITS = {
    "R_ohm": "ohm",
    "L_h": "H",
    "psi_f_wb": "Wb",
    "J_kgm2": "kg m^2",
    "B_nms": "N m s",
    "encoder_offset_rad": "rad",
    "pole_pairs": "",
}


class _Progress:
    """Step progress on stderr: a bar while the terminal shows it, one line per finished step."""

    def __init__(self, node: CommissionNode, bar: Progress) -> None:
        self.node = node
        self.bar = bar
        self.task = bar.add_task("starting", total=len(node.plan))
        self.last: tuple[int, int, str] | None = None
        self.logged = 0

    def __call__(self) -> bool:
        node = self.node
        p = node.progress
        if p != self.last:
            self.last = p
            while self.logged < len(node.log):
                self.bar.console.print(f"  {node.log[self.logged]}", highlight=False)
                self.logged += 1
            self.bar.update(self.task, completed=p[0], description=p[2])
            self.bar.refresh()
        return node.done


def _run_embedded(node: CommissionNode, mf: MotorFile, seed: int, done: Callable[[], bool]) -> None:
    commission_simulated(
        node, mf, theta_m0=0.0, seed=seed, done=done, stop_grace_s=EMBEDDED_STOP_GRACE_S
    )


def _run_remote(
    node: CommissionNode, config: BusConfig, rate: float, done: Callable[[], bool]
) -> None:
    check_budget_or_fail(config, rate, 0.0)
    bus = open_bus_or_fail(config, host_ids([node.config.node_id]))
    # Ctrl-C: DISABLE_VOLTAGE at once (an interrupt may have swallowed the answer the ECU
    # waits for), then until Status shows the power stage off.
    stop = SafeStop(request=node.abort, off=lambda: node.done, grace_s=STOP_GRACE_S)
    try:
        # As drive run's host: the lowest core under SCHED_FIFO, the frames queued while it
        # set up read past (a backlog of Feedback kept every answer late, and the heartbeat).
        with realtime_process(cpu=min(os.sched_getaffinity(0)), fifo_priority=HOST_FIFO_PRIORITY):
            serve(bus, [node], 1e-3, done, stop, discard_backlog=True)
    finally:
        bus.shutdown()


def _report(result: CommissionResult) -> Table:
    table = Table(title="commissioning result")
    table.add_column("parameter")
    table.add_column("value", justify="right")
    table.add_column("unit")
    table.add_column("method")
    rows: dict[str, Any] = {**result.as_dict(), "pole_pairs": result.pole_pairs}
    for key, value in rows.items():
        text = f"{value:.6g}" if isinstance(value, float) else str(value)
        table.add_row(key, text, UNITS[key], METHODS[key])
    return table


@with_bus_options()
def commission(
    pole_pairs: Annotated[
        int, typer.Option("--pole-pairs", help="Pole pairs of the motor (checked by the encoder).")
    ] = 4,
    counts_per_rev: Annotated[
        int, typer.Option("--counts-per-rev", help="Encoder counts of a mechanical turn.")
    ] = 16384,
    out: Annotated[
        Path,
        typer.Option(
            "--out",
            help="Motor file to write (TOML); with several nodes a name with {node} in it"
            " (default motor{node}.toml).",
        ),
    ] = Path("motor.toml"),
    max_current: Annotated[
        float, typer.Option("--max-current", help="Current never exceeded, A (vector, peak).")
    ] = CommissionLimits.i_max,
    max_speed: Annotated[
        float, typer.Option("--max-speed", help="Speed never exceeded, r/min.")
    ] = CommissionLimits.speed_max_rpm,
    max_voltage: Annotated[
        float, typer.Option("--max-voltage", help="Voltage never commanded beyond, V.")
    ] = CommissionLimits.u_max,
    rate: Annotated[float, typer.Option("--rate", help="Sampling rate of the ECU, Hz.")] = 10_000.0,
    node_ids: Annotated[
        list[int] | None,
        typer.Option(
            "--node",
            help="Node id of the axis (1..15); repeatable: the nodes in turn, one file each.",
        ),
    ] = None,
    sim_motor: Annotated[
        Path | None,
        typer.Option("--sim-motor", help="Embedded ECU only: the simulated motor (TOML)."),
    ] = None,
    ambient_c: Annotated[
        float | None,
        typer.Option(
            "--ambient-c",
            help="The ambient the motor is commissioned at, deg C: written as [thermal]"
            " t_ref_c, the reference of R and psi_f (docs/thermal.md). Default: the simulated"
            " motor's ambient when it has [thermal], else no [thermal] is written.",
        ),
    ] = None,
    seed: SeedOpt = 0,
    expect_motor: Annotated[
        Path | None,
        typer.Option(
            "--expect-motor",
            help="The motor expected (a datasheet's values, TOML): a rate drive run would"
            " refuse for its L/R (T_s <= L/(2 R)) is refused before anything is energised.",
        ),
    ] = None,
    json_out: JsonOut = False,
    bus: BusOptions = NO_BUS,
    placement: PlacementOpt = Placement.HOST,
    host_rate: HostRateOpt = None,
    identify: Annotated[
        IdentifyAt | None,
        typer.Option(
            "--identify",
            help="Who runs the identification: host (a voltage every period), board (on its"
            " own clock, Identity bit 3), auto (the board where it can). Default: auto on a"
            " bus, host for the embedded ECU (its results reproducible bit for bit).",
        ),
    ] = None,
    peer_timeout: PeerTimeoutOpt = 0.05,
) -> None:
    """Identify R, L, psi_f, J, B and the encoder offset over the bus; write the motor file.

    With no bus given, against the embedded simulated ECU on a virtual bus, in lockstep. With
    ``--placement drive``, the board's drive placement is then configured from the model found
    and checked with a speed hold at ``--host-rate``.
    """
    T_s = sample_period(rate)
    nodes = node_ids or [1]
    in_range_or_fail("--peer-timeout", peer_timeout, PEER_TIMEOUT)
    check = check_plan_or_fail(placement, host_rate, rate, len(nodes), peer_timeout)
    limits = (max_current, max_speed, max_voltage)
    in_range_or_fail("--seed", seed, SEED)
    remote = bus.given()
    configs = configs_or_fail(
        nodes, pole_pairs, counts_per_rev, limits, (T_s, identify_at(identify, remote))
    )
    config = bus.config_or_fail()
    if config.options and not remote:
        fail("--bus-kwargs are options of a bus (-i/-c); the embedded ECU has none to take them")
    if remote and sim_motor is not None:
        fail("--sim-motor chooses the embedded ECU's motor; it cannot be used with a bus")
    sim_mf = motor_from_option(sim_motor)  # a bad file: one line before anything starts
    t_ref_c = reference_or_fail(ambient_c, sim_mf, remote)
    outs = [out] if len(nodes) == 1 else node_files(out, nodes)
    for path in outs:
        check_output_file(path)
    if expect_motor is not None:
        expected_rate_or_fail(expect_motor, T_s)
    reports = []
    on = config if remote else None
    for node_config, path in zip(configs, outs, strict=True):
        if len(nodes) > 1:
            stderr.print(f"node {node_config.node_id}:")
        reports.append(
            _commission_one(node_config, path, on, sim_mf, (seed, rate, t_ref_c), json_out)
        )
    checked = run_check(check, outs[0], (on, sim_mf), seed, json_out)
    if checked is not None:
        reports[0]["drive_placement"] = checked.to_dict()
    if json_out:
        print_reports(nodes, reports)
    passed_or_raise(checked)


def _thermal_comment(t_ref_c: float | None) -> str:
    """The motor file's comment line on its ``[thermal]`` ("" without one)."""
    if t_ref_c is None:
        return ""
    return (
        f"\n[thermal]: R and psi_f measured at an ambient of {t_ref_c:g} C (t_ref_c); the"
        " network's keys are the defaults (Table 1's motor): replace them from the datasheet"
    )


def reference_or_fail(ambient_c: float | None, sim_mf: MotorFile, remote: bool) -> float | None:
    """The ``[thermal]`` t_ref_c to write: ``--ambient-c`` checked (exit 2), else, against the
    embedded ECU (not ``remote``), its simulated motor's ambient when it heats, else None (no
    ``[thermal]``)."""
    if ambient_c is not None:
        return in_range_or_fail("--ambient-c", ambient_c, THERMAL_RANGES["t_ref_c"])
    if not remote and sim_mf.thermal is not None:
        return sim_mf.thermal.t_ambient_c
    return None


def passed_or_raise(checked: CheckResult | None) -> None:
    """A drive placement check that failed ends the command with its line: refused before
    anything was energised (a board without the drive placement, a rate it refuses), exit 2;
    run and failed, exit 3."""
    if checked is None or checked.passed:
        return
    line = f"drive placement check: {checked.verdict}"
    raise CannotRun(line) if checked.refused is not None else DriveFault(line)


def print_reports(nodes: list[int], reports: list[dict[str, Any]]) -> None:
    """``--json``: one node's report, or ``{"nodes": [...]}``, each with its ``node``."""
    several = [{"node": n, **r} for n, r in zip(nodes, reports, strict=True)]
    print_json(reports[0] if len(nodes) == 1 else {"nodes": several})


def run_check(
    plan: CheckPlan | None,
    found: Path,
    where: tuple[BusConfig | None, MotorFile],
    seed: int,
    json_out: bool,
) -> CheckResult | None:
    """The drive placement check of the motor file ``found`` on the bus, or without one
    (None) against the embedded ECU of the true motor (``where``), reported in one line (None
    without a check)."""
    if plan is None:
        return None
    bus, true = where
    with exits_safely(lambda: "drive placement check interrupted; DISABLE_VOLTAGE sent"):
        on = true if bus is None else OnBus(bus)
        checked = drive_placement_check(plan, motor_from_option(found), on, seed)
    report_check(checked, json_out)
    return checked


CHECK_SPEED_RPM = 300.0
"""The drive placement check's held speed, r/min."""

CHECK_S = 0.3
"""How long the check holds it, s of simulated time."""

CHECK_ERROR_PERCENT = 1.0
"""The check passes with a speed error within this share of the held speed (the true speed's
against the embedded ECU, the host's estimate's on a bus)."""


@dataclass(frozen=True)
class CheckPlan:
    """The drive placement check, its inputs checked: the host in the drive placement (its
    setpoint period ``--host-rate``'s) and the speed it holds, r/min."""

    host: HostConfig
    speed_rpm: float


def check_plan_or_fail(
    placement: Placement, host_rate: float | None, rate: float, nodes: int, peer_timeout: float
) -> CheckPlan | None:
    """The check ``--placement drive`` asks for (None for the host placement), or exit 2 with
    one line: a bad ``--host-rate``, several nodes. Its host's Feedback and Status timeout is
    ``--peer-timeout``, s."""
    plain = host_config(1, 1.0 / rate, 0, peer_timeout)
    hc = placed_or_fail(plain, placement, host_rate, "--host-rate", rate)
    if placement is Placement.HOST:
        return None
    if nodes > 1:
        fail("--placement drive commissions one node in this version")
    return CheckPlan(hc, CHECK_SPEED_RPM)


@dataclass(frozen=True)
class CheckResult:
    """What the drive placement check saw: the host's report, its speed estimate from the
    encoder, and against the embedded ECU the plant's true speed (None on a bus), r/min."""

    host_rate_hz: float
    speed_rpm: float
    periods: int
    refused: str | None
    faults: list[str]
    final_state: str | None
    speed_error_rpm: float
    speed_pp_rpm: float
    speed_error_true_rpm: float | None = None
    speed_pp_true_rpm: float | None = None

    @property
    def judged_on(self) -> str:
        """``true_speed``: the plant's (embedded ECU); ``encoder``: the host's estimate (a bus,
        where the host sees no more)."""
        return "encoder" if self.speed_error_true_rpm is None else "true_speed"

    @property
    def speed_error_percent(self) -> float:
        """The host's speed estimate's error, percent of the held speed."""
        return 100.0 * self.speed_error_rpm / self.speed_rpm

    @property
    def speed_error_true_percent(self) -> float | None:
        """The true speed's error, percent of the held speed (None on a bus)."""
        true = self.speed_error_true_rpm
        return None if true is None else 100.0 * true / self.speed_rpm

    @property
    def judged_percent(self) -> float:
        """The error judged (``judged_on``), percent of the held speed."""
        true = self.speed_error_true_percent
        return self.speed_error_percent if true is None else true

    @property
    def passed(self) -> bool:
        """Configured, run with no fault, the speed judged within ``CHECK_ERROR_PERCENT``."""
        error = abs(self.judged_percent)
        return self.refused is None and not self.faults and error <= CHECK_ERROR_PERCENT

    @property
    def verdict(self) -> str:
        """What it saw, in one line."""
        if self.refused is not None:
            return f"refused: {self.refused}"
        if self.faults:
            return f"faulted: {', '.join(self.faults)}"
        error = "a true-speed" if self.judged_on == "true_speed" else "an encoder-speed"
        return (
            f"held {self.speed_rpm:g} r/min with {error} error of"
            f" {self.judged_percent:+.2f} % (at most {CHECK_ERROR_PERCENT:g} %)"
        )

    def to_dict(self) -> dict[str, Any]:
        """The ``drive_placement`` object of ``drive commission --json``: the true-speed keys
        null on a bus."""
        return {
            "host_rate_hz": self.host_rate_hz,
            "speed_rpm": self.speed_rpm,
            "periods": self.periods,
            "refused": self.refused,
            "faults": self.faults,
            "speed_error_true_rpm": self.speed_error_true_rpm,
            "speed_error_true_percent": self.speed_error_true_percent,
            "speed_pp_true_rpm": self.speed_pp_true_rpm,
            "passed": self.passed,
            "judged_on": self.judged_on,
            "speed_error_rpm": self.speed_error_rpm,
            "speed_error_percent": self.speed_error_percent,
            "speed_pp_rpm": self.speed_pp_rpm,
            "final_state": self.final_state,
        }


def drive_placement_check(
    plan: CheckPlan, found: MotorFile, where: MotorFile | OnBus, seed: int
) -> CheckResult:
    """The board's drive placement configured from the model ``found`` (the configuration
    exchange before enable), then a speed hold at the host's rate: against a simulated ECU of
    the true motor ``where`` (its parameters as ratios of the model), judged on its true speed,
    or against the ECU on the bus ``where``, judged on the host's encoder estimate; the power
    stage switched off after."""
    hc = plan.host
    model = found.motor
    plant = model if isinstance(where, OnBus) else where.motor
    hold = Scenario(
        name="hold",
        description=f"hold {plan.speed_rpm:g} r/min",
        duration=CHECK_S,
        speed_ref_rpm=Profile.constant(plan.speed_rpm),
        tau_load=Profile.constant(0.0),
        kind=MetricKind.RIPPLE,
        events=(0.1,),
        plant=PlantRatios(
            R=plant.R / model.R,
            L=plant.L_q / model.L_q,
            psi_f=plant.psi_f / model.psi_f,
            J=plant.J / model.J,
            B=plant.B / model.B,
        ),
    )
    cfg = tuned_controller_or_fail("improved", found, hc.T_s)
    report, trace = _held(hold, found, cfg, hc, where, seed)
    metrics = hold.evaluate(trace) if len(trace) > 2 else {}

    def metric(key: str) -> float:
        return float(metrics.get(key, math.nan))

    true = not isinstance(where, OnBus)
    return CheckResult(
        host_rate_hz=1.0 / hc.period_s,
        speed_rpm=plan.speed_rpm,
        periods=report.running_periods,
        refused=report.refused,
        faults=list(report.faults),
        final_state=report.final_state.name if report.final_state is not None else None,
        speed_error_rpm=metric("speed_error_rpm"),
        speed_pp_rpm=metric("speed_pp_rpm"),
        speed_error_true_rpm=metric("speed_error_true_rpm") if true else None,
        speed_pp_true_rpm=metric("speed_pp_true_rpm") if true else None,
    )


def _held(
    hold: Scenario,
    found: MotorFile,
    cfg: ControllerConfig,
    hc: HostConfig,
    where: MotorFile | OnBus,
    seed: int,
) -> tuple[HostReport, Trace]:
    """The hold run, embedded in lockstep or on the bus in real time: the host's report and
    trace (with the plant's true signals embedded)."""
    if isinstance(where, OnBus):
        host = bus_host(found, cfg, hc, hold.setpoint_source(), hold.duration)
        run_drive([host], where, say=stderr.print)
        leave_host_placement(where.config, hc.node_id)
        assert host.recorder is not None
        return host.report, host.recorder.build()
    bench = BenchConfig(
        T_s=hc.T_s,
        inverter=where.inverter,
        encoder=where.encoder,
        seed=seed,
        controller_inverter=found.inverter,
    )
    res = run_nodes(make_nodes(hold, cfg, found.motor, bench, hc))
    return res.host, res.trace


def leave_host_placement(config: BusConfig, node_id: int) -> None:
    """The board on the bus left in the host placement (``HostPlacementCommit``), as the
    next host expects it; a board that does not take it is one line on stderr."""
    node = HostPlacementCommit(node_id)
    bus = open_bus_or_fail(config, host_ids([node_id]))
    try:
        serve(bus, [node], 1e-3, lambda: node.done, SafeStop())
    finally:
        bus.shutdown()
    if node.error is not None:
        stderr.print(f"warning: the board may be left in the drive placement: {node.error}")


def report_check(checked: CheckResult, json_out: bool) -> None:
    """The check in one line: on stderr with ``--json``, else on stdout after the table."""
    line = f"drive placement at {checked.host_rate_hz:g} Hz: {checked.verdict}"
    if json_out:
        stderr.print(line)
    else:
        typer.echo(line)


def identify_at(given: IdentifyAt | None, remote: bool) -> IdentifyAt:
    """``--identify``, by default the board where it can on a bus, the host embedded (a
    lockstep run's results reproducible bit for bit)."""
    if given is not None:
        return given
    return IdentifyAt.AUTO if remote else IdentifyAt.HOST


def configs_or_fail(
    nodes: list[int],
    pole_pairs: int,
    counts_per_rev: int,
    limits: tuple[float, float, float],
    timing: tuple[float, IdentifyAt],
) -> list[CommissionConfig]:
    """One commissioning configuration per node, within ``limits`` (current A, speed r/min,
    voltage V), at ``timing`` (the period, s, and who identifies), or exit 2 with one line (a
    node given twice, a limit or an encoder out of range)."""
    for n in nodes:
        if nodes.count(n) > 1:
            fail(f"--node {n} is given twice")
    i_max, speed_max_rpm, u_max = limits
    T_s, at = timing
    within = CommissionLimits(i_max=i_max, speed_max_rpm=speed_max_rpm, u_max=u_max)
    return [
        CommissionConfig(
            pole_pairs=pole_pairs,
            counts_per_rev=counts_per_rev,
            limits=within,
            node_id=n,
            T_s=T_s,
            identify=at,
        )
        for n in nodes
    ]


def expected_rate_or_fail(expect_motor: Path, T_s: float) -> None:
    """Refuse a rate drive run would refuse for the expected motor's L/R (drive run's resolve
    rule, so that the motor file found can be run at this rate)."""
    try:
        check_rate(motor_from_option(expect_motor).motor, T_s)
    except TuningError as exc:
        fail(f"--expect-motor {expect_motor}: {exc}; nothing was energised")


def node_files(out: Path, nodes: list[int]) -> list[Path]:
    """One motor file per node: ``out`` with ``{node}`` replaced (``motor{node}.toml`` for the
    default ``motor.toml``), or exit 2."""
    pattern = "motor{node}.toml" if out == Path("motor.toml") else str(out)
    if "{node}" not in pattern:
        fail(f"--out {out}: with several nodes, a name with {{node}} in it (one file per node)")
    return [Path(pattern.replace("{node}", str(n))) for n in nodes]


def _commission_one(
    config: CommissionConfig,
    out: Path,
    bus: BusConfig | None,
    sim_mf: MotorFile,
    run: tuple[int, float, float | None],
    json_out: bool,
) -> dict[str, Any]:
    """Commission one node (on ``bus``, or None for the embedded simulated ECU) and write its
    motor file; the JSON summary of it. ``run``: the seed, the rate (Hz) and the ambient to
    write as ``[thermal]`` t_ref_c (deg C; None: no ``[thermal]``)."""
    seed, rate, t_ref_c = run
    limits = config.limits
    max_current, max_speed, max_voltage = limits.i_max, limits.speed_max_rpm, limits.u_max
    node = CommissionNode(config)
    where = "the bus (real time)" if bus is not None else "embedded simulated ECU (lockstep)"
    stderr.print(
        f"commissioning on {where}: limits {max_current:g} A, {max_speed:g} r/min,"
        f" {max_voltage:g} V"
    )
    started = time.monotonic()
    bar = progress_bar(
        TextColumn("{task.description}"),
        BarColumn(),
        TextColumn("{task.completed}/{task.total} steps"),
    )

    def interrupted_line() -> str:
        state = node.ecu_state.name if node.ecu_state is not None else "unknown"
        return f"DISABLE_VOLTAGE sent; the ECU reports {state}"

    def failed_line(exc: BaseException) -> str:
        # The bus itself failed: nothing more can be sent; the ECU's watchdog switches off.
        node.abort(f"CAN error: {exc}")
        return f"CAN bus failed ({type(exc).__name__}: {exc}); the ECU's watchdog stops it"

    with exits_safely(interrupted_line, failed_line), bar:
        progress = _Progress(node, bar)
        if bus is not None:
            _run_remote(node, bus, rate, progress)
        else:
            _run_embedded(node, sim_mf, seed, progress)
        progress()
    result = node.result
    if bus is not None and node.received == 0:
        fail(no_ecu_line(OnBus(bus), str(node.error)))
    if node.error is not None or result is None:
        fail(f"commissioning stopped: {node.error}; the power stage is off")
    comment = (
        f"written by drive commission\npole pairs seen by the encoder: {result.p_measured:.3f}\n"
        f"[limits]: what commissioning was limited to ({max_current:g} A, {max_speed:g} r/min),"
        " not the motor's ratings: raise them to the datasheet's" + _thermal_comment(t_ref_c)
    )
    found = result.motor_file(limits, t_ref_c)
    text = format_motor_file(found, comment, dead_time_known=False)
    try:
        atomic_write_text(out, text)
    except OSError as exc:
        fail(f"--out: cannot write {out} ({exc.strerror or exc}); the power stage is off")
    elapsed = time.monotonic() - started
    stderr.print(f"wrote {out} ({elapsed:.1f} s)")
    st = node.stats
    if not json_out:
        Console(emoji=False).print(_report(result))
    return {
        **result.as_dict(),
        "motor_file": str(out),
        "pole_pairs": result.pole_pairs,
        "pole_pairs_measured": result.p_measured,
        "counts_per_rev": result.counts_per_rev,
        "notes": dict(result.notes),
        "limits": {
            "i_max_a": max_current,
            "speed_max_rpm": max_speed,
            "u_max_v": max_voltage,
        },
        "seen": {
            "i_max_a": st.i_max,
            "speed_max_rpm": st.speed_max_rpm,
            "u_max_v": st.u_max,
            "enabled_periods": st.enabled_periods,
        },
        "final_state": node.ecu_state.name if node.ecu_state is not None else None,
        "identified_on": "host" if node.board is None else "board",
        "wall_s": elapsed,
    }
