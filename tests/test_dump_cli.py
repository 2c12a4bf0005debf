"""`drive dump` (thin runner and command line) and `drive plot`, in process."""

from __future__ import annotations

import csv
import io
import json
import math
from collections.abc import Iterator
from pathlib import Path

import can
import pytest
from rich.console import Console
from typer.testing import CliRunner

from can_protocol import (
    Diagnostics,
    Fault,
    Feedback,
    Identity,
    LoadCommand,
    State,
    Status,
    TelemetryCurrent,
    TelemetryObserver,
    TelemetrySpeed,
    TelemetryVoltage,
    Transmitter,
    encode,
)
from can_protocol.monitor import BusMonitor, CsvLayout, Record
from cli.dump import LiveView, capture, ecu_counts_line
from cli.main import app
from cli.panels import PANELS
from cli.plot_csv import EcuClock, read_dump_csv
from cli.plots import plot_axes
from drive.runtime import BusConfig, open_bus, unique_virtual_channel

runner = CliRunner()


@pytest.fixture
def bus_pair() -> Iterator[tuple[can.BusABC, can.BusABC]]:
    """A sender and a listener on a virtual channel of their own."""
    channel = unique_virtual_channel("dump")
    tx = open_bus(BusConfig("virtual", channel))
    rx = open_bus(BusConfig("virtual", channel))
    try:
        yield tx, rx
    finally:
        tx.shutdown()
        rx.shutdown()


def send_run(bus: can.BusABC, n: int) -> int:
    """n Feedback periods with a Status every 10, one corrupted frame, one error frame."""
    t = Transmitter(node=1)
    sent = 0
    for k in range(n):
        fid, data = t.encode(Feedback(0.01 * k, -0.01 * k, k))
        bus.send(can.Message(arbitration_id=fid, data=data, is_extended_id=False))
        sent += 1
        if k % 10 == 0:
            fid, data = t.encode(Status(State.OPERATION_ENABLED, Fault.NONE, 48.0, 0))
            bus.send(can.Message(arbitration_id=fid, data=data, is_extended_id=False))
            sent += 1
    bus.send(can.Message(arbitration_id=0x011, data=bytes(8), is_extended_id=False))  # bad CRC
    bus.send(can.Message(is_error_frame=True))
    return sent + 2


@pytest.mark.parametrize("suffix", [".log", ".asc", ".blf"])
def test_capture_keeps_every_frame(
    bus_pair: tuple[can.BusABC, can.BusABC], tmp_path: Path, suffix: str
) -> None:
    tx, rx = bus_pair
    sent = send_run(tx, 500)
    monitor = BusMonitor()
    records: list[Record] = []
    log_path = tmp_path / f"raw{suffix}"
    logger = can.Logger(str(log_path))
    try:
        result = capture(
            rx, monitor, on_record=records.append, raw=logger.on_message_received, duration=0.2
        )
    finally:
        logger.stop()
    assert result.frames == sent and result.error_frames == 1 and not result.interrupted
    assert sum(r.message == "Feedback" for r in records) == 500
    assert sum(r.message == "Status" for r in records) == 50
    assert monitor.rejected["crc"] == 1 and monitor.gaps == 0
    with can.LogReader(str(log_path)) as reader:
        logged = list(reader)
    assert len(logged) == sent  # the raw log holds the rejected and error frames too
    assert sum(m.is_error_frame for m in logged) == 1


def test_stop_still_drains_what_was_received(bus_pair: tuple[can.BusABC, can.BusABC]) -> None:
    tx, rx = bus_pair
    sent = send_run(tx, 300)
    monitor = BusMonitor(messages=["Feedback"])
    result = capture(rx, monitor, stop=lambda: True)
    assert result.interrupted and result.frames == sent
    assert monitor.accepted == 300 and monitor.ignored == 30


