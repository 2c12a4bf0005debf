"""What every command shares: one-line errors with exit code 2, JSON on stdout, logs on stderr."""

from __future__ import annotations

import errno
import json
import math
import os
import secrets
import sys
from collections.abc import Iterator
from contextlib import contextmanager, suppress
from dataclasses import replace
from enum import StrEnum
from pathlib import Path
from typing import Annotated, Any, NoReturn

import typer
from rich.console import Console
from rich.markup import escape
from rich.progress import Progress, ProgressColumn

from can_protocol import Placement
from cli import exitcodes
from drive.control import (
    PRESETS,
    T_DEAD_DEFAULT,
    ControllerConfig,
    CurrentLimits,
    EncoderParams,
    InverterParams,
    MotorParams,
    ThermalLimits,
    ThermalTracking,
    preset,
    resolve,
)
from drive.files import (
    LIMITS_RANGES,
    MotorFile,
    Range,
    TuningFileError,
    load_motor_file,
    load_tuning,
    with_overrides,
)
from drive.host import HostConfig
from sim_backend.experiments import Scenario, find_scenario

JsonOut = Annotated[bool, typer.Option("--json", help="Print one JSON object on stdout.")]
"""The ``--json`` flag of every command that reports: one object on stdout, logs on stderr."""

MessageFilterOpt = Annotated[
    list[str] | None,
    typer.Option("--message", "-m", help="Decode only this message (repeatable)."),
]
"""``--message`` of the commands that decode a bus or a log."""
NodeFilterOpt = Annotated[
    list[int] | None,
    typer.Option("--node", help="Only this node id, 1..15 (repeatable: several axes)."),
]
"""``--node`` of the commands that decode a bus, a log or a dump: the axes to show."""
NodeOpt = Annotated[int, typer.Option("--node", help="Node id of the axis (1..15).")]
"""``--node`` of the commands that host one axis."""
SeedOpt = Annotated[int, typer.Option("--seed", help="Sensor-noise seed (embedded ECU).")]
"""``--seed`` of the commands that can run the embedded simulated ECU."""
PeerTimeoutOpt = Annotated[
    float,
    typer.Option(
        "--peer-timeout",
        help="No Feedback (wall clock) or Status (ECU time) for this long: FEEDBACK_LOST, s.",
    ),
]
"""``--peer-timeout`` of the commands that host a drive."""


def host_config(
    node: int, T_s: float, telemetry_decimation: int, peer_timeout: float
) -> HostConfig:
    """The host of a command that hosts a drive: ``--node``, ``--telemetry-decimation`` and
    ``--peer-timeout`` (s) for both the Feedback and the Status timeout; ``T_s`` in s."""
    return HostConfig(
        node_id=node,
        T_s=T_s,
        telemetry_decimation=telemetry_decimation,
        feedback_timeout_s=peer_timeout,
        status_timeout_s=peer_timeout,
    )


stderr = Console(stderr=True, emoji=False)  # a channel such as ff11::7079:ab:1 stays itself
"""Progress and logs: never on stdout, which carries results."""


def error_line(message: str) -> None:
    """Print ``error: message`` as one line to stderr."""
    # Escaped: a message naming "[motor]" must not be read as rich markup and vanish.
    stderr.print(f"[bold red]error:[/] {escape(message)}", highlight=False, soft_wrap=True)


def fail(message: str) -> NoReturn:
    """Print one line to stderr and exit with code 2."""
    error_line(message)
    raise typer.Exit(code=exitcodes.BAD_INPUT)


def interrupted(message: str) -> NoReturn:
    """Print one line to stderr and exit with code 130 (the power stage is already off)."""
    stderr.print(f"interrupted: {escape(message)}", highlight=False, soft_wrap=True)
    raise typer.Exit(code=exitcodes.INTERRUPTED)


SEED = Range(0, 2**63 - 1, integer=True)
"""``--seed``: numpy's generators take a non-negative integer."""

