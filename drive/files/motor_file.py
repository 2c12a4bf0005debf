"""The motor file (TOML): read, checked, and written.

Its format, key by key with units, ranges and defaults, is in docs/inputs.md ("Motor files");
the ranges are ``MOTOR_RANGES``, ``ENCODER_RANGES``, ``INVERTER_RANGES``, ``LIMITS_RANGES`` and
``THERMAL_RANGES``.
A key that is missing, unknown, not a finite number or out of its range is a
``MotorFileError``: one line naming the file, the table and the key.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from drive.control import EncoderParams, InverterParams, MotorParams, RatedLimits, ThermalParams
from drive.files.inputs import (
    InputFileError,
    Range,
    check_keys,
    number,
    optional_number,
    parse_toml,
    read_toml,
    table,
)


class MotorFileError(InputFileError):
    """A motor file that cannot be used; the message names the file and the key."""


MOTOR_RANGES: dict[str, Range] = {
    "R": Range(1e-4, 1e3, "ohm"),
    "L": Range(1e-6, 10.0, "H"),
    "L_d": Range(1e-6, 10.0, "H"),
    "L_q": Range(1e-6, 10.0, "H"),
    "psi_f": Range(1e-5, 10.0, "Wb"),
    "pole_pairs": Range(1, 100, integer=True),
    "J": Range(1e-8, 1e3, "kg m^2"),
    "B": Range(1e-9, 1e3, "N m s"),
}
"""``[motor]``: plausible for anything from a hobby gimbal motor to a large industrial one."""

ENCODER_RANGES: dict[str, Range] = {
    "counts_per_rev": Range(4, 2**20, integer=True),
    "offset": Range(-100.0, 100.0, "rad"),
}
"""``[encoder]`` (optional; 16384 counts and offset 0 by default)."""

INVERTER_RANGES: dict[str, Range] = {
    "u_dc": Range(1.0, 2000.0, "V"),
    "t_dead": Range(0.0, 1e-5, "s"),
}
"""``[inverter]`` (optional; 540 V by default, and the dead time ``default_dead_time``)."""

MOSFET_U_DC_MAX = 100.0
"""Largest DC link, V, taken for a MOSFET stage when a file gives no ``t_dead``."""
T_DEAD_MOSFET = 0.5e-6
"""Dead time assumed for a MOSFET stage, s (low-voltage gate drivers: 0.2-1 us)."""
T_DEAD_IGBT = 1.5e-6
"""Dead time assumed above ``MOSFET_U_DC_MAX``, s (IGBT stages: 1-3 us; the simulated bench's)."""


def default_dead_time(u_dc: float) -> float:
    """The dead time (s) a motor file without ``t_dead`` gets for a DC link ``u_dc`` (V): a
    typical one for the voltage class, since compensating a typical dead time leaves only the
    difference to the true one uncompensated, and none all of it (docs/inputs.md)."""
    return T_DEAD_MOSFET if u_dc <= MOSFET_U_DC_MAX else T_DEAD_IGBT


LIMITS_RANGES: dict[str, Range] = {
    "i_max": Range(1e-3, 1e4, "A"),
    "speed_max_rpm": Range(1.0, 2e5, "r/min"),
    "i_rated": Range(1e-3, 1e4, "A"),
}
"""``[limits]`` (optional; ``i_max`` and ``speed_max_rpm`` together, ``i_rated`` optional
within them, at most ``i_max``)."""

THERMAL_RANGES: dict[str, Range] = {
    "r_th_winding": Range(1e-4, 1e3, "K/W"),
    "c_th_winding": Range(1e-3, 1e8, "J/K"),
    "r_th_coupling": Range(1e-4, 1e3, "K/W"),
    "r_th_rotor": Range(1e-4, 1e3, "K/W"),
    "c_th_rotor": Range(1e-3, 1e8, "J/K"),
    "t_ambient_c": Range(-60.0, 100.0, "C"),
    "t_ref_c": Range(-60.0, 100.0, "C"),
    "alpha_cu": Range(1e-4, 0.01, "1/K"),
    "alpha_psi": Range(-0.01, -1e-5, "1/K"),
    "t_warning_c": Range(-60.0, 400.0, "C"),
    "t_max_c": Range(-60.0, 400.0, "C"),
}
"""``[thermal]`` (optional; every key defaults to ``ThermalParams``'s, t_warning_c above
t_ref_c and below t_max_c). Without the table the simulated plant does not heat."""

TABLES = ("motor", "encoder", "inverter", "limits", "thermal")


@dataclass(frozen=True)
class MotorFile:
    """The contents of a motor file."""

    motor: MotorParams
    encoder: EncoderParams
    inverter: InverterParams = InverterParams()  # noqa: RUF009 - frozen, shared safely
    limits: RatedLimits | None = None
    """The motor's ratings, when the file gives them."""
    counts_given: bool = True
    """Whether the encoder's counts_per_rev is known (a file without it gets 16384): position
    mode counts the shaft in them and refuses an assumed number."""
    t_dead_given: bool = True
    """Whether the file gives the inverter's ``t_dead`` (without it: ``default_dead_time``)."""
    thermal: ThermalParams | None = None
    """The motor's thermal network and coefficients, when the file has ``[thermal]``."""


def parse_motor_file(text: str, source: str = "motor file") -> MotorFile:
    """Parse and check the text of a motor file.

    Raises
    ------
    MotorFileError
        One line naming the source and the offending key.
    """
    try:
        return _motor_file(parse_toml(text, source))
    except InputFileError as exc:
        raise MotorFileError(f"{source}: {exc}") from None


def _motor_file(data: dict[str, Any]) -> MotorFile:
    check_keys(data, "", TABLES)
    m = table(data, "motor", required=True)
    assert m is not None
    inductances = ("L_d", "L_q") if "L_d" in m or "L_q" in m else ("L",)
    keys = ("R", *inductances, "psi_f", "pole_pairs", "J", "B")
    check_keys(m, "[motor]", keys)
    v = {k: number(m, "[motor]", k, MOTOR_RANGES[k]) for k in keys}
    L_d = v.get("L_d", v.get("L"))
    L_q = v.get("L_q", v.get("L"))
    assert L_d is not None and L_q is not None
    motor = MotorParams(
        R=v["R"], L_d=L_d, L_q=L_q, psi_f=v["psi_f"], p=int(v["pole_pairs"]), J=v["J"], B=v["B"]
    )
    e = table(data, "encoder") or {}
    check_keys(e, "[encoder]", ENCODER_RANGES)
    encoder = EncoderParams(
        counts_per_rev=int(
            optional_number(
                e, "[encoder]", "counts_per_rev", ENCODER_RANGES["counts_per_rev"], 16384
            )
        ),
        offset=optional_number(e, "[encoder]", "offset", ENCODER_RANGES["offset"], 0.0),
    )
    inv = table(data, "inverter") or {}
    check_keys(inv, "[inverter]", INVERTER_RANGES)
    u_dc = optional_number(
        inv, "[inverter]", "u_dc", INVERTER_RANGES["u_dc"], InverterParams().u_dc
    )
    t_dead = optional_number(
        inv, "[inverter]", "t_dead", INVERTER_RANGES["t_dead"], default_dead_time(u_dc)
    )
    lim = table(data, "limits")
    limits = None if lim is None else _limits(lim)
    th = table(data, "thermal")
    thermal = None if th is None else _thermal(th)
    return MotorFile(
        motor,
        encoder,
        InverterParams(u_dc, t_dead),
        limits,
        "counts_per_rev" in e,
        "t_dead" in inv,
        thermal,
    )


def _thermal(th: dict[str, Any]) -> ThermalParams:
    """``[thermal]``: each key within its range or ``ThermalParams``'s default, and the
    warning between the reference temperature and the maximum."""
    check_keys(th, "[thermal]", THERMAL_RANGES)
    default = ThermalParams()
    v = {
        k: optional_number(th, "[thermal]", k, rng, getattr(default, k))
        for k, rng in THERMAL_RANGES.items()
    }
    if not v["t_warning_c"] < v["t_max_c"]:
        raise InputFileError(
            f"[thermal] t_warning_c: {v['t_warning_c']:g} C is not below t_max_c ="
            f" {v['t_max_c']:g} C (derating starts before the fault)"
        )
    if not v["t_ref_c"] < v["t_warning_c"]:
        raise InputFileError(
            f"[thermal] t_warning_c: {v['t_warning_c']:g} C is not above t_ref_c ="
            f" {v['t_ref_c']:g} C (derating starts above the reference temperature)"
        )
    return ThermalParams(**v)


def _limits(lim: dict[str, Any]) -> RatedLimits:
    """``[limits]``: i_max and speed_max_rpm, and i_rated within i_max if given."""
    check_keys(lim, "[limits]", LIMITS_RANGES)
    i_max = number(lim, "[limits]", "i_max", LIMITS_RANGES["i_max"])
    speed = number(lim, "[limits]", "speed_max_rpm", LIMITS_RANGES["speed_max_rpm"])
    i_rated = None
    if "i_rated" in lim:
        i_rated = number(lim, "[limits]", "i_rated", LIMITS_RANGES["i_rated"])
        if i_rated > i_max:
            raise InputFileError(
                f"[limits] i_rated: {i_rated:g} A exceeds i_max = {i_max:g} A"
                " (the rated current is at most the peak)"
            )
    return RatedLimits(i_max, speed, i_rated)


def load_motor_file(path: Path) -> MotorFile:
    """Read and check a motor file (UTF-8 TOML); unreadable files raise MotorFileError too."""
    try:
        return _motor_file(read_toml(path))
    except MotorFileError:
        raise
    except InputFileError as exc:
        message = str(exc)
        prefix = "" if message.startswith(str(path)) else f"{path}: "
        raise MotorFileError(f"{prefix}{message}") from None


SIGNIFICANT_DIGITS = 6
"""Digits a motor file keeps of a parameter: far finer than any identification resolves."""

OFFSET_DECIMALS = 6
"""Decimals of rad a motor file keeps of the encoder offset (1e-6 rad; a 2^20-count encoder's
step is 6e-6 mechanical rad)."""


def _rounded(value: float) -> str:
    """``value`` to ``SIGNIFICANT_DIGITS``, as a TOML float."""
    return repr(float(f"{value:.{SIGNIFICANT_DIGITS}g}") + 0.0)  # + 0.0: never "-0.0"


def _offset(value: float) -> str:
    return repr(round(value, OFFSET_DECIMALS) + 0.0)


def dead_time_unknown(u_dc: float) -> str:
    """What a motor file says in place of ``t_dead`` when the writer does not know it."""
    return (
        "# t_dead: not measured (the inverter's dead time, s, from its datasheet; without it"
        f" {default_dead_time(u_dc):g} s is assumed for this u_dc)\n"
    )


def format_motor_file(mf: MotorFile, comment: str = "", dead_time_known: bool = True) -> str:
    """The TOML text of a motor file, each parameter rounded to ``SIGNIFICANT_DIGITS`` and the
    encoder offset to ``OFFSET_DECIMALS`` decimals (what a reader reads, not 4.44e-16 rad or
    349.99999999999994); formatting what ``parse_motor_file`` reads back gives the same text.
    Without ``dead_time_known`` the file has no ``t_dead``, and a comment that says so."""
    m, e = mf.motor, mf.encoder
    head = "".join(f"# {line}\n" for line in comment.splitlines())
    if _rounded(m.L_d) == _rounded(m.L_q):  # equal as written, so one L (round trip stable)
        inductance = f"L = {_rounded(m.L_d)}        # H\n"
    else:
        inductance = f"L_d = {_rounded(m.L_d)}      # H\nL_q = {_rounded(m.L_q)}      # H\n"
    return (
        f"{head}[motor]          # SI units\n"
        f"R = {_rounded(m.R)}        # ohm, phase resistance\n"
        f"{inductance}"
        f"psi_f = {_rounded(m.psi_f)}    # Wb\n"
        f"pole_pairs = {m.p}\n"
        f"J = {_rounded(m.J)}        # kg m^2\n"
        f"B = {_rounded(m.B)}        # N m s\n"
        f"[encoder]\n"
        f"counts_per_rev = {e.counts_per_rev}\n"
        f"offset = {_offset(e.offset)}     # rad, electrical angle of the encoder's zero\n"
        f"[inverter]\n"
        f"u_dc = {_rounded(mf.inverter.u_dc)}     # V, nominal DC link\n"
        + (
            f"t_dead = {_rounded(mf.inverter.t_dead)}   # s, dead time\n"
            if dead_time_known
            else dead_time_unknown(mf.inverter.u_dc)
        )
        + (
            ""
            if mf.limits is None
            else f"[limits]\n"
            f"i_max = {_rounded(mf.limits.i_max)}     # A, peak phase current\n"
            f"speed_max_rpm = {_rounded(mf.limits.speed_max_rpm)}\n"
            + (
                ""
                if mf.limits.i_rated is None
                else f"i_rated = {_rounded(mf.limits.i_rated)}   # A, rated phase current\n"
            )
        )
        + _thermal_text(mf.thermal)
    )


def _thermal_text(thermal: ThermalParams | None) -> str:
    """The ``[thermal]`` table of a motor file, every key with its unit ("" without one)."""
    if thermal is None:
        return ""
    rows = (
        f"{key} = {_rounded(getattr(thermal, key))}   # {rng.unit}\n"
        for key, rng in THERMAL_RANGES.items()
    )
    return "[thermal]\n" + "".join(rows)


def save_motor_file(path: Path, mf: MotorFile, comment: str = "") -> None:
    """Write a motor file (UTF-8). Not atomic: the command line writes through its own
    atomic helper (``cli.common.atomic_write_text``) with ``format_motor_file``."""
    path.write_text(format_motor_file(mf, comment), encoding="utf-8")
