"""`drive bench control`: the paper's experiments, baseline against improved."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer
from rich.console import Console
from rich.table import Table

from cli.common import (
    MAX_RUN_PERIODS,
    SEED,
    JsonOut,
    MotorOpt,
    RateOpt,
    check_output_file,
    controller_from_option,
    fail,
    in_range_or_fail,
    motor_from_option,
    motor_name,
    out_dir_or_fail,
    print_json,
    progress_bar,
    sample_period,
    scenario_or_fail,
    stderr,
    table_cell,
)
from cli.plots import Setting, plot_matrix, plot_paper_figures
from drive.control import (
    PRESETS,
    T_DEAD_DEFAULT,
    TABLE_1_LIMITS,
    ControllerConfig,
    EncoderParams,
    InverterParams,
    MotorParams,
)
from drive.files import MotorFile, Range
from drive.host import Trace
from sim_backend.experiments import (
    COARSE_GRID,
    LOWL_INVERTER,
    LOWL_MOTOR,
    PAPER_SCENARIOS,
    RATES_HZ,
    BenchConfig,
    Cell,
    ExperimentResult,
    MarginGrid,
    ModeBench,
    Rig,
    Scenario,
    ThermalBench,
    limit_cycle_cells,
    motor_json,
    run_experiments,
    run_in_process,
    run_lockstep,
    run_margins,
    run_matrix,
    run_modes,
    run_thermal,
)

app = typer.Typer(help="Benchmarks: the paper's experiments and the stack's speed.")


def bus_runner(
    sc: Scenario, cfg: ControllerConfig, motor: MotorParams, bench: BenchConfig
) -> Trace:
    """One scenario through the whole stack: host and simulated ECU on a virtual bus."""
    return run_lockstep(sc, cfg, motor, bench).trace


@app.command("control")
def control(
    json_out: JsonOut = False,
    plot: Annotated[
        Path | None, typer.Option("--plot", help="Write PNG figures (Figs. 7, 9-11) to DIR.")
    ] = None,
    scenario: Annotated[
        list[str] | None,
        typer.Option("--scenario", "-s", help="Run only these scenarios (repeatable)."),
    ] = None,
    controller: Annotated[
        list[str] | None,
        typer.Option("--controller", help="Controllers to compare (default: all presets)."),
    ] = None,
    motor: MotorOpt = None,
    rate: RateOpt = 10_000.0,
    seed: Annotated[int, typer.Option("--seed", help="Sensor-noise seed.")] = 0,
    in_process: Annotated[
        bool,
        typer.Option(
            "--in-process", help="Skip the bus: controller and plant in one loop (the reference)."
        ),
    ] = False,
    matrix: Annotated[
        bool,
        typer.Option(
            "--matrix",
            help="Every motor file (--matrix-motor, default examples/motors) x 10/4/2/1 kHz x "
            "every preset: a load step scaled to the motor, over the bus.",
        ),
    ] = False,
    matrix_motor: Annotated[
        list[Path] | None,
        typer.Option("--matrix-motor", help="A motor file of the matrix (repeatable)."),
    ] = None,
    no_modes: Annotated[
        bool,
        typer.Option(
            "--no-modes",
            help="With --json, leave out the modes key (position move and hold, torque steps "
            "of baseline and improved at 10 and 2 kHz, in process: about 1 s of CPU).",
        ),
    ] = False,
    no_limit_cycle_lowl: Annotated[
        bool,
        typer.Option(
            "--no-limit-cycle-lowl",
            help="With --json, leave out the limit_cycle_lowl key (no-load holds at 0 and "
            "200 r/min of both schemes on a 24 V, 45 uH outrunner with 2 us of dead time on "
            "the switched inverter: about 3 s of CPU).",
        ),
    ] = False,
    no_margins: Annotated[
        bool,
        typer.Option(
            "--no-margins",
            help="With --json, leave out the margins key (the speed loop's phase and gain "
            "margins by injection over the coarse grid, in process: about 25 s of CPU).",
        ),
    ] = False,
    no_thermal: Annotated[
        bool,
        typer.Option(
            "--no-thermal",
            help="With --json, leave out the thermal key (the host's sensorless temperature "
            "against a plant that heats: 40 s of simulated time at 10 kHz in process, about a "
            "minute of CPU).",
        ),
    ] = False,
) -> None:
    """Run the paper's scenarios for the baseline and the improved scheme and compare them."""
    out_dir_or_fail("--plot", plot)  # before the runs: a bad DIR is found in a second
    if matrix:
        run_matrix_command(matrix_motor, controller, json_out, plot)
        return

    scenarios = {sc.name: sc for sc in map(scenario_or_fail, scenario or PAPER_SCENARIOS)}
    controllers = {c: controller_from_option(c) for c in controller or PRESETS}
    in_range_or_fail("--seed", seed, SEED)
    mf = motor_from_option(motor)
    bench = BenchConfig(T_s=sample_period(rate), encoder=mf.encoder, seed=seed)
    result = _run_paper(scenarios, controllers, mf.motor, bench, in_process)
    if plot is not None:
        where = "in process (no bus)" if in_process else "embedded virtual bus (lockstep)"
        setting = Setting(motor_name(motor), bench.inverter.u_dc, rate, where)
        for path in plot_paper_figures(result.traces, plot, result.metrics, scenarios, setting):
            stderr.print(f"wrote {path}")
    if json_out:
        out = _paper_json(result, mf, rate, list(controllers), in_process, not no_modes)
        if not no_limit_cycle_lowl:
            out["limit_cycle_lowl"] = limit_cycle_json()
        if not no_margins:
            out["margins"] = margins_json()
        if not no_thermal:
            out["thermal"] = thermal_json()
        print_json(out)
        return
    for sc_name, by_ctrl in result.metrics.items():
        typer.echo("")
        Console(emoji=False).print(_metrics_table(scenarios[sc_name], by_ctrl))


