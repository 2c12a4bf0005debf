"""`drive sweep`: robustness maps, a scenario over a grid of plant/model parameter ratios.

Each grid point is a full run through the whole stack (``sim_backend.experiments.sweep``); the
points run on Dask: a local cluster of worker processes by default, an existing cluster with
``--scheduler``, or serially in this process with ``--local``. The results do not depend on which:
every point has its own seed and virtual bus, and the table is kept in grid order.
"""

from __future__ import annotations

import csv
import io
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.console import Console
from rich.progress import BarColumn, TextColumn, TimeElapsedColumn, TimeRemainingColumn
from rich.table import Table

from cli.common import (
    SEED,
    JsonOut,
    RateOpt,
    atomic_path,
    atomic_write_text,
    check_output_file,
    fail,
    in_range_or_fail,
    motor_from_option,
    out_dir_or_fail,
    periods_or_fail,
    print_json,
    progress_bar,
    sample_period,
    scenario_or_fail,
    stderr,
    table_cell,
)
from cli.plots import plot_sweep
from drive.control import preset
from drive.files import MotorFile, Range
from sim_backend.experiments import (
    DURATION,
    METRIC_KEYS,
    RATIO_NAMES,
    BenchConfig,
    Grid,
    GridError,
    MetricKind,
    PointResult,
    Sweep,
    dask_client,
    default_workers,
    motor_json,
    require_dask,
    resolve_scenario,
    run_on_client,
    run_serial,
)

WORKERS = Range(1, 256, integer=True)
"""``--workers`` of a local cluster."""

BOTH = ("baseline", "improved")
"""What ``--controller both`` stands for."""

HEADLINE: dict[MetricKind, tuple[str, ...]] = {
    MetricKind.RIPPLE: ("iq_pp_a", "iq_rms_ripple_a", "speed_error_rpm"),
    MetricKind.LOAD_STEP: ("dip_rpm", "recovery_s", "rise_rpm"),
    MetricKind.SPEED_STEP: ("overshoot_rpm", "settling_s"),
    MetricKind.POSITION_MOVE: ("following_error_max_turn", "settling_s", "final_error_turn"),
    MetricKind.SPEED_RAMP: ("following_error_max_true_rpm", "settling_true_s"),
}
"""Columns of the terminal table (the JSON and --out have every metric)."""


# ---------------------------------------------------------------------------------------------
# Options


def _controllers(names: Sequence[str]) -> tuple[str, ...]:
    out: list[str] = []
    for n in names:
        for c in BOTH if n == "both" else (n,):
            try:
                preset(c)
            except ValueError as exc:
                fail(f"--controller: {exc} (or both)")
            if c not in out:
                out.append(c)
    return tuple(out)


def _table_format(path: Path) -> str:
    suffix = path.suffix.lower()
    if suffix == ".csv":
        return "csv"
    if suffix == ".parquet":
        try:
            import pyarrow  # noqa: F401
        except ImportError:
            fail("--out FILE.parquet needs pyarrow: pip install 'pmsm-drive[parquet]' (or a .csv)")
        return "parquet"
    fail(f"--out {path}: give a .csv or a .parquet file")


# ---------------------------------------------------------------------------------------------
# The table


def table_rows(results: Sequence[PointResult]) -> list[dict[str, Any]]:
    """One flat row per point: scenario, controller, the five ratios, metrics, faults."""
    rows = []
    for r in results:
        row: dict[str, Any] = {"scenario": r.scenario, "controller": r.controller}
        row.update({n: r.plant[n] for n in RATIO_NAMES})
        row.update(r.metrics)
        row["faults"] = ";".join(r.faults)
        rows.append(row)
    return rows


def write_table(results: Sequence[PointResult], path: Path, fmt: str) -> None:
    """The sweep's table as CSV (floats in full precision) or Parquet, written atomically."""
    rows = table_rows(results)
    path.parent.mkdir(parents=True, exist_ok=True)
    if fmt == "parquet":
        import pyarrow as pa
        import pyarrow.parquet as pq

        with atomic_path(path) as tmp:
            pq.write_table(pa.Table.from_pylist(rows), tmp)
        return
    f = io.StringIO(newline="")
    w = csv.DictWriter(f, fieldnames=list(rows[0]))
    w.writeheader()
    # repr of a float round-trips exactly; the table is the sweep's record, not a summary.
    w.writerows({k: repr(v) if isinstance(v, float) else v for k, v in row.items()} for row in rows)
    atomic_write_text(path, f.getvalue())


# ---------------------------------------------------------------------------------------------
# The command


