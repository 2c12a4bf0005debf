"""Where an axis's setpoints come from: the controller its mode needs, and its setpoints."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Protocol

from drive.control.controller import ControllerConfig, DriveController
from drive.control.params import EncoderParams, InverterParams, MotorParams
from drive.control.setpoint import Setpoint, speed_setpoints


class SetpointSource(Protocol):
    """A mode of an axis: what ``drive.runtime.build_host`` builds a host from.

    ``TorqueProfile`` (torque mode), ``SpeedProfile`` (velocity mode) and ``PositionMove``
    (position mode) are the three today; a new mode is a class with these two methods, its
    outer loop and its setpoint kind.
    """

    def controller(
        self,
        motor: MotorParams,
        encoder: EncoderParams,
        inverter: InverterParams,
        config: ControllerConfig,
        T_s: float,
    ) -> DriveController:
        """The controller of this mode (the host's estimates; period ``T_s``, s)."""
        ...

    def setpoints(self, controller: DriveController) -> Callable[[float], Setpoint]:
        """The setpoint at each instant of the loop's time, s, for ``controller``."""
        ...


@dataclass(frozen=True)
class SpeedProfile:
    """Velocity mode: a speed profile, r/min over the loop's time, s; the scheme's speed loop.

    Parameters
    ----------
    speed_rpm : callable
        The speed reference at time t, r/min.
    """

    speed_rpm: Callable[[float], float]

    def controller(
        self,
        motor: MotorParams,
        encoder: EncoderParams,
        inverter: InverterParams,
        config: ControllerConfig,
        T_s: float,
    ) -> DriveController:
        """The scheme's controller, its speed loop outside (``DriveController``)."""
        return DriveController(motor, encoder, inverter, config, T_s)

    def setpoints(self, controller: DriveController) -> Callable[[float], Setpoint]:
        """The profile as speed setpoints (``speed_setpoints``)."""
        del controller
        return speed_setpoints(self.speed_rpm)


@dataclass(frozen=True)
class TorqueProfile:
    """Torque mode: a torque profile, N m over the loop's time, s; no outer loop (the torque
    over the estimated k_t is the i_q reference, within the current limit, with an integral
    trim: ``TorqueFeedthrough``).

    Parameters
    ----------
    torque_nm : callable
        The torque reference at time t, N m.
    t_dead : float or None
        The dead time the controller compensates, s; None: the inverter's (as the motor file
        gives it). 0 leaves the inverter's dead time to the loops (docs/control.md, "Torque
        mode accuracy").
    """

    torque_nm: Callable[[float], float]
    t_dead: float | None = None

    def controller(
        self,
        motor: MotorParams,
        encoder: EncoderParams,
        inverter: InverterParams,
        config: ControllerConfig,
        T_s: float,
    ) -> DriveController:
        """The scheme's current loop alone (``DriveController(..., outer_loop=None)``)."""
        if self.t_dead is not None:
            inverter = replace(inverter, t_dead=self.t_dead)
        return DriveController(motor, encoder, inverter, config, T_s, outer_loop=None)

    def setpoints(self, controller: DriveController) -> Callable[[float], Setpoint]:
        """The profile as torque setpoints (``Setpoint.torque``)."""
        del controller
        torque_nm = self.torque_nm
        return lambda t: Setpoint.torque(torque_nm(t))
