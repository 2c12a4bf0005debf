"""Bus options as python-can's own tools spell them, shared by every command that opens a bus."""

from __future__ import annotations

import functools
import inspect
import signal
from collections.abc import Callable, Collection, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Annotated, Any, ParamSpec, TypeVar, overload

import can
import typer

from can_protocol.budget import BusTraffic, SharedBus, check_bus_budget, check_shared_budget
from cli.common import fail, in_range_or_fail, interrupted, stderr
from drive.files import Range, load_key
from drive.runtime import BUS_ERRORS, BusConfig, BusOpenError, open_bus, resolve_config

Interface = Annotated[
    str | None,
    typer.Option("-i", "--interface", help="python-can interface (socketcan, udp_multicast, ...)."),
]
Channel = Annotated[
    str | None, typer.Option("-c", "--channel", help="python-can channel (can0, an ff11:: group).")
]
Bitrate = Annotated[int | None, typer.Option("-b", "--bitrate", help="Nominal bitrate, bit/s.")]
Fd = Annotated[bool, typer.Option("--fd", help="CAN FD frames.")]
DataBitrate = Annotated[
    int | None, typer.Option("--data-bitrate", help="CAN FD data-phase bitrate, bit/s.")
]
BusKwargs = Annotated[
    list[str] | None,
    typer.Option(
        "--bus-kwargs",
        metavar="KEY=VALUE",
        help="An option of the python-can interface (repeatable), e.g. --bus-kwargs port=43113"
        " for udp_multicast's UDP port; values that look like an int, a float or a bool are"
        " converted, as python-can's own tools do.",
    ),
]
NoFilters = Annotated[
    bool,
    typer.Option(
        "--no-filters",
        help="Open the bus without acceptance filters: every frame on it reaches the nodes,"
        " which then count all foreign traffic (by default a node's bus passes only the"
        " identifiers it receives; docs/running.md).",
    ),
]

_KEYWORD = inspect.Parameter.KEYWORD_ONLY
_BUS_PARAMETERS = (
    inspect.Parameter("interface", _KEYWORD, default=None, annotation=Interface),
    inspect.Parameter("channel", _KEYWORD, default=None, annotation=Channel),
    inspect.Parameter("bitrate", _KEYWORD, default=None, annotation=Bitrate),
    inspect.Parameter("fd", _KEYWORD, default=False, annotation=Fd),
    inspect.Parameter("data_bitrate", _KEYWORD, default=None, annotation=DataBitrate),
    inspect.Parameter("bus_kwargs", _KEYWORD, default=None, annotation=BusKwargs),
)
_NO_FILTERS = inspect.Parameter("no_filters", _KEYWORD, default=False, annotation=NoFilters)


@dataclass(frozen=True)
class BusOptions:
    """The bus options of a command line as given (``-i``, ``-c``, ``-b``, ``--fd``,
    ``--data-bitrate``, ``--bus-kwargs``, ``--no-filters``; ``--spin-us`` for a command in
    real time),
    checked only when the command asks (``config_or_fail``, ``spin_s_or_fail``), so that
    its other options are checked in their own order."""

    interface: str | None = None
    channel: str | None = None
    bitrate: int | None = None
    fd: bool = False
    data_bitrate: int | None = None
    bus_kwargs: list[str] | None = None
    spin_us: float | None = None
    no_filters: bool = False

    def given(self) -> bool:
        """Whether the user named a bus (on the command line or in python-can's
        configuration): ``bus_given``."""
        return bus_given(self.interface, self.channel)

    def config_or_fail(self) -> BusConfig:
        """The bus to open, ``--bus-kwargs`` parsed, or exit 2 with one line."""
        if self.no_filters and not self.given():
            fail("--no-filters opens a bus without acceptance filters: give the bus with -i/-c")
        return BusConfig(
            self.interface,
            self.channel,
            self.bitrate,
            self.fd,
            self.data_bitrate,
            bus_kwargs_or_fail(self.bus_kwargs),
            filtered=not self.no_filters,
        )


NO_BUS = BusOptions()
"""No bus option given: a command's default for its ``bus`` parameter."""

P = ParamSpec("P")
R = TypeVar("R")


