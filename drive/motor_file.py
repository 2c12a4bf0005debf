"""The motor file of design.md (TOML): read, checked, and written.

::

    [motor]          # SI units
    R = 2.857        # ohm
    L = 8.5e-3       # H (or L_d and L_q)
    psi_f = 0.175    # Wb
    pole_pairs = 4
    J = 0.003        # kg m^2
    B = 0.008        # N m s
    [encoder]
    counts_per_rev = 16384
    offset = 0.0     # rad, electrical angle of the encoder's zero
    [inverter]       # optional: the drive the motor is run from
    u_dc = 540.0     # V, nominal DC link (the measured one comes from Status)
    t_dead = 0.0     # s, dead time of the power stage
    [limits]         # optional: the motor's ratings
    i_max = 20.0     # A, peak phase current (the current-vector limit)
    speed_max_rpm = 3000.0

A value that is missing, not a number, zero or negative where that is impossible is refused with
a ``MotorFileError`` whose message is one line naming the key; the CLI turns it into exit code 2.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import tomllib

from drive.params import EncoderParams, InverterParams, MotorParams, RatedLimits


class MotorFileError(ValueError):
    """A motor file that cannot be used; the message names the file and the key."""


@dataclass(frozen=True)
class MotorFile:
    """The contents of a motor file."""

    motor: MotorParams
    encoder: EncoderParams
    inverter: InverterParams = InverterParams()  # noqa: RUF009 - frozen, shared safely
    limits: RatedLimits | None = None
    """The motor's ratings, when the file gives them."""


def _number(table: dict[str, Any], section: str, key: str, *, positive: bool) -> float:
    if key not in table:
        raise MotorFileError(f"[{section}] {key}: missing")
    value = table[key]
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise MotorFileError(f"[{section}] {key}: not a number ({value!r})")
    value = float(value)
    if not math.isfinite(value):
        raise MotorFileError(f"[{section}] {key}: not finite ({value!r})")
    if positive and value <= 0:
        raise MotorFileError(f"[{section}] {key}: must be positive, got {value!r}")
    return value


def _integer(table: dict[str, Any], section: str, key: str) -> int:
    value = _number(table, section, key, positive=True)
    if value != int(value):
        raise MotorFileError(f"[{section}] {key}: must be a whole number, got {value!r}")
    return int(value)


def parse_motor_file(text: str, source: str = "motor file") -> MotorFile:
    """Parse and check the text of a motor file.

    Raises
    ------
    MotorFileError
        One line naming the source and the offending key.
    """
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise MotorFileError(f"{source}: not valid TOML ({exc})") from exc
    try:
        m = data.get("motor")
        if not isinstance(m, dict):
            raise MotorFileError("[motor]: missing table")
        if "L_d" in m or "L_q" in m:
            L_d = _number(m, "motor", "L_d", positive=True)
            L_q = _number(m, "motor", "L_q", positive=True)
        else:
            L_d = L_q = _number(m, "motor", "L", positive=True)
        motor = MotorParams(
            R=_number(m, "motor", "R", positive=True),
            L_d=L_d,
            L_q=L_q,
            psi_f=_number(m, "motor", "psi_f", positive=True),
            p=_integer(m, "motor", "pole_pairs"),
            J=_number(m, "motor", "J", positive=True),
            B=_number(m, "motor", "B", positive=True),
        )
        e = data.get("encoder", {})
        if not isinstance(e, dict):
            raise MotorFileError("[encoder]: not a table")
        encoder = EncoderParams(
            counts_per_rev=_integer(e, "encoder", "counts_per_rev")
            if "counts_per_rev" in e
            else EncoderParams.counts_per_rev,
            offset=_number(e, "encoder", "offset", positive=False) if "offset" in e else 0.0,
        )
        inverter = _inverter(_table(data, "inverter"))
        limits = _limits(_table(data, "limits"))
    except MotorFileError as exc:
        raise MotorFileError(f"{source}: {exc}") from None
    return MotorFile(motor, encoder, inverter, limits)


def _table(data: dict[str, Any], section: str) -> dict[str, Any] | None:
    table = data.get(section)
    if table is not None and not isinstance(table, dict):
        raise MotorFileError(f"[{section}]: not a table")
    return table


def _inverter(t: dict[str, Any] | None) -> InverterParams:
    if t is None:
        return InverterParams()
    default = InverterParams()
    u_dc = _number(t, "inverter", "u_dc", positive=True) if "u_dc" in t else default.u_dc
    t_dead = _number(t, "inverter", "t_dead", positive=False) if "t_dead" in t else default.t_dead
    if t_dead < 0:
        raise MotorFileError(f"[inverter] t_dead: must not be negative, got {t_dead!r}")
    return InverterParams(u_dc=u_dc, t_dead=t_dead)


def _limits(t: dict[str, Any] | None) -> RatedLimits | None:
    if t is None:
        return None
    return RatedLimits(
        i_max=_number(t, "limits", "i_max", positive=True),
        speed_max_rpm=_number(t, "limits", "speed_max_rpm", positive=True),
    )


def load_motor_file(path: Path) -> MotorFile:
    """Read and check a motor file; unreadable files raise MotorFileError too."""
    try:
        text = path.read_text()
    except OSError as exc:
        raise MotorFileError(f"{path}: cannot read ({exc.strerror})") from exc
    return parse_motor_file(text, str(path))


def format_motor_file(mf: MotorFile, comment: str = "") -> str:
    """The TOML text of a motor file (round-trips through ``parse_motor_file``)."""
    m, e = mf.motor, mf.encoder
    head = "".join(f"# {line}\n" for line in comment.splitlines())
    if m.L_d == m.L_q:
        inductance = f"L = {m.L_d!r}        # H\n"
    else:
        inductance = f"L_d = {m.L_d!r}      # H\nL_q = {m.L_q!r}      # H\n"
    return (
        f"{head}[motor]          # SI units\n"
        f"R = {m.R!r}        # ohm, phase resistance\n"
        f"{inductance}"
        f"psi_f = {m.psi_f!r}    # Wb\n"
        f"pole_pairs = {m.p}\n"
        f"J = {m.J!r}        # kg m^2\n"
        f"B = {m.B!r}        # N m s\n"
        f"[encoder]\n"
        f"counts_per_rev = {e.counts_per_rev}\n"
        f"offset = {e.offset!r}     # rad, electrical angle of the encoder's zero\n"
        f"[inverter]\n"
        f"u_dc = {mf.inverter.u_dc!r}     # V, nominal DC link\n"
        f"t_dead = {mf.inverter.t_dead!r}   # s, dead time\n"
        + (
            ""
            if mf.limits is None
            else f"[limits]\n"
            f"i_max = {mf.limits.i_max!r}     # A, peak phase current\n"
            f"speed_max_rpm = {mf.limits.speed_max_rpm!r}\n"
        )
    )


def save_motor_file(path: Path, mf: MotorFile, comment: str = "") -> None:
    """Write a motor file."""
    path.write_text(format_motor_file(mf, comment))
