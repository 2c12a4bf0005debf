"""A plain PD position loop, the comparison for ``PositionLoop`` (docs/control.md).

Position error to torque: the position loop's P over a speed loop that is a P alone, J alpha_s
(w* - w) with the rules' alpha_s, no integrator and no observer; so tau = J alpha_s k_p e +
J alpha_s (v - w) + the trajectory's torque, P and D from the same rules' bandwidths.
"""

from __future__ import annotations

from dataclasses import dataclass

from drive.control.controller import ControllerConfig, DriveController
from drive.control.outer_loop import OuterCommand
from drive.control.params import EncoderParams, InverterParams, MotorParams
from drive.control.position_control import (
    SPEED_HEADROOM,
    PositionMove,
    position_controller,
    speed_bandwidth,
)
from drive.control.setpoint import Setpoint, SetpointKind

_new_tuple = tuple.__new__


class ProportionalSpeedLoop:
    """The speed loop of the PD: i_q = (J alpha_s (w* - w) + tau) / k_t, within the limit.

    Parameters
    ----------
    motor : MotorParams
        The controller's motor model (J, k_t).
    alpha_s : float
        The speed bandwidth, rad/s.
    i_q_max : float
        The current limit, A.
    """

    kind = SetpointKind.SPEED

    def __init__(self, motor: MotorParams, alpha_s: float, i_q_max: float) -> None:
        self._k = motor.J * alpha_s / motor.k_t
        self._inv_k_t = 1.0 / motor.k_t
        self._i_q_max = i_q_max

    def reset(self, w_m: float, i_q: float = 0.0) -> None:
        """Nothing to start: the loop has no state."""
        del w_m, i_q

    def compute(self, setpoint: Setpoint, theta_m: float, w_m: float) -> OuterCommand:
        """The i_q reference for a speed setpoint and a measured speed, rad/s."""
        del theta_m
        i_q = self._k * (setpoint.w_m - w_m) + setpoint.tau * self._inv_k_t
        lim = self._i_q_max
        return _new_tuple(OuterCommand, (max(-lim, min(lim, i_q)), i_q, 0.0))

    def update(
        self,
        setpoint: Setpoint,
        theta_m: float,
        w_m: float,
        cmd: OuterCommand,
        i_q_applied: float,
        i_q: float,
    ) -> None:
        """Nothing to advance: the loop has no state."""
        del setpoint, theta_m, w_m, cmd, i_q_applied, i_q


def proportional_speed_loop(
    motor: MotorParams, config: ControllerConfig, T_s: float
) -> ProportionalSpeedLoop:
    """The PD's speed loop at the rules' alpha_s of a resolved configuration."""
    del T_s
    return ProportionalSpeedLoop(motor, speed_bandwidth(config, motor), config.limits.i_q_max)


@dataclass(frozen=True)
class PdPositionMove(PositionMove):
    """A ``PositionMove`` made by the plain PD loop (its feedforward the same)."""

    def controller(
        self,
        motor: MotorParams,
        encoder: EncoderParams,
        inverter: InverterParams,
        config: ControllerConfig,
        T_s: float,
    ) -> DriveController:
        """The PD controller of the move (``position_controller`` over
        ``proportional_speed_loop``)."""
        return position_controller(
            motor,
            encoder,
            inverter,
            config,
            T_s,
            self.following_error_max,
            SPEED_HEADROOM * self.limits.v_max,
            speed_loop=proportional_speed_loop,
        )