def with_bus_options(
    *, realtime: bool = False, spin_us: float | None = None, filtered: bool = True
) -> Callable[[Callable[P, R]], Callable[..., R]]:
    """The command with the six bus options in place of its parameter ``bus`` (a
    ``BusOptions``): one list of them, the same help and order in every command; with
    ``realtime``, ``--spin-us`` after them (default ``spin_us``); then, for a command whose
    nodes open their bus with acceptance filters (``filtered``), ``--no-filters``."""
    extra = [inspect.Parameter("spin_us", _KEYWORD, default=spin_us, annotation=SpinUs)]
    added = [*_BUS_PARAMETERS, *(extra if realtime else []), *([_NO_FILTERS] if filtered else [])]
    names = [p.name for p in added]

    def decorate(command: Callable[P, R]) -> Callable[..., R]:
        signature = inspect.signature(command, eval_str=True)
        params = list(signature.parameters.values())
        at = [p.name for p in params].index("bus")
        params[at : at + 1] = [p.replace(kind=params[at].kind) for p in added]

        @functools.wraps(command)
        def wrapper(*args: Any, **kwargs: Any) -> R:
            bus = BusOptions(**{n: kwargs.pop(n) for n in names if n in kwargs})
            return command(*args, bus=bus, **kwargs)  # type: ignore[arg-type]

        wrapper.__signature__ = signature.replace(parameters=params)  # type: ignore[attr-defined]
        wrapper.__annotations__ = {p.name: p.annotation for p in params}
        return wrapper

    return decorate


KeyFile = Annotated[
    Path | None,
    typer.Option(
        "--key",
        metavar="FILE",
        help="SecOC: authenticate Control and HostHeartbeat with this node's 128-bit key (one"
        " line of 32 hex digits, in a file only its owner may read). Both ends need the same"
        " key, or neither: a mixed configuration is refused.",
    ),
]


def key_or_fail(path: Path | None) -> bytes | None:
    """The ``--key`` file's key, or exit 2 with one line (unreadable, shared, malformed)."""
    if path is None:
        return None
    return load_key(path)


_OWN_OPTIONS = ("interface", "channel", "bitrate", "fd", "data_bitrate")


def bus_kwargs_or_fail(items: list[str] | None) -> dict[str, Any]:
    """The ``--bus-kwargs`` options as keyword arguments of ``can.Bus``, or exit 2."""
    options: dict[str, Any] = {}
    for item in items or []:
        key, sep, value = item.partition("=")
        if not sep or not key.isidentifier():
            fail(f"--bus-kwargs {item!r}: expected KEY=VALUE, e.g. port=43113")
        if key in _OWN_OPTIONS:
            fail(f"--bus-kwargs {item!r}: give {key} with its own option")
        options[key] = can.util.cast_from_string(value)
    return options


SpinUs = Annotated[
    float | None,
    typer.Option(
        "--spin-us",
        help="Real time: poll the bus without blocking for N us before each tick and each"
        " frame due (the host: before each Feedback; the ECU: before each period and after"
        " each Feedback, for its answer). 0 blocks; a larger N costs CPU and saves wake-ups."
        " Default for `drive run` and `drive sim --realtime`: 3 times this machine's wake-up"
        " lateness, measured at start (at most the period for the host, half of it for the"
        " ECU); 0 for `drive dashboard`.",
        show_default=False,
    ),
]


SPIN_US = Range(0.0, 1e6, "us")
"""``--spin-us``: up to a second (beyond the longest tick period, it polls all the time)."""

BITRATE = Range(1000, 10_000_000, "bit/s", integer=True)
"""``-b`` and ``--data-bitrate``: what CAN and CAN FD controllers run at."""


@overload
def spin_s_or_fail(spin_us: float) -> float: ...
@overload
def spin_s_or_fail(spin_us: None) -> None: ...
def spin_s_or_fail(spin_us: float | None) -> float | None:
    """The busy-wait tail in seconds, refused if negative, not finite or beyond a second; None
    (the default: measured at start, ``drive.runtime.realtime.default_spin_s``) stays None."""
    if spin_us is None:
        return None
    if not spin_us >= 0:
        fail(f"--spin-us must be >= 0, got {spin_us:g}")
    return in_range_or_fail("--spin-us", spin_us, SPIN_US) * 1e-6


def bitrates_or_fail(bitrate: int | None, data_bitrate: int | None) -> None:
    """Refuse a bitrate outside ``BITRATE`` before anything else uses it."""
    if bitrate is not None:
        in_range_or_fail("-b/--bitrate", bitrate, BITRATE)
    if data_bitrate is not None:
        in_range_or_fail("--data-bitrate", data_bitrate, BITRATE)


def bus_given(interface: str | None, channel: str | None) -> bool:
    """Whether the user named a bus (on the command line or in python-can's configuration)."""
    if interface is not None or channel is not None:
        return True
    try:
        cfg = can.util.load_config()
    except can.CanInterfaceNotImplementedError:
        return False  # python-can says 'Unknown interface type "None"': nothing configured
    return "interface" in cfg


def open_bus_or_fail(bus: BusConfig, accept: Collection[int] | None = None) -> can.BusABC:
    """Open the bus, or exit 2 with one line naming interface and channel; ``accept``: the
    identifiers its nodes receive (acceptance filters, ``open_bus``), None for a monitor."""
    opened = open_bus(bus, accept=accept)
    cfg = resolve_config(bus)
    stderr.print(f"bus: {cfg.get('interface')} {cfg.get('channel')}")
    return opened


