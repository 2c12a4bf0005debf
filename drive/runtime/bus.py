"""Opening a python-can bus, in one place, with errors a user can act on.

Options are python-can's own (``interface``, ``channel``, ``bitrate``, ``fd``,
``data_bitrate``); whatever is not given comes from python-can's configuration (the ``CAN_*``
environment variables and ``~/.canrc`` / ``~/.can`` / ``/etc/can.conf``, via
``can.util.load_config``). With nothing configured anywhere the bus is ``virtual``: an
in-process bus that needs no hardware.

Two processes on one machine without SocketCAN use ``udp_multicast`` on an interface-local IPv6
group (``ff11::/16`` scope: never leaves the host). IPv4 groups are refused. python-can needs
``msgpack`` for this interface (its ``multicast`` extra).
"""

from __future__ import annotations

import importlib
import inspect
import ipaddress
import itertools
import os
import types
import typing
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import can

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


class BusOpenError(RuntimeError):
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


def open_virtual_buses(channel: str, count: int) -> list[can.BusABC]:
    """``count`` connections to one in-process virtual channel, for a lockstep run.

    Each connection hears the others' frames (python-can's virtual bus copies every frame for
    every other connection), and a frame keeps the timestamp it was sent with: the simulation
    time a lockstep run stamps, so that its logs are the same from run to run.
    """
    return [
        can.Bus(interface="virtual", channel=channel, preserve_timestamps=True)
        for _ in range(count)
    ]


@contextmanager
def virtual_buses(channel: str, count: int) -> Iterator[list[can.BusABC]]:
    """``open_virtual_buses`` for the duration of the block; every bus shut down after."""
    buses = open_virtual_buses(channel, count)
    try:
        yield buses
    finally:
        for bus in buses:
            bus.shutdown()


def resolve_config(
    interface: str | None = None,
    channel: str | int | None = None,
    bitrate: int | None = None,
    fd: bool | None = None,
    data_bitrate: int | None = None,
    *,
    config_file: str | None = None,
    context: str | None = None,
    **kwargs: Any,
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
    given: dict[str, Any] = {
        k: v
        for k, v in {
            "interface": interface,
            "channel": channel,
            "bitrate": bitrate,
            "fd": fd,
            "data_bitrate": data_bitrate,
        }.items()
        if v is not None
    }
    given.update(kwargs)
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
    _check_kwargs(str(config["interface"]), kwargs)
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
        if key not in params:
            if interface in STRICT_INTERFACES:
                raise BusOpenError(
                    f"cannot open CAN bus: interface={interface!r} takes no option {key!r}"
                    f" (it takes: {', '.join(params)})",
                    interface,
                    None,
                )
            continue
        kinds = _value_types(params[key].annotation)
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
    interface: str | None = None,
    channel: str | int | None = None,
    bitrate: int | None = None,
    fd: bool | None = None,
    data_bitrate: int | None = None,
    *,
    config_file: str | None = None,
    context: str | None = None,
    **kwargs: Any,
) -> can.BusABC:
    """Open a python-can bus.

    Parameters
    ----------
    interface, channel, bitrate, fd, data_bitrate
        python-can's options (bit/s for the rates); None means "from python-can's
        configuration", and failing that the in-process ``virtual`` bus.
    config_file : str, optional
        A python-can configuration file to read instead of the default locations.
    context : str, optional
        Section of the configuration file (python-can's ``context``).
    **kwargs
        Passed to ``can.Bus`` (e.g. ``receive_own_messages``, ``can_filters``).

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
    config = resolve_config(
        interface,
        channel,
        bitrate,
        fd,
        data_bitrate,
        config_file=config_file,
        context=context,
        **kwargs,
    )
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
