"""The `drive` command line."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from cli import bench
from cli.dbc import dbc
from cli.common import controller_from_option, motor_from_option, print_json, sample_period, stderr
from cli.plots import plot_run
from cli.run import resolve_scenario, write_trace_csv
from sim_backend.closed_loop import BenchConfig, run_in_process

app = typer.Typer(
    help="PMSM drive supervisor over CAN: commission, run, supervise and observe a drive.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=False,
)
app.add_typer(bench.app, name="bench")
app.command("dbc")(dbc)


@app.command()
def run(
    controller: Annotated[
        str, typer.Option("--controller", help="baseline, improved or improved_paper.")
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
        Path | None, typer.Option("--out", help="Write the trace (CSV) and a plot to DIR.")
    ] = None,
    json_out: Annotated[
        bool, typer.Option("--json", help="Print one JSON object on stdout.")
    ] = False,
    seed: Annotated[int, typer.Option("--seed", help="Sensor-noise seed.")] = 0,
) -> None:
    """Run the control loop against the embedded simulated ECU and report the scenario's metrics."""
    cfg = controller_from_option(controller)
    mf = motor_from_option(motor)
    sc = resolve_scenario(scenario, speed, duration)
    bench_cfg = BenchConfig(T_s=sample_period(rate), encoder=mf.encoder, seed=seed)
    stderr.print(f"running {sc.name} ({sc.description}) with {controller} for {sc.duration:g} s")
    trace = run_in_process(sc, cfg, mf.motor, bench_cfg)
    metrics = sc.evaluate(trace)
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        write_trace_csv(trace, out / "trace.csv")
        plot_run(trace, f"{sc.name} / {controller}", out / "run.png")
        stderr.print(f"wrote {out / 'trace.csv'} and {out / 'run.png'}")
    summary = {
        "controller": controller,
        "scenario": sc.name,
        "periods": len(trace),
        "metrics": metrics,
        "out_dir": str(out) if out is not None else None,
    }
    if json_out:
        print_json(summary)
    else:
        for k, v in metrics.items():
            typer.echo(f"{k:>20}: {v}")


if __name__ == "__main__":
    app()
