"""The identification steps: small objects that say, period by period, what voltage to command.

Each step gets the samples of one period (``PeriodInput``) and returns the alpha-beta voltage to
apply over the period after next (the one-period computation delay). When it has seen enough it
sets ``done`` and writes its estimates into the shared ``Findings``; a step is built only when
its turn comes, from the findings before it. Deterministic: no clock, no randomness, no I/O;
only what the host sees is used.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from enum import IntEnum
from typing import NamedTuple

import numpy as np

from can_protocol import LAYOUTS
from can_protocol.errors import CannotRun
from drive.commission.config import CommissionConfig
from drive.commission.fit import (
    circular_mean,
    line_fit,
    mechanical_fit,
    oscillation_fit,
    step_time_constant,
)
from drive.commission.loops import CurrentLoop, SpeedLoop, advance
from drive.control import inverse_park, park, rad_s_to_rpm, rpm_to_rad_s, wrap_angle

TWO_PI = 2.0 * math.pi

REFERENCE_FRACTION = 0.8
"""Largest current reference as a fraction of the current limit: room for ripple and noise."""

VOLTAGE_LSB = next(s.scale for s in LAYOUTS["VoltageCommand"].signals if s.name == "u_alpha")
"""Resolution of a commanded voltage on the bus, V: a voltage held for a measurement is rounded
to it, so that the voltage applied is the voltage the fit uses."""

MIN_TAU_PERIODS = 1.5
"""Shortest electrical time constant L/R the steps resolve, in sampling periods: below it the
current settles within one period, so a voltage step tells nothing about L."""

SPIN_UP_S = 0.3
"""Planned duration of the acceleration to the test speed, s: long enough for the inertia fit
and for the speed estimate's lag (2 a / w_b) to stay below 1 % of the speed at the end."""


MIN_COAST_LOSS = 1e-3
"""Least share of the speed the coast-down must lose over its record (``B t / J``): below it
the rotor is held (a dynamometer) or the friction is beyond what the record resolves."""

DEAD_TIME_ROTATING = 3.0 / math.pi
"""Fundamental of the dead-time error of a turning current vector, relative to the error of a
direct current along phase a (which the resistance line's intercept measures): (4/pi) / (4/3)."""

SAMPLES_PER_CYCLE = 40
"""Fewest samples in a cycle of the inertia step's oscillation: the current's shape within a
period (which the samples miss) then biases J by under 1 % (by 4 % at 20)."""

MAX_TURN_PER_PERIOD = 0.2
"""Largest electrical angle the rotor turns in one period at the test speed, rad (31 samples
an electrical turn)."""


def _quantised(u: float) -> float:
    return round(u / VOLTAGE_LSB) * VOLTAGE_LSB


class Reason(IntEnum):
    """Why a step stopped the run (``CommissionError.reason``; a board that identifies on its
    own sends it as ``IdentifyValue.status``: docs/protocol.md, "Board identification")."""

    STEP = 1
    """The step's own check failed (its message says which)."""
    CURRENT = 2
    """A current beyond the current limit."""
    SPEED = 3
    """A speed beyond the speed limit."""
    TIMEOUT = 4
    """The step did not finish within its time."""


class CommissionError(CannotRun):
    """Commissioning cannot go on; the message is one line for the user, ``reason`` its kind."""

    def __init__(self, message: str, reason: Reason = Reason.STEP) -> None:
        super().__init__(message)
        self.reason = reason


class PeriodInput(NamedTuple):
    """What the host knows at one sampling instant t_k.

    Attributes
    ----------
    i_alpha, i_beta : float
        Measured stator current (Clarke of the Feedback's i_a, i_b), A.
    position : int
        Unwrapped encoder count (continues past a turn in either direction), counts.
    w_m : float
        Mechanical speed estimated from the counts, rad/s.
    u_lim : float
        Largest voltage vector magnitude allowed now, V.
    power_on : bool
        The ECU's last Status showed the power stage on (OPERATION_ENABLED).
    """

    i_alpha: float
    i_beta: float
    position: int
    w_m: float
    u_lim: float
    power_on: bool = True


@dataclass
class Findings:
    """What has been measured so far; ``None`` until the step that measures it has finished.

    Attributes besides the parameters: ``u_drop`` is the intercept of the resistance line (the
    inverter's voltage drop, V), ``i_align`` the alignment current (A), ``align_count`` the
    settled count of the first alignment, ``offsets`` the offset seen at each settled
    alignment (rad), ``w_test`` the back-EMF test speed (rad/s), ``b0`` the speed loop's
    input gain from the acceleration ((rad/s^2)/A), ``u_dq`` the current
    loop's integrators at the end of a dq step (V: the next one starts from them, bumpless),
    and ``notes`` extra figures for the report.
    """

    config: CommissionConfig
    R_rough: float | None = None
    R: float | None = None
    u_drop: float = 0.0
    L: float | None = None
    offset: float | None = None
    offsets: list[float] = field(default_factory=list)
    p_measured: float | None = None
    i_align: float = 0.0
    align_count: float | None = None
    psi_f: float | None = None
    w_test: float | None = None
    b0: float | None = None
    J: float | None = None
    B: float | None = None
    u_dq: tuple[float, float] = (0.0, 0.0)
    notes: dict[str, float] = field(default_factory=dict)

    @property
    def i_ref_max(self) -> float:
        """Largest current reference, A."""
        return REFERENCE_FRACTION * self.config.limits.i_max

    def theta_m(self, count: float) -> float:
        """Mechanical angle of an (unwrapped) count, rad."""
        return TWO_PI * count / self.config.counts_per_rev

    def theta_e(self, count: float) -> float:
        """Electrical angle of a count with the offset found, rad (unwrapped)."""
        return self.config.pole_pairs * self.theta_m(count) + self.need("offset", self.offset)

    def need(self, name: str, value: float | None) -> float:
        """A finding a step depends on; a missing one is a bug in the step order."""
        if value is None:
            raise CommissionError(f"internal: {name} is needed before it has been measured")
        return value


