"""Fixtures shared by the whole suite: every test must leave no bus and no thread behind."""

from __future__ import annotations

import gc
import threading
import time
from collections.abc import Iterator

import can
import pytest


def _open_buses() -> list[can.BusABC]:
    gc.collect()
    return [
        obj
        for obj in gc.get_objects()
        if isinstance(obj, can.BusABC) and not getattr(obj, "_is_shutdown", True)
    ]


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
