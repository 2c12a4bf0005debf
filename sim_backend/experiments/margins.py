"""The speed loop's phase and gain margins: loop-breaking injection against the discrete model.

The loop is broken at the speed controller's output: a multisine e is added to the i_q
reference the controller returns (y) and x = y + e goes on to the current-vector limit, the
reference filter and the current loop. L = -Y / X at each line (Middlebrook's method), and the
margins follow from its crossovers. ``model_loop`` is the same chain in the z domain. The grid
runs the plant's L, R, J ratios and f_s / f_e (docs/control.md, "Stability margins").
"""

from __future__ import annotations

import copy
import math
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field, replace
from itertools import product
from typing import Any

import numpy as np

from drive.control import (
    AdrcSpeedController,
    Chain,
    ControllerConfig,
    DriveController,
    EncoderParams,
    Margins,
    Measurement,
    MotorParams,
    OuterCommand,
    OuterLoop,
    PiSpeedController,
    Setpoint,
    SetpointKind,
    chain_response,
    margins_of,
    pi_response,
    resolve,
    rpm_to_rad_s,
    scheme_speed_loop,
)
from sim_backend.experiments.closed_loop import BenchConfig, ProbedBench
from sim_backend.experiments.scenarios import PlantRatios

PHASE_MIN_DEG = 45.0
"""The phase margin the speed loop must keep, degrees (issue target)."""
GAIN_MIN_DB = 6.0
"""The gain margin the speed loop must keep, dB."""
MIN_SNR = 10.0
"""The smallest ``Injection.snr`` a measurement is taken at."""

_new_tuple = tuple.__new__


def _speed_controller(loop: OuterLoop, w: np.ndarray, T_s: float) -> tuple[np.ndarray, np.ndarray]:
    """(C_w, C_i): the speed controller's output is -(C_w w_hat + C_i i_q) at each w, rad/s.

    The PI from its gains; the ADRC's observers as the linear system they are, read through
    their state (``x``), ``h`` and ``update`` on a copy.
    """
    if isinstance(loop, PiSpeedController):
        c_w = pi_response(loop.tuning.kp, loop.tuning.ki, T_s, w)
        return c_w, np.zeros_like(c_w)
    if not isinstance(loop, AdrcSpeedController):
        raise TypeError(f"no model of the speed loop {type(loop).__name__}")
    z = np.exp(1j * w * T_s)
    probe = copy.copy(loop)
    zero = Setpoint.speed(0.0)
    cmd = _new_tuple(OuterCommand, (0.0, 0.0, 0.0))

    def after(x: list[float], w: float, u: float) -> np.ndarray:
        probe.x = list(x)
        probe.update(zero, 0.0, w, cmd, 0.0, u)
        return np.array(probe.x)

    n = len(loop.x)
    basis = np.eye(n).tolist()
    a = np.column_stack([after(e, 0.0, 0.0) for e in basis])
    b_w = after([0.0] * n, 1.0, 0.0)
    b_u = after([0.0] * n, 0.0, 1.0)
    c = []
    for e in basis:
        probe.x = e
        c.append(probe.h(0.0))
    probe.x = [0.0] * n
    d = probe.h(1.0)
    c_arr = np.array(c)
    resolvent = np.linalg.inv(z[:, None, None] * np.eye(n) - a)
    c_w = (loop.tuning.kp + d + np.einsum("j,kjl,l->k", c_arr, resolvent, b_w)) / loop.b0
    c_i = np.einsum("j,kjl,l->k", c_arr, resolvent, b_u) / loop.b0
    return c_w, c_i


def model_loop(ctrl: DriveController, plant: MotorParams, w: np.ndarray) -> np.ndarray:
    """The loop gain of the discrete model of the chain at frequencies ``w`` (rad/s).

    x (the i_q reference sent) -> the chain to the true current and the speed estimate
    (``drive.control.chain_response``: reference filter, current loop, mechanics, encoder
    observer) -> the speed controller, which also takes the measured current (ADRC).

    Parameters
    ----------
    ctrl : DriveController
        The host's controller (a resolved scheme; its outer loop the speed controller, or an
        ``InjectedLoop`` around it).
    plant : MotorParams
        The true motor: k_t, J and B of the mechanics.
    w : numpy.ndarray
        Frequencies, rad/s, below pi / T_s.
    """
    chain = Chain(
        ctrl.T_s,
        ctrl.ref_alpha,
        ctrl.current.gain,
        ctrl.estimator.tuning.bandwidth,
        emf_path=ctrl.current.observer is None,
    )
    current, w_hat = chain_response(chain, plant, w)
    inner = ctrl.outer_loop
    loop = inner.inner if isinstance(inner, InjectedLoop) else inner
    c_w, c_i = _speed_controller(loop, w, ctrl.T_s)
    return c_w * w_hat + c_i * current