WALL_DURATION = Range(0.0, 7 * 86400.0, "s", open_lo=True)
"""``--duration`` of the commands that run on the wall clock (``drive sim``, ``drive dump``):
up to a week."""

NODE = Range(1, 15, integer=True)
"""``--node``: the low nibble of every identifier; 0 is not a node."""


MAX_RUN_PERIODS = 2_000_000
"""Longest run, in control periods (200 s at 10 kHz): the host keeps every period's trace in
memory for the metrics and the trace file."""


def periods_or_fail(duration: float, T_s: float) -> None:
    """Refuse a run longer than ``MAX_RUN_PERIODS`` periods of ``T_s``."""
    if duration / T_s > MAX_RUN_PERIODS:
        fail(
            f"a run of {duration:g} s at {1 / T_s:g} Hz is over {MAX_RUN_PERIODS} periods;"
            f" the longest is {MAX_RUN_PERIODS * T_s:g} s"
        )


def in_range_or_fail(option: str, value: float, rng: Range) -> float:
    """``value`` of ``option`` if it is finite and within ``rng``, else ``InputFileError``
    naming both (exit 2)."""
    return rng.check(value, option)


def nodes_or_fail(nodes: list[int] | None) -> list[int] | None:
    """The ``--node`` ids (None: every node), each checked, or exit 2 naming the bad one."""
    if not nodes:
        return None
    for node in nodes:
        in_range_or_fail("--node", node, NODE)
    return list(dict.fromkeys(nodes))


def path_option(option: str, value: str | None) -> Path | None:
    """A path given on the command line, or None; an empty string is refused (typer would
    turn it into the current directory)."""
    if value is None:
        return None
    if not value.strip():
        fail(f"{option}: an empty path")
    return Path(value)


def out_dir_or_fail(option: str, path: Path | None) -> Path | None:
    """Create the output directory now, before anything is opened or energised, or exit 2."""
    if path is None:
        return None
    if path.exists() and not path.is_dir():
        fail(f"{option} {path}: exists and is not a directory")
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        fail(f"{option} {path}: cannot create the directory ({exc.strerror or exc})")
    if not os.access(path, os.W_OK | os.X_OK):
        fail(f"{option} {path}: the directory is not writable")
    return path


def write_failed(path: Path, exc: OSError) -> NoReturn:
    """Exit 2 with one line for a file that could not be written (nothing of it is left)."""
    fail(f"cannot write {path}: {exc.strerror or exc}")


def _clean(value: Any) -> Any:
    # JSON has no NaN or infinity: a metric that never settled is null.
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _clean(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_clean(v) for v in value]
    return value


def progress_bar(*columns: str | ProgressColumn, console: Console | None = None) -> Progress:
    """A transient progress bar on stderr (or ``console``) that refreshes only when told to
    (``refresh=True`` on ``update``, or ``refresh()``).

    rich's default refresh thread would take the GIL from the loop being run or measured ten
    times a second, up to the 5 ms switch interval each time.
    """
    return Progress(*columns, console=console or stderr, transient=True, auto_refresh=False)


def table_cell(value: object) -> str:
    """A value as a table shows it: booleans as yes/NO, floats to 4 significant digits, in
    fixed point from 1e-3 to 1e7 (10940, not 1.094e+04), in exponent form beyond."""
    if isinstance(value, bool):
        return "yes" if value else "NO"
    if isinstance(value, float):
        if value == 0.0 or not math.isfinite(value):
            return f"{value:g}"
        magnitude = math.floor(math.log10(abs(float(f"{value:.4g}"))))
        if -3 <= magnitude < 7:
            return f"{value:.{max(0, 3 - magnitude)}f}"
        return f"{value:.4g}"
    return str(value)


RESOLUTION: tuple[tuple[str, float], ...] = (
    ("_rpm", 0.01),
    ("_a", 0.001),
    ("_v", 0.01),
    ("_percent", 0.1),
)
"""The step to which a value is shown, by the unit suffix of its name: speeds to 0.01 r/min,
currents to 1 mA (a sample's step is 5 mA; peak-to-peak and rms figures of many samples
resolve below it), voltages to 10 mV, shares to 0.1 %."""


