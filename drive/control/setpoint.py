"""What the drive is told to follow: a torque, a speed or a position, with feedforward terms.

The kind names the loop that closes on the setpoint (docs/control.md, "Outer loop"); the other
fields are that loop's feedforward.
"""

from __future__ import annotations

from collections.abc import Callable
from enum import StrEnum
from typing import NamedTuple

from drive.control.params import RPM_PER_RAD_S

_new_tuple = tuple.__new__


class SetpointKind(StrEnum):
    """Which quantity a setpoint commands, and so which outer loop closes on it."""

    TORQUE = "torque"
    """No outer loop: the torque goes to the current reference through k_t."""
    SPEED = "speed"
    """A speed loop: ``w_m`` is the reference, ``tau`` its torque feedforward."""
    POSITION = "position"
    """A position loop over the speed loop: ``theta_m`` is the reference (multi-turn, from
    where the loop started), ``w_m`` and ``tau`` its feedforward."""


class Setpoint(NamedTuple):
    """One period's setpoint (a NamedTuple, as every per-period record: a profile yields one
    every period).

    Attributes
    ----------
    kind : SetpointKind
        What is commanded.
    w_m : float
        Mechanical speed, rad/s: the reference of ``SPEED``, a feedforward of a position.
    tau : float
        Torque, N m: the reference of ``TORQUE``, a feedforward of the loops above it.
    theta_m : float
        Mechanical angle, rad: the reference of a position.
    a_m : float
        The planned mechanical acceleration, rad/s^2: what the current law's back-EMF leads the
        speed estimate by (a trajectory's; 0 where nothing is planned).
    """

    kind: SetpointKind
    w_m: float = 0.0
    tau: float = 0.0
    theta_m: float = 0.0
    a_m: float = 0.0

    @classmethod
    def torque(cls, tau: float) -> Setpoint:
        """A torque setpoint, N m."""
        return cls(SetpointKind.TORQUE, tau=tau)

    @classmethod
    def position(cls, theta_m: float, w_ff: float = 0.0, tau_ff: float = 0.0) -> Setpoint:
        """A position setpoint, rad, with speed (rad/s) and torque (N m) feedforward."""
        return cls(SetpointKind.POSITION, w_m=w_ff, tau=tau_ff, theta_m=theta_m)

    @classmethod
    def speed(cls, w_m: float, tau_ff: float = 0.0) -> Setpoint:
        """A speed setpoint, rad/s, with a torque feedforward, N m."""
        return cls(SetpointKind.SPEED, w_m=w_m, tau=tau_ff)


def speed_setpoints(speed_rpm: Callable[[float], float]) -> Callable[[float], Setpoint]:
    """Speed setpoints over time from a speed reference in r/min (a profile's ``value``)."""
    speed = SetpointKind.SPEED

    def at(t: float) -> Setpoint:
        # rpm_to_rad_s inline and tuple.__new__ in place of NamedTuple's Python-level __new__
        # (the order is Setpoint's): called every period.
        return _new_tuple(Setpoint, (speed, speed_rpm(t) / RPM_PER_RAD_S, 0.0, 0.0, 0.0))

    return at
