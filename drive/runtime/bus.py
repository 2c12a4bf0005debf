"""Opening a python-can bus, in one place, with errors a user can act on.

Options are python-can's own (``interface``, ``channel``, ``bitrate``, ``fd``, ``data_bitrate``);
what is not given comes from python-can's configuration (``can.util.load_config``), and with
nothing configured the bus is ``virtual``. Two processes without SocketCAN use ``udp_multicast``
on an interface-local IPv6 group; docs/running.md ("Using a real board") has the details.
"""

from __future__ import annotations

import importlib
import inspect
import ipaddress
import itertools
import os
import types
import typing
from collections import Counter, deque
from collections.abc import Callable, Collection, Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Any

import can

from can_protocol.dbc import MAX_STANDARD_ID
from can_protocol.errors import BusError
from can_protocol.filters import can_filters

DEFAULT_INTERFACE = "virtual"
"""The interface used when neither the caller nor python-can's configuration names one."""

DEFAULT_VIRTUAL_CHANNEL = "pmsm-drive"
"""Channel of the default virtual bus: every bus opened in-process on it is connected."""

UDP_MULTICAST_GROUP = "ff11:7079:7468:6f6e:6465:6d6f:6d63:6173"
"""Interface-local IPv6 multicast group for two processes on one host (python-can's own group
with the scope nibble set to 1, interface-local, instead of 5, site-local)."""

SOCKETCAN_SETUP = "ip link set {channel} up type can bitrate {bitrate} restart-ms 100"
VCAN_SETUP = "modprobe vcan; ip link add dev {channel} type vcan; ip link set up {channel}"


BUS_ERRORS = (can.CanError, OSError)
"""What a failing bus raises: python-can's errors (bus-off, a send that fails) and the OS's
(the interface went away)."""


CAN_ERR_BUSOFF = 0x40
"""Error-class bit of a SocketCAN error frame's identifier: the controller went bus-off."""

UNREADABLE = "could not unpack received message"
"""How python-can's udp_multicast says that a datagram is not a CAN frame it can build (a
classic frame with 9 data bytes, a DLC beyond 8, bytes that are not its msgpack layout): the
datagram is consumed, the bus is fine."""


@dataclass(frozen=True)
class BusConfig:
    """A python-can bus as its user gives it; what is left None (``fd``: False) comes from
    python-can's configuration (``resolve_config``).

    Attributes
    ----------
    interface, channel : str or None
        python-can's interface and channel.
    bitrate, data_bitrate : int or None
        Nominal and CAN FD data-phase bitrates, bit/s.
    fd : bool
        CAN FD frames.
    options : mapping
        Further keyword arguments of ``can.Bus`` (``--bus-kwargs``, e.g. udp_multicast's
        ``port``).
    filtered : bool
        Open it with the acceptance filters of the nodes on it (``open_bus``'s ``accept``);
        False: every frame reaches them (``--no-filters``).
    """

    interface: str | None = None
    channel: str | int | None = None
    bitrate: int | None = None
    fd: bool = False
    data_bitrate: int | None = None
    options: Mapping[str, Any] = field(default_factory=dict)
    filtered: bool = True

    def given(self) -> dict[str, Any]:
        """The keyword arguments of ``can.Bus`` the user gave, the rest left out."""
        named = {
            "interface": self.interface,
            "channel": self.channel,
            "bitrate": self.bitrate,
            "fd": self.fd or None,
            "data_bitrate": self.data_bitrate,
        }
        return {**{k: v for k, v in named.items() if v is not None}, **self.options}


class BusOff(can.CanOperationError, BusError):
    """This bus's own CAN controller is bus-off."""


