"""Where an axis's setpoints come from: the controller its mode needs, and its setpoints."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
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
    """

    torque_nm: Callable[[float], float]

    def controller(
        self,
        motor: MotorParams,
        encoder: EncoderParams,
        inverter: InverterParams,
        config: ControllerConfig,
        T_s: float,
    ) -> DriveController:
        """The scheme's current loop alone (``DriveController(..., outer_loop=None)``)."""
        return DriveController(motor, encoder, inverter, config, T_s, outer_loop=None)

    def setpoints(self, controller: DriveController) -> Callable[[float], Setpoint]:
        """The profile as torque setpoints (``Setpoint.torque``)."""
        del controller
        torque_nm = self.torque_nm
        return lambda t: Setpoint.torque(torque_nm(t))
