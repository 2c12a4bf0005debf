"""`drive run`: run the control loop for a scenario or a held speed, and report it."""

from __future__ import annotations

import csv
from pathlib import Path

from cli.common import fail
from drive.profile import Profile
from drive.trace import SIGNALS, Trace
from sim_backend.scenarios import PAPER_SCENARIOS, MetricKind, Scenario, load_scenario_file


def resolve_scenario(name: str | None, speed_rpm: float | None, duration: float | None) -> Scenario:
    """The scenario of --scenario NAME|FILE or --speed RPM, with --duration applied."""
    if name is not None and speed_rpm is not None:
        fail("give either --scenario or --speed, not both")
    if speed_rpm is not None:
        sc = Scenario(
            name="hold",
            description=f"hold {speed_rpm:g} r/min",
            duration=duration or 1.0,
            speed_ref_rpm=Profile.constant(speed_rpm),
            tau_load=Profile.constant(0.0),
            kind=MetricKind.RIPPLE,
            events=(min(0.1, 0.5 * (duration or 1.0)),),
        )
    else:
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
    if duration is not None:
        if not duration > 0:
            fail(f"--duration must be positive, got {duration}")
        sc = Scenario(**{**sc.__dict__, "duration": duration})
    return sc


def write_trace_csv(trace: Trace, path: Path) -> None:
    """The host's signals per period: t, tau_load, then the telemetry signals."""
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["t", "tau_load", *SIGNALS])
        cols = [trace.t, trace.tau_load, *(trace[s] for s in SIGNALS)]
        for row in zip(*cols, strict=True):
            w.writerow([f"{v:.6g}" for v in row])