class Step:
    """One identification step. Subclasses implement ``update`` and set ``done``.

    Attributes
    ----------
    name : str
        Short identifier (also the progress label).
    title : str
        What the step does, for progress lines.
    max_s : float
        Longest it may take, s of ECU time; beyond that the run stops with an error.
    OPENS_BRIDGE : bool
        The step may switch the power stage off (CiA 402 DISABLE_OPERATION: the bridge open,
        Feedback still coming) and on again; ``power_on`` says what it wants now.
    """

    name = "step"
    title = "step"
    max_s = 5.0
    OPENS_BRIDGE = False

    def __init__(self, f: Findings) -> None:
        self.f = f
        self.cfg = f.config
        self.T_s = f.config.T_s
        self.done = False
        self.n = 0  # periods served so far
        self.power_on = True

    def update(self, inp: PeriodInput) -> tuple[float, float]:
        """Take the samples of t_k; return (u_alpha, u_beta) for [t_(k+1), t_(k+2)), V."""
        raise NotImplementedError

    def periods(self, seconds: float) -> int:
        """Whole periods in ``seconds``."""
        return self.cfg.periods(seconds)

    def summary(self) -> str:
        """What the step found, one short line (once done)."""
        return ""


def _along(u: float, gamma: float) -> tuple[float, float]:
    return u * math.cos(gamma), u * math.sin(gamma)


def _project(inp: PeriodInput, gamma: float) -> float:
    return inp.i_alpha * math.cos(gamma) + inp.i_beta * math.sin(gamma)


STANDSTILL_COUNTS = 2
STANDSTILL_RAD = 0.003
"""At rest: the count stays within ``STANDSTILL_COUNTS``, or within ``STANDSTILL_RAD`` of a
fine encoder if that is more counts, for 50 ms (3 mrad in 50 ms is 0.6 r/min). A count span
does not depend on where the rotor rests between two counts; a speed estimate can flicker by
several r/min on a rotor that rests on the edge between two."""


def _settle(f: Findings, window_s: float = 0.05) -> _Settle:
    band = max(STANDSTILL_COUNTS, round(STANDSTILL_RAD / f.theta_m(1.0)))
    return _Settle(f.config.periods(window_s), band)


class _Settle:
    """Whether the rotor has stopped: counts within ``band`` over the last ``window`` periods."""

    def __init__(self, window: int, band: int = 2) -> None:
        self.counts: deque[int] = deque(maxlen=window)
        self.band = band

    def update(self, count: int) -> bool:
        self.counts.append(count)
        c = self.counts
        return len(c) == c.maxlen and max(c) - min(c) <= self.band

    @property
    def mean(self) -> float:
        return sum(self.counts) / len(self.counts)


def _offset_at(f: Findings, gamma: float, mean_count: float) -> float:
    # A count truncates the angle: the rotor lies on average half a count above it.
    return wrap_angle(gamma - f.config.pole_pairs * f.theta_m(mean_count + 0.5))


class AlignStep(Step):
    """d-axis alignment: a DC voltage vector at electrical angle ``gamma`` pulls the rotor's d
    axis onto it; once at rest, the count there gives the encoder offset.

    Voltage mode on purpose: the rotor swinging into place induces back-EMF currents that
    damp the swing (an imposed current would leave the rotor a nearly undamped pendulum). The
    magnitude grows geometrically (doubling every 10 ms, whatever R is) until the current
    reaches half the target, then an integral loop normalised by the measured u/i trims it to
    the target. Also gives a first resistance, ``u/i`` at rest.
    """

    name = "align"
    title = "d-axis alignment"
    max_s = 4.0

    def __init__(self, f: Findings, gamma: float = 0.0) -> None:
        super().__init__(f)
        self.gamma = gamma
        self.i_target = 0.5 * f.i_ref_max
        f.i_align = self.i_target
        self.u = 0.01
        self.i_f = 0.0
        self.trimming = False
        self.n_trim = 0
        self.n_limited = 0
        self.settle = _settle(f, 0.2)  # a heavy rotor swings slowly
        self._i_par: deque[float] = deque(maxlen=self.periods(0.05))
        self._grow = 1.0 + self.T_s * math.log(2.0) / 0.01
        self._k_f = self.T_s / 0.002

    def update(self, inp: PeriodInput) -> tuple[float, float]:
        self.n += 1
        i_mag = math.hypot(inp.i_alpha, inp.i_beta)
        self.i_f += self._k_f * (i_mag - self.i_f)
        self._i_par.append(_project(inp, self.gamma))
        if not self.trimming:
            self.u *= self._grow
            self.trimming = self.i_f >= 0.5 * self.i_target
        else:
            self.n_trim += 1
            r_est = self.u / max(self.i_f, 1e-3)
            self.u += self.T_s * 50.0 * r_est * (self.i_target - self.i_f)
        if self.i_f > 1.2 * self.i_target:
            self.u *= 0.99  # a swing's back-EMF current on top: back off, never overshoot
        if self.u >= inp.u_lim:
            self.u = inp.u_lim
            self.n_limited += 1
            if not self.trimming and self.n_limited >= self.periods(0.1):
                raise CommissionError(
                    f"{self.title}: {inp.u_lim:.3g} V drives only {self.i_f:.3g} A, short of"
                    f" {self.i_target:.3g} A: raise the voltage limit or lower the current limit"
                )
        settled = self.settle.update(inp.position)
        if (
            settled
            and self.n_trim >= self.periods(0.1)
            and abs(self.i_f - self.i_target) < 0.03 * self.i_target
        ):
            self.finish()
        return _along(self.u, self.gamma)

    def finish(self) -> None:
        f = self.f
        i_par = sum(self._i_par) / len(self._i_par)
        if i_par < 0.5 * self.i_target:
            raise CommissionError(f"{self.title}: no current along the commanded vector")
        f.R_rough = self.u / i_par
        f.align_count = self.settle.mean
        f.offsets.append(_offset_at(f, self.gamma, self.settle.mean))
        f.offset = f.offsets[-1]
        f.notes["R_rough_ohm"] = f.R_rough
        self.done = True

    def summary(self) -> str:
        return f"offset {self.f.offsets[-1]:.4f} rad, first R {self.f.R_rough:.4g} ohm"


