"""`drive dump` at the limits of the disk: whole rows only, every row kept readable, one line."""

from __future__ import annotations

import csv
import importlib.util
import resource
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

from typer.testing import CliRunner

from cli.main import app
from drive.runtime import unique_virtual_channel

LIMIT = 64 * 1024
"""File-size limit of the dump process, bytes."""

SCRIPT = textwrap.dedent(
    """
    import sys, threading, time
    import can
    from can_protocol import Feedback, Transmitter

    channel, out = sys.argv[1], sys.argv[2]
    tx = can.Bus(interface="virtual", channel=channel)

    def send():
        t = Transmitter(node=1)
        for k in range(10**7):
            fid, data = t.encode(Feedback(0.01 * (k % 1000), -0.01 * (k % 1000), k % 16384))
            tx.send(can.Message(arbitration_id=fid, data=data, is_extended_id=False))
            if k % 50 == 0:
                time.sleep(0.001)

    threading.Thread(target=send, daemon=True).start()
    from cli.main import main

    sys.argv = ["drive", "dump", "-i", "virtual", "-c", channel, "--duration", "60",
                "--out", out, "--no-live"]
    try:
        main()
    finally:
        # The dump only listens: nothing it did reached the bus.
        heard = 0
        while tx.recv(timeout=0.0) is not None:
            heard += 1
        print(f"frames from the dump: {heard}", flush=True)
    """
)


def limit_file_size() -> None:
    """In the child: a file-size limit, and SIGXFSZ ignored so that a write past it fails with
    EFBIG instead of killing the process."""
    resource.setrlimit(resource.RLIMIT_FSIZE, (LIMIT, LIMIT))
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)


def test_a_dump_at_the_file_size_limit_stops_with_one_line_and_keeps_whole_rows(
    tmp_path: Path,
) -> None:
    out = tmp_path / "dump.csv"
    res = subprocess.run(
        [sys.executable, "-c", SCRIPT, unique_virtual_channel("fsize"), str(out)],
        capture_output=True,
        text=True,
        timeout=120,
        preexec_fn=limit_file_size,
    )
    assert res.returncode == 2, res.stderr
    assert "Traceback" not in res.stderr
    errors = [line for line in res.stderr.splitlines() if line.startswith("error:")]
    assert len(errors) == 1 and "File too large" in errors[0], res.stderr
    assert res.stdout.strip().splitlines()[-1] == "frames from the dump: 0"
    kept = int(errors[0].split("; ")[-1].split()[0])
    data = out.read_bytes()
    assert 0 < len(data) <= LIMIT and data.endswith(b"\n")
    rows = list(csv.reader(data.decode("utf-8").splitlines()))
    header, body = rows[0], rows[1:]
    assert len(body) == kept > 100
    assert all(len(row) == len(header) for row in body)
    assert {row[1] for row in body} == {"Feedback"}
    assert [p.name for p in tmp_path.iterdir()] == ["dump.csv"]  # no temporary left


def test_mf4_works_or_is_refused_before_the_bus_is_opened_naming_the_extra(
    tmp_path: Path,
) -> None:
    log = tmp_path / "frames.mf4"
    channel = unique_virtual_channel("mf4")
    res = CliRunner().invoke(
        app, ["dump", "-i", "virtual", "-c", channel, "--duration", "0.05", "--log", str(log)]
    )
    if importlib.util.find_spec("asammdf") is None:
        assert res.exit_code == 2
        assert res.stderr.strip() == (
            f"error: --log {log}: MF4 needs asammdf: pip install 'pmsm-drive[mf4]'"
        )
        assert not log.exists()
    else:
        assert res.exit_code == 0, res.output
        assert log.exists()