def channel_or_fail(bus: BusConfig) -> str:
    """The channel the bus will be opened on, given or from python-can's configuration (a
    frames log names it), or exit 2 with one line."""
    cfg = resolve_config(bus)
    return str(cfg.get("channel"))


def check_budget_or_fail(
    bus: BusConfig,
    rate_hz: float,
    telemetry_frames_per_s: float,
    other_load_percent: float = 0.0,
    authenticated: bool = False,
    nodes: int = 1,
    placement: str = "host",
) -> float | None:
    """Refuse, before the bus is opened, a configuration the bus cannot carry (other devices'
    traffic, ``other_load_percent``, included; ``nodes`` axes, each with this traffic; in the
    drive ``placement``, ``rate_hz`` is the host's setpoint rate).

    Returns the load in percent, or None for buses without a bitrate (virtual, UDP).
    """
    traffic = _traffic_or_none(
        bus, AxisRate(placement, rate_hz, telemetry_frames_per_s), other_load_percent, authenticated
    )
    return None if traffic is None else check_bus_budget(replace(traffic, nodes=nodes))


@dataclass(frozen=True)
class AxisRate:
    """One axis's share of the bus: its placement (``"host"``, ``"drive"``), its Feedback
    frames per second (in the drive placement the host's setpoint rate), its telemetry."""

    placement: str
    rate_hz: float
    telemetry_frames_per_s: float
    grouped: int = 1
    """Axes sharing its ``GroupSetpoint`` (``drive.host.group_sizes``), 1: none."""


def check_axes_budget_or_fail(
    bus: BusConfig,
    axes: Sequence[AxisRate],
    other_load_percent: float = 0.0,
    authenticated: bool = False,
) -> float | None:
    """``check_budget_or_fail`` for axes each with its own placement and rate, summed over
    them (``SharedBus``); axes all alike are refused as ``nodes`` of one traffic.

    Returns the load in percent, or None for buses without a bitrate (virtual, UDP).
    """
    if len(set(axes)) == 1:
        alike = _traffic_or_none(bus, axes[0], other_load_percent, authenticated)
        return None if alike is None else check_bus_budget(replace(alike, nodes=len(axes)))
    each = [_traffic_or_none(bus, a, other_load_percent, authenticated) for a in axes]
    if each[0] is None:
        return None
    return check_shared_budget(SharedBus(tuple(t for t in each if t is not None)))


def _traffic_or_none(
    bus: BusConfig, axis: AxisRate, other_load_percent: float, authenticated: bool
) -> BusTraffic | None:
    """One axis's traffic on ``bus``, or None for buses without a bitrate (virtual, UDP)."""
    bitrates_or_fail(bus.bitrate, bus.data_bitrate)
    # An unknown interface, an IPv4 group: BusOpenError, one line, exit 2.
    cfg = resolve_config(bus)
    if cfg.get("interface") in ("virtual", "udp_multicast"):
        return None
    rate_hz = axis.rate_hz
    return BusTraffic(
        rate_hz=rate_hz,
        bitrate=int(cfg.get("bitrate") or 1_000_000),
        fd=bool(cfg.get("fd")),
        data_bitrate=cfg.get("data_bitrate"),
        # The host's telemetry goes every N periods: per period, so that the highest rate that
        # fits is that of the telemetry the rate asked would bring.
        telemetry_frames_per_period=axis.telemetry_frames_per_s / rate_hz if rate_hz else 0.0,
        other_load_percent=other_load_percent,
        authenticated=authenticated,
        placement=axis.placement,
        grouped=axis.grouped,
    )


def bus_error_line(exc: BaseException) -> str:
    """One line for a bus failure: its type and its message, whitespace folded."""
    detail = " ".join(str(exc).split()) or "no detail"
    return f"CAN bus failed ({type(exc).__name__}: {detail})"


@contextmanager
def sigterm_as_interrupt() -> Iterator[None]:
    """Treat SIGTERM like Ctrl-C, so that both stop the drive in order."""

    def handler(signum: int, frame: object) -> None:
        raise KeyboardInterrupt

    old = signal.signal(signal.SIGTERM, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, old)


@contextmanager
def exits_safely(
    interrupted_line: Callable[[], str],
    failed_line: Callable[[BaseException], str] = bus_error_line,
) -> Iterator[None]:
    """The block (a run whose nodes stop safely, ``drive.runtime.app.serve``) with SIGTERM
    taken as Ctrl-C; the way out in one line: Ctrl-C, exit 130 with ``interrupted_line()``
    (the power stage is off by then); a bus that cannot be opened, exit 2 with its line; one
    that fails, exit 2 with ``failed_line(error)``."""
    try:
        with sigterm_as_interrupt():
            yield
    except KeyboardInterrupt:
        interrupted(interrupted_line())
    except BusOpenError as exc:
        fail(str(exc))
    except BUS_ERRORS as exc:
        fail(failed_line(exc))
