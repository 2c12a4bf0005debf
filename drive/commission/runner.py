"""The steps of a commissioning plan run period by period within the limits: sans-I/O.

``StepRunner`` takes one period's samples (currents, the raw encoder count, the DC link) and
returns the voltage to apply over the period after next. The host's ``CommissionNode`` runs it
on ``Feedback``; a board that identifies on its own clock (docs/protocol.md, "Board
identification") runs the same object on its own samples.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence

from drive.commission.config import CommissionConfig
from drive.commission.result import CommissionResult, CommissionStats
from drive.commission.steps import (
    CommissionError,
    Findings,
    PeriodInput,
    Reason,
    Step,
    StepFactory,
    default_plan,
)
from drive.control import SQRT3, SpeedEstimator, SpeedEstimatorTuning, clarke, rad_s_to_rpm

SPEED_WINDOW_S = 0.01
"""Longest window of the count-difference speed, s: the speed reported and checked against the
limit besides the tracking estimate (which lags an acceleration by 2 a / w_b)."""

SPEED_WINDOW_COUNTS = 100
"""The window is the time for this many counts at the speed limit (at least two periods, at
most ``SPEED_WINDOW_S``): 1 % resolution near the limit, and short enough to follow the
inertia step's oscillation (the peak of a 10 ms mean of a 50 Hz swing is 36 % short)."""


class Stopping(Exception):
    """No step runs (the plan is over or stopped): command no voltage."""


