"""The outer loop: a setpoint and the mechanical state in, the q-axis current reference out.

``DriveController`` runs any object of the ``OuterLoop`` protocol ahead of its current loop;
with none it is in torque mode (``TorqueFeedthrough``). docs/control.md, "Outer loop".
"""

from __future__ import annotations

import math
from typing import NamedTuple, Protocol

from drive.control.flux_estimator import FluxEstimator
from drive.control.params import MotorParams
from drive.control.setpoint import Setpoint, SetpointKind
from drive.control.tuning import CurrentLoopTuning

_new_tuple = tuple.__new__


class OuterCommand(NamedTuple):
    """Output of an outer loop for one period (a NamedTuple: built every period).

    Attributes
    ----------
    i_q_ref : float
        Limited q-axis current reference, A.
    i_q_unlimited : float
        The reference before the limit, A.
    f_hat : float
        Estimated total disturbance of eq. 4 acting on the speed, rad/s^2 (0 without an
        observer).
    """

    i_q_ref: float
    i_q_unlimited: float
    f_hat: float


class OuterLoop(Protocol):
    """What ``DriveController`` needs of an outer loop (the compute/update pair).

    ``compute`` returns the i_q reference and changes nothing; ``update`` then moves the
    state with what really happened this period: ``i_q_applied``, the reference the current
    loop was given after the current-vector limit (or, under voltage saturation, the current
    that flows), and ``i_q``, the measured current. ``theta_m`` is the encoder's angle within
    a turn, rad; ``w_m`` the estimated speed, rad/s.
    """

    kind: SetpointKind
    """The setpoints it closes on."""

    def reset(self, w_m: float, i_q: float = 0.0) -> None:
        """Start bumplessly at the present speed (rad/s) and current (A)."""
        ...

    def compute(self, setpoint: Setpoint, theta_m: float, w_m: float) -> OuterCommand:
        """The i_q reference for this period."""
        ...

    def update(
        self,
        setpoint: Setpoint,
        theta_m: float,
        w_m: float,
        cmd: OuterCommand,
        i_q_applied: float,
        i_q: float,
    ) -> None:
        """Advance the state with what was applied (A) and measured (A)."""
        ...


def speed_loop_of(loop: OuterLoop) -> OuterLoop:
    """The loop under the loops that wrap one (a position loop, velocity mode's following-error
    guard: their ``speed_loop``), or ``loop`` itself."""
    while hasattr(loop, "speed_loop"):
        loop = loop.speed_loop
    return loop


class TorqueFeedthrough:
    """Torque mode: the setpoint's torque over k_t is the i_q reference, within the limit.

    With a flux estimate, k_t is 1.5 p times the estimated psi_f, not the model's. With a trim,
    an integrator adds to the reference what the current loop misses of it: the measured i_q
    against the torque's current passed through the current loop's expected response (a first
    order lag), so that a step does not wind it up. docs/control.md, "Torque mode accuracy".

    Parameters
    ----------
    k_t : float
        The controller's torque constant, N m/A.
    i_q_max : float
        The i_q limit, A.
    flux : FluxEstimator or None
        The flux estimate k_t follows (None: ``k_t`` as given).
    trim : float
        Bandwidth of the integral trim, rad/s (0: none).
    lag : float
        Time constant of the current loop's expected response, s (with a trim).
    T_s : float
        Sampling period, s (with a trim).
    """

    kind = SetpointKind.TORQUE

    def __init__(
        self,
        k_t: float,
        i_q_max: float,
        flux: FluxEstimator | None = None,
        trim: float = 0.0,
        lag: float = 0.0,
        T_s: float = 0.0,
    ) -> None:
        self._inv_k_t = 1.0 / k_t
        self.flux = flux
        """The flux estimate k_t follows (None: the model's); the controller feeds it."""
        self._k_per_psi = k_t / flux.psi_f if flux is not None else 0.0
        self._i_q_max = i_q_max
        self._trim_k = trim * T_s
        self._lag_alpha = -math.expm1(-T_s / lag) if lag > 0.0 else 1.0
        self.i_q_trim = 0.0
        """The integral trim, A."""
        self.i_q_expected = 0.0
        """What the current loop is expected to deliver of the torque's current, A."""

    def reset(self, w_m: float, i_q: float = 0.0) -> None:
        """Start without a trim, the current expected where it is; the flux estimate forgets
        the samples in flight."""
        del w_m
        self.i_q_trim = 0.0
        self.i_q_expected = i_q
        if self.flux is not None:
            self.flux.reset()

    def target(self, tau: float) -> float:
        """The current of a torque, A: tau over the (estimated) torque constant."""
        flux = self.flux
        if flux is None:
            return tau * self._inv_k_t
        return tau / (self._k_per_psi * flux.psi_f)

    def compute(self, setpoint: Setpoint, theta_m: float, w_m: float) -> OuterCommand:
        """tau / k_t plus the trim, limited to +-i_q_max."""
        del theta_m, w_m
        i_q = self.target(setpoint.tau) + self.i_q_trim
        lim = self._i_q_max
        i_q_ref = lim if i_q > lim else -lim if i_q < -lim else i_q
        return _new_tuple(OuterCommand, (i_q_ref, i_q, 0.0))

    def update(
        self,
        setpoint: Setpoint,
        theta_m: float,
        w_m: float,
        cmd: OuterCommand,
        i_q_applied: float,
        i_q: float,
    ) -> None:
        """Integrate the current's shortfall into the trim, unless the reference is limited."""
        del theta_m, w_m
        k = self._trim_k
        if k:
            expected = self.i_q_expected
            expected += self._lag_alpha * (self.target(setpoint.tau) - expected)
            self.i_q_expected = expected
            if i_q_applied == cmd.i_q_unlimited:
                self.i_q_trim += k * (expected - i_q)


TRIM_PER_CURRENT = 0.4
"""Integral trim bandwidth times the current loop's expected lag: the trim sees the current
loop as a gain of one."""


def torque_feedthrough(
    motor: MotorParams,
    cur: CurrentLoopTuning,
    i_q_max: float,
    T_s: float,
    flux: FluxEstimator | None,
) -> TorqueFeedthrough:
    """Torque mode's loop for a resolved current loop ``cur``: k_t from ``flux``, the integral
    trim at ``TRIM_PER_CURRENT`` of the current loop's bandwidth, i_q within ``i_q_max`` (A)."""
    # The loop's expected response: its error pole, the reference filter, the two periods
    # before the voltage acts.
    alpha_c = cur.bandwidth if cur.bandwidth is not None else 1.0 / T_s
    lag = 1.0 / alpha_c + 2.0 * T_s
    if cur.reference_filter is not None:
        lag += 1.0 / cur.reference_filter
    return TorqueFeedthrough(motor.k_t, i_q_max, flux, TRIM_PER_CURRENT / lag, lag, T_s)