@dataclass
class Dropped:
    """Frames a reader took off the bus and dropped, as a CAN controller drops a frame it
    cannot receive: no node ever sees them (``receive``).

    Attributes
    ----------
    unreadable : int
        Frames the interface could not make a CAN frame of (udp_multicast: a datagram python-can
        cannot unpack, such as a classic frame with 9 data bytes).
    error_frames : int
        Error frames received. On udp_multicast and the virtual bus they are frames another
        process sent, which say nothing about this bus.
    own_echo : int
        This process's own frames, handed back by a bus that echoes them (udp_multicast
        loops every datagram back to its sender): a CAN controller does not receive its own.
    """

    unreadable: int = 0
    error_frames: int = 0
    own_echo: int = 0

    def to_dict(self) -> dict[str, int]:
        """JSON-ready counts (the ``dropped`` key of docs/json.md)."""
        return {
            "unreadable": self.unreadable,
            "error_frames": self.error_frames,
            "own_echo": self.own_echo,
        }


ECHO_DEPTH = 1024
"""Frames remembered as sent, for ``Echoes``: more than a loaded process sends before it reads
its echoes back."""


class Echoes:
    """What this process sent on a bus that hands a sender its own frames back, to tell them
    from other nodes' (``receive``).

    udp_multicast loops each datagram back to every socket of the group, its sender's
    included, in the order sent. A received frame equal to the oldest one sent and not yet
    seen back is its echo; one equal to a later one means the echoes before it were lost
    (a full socket buffer) and are forgotten. Another node's frame identical to one of ours
    cannot be told apart on such a bus (nor do they disagree).
    """

    def __init__(self) -> None:
        self._sent: deque[tuple[int, bool, bytes]] = deque()
        self._pending: Counter[tuple[int, bool, bytes]] = Counter()

    @staticmethod
    def for_bus(bus: can.BusABC) -> Echoes | None:
        """An ``Echoes`` for a bus that echoes (udp_multicast), None for any other."""
        return Echoes() if type(bus).__name__ == "UdpMulticastBus" else None

    def sent(self, msg: can.Message) -> None:
        """A frame this process put on the bus."""
        key = (msg.arbitration_id, msg.is_extended_id, bytes(msg.data))
        self._sent.append(key)
        self._pending[key] += 1
        if len(self._sent) > ECHO_DEPTH:
            self._forget(self._sent.popleft())

    def _forget(self, key: tuple[int, bool, bytes]) -> None:
        self._pending[key] -= 1
        if not self._pending[key]:
            del self._pending[key]

    def is_echo(self, msg: can.Message) -> bool:
        """Whether a received frame is the echo of one sent (then no longer remembered)."""
        key = (msg.arbitration_id, msg.is_extended_id, bytes(msg.data))
        if key not in self._pending:
            return False
        while True:
            oldest = self._sent.popleft()
            self._forget(oldest)
            if oldest == key:
                return True


def acceptance(bus: can.BusABC) -> Callable[[can.Message], bool] | None:
    """Whether a frame passes ``bus``'s acceptance filters, as ``recv`` tests it; None for a
    bus without filters. Filters of standard frames only (``extended: False``, as
    ``can_protocol.filters`` makes them) are tested as one set lookup of the identifiers they
    pass, instead of python-can's loop over them."""
    filters = bus.filters
    if not filters:
        return None
    if any(f.get("extended") is not False or f["can_mask"] > MAX_STANDARD_ID for f in filters):
        return bus._matches_filters
    ids: set[int] = set()
    for f in filters:
        mask = f["can_mask"]
        free = MAX_STANDARD_ID & ~mask
        sub = free
        while True:  # every setting of the mask's free bits
            ids.add((f["can_id"] & mask) | sub)
            if not sub:
                break
            sub = (sub - 1) & free
    passing = frozenset(ids)
    # The masks test the low 11 bits only, as python-can does.
    return lambda msg: not msg.is_extended_id and (msg.arbitration_id & MAX_STANDARD_ID) in passing


def _reports_own_controller(bus: can.BusABC) -> bool:
    """Whether an error frame on this bus is the kernel's report about this bus's controller:
    on SocketCAN the driver makes them (on the wire an error frame carries no identifier, so
    none comes from another node); on udp_multicast or the virtual bus anyone may send one."""
    return type(bus).__name__ == "SocketcanBus"


