"""SecOC against another node on the bus: frames it sends without the key change nothing.

A keyed ECU counts an unauthenticated command as an ``auth`` rejection and goes on (one such
frame from any node must not stop it, nor blame the host). Across three parties: a keyed
``drive sim`` and a keyed ``drive run`` in processes of their own, and this test's own
python-can bus sending the forged frame.
"""

from __future__ import annotations

import json
import os
import subprocess
import threading
from collections.abc import Callable
from pathlib import Path

import can

from can_protocol import Control, Decoded, Frame, State, decode, encode
from can_protocol.values import Request
from tests.udp import DRIVE, private_udp, requires_msgpack, udp_bus_args

KEY = bytes(range(16))
STATUS_ID = 0x041


def key_file(tmp_path: Path) -> Path:
    path = tmp_path / "node1.key"
    path.write_text(KEY.hex())
    os.chmod(path, 0o600)
    return path


def run_with_a_forger(
    tmp_path: Path, forge: Callable[[bytes], Frame]
) -> tuple[subprocess.CompletedProcess[str], dict[str, object], bool, list[Frame]]:
    """A keyed ``drive sim`` and a keyed ``drive run`` on a private udp_multicast bus; once
    the drive runs, this process sends ``forge(last Status)`` once. Returns the run, the sim's
    JSON summary, whether the sim was still running when the run ended, and what was forged."""
    group, port, env = private_udp()
    bus_args = udp_bus_args(group, port)
    key = ["--key", str(key_file(tmp_path))]
    sim = subprocess.Popen(
        [*DRIVE, "sim", *bus_args, *key, "--duration", "60", "--json"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        env=env,
        text=True,
    )
    tap = can.Bus(interface="udp_multicast", channel=group, port=port)
    forged: list[Frame] = []
    stop = threading.Event()

    def watch() -> None:
        enabled = 0
        while not stop.is_set() and not forged:
            msg = tap.recv(timeout=0.05)
            if msg is None or msg.arbitration_id != STATUS_ID:
                continue
            d = decode(msg.arbitration_id, bytes(msg.data))
            if isinstance(d, Decoded) and d.message.state is State.OPERATION_ENABLED:
                enabled += 1
                if enabled == 3:  # a few cyclic Status into the run
                    forged.append(forge(bytes(msg.data)))
                    fid, data = forged[0]
                    tap.send(can.Message(arbitration_id=fid, data=data, is_extended_id=False))

    watcher = threading.Thread(target=watch, daemon=True)
    watcher.start()
    try:
        host = subprocess.run(
            [
                *DRIVE,
                "run",
                *bus_args,
                *key,
                "--peer-timeout",
                "1.0",
                "--speed",
                "100",
                "--duration",
                "1",
                "--json",
            ],
            capture_output=True,
            text=True,
            env=env,
            timeout=120,
        )
        running = sim.poll() is None
    finally:
        stop.set()
        watcher.join(5)
        tap.shutdown()
        sim.send_signal(2)
        sim_out, _ = sim.communicate(timeout=30)
    return host, json.loads(sim_out), running, forged


@requires_msgpack
def test_one_unauthenticated_control_is_counted_and_the_keyed_sim_goes_on(
    tmp_path: Path,
) -> None:
    def quick_stop(status: bytes) -> Frame:
        return encode(Control(Request.QUICK_STOP), 0, 1)  # no MAC: any node can send it

    host, sim, running, forged = run_with_a_forger(tmp_path, quick_stop)
    assert forged, host.stderr
    assert host.returncode == 0, host.stderr  # the run completed, not stopped
    assert running  # the sim did not stop on it
    ecu = sim["axes"][0] if "axes" in sim else sim
    assert ecu["rejected"]["auth"] >= 1, sim
