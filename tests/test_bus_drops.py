"""Frames a CAN controller drops, across processes over udp_multicast: every reader counts
them and goes on (``drive.runtime.bus.receive``).

- A datagram python-can cannot unpack (not its msgpack layout, or a classic frame with 9 data
  bytes) is counted as ``unreadable`` by `drive sim`, `drive run`, `drive dump`, the
  dashboard's listener and `drive conformance`, none of which stops.
- An error frame another process sends (bus-off included) is counted as ``error_frames`` and
  ignored: bus-off is a state of one's own controller, not a frame from the bus.
- `drive conformance` runs its whole script against `drive sim` in another process.
"""

from __future__ import annotations

import json
import socket
import subprocess
import threading
import time
from collections.abc import Callable
from typing import Any

import can
import msgpack
import pytest

from cli.web.live import FrameRing, ListenOnly
from drive.runtime.bus import CAN_ERR_BUSOFF, BusConfig, BusOff, Dropped, open_bus, receive
from tests.udp import DRIVE, private_udp, requires_msgpack, udp_bus_args, wait_for

pytestmark = requires_msgpack

RATE = ["--rate", "2000"]
"""Slow enough for two Python processes on a loaded machine (the ECU in lockstep)."""


def nine_bytes() -> bytes:
    """A classic frame with 9 data bytes, as python-can's udp_multicast packs a message: no
    classic bus carries it, and python-can's receiver refuses to build it."""
    return msgpack.packb(
        {
            "timestamp": 0.0,
            "arbitration_id": 0x31,
            "is_extended_id": False,
            "is_remote_frame": False,
            "is_error_frame": False,
            "channel": None,
            "dlc": 9,
            "data": bytes(9),
            "is_fd": False,
            "bitrate_switch": False,
            "error_state_indicator": False,
        },
        use_bin_type=True,
    )


def raw_sender(group: str, port: int, payloads: list[bytes]) -> Callable[[], None]:
    """A function that sends each payload as one datagram to the group's port, from a plain
    socket (not python-can)."""

    def send() -> None:
        with socket.socket(socket.AF_INET6, socket.SOCK_DGRAM) as sock:
            sock.setsockopt(socket.IPPROTO_IPV6, socket.IPV6_MULTICAST_HOPS, 1)
            for payload in payloads:
                sock.sendto(payload, (group, port))

    return send


def error_frame_sender(group: str, port: int) -> Callable[[], None]:
    """A function that puts one bus-off error frame on the group's port through python-can."""

    def send() -> None:
        bus = open_bus(BusConfig("udp_multicast", group, options={"port": port}))
        try:
            bus.send(can.Message(is_error_frame=True, arbitration_id=CAN_ERR_BUSOFF, data=bytes(8)))
        finally:
            bus.shutdown()

    return send


def json_of(stdout: str) -> dict[str, Any]:
    """The JSON object a command printed on stdout."""
    return json.loads(stdout[stdout.index("{") :])


Intruder = Callable[[str, int], Callable[[], None]]
"""Given the pair's group and port, a function that puts bad frames on it."""