def _paper_json(
    result: ExperimentResult,
    mf: MotorFile,
    rate: float,
    controllers: list[str],
    in_process: bool,
    modes: bool,
) -> dict[str, Any]:
    """``drive bench control --json``'s object (docs/json.md), with ``modes`` if asked."""
    out: dict[str, Any] = {
        "scenarios": result.metrics,
        "motor": motor_json(mf.motor),
        "sample_rate_hz": rate,
        "controllers": controllers,
        "path": "in_process" if in_process else "lockstep_virtual_bus",
    }
    if modes:
        out["modes"] = modes_json()
    return out


MODE_SCHEMES = ("baseline", "improved")
"""The presets the modes key compares."""


def modes_json(setup: ModeBench | None = None) -> dict[str, Any]:
    """The ``modes`` key: ``run_modes`` of both schemes on Table 1's motor and encoder (what
    the issue's targets are for, whatever ``--motor`` the scenarios ran), its rated torque
    k_t i_rated (15 N m; docs/json.md)."""
    setup = setup or ModeBench()
    motor = MotorParams()
    controllers = {c: controller_from_option(c) for c in MODE_SCHEMES}
    rated = motor.k_t * TABLE_1_LIMITS.rated_current
    figures = run_modes(controllers, motor, EncoderParams(), rated, setup)
    return {
        "setup": {**setup.json(), "rated_torque_nm": rated, "path": "in_process"},
        **{c: {rate: f.json() for rate, f in by_rate.items()} for c, by_rate in figures.items()},
    }