def reading(name: str, value: object, T_s: float | None = None) -> str:
    """A named value as a terminal line shows it, rounded to its resolution (``RESOLUTION``;
    a time in s, ``_s``, to the control period ``T_s``: it is measured in periods); any other
    value as ``table_cell`` shows it (booleans yes/NO)."""
    if not isinstance(value, float) or not math.isfinite(value):
        return table_cell(value)
    step = T_s if name.endswith("_s") else None
    for suffix, resolution in RESOLUTION:
        if name.endswith(suffix):
            step = resolution
    if step is None:
        return table_cell(value)
    decimals = max(0, math.ceil(-math.log10(step) - 1e-9))
    return f"{round(value, decimals) + 0.0:.{decimals}f}"  # + 0.0: no "-0.00"


def summary_lines(summary: dict[str, Any]) -> list[str]:
    """A JSON-ready summary as aligned ``key: value`` lines for a terminal: numbers as table
    cells show them, a nested object on its line as ``name value, ...``, never a repr."""

    def text(value: Any) -> str:
        if isinstance(value, dict):
            return ", ".join(f"{k} {text(v)}" for k, v in value.items()) or "none"
        if isinstance(value, list):
            return ", ".join(text(v) for v in value) or "none"
        return table_cell(value)

    width = max((len(k) for k in summary), default=0)
    return [f"{k:>{width}}: {text(v)}" for k, v in summary.items()]


def print_json(obj: dict[str, Any]) -> None:
    """Exactly one JSON object on stdout."""
    sys.stdout.write(json.dumps(_clean(obj), indent=2, sort_keys=False) + "\n")
    sys.stdout.flush()


@contextmanager
def atomic_path(path: Path, keep_on_error: bool = False) -> Iterator[Path]:
    """A temporary file beside ``path`` that replaces it when the block ends without error.

    The temporary name keeps ``path``'s suffixes (a writer that picks its format by the
    extension, as python-can's ``Logger`` and matplotlib's ``savefig`` do, picks the same one)
    and lies in the same directory (``os.replace`` is atomic only within one file system). A
    reader never sees a half-written ``path``: it sees the old file or the whole new one. If
    the block raises, the temporary file is removed and ``path`` is left as it was; with
    ``keep_on_error`` (a stream whose writer the block closes on every way out, such as the
    frames of an interrupted run) it replaces ``path`` all the same. Only a regular file is
    replaced: a device node, a pipe or a socket at ``path`` (``/dev/null``) is refused before
    the block runs, as renaming over it would put a regular file in its place.
    """
    if not path.name or path.is_dir():  # '.', '..', '/', or a directory: nowhere to rename to
        raise IsADirectoryError(errno.EISDIR, "Is a directory", str(path))
    if path.exists() and not path.is_file():
        raise FileExistsError(
            errno.EEXIST, "not a regular file (a device, pipe or socket); not replaced", str(path)
        )
    tmp = path.with_name(f".tmp-{secrets.token_hex(4)}-{path.name}")
    try:
        yield tmp
    except BaseException:
        with suppress(OSError):
            if keep_on_error and tmp.exists():
                os.replace(tmp, path)
            else:
                tmp.unlink()
        raise
    try:
        os.replace(tmp, path)
    except BaseException:
        with suppress(OSError):
            tmp.unlink()  # the rename failed: the old file stands, and no temporary is left
        raise


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically: a temporary file, flushed to disk, then renamed.

    Raises
    ------
    OSError
        If the directory is missing or read-only, the disk full, the file-size limit reached;
        ``path`` is then untouched.
    """
    with atomic_path(path) as tmp, tmp.open("wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())


def atomic_write_text(path: Path, text: str, encoding: str = "utf-8") -> None:
    """Write ``text`` to ``path`` atomically (see ``atomic_write_bytes``)."""
    atomic_write_bytes(path, text.encode(encoding))


def motor_from_option(path: Path | None) -> MotorFile:
    """The motor file given by --motor, or Table 1 with the default encoder."""
    if path is None:
        return MotorFile(MotorParams(), EncoderParams())
    return load_motor_file(path)


def motor_name(path: Path | None) -> str:
    """The motor as a figure's title names it: its file's name, or Table 1's."""
    return "Table 1 motor" if path is None else f"motor {path.name}"