class StepRunner:
    """The plan's steps one after the other, each period within the limits.

    Parameters
    ----------
    config : CommissionConfig
        Pole pairs, encoder resolution, limits and the sampling period.
    plan : sequence of (name, factory), optional
        The steps to run; ``steps.default_plan()`` by default.

    Attributes
    ----------
    findings : Findings
        What the steps measured so far.
    stats : CommissionStats
        Extremes seen with the power stage on.
    log : list of str
        One line per finished step.
    result : CommissionResult or None
        Set once every step has finished (``u_dc`` 0: the caller knows its DC link).
    count : int or None
        The unwrapped encoder count, None before the first sample.
    """

    def __init__(
        self, config: CommissionConfig, plan: Sequence[tuple[str, StepFactory]] | None = None
    ) -> None:
        self.config = config
        self.plan = list(plan if plan is not None else default_plan())
        self.findings = Findings(config)
        self.stats = CommissionStats()
        self.log: list[str] = []
        self.result: CommissionResult | None = None
        self.step: Step | None = None
        self.step_index = -1
        self.count: int | None = None
        self._raw_count = 0
        self._half = config.counts_per_rev // 2
        self._estimator = SpeedEstimator(
            SpeedEstimatorTuning(bandwidth=config.speed_estimate_bandwidth), config.T_s
        )
        counts_per_s = config.limits.speed_max / (2.0 * math.pi) * config.counts_per_rev
        window_s = min(SPEED_WINDOW_S, max(2 * config.T_s, SPEED_WINDOW_COUNTS / counts_per_s))
        self._window: deque[tuple[int, int]] = deque(maxlen=config.periods(window_s) + 1)

    def track(self, raw: int, lost: int, k: int) -> int:
        """Follow the encoder's raw count of period ``k`` (``lost`` periods unseen before it);
        returns the unwrapped count."""
        cpr = self.config.counts_per_rev
        if self.count is None:
            self.count = raw
            theta = 2.0 * math.pi * raw / cpr
            self._estimator.reset(theta)
        else:
            # Shortest way round: the count moves far less than half a turn per period.
            self.count += (raw - self._raw_count + self._half) % cpr - self._half
            for _ in range(lost):
                self._estimator.predict()
            self._estimator.update(2.0 * math.pi * raw / cpr)
        self._raw_count = raw
        self._window.append((k, self.count))
        return self.count

    def count_speed(self, record: deque[tuple[int, int]] | None = None) -> float:
        """Mean speed over a record of (period, count), rad/s (0 before two entries); the
        runner's own window by default."""
        rec = self._window if record is None else record
        (k0, c0), (k1, c1) = rec[0], rec[-1]
        if k1 == k0:
            return 0.0
        return (
            2.0 * math.pi * (c1 - c0) / self.config.counts_per_rev / ((k1 - k0) * self.config.T_s)
        )

    def begin(self) -> None:
        """The power stage is on for the first time: the first step starts."""
        self._next_step()

    def u_lim(self, u_dc: float) -> float:
        """Largest voltage vector allowed on a DC link of ``u_dc``, V."""
        # The inscribed circle of the hexagon: every direction realisable, so the voltage
        # commanded is the voltage applied, which the identification relies on.
        return min(self.config.limits.u_max, 0.95 * u_dc / SQRT3)

    def check(self, i_a: float, i_b: float, powered: bool) -> tuple[float, float, float]:
        """One period's currents (after ``track``) against the limits, counted in ``stats``;
        returns (i_alpha, i_beta, the speed estimate w_m).

        Raises
        ------
        CommissionError
            A current or a speed beyond its limit.
        """
        lim = self.config.limits
        i_alpha, i_beta = clarke(i_a, i_b)
        i_mag = math.hypot(i_alpha, i_beta)
        w_m = self._estimator.w_m
        w_seen = max(abs(w_m), abs(self.count_speed()))
        st = self.stats
        st.enabled_periods += powered
        st.i_max = max(st.i_max, i_mag)
        st.speed_max_rpm = max(st.speed_max_rpm, abs(rad_s_to_rpm(self.count_speed())))
        if i_mag > lim.i_max:
            raise CommissionError(
                f"current {i_mag:.2f} A beyond the limit of {lim.i_max:g} A", Reason.CURRENT
            )
        if w_seen > lim.speed_max:
            raise CommissionError(
                f"speed {rad_s_to_rpm(w_seen):.0f} r/min beyond the limit of {lim.speed_max_rpm:g}",
                Reason.SPEED,
            )
        return i_alpha, i_beta, w_m

    def period(self, i_a: float, i_b: float, u_dc: float, powered: bool) -> tuple[float, float]:
        """One period's samples (after ``track``): ``check``, then the running step; returns
        (u_alpha, u_beta), V.

        Raises
        ------
        CommissionError
            A limit is exceeded, a step failed or took too long.
        Stopping
            No step runs any more.
        """
        i_alpha, i_beta, w_m = self.check(i_a, i_b, powered)
        st = self.stats
        step = self.step
        if step is None:
            raise Stopping
        u_lim = self.u_lim(u_dc)
        assert self.count is not None
        u_a, u_b = step.update(PeriodInput(i_alpha, i_beta, self.count, w_m, u_lim, powered))
        if step.n > self.config.periods(step.max_s):
            raise CommissionError(
                f"{step.title}: not finished within {step.max_s:g} s", Reason.TIMEOUT
            )
        mag = math.hypot(u_a, u_b)
        if not math.isfinite(mag):
            raise CommissionError(f"{step.title}: a command that is not a number")
        if mag > u_lim:
            # Every command is clipped here whatever the step asked: the limit is the runner's.
            k = u_lim / mag
            u_a, u_b, mag = u_a * k, u_b * k, u_lim
        st.u_max = max(st.u_max, mag)
        if step.done:
            summary = step.summary()
            self.log.append(f"{step.title}: {summary or 'done'}")
            self._next_step()
        return u_a, u_b

    def stop(self) -> None:
        """No step runs from now on (the run failed or was stopped)."""
        self.step = None

    def _next_step(self) -> None:
        self.step_index += 1
        if self.step_index < len(self.plan):
            _, factory = self.plan[self.step_index]
            self.step = factory(self.findings)
            return
        self.step = None
        self.result = self._build_result()

    def _build_result(self) -> CommissionResult:
        f = self.findings
        cfg = self.config
        return CommissionResult(
            R=f.need("R", f.R),
            L=f.need("L", f.L),
            psi_f=f.need("psi_f", f.psi_f),
            J=f.need("J", f.J),
            B=f.need("B", f.B),
            encoder_offset=f.need("offset", f.offset),
            pole_pairs=cfg.pole_pairs,
            p_measured=f.need("p_measured", f.p_measured),
            counts_per_rev=cfg.counts_per_rev,
            notes=dict(f.notes),
        )