def receive(
    bus: can.BusABC,
    timeout: float,
    dropped: Dropped,
    *,
    error_frames: bool = False,
    echoes: Echoes | None = None,
) -> can.Message | None:
    """The next frame of ``bus`` within ``timeout`` seconds, what every reader of the drive
    reads with: a frame the interface cannot unpack and an error frame are counted in
    ``dropped`` and read past, as a CAN controller drops them.

    Only this bus's own state ends the reading: ``BusOff`` when its controller reports
    bus-off (``bus.state`` is ``BusState.ERROR``, or on SocketCAN an error frame with
    ``CAN_ERR_BUSOFF``, which the kernel makes for this controller), and whatever else the
    interface raises (the socket failed, the interface went away).

    Parameters
    ----------
    error_frames : bool
        Return error frames too (counted all the same), and never raise ``BusOff``: a logger
        of raw frames records them, its own controller's bus-off included, and goes on.
    echoes : Echoes or None
        What the caller sent on a bus that echoes: its own frames coming back are counted
        (``own_echo``) and read past.

    Returns
    -------
    can.Message or None
        A frame; None if none came in time, or the one that came was dropped (the caller
        reads again: its own loop decides how long to wait).
    """
    try:
        msg = bus.recv(timeout)
    except can.CanOperationError as err:
        if not str(err).startswith(UNREADABLE):
            raise
        dropped.unreadable += 1
        return None
    if msg is None:
        return None
    if not msg.is_error_frame:
        if echoes is not None and echoes.is_echo(msg):
            dropped.own_echo += 1
            return None
        return msg
    dropped.error_frames += 1
    if error_frames:
        return msg
    if bus.state is can.BusState.ERROR or (
        msg.arbitration_id & CAN_ERR_BUSOFF and _reports_own_controller(bus)
    ):
        raise BusOff("the CAN controller reported bus-off")
    return None


class BusOpenError(BusError):
    """A bus could not be opened. ``str(error)`` is one line naming interface and channel."""

    def __init__(self, message: str, interface: str | None, channel: object) -> None:
        super().__init__(message)
        self.interface = interface
        self.channel = channel


_channel_numbers = itertools.count()


def unique_virtual_channel(prefix: str = "test") -> str:
    """A virtual channel name used by no other bus in this or any other process.

    Tests use one per test, so that buses of different tests never see each other's frames.
    """
    return f"{prefix}-{os.getpid()}-{next(_channel_numbers)}"


def open_virtual_buses(
    channel: str, count: int, accept: Sequence[Collection[int] | None] = ()
) -> list[can.BusABC]:
    """``count`` connections to one in-process virtual channel, for a lockstep run.

    Each connection hears the others' frames (python-can's virtual bus copies every frame for
    every other connection), and a frame keeps the timestamp it was sent with: the simulation
    time a lockstep run stamps, so that its logs are the same from run to run. ``accept``: per
    connection, the standard identifiers its nodes receive (acceptance filters,
    ``can_protocol.filters``), or None for every frame; all of them by default.
    """
    if len(accept) > count:
        raise ValueError(f"filters for {len(accept)} of {count} connections")
    return [
        can.Bus(
            interface="virtual",
            channel=channel,
            preserve_timestamps=True,
            can_filters=None if own is None else can_filters(own),
        )
        for own in [*accept, *[None] * (count - len(accept))]
    ]


@contextmanager
def virtual_buses(
    channel: str, count: int, accept: Sequence[Collection[int] | None] = ()
) -> Iterator[list[can.BusABC]]:
    """``open_virtual_buses`` for the duration of the block; every bus shut down after."""
    buses = open_virtual_buses(channel, count, accept)
    try:
        yield buses
    finally:
        for bus in buses:
            bus.shutdown()