def test_dump_empty_bus_json_and_files(tmp_path: Path) -> None:
    out, log = tmp_path / "x.csv", tmp_path / "x.asc"
    channel = unique_virtual_channel("dump")
    args = ["dump", "-i", "virtual", "-c", channel, "--duration", "0.1", "--json"]
    result = runner.invoke(app, [*args, "--out", str(out), "--log", str(log), "-m", "Status"])
    assert result.exit_code == 0, result.output
    summary = json.loads(result.stdout)
    frames = summary["frames"]
    assert (frames["received"], frames["accepted"], frames["ignored"]) == (0, 0, 0)
    assert set(frames["rejected"]) >= {"crc", "counter", "length", "unknown_id"}
    assert sum(frames["rejected"].values()) == sum(frames["foreign"].values()) == 0
    assert summary["frames_per_message"] == {"Status": 0}
    assert summary["counter_gaps"] == {"gaps": 0, "lost": 0}
    assert 0.1 <= summary["duration_s"] < 2.0
    assert (summary["csv"], summary["log"]) == (str(out), str(log))
    header = out.read_text().splitlines()
    assert header == [
        "timestamp,message,node,crc,counter,authentication,configured,state,fault,u_dc,missed_deadlines"
    ]
    assert log.exists()
    assert "listening on virtual" in result.stderr


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["-m", "Nope"], "unknown message 'Nope'"),
        (["--node", "0"], "--node: must be positive"),
        (["--duration", "-1"], "--duration: must be positive"),
        (["--duration", "inf"], "--duration: not finite"),
        (["--out", "{tmp}/x.parquet"], "drive dump writes CSV; give a .csv file"),
        (["--out", ""], "--out: an empty path"),
        (["-b", "-1"], "-b/--bitrate: must be positive"),
        (["-i", "no_such_interface"], "cannot open CAN bus"),
        (["--log", "{tmp}/raw.xyz"], "unknown log format"),
        (["--out", "{tmp}/missing/dir/x.csv"], "cannot write"),
    ],
)
def test_dump_errors_are_one_line(tmp_path: Path, args: list[str], message: str) -> None:
    channel = unique_virtual_channel("dump")
    argv = ["dump", "-i", "virtual", "-c", channel, "--duration", "0.05"]
    argv += [a.format(tmp=tmp_path) for a in args]
    if args[0] == "-i":
        argv = ["dump", *args]
    result = runner.invoke(app, argv)
    assert result.exit_code == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error:") and message in lines[0]
    assert "Traceback" not in result.output


def write_dump_csv(path: Path, periods: int = 200) -> None:
    """A dump CSV as `drive dump --out` writes it: Feedback and decimated telemetry."""
    t = Transmitter(node=1)
    mon, layout = BusMonitor(), CsvLayout()
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(layout.columns)
        for k in range(periods):
            ts = 1000.0 + 1e-4 * k
            frames = [t.encode(Feedback(math.sin(k / 20), math.cos(k / 20), k))]
            if k % 10 == 0:
                frames += [
                    t.encode(TelemetrySpeed(0.5 * k, 100.0, 3.0)),
                    t.encode(TelemetryCurrent(0.0, 0.02 * k, 0.03 * k)),
                    t.encode(TelemetryVoltage(-1.0, 0.1 * k, 500.0)),
                    t.encode(TelemetryObserver(4.0 * k, -2.0 * k, 0.5)),
                ]
            for fid, data in frames:
                rec = mon.feed(ts, fid, data)
                assert isinstance(rec, Record)
                w.writerow(layout.cells(rec))


def test_plot_reads_the_dump_format(tmp_path: Path) -> None:
    path = tmp_path / "run.csv"
    write_dump_csv(path)
    wanted = {s for p in PANELS for s in p.signals} - {"tau_load_hat"}
    series = read_dump_csv(path, wanted)[1]
    assert len(series["i_a"].values) == 200 and len(series["speed_rpm"].values) == 20
    assert series["speed_rpm"].t[0] == 0.0
    assert series["speed_rpm"].t[1] == pytest.approx(1e-3)
    assert series["speed_rpm"].values[1] == pytest.approx(5.0)
    assert "tau_load_hat" not in series  # not asked for
    assert read_dump_csv(path, wanted, nodes=[2]) == {}
    assert len(read_dump_csv(path, wanted, nodes=[1])[1]["i_a"].values) == 200
    drawn = plot_axes({None: {"i_a": series["i_a"]}}, "t", tmp_path / "fb.png")
    assert [p.title for p in drawn] == ["phase currents"]