def model_margins(ctrl: DriveController, plant: MotorParams, points: int = 4000) -> Margins:
    """The discrete model's margins (``model_loop``) on a log grid up to Nyquist."""
    w = np.geomspace(1.0, 0.999 * math.pi / ctrl.T_s, points)
    return margins_of(w, model_loop(ctrl, plant, w))


class InjectedLoop:
    """A speed loop broken at its output: the excitation added to what it returns.

    It returns y + e, and gives its speed loop back y as what was applied (so the PI's
    anti-windup does not take the excitation for a limit); the measured current, which the
    ADRC's observers take, is the loop's. Off (``excitation`` empty) it is the speed loop.

    Parameters
    ----------
    inner : OuterLoop
        The speed controller.
    excitation : sequence of float
        e per period, A, repeated.
    """

    kind = SetpointKind.SPEED

    def __init__(self, inner: OuterLoop, excitation: Iterable[float]) -> None:
        self.inner = inner
        self.excitation = list(excitation) or [0.0]
        self.k = 0
        self.y: list[float] = []
        """The speed controller's output per period, A."""
        self.x: list[float] = []
        """The reference the current loop was given per period (after the limit), A."""
        self._cmd = _new_tuple(OuterCommand, (0.0, 0.0, 0.0))

    def reset(self, w_m: float, i_q: float = 0.0) -> None:
        """As the speed loop's."""
        self.inner.reset(w_m, i_q)

    def compute(self, setpoint: Setpoint, theta_m: float, w_m: float) -> OuterCommand:
        """The speed loop's reference plus this period's excitation."""
        cmd = self._cmd = self.inner.compute(setpoint, theta_m, w_m)
        e = self.excitation[self.k % len(self.excitation)]
        return _new_tuple(OuterCommand, (cmd.i_q_ref + e, cmd.i_q_unlimited + e, cmd.f_hat))

    def update(
        self,
        setpoint: Setpoint,
        theta_m: float,
        w_m: float,
        cmd: OuterCommand,
        i_q_applied: float,
        i_q: float,
    ) -> None:
        """Record y and x, and move the speed loop on with its own output as applied."""
        own = self._cmd
        self.y.append(own.i_q_ref)
        self.x.append(i_q_applied)
        self.inner.update(
            setpoint, theta_m, w_m, own, i_q_applied - (cmd.i_q_ref - own.i_q_ref), i_q
        )
        self.k += 1


@dataclass(frozen=True)
class MarginCell:
    """One point of the grid: a scheme at a rate on a plant.

    Attributes
    ----------
    scheme : str
        A preset's name (``baseline``, ``improved``).
    rate_hz : float
        Control rate, Hz.
    plant : PlantRatios
        The true motor against the model (L, R, J).
    fs_over_fe : float or None
        f_s / f_e: the motor's pole pairs raised (R, L and psi_f scaled down with them, so
        k_t, L / R and the voltages at a mechanical speed stay the motor's) and the speed set
        so that the electrical frequency is f_s / this; None: the motor as it is, at
        ``MarginSetup.speed_rpm``.
    """

    scheme: str
    rate_hz: float
    plant: PlantRatios
    fs_over_fe: float | None

    def json(self) -> dict[str, Any]:
        """Where the cell is, as JSON."""
        return {
            "scheme": self.scheme,
            "rate_hz": self.rate_hz,
            "L": self.plant.L,
            "R": self.plant.R,
            "J": self.plant.J,
            "fs_over_fe": self.fs_over_fe,
        }


