"""What `drive run` shows and keeps: terminal lines rounded to their resolution, the refusal of
a load nothing would apply, the frames log's channel and directions, the progress display."""

from __future__ import annotations

import io
import itertools
import re
from pathlib import Path

import can
import pytest
from rich.console import Console
from typer.testing import CliRunner

from cli.common import reading
from cli.main import app
from cli.runview import RunProgress, progress_wanted
from drive.control import PRESETS, MotorParams
from drive.host import HostConfig
from sim_backend.experiments import PAPER_SCENARIOS, BenchConfig, make_nodes, run_nodes
from tests.test_bad_input import nothing_sent, refused

runner = CliRunner()


@pytest.mark.parametrize(
    ("name", "value", "T_s", "shown"),
    [
        ("recovery_s", 0.007000000000000006, 1e-4, "0.0070"),
        ("settling_s", 37 * 5e-4, 5e-4, "0.0185"),  # 2 kHz: four decimals of a second
        ("dip_rpm", 18.309263073146553, 1e-4, "18.31"),
        ("speed_error_rpm", -0.0012, 1e-4, "0.00"),  # never "-0.00"
        ("iq_pp_a", 0.18449, 1e-4, "0.184"),
        ("u_q_v", 12.3456, 1e-4, "12.35"),
        ("stable", True, 1e-4, "yes"),
        ("stable", False, 1e-4, "NO"),
        ("periods", 1000, 1e-4, "1000"),
    ],
)
def test_a_reading_is_rounded_to_its_resolution(
    name: str, value: object, T_s: float, shown: str
) -> None:
    assert reading(name, value, T_s) == shown


def test_run_prints_no_raw_float() -> None:
    res = runner.invoke(app, ["run", "--speed", "300", "--duration", "0.05", "--quiet"])
    assert res.exit_code == 0, res.output
    lines = dict(line.strip().split(": ", 1) for line in res.stdout.splitlines())
    assert lines["stable"] == "yes"
    for name in ("iq_pp_a", "iq_rms_ripple_a", "speed_pp_rpm", "speed_error_rpm"):
        decimals = 3 if name.endswith("_a") else 2
        assert re.fullmatch(rf"-?\d+\.\d{{{decimals}}}", lines[name]), (name, lines[name])


def test_a_load_without_a_load_source_is_refused(
    channel: tuple[str, can.BusABC], tmp_path: Path
) -> None:
    name, bus = channel
    res = runner.invoke(app, ["run", "-i", "virtual", "-c", name, "--scenario", "load_step"])
    refused(res, "load_step", "5 N m", "--dyno")
    nothing_sent(bus)
    axes = tmp_path / "axes.toml"
    axes.write_text('[axes.1]\nspeed_rpm = 300\n[axes.2]\nscenario = "load_step"\n')
    args = ["run", "-i", "virtual", "-c", name, "--axes", str(axes), "--speed", "300"]
    refused(runner.invoke(app, args), "node 2:", "--dyno")
    nothing_sent(bus)


def test_frames_log_names_the_channel_and_marks_the_hosts_frames_sent(tmp_path: Path) -> None:
    out = tmp_path / "run"
    res = runner.invoke(app, ["run", "--speed", "300", "--duration", "0.02", "--out", str(out)])
    assert res.exit_code == 0, res.output
    messages = list(can.LogReader(str(out / "frames.log")))
    channels = {m.channel for m in messages}
    assert len(channels) == 1 and channels != {"vcan0"}
    direction = {m.arbitration_id: m.is_rx for m in messages}
    # node 1: Feedback 0x011 and Status 0x041 come from the ECU; VoltageCommand 0x021,
    # Control 0x031 and HostHeartbeat 0x051 from the host; LoadCommand 0x701 from its bench
    assert direction[0x011] and direction[0x041]
    assert not any(direction[i] for i in (0x021, 0x031, 0x051, 0x701))


def test_progress_shows_periods_speed_and_state() -> None:
    sc = PAPER_SCENARIOS["load_step"]
    T_s = 1e-4
    nodes = make_nodes(sc, PRESETS["improved"], MotorParams(), BenchConfig(T_s=T_s), HostConfig())
    out = io.StringIO()
    console = Console(file=out, force_terminal=True, width=120)
    periods = round(sc.duration / T_s)
    # a clock that moves on at every look: a redraw every PROGRESS_EVERY frames, whatever the
    # machine's speed
    clock = itertools.count().__next__
    with RunProgress([nodes.host], periods, console=console, clock=clock) as progress:
        run_nodes(nodes, log=progress)
        progress.refresh()
    text = out.getvalue()
    assert f"{nodes.host.report.running_periods}/{periods} periods" in text
    assert "r/min" in text and "OPERATION_ENABLED" in text
    assert progress_wanted(False, console) and not progress_wanted(True, console)
    assert not progress_wanted(False, Console(file=io.StringIO()))