def limit_cycle_json() -> dict[str, Any]:
    """The ``limit_cycle_lowl`` key: ``limit_cycle_cells`` of both schemes on the low-inductance
    outrunner at 10 kHz, the worst cell's figures first (docs/json.md)."""
    cells = limit_cycle_cells({c: controller_from_option(c) for c in MODE_SCHEMES})
    return {
        "motor": motor_json(LOWL_MOTOR),
        "inverter": {"u_dc_v": LOWL_INVERTER.u_dc, "t_dead_s": LOWL_INVERTER.t_dead},
        "inverter_model": "pwm",
        "sample_rate_hz": 1e4,
        "speed_pp_true_rpm": max(c.result.speed_pp_true_rpm for c in cells),
        "current_line_max_a": max(c.result.current_line_max_a for c in cells),
        "cells": [
            {
                "controller": c.scheme,
                "speed_rpm": c.speed_rpm,
                "speed_pp_true_rpm": c.result.speed_pp_true_rpm,
                "current_line_max_a": c.result.current_line_max_a,
                "current_line_hz": c.result.line_hz,
            }
            for c in cells
        ],
    }


def margins_json(grid: MarginGrid = COARSE_GRID) -> dict[str, Any]:
    """The ``margins`` key: the speed loop's margins by injection over ``grid`` (by default
    the coarse one; ``benchmarks/margins.py`` runs the full grid), both schemes' presets on
    Table 1's motor and encoder (docs/json.md)."""
    presets = {c: controller_from_option(c) for c in grid.schemes}
    return run_margins(grid, presets, MotorParams()).json()


THERMAL_SCHEME = "improved"
"""The preset the thermal key runs."""


def thermal_json(setup: ThermalBench | None = None) -> dict[str, Any]:
    """The ``thermal`` key: ``run_thermal`` of the improved scheme on Table 1's motor, its
    ratings and the bench's inverter (whatever ``--motor`` the scenarios ran; docs/json.md)."""
    setup = setup or ThermalBench()
    rig = Rig(
        MotorParams(),
        TABLE_1_LIMITS,
        InverterParams(t_dead=T_DEAD_DEFAULT),
        EncoderParams(),
        controller_from_option(THERMAL_SCHEME),
    )
    setting = {"controller": THERMAL_SCHEME, "motor": motor_json(rig.motor)}
    return {"setup": {**setup.json(), **setting}, **run_thermal(rig, setup).json()}


def _run_paper(
    scenarios: dict[str, Scenario],
    controllers: dict[str, ControllerConfig],
    motor: MotorParams,
    bench: BenchConfig,
    in_process: bool,
) -> ExperimentResult:
    """Every scenario with every controller, in process or over the bus, with a progress bar."""
    with progress_bar() as progress:
        task = progress.add_task("bench control", total=len(scenarios) * len(controllers))

        def advance(sc: str, c: str) -> None:
            progress.update(task, advance=1, description=f"{sc} / {c}", refresh=True)

        return run_experiments(
            scenarios.values(),
            controllers,
            motor,
            bench,
            runner=run_in_process if in_process else bus_runner,
            progress=advance,
        )


def _metrics_table(sc: Scenario, by_ctrl: dict[str, dict[str, float | bool]]) -> Table:
    """A scenario's metrics (rows) by controller (columns)."""
    table = Table(title=f"{sc.name}: {sc.description}")
    table.add_column("metric")
    for c in by_ctrl:
        table.add_column(c, justify="right")
    for key in next(iter(by_ctrl.values())):
        table.add_row(key, *(table_cell(by_ctrl[c][key]) for c in by_ctrl))
    return table


EXAMPLE_MOTORS = Path(__file__).resolve().parents[1] / "examples" / "motors"
"""The example motor files the matrix runs by default."""