def bench_motor_from_option(path: Path | None) -> MotorFile:
    """As ``motor_from_option``, but Table 1 runs on the simulated control bench's inverter,
    with its 1.5 us of dead time (``drive.control.params.T_DEAD_DEFAULT``), which the controller
    compensates."""
    if path is None:
        return MotorFile(MotorParams(), EncoderParams(), InverterParams(t_dead=T_DEAD_DEFAULT))
    return motor_from_option(path)


def scenario_or_fail(name: str, option: str = "--scenario") -> Scenario:
    """A paper scenario by name, or a scenario file (``.toml``), or exit 2 with one line that
    names ``option``."""
    try:
        return find_scenario(name)
    except ValueError as exc:
        fail(f"{option}: {exc}")


def controller_from_option(name: str, option: str = "--controller") -> ControllerConfig:
    """A controller preset by name, or exit 2 with one line that names ``option``."""
    try:
        return preset(name)
    except ValueError as exc:
        fail(f"{option}: {exc}")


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
RateOpt = Annotated[float, typer.Option("--rate", help="Control rate, Hz.")]
"""``--rate HZ``: the control rate (the command gives the default)."""
MotorOpt = Annotated[Path | None, typer.Option("--motor", help="Motor file (TOML).")]
"""``--motor FILE``: the motor file (default: Table 1's motor)."""


def placement_or_fail(text: str | Placement) -> Placement:
    """``--placement``: host or drive."""
    if isinstance(text, Placement):
        return text  # the default
    try:
        return Placement[text.upper()]
    except KeyError:
        fail(f"--placement must be host or drive, got {text!r}")


PlacementOpt = Annotated[
    Placement,
    typer.Option(
        "--placement",
        help="host: the host closes the current loop; drive: the ECU does (protocol 3).",
        parser=lambda s: placement_or_fail(s),
        metavar="host|drive",
    ),
]
"""``--placement host|drive``: where the current loop is closed (docs/running.md)."""
HostRateOpt = Annotated[
    float | None,
    typer.Option(
        "--host-rate", help="--placement drive: the host's setpoint rate, Hz (default 1000)."
    ),
]
"""``--host-rate HZ``: the drive placement's setpoint rate."""


class ThermalMode(StrEnum):
    """``--thermal``: what the host's sensorless temperature does (docs/thermal.md)."""

    OFF = "off"
    ESTIMATE = "estimate"
    DERATE = "derate"
    FOLLOW = "follow"

    def tracking(self, mf: MotorFile) -> ThermalTracking | None:
        """The tracking of this mode, with the motor file's ``[thermal]`` coefficients and
        limits (the defaults without one) and its network's observer (none without one); None:
        off."""
        if self is ThermalMode.OFF:
            return None
        limits = ThermalLimits() if mf.thermal is None else mf.thermal.limits()
        return ThermalTracking(
            limits=limits,
            derate=self is not ThermalMode.ESTIMATE,
            follow=self is ThermalMode.FOLLOW,
            network=mf.thermal,
        )


ThermalOpt = Annotated[
    ThermalMode,
    typer.Option(
        "--thermal",
        help="The host's sensorless temperature: off; estimate (R, psi_f and the temperatures"
        " in the trace); derate (and the current limit derated, OVERTEMPERATURE beyond"
        " t_max_c); follow (and the current law's model follows R and psi_f).",
    ),
]
"""``--thermal MODE``: the host tracks R and psi_f (host placement)."""


