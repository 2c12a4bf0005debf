"""Fixtures shared by the whole suite: every test must leave no bus and no thread behind."""

from __future__ import annotations

import functools
import threading
import time
import weakref
from collections.abc import Iterator

import can
import pytest

from drive.runtime import unique_virtual_channel

_OPENED: weakref.WeakSet[can.BusABC] = weakref.WeakSet()
"""Every python-can bus constructed in this process (a registry, not a heap scan: every
interface's constructor runs ``BusABC.__init__``)."""


def _register_buses() -> None:
    original = can.BusABC.__init__
    if getattr(original, "_registers", False):
        return

    @functools.wraps(original)
    def init(self: can.BusABC, *args: object, **kwargs: object) -> None:
        original(self, *args, **kwargs)  # type: ignore[arg-type]
        _OPENED.add(self)

    init._registers = True  # type: ignore[attr-defined]
    can.BusABC.__init__ = init  # type: ignore[method-assign]


_register_buses()


def _open_buses() -> list[can.BusABC]:
    return [bus for bus in list(_OPENED) if not getattr(bus, "_is_shutdown", True)]


@pytest.fixture(autouse=True)
def no_leaked_bus_or_thread() -> Iterator[None]:
    """Fail a test that leaves a python-can bus open or a thread running."""
    threads_before = set(threading.enumerate())
    buses_before = {id(b) for b in _open_buses()}
    yield
    leaked = [b for b in _open_buses() if id(b) not in buses_before]
    for bus in leaked:
        bus.shutdown()
    deadline = time.monotonic() + 2.0
    extra: list[threading.Thread] = []
    while time.monotonic() < deadline:
        extra = [t for t in threading.enumerate() if t not in threads_before and t.is_alive()]
        if not extra:
            break
        time.sleep(0.01)
    assert not leaked, f"test left {len(leaked)} bus(es) open: {leaked}"
    assert not extra, f"test left threads running: {[t.name for t in extra]}"


@pytest.fixture
def channel() -> Iterator[tuple[str, can.BusABC]]:
    """A virtual channel with a listener: whatever a command sends there is seen."""
    name = unique_virtual_channel("cli")
    bus = can.Bus(interface="virtual", channel=name)
    try:
        yield name, bus
    finally:
        bus.shutdown()
