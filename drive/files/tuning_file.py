"""Bandwidth overrides for the rule-based presets: a ``[tuning]`` TOML table and NAME=VALUE pairs.

The keys (``KEYS``) and the file's format are in docs/tuning.md ("Overriding a bandwidth"). A key
that is unknown, not a number, or not positive is a ``TuningFileError`` whose message is one
line naming it; whether a value suits the control rate is checked by
``drive.control.rules.design`` when the controller is built.
"""

from __future__ import annotations

import math
from dataclasses import fields, replace
from pathlib import Path
from typing import Any

from can_protocol.errors import InvalidInput
from drive.control import Bandwidths
from drive.files.inputs import InputFileError, parse_toml, read_text

KEYS = tuple(f.name for f in fields(Bandwidths))
"""The bandwidths a tuning file or option may set."""


class TuningFileError(InvalidInput):
    """Tuning input that cannot be used; the message is one line."""


def _value(source: str, key: str, value: Any) -> float:
    if key not in KEYS:
        raise TuningFileError(f"{source}: unknown bandwidth {key!r}; choose from {', '.join(KEYS)}")
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise TuningFileError(f"{source}: {key} is not a number ({value!r})")
    if not (math.isfinite(value) and value > 0):
        raise TuningFileError(f"{source}: {key} must be a positive number of rad/s, got {value!r}")
    return float(value)


def parse_tuning(text: str, source: str = "tuning file") -> Bandwidths:
    """The ``[tuning]`` table of a TOML text.

    Raises
    ------
    TuningFileError
        One line naming the source and the key.
    """
    try:
        data = parse_toml(text, source)
    except InputFileError as exc:
        raise TuningFileError(str(exc)) from None
    table = data.get("tuning")
    if not isinstance(table, dict):
        raise TuningFileError(f"{source}: no [tuning] table")
    return Bandwidths(**{k: _value(f"{source} [tuning]", k, v) for k, v in table.items()})


def load_tuning(path: Path) -> Bandwidths:
    """The ``[tuning]`` table of a file (see ``parse_tuning``)."""
    try:
        text = read_text(path)
    except InputFileError as exc:
        raise TuningFileError(f"tuning file {exc}") from None
    return parse_tuning(text, f"tuning file {path}")


def with_overrides(base: Bandwidths, pairs: list[str]) -> Bandwidths:
    """``base`` with NAME=RAD_S pairs (``speed=200``, as ``--bandwidth`` gives them) applied.

    Raises
    ------
    TuningFileError
        One line that starts with the pair.
    """
    values: dict[str, float] = {}
    for pair in pairs:
        key, sep, raw = pair.partition("=")
        if not sep:
            raise TuningFileError(f"{pair!r}: expected NAME=RAD_S")
        try:
            number: Any = float(raw)
        except ValueError:
            number = raw
        values[key.strip()] = _value(repr(pair), key.strip(), number)
    return replace(base, **values)
