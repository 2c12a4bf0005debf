"""`drive dump` in its own process, listening to a run sent by another process.

The sender sends N Feedback periods (correct E2E counters, 10 kHz, a Status every 100
periods) over ``udp_multicast`` on an interface-local IPv6 group of its own, so that parallel
tests never hear each other. The dump must hold one CSV row for every period, and no gap.
"""

from __future__ import annotations

import csv
import json
import selectors
import signal
import subprocess
import sys
from collections import Counter
from pathlib import Path
from typing import Any

import can

from tests.udp import private_udp, requires_msgpack, udp_bus_args

pytestmark = requires_msgpack

ROOT = Path(__file__).resolve().parents[1]
DRIVE = [sys.executable, "-m", "cli.main"]
RATE_HZ = 10_000.0

SENDER = """
import sys, time
from can_protocol import Fault, Feedback, State, Status, Transmitter
from drive.runtime.bus import BusConfig, open_bus
from drive.runtime.runner import to_message

group, port, n, rate = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), float(sys.argv[4])
bus = open_bus(BusConfig("udp_multicast", group, options={"port": port}))
try:
    tx = Transmitter(node=1)
    print("ready", flush=True)
    sys.stdin.readline()
    period = 1.0 / rate
    t0 = time.perf_counter()
    for k in range(n):
        while time.perf_counter() < t0 + k * period:
            pass
        fb = Feedback(i_a=0.005 * (k % 1000), i_b=-0.005 * (k % 700), encoder_count=k % 65536)
        bus.send(to_message(tx.encode(fb), 0.0))
        if k % 100 == 0:
            st = Status(State.OPERATION_ENABLED, Fault.NONE, 48.0, 0)
            bus.send(to_message(tx.encode(st), 0.0))
finally:
    bus.shutdown()
"""


def wait_line(stream: object, expected: str, timeout: float = 20.0) -> str:
    """Read one line from a subprocess pipe, failing after ``timeout`` seconds."""
    sel = selectors.DefaultSelector()
    sel.register(stream, selectors.EVENT_READ)  # type: ignore[arg-type]
    try:
        assert sel.select(timeout), f"no {expected!r} line within {timeout} s"
    finally:
        sel.close()
    line: str = stream.readline()  # type: ignore[attr-defined]
    assert expected in line, f"expected {expected!r}, got {line!r}"
    return line


def run_dump_against_sender(
    tmp_path: Path, n: int, dump_args: list[str], interrupt: bool, log_name: str = "dump.blf"
) -> tuple[dict[str, Any], list[dict[str, str]], Path]:
    # A port of its own too: Linux hands a socket bound to a port the datagrams of every group
    # joined on that port, so other runs on the machine would otherwise be heard.
    group, port, env = private_udp()
    env["COLUMNS"] = "200"
    out, log = tmp_path / "dump.csv", tmp_path / log_name
    args = [*DRIVE, "dump", *udp_bus_args(group, port), "--json"]
    args += ["--out", str(out), "--log", str(log), *dump_args]
    dump = subprocess.Popen(
        args, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    sender = subprocess.Popen(
        [sys.executable, "-c", SENDER, group, str(port), str(n), str(RATE_HZ)],
        cwd=ROOT,
        env=env,
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        wait_line(dump.stderr, "listening on udp_multicast")
        wait_line(sender.stdout, "ready")
        assert sender.stdin is not None
        sender.stdin.write("go\n")
        sender.stdin.flush()
        assert sender.wait(timeout=30) == 0
        if interrupt:
            dump.send_signal(signal.SIGINT)
        stdout, stderr = dump.communicate(timeout=30)
    finally:
        for p in (sender, dump):
            if p.poll() is None:
                p.kill()
                p.wait()
    assert dump.returncode == (130 if interrupt else 0), stderr  # the files are whole either way
    assert "Traceback" not in stderr
    with out.open(newline="") as f:
        rows = list(csv.DictReader(f))
    return json.loads(stdout), rows, log


def check_whole_run(summary: dict[str, Any], rows: list[dict[str, str]], n: int) -> None:
    by_message = Counter(r["message"] for r in rows)
    assert by_message == {"Feedback": n, "Status": n // 100}
    feedback = [r for r in rows if r["message"] == "Feedback"]
    assert [int(r["counter"]) for r in feedback] == [k % 16 for k in range(n)]
    assert [int(r["encoder_count"]) for r in feedback] == list(range(n))
    assert {r["state"] for r in rows if r["message"] == "Status"} == {"OPERATION_ENABLED"}
    assert summary["counter_gaps"] == {"gaps": 0, "lost": 0}
    per_message = summary["frames_per_message"]
    assert (per_message["Feedback"], per_message["Status"]) == (n, n // 100)
    assert sum(per_message.values()) == n + n // 100
    assert sum(summary["frames"]["rejected"].values()) == 0
    rate = summary["messages"]["Feedback"]["rate_hz"]
    assert 0.5 * RATE_HZ < rate < 1.5 * RATE_HZ


def test_dump_of_a_whole_run_has_every_feedback_period(tmp_path: Path) -> None:
    n = 4000
    summary, rows, log = run_dump_against_sender(tmp_path, n, ["--duration", "3"], False)
    check_whole_run(summary, rows, n)
    assert summary["interrupted"] is False
    with can.LogReader(str(log)) as reader:
        assert sum(1 for _ in reader) == n + n // 100


def test_a_log_names_the_channel_it_was_captured_on(tmp_path: Path) -> None:
    """Not python-can's default ``vcan0``: udp_multicast's frames carry no channel."""
    n = 200
    summary, _, log = run_dump_against_sender(tmp_path, n, ["--duration", "2"], False, "dump.log")
    with can.LogReader(str(log)) as reader:
        channels = Counter(m.channel for m in reader)
    group = summary["bus"].removeprefix("udp_multicast ")
    assert group.startswith("ff11::") and channels == {group: n + n // 100}


def test_ctrl_c_stops_with_complete_files(tmp_path: Path) -> None:
    n = 2000
    summary, rows, log = run_dump_against_sender(tmp_path, n, ["-m", "Feedback"], True)
    assert summary["interrupted"] is True
    assert Counter(r["message"] for r in rows) == {"Feedback": n}
    frames = summary["frames"]  # Status is filtered out of the decode, not of the raw log
    assert (frames["received"], frames["accepted"], frames["ignored"]) == (
        n + n // 100,
        n,
        n // 100,
    )
    assert sum(frames["rejected"].values()) == sum(frames["foreign"].values()) == 0
    with can.LogReader(str(log)) as reader:
        assert sum(1 for _ in reader) == n + n // 100
