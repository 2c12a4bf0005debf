"""What every command shares: one-line errors with exit code 2, JSON on stdout, logs on stderr."""

from __future__ import annotations

import contextlib
import json
import math
import os
import sys
import tempfile
from dataclasses import replace
from pathlib import Path
from typing import Annotated, Any, NoReturn

import typer
from rich.console import Console
from rich.markup import escape
from rich.progress import Progress, ProgressColumn

from drive.controller import ControllerConfig, resolve
from drive.motor_file import MotorFile, MotorFileError, load_motor_file
from drive.params import T_DEAD_DEFAULT, EncoderParams, InverterParams, MotorParams
from drive.presets import PRESETS
from drive.rules import TuningError
from drive.tuning import CurrentLimits
from drive.tuning_file import TuningFileError, load_tuning, with_overrides

JsonOut = Annotated[bool, typer.Option("--json", help="Print one JSON object on stdout.")]
"""The ``--json`` flag of every command that reports: one object on stdout, logs on stderr."""

stderr = Console(stderr=True)
"""Progress and logs: never on stdout, which carries results."""


def fail(message: str) -> NoReturn:
    """Print one line to stderr and exit with code 2."""
    # Escaped: a message naming "[motor]" must not be read as rich markup and vanish.
    stderr.print(f"[bold red]error:[/] {escape(message)}", highlight=False, soft_wrap=True)
    raise typer.Exit(code=2)


def _clean(value: Any) -> Any:
    # JSON has no NaN or infinity: a metric that never settled is null.
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _clean(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_clean(v) for v in value]
    return value


def progress_bar(*columns: str | ProgressColumn) -> Progress:
    """A transient progress bar on stderr that refreshes only when told to (``refresh=True``
    on ``update``, or ``refresh()``).

    rich's default refresh thread would take the GIL from the loop being run or measured ten
    times a second, up to the 5 ms switch interval each time.
    """
    return Progress(*columns, console=stderr, transient=True, auto_refresh=False)


def table_cell(value: object) -> str:
    """A value as a table shows it: booleans as yes/NO, floats to 4 significant digits."""
    if isinstance(value, bool):
        return "yes" if value else "NO"
    if isinstance(value, float):
        return f"{value:.4g}"
    return str(value)


def print_json(obj: dict[str, Any]) -> None:
    """Exactly one JSON object on stdout."""
    sys.stdout.write(json.dumps(_clean(obj), indent=2, sort_keys=False) + "\n")
    sys.stdout.flush()


def motor_from_option(path: Path | None) -> MotorFile:
    """The motor file given by --motor, or Table 1 with the default encoder."""
    if path is None:
        return MotorFile(MotorParams(), EncoderParams())
    try:
        return load_motor_file(path)
    except MotorFileError as exc:
        fail(str(exc))


def bench_motor_from_option(path: Path | None) -> MotorFile:
    """As ``motor_from_option``, but Table 1 runs on the simulated control bench's inverter,
    with its 1.5 us of dead time (``drive.params.T_DEAD_DEFAULT``), which the controller
    compensates."""
    if path is None:
        return MotorFile(MotorParams(), EncoderParams(), InverterParams(t_dead=T_DEAD_DEFAULT))
    return motor_from_option(path)


def controller_from_option(name: str) -> ControllerConfig:
    """A controller preset by name."""
    try:
        return PRESETS[name]
    except KeyError:
        fail(f"unknown controller {name!r}; choose one of {', '.join(PRESETS)}")


TuningOpt = Annotated[
    Path | None,
    typer.Option(
        "--tuning", help="TOML file with a [tuning] table of bandwidths (docs/tuning.md)."
    ),
]
"""``--tuning FILE``: bandwidth overrides for the rule-based presets."""
BandwidthOpt = Annotated[
    list[str] | None,
    typer.Option(
        "--bandwidth",
        help="Override one bandwidth, NAME=RAD_S (current, current_observer, speed, eso, "
        "estimator, reference_filter); repeatable, wins over --tuning.",
    ),
]
"""``--bandwidth NAME=RAD_S``, repeatable."""
IMaxOpt = Annotated[
    float | None,
    typer.Option("--i-max", help="Current-vector limit, A peak (default: the motor file's)."),
]
"""``--i-max A``: the radius of the current-vector limit."""


def tuned_controller_or_fail(
    name: str,
    mf: MotorFile,
    T_s: float,
    tuning: Path | None = None,
    bandwidth: list[str] | None = None,
    i_max: float | None = None,
) -> ControllerConfig:
    """The preset ``name`` with the bandwidth overrides, checked for the motor and the rate.

    ``--i-max``, or else the motor file's ``[limits] i_max``, becomes the current-vector
    limit. Everything is
    checked here, before a bus is opened: a rate that does not resolve the motor or a
    bandwidth the rate does not support is one line and exit 2.
    """
    cfg = controller_from_option(name)
    if i_max is not None:
        if not (math.isfinite(i_max) and i_max > 0):
            fail(f"--i-max must be a positive number of amperes, got {i_max}")
        cfg = replace(cfg, limits=CurrentLimits(i_q_max=i_max))
    elif mf.limits is not None:
        cfg = replace(cfg, limits=CurrentLimits(i_q_max=mf.limits.i_max))
    if tuning is not None or bandwidth:
        if cfg.rule is None:
            rule_based = ", ".join(k for k, v in PRESETS.items() if v.rule is not None)
            fail(f"--tuning and --bandwidth apply to the rule-based presets ({rule_based})")
        try:
            bw = load_tuning(tuning) if tuning is not None else cfg.rule
            cfg = replace(cfg, rule=with_overrides(bw, bandwidth or []))
        except TuningFileError as exc:
            fail(str(exc))
    try:
        resolve(cfg, mf.motor, mf.encoder, T_s)
    except TuningError as exc:
        fail(str(exc))
    return cfg


def sample_period(rate_hz: float) -> float:
    """T_s from --rate, refusing nonsense."""
    if not (math.isfinite(rate_hz) and 100.0 <= rate_hz <= 100_000.0):
        fail(f"--rate must lie between 100 and 100000 Hz, got {rate_hz}")
    return 1.0 / rate_hz


def atomic_write_text(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` so that a reader sees the old file or the new one, never a
    part: a temporary file in the same directory, flushed to disk, then ``os.replace``. On any
    failure the temporary file is removed and the previous file is left as it was."""
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def check_output_file(path: Path, option: str = "--out") -> None:
    """Refuse, before anything starts, an output file that cannot be written (exit 2)."""
    if path.is_dir():
        fail(f"{option}: {path} is a directory")
    parent = path.parent
    if not parent.is_dir():
        fail(f"{option}: directory {parent} does not exist")
    if not os.access(parent, os.W_OK | os.X_OK):
        fail(f"{option}: directory {parent} is not writable")
    if path.exists() and not os.access(path, os.W_OK):
        fail(f"{option}: {path} is not writable")
