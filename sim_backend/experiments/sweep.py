"""Robustness maps: a scenario run over a grid of plant/model parameter ratios.

Every grid point is one full scenario run through the whole stack in lockstep, with the true
plant's parameters set to the point's ratios of the controller's model; a point is a pure
function of its inputs (``run_point``), here or on a Dask worker. What ``stable`` means for each
scenario kind (``MIN_HOLD_S``, ``STEP_TAIL_S``) is in docs/sweep.md. Dask is optional: imported
only inside the functions that need it.
"""

from __future__ import annotations

import itertools
import math
import os
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from can_protocol.errors import CannotRun, InvalidInput
from drive.control import PRESETS, MotorParams, preset
from drive.host import Trace
from sim_backend.experiments.bus_run import BusRunResult, run_lockstep
from sim_backend.experiments.closed_loop import BenchConfig
from sim_backend.experiments.metrics import (
    BAND_RPM,
    MIN_HOLD_S,
    POSITION_KEYS,
    SPEED_CHANGE_KEYS,
    smoothed_speed,
)
from sim_backend.experiments.scenarios import (
    RATIO,
    TRUE_SPEED_KEYS,
    MetricKind,
    PlantRatios,
    Scenario,
    find_scenario,
    true_key,
)

RATIO_NAMES: tuple[str, ...] = ("R", "L", "psi_f", "J", "B")
"""Parameters a grid may sweep: the fields of ``PlantRatios``."""

MAX_POINTS_PER_AXIS = 1000
"""An axis with more points is surely a typo (one run is a fraction of a second to seconds)."""

MAX_POINTS = 100_000
"""Points of a whole grid: every run is bounded."""

DASK_MISSING = "drive sweep needs Dask: pip install '.[cluster]'"
"""The one line a user sees when Dask is not installed."""

_HOST_METRIC_KEYS: dict[MetricKind, tuple[str, ...]] = {
    # What Scenario.evaluate returns per kind; a point that did not complete reports the same
    # keys as NaN, so every row of a sweep's table has the same columns. A test keeps this in
    # step with sim_backend.experiments.metrics.
    MetricKind.SPEED_STEP: ("overshoot_rpm", "settling_s", "rise_s"),
    MetricKind.LOAD_STEP: ("dip_rpm", "rise_rpm", "recovery_s", "id_pp_a"),
    MetricKind.RIPPLE: (
        "iq_pp_a",
        "iq_rms_ripple_a",
        "iq_mean_a",
        "id_pp_a",
        "iq_track_rms_a",
        "speed_pp_rpm",
        "speed_error_rpm",
    ),
    MetricKind.POSITION_MOVE: POSITION_KEYS,
    MetricKind.SPEED_RAMP: SPEED_CHANGE_KEYS,
}
METRIC_KEYS: dict[MetricKind, tuple[str, ...]] = {
    kind: (*keys, *(true_key(k) for k in TRUE_SPEED_KEYS[kind]))
    for kind, keys in _HOST_METRIC_KEYS.items()
}
"""Every key of a point's metrics: the host's, then the true shaft speed's (lockstep runs)."""

Metrics = dict[str, float | bool]


class GridError(InvalidInput):
    """A grid specification that cannot be used; the message is one line."""


class DaskMissingError(CannotRun):
    """Dask (``distributed``) is not installed; the message says how to get it."""


# ---------------------------------------------------------------------------------------------
# The grid


@dataclass(frozen=True)
class Axis:
    """One swept parameter.

    Parameters
    ----------
    name : str
        One of ``RATIO_NAMES``.
    values : tuple of float
        Ratios of the true plant's value to the controller's model, in sweep order.
    """

    name: str
    values: tuple[float, ...]