@dataclass(frozen=True)
class MarginSetup:
    """How the injection runs.

    Parameters
    ----------
    speed_rpm : float
        The operating speed of a cell at the motor's own pole count, r/min.
    high_fe_speed_rpm : float
        The operating speed of a cell with ``fs_over_fe`` set, r/min.
    load_nm : float
        A constant load, N m: i_q stays off zero under the excitation.
    line_a : float
        Amplitude of each line of the multisine, A.
    lines : int
        Lines around each crossover the model predicts, from half to twice it.
    bins_min : int
        The lowest line's bin in the multisine's period (its frequency resolution).
    periods : int
        Multisine periods measured, after one to settle.
    """

    speed_rpm: float = 300.0
    high_fe_speed_rpm: float = 1500.0
    load_nm: float = 2.0
    line_a: float = 0.1
    lines: int = 8
    bins_min: int = 8
    periods: int = 1

    def json(self) -> dict[str, Any]:
        """The setup as JSON."""
        return {
            "speed_rpm": self.speed_rpm,
            "high_fe_speed_rpm": self.high_fe_speed_rpm,
            "load_nm": self.load_nm,
            "line_a": self.line_a,
            "lines_per_crossover": self.lines,
            "multisine_periods": self.periods,
        }


def cell_motor(
    motor: MotorParams, cell: MarginCell, setup: MarginSetup, T_s: float
) -> tuple[MotorParams, float]:
    """The controller's motor model of a cell and its operating speed, rad/s."""
    if cell.fs_over_fe is None:
        return motor, rpm_to_rad_s(setup.speed_rpm)
    w_m = rpm_to_rad_s(setup.high_fe_speed_rpm)
    w_e = 2.0 * math.pi / (T_s * cell.fs_over_fe)
    p = max(1, round(w_e / w_m))
    s = motor.p / p
    scaled = replace(
        motor, p=p, R=motor.R * s, L_d=motor.L_d * s, L_q=motor.L_q * s, psi_f=motor.psi_f * s
    )
    return scaled, w_e / p


@dataclass(frozen=True)
class MarginCellResult:
    """A cell's margins measured by injection, and the model's.

    Attributes
    ----------
    cell : MarginCell
        Where.
    measured : Margins
        From the injection (inf where the lines did not bracket a crossover).
    model : Margins
        The discrete model's.
    limited : int
        Periods where the limits cut the reference sent (``Injection.limited``).
    snr : float
        ``Injection.snr``.
    """

    cell: MarginCell
    measured: Margins
    model: Margins
    limited: int
    snr: float

    @property
    def linear(self) -> bool:
        """The measurement holds: nothing cut the reference, the response stands above what
        the loop does unexcited (``MIN_SNR``), and the lines bracketed both crossovers. A
        loop that is unstable, limit-cycles or saturates at the operating point fails it."""
        m = self.measured
        return (
            self.limited == 0
            and self.snr >= MIN_SNR
            and math.isfinite(m.phase_deg)
            and math.isfinite(m.gain_db)
        )

    def meets_targets(self) -> bool:
        """Measured linear, PM >= ``PHASE_MIN_DEG`` and GM >= ``GAIN_MIN_DB``."""
        m = self.measured
        return self.linear and m.phase_deg >= PHASE_MIN_DEG and m.gain_db >= GAIN_MIN_DB

    def json(self) -> dict[str, Any]:
        """As JSON."""
        return {
            **self.cell.json(),
            "linear": self.linear,
            "measured": self.measured.json() if self.linear else None,
            "model": self.model.json(),
            "limited_periods": self.limited,
            "snr": round(self.snr, 1),
        }


def _lines(model: Margins, bin_w: float, lines: int) -> np.ndarray:
    """Multisine bins from half to twice each of the model's crossovers."""
    bins: set[int] = set()
    for w in (model.w_c, model.w_180):
        if math.isfinite(w):
            bins.update(round(float(b)) for b in np.geomspace(0.5 * w, 2.0 * w, lines) / bin_w)
    return np.array(sorted(b for b in bins if b > 0))


@dataclass(frozen=True)
class Injection:
    """What a loop-breaking run measured.

    Attributes
    ----------
    w : numpy.ndarray
        The lines, rad/s.
    loop : numpy.ndarray
        L = -Y / X at them.
    limited : int
        Periods where the current-vector limit or voltage saturation cut the reference sent.
    snr : float
        The lines' median |Y| over the rms of Y's other bins from half the lowest line to
        twice the highest: the response against what the loop does unexcited (noise, a
        limit cycle).
    """

    w: np.ndarray
    loop: np.ndarray
    limited: int
    snr: float