class ResistanceStep(Step):
    """R by DC injection along the aligned d axis at several current levels.

    At each level an integral loop (slow, scaled by the first R) brings the current near the
    level, starting from the voltage of the level before (plus the slope found so far times
    the step, from the third level on), then the voltage is frozen (rounded to the bus's
    resolution) and current and voltage are averaged in steady state.
    The slope of the line through (i, u) is R; its intercept is the inverter's voltage drop,
    which therefore cancels out of R. The rotor does not move: the current is on its d axis.
    """

    name = "resistance"
    title = "R by DC injection"
    max_s = 2.0
    LEVELS = (0.25, 0.5, 0.75, 1.0)

    def __init__(self, f: Findings, gamma: float = 0.0) -> None:
        super().__init__(f)
        self.gamma = gamma
        self.r0 = f.need("R_rough", f.R_rough)
        self.levels = [x * f.i_ref_max for x in self.LEVELS]
        self.n_trim = self.periods(0.04)
        self.n_wait = self.periods(0.015)
        self.n_avg = self.periods(0.045)
        self.level = 0
        self.u = self.r0 * self.levels[0]
        self.sum_i = 0.0
        self.points: list[tuple[float, float]] = []

    def update(self, inp: PeriodInput) -> tuple[float, float]:
        self.n += 1
        per = self.n_trim + self.n_wait + self.n_avg
        phase = (self.n - 1) % per
        target = self.levels[self.level]
        i_par = _project(inp, self.gamma)
        if phase < self.n_trim:
            self.u += self.T_s * 100.0 * self.r0 * (target - i_par)
            self.u = min(self.u, inp.u_lim)
            if phase == self.n_trim - 1:
                self.u = _quantised(self.u)  # frozen from here on: applied exactly
        elif phase >= self.n_trim + self.n_wait:
            self.sum_i += i_par
        if phase == per - 1:
            self.points.append((self.sum_i / self.n_avg, self.u))
            self.sum_i = 0.0
            self.level += 1
            if self.level == len(self.levels):
                self.finish()
            elif len(self.points) >= 2:
                # From the line so far: the first R (u/i) holds the inverter's drop and,
                # with a large dead time, is several times R; a jump by it would overshoot.
                (i0, u0), (i1, u1) = self.points[-2:]
                self.u += (u1 - u0) / (i1 - i0) * (self.levels[self.level] - i1)
        return _along(self.u, self.gamma)

    def finish(self) -> None:
        i, u = zip(*self.points, strict=True)
        R, drop = line_fit(i, u)
        if not R > 0:
            raise CommissionError(f"{self.title}: the voltage does not grow with the current")
        self.f.R = R
        self.f.u_drop = drop
        self.f.notes["u_drop_v"] = drop
        self.done = True

    def summary(self) -> str:
        return f"R {self.f.R:.5g} ohm, drop {self.f.u_drop:.3g} V"


