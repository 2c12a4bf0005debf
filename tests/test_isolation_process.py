"""Two cross-process runs at once on one udp_multicast group, told apart by their UDP ports.

Finding: python-can binds one UDP port for every group, so a second run on the machine was
heard (its node-1 Feedback accepted) and the host aborted; `drive` had no way to pass the port.
With ``--bus-kwargs port=N`` each run has a port of its own; one of the two also carries 1 %
background traffic from `drive sim --background`, which must change nothing either.

Across processes a lockstep run is as deterministic as in one: the frames go in the order
they were sent, and the ECU advances only on the host's answer; without a host it repeats
``Feedback`` 0 (its time standing still) until one answers, so the host joins at ``Feedback`` 0
whenever it starts (``tests/test_lifecycle_process.py`` starts it late). Here the host is on
the bus before the ECU starts, and with the same seed both runs must be the same run exactly.

Why 1 % and not more: a udp_multicast socket holds 256 datagrams here (Linux's default
receive buffer). While a process is descheduled the background piles up in its peer's buffer
(and after the stall ``drive sim`` sends what fell due at once); once the buffer is full the
next ``Feedback`` or command is dropped, and a lockstep run waits for it until a timeout ends
it with a fault. At 10 % (784 frames/s) a stall of 0.33 s is enough (measured: one
``FEEDBACK_LOST`` in six runs at a load average of 8); at 1 % (79 frames/s) it takes 3.2 s.
"""

from __future__ import annotations

import json
import subprocess
import sys
from typing import Any

from tests.udp import private_udp, requires_msgpack, udp_bus_args, wait_for

pytestmark = requires_msgpack

DRIVE = [sys.executable, "-m", "cli.main"]

HELD_DRIVE = [
    sys.executable,
    "-c",
    "import sys, can.interfaces.udp_multicast, cli.sim\n"
    "print('imported', file=sys.stderr, flush=True)\n"
    "sys.stdin.readline()\n"
    "sys.argv = ['drive', *sys.argv[1:]]\n"
    "from cli.main import main\n"
    "main()",
]
"""``drive``, its imports done ("imported" on stderr), held until a line comes on stdin: what
is left of its start-up is seconds shorter than the host's 5 s wait for a first ``Feedback``."""

STALL_S = "10"
"""The ECU's lockstep timeout and the host's peer timeout: a loaded machine can stall a process
for a second, which is not under test; a lost frame still ends the run with a fault."""


def start_pair(
    group: str, port: int, env: dict[str, str], sim_extra: list[str], host_extra: list[str]
) -> tuple:
    """A host, then a simulated ECU that starts once the host listens, on ``port``."""
    bus = udp_bus_args(group, port)
    sim_args = ["--initial-speed", "300", "--seed", "3", "--lockstep-timeout", STALL_S]
    sim = subprocess.Popen(
        [*HELD_DRIVE, "sim", *bus, *sim_args, "--duration", "300", "--json", *sim_extra],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        env=env,
        text=True,
    )
    assert sim.stdin is not None and sim.stderr is not None
    wait_for(sim.stderr, "imported", 60.0)
    host_args = ["--scenario", "load_step", "--duration", "0.3", "--dyno"]
    host = subprocess.Popen(
        [*DRIVE, "run", *bus, *host_args, "--peer-timeout", STALL_S, "--json", *host_extra],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        env=env,
        text=True,
    )
    assert host.stderr is not None
    # Printed once the host's bus is open (not its "running ... (real time)" before that):
    # from here it hears every frame of the ECU.
    wait_for(host.stderr, "real time:", 60.0)
    sim.stdin.write("start\n")
    sim.stdin.flush()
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
    # The busy pair's host unfiltered, to hear the background; the clean one's filtered.
    pairs = [
        start_pair(group, port_a, env, ["--background", "1"], ["--no-filters"]),
        start_pair(group, port_b, env, [], []),
    ]
    (busy, busy_ecu), (clean, clean_ecu) = (finish(*pair) for pair in pairs)
    for summary, ecu in ((busy, busy_ecu), (clean, clean_ecu)):
        assert summary["faults"] == [], (summary, ecu)
        assert summary["final_state"] == "SWITCH_ON_DISABLED"
        assert summary["periods"] == 3000
        # Not one frame of the other run: it would be node 1's too, and rejected.
        assert sum(summary["frames"]["rejected"].values()) == 0
        assert sum(ecu["rejected"].values()) == 0 and ecu["fault"] == "NONE"
        # No Feedback lost (the host would coast) and no command late (after a stall beyond
        # the lockstep timeout the ECU would have gone on without it).
        assert summary["coasted_periods"] == 0 and ecu["late_commands"] == 0, (summary, ecu)
    assert clean["frames"]["foreign"]["extended_id"] == 0
    assert clean["frames"]["foreign"]["unknown_id"] == 0
    assert busy_ecu["background_frames"] > 100
    foreign = busy["frames"]["foreign"]
    heard = foreign["extended_id"] + foreign["unknown_id"]
    # The host heard the background while it ran (79 frames a second of the wall clock: about
    # 100 in a run of 1.3 s, fewer on a faster machine, so no fixed count), and none of it is
    # taken for a frame of its own.
    assert 0 < heard <= busy_ecu["background_frames"]
    # The background changes nothing: the same run, from the same period on (the ECU's count
    # of periods), with the same frames sent by the host. (Not the same frames received: one
    # that no decision depends on, the host's own echo say, can still be dropped at a full
    # socket, and a count of them would judge the kernel.)
    assert busy["metrics"] == clean["metrics"], (busy, clean)
    assert busy_ecu["periods"] == clean_ecu["periods"]
    assert busy["frames"]["sent"] == clean["frames"]["sent"]