def _summary(results: Sequence[PointResult], ctrls: Sequence[str]) -> dict[str, dict[str, int]]:
    out = {}
    for c in ctrls:
        mine = [r for r in results if r.controller == c]
        out[c] = {
            "points": len(mine),
            "completed": sum(bool(r.metrics["completed"]) for r in mine),
            "stable": sum(bool(r.metrics["stable"]) for r in mine),
        }
    return out


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {text[0] if text else ''}"


def sweep(
    scenario: Annotated[
        str, typer.Option("--scenario", "-s", help="A paper scenario's name or a TOML file.")
    ],
    param: Annotated[
        list[str],
        typer.Option(
            "--param",
            "-p",
            help="NAME=START:STOP:N, a ratio plant/model swept over N values (repeatable); "
            "NAME is one of R, L, psi_f, J, B.",
        ),
    ],
    controller: Annotated[
        list[str] | None,
        typer.Option(
            "--controller",
            help="baseline, improved, baseline_2dof, baseline_robust, baseline_paper,"
            " improved_paper or both (repeatable).",
        ),
    ] = None,
    duration: Annotated[
        float | None, typer.Option("--duration", help="Length of each run, s.")
    ] = None,
    json_out: JsonOut = False,
    plot: Annotated[
        Path | None, typer.Option("--plot", help="Write heat maps (PNG) to DIR.")
    ] = None,
    out: Annotated[
        Path | None, typer.Option("--out", help="Write the table to FILE.csv or FILE.parquet.")
    ] = None,
    scheduler: Annotated[
        str | None,
        typer.Option("--scheduler", help="Run on an existing Dask cluster: tcp://HOST:PORT."),
    ] = None,
    local: Annotated[
        bool, typer.Option("--local", help="No Dask: run the points one by one in this process.")
    ] = False,
    workers: Annotated[
        int | None,
        typer.Option("--workers", help="Worker processes of the local cluster (default: cores)."),
    ] = None,
    motor: Annotated[
        Path | None, typer.Option("--motor", help="The controller's motor model (TOML).")
    ] = None,
    rate: RateOpt = 10_000.0,
    seed: Annotated[int, typer.Option("--seed", help="Sensor-noise seed of every point.")] = 0,
) -> None:
    """Run a scenario over a grid of plant/model parameter ratios and map the results."""
    sw, fmt, mf = _plan(
        scenario,
        param,
        controller,
        duration,
        plot,
        out,
        scheduler,
        local,
        workers,
        motor,
        rate,
        seed,
    )
    results, executor, wall_s, run_s = _execute(sw, local, scheduler, workers)
    if out is not None and fmt is not None:
        write_table(results, out, fmt)
        stderr.print(f"wrote {out}")
    if plot is not None:
        for path in plot_sweep(results, sw, plot):
            stderr.print(f"wrote {path}")
    summary = _summary(results, sw.controllers)
    if json_out:
        print_json(
            {
                "scenario": sw.scenario.name,
                "description": sw.scenario.description,
                "kind": sw.scenario.kind.value,
                "duration_s": sw.scenario.duration,
                "seed": seed,
                "sample_rate_hz": rate,
                "grid": {a.name: list(a.values) for a in sw.grid.axes},
                "base_plant": {n: getattr(sw.scenario.plant, n) for n in RATIO_NAMES},
                "controllers": list(sw.controllers),
                "points": [
                    {
                        "params": r.params,
                        "plant": r.plant,
                        "controller": r.controller,
                        "metrics": r.metrics,
                        "faults": list(r.faults),
                    }
                    for r in results
                ],
                "summary": summary,
                "executor": executor,
                "wall_s": wall_s,
                "run_s": run_s,
                "points_per_s": len(results) / run_s if run_s > 0 else None,
                "motor": motor_json(mf.motor),
            }
        )
        return
    _print_report(results, sw, summary, executor, (wall_s, run_s))


