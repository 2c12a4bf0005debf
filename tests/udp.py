"""What the cross-process tests share: the msgpack skip and a private udp_multicast bus."""

from __future__ import annotations

import importlib.util
import json
import os
import random

import pytest

requires_msgpack = pytest.mark.skipif(
    importlib.util.find_spec("msgpack") is None,
    reason="python-can's udp_multicast needs msgpack (pip install 'python-can[multicast]')",
)
"""Skip a test when python-can's udp_multicast cannot work."""


def private_udp() -> tuple[str, int, dict[str, str]]:
    """An interface-local group, a UDP port, and an environment that makes them the default.

    A group of its own is not enough: Linux hands a socket bound to a port the datagrams of
    every group joined on that port, so other runs on the machine would be heard. The port goes
    to child processes through python-can's ``CAN_CONFIG``.
    """
    rnd = random.Random()
    group = f"ff11::7079:{os.getpid() & 0xFFFF:x}:{rnd.getrandbits(16):x}"
    port = rnd.randint(40000, 59999)
    env = {**os.environ, "PYTHONUNBUFFERED": "1", "CAN_CONFIG": json.dumps({"port": port})}
    return group, port, env