def measure(
    ctrl: DriveController,
    true_motor: MotorParams,
    bench: BenchConfig,
    w_m: float,
    setup: MarginSetup,
    lines_bins: np.ndarray,
    n_period: int,
) -> Injection:
    """Run the loop with the multisine on ``lines_bins`` of an ``n_period``-sample period,
    one period to settle, and measure L at the lines over the setup's periods after it."""
    T_s = bench.T_s
    k = np.arange(n_period)
    # Schroeder phases: a low crest factor for many lines of equal amplitude.
    n_lines = len(lines_bins)
    phases = -np.pi * np.arange(n_lines) * (np.arange(n_lines) + 1) / n_lines
    e = setup.line_a * np.cos(2.0 * np.pi * np.outer(k, lines_bins) / n_period + phases).sum(axis=1)
    speed_loop = ctrl.outer_loop
    injected = InjectedLoop(speed_loop, e.tolist())
    ctrl.outer_loop = injected
    mb = ProbedBench(
        true_motor,
        inverter=bench.inverter,
        encoder=bench.encoder,
        sensors=bench.sensors,
        seed=bench.seed,
    )
    mb.plant.state.w_m = w_m
    for _ in range(round(bench.pre_roll_s / T_s)):
        s = mb.sample()
        ctrl.track(Measurement(s.i_a, s.i_b, s.encoder_count))
        mb.step_open(setup.load_nm, T_s, hold_speed=True)
    setpoint = Setpoint.speed(w_m)
    total = (1 + setup.periods) * n_period
    u_pending = (0.0, 0.0)
    first = True
    for _ in range(total):
        meas = _new_tuple(Measurement, mb.sample())
        if first:
            ctrl.reset(meas)
            first = False
        out = ctrl.step(meas, setpoint)
        u_now, u_pending = u_pending, (out.u_alpha, out.u_beta)
        mb.step(u_now, setup.load_nm, T_s)
    ctrl.outer_loop = speed_loop
    x = np.asarray(injected.x[n_period:])
    y = np.asarray(injected.y[n_period:])
    sent = y + np.tile(e, setup.periods)
    limited = int(np.count_nonzero(np.abs(x - sent) > 1e-9))
    x_f = np.fft.rfft(x)
    y_f = np.fft.rfft(y)
    at = lines_bins * setup.periods
    band = np.zeros(len(y_f), dtype=bool)
    band[at.min() // 2 : 2 * at.max() + 1] = True
    band[at] = False
    noise = float(np.sqrt(np.mean(np.abs(y_f[band]) ** 2)))
    snr = float(np.median(np.abs(y_f[at]))) / noise if noise > 0.0 else math.inf
    return Injection(2.0 * np.pi * lines_bins / (n_period * T_s), -y_f[at] / x_f[at], limited, snr)


def margin_cell(
    cell: MarginCell,
    config: ControllerConfig,
    motor: MotorParams,
    setup: MarginSetup,
    encoder: EncoderParams | None = None,
) -> MarginCellResult:
    """A cell's margins by injection and by the model."""
    T_s = 1.0 / cell.rate_hz
    model_motor, w_m = cell_motor(motor, cell, setup, T_s)
    bench = BenchConfig(T_s=T_s, encoder=encoder or EncoderParams())
    resolved = resolve(config, model_motor, bench.encoder, T_s)
    ctrl = DriveController(
        model_motor,
        bench.encoder,
        bench.model_inverter,
        resolved,
        T_s,
        outer_loop=scheme_speed_loop(model_motor, resolved, T_s),
        resolved=True,
    )
    true_motor = cell.plant.apply(model_motor)
    model = model_margins(ctrl, true_motor)
    lowest = min(w for w in (model.w_c, model.w_180) if math.isfinite(w))
    n_period = round(setup.bins_min * 2.0 * math.pi / (0.5 * lowest * T_s))
    bin_w = 2.0 * math.pi / (n_period * T_s)
    bins = _lines(model, bin_w, setup.lines)
    run = measure(ctrl, true_motor, bench, w_m, setup, bins, n_period)
    return MarginCellResult(cell, margins_of(run.w, run.loop), model, run.limited, run.snr)


@dataclass(frozen=True)
class MarginGrid:
    """The grid of cells: every combination of its axes.

    Parameters
    ----------
    schemes : tuple of str
        Presets.
    rates_hz : tuple of float
        Control rates, Hz.
    L, R, J : tuple of float
        Plant/model ratios.
    fs_over_fe : tuple of float or None
        f_s / f_e of the motor (None: Table 1's motor at the setup's speed).
    """

    schemes: tuple[str, ...] = ("baseline", "improved")
    rates_hz: tuple[float, ...] = (10_000.0, 2_000.0)
    L: tuple[float, ...] = (0.25, 1.0, 4.0)
    R: tuple[float, ...] = (0.5, 1.0, 2.0)
    J: tuple[float, ...] = (0.5, 1.0, 10.0)
    fs_over_fe: tuple[float | None, ...] = (None, 8.0)

    def cells(self) -> Iterator[MarginCell]:
        """Every cell, in the axes' order."""
        for scheme, rate, l_r, r_r, j_r, fe in product(
            self.schemes, self.rates_hz, self.L, self.R, self.J, self.fs_over_fe
        ):
            yield MarginCell(scheme, rate, PlantRatios(R=r_r, L=l_r, J=j_r), fe)

    def json(self) -> dict[str, Any]:
        """The axes as JSON."""
        return {
            "schemes": list(self.schemes),
            "rates_hz": list(self.rates_hz),
            "L": list(self.L),
            "R": list(self.R),
            "J": list(self.J),
            "fs_over_fe": list(self.fs_over_fe),
        }


COARSE_GRID = MarginGrid(R=(1.0,))
"""The bench's grid by default: the full grid's but R exact (72 cells, about 25 s of CPU; R
moves the margins least)."""


@dataclass(frozen=True)
class MarginsResult:
    """The grid's cells and their minima.

    Attributes
    ----------
    grid : MarginGrid
        What was covered.
    setup : MarginSetup
        How.
    cells : tuple of MarginCellResult
        Every cell.
    """

    grid: MarginGrid
    setup: MarginSetup
    cells: tuple[MarginCellResult, ...] = field(default=())

    def json(self, with_cells: bool = False) -> dict[str, Any]:
        """``drive bench control --json``'s ``margins`` key (docs/json.md): the minima over
        the cells measured linear, where each was found, and the cells that were not."""
        linear = [c for c in self.cells if c.linear]
        out: dict[str, Any] = {"phase_deg_min": None, "phase_min_at": None}
        out |= {"gain_db_min": None, "gain_min_at": None}
        if linear:
            pm = min(linear, key=lambda c: c.measured.phase_deg)
            gm = min(linear, key=lambda c: c.measured.gain_db)
            out |= {
                "phase_deg_min": round(pm.measured.phase_deg, 3),
                "phase_min_at": pm.cell.json(),
                "gain_db_min": round(gm.measured.gain_db, 3),
                "gain_min_at": gm.cell.json(),
            }
        out |= {
            "model_phase_deg_min": round(min(c.model.phase_deg for c in self.cells), 3),
            "model_gain_db_min": round(min(c.model.gain_db for c in self.cells), 3),
            "phase_target_deg": PHASE_MIN_DEG,
            "gain_target_db": GAIN_MIN_DB,
            "cells_meeting_targets": sum(c.meets_targets() for c in self.cells),
            "not_linear_at": [c.cell.json() for c in self.cells if not c.linear],
            "grid": {**self.grid.json(), "cells": len(self.cells)},
            "setup": {**self.setup.json(), "path": "in_process"},
        }
        if with_cells:
            out["cells"] = [c.json() for c in self.cells]
        return out


def run_margins(
    grid: MarginGrid,
    presets: dict[str, ControllerConfig],
    motor: MotorParams,
    setup: MarginSetup | None = None,
    progress: Callable[[MarginCell], None] | None = None,
) -> MarginsResult:
    """Every cell of ``grid``, the scheme's configuration from ``presets`` by name."""
    setup = setup or MarginSetup()
    results = []
    for cell in grid.cells():
        results.append(margin_cell(cell, presets[cell.scheme], motor, setup))
        if progress is not None:
            progress(cell)
    return MarginsResult(grid, setup, tuple(results))