def run_matrix_command(
    motors: list[Path] | None, controller: list[str] | None, json_out: bool, plot: Path | None
) -> None:
    """``drive bench control --matrix``: see ``sim_backend.experiments.matrix``."""
    paths = motors or sorted(EXAMPLE_MOTORS.glob("*.toml"))
    if not paths:
        fail(f"no motor files in {EXAMPLE_MOTORS}; give --matrix-motor FILE")
    for path in paths:
        motor_from_option(path)  # one line and exit 2 for a bad file, before anything runs
    if plot is not None:
        check_output_file(plot / "matrix.png", "--plot")
    controllers = {c: controller_from_option(c) for c in controller or PRESETS}
    total = len(paths) * len(RATES_HZ) * len(controllers)
    with progress_bar() as progress:
        task = progress.add_task("bench control --matrix", total=total)

        def advance(cell: Cell) -> None:
            what = f"{cell.motor} {cell.rate_hz:g} Hz {cell.preset}"
            progress.update(task, advance=1, description=what, refresh=True)

        cells = run_matrix(paths, controllers, progress=advance)
    if plot is not None:
        path = plot / "matrix.png"
        plot_matrix(cells, path)
        stderr.print(f"wrote {path}")
    if json_out:
        print_json(
            {
                "matrix": [c.json() for c in cells],
                "motors": [p.stem for p in paths],
                "rates_hz": list(RATES_HZ),
                "controllers": list(controllers),
                "path": "lockstep_virtual_bus",
            }
        )
        return
    Console(emoji=False).print(_matrix_table(cells))


def _matrix_table(cells: list[Cell]) -> Table:
    """One row per cell of the matrix."""
    table = Table(title="matrix: load step at 0.1 top speed, true shaft speed")
    for col in ("motor", "rate Hz", "preset", "stable", "error r/min", "dip r/min"):
        table.add_column(col)
    for col in ("recovery s", "u_q hf V", "i_q hf A", "faults / refused"):
        table.add_column(col)
    for c in cells:
        table.add_row(
            c.motor,
            f"{c.rate_hz:g}",
            c.preset,
            table_cell(c.stable) if c.refused is None else "-",
            *(table_cell(v) for v in (c.speed_error_rpm, c.dip_true_rpm, c.recovery_true_s)),
            table_cell(c.uq_hf_rms_v),
            table_cell(c.iq_hf_rms_a),
            c.refused or " ".join(c.faults),
        )
    return table


PLACEMENT_S = Range(1.0, 600.0, "s")
"""``drive bench loop --placement-s``."""


