"""The flux linkage psi_f from the back-EMF: what torque mode turns a torque into a current by.

A Kalman filter on the q-axis voltage equation over 1 ms blocks, u_q - R i_q - L_q di_q/dt -
w_e L_d i_d = w_e psi_f + c: psi_f nearly constant, c (the resistance error times i_q, the
dead-time voltage, the speed estimate's lag) a random walk, so that psi_f comes from how the
voltage changes with the speed, not from its level. The d-axis equation gives the voltage's
angle error in the rotor frame. psi_f is frozen where it is unobservable (``FluxTuning``).
docs/control.md, "Torque mode accuracy".
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, fields

from can_protocol.errors import InvalidInput
from drive.control.current_control import DeadbeatCurrentController
from drive.control.params import MotorParams

TWO_PI = 2.0 * math.pi


@dataclass(frozen=True)
class FluxTuning:
    """How the flux estimate weighs the model against the measurements.

    Parameters
    ----------
    emf_share : float
        psi_f is frozen (value and variance stand; c alone follows) while the model's back-EMF
        |w_e| psi_f is below this share of the phase voltage u_dc / sqrt 3 (there the voltage
        the flux adds is lost in the dead-time voltage and the resistance error), and while the
        speed has not changed by as much within c's memory ``intercept_tau`` (at a constant
        speed w_e psi_f and c are one constant).
    block : float
        Length of the blocks the voltage equation is averaged over, s (at least one period).
    steady_share : float
        psi_f is frozen too while the current changes by more than this share of the current
        limit over a block: the loops are settling, and the voltage they take is no steady
        state.
    prior : float
        Standard deviation of psi_f before any measurement, times the model's psi_f.
    flux_tau : float
        Time constant psi_f is tracked with, s: what it forgets of the first samples, which a
        current step and the loops' settling blur (and magnets change with temperature).
    angle_tau : float
        Time constant the voltage's angle error is followed with, s.
    intercept_tau : float
        Time constant c is tracked with while psi_f is observable, s.
    frozen_tau : float
        Time constant c is tracked with while psi_f is frozen, s (a current step at standstill
        moves it at once).
    noise : float
        Standard deviation of one block's voltage residual, V.
    """

    emf_share: float = 0.02
    steady_share: float = 0.01
    block: float = 1e-3
    prior: float = 0.2
    intercept_tau: float = 0.05
    flux_tau: float = 0.1
    angle_tau: float = 5e-3
    frozen_tau: float = 2e-3
    noise: float = 0.8

    def __post_init__(self) -> None:
        for name in (f.name for f in fields(self)):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise InvalidInput(f"{name} must be a positive finite number, got {value!r}")


class VoltageBlocks(ABC):
    """The voltage equations' terms averaged over blocks of periods: what an estimator of
    the motor's parameters from the applied voltage and the currents regresses on.

    Over a block of ``n`` periods the inductive term is L (i(end) - i(start)) / (n T_s),
    which sheds the current sensors' noise that the period's own difference would multiply
    by L / T_s. A subclass's ``_block`` takes each block's sums (``_sums``, ``_start``).

    Parameters
    ----------
    T_s : float
        Sampling period, s.
    block : float
        Length of a block, s (at least one period).
    delay_periods : int
        Periods between a command and the start of its application (``DelayMode``).
    """

    def __init__(self, T_s: float, block: float, delay_periods: int) -> None:
        self._n = max(1, round(block / T_s))
        self._inv_ts = 1.0 / T_s
        self._delay = delay_periods
        self._u: list[tuple[float, float]] = []
        self._last: tuple[float, float, float] | None = None
        self._start = (0.0, 0.0)
        # Over the block: u_d, u_q, 2 i_d, 2 i_q, w_e, 2 w_e i_d, 2 w_e i_q (period means).
        self._sums = [0.0] * 7
        self._count = 0

    def reset(self) -> None:
        """Forget the samples in flight and the block (the loops restart, a period was lost);
        the estimate stands."""
        self._u.clear()
        self._last = None
        self._count = 0

    def update(self, i_d: float, i_q: float, theta_e: float, u_d: float, u_q: float) -> None:
        """Take one period: the currents (A) and the electrical angle (rad) sampled at t_k,
        and the voltage just commanded (V, after the limit; applied ``delay_periods`` later).
        """
        last = self._last
        u_hist = self._u
        if last is not None and len(u_hist) > self._delay:
            i_d0, i_q0, theta_e0 = last
            sums = self._sums
            if self._count == 0:
                self._start = (i_d0, i_q0)
                sums[:] = (0.0,) * 7
            # The period's mean speed from the encoder: the speed estimate lags an
            # acceleration. The voltage applied over the period that ends now: the inverter
            # holds it in the stator frame while the rotor turns by w_e T_s, which, with the
            # currents' bow it causes, scales its mean in the rotor frame by 1 + (w_e T_s)^2 / 24.
            turn = (theta_e - theta_e0 + math.pi) % TWO_PI - math.pi
            w_e = turn * self._inv_ts
            scale = 1.0 + turn * turn / 24.0
            u_d_a, u_q_a = u_hist[self._delay]
            sums[0] += u_d_a * scale
            sums[1] += u_q_a * scale
            sums[2] += i_d + i_d0
            sums[3] += i_q + i_q0
            sums[4] += w_e
            sums[5] += w_e * (i_d + i_d0)
            sums[6] += w_e * (i_q + i_q0)
            self._count += 1
            if self._count == self._n:
                self._count = 0
                self._block(i_d, i_q)
        u_hist.insert(0, (u_d, u_q))
        del u_hist[self._delay + 1 :]
        self._last = (i_d, i_q, theta_e)

    @abstractmethod
    def _block(self, i_d_end: float, i_q_end: float) -> None:
        """The block that ends with the currents ``i_d_end``, ``i_q_end`` (A)."""


class FluxEstimator(VoltageBlocks):
    """Estimate of the permanent-magnet flux linkage from the applied voltage and the currents.

    The voltage equation is taken over blocks of ``FluxTuning.block`` s (``VoltageBlocks``).

    Parameters
    ----------
    motor : MotorParams
        The controller's model: R, L_d, L_q and the psi_f the estimate starts from.
    T_s : float
        Sampling period, s.
    u_dc : float
        DC link, V (the freezing threshold).
    delay_periods : int
        Periods between a command and the start of its application (``DelayMode``).
    i_max : float
        The current limit, A (the steadiness threshold).
    tuning : FluxTuning or None
        Noise model and freezing threshold (None: the defaults).
    """

    def __init__(
        self,
        motor: MotorParams,
        T_s: float,
        u_dc: float,
        delay_periods: int,
        i_max: float,
        tuning: FluxTuning | None = None,
    ) -> None:
        tuning = tuning or FluxTuning()
        super().__init__(T_s, tuning.block, delay_periods)
        self.tuning = tuning
        self._R = motor.R
        self._L_d = motor.L_d
        n = self._n
        self._L_q = motor.L_q
        self._L_q_over_block = motor.L_q / (n * T_s)
        self._L_d_over_block = motor.L_d / (n * T_s)
        self._di_steady = tuning.steady_share * i_max
        u_max = u_dc / math.sqrt(3.0)
        self.w_e_min = tuning.emf_share * u_max / motor.psi_f
        """Electrical speed below which psi_f is frozen, rad/s."""
        self._u_min = tuning.emf_share * u_max
        self._k_delta = min(1.0, n * T_s / tuning.angle_tau)
        self.delta = 0.0
        """The applied voltage's angle error in the rotor frame, rad."""
        r = self._r = tuning.noise**2
        # A random walk whose scalar filter settles with the gain K = block / tau: q = r K^2.
        self._q_c = r * (n * T_s / tuning.intercept_tau) ** 2
        self._q_psi = (tuning.prior * motor.psi_f * n * T_s / tuning.flux_tau) ** 2
        self._k_frozen = min(1.0, n * T_s / tuning.frozen_tau)
        self.psi_f = motor.psi_f
        """The estimate, Wb."""
        self.c = 0.0
        """The voltage neither the model nor the flux explains, V."""
        self._p_pp = (tuning.prior * motor.psi_f) ** 2
        self._p_pc = 0.0
        self._p_c0 = self._p_cc = u_max * u_max
        # The block speeds over the intercept's memory: psi_f is separable from c only where
        # the speed changed by w_e_min within it.
        self._w_history: deque[float] = deque(
            maxlen=max(1, round(tuning.intercept_tau / (n * T_s)))
        )

    def _block(self, i_d_end: float, i_q_end: float) -> None:
        """The voltage equations over the block that ends with the currents ``i_d_end``,
        ``i_q_end`` (A)."""
        inv_n = 1.0 / self._n
        u_d, u_q, i_d2, i_q2, w, w_i_d2, w_i_q2 = (x * inv_n for x in self._sums)
        di_d = i_d_end - self._start[0]
        di_q = i_q_end - self._start[1]
        # The d axis has no flux: what its equation leaves is the voltage's angle error in
        # the rotor frame (the speed estimate's lag over the advance), times u_q.
        y_d = u_d - 0.5 * self._R * i_d2 - self._L_d_over_block * di_d + 0.5 * self._L_q * w_i_q2
        if abs(u_q) >= self._u_min:
            self.delta += self._k_delta * (y_d / u_q - self.delta)
        y = (
            u_q
            + self.delta * u_d
            - 0.5 * self._R * i_q2
            - self._L_q_over_block * di_q
            - 0.5 * self._L_d * w_i_d2
        )
        history = self._w_history
        excited = bool(history) and abs(w - history[0]) >= self.w_e_min
        history.append(w)
        if not (excited and abs(w) >= self.w_e_min):
            self._freeze(w, y)
            return
        # c moves with the current: by the model's R times its change, at most.
        q = di_q * self._R
        self._correct(w, y, self._q_c + q * q, abs(di_q) <= self._di_steady)

    def _correct(self, w: float, y: float, q_c: float, flux: bool) -> None:
        """One Kalman step on y = w psi_f + c, c's variance grown by ``q_c`` (V^2) first;
        without ``flux`` psi_f is a consider parameter (its value and variance stand)."""
        p_pp = self._p_pp + self._q_psi
        p_pc = self._p_pc
        p_cc = self._p_cc + q_c
        g_p = p_pp * w + p_pc  # P h^T, h = [w, 1]
        g_c = p_pc * w + p_cc
        s = w * g_p + g_c + self._r
        e = y - w * self.psi_f - self.c
        k_c = g_c / s
        self.c += k_c * e
        self._p_cc = p_cc - k_c * g_c
        if flux:
            k_p = g_p / s
            self.psi_f += k_p * e
            self._p_pp = p_pp - k_p * g_p
            self._p_pc = p_pc - k_p * g_c
        else:
            self._p_pp = p_pp
            self._p_pc = p_pc - k_c * g_p

    def _freeze(self, w: float, y: float) -> None:
        """Follow c alone, psi_f held; c is unknown again once psi_f is observable (a current
        step moves it faster than any random walk would: its value is only a start)."""
        self.c += self._k_frozen * (y - w * self.psi_f - self.c)
        self._p_pc = 0.0
        self._p_cc = self._p_c0


FluxObserver = Callable[[float, float, float, float, float], None]
"""What the controller calls each period: i_d, i_q (A), theta_e (rad), u_d, u_q (V)."""


def _ignore(i_d: float, i_q: float, theta_e: float, u_d: float, u_q: float) -> None:
    """No flux estimate (speed and position modes)."""


def flux_observer(flux: FluxEstimator | None, current: DeadbeatCurrentController) -> FluxObserver:
    """The period's call of a controller: ``flux`` takes the samples and the voltage, and the
    current law (and its observer) the new psi_f; without ``flux``, nothing."""
    if flux is None:
        return _ignore

    def observe(i_d: float, i_q: float, theta_e: float, u_d: float, u_q: float) -> None:
        flux.update(i_d, i_q, theta_e, u_d, u_q)
        current.set_flux(flux.psi_f)

    return observe
