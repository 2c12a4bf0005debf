"""The outer loop: a setpoint and the mechanical state in, the q-axis current reference out.

``DriveController`` runs any object of the ``OuterLoop`` protocol ahead of its current loop;
with none it is in torque mode (``TorqueFeedthrough``). docs/control.md, "Outer loop".
"""

from __future__ import annotations

from typing import NamedTuple, Protocol

from drive.control.setpoint import Setpoint, SetpointKind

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


class TorqueFeedthrough:
    """Torque mode: the setpoint's torque over k_t is the i_q reference, within the limit.

    Parameters
    ----------
    k_t : float
        The controller's torque constant, N m/A.
    i_q_max : float
        The i_q limit, A.
    """

    kind = SetpointKind.TORQUE

    def __init__(self, k_t: float, i_q_max: float) -> None:
        self._inv_k_t = 1.0 / k_t
        self._i_q_max = i_q_max

    def reset(self, w_m: float, i_q: float = 0.0) -> None:
        """No state."""
        del w_m, i_q

    def compute(self, setpoint: Setpoint, theta_m: float, w_m: float) -> OuterCommand:
        """tau / k_t, limited to +-i_q_max."""
        del theta_m, w_m
        i_q = setpoint.tau * self._inv_k_t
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
        """No state."""
        del setpoint, theta_m, w_m, cmd, i_q_applied, i_q