class InductanceStep(Step):
    """L by voltage steps along the aligned d axis.

    The voltage alternates between two levels (R and the drop known, so the currents land
    near 0.3 and 1.0 of the largest reference; held voltages are rounded to the bus's
    resolution, so the applied voltage is known exactly). After each step the sum of the
    errors to the new steady state gives the time constant exactly, at any rate
    (``fit.step_time_constant``: the drop cancels, no model of the delay is needed, the sum
    averages the sensor noise), and ``L = R tau``.

    Holds start at 40 ms; each completed step measures tau. The first sets the summation
    window to ``10 tau`` (at least 6 periods: the rest is below 5e-5 of the sum) and the hold
    to 1.5 times that (at least 20 ms more); a later one that finds the window too short
    widens it, and steps summed over a window far from the final one are not used. The
    steady state is the mean of the hold after the window. The mean of five steps is
    reported. A time constant below ``MIN_TAU_PERIODS`` periods cannot be resolved at this
    rate: the run stops, naming the rate that would do.
    """

    name = "inductance"
    title = "L by voltage steps"
    max_s = 4.0
    STEPS = 5

    def __init__(self, f: Findings, gamma: float = 0.0) -> None:
        super().__init__(f)
        self.gamma = gamma
        self.R = f.need("R", f.R)
        lo, hi = 0.3 * f.i_ref_max, f.i_ref_max
        self.u_levels = (_quantised(self.R * hi + f.u_drop), _quantised(self.R * lo + f.u_drop))
        self.hold = self.periods(0.04)
        self.window = (3 * self.hold) // 4  # until tau is known: the hold's first 3/4
        self.x: list[float] = []
        # (first call, length, integration window) of every hold begun; hold 0 only sets up
        # the first steady state.
        self.holds: list[tuple[int, int, int]] = [(0, self.hold, self.window)]

    def update(self, inp: PeriodInput) -> tuple[float, float]:
        self.n += 1
        self.x.append(_project(inp, self.gamma))
        m = len(self.x) - 1  # call index; x[m] its sample
        start, length, _ = self.holds[-1]
        if m == start + length:
            self.holds.append((m, self.hold, self.window))
        elif m == start + 1 and len(self.holds) >= 3:
            # Hold j's voltage, first sent at call start_j, acts from sample start_j + 1 on
            # (which still carries the previous steady state) to sample start_j + length + 1:
            # the hold before the present one is complete now.
            self._completed(len(self.holds) - 2)
        j = len(self.holds) - 1
        return _along(min(self.u_levels[j % 2], inp.u_lim), self.gamma)

    def _refuse_below(self, tau: float, periods: float) -> None:
        refuse_unresolved(tau, self.T_s, self.title, periods)

    def _completed(self, j: int) -> None:
        tau = self._tau(j)
        # One step is noisy (its window is long until tau is known): only a clear case stops
        # the run here, the mean of the steps decides at the end.
        self._refuse_below(tau, 0.7 * MIN_TAU_PERIODS)
        if not tau < 0.05:
            raise CommissionError(f"{self.title}: implausible time constant {tau:g} s")
        needed = max(6, math.ceil(10.0 * tau / self.T_s))
        # The first step sets the window either way; later ones only widen it.
        if j == 1 or needed > 1.05 * self.window:
            self.window = needed
            self.hold = max(needed + max(needed // 2, self.periods(0.02)), self.periods(0.02))
            start, _, _ = self.holds[-1]
            self.holds[-1] = (start, self.hold, self.window)  # it has only just begun
        if len(self._usable()) == self.STEPS:
            self.finish()

    def _usable(self) -> list[int]:
        complete = range(1, len(self.holds) - 1)
        # A step with a window too short misses area; one far too long adds noise.
        w = self.window
        return [j for j in complete if w <= 1.05 * self.holds[j][2] <= 1.6 * w]

    def _steady(self, j: int) -> float:
        start, length, window = self.holds[j]
        return float(np.mean(self.x[start + 1 + window : start + length + 2]))

    def _tau(self, j: int) -> float:
        start, _, window = self.holds[j]
        return step_time_constant(
            self.x[start + 1 : start + window + 2], self._steady(j - 1), self._steady(j), self.T_s
        )

    def finish(self) -> None:
        values = [self.R * self._tau(j) for j in self._usable()]
        L = float(np.mean(values))
        if not L > 0:
            raise CommissionError(f"{self.title}: no inductive response")
        self._refuse_below(L / self.R, MIN_TAU_PERIODS)
        self.f.L = L
        self.f.notes["L_spread_percent"] = 100.0 * float(np.std(values)) / L
        self.f.notes["tau_periods"] = L / self.R / self.T_s
        self.done = True

    def summary(self) -> str:
        return f"L {self.f.L:.5g} H (steps within {self.f.notes['L_spread_percent']:.1f} %)"


def refuse_unresolved(tau: float, T_s: float, title: str, periods: float = MIN_TAU_PERIODS) -> None:
    """Stop (``CommissionError``, naming the rate that would do) if the electrical time
    constant ``tau`` (s) is shorter than ``periods`` sampling periods ``T_s`` (s).

    Used on the measured L/R, and before anything is energised on the L/R of a motor file
    the user expects (a datasheet): at the rate given the voltage steps could tell nothing.
    """
    if tau < periods * T_s:
        shown = f"{1e3 * tau:.3g} ms" if tau > 0 else "under a period"
        need = MIN_TAU_PERIODS / tau if tau > 0 else 4.0 / T_s
        raise CommissionError(
            f"{title}: the electrical time constant L/R ({shown}) is too short to be"
            f" resolved at {1.0 / T_s:.0f} Hz; commission at {math.ceil(need):.0f} Hz"
            " or more"
        )


def _cycloid(s: float) -> tuple[float, float]:
    """Position and rate of a rest-to-rest move over s in [0, 1] (zero speed at both ends)."""
    return s - math.sin(TWO_PI * s) / TWO_PI, 1.0 - math.cos(TWO_PI * s)


def _likely_wrong(p: int, counts_per_rev: int, p_measured: float, counts_per_elec: float) -> str:
    """Which given value the rotation check contradicts, and the value that would fit: the
    encoder's counts per turn that make ``p`` pole pairs (snapped to a power of two within 2 %,
    as encoders are built), and first, when the encoder sees a whole number of pole pairs,
    that number."""
    fit = p * counts_per_elec
    power = 2 ** round(math.log2(fit))
    counts = power if abs(power - fit) <= 0.02 * fit else round(fit)
    encoder = f"{counts} counts a turn would make it {p} pole pairs"
    whole = round(p_measured)
    if whole >= 1 and abs(p_measured - whole) <= 0.05:
        return (
            f"the pole pairs given are likely wrong (the encoder fits {whole}), or the"
            f" encoder's counts per turn given ({counts_per_rev}): {encoder}"
        )
    return f"the encoder's counts per turn given ({counts_per_rev}) are likely wrong: {encoder}"


class RotateStep(Step):
    """Turns the current vector slowly through a few electrical turns and aligns again.

    The vector moves on a rest-to-rest profile with a PI current loop in the vector's own
    frame (tuned from R and L), so the rotor follows it with a small lag; the profile slows
    down for good as soon as the rotor lags or leads by more (down to 20 % of its pace at
    ``MAX_LAG_RAD``): the inertia is not known yet. At the end the
    vector stays at ``gamma_to`` in voltage mode until the rotor is at rest: the count change
    since the first alignment checks the pole pairs (and that the encoder counts with the
    phase sequence), and the settled count gives a second offset.
    """

    name = "rotate"
    title = "rotation check and second alignment"
    max_s = 8.0

    def __init__(
        self,
        f: Findings,
        gamma_from: float = 0.0,
        gamma_to: float = 4.5 * math.pi,
        duration_s: float = 0.5,
    ) -> None:
        super().__init__(f)
        self.g0 = gamma_from
        self.g1 = gamma_to
        self.n_move = self.periods(duration_s)
        self.R = f.need("R", f.R)
        self.loop = CurrentLoop(self.R, f.need("L", f.L), self.T_s, self.cfg.current_bandwidth)
        self.loop.reset(self.R * f.i_align + f.u_drop, 0.0)
        self.u_hold = self.R * f.i_align + f.u_drop
        self.settle = _settle(f, 0.2)  # a heavy rotor swings slowly
        self.n_hold = 0
        self.s = 0.0  # progress along the profile, 0..1
        self.pace = 1.0  # progress per period, in units of the nominal

    MAX_LAG_RAD = 0.6
    """Electrical lag of the rotor behind the vector at which the vector stops, rad."""

    def _gamma(self, s: float, pace: float) -> tuple[float, float]:
        pos, rate = _cycloid(min(max(s, 0.0), 1.0))
        span = self.g1 - self.g0
        return self.g0 + span * pos, pace * span * rate / (self.n_move * self.T_s)

    def update(self, inp: PeriodInput) -> tuple[float, float]:
        self.n += 1
        if self.s < 1.0:
            g, _ = self._gamma(self.s, 1.0)
            # The inertia is not known yet: the vector waits for a rotor that lags (a heavy
            # one would slip a pole pair and fake the count), time warped by the lag.
            # The pace only ever drops, so that the deceleration too is one the rotor follows.
            lag = wrap_angle(g - self.f.theta_e(inp.position))
            self.pace = min(self.pace, max(0.2, 1.0 - abs(lag) / self.MAX_LAG_RAD))
            self.s += self.pace / self.n_move
            g, w = self._gamma(self.s, self.pace)
            i_x, i_y = park(inp.i_alpha, inp.i_beta, g)
            u_x, u_y = self.loop.step(i_x, i_y, self.f.i_align, 0.0, inp.u_lim)
            return inverse_park(u_x, u_y, advance(g, w, self.T_s))
        self.n_hold += 1
        if self.settle.update(inp.position) and self.n_hold >= self.periods(0.15):
            self.finish()
        return _along(min(self.u_hold, inp.u_lim), self.g1)

    def finish(self) -> None:
        f = self.f
        p = self.cfg.pole_pairs
        moved = self.settle.mean - f.need("align_count", f.align_count)
        if moved == 0:
            raise CommissionError(f"{self.title}: the encoder did not move with the rotor")
        elec_turns = (self.g1 - self.g0) / TWO_PI
        p_measured = elec_turns * self.cfg.counts_per_rev / moved
        f.p_measured = p_measured
        if p_measured < 0:
            raise CommissionError(
                f"{self.title}: the encoder counts backwards against the phase sequence"
                " (swap two motor phases or the encoder's A/B)"
            )
        if abs(p_measured - p) > 0.2:
            raise CommissionError(
                f"{self.title}: the encoder says {p_measured:.2f} pole pairs, not {p}"
                f" ({abs(moved):.0f} counts for {elec_turns:g} electrical turns); "
                + _likely_wrong(p, self.cfg.counts_per_rev, p_measured, abs(moved) / elec_turns)
            )
        f.offsets.append(_offset_at(f, self.g1, self.settle.mean))
        spread = abs(wrap_angle(f.offsets[-1] - f.offsets[0]))
        f.notes["offset_spread_rad"] = spread
        if spread > 0.05:
            raise CommissionError(
                f"{self.title}: the two alignments disagree by {spread:.3f} rad"
                " (a load or cogging holds the rotor?)"
            )
        f.offset = circular_mean(f.offsets)
        self.done = True

    def summary(self) -> str:
        return f"{self.f.p_measured:.3f} pole pairs seen, offset {self.f.offset:.4f} rad"


class _DqStep(Step):
    """A step in the rotor's dq frame (encoder angle plus the offset found), current-controlled
    with R and L found, the back-EMF fed forward once psi_f is known, and the integrators
    handed on from the dq step before (bumpless: the back-EMF a step leaves is in them)."""

    I_D_FRACTION = 0.0
    """d-axis current of the step as a fraction of the largest reference."""

    def __init__(self, f: Findings) -> None:
        super().__init__(f)
        self.R = f.need("R", f.R)
        self.L = f.need("L", f.L)
        self.p = self.cfg.pole_pairs
        self.loop = CurrentLoop(self.R, self.L, self.T_s, self.cfg.current_bandwidth)
        self.psi_ff = f.psi_f or 0.0
        self._handed_over = False
        self.i_d_ref = self.I_D_FRACTION * f.i_ref_max
        self.u_d = 0.0
        self.u_q = 0.0
        self.i_d = 0.0
        self.i_q = 0.0

    def control(self, inp: PeriodInput, i_q_ref: float) -> tuple[float, float]:
        """Current control to (i_d_ref, i_q_ref) for this period; remembers u_dq and i_dq."""
        theta = self.f.theta_e(inp.position)
        w_e = self.p * inp.w_m
        i_d, i_q = park(inp.i_alpha, inp.i_beta, theta)
        if not self._handed_over:
            # The integrators of the step before, less the back-EMF now fed forward.
            u_d0, u_q0 = self.f.u_dq
            self.loop.reset(u_d0, u_q0 - w_e * self.psi_ff)
            self._handed_over = True
        # Decoupled on the references: the measured currents are a period old when the
        # voltage acts, and fed back through w_e L they destabilise a low rate's loop.
        ff_d = -w_e * self.L * i_q_ref
        ff_q = w_e * (self.L * self.i_d_ref + self.psi_ff)
        u_d, u_q = self.loop.step(i_d, i_q, self.i_d_ref, i_q_ref, inp.u_lim, ff_d, ff_q)
        self.i_d, self.i_q, self.u_d, self.u_q = i_d, i_q, u_d, u_q
        self.f.u_dq = (self.loop.x_d, self.loop.x_q + w_e * self.psi_ff)
        return inverse_park(u_d, u_q, advance(theta, w_e, self.T_s))


class SpinUpStep(_DqStep):
    """Acceleration from rest to the test speed (half the speed limit), planned from a probe.

    The inertia is not known yet, and a light rotor reaches any speed within milliseconds at
    the current limit. So the torque current first ramps up slowly from zero (the probe) until
    the rotor has turned by ``PROBE_TURN_RAD`` or reached a tenth of the test speed; a fit of
    the angle to ``b0 int int i_q`` gives the input gain ``b0 = k_t / J``. The rest of the way
    is then planned: the constant current that covers it in ``SPIN_UP_S`` (at most 0.75 of
    the largest reference), which keeps the speed estimate's lag ``2 a / w_b`` to a per cent
    and leaves the stop a deceleration the current limit can always give. The step ends when
    the speed, corrected for that lag, reaches 0.95 of the test speed, or earlier if the
    voltage reaches 70 % of its limit (the back-EMF test then runs at the speed reached). The
    fit of the whole acceleration refines ``b0``, which plans the inertia step (a light
    rotor's spin-up current is too close to the sensors' noise for J itself).
    """

    name = "spin_up"
    title = "acceleration at constant torque"
    max_s = 5.0
    PROBE_TURN_RAD = 0.2
    PROBE_RAMP_S = 2.0

    def __init__(self, f: Findings) -> None:
        super().__init__(f)
        self.i_q_max = 0.75 * f.i_ref_max
        # Half the speed limit, and at most MAX_TURN_PER_PERIOD electrical radians a period:
        # the dq current loop is designed for a frame that barely turns within one period.
        self.w_test = min(
            0.5 * self.cfg.limits.speed_max, MAX_TURN_PER_PERIOD / (self.p * self.T_s)
        )
        self.theta0: float | None = None
        self.i_q_ref = 0.0
        self.probing = True
        self.planned: float | None = None
        self.w_b = self.cfg.speed_estimate_bandwidth
        self._int1 = 0.0  # int i_q dt
        self._int2 = 0.0  # int int i_q dt dt
        self.y: list[float] = []
        self.dth: list[float] = []
        self.u_f = 0.0  # filtered |u|: the current step's proportional kick is not back-EMF
        self._k_f = self.T_s / 0.005

    def update(self, inp: PeriodInput) -> tuple[float, float]:
        self.n += 1
        if self.probing:
            self.i_q_ref = min(
                self.i_q_max, self.i_q_ref + self.i_q_max * self.T_s / self.PROBE_RAMP_S
            )
        u = self.control(inp, self.i_q_ref)
        th = self.f.theta_m(inp.position)
        if self.theta0 is None:
            self.theta0 = th
        self._int2 += self.T_s * self._int1
        self._int1 += self.T_s * self.i_q
        self.y.append(self._int2)
        self.dth.append(th - self.theta0)
        self.u_f += self._k_f * (math.hypot(self.u_d, self.u_q) - self.u_f)
        if self.probing:
            turned = th - self.theta0 >= self.PROBE_TURN_RAD or inp.w_m >= 0.1 * self.w_test
            if turned and self.n > 10:
                self._plan(inp.w_m)
            return u
        lag = 2.0 * self.f.need("b0", self.f.b0) * self.i_q / self.w_b
        at_speed = inp.w_m + lag >= 0.95 * self.w_test
        at_voltage = self.u_f >= 0.7 * inp.u_lim
        if at_speed or at_voltage:
            self.finish(inp.w_m + lag)
        return u

    def _plan(self, w_m: float) -> None:
        b0 = float(np.dot(self.y, self.dth) / np.dot(self.y, self.y))
        if not b0 > 0:
            raise CommissionError(f"{self.title}: the rotor does not accelerate")
        self.f.b0 = b0
        i_q = (self.w_test - w_m) / (b0 * SPIN_UP_S)
        self.i_q_ref = min(self.i_q_max, max(i_q, self.i_q_ref))
        self.f.notes["spin_up_i_q_a"] = self.i_q_ref
        self.probing = False

    def finish(self, w_m: float) -> None:
        if w_m < 0.2 * self.w_test:
            raise CommissionError(
                f"{self.title}: the voltage limit is reached at {rad_s_to_rpm(w_m):.0f} r/min"
            )
        b0 = float(np.dot(self.y, self.dth) / np.dot(self.y, self.y))
        if not b0 > 0:
            raise CommissionError(f"{self.title}: the rotor does not accelerate")
        self.f.b0 = b0
        self.f.w_test = min(w_m / 0.95, self.w_test)
        self.done = True

    def summary(self) -> str:
        return f"test speed {rad_s_to_rpm(self.f.need('w_test', self.f.w_test)):.0f} r/min"


class BackEmfStep(_DqStep):
    """psi_f from the back-EMF at a speed held by a PI speed loop, with a d current of either
    sign.

    In steady state ``u_q = R i_q + w_e L i_d + w_e psi_f + e_q``; averaged over 0.2 s the
    current noise and the speed ripple vanish, and the mean speed is exact from the counts at
    the ends of the window. The voltage used is the commanded one, turned to dq at the angle
    of the middle of the period it acts over, i.e. the rotor frame it really acts in.
    ``e_q`` is the inverter's dead-time error: a vector roughly opposite to the current. At
    constant speed i_q is only the friction's, a few mA on a small motor, so the error would
    land on q in full; a d-axis current of half the largest reference (no torque on a surface
    PMSM) turns most of it onto d, leaving ``drop i_q / |i|`` on q, which is subtracted with
    the drop found by the resistance step (times ``3 / pi``: the fundamental of the six-step
    error of a turning current against the error of a current along phase a). The rest is
    not known: where a phase current crosses zero the dead time holds it there for a while,
    and the error vector leads the current by an angle that depends on the inverter (2 % of
    the back-EMF on a 48 V servo at 10 kHz). That part reverses with the d current, though:
    the step measures at ``+i_d`` and then at ``-i_d``, and the mean of the two cancels it
    (and the ``w_e L i_d`` terms' errors). The d current ramps between the levels (a step
    would kick q through the decoupling and the speed) and back to zero at the end, so that
    the steps that follow start clean.
    """

    name = "back_emf"
    title = "back-EMF at constant speed"
    max_s = 3.0
    I_D_FRACTION = 0.5

    def __init__(self, f: Findings) -> None:
        super().__init__(f)
        self.w_ref = f.need("w_test", f.w_test)
        self.speed = SpeedLoop(
            f.need("b0", f.b0), self.T_s, self.cfg.speed_bandwidth, 0.75 * f.i_ref_max
        )
        self.speed.reset(0.0)  # friction only at constant speed: start near it, no overshoot
        self.i_d_bias = self.i_d_ref
        self.n_ramp = self.periods(0.04)
        self.n_settle = self.periods(0.12)
        self.n_avg = self.periods(0.2)
        # (first period of the window, its d-current sign); the ramps lie between.
        first = self.n_ramp + self.n_settle
        second = first + self.n_avg + 2 * self.n_ramp + self.n_settle
        self.windows = ((first, 1.0), (second, -1.0))
        self.n_end = second + self.n_avg + self.n_ramp
        self.sums = np.zeros(3)
        self.count0 = 0
        self.psi: list[float] = []
        self.i_q_mean: list[float] = []

    def _bias(self) -> float:
        """The d current reference of this period, A: ramps between 0, +bias, -bias, 0."""
        (n1, _), (n2, _) = self.windows
        n = self.n
        if n < n1:
            x = min(1.0, n / self.n_ramp)
        elif n < n1 + self.n_avg:
            x = 1.0
        elif n < n2:
            x = max(-1.0, 1.0 - (n - n1 - self.n_avg) / self.n_ramp)
        elif n < n2 + self.n_avg:
            x = -1.0
        else:
            x = min(0.0, -1.0 + (n - n2 - self.n_avg) / self.n_ramp)
        return self.i_d_bias * x

    def update(self, inp: PeriodInput) -> tuple[float, float]:
        self.n += 1
        self.i_d_ref = self._bias()
        i_q_ref = self.speed.step(self.w_ref, inp.w_m)
        u = self.control(inp, i_q_ref)
        for start, _ in self.windows:
            if self.n == start:
                self.count0 = inp.position
                self.sums[:] = 0.0
            elif start < self.n <= start + self.n_avg:
                w_e = self.p * inp.w_m
                self.sums += (self.u_q, self.i_q, w_e * self.i_d)
                if self.n == start + self.n_avg:
                    self.measure(inp.position)
        if self.n >= self.n_end:
            self.finish()
        return u

    def measure(self, count: int) -> None:
        f = self.f
        u_q, i_q, we_id = self.sums / self.n_avg
        w_m = (f.theta_m(count) - f.theta_m(self.count0)) / (self.n_avg * self.T_s)
        w_e = self.p * w_m
        if w_e <= 0:
            raise CommissionError(f"{self.title}: the rotor is not turning")
        # The error's share on q along the current (3/pi of the drop found along d for a
        # current vector that turns); the lead's share cancels in the mean of the windows.
        e_q = DEAD_TIME_ROTATING * f.u_drop * i_q / math.hypot(self.i_d_bias, i_q)
        self.psi.append(float((u_q - self.R * i_q - self.L * we_id - e_q) / w_e))
        self.i_q_mean.append(float(i_q))
        f.notes["test_speed_rpm"] = rad_s_to_rpm(w_m)

    def finish(self) -> None:
        f = self.f
        psi_f = float(np.mean(self.psi))  # the dead time's share on q cancels (class notes)
        if not psi_f > 0:
            raise CommissionError(f"{self.title}: no back-EMF ({psi_f:g} Wb)")
        f.psi_f = psi_f
        f.notes["psi_f_split_percent"] = 100.0 * (self.psi[0] - self.psi[1]) / psi_f
        # Steady state also says B = k_t i_q / w: a cross-check of the fit that follows.
        w_m = rpm_to_rad_s(f.notes["test_speed_rpm"])
        f.notes["B_steady_nms"] = float(1.5 * self.p * psi_f * np.mean(self.i_q_mean) / w_m)
        self.done = True

    def summary(self) -> str:
        return f"psi_f {self.f.psi_f:.5g} Wb"


class InertiaStep(_DqStep):
    """A sinusoidal q voltage on top of the one that holds the test speed: the record the
    inertia is fitted on.

    A single acceleration carries little information on a light rotor: reaching the test
    speed in a few hundred milliseconds takes a torque current of a few tens of mA, the size
    of the current sensors' noise, and a faster one is over in a few periods at a low rate.
    Here the dq voltage that held the test speed (the current loop's, handed on by the
    back-EMF step) is held, plus ``U sin(w_o t)`` on q, for ``DURATION_S``; ``w_o`` is at most
    50 Hz and 20 samples a cycle. Voltage mode on purpose: a current loop would turn the
    sensors' noise into a torque that no measurement shows (the loop makes the measured
    current follow the reference, so the true one carries the noise), and at a low rate it
    cannot follow the reference against the motional back-EMF anyway. The motor is its own
    speed regulator at a constant voltage, and the speed swings by at most ``U / (p psi_f)``.
    ``U`` is planned from ``|R + j w_o L + p psi_f b0 / (j w_o)|`` for
    the current that swings the speed by ``SWING`` of the test speed, at most half the largest
    reference, and rescaled once (by 0.5 to 2) from the current seen over a first cycle (the
    inverter's dead time adds an unknown resistance at small currents); a current beyond
    0.9 of the largest reference halves it at once. The information on J
    grows with ``I^2`` times the number of samples, so with ``w_o``. A heavy rotor, whose
    current is capped, gets a lower ``w_o`` so that its angle still swings by
    ``MIN_SWING_COUNTS`` counts. J then comes from ``fit.oscillation_fit``.
    """

    name = "inertia"
    title = "torque oscillation at the test speed"
    max_s = 2.0
    DURATION_S = 0.4
    SWING = 0.2
    MIN_SWING_COUNTS = 20.0

    def __init__(self, f: Findings) -> None:
        super().__init__(f)
        w_test = f.need("w_test", f.w_test)
        b0 = f.need("b0", f.b0)
        # Room for the mean current and for the distortion the dead time adds to a current
        # that a voltage drives (the peak is up to 1.5 times the fundamental).
        i_cap = 0.5 * f.i_ref_max
        # Angle amplitude b0 i_cap / w_o^2 at the current cap.
        w_coarse = math.sqrt(b0 * i_cap / f.theta_m(self.MIN_SWING_COUNTS))
        self.w_o = min(TWO_PI * 50.0, TWO_PI / (SAMPLES_PER_CYCLE * self.T_s), w_coarse)
        self.i_target = min(i_cap, self.SWING * w_test * self.w_o / b0)
        k_e = self.p * f.need("psi_f", f.psi_f)
        z = complex(self.R, self.w_o * self.L - k_e * b0 / self.w_o)
        self.u_amp = self.i_target * abs(z)
        self.k_t = 1.5 * k_e
        self.n_cycle = self.periods(TWO_PI / self.w_o)
        cycles = max(4, round(self.DURATION_S * self.w_o / TWO_PI))
        # One cycle to settle, one to measure the current and rescale, one to settle again.
        self.n_rec = 3 * self.n_cycle
        self.n_end = self.n_rec + self.periods(cycles * TWO_PI / self.w_o)
        self.lead = np.zeros(2)  # the first cycle's sin and cos projections of i_q
        self.theta: list[float] = []
        self.i_q_rec: list[float] = []

    def update(self, inp: PeriodInput) -> tuple[float, float]:
        self.n += 1
        theta = self.f.theta_e(inp.position)
        w_e = self.p * inp.w_m
        self.i_d, self.i_q = park(inp.i_alpha, inp.i_beta, theta)
        if math.hypot(self.i_d, self.i_q) > 0.9 * self.f.i_ref_max:
            self.u_amp *= 0.5
        # The sine's phase at the middle of the period the command acts over.
        phase = self.w_o * (self.n + 1.5) * self.T_s
        u_d, u_q = self.f.u_dq
        self.u_d, self.u_q = u_d, u_q + self.u_amp * math.sin(phase)
        if self.n_cycle < self.n <= 2 * self.n_cycle:
            # The current sampled now answers the voltage of a period and a half before.
            ph = self.w_o * self.n * self.T_s
            self.lead += (self.i_q * math.sin(ph), self.i_q * math.cos(ph))
            if self.n == 2 * self.n_cycle:
                seen = 2.0 * math.hypot(*self.lead) / self.n_cycle
                self.u_amp *= min(2.0, max(0.5, self.i_target / max(seen, 1e-6)))
                self.u_amp = min(self.u_amp, 0.5 * max(0.0, inp.u_lim - math.hypot(u_d, u_q)))
        elif self.n > self.n_rec:
            self.theta.append(self.f.theta_m(inp.position))
            self.i_q_rec.append(self.i_q)
            if self.n >= self.n_end:
                self.finish()
        return inverse_park(self.u_d, self.u_q, advance(theta, w_e, self.T_s))

    def finish(self) -> None:
        k_e = self.p * self.f.need("psi_f", self.f.psi_f)
        J, B = oscillation_fit(
            self.theta, self.i_q_rec, self.T_s, self.w_o, self.k_t, (self.R, self.L, k_e)
        )
        if not J > 0:
            raise CommissionError(f"{self.title}: the fit gives J = {J:g} kg m^2")
        self.f.J = J
        self.f.notes["inertia_i_q_a"] = self.i_target
        self.f.notes["B_oscillation_nms"] = B
        self.done = True

    def summary(self) -> str:
        return f"J {self.f.J:.5g} kg m^2"


class CoastStep(_DqStep):
    """Coast-down with the power stage off, as a drive does it: DISABLE_OPERATION opens the
    bridge (no current at all, Feedback still comes), the rotor decelerates under friction
    alone, and B/J comes from the encoder's angle only; with J from the inertia step,
    ``B = J / tau``.

    A coast regulated to zero current is not free of current: the loop makes the measured
    current follow zero, so the true one carries the sensors' noise and the dead time's error
    (on the 24 V outrunner 20 mA of noise and a 24 mA LSB against 1.7 mA of friction current;
    the fit then gave B off by -38 % or negative). With the bridge open the freewheeling
    diodes conduct only while the line back-EMF ``sqrt(3) p w_m psi_f`` exceeds the DC link,
    and the test speed is planned to at most 0.7 of the voltage limit ``0.95 u_dc / sqrt(3)``,
    so the line back-EMF stays below 0.67 u_dc: no current flows.

    Until the ECU reports the bridge open the current is regulated to zero (the back-EMF is in
    the integrators, not fed forward: see below). While it is open the step commands, each
    period, the voltage that keeps the current at zero should the bridge close over the next
    one (the back-EMF ``w_e psi_f`` on q at the angle the period acts at), and hands it on as
    the next step's integrators: the re-enable at speed is bumpless whichever period the
    ECU's ENABLE_OPERATION takes effect in. The record ends below 0.4 of the starting speed
    or after ``RECORD_S``; the step ends when Status shows the power stage on again.

    ``J (theta - theta_0 - w_0 t) + B int (theta - theta_0) = 0`` is ``fit.mechanical_fit``
    with zero current and J known. Fed forward from the speed estimate during a regulated
    coast, the back-EMF closed a loop through the estimate's dynamics that ran away on a motor
    whose electromechanical time constant ``J R / (k_e k_t)`` is shorter than a period (the
    outrunner: 0.29 ms); that is why it stays in the integrators before the bridge opens.
    """

    name = "coast_down"
    title = "coast-down with the power stage off"
    max_s = 3.5
    RECORD_S = 3.0
    OPENS_BRIDGE = True

    def __init__(self, f: Findings) -> None:
        super().__init__(f)
        self.psi_f = f.need("psi_f", f.psi_f)
        self.psi_ff = 0.0
        self.power_on = False
        self.w_start: float | None = None
        self.n_min = self.periods(0.1)
        self.n_max = self.periods(self.RECORD_S)
        self.theta: list[float] = []

    def update(self, inp: PeriodInput) -> tuple[float, float]:
        self.n += 1
        if inp.power_on and not self.theta:
            return self.control(inp, 0.0)  # the ECU has not opened the bridge yet
        if inp.power_on:
            self.done = True  # re-enabled: the next step starts from the back-EMF handed on
        elif not self.power_on:
            if self.w_start is None:
                self.w_start = inp.w_m
            self.theta.append(self.f.theta_m(inp.position))
            slow = len(self.theta) >= self.n_min and inp.w_m < 0.4 * self.w_start
            if slow or len(self.theta) >= self.n_max:
                self.finish()
        theta = self.f.theta_e(inp.position)
        w_e = self.p * inp.w_m
        self.f.u_dq = (0.0, w_e * self.psi_f)
        return inverse_park(0.0, w_e * self.psi_f, advance(theta, w_e, self.T_s))

    def finish(self) -> None:
        J = self.f.need("J", self.f.J)
        # With the bridge open the current is zero: the fit's torque side vanishes.
        _, B = mechanical_fit(self.theta, [0.0] * len(self.theta), self.T_s, 1.0, J=J)
        t_rec = len(self.theta) * self.T_s
        if not B * t_rec / J > MIN_COAST_LOSS:
            raise CommissionError(
                f"{self.title}: the rotor does not slow down (B = {B:g} N m s):"
                " is the shaft held, e.g. by a dynamometer?"
            )
        self.f.B = B
        self.f.notes["coast_s"] = t_rec
        self.power_on = True

    def summary(self) -> str:
        return f"B {self.f.B:.4g} N m s"


class StopStep(_DqStep):
    """Brings the rotor to rest with the speed loop (now tuned from J and psi_f found).

    The speed reference ramps to zero at the gentler of half the deceleration the current
    limit allows and the one that takes ``SPIN_UP_S``; below 5 % of the starting speed the
    loop only damps (no integrator). At rest: see ``STANDSTILL_RAD``.
    """

    name = "stop"
    title = "stop"
    max_s = 5.0

    def __init__(self, f: Findings) -> None:
        super().__init__(f)
        i_lim = 0.75 * f.i_ref_max
        J = f.need("J", f.J)
        k_t = 1.5 * self.p * f.need("psi_f", f.psi_f)
        self.speed = SpeedLoop(k_t / J, self.T_s, self.cfg.speed_bandwidth, i_lim)
        self.a_max = 0.5 * k_t * i_lim / J  # rad/s^2
        self.rate = 0.0  # rad/s per period, set from the speed at the start
        self.w_ref: float | None = None
        self.w_start = 0.0
        self.settle = _settle(f)

    def update(self, inp: PeriodInput) -> tuple[float, float]:
        self.n += 1
        if self.w_ref is None:
            self.w_ref = inp.w_m
            self.w_start = max(abs(inp.w_m), 1e-3)
            self.rate = min(self.a_max, abs(inp.w_m) / SPIN_UP_S) * self.T_s
        if self.w_ref > 0:
            self.w_ref = max(0.0, self.w_ref - self.rate)
        elif self.w_ref < 0:
            self.w_ref = min(0.0, self.w_ref + self.rate)
        if self.w_ref == 0.0 and self.speed.k_i_ts and abs(inp.w_m) < 0.05 * self.w_start:
            # Nearly at rest: damping only. An integrator would keep the rotor hunting around
            # its rest (the dead time makes the current loop sluggish near zero current).
            self.speed.k_i_ts = 0.0
            self.speed.reset(0.0)
        u = self.control(inp, self.speed.step(self.w_ref, inp.w_m))
        at_rest = self.settle.update(inp.position)
        if self.w_ref == 0.0 and at_rest:
            self.done = True
        return u


StepFactory = Callable[[Findings], Step]


def default_plan() -> list[tuple[str, StepFactory]]:
    """The steps of a commissioning run in order, as (name, factory) pairs.

    Alignment at 0, R and L along that axis, the rotation check ending at pi/2 (2.25
    electrical turns: a second alignment at another angle), then the mechanical tests.
    """
    return [
        (AlignStep.name, AlignStep),
        (ResistanceStep.name, ResistanceStep),
        (InductanceStep.name, InductanceStep),
        (RotateStep.name, RotateStep),
        (SpinUpStep.name, SpinUpStep),
        (BackEmfStep.name, BackEmfStep),
        (InertiaStep.name, InertiaStep),
        (CoastStep.name, CoastStep),
        (StopStep.name, StopStep),
    ]