def run_with_intruder(
    command: list[str], intruder: Intruder, unfiltered: bool = False
) -> tuple[subprocess.CompletedProcess[str], dict[str, Any], str]:
    """`drive sim` in one process and ``command`` (a `drive` subcommand printing JSON) in
    another on a private group, the ``intruder``'s frames sent every 50 ms from this process
    while the command runs; the command's finished process, the sim's JSON summary and its
    stderr. ``unfiltered``: both open the bus with ``--no-filters``."""
    group, port, env = private_udp()
    bus = [*udp_bus_args(group, port), *(["--no-filters"] if unfiltered else [])]
    intrude = intruder(group, port)
    sim = subprocess.Popen(
        [*DRIVE, "sim", *bus, *RATE, "--duration", "60", "--lockstep-timeout", "1.0", "--json"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        env=env,
        text=True,
    )
    try:
        assert sim.stderr is not None
        wait_for(sim.stderr, "running", 30.0)
        cmd = subprocess.Popen(
            [*DRIVE, *command, *bus],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            env=env,
            text=True,
        )
        done = threading.Event()

        def keep_intruding() -> None:
            while not done.wait(0.05):
                intrude()

        thread = threading.Thread(target=keep_intruding)
        thread.start()
        try:
            out, err = cmd.communicate(timeout=120)
        finally:
            done.set()
            thread.join()
        ran = subprocess.CompletedProcess(cmd.args, cmd.returncode, out, err)
    finally:
        sim.terminate()
        sim_out, sim_err = sim.communicate(timeout=30)
    return ran, json_of(sim_out), sim_err


INTRUDERS: dict[str, Intruder] = {
    "unreadable": lambda group, port: raw_sender(group, port, [nine_bytes(), b"\xc1 not msgpack"]),
    "error_frames": error_frame_sender,
}


@pytest.mark.parametrize("kind", list(INTRUDERS))
def test_a_bad_frame_from_another_process_is_counted_by_host_and_ecu_and_both_go_on(
    kind: str,
) -> None:
    run = ["run", *RATE, "--speed", "300", "--duration", "1", "--peer-timeout", "1.0", "--json"]
    # python-can's filters in software (udp_multicast) drop error frames, which SocketCAN
    # delivers past its filters: unfiltered nodes receive them to count them.
    host, sim, sim_err = run_with_intruder(run, INTRUDERS[kind], unfiltered=kind == "error_frames")
    assert host.returncode == 0, host.stderr
    assert "CAN bus failed" not in host.stderr + sim_err
    report = json_of(host.stdout)
    assert report["outcome"] == "completed"
    assert report["dropped"][kind] > 0
    assert sim["dropped"][kind] > 0
    assert sim["fault"] == "NONE"


def test_conformance_runs_every_check_against_drive_sim_in_another_process() -> None:
    """Its own stimuli are frames a bus carries (its wrong DLC is 7, not 9 bytes); and a
    datagram nobody can unpack stops neither end."""
    conf, sim, sim_err = run_with_intruder(["conformance", "--json"], INTRUDERS["unreadable"])
    assert conf.returncode in (0, 3), conf.stderr  # 3: lockstep fails the real-time checks
    assert "CAN bus failed" not in conf.stderr + sim_err
    report = json_of(conf.stdout)
    checks = {c["name"]: c["passed"] for c in report["checks"]}
    assert report["counts"]["passed"] + report["counts"]["failed"] == len(checks)
    # The receiver rules' stimuli (rx.counted and rx.value_before_counter read Diagnostics
    # frames around theirs, which a lockstep ECU sends every 100 ms of its own time, not of the
    # wall clock's).
    on_diagnostics = ("rx.counted", "rx.value_before_counter")
    rx = {n: ok for n, ok in checks.items() if n.startswith("rx.") and n not in on_diagnostics}
    assert rx["rx.wrong_dlc"] and all(rx.values()), rx
    assert report["dropped"]["unreadable"] > 0
    assert sim["dropped"]["unreadable"] > 0


def test_dump_counts_an_unreadable_datagram_and_decodes_on() -> None:
    group, port, env = private_udp()
    dump = subprocess.Popen(
        [*DRIVE, "dump", *udp_bus_args(group, port), "--duration", "3", "--json", "--no-live"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        env=env,
        text=True,
    )
    assert dump.stderr is not None
    wait_for(dump.stderr, "listening", 30.0)
    raw_sender(group, port, [nine_bytes()])()
    bus = open_bus(BusConfig("udp_multicast", group, options={"port": port}))
    try:
        bus.send(can.Message(arbitration_id=0x7FF, data=bytes(8), is_extended_id=False))
    finally:
        bus.shutdown()
    out, err = dump.communicate(timeout=60)
    assert dump.returncode == 0, err
    report = json_of(out)
    assert report["dropped"]["unreadable"] == 1
    assert report["frames"]["received"] == 1  # the frame after it


def test_the_dashboards_listener_counts_an_unreadable_datagram_and_listens_on() -> None:
    group, port, _ = private_udp()
    bus = open_bus(BusConfig("udp_multicast", group, options={"port": port}))
    ring = FrameRing()
    listener = ListenOnly(bus, ring)
    stop = threading.Event()
    thread = threading.Thread(target=listener.run, args=(stop,))
    thread.start()
    try:
        raw_sender(group, port, [nine_bytes()])()
        other = open_bus(BusConfig("udp_multicast", group, options={"port": port}))
        try:
            other.send(can.Message(arbitration_id=0x7FF, data=bytes(8), is_extended_id=False))
        finally:
            other.shutdown()
        got: list[tuple[float, int, bytes]] = []
        deadline = time.monotonic() + 10.0  # a bound on the wait, not a timing check
        while not got and listener.error is None and time.monotonic() < deadline:
            got = ring.drain()
            time.sleep(0.01)
    finally:
        stop.set()
        thread.join()
        bus.shutdown()
    assert listener.error is None
    assert [fid for _, fid, _ in got] == [0x7FF]  # the frame after it
    assert listener.dropped.unreadable == 1


class ErrorFrames(can.BusABC):
    """A bus that receives one bus-off error frame, then a data frame; ``state``: its own."""

    def __init__(self, state: can.BusState) -> None:
        super().__init__(channel="error-frames")
        self._own_state = state
        self.queue = [
            can.Message(is_error_frame=True, arbitration_id=CAN_ERR_BUSOFF, data=bytes(8)),
            can.Message(arbitration_id=0x11, data=bytes(8), is_extended_id=False),
        ]

    @property
    def state(self) -> can.BusState:
        """The controller's own state."""
        return self._own_state

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        """Sends nothing."""

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        return (self.queue.pop(0) if self.queue else None), False


def test_an_error_frame_is_counted_and_read_past_and_only_the_own_bus_off_stops() -> None:
    dropped = Dropped()
    bus = ErrorFrames(can.BusState.ACTIVE)
    assert receive(bus, 0.0, dropped) is None  # the error frame: counted, not handed on
    msg = receive(bus, 0.0, dropped)
    assert msg is not None and msg.arbitration_id == 0x11
    assert dropped == Dropped(unreadable=0, error_frames=1)
    with pytest.raises(BusOff):
        receive(ErrorFrames(can.BusState.ERROR), 0.0, dropped)
    logged = receive(ErrorFrames(can.BusState.ERROR), 0.0, dropped, error_frames=True)
    assert logged is not None and logged.is_error_frame  # a logger records it and goes on


def test_a_node_does_not_count_its_own_frames_echoed_by_udp_multicast_as_foreign() -> None:
    """udp_multicast hands every sender its own frames back; a CAN controller does not receive
    its own. Before, the ECU counted each of its own Feedback (one a period) as not_addressed;
    now its not_addressed are the host's telemetry frames only (docs/json.md). Unfiltered: an
    ECU's filters pass none of its own frames."""
    run = ["run", *RATE, "--speed", "300", "--duration", "1", "--peer-timeout", "1.0", "--json"]
    host, sim, _ = run_with_intruder(run, lambda group, port: lambda: None, unfiltered=True)
    assert host.returncode == 0, host.stderr
    report = json_of(host.stdout)
    assert sim["foreign"]["not_addressed"] < sim["periods"]
    assert report["frames"]["foreign"]["not_addressed"] < report["periods"]
    assert report["dropped"]["own_echo"] > 0 and sim["dropped"]["own_echo"] > 0