def _plan(
    scenario: str,
    param: list[str],
    controller: list[str] | None,
    duration: float | None,
    plot: Path | None,
    out: Path | None,
    scheduler: str | None,
    local: bool,
    workers: int | None,
    motor: Path | None,
    rate: float,
    seed: int,
) -> tuple[Sweep, str | None, MotorFile]:
    """Every option checked, before any point runs: the sweep, the table's format (or None
    without ``--out``) and the controller's motor file; or exit 2 with one line."""
    if local and scheduler is not None:
        fail("give either --local or --scheduler, not both")
    if workers is not None and (local or scheduler is not None):
        fail("--workers sizes the local Dask cluster; it does not go with --local or --scheduler")
    if workers is not None:
        in_range_or_fail("--workers", workers, WORKERS)
    if duration is not None:
        in_range_or_fail("--duration", duration, DURATION)
    in_range_or_fail("--seed", seed, SEED)
    try:
        grid = Grid.parse(param)
    except GridError as exc:
        fail(f"--param: {exc}")
    ctrls = _controllers(controller or ["both"])
    named = scenario_or_fail(scenario)
    if named.torque is not None:
        fail(f"scenario {named.name} is a torque step: `drive run --scenario` runs it, not a sweep")
    sc = resolve_scenario(named, duration)
    fmt = _table_format(out) if out is not None else None
    out_dir_or_fail("--plot", plot)
    if out is not None:
        out_dir_or_fail("--out", out.parent)
        check_output_file(out)
    if not local:
        require_dask()
    mf = motor_from_option(motor)
    T_s = sample_period(rate)
    periods_or_fail(sc.duration, T_s)
    sw = Sweep(sc, grid, ctrls, seed, mf.motor, BenchConfig(T_s=T_s, encoder=mf.encoder))
    return sw, fmt, mf


def _execute(
    sw: Sweep, local: bool, scheduler: str | None, workers: int | None
) -> tuple[list[PointResult], dict[str, Any], float, float]:
    """Run every point with a progress bar: serially, on a local cluster or on ``scheduler``.

    Returns the results in grid order, the executor's description (``executor`` of the
    JSON), the wall-clock time and the time spent running points, s.
    """
    tasks = sw.tasks()
    progress = progress_bar(
        TextColumn("[bold]sweep {task.description}"),
        BarColumn(),
        TextColumn("{task.completed}/{task.total} done, {task.fields[left]} left"),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
    )
    task_id = progress.add_task(sw.scenario.name, total=len(tasks), left=len(tasks))

    def advance(done: int, total: int) -> None:
        progress.update(task_id, completed=done, left=total - done, refresh=True)

    executor: dict[str, Any]
    t0 = time.perf_counter()
    with progress:
        if local:
            executor = {"kind": "serial", "workers": 1, "scheduler": None}
            t_run = time.perf_counter()
            results = run_serial(tasks, advance)
        else:
            kind = "scheduler" if scheduler is not None else "local_cluster"
            try:
                with dask_client(scheduler, workers) as client:
                    executor = {
                        "kind": kind,
                        "workers": len(client.scheduler_info().get("workers", {})),
                        "scheduler": client.scheduler.address,
                    }
                    t_run = time.perf_counter()
                    results = run_on_client(client, tasks, advance)
            except (OSError, TimeoutError) as exc:
                where = scheduler or "the local cluster"
                fail(f"cannot reach the Dask scheduler at {where}: {_first_line(exc)}")
            except Exception as exc:
                # A point failed on a worker (e.g. a worker without this project installed).
                fail(f"the sweep failed on the cluster: {_first_line(exc)}")
    t_end = time.perf_counter()
    if executor["kind"] == "local_cluster" and not executor["workers"]:
        executor["workers"] = workers or default_workers()
    return results, executor, t_end - t0, t_end - t_run


def _print_report(
    results: Sequence[PointResult],
    sw: Sweep,
    summary: dict[str, dict[str, int]],
    executor: dict[str, Any],
    times: tuple[float, float],
) -> None:
    """The sweep as a terminal table, one line per preset, and the time it took."""
    sc, grid = sw.scenario, sw.grid
    wall_s, run_s = times
    console = Console(emoji=False)
    cols = [k for k in HEADLINE[sc.kind] if k in METRIC_KEYS[sc.kind]]
    table = Table(title=f"{sc.name}: {sc.description}")
    for n in grid.names:
        table.add_column(n, justify="right")
    table.add_column("controller")
    for k in cols:
        table.add_column(k, justify="right")
    table.add_column("stable")
    table.add_column("faults")
    for r in results:
        table.add_row(
            *(f"{r.params[n]:g}" for n in grid.names),
            r.controller,
            *(table_cell(r.metrics[k]) for k in cols),
            table_cell(r.metrics["stable"]),
            ", ".join(r.faults),
        )
    console.print(table)
    for c, s in summary.items():
        console.print(
            f"{c}: {s['stable']} of {s['points']} points stable, {s['completed']} completed"
        )
    console.print(
        f"{len(results)} points in {wall_s:.1f} s ({executor['kind']}, "
        f"{executor['workers']} worker(s); {len(results) / run_s:.2f} points/s once running)"
    )