def tuned_controller_or_fail(
    name: str,
    mf: MotorFile,
    T_s: float,
    tuning: Path | None = None,
    bandwidth: list[str] | None = None,
    i_max: float | None = None,
    thermal: ThermalMode = ThermalMode.OFF,
) -> ControllerConfig:
    """The preset ``name`` with the bandwidth overrides, checked for the motor and the rate.

    ``--i-max``, or else the motor file's ``[limits] i_max``, becomes the current-vector
    limit; ``--i-max`` lies within the range of that key and not above the file's value (or,
    without ``[limits]``, the preset's).
    Everything is checked here, before a bus is opened: a rate that does not resolve the motor or a
    bandwidth the rate does not support is one line and exit 2.
    """
    cfg = _limited(controller_from_option(name), mf, i_max)
    if tuning is not None or bandwidth:
        cfg = _retuned(cfg, tuning, bandwidth or [])
    cfg = replace(cfg, thermal=thermal.tracking(mf))
    resolve(cfg, mf.motor, mf.encoder, T_s)
    return cfg


def _limited(cfg: ControllerConfig, mf: MotorFile, i_max: float | None) -> ControllerConfig:
    """``cfg`` with the current-vector limit of ``--i-max`` or else of the motor file."""
    if i_max is None:
        if mf.limits is None:
            return cfg
        return replace(cfg, limits=CurrentLimits(i_q_max=mf.limits.i_max))
    in_range_or_fail("--i-max", i_max, LIMITS_RANGES["i_max"])
    if mf.limits is not None and i_max > mf.limits.i_max:
        fail(
            f"--i-max {i_max:g} A exceeds the motor file's [limits] i_max"
            f" ({mf.limits.i_max:g} A): --i-max may lower the motor's rating, not raise it"
        )
    if mf.limits is None and i_max > cfg.limits.i_q_max:
        fail(
            f"--i-max {i_max:g} A exceeds the {cfg.limits.i_q_max:g} A of a motor without"
            " [limits]: --i-max may lower the limit, not raise it (give the motor file a"
            " [limits] i_max)"
        )
    return replace(cfg, limits=CurrentLimits(i_q_max=i_max))


def _retuned(cfg: ControllerConfig, tuning: Path | None, bandwidth: list[str]) -> ControllerConfig:
    """``cfg`` with the bandwidths of ``--tuning`` and the overrides of ``--bandwidth``."""
    if cfg.rule is None:
        rule_based = ", ".join(k for k, v in PRESETS.items() if v.rule is not None)
        fail(f"--tuning and --bandwidth apply to the rule-based presets ({rule_based})")
    try:
        bw = load_tuning(tuning) if tuning is not None else cfg.rule
    except TuningFileError as exc:
        fail(f"--tuning: {exc}")
    try:
        return replace(cfg, rule=with_overrides(bw, bandwidth))
    except TuningFileError as exc:
        fail(f"--bandwidth {exc}")


def sample_period(rate_hz: float) -> float:
    """T_s from --rate, refusing nonsense."""
    if not (math.isfinite(rate_hz) and 100.0 <= rate_hz <= 100_000.0):
        fail(f"--rate must lie between 100 and 100000 Hz, got {rate_hz}")
    return 1.0 / rate_hz


def check_output_file(path: Path, option: str = "--out") -> None:
    """Refuse, before anything starts, an output file that cannot be written (exit 2)."""
    if path.is_dir():
        fail(f"{option}: {path} is a directory")
    if path.exists() and not path.is_file():
        fail(f"{option}: {path} is not a regular file (a device, pipe or socket)")
    parent = path.parent
    if not parent.is_dir():
        fail(f"{option}: directory {parent} does not exist")
    if not os.access(parent, os.W_OK | os.X_OK):
        fail(f"{option}: directory {parent} is not writable")
    if path.exists() and not os.access(path, os.W_OK):
        fail(f"{option}: {path} is not writable")
