"""`drive conformance --key` on a bus: the keyed session against `drive sim --realtime --key`
in another process over udp_multicast (the kit's bus path, both in real time)."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

from drive.conformance import KEYED_CHECKS
from tests.udp import DRIVE, private_udp, requires_msgpack, udp_bus_args, wait_for

KEY = bytes(range(16))


@requires_msgpack
def test_the_keyed_session_against_drive_sim_with_the_key_in_another_process(
    tmp_path: Path,
) -> None:
    key = tmp_path / "node1.key"
    key.write_text(KEY.hex() + "\n")
    key.chmod(0o600)
    group, port, env = private_udp()
    bus = udp_bus_args(group, port)
    sim = subprocess.Popen(
        [
            *DRIVE,
            "sim",
            *bus,
            "--realtime",
            "--rate",
            "1000",
            "--duration",
            "60",
            "--key",
            str(key),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        env=env,
        text=True,
    )
    try:
        assert sim.stderr is not None
        wait_for(sim.stderr, "running", 30.0)
        conf = subprocess.run(
            [*DRIVE, "conformance", *bus, "--rate", "1000", "--key", str(key), "--json"],
            capture_output=True,
            text=True,
            env=env,
            timeout=120,
        )
    finally:
        sim.terminate()
        sim.communicate(timeout=20)
    assert conf.returncode in (0, 3), conf.stderr
    report = json.loads(conf.stdout)
    assert [c["name"] for c in report["checks"]] == list(KEYED_CHECKS)
    verdict = {c["name"]: c for c in report["checks"]}
    # The walk, and that no bad kind holds the timeout off: neither waits on the wall clock
    # (when the timeout comes is judged in lockstep, tests/test_conformance.py).
    assert verdict["secoc.handshake"]["passed"], verdict["secoc.handshake"]
    for kind in ("unauthenticated", "bad_mac", "replayed", "plain"):
        measured = verdict[f"setpoint.auth.{kind}"]["measured"]
        assert measured.startswith("SETPOINT_TIMEOUT "), (kind, measured)
    assert verdict["setpoint.auth.counted"]["passed"], verdict["setpoint.auth.counted"]