def test_plot_writes_png(tmp_path: Path) -> None:
    path = tmp_path / "run.csv"
    write_dump_csv(path)
    result = runner.invoke(app, ["plot", str(path)])
    assert result.exit_code == 0, result.output
    png = (tmp_path / "run.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000
    result = runner.invoke(app, ["plot", str(path), "--out", str(tmp_path / "other.png")])
    assert result.exit_code == 0 and (tmp_path / "other.png").exists()


@pytest.mark.parametrize(
    ("content", "message"),
    [
        (None, "cannot read"),
        ("a,b\n1,2\n", "no timestamp or t column"),
        ("timestamp,message,node,speed_rpm\n0.0,TelemetrySpeed,1,fast\n", "not a number"),
        ("timestamp,message,node,state\n0.0,Status,1,FAULT\n", "none of the plotted signals"),
        (b"\xff\xfe\x00garbage", "not a text CSV"),
    ],
)
def test_plot_bad_file_is_one_line(
    tmp_path: Path, content: str | bytes | None, message: str
) -> None:
    path = tmp_path / "bad.csv"
    if isinstance(content, str):
        path.write_text(content)
    elif isinstance(content, bytes):
        path.write_bytes(content)
    result = runner.invoke(app, ["plot", str(path)])
    assert result.exit_code == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error:") and message in lines[0], lines
    assert not (tmp_path / "bad.png").exists()


def test_the_live_table_and_summary_show_each_ecu_receiver() -> None:
    mon = BusMonitor()
    for counter, crc in enumerate((10, 12)):
        mon.feed(0.1 * counter, *encode(Diagnostics(0, crc, 0, 0, 1, 0, 0), counter, node=2))
    console = Console(width=200, record=True)
    console.print(LiveView(mon, "test").render(1.0))
    assert "ECU receiver" in console.export_text()
    line = ecu_counts_line(mon.summary().ecu_counters[2])
    assert line == (
        "value 0, crc 2, counter 0, length 0, foreign 0, lost_frames 0, late_commands 0"
    )


def test_the_live_table_fits_80_columns_with_every_value_and_its_unit() -> None:
    mon = BusMonitor()
    t = Transmitter(node=1)
    frames = [
        t.encode(TelemetrySpeed(300.0, 310.0, -99.0)),
        encode(Diagnostics(0, 1, 0, 0, 0, 0, 0), 0, node=1),
    ]
    for fid, data in frames:
        mon.feed(0.0, fid, data)
    console = Console(width=80, record=True, file=io.StringIO())
    console.print(LiveView(mon, "virtual test").render(1.0))
    text = console.export_text()
    assert max(len(line) for line in text.splitlines()) <= 80
    assert "…" not in text
    joined = "".join(text.split())  # a folded value is whole once the wrapping is undone
    for shown in ("speed_rpm=300.0r/min", "speed_ref_rpm=310.0r/min", "f_hat=-99.0rad/s²"):
        assert shown in joined


def test_plot_of_a_lockstep_capture_runs_on_the_ecus_time(tmp_path: Path) -> None:
    """A lockstep ECU received 3.65 times slower than its own time (the issue's 0.73 s for
    a 0.2 s load step), with a Feedback lost: the step is drawn 0.2 s wide, on ECU time."""
    T_s, stretch = 5e-4, 3.65
    t = Transmitter(node=1)
    mon, layout = BusMonitor(), CsvLayout()
    path = tmp_path / "lockstep.csv"
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(layout.columns)
        for k in range(2000):
            ts = 1000.0 + stretch * T_s * k
            frames = [t.encode(Feedback(0.0, 0.0, k))]
            if k == 5:
                frames.append(t.encode(Identity(2, 20, T_s, 0.05)))
            if k in (600, 1000):  # the step: on at period 600, off 400 periods (0.2 s) later
                frames.append(t.encode(LoadCommand(5.0 if k == 600 else 0.0)))
            if k == 800:
                continue  # a Feedback lost: its period still counts
            for fid, data in frames:
                rec = mon.feed(ts, fid, data)
                assert isinstance(rec, Record)
                w.writerow(layout.cells(rec))
    clock = EcuClock()
    received = read_dump_csv(path, {"torque_load"}, clock=clock)[1]["torque_load"]
    assert received.t[1] - received.t[0] == pytest.approx(stretch * 0.2)
    assert clock.missing([1]) is None
    ecu = clock.retime({1: {"torque_load": received}})[1]["torque_load"]
    assert ecu.values == [5.0, 0.0]
    assert ecu.t[1] - ecu.t[0] == pytest.approx(0.2)
    result = runner.invoke(app, ["plot", str(path), "-o", str(tmp_path / "p.png")])
    assert result.exit_code == 0, result.output
    assert "time: the ECU's" in result.stderr
