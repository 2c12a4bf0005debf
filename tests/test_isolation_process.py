"""Two cross-process runs at once on one udp_multicast group, told apart by their UDP ports.

Finding: python-can binds one UDP port for every group, so a second run on the machine was
heard (its node-1 Feedback accepted) and the host aborted; `drive` had no way to pass the port.
With ``--bus-kwargs port=N`` each run has a port of its own; one of the two also carries 10 %
background traffic from `drive sim --background`, which must change nothing either.
"""

from __future__ import annotations

import json
import subprocess
import sys
from typing import Any

import pytest

from tests.udp import private_udp, requires_msgpack, udp_bus_args, wait_for

pytestmark = requires_msgpack

DRIVE = [sys.executable, "-m", "cli.main"]


def start_pair(group: str, port: int, env: dict[str, str], sim_extra: list[str]) -> tuple:
    bus = udp_bus_args(group, port)
    # The machine is shared: a process can stall for a second, which is not under test here.
    sim_args = ["--initial-speed", "300", "--duration", "60", "--lockstep-timeout", "2.0"]
    sim = subprocess.Popen(
        [*DRIVE, "sim", *bus, *sim_args, "--json", *sim_extra],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        env=env,
        text=True,
    )
    assert sim.stderr is not None
    wait_for(sim.stderr, "running", 60.0)
    host_args = ["--scenario", "load_step", "--duration", "0.3", "--dyno", "--peer-timeout", "2.0"]
    host = subprocess.Popen(
        [*DRIVE, "run", *bus, *host_args, "--json"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        env=env,
        text=True,
    )
    return sim, host


def finish(sim: subprocess.Popen, host: subprocess.Popen) -> tuple[dict[str, Any], dict[str, Any]]:
    try:
        host_out, host_err = host.communicate(timeout=120)
    finally:
        sim.terminate()
        sim_out, sim_err = sim.communicate(timeout=30)
    assert host.returncode == 0, host_err + sim_err
    return json.loads(host_out), json.loads(sim_out)


def test_two_runs_on_one_group_with_their_own_ports_never_hear_each_other() -> None:
    group, port_a, env = private_udp()
    port_b = port_a + 1 if port_a < 59999 else port_a - 1
    pairs = [
        start_pair(group, port_a, env, ["--background", "10", "--seed", "3"]),
        start_pair(group, port_b, env, []),
    ]
    (busy, busy_ecu), (clean, clean_ecu) = (finish(*pair) for pair in pairs)
    for summary, ecu in ((busy, busy_ecu), (clean, clean_ecu)):
        assert summary["faults"] == [], (summary, ecu)
        assert summary["final_state"] == "SWITCH_ON_DISABLED"
        assert summary["periods"] == 3000
        # Not one frame of the other run: it would be node 1's too, and rejected.
        assert sum(summary["frames"]["rejected"].values()) == 0
        assert sum(ecu["rejected"].values()) == 0 and ecu["fault"] == "NONE"
    assert clean["frames"]["foreign"]["extended_id"] == 0
    assert clean["frames"]["foreign"]["unknown_id"] == 0
    assert busy_ecu["background_frames"] > 100
    heard = busy["frames"]["foreign"]["extended_id"] + busy["frames"]["foreign"]["unknown_id"]
    assert heard > 100
    # Both are lockstep runs of the same scenario and seed, but across processes they are not
    # bit-exact (the processes' scheduling decides, for one, in which period a request sent
    # beside a command lands): measured 0.0-0.6 r/min apart, with or without background.
    # In process the background changes nothing at all (tests/test_coexistence.py).
    assert busy["metrics"]["dip_rpm"] == pytest.approx(clean["metrics"]["dip_rpm"], abs=2.0)
    assert busy["metrics"]["id_pp_a"] == pytest.approx(clean["metrics"]["id_pp_a"], abs=0.1)