def resolve_config(
    bus: BusConfig = BusConfig(),
    *,
    config_file: str | None = None,
    context: str | None = None,
) -> dict[str, Any]:
    """The bus configuration that ``open_bus`` would use, without opening anything.

    Given options win over python-can's configuration; ``virtual`` (channel
    ``DEFAULT_VIRTUAL_CHANNEL``) is the fallback interface and ``UDP_MULTICAST_GROUP`` the
    fallback channel of ``udp_multicast``.

    Raises
    ------
    BusOpenError
        Unknown interface, an IPv4 group for ``udp_multicast``, or an unreadable configuration.
    """
    interface, channel = bus.interface, bus.channel
    given = bus.given()
    # As in python-can's own tools, the configuration fills in only what the caller left open.
    try:
        try:
            config: dict[str, Any] = dict(
                can.util.load_config(path=config_file, config=given or None, context=context)
            )
        except can.CanInterfaceNotImplementedError as err:
            # load_config refuses "no interface anywhere" with the same exception as a bad
            # name (``Unknown interface type "None"``); only the former falls back to virtual.
            if interface is not None or '"None"' not in str(err):
                raise
            config = dict(
                can.util.load_config(
                    path=config_file,
                    config={**given, "interface": DEFAULT_INTERFACE},
                    context=context,
                )
            )
    except can.CanInterfaceNotImplementedError as err:
        raise BusOpenError(
            f"cannot open CAN bus: interface={interface!r} channel={channel!r}: {err}"
            f" (known interfaces: {', '.join(sorted(can.VALID_INTERFACES))})",
            interface,
            channel,
        ) from err
    except (ValueError, TypeError, OSError) as err:
        raise BusOpenError(
            f"cannot open CAN bus: bad python-can configuration: {err}", interface, channel
        ) from err
    _check_kwargs(str(config["interface"]), dict(bus.options))
    if config["interface"] == DEFAULT_INTERFACE and config.get("channel") is None:
        config["channel"] = DEFAULT_VIRTUAL_CHANNEL
    if config["interface"] == "udp_multicast":
        if config.get("channel") is None:
            config["channel"] = UDP_MULTICAST_GROUP
        _check_ipv6_group(str(config["channel"]))
    return config


STRICT_INTERFACES = ("virtual", "udp_multicast", "socketcan")
"""Interfaces whose bus takes no keyword beyond its signature's: any other name is refused
(other backends, e.g. pcan's ``f_clock``, read documented options from ``**kwargs``)."""

KWARG_RANGES: dict[str, dict[str, tuple[int, int]]] = {
    "udp_multicast": {"port": (1, 65535), "hop_limit": (0, 255)},
}
"""Keyword values a bus would fail on only once half open (an IPv6 hop limit above 255)."""

_NOT_KWARGS = ("self", "channel", "args", "kwargs")


def _check_kwargs(interface: str, kwargs: dict[str, Any]) -> None:
    """Refuse an extra keyword (``--bus-kwargs``) the interface's bus does not take, or whose
    value is not of the type its signature states (``receive_own_messages=maybe``)."""
    if not kwargs or interface not in can.interfaces.BACKENDS:
        return
    module, name = can.interfaces.BACKENDS[interface]
    try:
        cls = getattr(importlib.import_module(module), name)
    except ImportError:
        return  # opening the bus says what is missing
    params = {
        p.name: p
        for f in (cls.__init__, can.BusABC.__init__)
        for p in inspect.signature(f, eval_str=True).parameters.values()
        if p.name not in _NOT_KWARGS
    }
    for key, value in kwargs.items():
        if key in params:
            _check_kwarg(interface, key, value, params[key].annotation)
        elif interface in STRICT_INTERFACES:
            raise BusOpenError(
                f"cannot open CAN bus: interface={interface!r} takes no option {key!r}"
                f" (it takes: {', '.join(params)})",
                interface,
                None,
            )


def _check_kwarg(interface: str, key: str, value: Any, annotation: Any) -> None:
    """Refuse a value of ``key`` that is not of the type ``annotation`` states, or out of
    ``KWARG_RANGES``."""
    kinds = _value_types(annotation)
    wrong_bool = isinstance(value, bool) and bool not in kinds  # True is an int too
    if kinds and (not isinstance(value, kinds) or wrong_bool):
        wanted = " or ".join(k.__name__ for k in kinds)
        raise BusOpenError(
            f"cannot open CAN bus: interface={interface!r} option {key}={value!r}:"
            f" expected {wanted}",
            interface,
            None,
        )
    lo, hi = KWARG_RANGES.get(interface, {}).get(key, (value, value))
    if not lo <= value <= hi:
        raise BusOpenError(
            f"cannot open CAN bus: interface={interface!r} option {key}={value!r}:"
            f" must lie in {lo}..{hi}",
            interface,
            None,
        )


