"""The placements side by side: the cases, the simulator's true-speed log and their figures.

Each case holds a speed against a load step from the dynamometer, the host in the ``host`` or
the ``drive`` placement at its rate; the speed is judged on the simulated plant's true shaft
speed (``drive sim --true-speed``). ``cli.placements`` runs the cases in two processes;
docs/performance.md has what was measured.
"""

from __future__ import annotations

import csv
import math
import statistics
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Protocol

SPEED_RPM = 300.0
"""The speed held (the paper's load step, Fig. 10)."""
LOAD_NM = 5.0
"""The dynamometer's load step."""
BOARD_RATE_HZ = 4000.0
"""The simulated board's rate in the ``drive`` placement. At 10 kHz the simulated ECU does not
keep real time in Python on a loaded 2-core machine (docs/performance.md)."""


@dataclass(frozen=True)
class PlacementCase:
    """One run: the placement, the host's rate and the simulated board's, Hz."""

    name: str
    placement: str
    host_rate_hz: float
    board_rate_hz: float


CASES = (
    PlacementCase("host_1000", "host", 1000.0, 1000.0),
    PlacementCase("drive_1000", "drive", 1000.0, BOARD_RATE_HZ),
    PlacementCase("drive_250", "drive", 250.0, BOARD_RATE_HZ),
)
"""The cases of ``drive bench loop``'s ``placement`` key: in the ``host`` placement the host
runs every board period, so its board runs at the host's rate."""


class _Ecu(Protocol):
    """What ``TrueSpeedLog`` reads of a simulated ECU (``sim_backend.ecu.EcuNode``)."""

    @property
    def k(self) -> int: ...
    @property
    def t(self) -> float: ...
    @property
    def tau_load(self) -> float: ...
    @property
    def power_stage_on(self) -> bool: ...


@dataclass
class TrueSpeedLog:
    """The plant's true shaft speed, the load in force and whether the power stage is on, as
    a simulated ECU's bench has them, every ``every`` periods (``drive sim --true-speed``)."""

    every: int = 1
    t_s: list[float] = field(default_factory=list)
    w_m_rpm: list[float] = field(default_factory=list)
    tau_load_nm: list[float] = field(default_factory=list)
    powered: list[bool] = field(default_factory=list)
    _next_k: int = 0

    def sample(self, ecu: _Ecu, w_m: float) -> None:
        """Note the ECU's present period if one is due (``w_m``: its plant's speed, rad/s)."""
        if ecu.k < self._next_k:
            return
        self._next_k = ecu.k + self.every
        self.t_s.append(ecu.t)
        self.w_m_rpm.append(w_m * 30.0 / math.pi)
        self.tau_load_nm.append(ecu.tau_load)
        self.powered.append(ecu.power_stage_on)

    def write_csv(self, path: Path) -> None:
        """Columns ``t_s``, ``w_m_rpm``, ``tau_load_nm``, ``power_stage_on`` (0 or 1)."""
        with path.open("w", newline="") as f:
            out = csv.writer(f, lineterminator="\n")
            out.writerow(("t_s", "w_m_rpm", "tau_load_nm", "power_stage_on"))
            rows = zip(self.t_s, self.w_m_rpm, self.tau_load_nm, self.powered, strict=True)
            out.writerows((f"{t:.6f}", f"{w:.4f}", f"{tau:.4f}", int(on)) for t, w, tau, on in rows)

    @classmethod
    def read_csv(cls, path: Path) -> TrueSpeedLog:
        """A log that ``write_csv`` wrote."""
        log = cls()
        with path.open(newline="") as f:
            for row in csv.DictReader(f):
                log.t_s.append(float(row["t_s"]))
                log.w_m_rpm.append(float(row["w_m_rpm"]))
                log.tau_load_nm.append(float(row["tau_load_nm"]))
                log.powered.append(row["power_stage_on"] == "1")
        return log


