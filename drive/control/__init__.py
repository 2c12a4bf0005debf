"""The control law: parameters, transforms, tuning and its rules, setpoints and the outer-loop
protocol, the current and speed controllers with their observers, the speed estimator, and the
presets that name them.
"""

from drive.control.controller import (
    ControllerConfig,
    ControlOutput,
    DriveController,
    Measurement,
    Scheme,
    rate_limited,
    resolve,
    scheme_speed_loop,
)
from drive.control.current_control import DeadbeatCurrentController
from drive.control.current_observer import CurrentDisturbanceObserver, ObserverState
from drive.control.modes import SetpointSource, SpeedProfile, TorqueProfile
from drive.control.outer_loop import OuterCommand, OuterLoop, TorqueFeedthrough
from drive.control.params import (
    RPM_PER_RAD_S,
    T_DEAD_DEFAULT,
    TABLE_1,
    EncoderParams,
    InverterParams,
    MotorParams,
    RatedLimits,
    rad_s_to_rpm,
    rpm_to_rad_s,
)
from drive.control.pd_position import PdPositionMove, ProportionalSpeedLoop
from drive.control.position_control import (
    FOLLOWING_ERROR,
    FOLLOWING_ERROR_DEFAULT,
    PositionLoop,
    PositionMove,
    PositionTuning,
    check_move,
    position_controller,
    position_setpoints,
    speed_bandwidth,
)
from drive.control.presets import PRESETS, preset
from drive.control.rules import TuningError, check_rate, min_rate_hz, position_gain
from drive.control.setpoint import Setpoint, SetpointKind, speed_setpoints
from drive.control.speed_control import (
    AdrcSpeedController,
    PiSpeedController,
    continuous_observer,
)
from drive.control.speed_estimator import SpeedEstimator
from drive.control.trajectory import (
    MotionLimits,
    MotionState,
    Trajectory,
    plan_move,
    plan_speed_change,
)
from drive.control.transforms import (
    HALF_SQRT3,
    SQRT3,
    clarke,
    dead_time_error,
    hexagon_limit,
    inverse_clarke,
    inverse_park,
    park,
    wrap_angle,
)
from drive.control.tuning import (
    AdrcSpeedTuning,
    BandwidthMode,
    Bandwidths,
    CurrentLimits,
    CurrentObserverTuning,
    DelayMode,
    PiSpeedTuning,
    SpeedEstimatorTuning,
    SpeedObserverKind,
)

__all__ = [
    "FOLLOWING_ERROR",
    "FOLLOWING_ERROR_DEFAULT",
    "HALF_SQRT3",
    "PRESETS",
    "RPM_PER_RAD_S",
    "SQRT3",
    "TABLE_1",
    "T_DEAD_DEFAULT",
    "AdrcSpeedController",
    "AdrcSpeedTuning",
    "BandwidthMode",
    "Bandwidths",
    "ControlOutput",
    "ControllerConfig",
    "CurrentDisturbanceObserver",
    "CurrentLimits",
    "CurrentObserverTuning",
    "DeadbeatCurrentController",
    "DelayMode",
    "DriveController",
    "EncoderParams",
    "InverterParams",
    "Measurement",
    "MotionLimits",
    "MotionState",
    "MotorParams",
    "ObserverState",
    "OuterCommand",
    "OuterLoop",
    "PdPositionMove",
    "PiSpeedController",
    "PiSpeedTuning",
    "PositionLoop",
    "PositionMove",
    "PositionTuning",
    "ProportionalSpeedLoop",
    "RatedLimits",
    "Scheme",
    "Setpoint",
    "SetpointKind",
    "SetpointSource",
    "SpeedEstimator",
    "SpeedEstimatorTuning",
    "SpeedObserverKind",
    "SpeedProfile",
    "TorqueFeedthrough",
    "TorqueProfile",
    "Trajectory",
    "TuningError",
    "check_move",
    "check_rate",
    "clarke",
    "continuous_observer",
    "dead_time_error",
    "hexagon_limit",
    "inverse_clarke",
    "inverse_park",
    "min_rate_hz",
    "park",
    "plan_move",
    "plan_speed_change",
    "position_controller",
    "position_gain",
    "position_setpoints",
    "preset",
    "rad_s_to_rpm",
    "rate_limited",
    "resolve",
    "rpm_to_rad_s",
    "scheme_speed_loop",
    "speed_bandwidth",
    "speed_setpoints",
    "wrap_angle",
]
