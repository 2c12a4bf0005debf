"""Input files read and checked in one place: UTF-8 TOML, known keys, numbers within ranges.

Every input file of the program (motor, scenario, axes and tuning files, key files) is read
here, at most ``MAX_INPUT_BYTES`` of it. What can be wrong with one (docs/inputs.md) is raised
as an ``InputFileError`` whose message is one line naming the file, the table and the key; the
command line turns it into exit code 2 before anything is opened or energised.
"""

from __future__ import annotations

import math
import os
import stat
import tomllib
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from can_protocol.errors import InvalidInput
from can_protocol.secoc import KeyFileError, parse_key

MAX_INPUT_BYTES = 1 << 20
"""The most that is read of an input file (1 MiB: the largest shipped is a few kB)."""


class InputFileError(InvalidInput):
    """An input file that cannot be used; ``str`` is one line naming the file and the key."""


def _oneline(text: object) -> str:
    return " ".join(str(text).split())


def parse_toml(text: str, source: str) -> dict[str, Any]:
    """The tables of a TOML text, or ``InputFileError`` naming ``source``."""
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise InputFileError(f"{source}: not valid TOML ({_oneline(exc)})") from None
    except RecursionError:
        raise InputFileError(f"{source}: not valid TOML (nested too deeply)") from None


def read_bytes(path: Path) -> bytes:
    """The bytes of a regular file of at most ``MAX_INPUT_BYTES``.

    Raises
    ------
    InputFileError
        One line: unreadable, a directory, a device or pipe (``/dev/zero``), or too large.
    """
    try:
        # O_NONBLOCK: opening a FIFO for reading waits for a writer, forever if none comes;
        # without blocking it opens at once, and fstat then refuses it (no effect on a file)
        with os.fdopen(os.open(path, os.O_RDONLY | os.O_NONBLOCK), "rb") as f:
            mode = os.fstat(f.fileno()).st_mode
            if stat.S_ISDIR(mode):
                raise InputFileError(f"{path}: is a directory, not a file")
            if not stat.S_ISREG(mode):
                raise InputFileError(f"{path}: not a regular file (a device or a pipe)")
            raw = f.read(MAX_INPUT_BYTES + 1)
    except IsADirectoryError:
        raise InputFileError(f"{path}: is a directory, not a file") from None
    except OSError as exc:
        raise InputFileError(f"{path}: cannot read ({exc.strerror or exc})") from None
    if len(raw) > MAX_INPUT_BYTES:
        raise InputFileError(f"{path}: larger than {MAX_INPUT_BYTES >> 20} MiB, not an input file")
    return raw


def read_text(path: Path) -> str:
    """The UTF-8 text of a file (see ``read_bytes``; a UTF-8 byte-order mark is allowed).

    Raises
    ------
    InputFileError
        One line: what ``read_bytes`` refuses, binary or non-UTF-8 text.
    """
    raw = read_bytes(path)
    if raw.startswith((b"\xff\xfe", b"\xfe\xff")):
        raise InputFileError(f"{path}: UTF-16 text; save the file as UTF-8")
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise InputFileError(
            f"{path}: not UTF-8 text (byte {exc.start}); an input file must be UTF-8"
        ) from None
    if "\x00" in text:
        raise InputFileError(f"{path}: a binary file (NUL bytes), not text")
    return text


def load_key(path: Path) -> bytes:
    """The 128-bit key of a key file (``can_protocol.secoc.parse_key``).

    Raises
    ------
    KeyFileError
        One line: what ``read_text`` refuses, a file others may read, no valid key.
    """
    try:
        text = read_text(path)
        mode = path.stat().st_mode
    except (InputFileError, OSError) as exc:
        raise KeyFileError(f"key file {exc}") from None
    return parse_key(text, mode, str(path))


def read_toml(path: Path) -> dict[str, Any]:
    """Read a UTF-8 TOML file (see ``read_text``).

    Raises
    ------
    InputFileError
        One line: what ``read_text`` refuses, bad TOML.
    """
    return parse_toml(read_text(path), str(path))


def check_keys(table: Mapping[str, Any], where: str, allowed: Iterable[str]) -> None:
    """Refuse the first key of ``table`` that is not ``allowed``, naming it (``where`` names
    the table, e.g. ``[motor]``; an empty ``where`` is the file's top level)."""
    allowed = tuple(allowed)
    for key in table:
        if key not in allowed:
            name = f"{where} {key}" if where else key
            raise InputFileError(f"{name}: unknown key (allowed: {', '.join(allowed)})")


def table(data: Mapping[str, Any], name: str, *, required: bool = False) -> dict[str, Any] | None:
    """The sub-table ``[name]`` of ``data``: None when absent and not ``required``."""
    value = data.get(name)
    if value is None:
        if required:
            raise InputFileError(f"[{name}]: missing table")
        return None
    if not isinstance(value, dict):
        raise InputFileError(f"[{name}]: not a table")
    return value


@dataclass(frozen=True, slots=True)
class Range:
    """The values a key may take: ``lo <= x <= hi`` (``lo`` excluded when ``open_lo``), in
    ``unit``; ``integer`` asks for a whole number."""

    lo: float
    hi: float
    unit: str = ""
    open_lo: bool = False
    integer: bool = False

    def __str__(self) -> str:
        unit = f" {self.unit}" if self.unit else ""
        if self.integer:
            return f"{int(self.lo)}..{int(self.hi)}{unit}"
        return f"{self.lo:g}..{self.hi:g}{unit}"

    def check(self, value: object, what: str) -> float:
        """``value`` as a float, or ``InputFileError`` naming ``what``."""
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise InputFileError(f"{what}: not a number ({value!r})")
        x = float(value)
        if not math.isfinite(x):
            raise InputFileError(f"{what}: not finite ({value!r})")
        if self.lo >= 0 and (x <= 0 if self.lo > 0 or self.open_lo else x < 0):
            word = "positive" if self.lo > 0 or self.open_lo else "non-negative"
            raise InputFileError(f"{what}: must be {word}, got {value!r}")
        if self.integer and x != int(x):
            raise InputFileError(f"{what}: must be a whole number, got {value!r}")
        low = x <= self.lo if self.open_lo else x < self.lo
        if low or x > self.hi:
            raise InputFileError(f"{what}: must lie in {self}, got {value!r}")
        return x


def number(t: Mapping[str, Any], where: str, key: str, rng: Range) -> float:
    """The required number ``t[key]``, checked against ``rng``."""
    if key not in t:
        raise InputFileError(f"{where} {key}: missing")
    return rng.check(t[key], f"{where} {key}")


def optional_number(
    t: Mapping[str, Any], where: str, key: str, rng: Range, default: float
) -> float:
    """``t[key]`` checked against ``rng``, or ``default`` when absent."""
    return number(t, where, key, rng) if key in t else default
