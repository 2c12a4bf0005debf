"""The files a user writes: the motor file, the tuning file, speed profiles, and the checks
every input goes through (``Range``, unknown keys, one-line errors).
"""

from drive.files.inputs import InputFileError, Range, check_keys, load_key, read_toml, table
from drive.files.motor_file import (
    ENCODER_RANGES,
    LIMITS_RANGES,
    MOTOR_RANGES,
    THERMAL_RANGES,
    MotorFile,
    MotorFileError,
    default_dead_time,
    format_motor_file,
    load_motor_file,
    parse_motor_file,
    save_motor_file,
)
from drive.files.profile import Profile
from drive.files.tuning_file import TuningFileError, load_tuning, parse_tuning, with_overrides

__all__ = [
    "ENCODER_RANGES",
    "LIMITS_RANGES",
    "MOTOR_RANGES",
    "THERMAL_RANGES",
    "InputFileError",
    "MotorFile",
    "MotorFileError",
    "Profile",
    "Range",
    "TuningFileError",
    "check_keys",
    "default_dead_time",
    "format_motor_file",
    "load_key",
    "load_motor_file",
    "load_tuning",
    "parse_motor_file",
    "parse_tuning",
    "read_toml",
    "save_motor_file",
    "table",
    "with_overrides",
]