def _ratio(text: str, what: str, spec: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise GridError(f"{spec!r}: {what} {text!r} is not a number") from None
    if not (math.isfinite(value) and value > 0):
        raise GridError(f"{spec!r}: {what} must be a positive ratio, got {text}")
    if not RATIO.lo <= value <= RATIO.hi:
        raise GridError(f"{spec!r}: {what} must lie in {RATIO}, got {text}")
    return value


def parse_axis(spec: str) -> Axis:
    """An axis from ``NAME=START:STOP:N`` (N evenly spaced ratios, both ends included).

    ``NAME=VALUE`` is a single point. Values are rounded to 12 significant digits, so that
    ``0.8:1.5:5`` gives 1.15 and not 1.1500000000000001 in tables and labels.

    Raises
    ------
    GridError
        With one line naming the problem.
    """
    name, sep, rng = spec.partition("=")
    name = name.strip()
    if not sep or not name:
        raise GridError(f"{spec!r}: expected NAME=START:STOP:N, e.g. L=0.5:2.0:7")
    if name not in RATIO_NAMES:
        raise GridError(
            f"{spec!r}: unknown parameter {name!r}; choose from " + ", ".join(RATIO_NAMES)
        )
    parts = rng.split(":")
    if len(parts) == 1:
        return Axis(name, (_ratio(parts[0], "value", spec),))
    if len(parts) != 3:
        raise GridError(f"{spec!r}: expected NAME=START:STOP:N, e.g. L=0.5:2.0:7")
    start = _ratio(parts[0], "START", spec)
    stop = _ratio(parts[1], "STOP", spec)
    try:
        n = int(parts[2])
    except ValueError:
        raise GridError(f"{spec!r}: N {parts[2]!r} is not a whole number") from None
    if not 1 <= n <= MAX_POINTS_PER_AXIS:
        raise GridError(f"{spec!r}: N must lie between 1 and {MAX_POINTS_PER_AXIS}")
    if n == 1 and start != stop:
        raise GridError(f"{spec!r}: N = 1 needs START = STOP (or give NAME=VALUE)")
    values = tuple(float(f"{v:.12g}") for v in np.linspace(start, stop, n))
    return Axis(name, values)


@dataclass(frozen=True)
class Grid:
    """The swept parameters; points are the Cartesian product, the first axis outermost."""

    axes: tuple[Axis, ...]

    def __post_init__(self) -> None:
        if not self.axes:
            raise GridError("give at least one parameter, NAME=START:STOP:N")
        names = [a.name for a in self.axes]
        for n in names:
            if names.count(n) > 1:
                raise GridError(f"{n} is given more than once")
        points = math.prod(len(a.values) for a in self.axes)
        if points > MAX_POINTS:
            raise GridError(f"the grid has {points} points; at most {MAX_POINTS}")

    @classmethod
    def parse(cls, specs: Sequence[str]) -> Grid:
        """A grid from ``--param`` strings, in the order given."""
        return cls(tuple(parse_axis(s) for s in specs))

    @property
    def names(self) -> tuple[str, ...]:
        """The swept parameters' names, in axis order."""
        return tuple(a.name for a in self.axes)

    def points(self) -> list[dict[str, float]]:
        """Every grid point as ``{name: ratio}``, in grid order."""
        return [
            dict(zip(self.names, combo, strict=True))
            for combo in itertools.product(*(a.values for a in self.axes))
        ]

    def __len__(self) -> int:
        return math.prod(len(a.values) for a in self.axes)


# ---------------------------------------------------------------------------------------------
# One point


@dataclass(frozen=True)
class PointTask:
    """Everything one grid point's run depends on: picklable, for a worker process.

    Parameters
    ----------
    scenario : Scenario
        The scenario, with its duration already set.
    params : dict of str to float
        The swept ratios of this point.
    controller : str
        A preset name of ``drive.control.presets.PRESETS``.
    seed : int
        Sensor-noise seed.
    motor : MotorParams
        The controller's model of the motor.
    bench : BenchConfig
        The bench (sampling period, encoder, inverter); its seed is replaced by ``seed``.
    """

    scenario: Scenario
    params: dict[str, float]
    controller: str
    seed: int = 0
    motor: MotorParams = field(default_factory=MotorParams)
    bench: BenchConfig = field(default_factory=BenchConfig)


@dataclass(frozen=True)
class PointResult:
    """The outcome of one grid point.

    Parameters
    ----------
    scenario : str
        Scenario name.
    params : dict of str to float
        The swept ratios (true plant / controller model).
    plant : dict of str to float
        All five ratios of the run: the swept ones, and the scenario's own for the others.
    controller : str
        Preset name.
    metrics : dict of str to float or bool
        The scenario's figures of merit, ``completed`` and ``stable`` (module docstring).
    faults : tuple of str
        Faults the host saw (and the ECU's latched fault if the host missed it).
    """

    scenario: str
    params: dict[str, float]
    plant: dict[str, float]
    controller: str
    metrics: Metrics
    faults: tuple[str, ...]


STEP_TAIL_S = 0.1
"""Run time a step scenario needs after its last event, s: room to settle and then hold the
band for ``MIN_HOLD_S`` (the baseline recovers from the 5 N m step in about 70 ms). A shorter run
would call a loop still recovering unstable."""


def min_tail_s(kind: MetricKind) -> float:
    """Least run time after a scenario's last event, s, for its metrics and ``stable``.

    A ripple window needs some data (``MIN_HOLD_S``); a step needs ``STEP_TAIL_S`` to settle.
    """
    return MIN_HOLD_S if kind is MetricKind.RIPPLE else STEP_TAIL_S


def resolve_scenario(scenario: str | Scenario, duration: float | None = None) -> Scenario:
    """A scenario by name or file (``find_scenario``; a Scenario as is), with ``duration``
    applied.

    Raises
    ------
    InvalidInput
        Unknown name, or a duration that ends less than ``min_tail_s`` after the scenario's
        last event.
    """
    if isinstance(scenario, str):
        scenario = find_scenario(scenario)
    if duration is not None:
        scenario = replace(scenario, duration=duration)
    last = max(scenario.events, default=0.0)
    need = last + min_tail_s(scenario.kind)
    # A little slack: 0.1 + 0.02 is 0.12000000000000001 in binary.
    if not (math.isfinite(scenario.duration) and scenario.duration >= need - 1e-9):
        raise InvalidInput(
            f"duration {scenario.duration:g} s is too short for {scenario.name}: its last event "
            f"is at {last:g} s, so give at least {need:g} s"
        )
    return scenario


def _completed(run: BusRunResult, periods: int) -> bool:
    trace = run.trace
    if run.host.faults or run.ecu_fault != "NONE" or len(trace) != periods:
        return False
    return all(bool(np.all(np.isfinite(trace[s]))) for s in ("speed_rpm", "i_d", "i_q"))


def settled_at_end(trace: Trace) -> bool:
    """Whether the averaged speed stays within the band of its reference for the last 20 ms."""
    tail = trace.t >= trace.t[-1] - MIN_HOLD_S
    err = smoothed_speed(trace)[tail] - trace["speed_ref_rpm"][tail]
    return bool(np.all(np.abs(err) <= BAND_RPM))


def assess(scenario: Scenario, run: BusRunResult, T_s: float) -> Metrics:
    """Figures of merit of one run, with ``completed`` and ``stable`` (module docstring)."""
    periods = round(scenario.duration / T_s)
    if not _completed(run, periods):
        out: Metrics = dict.fromkeys(METRIC_KEYS[scenario.kind], math.nan)
        out["completed"] = False
        out["stable"] = False
        return out
    out = scenario.evaluate(run.trace)
    if scenario.kind is MetricKind.RIPPLE:
        stable = bool(out.pop("stable"))
    elif scenario.kind is MetricKind.POSITION_MOVE:  # the true angle back on the target
        stable = math.isfinite(out["settling_s"])
    else:
        stable = settled_at_end(run.trace)
    out["completed"] = True
    out["stable"] = stable
    return out


def run_task(task: PointTask) -> PointResult:
    """Run one grid point over a fresh virtual bus (what a Dask worker executes)."""
    plant = replace(task.scenario.plant, **task.params)
    scenario = replace(task.scenario, plant=plant)
    bench = replace(task.bench, seed=task.seed)
    # run_lockstep opens a unique channel (pid and counter) per run: points running side by
    # side in one process, or in several, never hear each other's frames.
    run = run_lockstep(scenario, preset(task.controller), task.motor, bench)
    faults = list(run.host.faults)
    if run.ecu_fault != "NONE" and run.ecu_fault not in faults:
        faults.append(run.ecu_fault)
    return PointResult(
        scenario=scenario.name,
        params=dict(task.params),
        plant={n: float(getattr(plant, n)) for n in RATIO_NAMES},
        controller=task.controller,
        metrics=assess(scenario, run, bench.T_s),
        faults=tuple(faults),
    )


def run_point(
    scenario: str | Scenario,
    params: dict[str, float],
    controller: str,
    duration: float | None = None,
    seed: int = 0,
    *,
    motor: MotorParams | None = None,
    bench: BenchConfig | None = None,
) -> PointResult:
    """One grid point: the scenario with the plant at ``params`` (ratios), through the stack.

    Parameters
    ----------
    scenario : str or Scenario
        A paper scenario's name or a Scenario.
    params : dict of str to float
        Plant/model ratios by name (``R``, ``L``, ``psi_f``, ``J``, ``B``); the others keep the
        scenario's own ratios.
    controller : str
        ``baseline``, ``improved`` or ``improved_paper``.
    duration : float or None
        Length of the run, s; the scenario's own by default.
    seed : int
        Sensor-noise seed.
    motor, bench
        The controller's motor model (Table 1 by default) and the bench.
    """
    unknown = [n for n in params if n not in RATIO_NAMES]
    if unknown:
        raise InvalidInput(
            f"unknown parameter {unknown[0]!r}; choose from {', '.join(RATIO_NAMES)}"
        )
    PlantRatios(**params)  # refuses a ratio that is not a positive number
    sc = resolve_scenario(scenario, duration)
    return run_task(
        PointTask(
            sc, dict(params), controller, seed, motor or MotorParams(), bench or BenchConfig()
        )
    )


# ---------------------------------------------------------------------------------------------
# The sweep and its executors


@dataclass(frozen=True)
class Sweep:
    """A scenario over a grid, for one or more controllers."""

    scenario: Scenario
    grid: Grid
    controllers: tuple[str, ...]
    seed: int = 0
    motor: MotorParams = field(default_factory=MotorParams)
    bench: BenchConfig = field(default_factory=BenchConfig)

    def __post_init__(self) -> None:
        if not self.controllers:
            raise InvalidInput(f"no controller; choose from {', '.join(PRESETS)}")
        for name in self.controllers:
            preset(name)

    def tasks(self) -> list[PointTask]:
        """Every run, in sweep order: controller outermost, then the grid's order."""
        return [
            PointTask(self.scenario, p, c, self.seed, self.motor, self.bench)
            for c in self.controllers
            for p in self.grid.points()
        ]


Progress = Callable[[int, int], None]
"""Called with (points done, points in all) after each point."""


def run_serial(tasks: Sequence[PointTask], progress: Progress | None = None) -> list[PointResult]:
    """Every task in this process, one after the other (no Dask)."""
    out = []
    for i, task in enumerate(tasks):
        out.append(run_task(task))
        if progress is not None:
            progress(i + 1, len(tasks))
    return out


def run_on_client(
    client: Any, tasks: Sequence[PointTask], progress: Progress | None = None
) -> list[PointResult]:
    """Every task on a Dask cluster; results in task order, whatever order they finish in.

    Parameters
    ----------
    client : distributed.Client
        Connected to the cluster's scheduler.
    """
    from distributed import as_completed

    # pure=False: each point is its own task even if two happen to be equal (the grid has no
    # duplicates, and hashing the arguments to deduplicate buys nothing).
    futures = client.map(run_task, list(tasks), pure=False)
    where = {f.key: i for i, f in enumerate(futures)}
    results: list[PointResult | None] = [None] * len(futures)
    try:
        for done, (fut, res) in enumerate(as_completed(futures, with_results=True), start=1):
            results[where[fut.key]] = res
            if progress is not None:
                progress(done, len(futures))
    finally:
        client.cancel(futures)
    assert all(r is not None for r in results)
    return [r for r in results if r is not None]


def require_dask() -> None:
    """Raise ``DaskMissingError`` unless ``distributed`` can be imported."""
    import importlib.util

    if importlib.util.find_spec("distributed") is None:
        raise DaskMissingError(DASK_MISSING)


def default_workers() -> int:
    """Worker processes of the default local cluster: one per core of this machine."""
    return os.cpu_count() or 1


@contextmanager
def dask_client(scheduler: str | None = None, workers: int | None = None) -> Iterator[Any]:
    """A Dask client: on the scheduler at ``scheduler``, or on a local cluster started here.

    The local cluster has ``workers`` single-threaded worker processes (one per core by
    default): the lockstep run is pure Python, so threads in one process would serialise on the
    GIL. Everything started here is closed on exit.

    Raises
    ------
    DaskMissingError
        Dask is not installed.
    OSError
        The scheduler cannot be reached (``distributed`` raises a TimeoutError, an OSError).
    """
    require_dask()
    from distributed import Client, LocalCluster

    if scheduler is not None:
        with Client(scheduler, timeout="10s") as client:
            yield client
        return
    with (
        LocalCluster(
            n_workers=workers or default_workers(),
            threads_per_worker=1,
            processes=True,
            host="127.0.0.1",
            dashboard_address=None,
        ) as cluster,
        Client(cluster) as client,
    ):
        yield client
