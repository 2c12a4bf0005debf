"""SecOC against another node on the bus: frames it sends without the key change nothing.

A keyed ECU counts an unauthenticated command as an ``auth`` rejection and goes on (one such
frame from any node must not stop it, nor blame the host); a keyed host does the same with a
``FreshnessSync`` that would push its freshness out of the ECU's window (locking it out) and
with a ``Status`` that says the ECU has no key. In process (lockstep), and across three
parties: a keyed ``drive sim`` and a keyed ``drive run`` in processes of their own, and this
test's own python-can bus sending the forged frame.
"""

from __future__ import annotations

import json
import os
import subprocess
import threading
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

import can
import pytest

from can_protocol import Control, Decoded, Frame, FreshnessSync, State, decode, encode
from can_protocol.values import Request
from drive.control import PRESETS, TABLE_1
from sim_backend.experiments import PAPER_SCENARIOS, run_lockstep
from tests.test_forged_status import Forger, forged_status
from tests.udp import DRIVE, drive_run, private_udp, requires_msgpack, udp_bus_args

KEY = bytes(range(16))
STATUS_ID = 0x041
SYNC_ID = 0x061


def key_file(tmp_path: Path) -> Path:
    path = tmp_path / "node1.key"
    path.write_text(KEY.hex())
    os.chmod(path, 0o600)
    return path


def run_with_a_forger(
    tmp_path: Path, forge: Callable[[dict[int, bytes]], Frame]
) -> tuple[subprocess.CompletedProcess[str], dict[str, object], bool, list[Frame]]:
    """A keyed ``drive sim`` and a keyed ``drive run`` on a private udp_multicast bus; once
    the drive runs, this process sends ``forge(the last payload of each identifier)`` once.
    Returns the run, the sim's JSON summary, whether the sim was still running when the run
    ended, and what was forged."""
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
        last: dict[int, bytes] = {}
        while not stop.is_set() and not forged:
            msg = tap.recv(timeout=0.05)
            if msg is None:
                continue
            last[msg.arbitration_id] = bytes(msg.data)
            if msg.arbitration_id != STATUS_ID:
                continue
            d = decode(msg.arbitration_id, bytes(msg.data))
            if isinstance(d, Decoded) and d.message.state is State.OPERATION_ENABLED:
                enabled += 1
                if enabled == 3:  # a few cyclic Status into the run
                    forged.append(forge(last))
                    fid, data = forged[0]
                    tap.send(can.Message(arbitration_id=fid, data=data, is_extended_id=False))

    watcher = threading.Thread(target=watch, daemon=True)
    watcher.start()
    try:
        host = drive_run(
            bus_args,
            env,
            *key,
            "--peer-timeout",
            "1.0",
            "--speed",
            "100",
            "--duration",
            "1",
            "--json",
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
    def quick_stop(last: dict[int, bytes]) -> Frame:
        return encode(Control(Request.QUICK_STOP), 0, 1)  # no MAC: any node can send it

    host, sim, running, forged = run_with_a_forger(tmp_path, quick_stop)
    assert forged, host.stderr
    assert host.returncode == 0, host.stderr  # the run completed, not stopped
    assert running  # the sim did not stop on it
    ecu = sim["axes"][0] if "axes" in sim else sim
    assert ecu["rejected"]["auth"] >= 1, sim


def far_sync(last: dict[int, bytes]) -> Frame:
    """A FreshnessSync for HostHeartbeat 10^6 ahead, with the next alive counter: with it the
    host's frames would fall out of the ECU's window (four blocks of 256) for good."""
    return encode(FreshnessSync(5, 1_000_000), (last[SYNC_ID][1] & 0x0F) + 1, 1)


def keyless_fault_status(last: dict[int, bytes]) -> Frame:
    """A fault Status from a node without the key: ``authentication`` = 0."""
    return forged_status(last)


@pytest.mark.parametrize("make", [far_sync, keyless_fault_status])
def test_a_keyed_host_counts_a_forged_sync_or_status_as_auth_and_runs_on(
    make: Callable[[dict[int, bytes]], Frame],
) -> None:
    forger = Forger(after_s=0.02, make=make)
    sc = replace(PAPER_SCENARIOS["load_step"], duration=0.3)
    res = run_lockstep(sc, PRESETS["improved"], TABLE_1, others=[forger], key=KEY)
    assert forger.sent is not None
    assert res.frames.rejected["auth"] == 1  # the host's count
    assert res.host.faults == [] and res.host.refused is None  # not locked out, no fault
    assert res.ecu_rejected["auth"] == 0  # every frame of the host still verified
    assert res.host.running_periods == round(sc.duration / 1e-4)


@requires_msgpack
def test_a_forged_far_sync_across_processes_does_not_lock_the_host_out(tmp_path: Path) -> None:
    host, sim, _, forged = run_with_a_forger(tmp_path, far_sync)
    assert forged, host.stderr
    assert host.returncode == 0, host.stderr
    summary = json.loads(host.stdout)
    assert summary["frames"]["rejected"]["auth"] == 1
    ecu = sim["axes"][0] if "axes" in sim else sim
    assert ecu["rejected"]["auth"] == 0, sim