@dataclass(frozen=True)
class TrueFigures:
    """A hold and load step judged on the true speed, over the samples with the power on.

    ``speed_error_true_percent`` is the mean of |w_m - w_ref| over the powered hold, load step
    included, in percent of w_ref; ``dip_true_rpm`` the largest fall below w_ref while the
    load is on. The load's times are the simulator's own (its clock), NaN without a step.
    """

    speed_error_true_percent: float
    dip_true_rpm: float
    load_on_s: float
    load_off_s: float


def true_figures(log: TrueSpeedLog, ref_rpm: float, load_nm: float) -> TrueFigures:
    """The figures of ``TrueFigures`` from a simulator's log (NaN where it has no sample)."""
    columns = zip(log.t_s, log.w_m_rpm, log.tau_load_nm, log.powered, strict=True)
    rows = [(t, w, tau) for t, w, tau, on in columns if on]
    if not rows:
        return TrueFigures(math.nan, math.nan, math.nan, math.nan)
    error = 100.0 * statistics.fmean(abs(w - ref_rpm) for _, w, _ in rows) / abs(ref_rpm)
    loaded = [(t, w) for t, w, tau in rows if abs(tau) >= 0.5 * abs(load_nm)]
    if not loaded:
        return TrueFigures(error, math.nan, math.nan, math.nan)
    on_s = loaded[0][0]
    off_s = next((t for t, _, tau in rows if t > on_s and abs(tau) < 0.5 * abs(load_nm)), math.nan)
    dip = ref_rpm - min(w for _, w in loaded)
    return TrueFigures(error, dip, on_s, off_s)


def scenario_toml(duration_s: float, ref_rpm: float, load_nm: float) -> str:
    """The hold: ``ref_rpm`` throughout, ``load_nm`` on at a third of the run, off at two."""
    on, off = duration_s / 3.0, 2.0 * duration_s / 3.0
    return (
        'name = "placement_hold"\n'
        f'description = "hold {ref_rpm:g} r/min, {load_nm:g} N m on and off"\n'
        f'duration = {duration_s!r}\nkind = "load_step"\nevents = [{on!r}, {off!r}]\n'
        f"[speed_ref_rpm]\npoints = [[0.0, {ref_rpm!r}]]\n"
        f"[tau_load]\npoints = [[0.0, 0.0], [{on!r}, {load_nm!r}], [{off!r}, 0.0]]\n"
    )


@dataclass(frozen=True)
class CaseResult:
    """One case of ``placement`` (docs/json.md)."""

    rate_hz: float
    board_rate_hz: float
    placement: str
    outcome: str
    periods: int
    missed_deadlines: int
    late_commands: int
    host_over_period: int
    faults: list[str]
    speed_error_true_percent: float
    dip_true_rpm: float
    load_on_s: float
    load_off_s: float
    load_average: float
    refused: str | None

    def to_dict(self) -> dict[str, Any]:
        """The case's JSON object."""
        return asdict(self)


def case_result(
    case: PlacementCase,
    summary: dict[str, Any],
    refused: str | None,
    sim: dict[str, Any],
    log: TrueSpeedLog,
    load_average: float,
) -> CaseResult:
    """A case's figures from ``drive run``'s summary (``refused``: its one line if it would
    not start), ``drive sim``'s and the simulator's true-speed log."""
    figures = true_figures(log, SPEED_RPM, LOAD_NM)
    faults = list(summary.get("faults", []))
    ecu_fault = sim.get("fault", "NONE")
    if ecu_fault != "NONE" and ecu_fault not in faults:
        faults.append(ecu_fault)
    timing = summary.get("loop_timing") or {}
    return CaseResult(
        rate_hz=case.host_rate_hz,
        board_rate_hz=case.board_rate_hz,
        placement=case.placement,
        outcome=summary.get("outcome", "refused" if refused else "no summary"),
        periods=int(summary.get("periods", 0)),
        missed_deadlines=int(sim.get("missed_deadlines", 0)),
        late_commands=int(sim.get("late_commands", 0)),
        host_over_period=int(timing.get("over_period", 0)),
        faults=faults,
        speed_error_true_percent=figures.speed_error_true_percent,
        dip_true_rpm=figures.dip_true_rpm,
        load_on_s=figures.load_on_s,
        load_off_s=figures.load_off_s,
        load_average=load_average,
        refused=refused,
    )