@app.command("loop")
def loop(
    json_out: JsonOut = False,
    plot: Annotated[
        Path | None, typer.Option("--plot", help="Write the latency histogram PNG to DIR.")
    ] = None,
    rate: Annotated[float, typer.Option("--rate", help="Real-time test rate, Hz.")] = 2000.0,
    periods: Annotated[
        int, typer.Option("--periods", help="Real-time test length, periods.")
    ] = 20_000,
    lockstep_s: Annotated[
        float, typer.Option("--lockstep-s", help="Simulated seconds per lockstep run.")
    ] = 1.0,
    repeats: Annotated[int, typer.Option("--repeats", help="Runs per figure (median).")] = 5,
    no_realtime: Annotated[
        bool,
        typer.Option(
            "--no-realtime", help="Skip the two-process real-time tests (the placement's too)."
        ),
    ] = False,
    placement_s: Annotated[
        float,
        typer.Option(
            "--placement-s",
            help="Seconds of each placement case (host_1000, drive_1000, drive_250: drive sim"
            " --realtime and drive run in two processes, a 5 N m load step at 300 r/min).",
        ),
    ] = 60.0,
    placement_load: Annotated[
        int,
        typer.Option(
            "--placement-load",
            help="Busy processes (nice 19) behind the placement cases; they start once the"
            " 1-minute load average reaches this many (or after 2 min). 0: none.",
        ),
    ] = 4,
    no_placement: Annotated[
        bool, typer.Option("--no-placement", help="Skip the placement cases (the key placement).")
    ] = False,
) -> None:
    """Throughput and timing of the stack: lockstep, per-part costs, real-time latency."""
    from cli.placements import run_placements
    from sim_backend.experiments import axes_cpu, perf, placement_bench

    if repeats < 1 or periods < 100 or not lockstep_s > 0:
        fail("--repeats must be >= 1, --periods >= 100 and --lockstep-s > 0")
    in_range_or_fail("--repeats", repeats, Range(1, 100, integer=True))
    in_range_or_fail("--periods", periods, Range(100, MAX_RUN_PERIODS, integer=True))
    in_range_or_fail("--lockstep-s", lockstep_s, Range(0.0, 600.0, "s", open_lo=True))
    in_range_or_fail("--placement-s", placement_s, PLACEMENT_S)
    in_range_or_fail("--placement-load", placement_load, Range(0, 16, integer=True))
    sample_period(rate)
    out_dir_or_fail("--plot", plot)
    steps = ["control step", "codec", "plant", "bus frame", "lockstep"]
    if not no_realtime:
        steps += [
            f"real time at {rate:g} Hz ({periods} periods)",
            f"transport alone at {rate:g} Hz",
            "scheduling gaps (one, then two busy cores)",
        ]
    cpu_step = len(steps)
    steps.append("host CPU of 1, 2 and 4 axes, filtered and not")
    placement = not (no_realtime or no_placement)
    if placement:
        steps.append(f"placements under load ({len(placement_bench.CASES)} x {placement_s:g} s)")
    with progress_bar() as progress:
        task = progress.add_task("bench loop", total=len(steps))

        def done(i: int) -> None:
            progress.update(
                task,
                completed=i + 1,
                description=steps[min(i + 1, len(steps) - 1)],
                refresh=True,
            )

        control = perf.control_step_us(repeats=repeats)
        done(0)
        codec_us = perf.codec_roundtrip_us(repeats=repeats)
        done(1)
        plant = perf.plant_step_us(repeats=repeats)
        done(2)
        bus_us = perf.bus_frame_us(repeats=repeats)
        done(3)
        ls = perf.lockstep(lockstep_s, repeats)
        done(4)
        rt = floor = gaps = None
        if not no_realtime:
            rt = perf.realtime(rate, periods)
            done(5)
            floor = perf.transport(rate, periods)
            done(6)
            gaps = {
                "one_busy_cpu": perf.scheduling_gaps(busy_cpus=1),
                "two_busy_cpus": perf.scheduling_gaps(busy_cpus=2),
            }
            done(7)
        axes = axes_cpu.measure(lockstep_s, repeats)
        done(cpu_step)
        placed = {"placement": run_placements(placement_s, placement_load)} if placement else {}
        done(len(steps) - 1)
    parts = perf.PartCosts(control_us=control, codec_us=codec_us, plant_us=plant, bus_us=bus_us)
    out = perf.report(parts, ls, rt, floor, gaps)
    out["axes_cpu"] = axes.to_dict()
    out.update(placed)
    if rt is not None and plot is not None:
        from cli.plots import plot_latency_histogram

        plot.mkdir(parents=True, exist_ok=True)
        path = plot / "latency_histogram.png"
        plot_latency_histogram(rt.latency_us, rt.rate_hz, path, floor.latency_us if floor else None)
        stderr.print(f"wrote {path}")
    if json_out:
        print_json(out)
        return
    table = Table(title="drive bench loop (medians)")
    table.add_column("figure")
    table.add_column("value", justify="right")
    for key, value in _flat(out):
        table.add_row(key, table_cell(value))
    Console(emoji=False).print(table)


def _flat(obj: dict[str, Any], prefix: str = "") -> list[tuple[str, Any]]:
    """The scalars of a nested report as (dotted key, value) rows: a table cell never holds a
    dict; lists and the latency histogram are left to the JSON and the plot."""
    rows: list[tuple[str, Any]] = []
    for key, value in obj.items():
        if key == "histogram_us":
            continue
        if isinstance(value, dict):
            rows += _flat(value, f"{prefix}{key}.")
        elif not isinstance(value, list):
            rows.append((f"{prefix}{key}", value))
    return rows