def _value_types(annotation: Any) -> tuple[type, ...]:
    """The plain types (bool, int, float, str) an annotation allows; () when it says nothing
    this check can use (a sequence, a class of the backend's)."""
    members = (
        typing.get_args(annotation)
        if typing.get_origin(annotation)
        in (
            typing.Union,
            types.UnionType,
        )
        else (annotation,)
    )
    plain = (bool, int, float, str)
    if not all(m in plain or m is type(None) for m in members):
        return ()
    kinds = tuple(m for m in members if m in plain)
    return (*kinds, int) if float in kinds and int not in kinds else kinds


def _check_ipv6_group(channel: str) -> None:
    try:
        address = ipaddress.ip_address(channel)
    except ValueError as err:
        raise BusOpenError(
            f"cannot open CAN bus: interface='udp_multicast' channel={channel!r}: not an IP"
            f" address; use an interface-local IPv6 group such as {UDP_MULTICAST_GROUP}",
            "udp_multicast",
            channel,
        ) from err
    if address.version != 6 or not address.is_multicast:
        raise BusOpenError(
            f"cannot open CAN bus: interface='udp_multicast' channel={channel!r}: only IPv6"
            f" multicast groups are used (never IPv4); use e.g. {UDP_MULTICAST_GROUP}",
            "udp_multicast",
            channel,
        )


def _hint(interface: str, channel: object, bitrate: object) -> str:
    if interface == "socketcan":
        name = channel if isinstance(channel, str) and channel else "can0"
        rate = bitrate if isinstance(bitrate, int) else 1_000_000
        if name.startswith("vcan"):
            return f"; create it with `{VCAN_SETUP.format(channel=name)}`"
        return (
            f"; bring the interface up with `{SOCKETCAN_SETUP.format(channel=name, bitrate=rate)}`"
            f" or create a virtual one with `{VCAN_SETUP.format(channel='vcan0')}`"
        )
    if interface == "udp_multicast":
        return "; udp_multicast needs python-can's 'multicast' extra (msgpack) and IPv6 on lo"
    return ""


def open_bus(
    bus: BusConfig = BusConfig(),
    *,
    accept: Collection[int] | None = None,
    config_file: str | None = None,
    context: str | None = None,
) -> can.BusABC:
    """Open a python-can bus.

    Parameters
    ----------
    bus : BusConfig
        python-can's options (bit/s for the rates) and further keyword arguments of
        ``can.Bus`` (e.g. ``receive_own_messages``, ``can_filters``); what is not given comes
        from python-can's configuration, and failing that the in-process ``virtual`` bus.
    accept : collection of int, optional
        The standard identifiers the nodes on the bus receive (``can_protocol.filters``):
        with ``bus.filtered`` and no ``can_filters`` of the user's, the bus passes exactly
        these (SocketCAN in the kernel, other interfaces in python-can's ``recv``). None: a
        monitor, which hears every frame.
    config_file : str, optional
        A python-can configuration file to read instead of the default locations.
    context : str, optional
        Section of the configuration file (python-can's ``context``).

    Returns
    -------
    can.BusABC
        The open bus; the caller shuts it down.

    Raises
    ------
    BusOpenError
        With one line naming interface and channel, and for SocketCAN how to bring the
        interface up.
    """
    config = resolve_config(bus, config_file=config_file, context=context)
    if accept is not None and bus.filtered and not config.get("can_filters"):
        config["can_filters"] = can_filters(accept)
    name = str(config["interface"])
    ch = config.get("channel")
    try:
        return can.Bus(**config)
    except (can.CanError, OSError, ValueError, TypeError, ImportError, NotImplementedError) as err:
        detail = " ".join(str(err).split()) or type(err).__name__
        raise BusOpenError(
            f"cannot open CAN bus: interface={name!r} channel={ch!r}: {detail}"
            + _hint(name, ch, config.get("bitrate")),
            name,
            ch,
        ) from err
