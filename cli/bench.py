"""`drive bench control`: the paper's experiments, baseline against improved."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.progress import Progress
from rich.table import Table

from cli.common import fail, motor_from_option, print_json, sample_period, stderr
from cli.plots import plot_paper_figures
from drive.controller import ControllerConfig
from drive.params import MotorParams
from drive.presets import PRESETS
from drive.trace import Trace
from sim_backend.bus_run import run_lockstep
from sim_backend.closed_loop import BenchConfig, run_in_process
from sim_backend.experiments import motor_json, run_experiments
from sim_backend.scenarios import PAPER_SCENARIOS, Scenario

app = typer.Typer(help="Benchmarks: the paper's experiments and the stack's speed.")


def bus_runner(
    sc: Scenario, cfg: ControllerConfig, motor: MotorParams, bench: BenchConfig
) -> Trace:
    """One scenario through the whole stack: host and simulated ECU on a virtual bus."""
    return run_lockstep(sc, cfg, motor, bench).trace


def _fmt(v: object) -> str:
    if isinstance(v, bool):
        return "yes" if v else "NO"
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


@app.command("control")
def control(
    json_out: Annotated[
        bool, typer.Option("--json", help="Print one JSON object on stdout.")
    ] = False,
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
    motor: Annotated[Path | None, typer.Option("--motor", help="Motor file (TOML).")] = None,
    rate: Annotated[float, typer.Option("--rate", help="Control rate, Hz.")] = 10_000.0,
    seed: Annotated[int, typer.Option("--seed", help="Sensor-noise seed.")] = 0,
    in_process: Annotated[
        bool,
        typer.Option(
            "--in-process", help="Skip the bus: controller and plant in one loop (the reference)."
        ),
    ] = False,
) -> None:
    """Run the paper's scenarios for the baseline and the improved scheme and compare them."""

    names = scenario or list(PAPER_SCENARIOS)
    unknown = [n for n in names if n not in PAPER_SCENARIOS]
    if unknown:
        fail(f"unknown scenario {unknown[0]!r}; choose from {', '.join(PAPER_SCENARIOS)}")
    ctrl_names = controller or list(PRESETS)
    bad = [c for c in ctrl_names if c not in PRESETS]
    if bad:
        fail(f"unknown controller {bad[0]!r}; choose from {', '.join(PRESETS)}")
    mf = motor_from_option(motor)
    bench = BenchConfig(T_s=sample_period(rate), encoder=mf.encoder, seed=seed)
    total = len(names) * len(ctrl_names)
    with Progress(console=stderr, transient=True) as progress:
        task = progress.add_task("bench control", total=total)

        def advance(sc: str, c: str) -> None:
            progress.update(task, advance=1, description=f"{sc} / {c}")

        result = run_experiments(
            [PAPER_SCENARIOS[n] for n in names],
            {c: PRESETS[c] for c in ctrl_names},
            mf.motor,
            bench,
            runner=run_in_process if in_process else bus_runner,
            progress=advance,
        )
    if plot is not None:
        for path in plot_paper_figures(result.traces, plot):
            stderr.print(f"wrote {path}")
    if json_out:
        print_json(
            {
                "scenarios": result.metrics,
                "motor": motor_json(mf.motor),
                "sample_rate_hz": rate,
                "controllers": list(ctrl_names),
                "path": "in_process" if in_process else "lockstep_virtual_bus",
            }
        )
        return
    for sc_name, by_ctrl in result.metrics.items():
        table = Table(title=f"{sc_name}: {PAPER_SCENARIOS[sc_name].description}")
        table.add_column("metric")
        for c in by_ctrl:
            table.add_column(c, justify="right")
        for key in next(iter(by_ctrl.values())):
            table.add_row(key, *(_fmt(by_ctrl[c][key]) for c in by_ctrl))
        typer.echo("")
        from rich.console import Console

        Console().print(table)
