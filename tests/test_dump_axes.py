"""Several axes in `drive dump`, `drive decode` and `drive plot`: a section of the live table
per node, `--node` repeatable to choose axes, a column of panels per axis."""

from __future__ import annotations

import csv
import io
import struct
from pathlib import Path

import pytest
from rich.console import Console
from typer.testing import CliRunner

from can_protocol import Fault, Feedback, State, Status, Transmitter
from can_protocol.monitor import BusMonitor
from cli.dump import LiveView
from cli.main import app
from cli.plot_csv import read_series

runner = CliRunner()


def png_width(path: Path) -> int:
    """Width in pixels, from the PNG's IHDR chunk."""
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    return int(struct.unpack(">I", data[16:20])[0])


@pytest.fixture(scope="module")
def two_axes(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The frames log of a two-axis run and its decoded CSV."""
    out = tmp_path_factory.mktemp("axes") / "run"
    args = ["run", "--axis", "1", "--axis", "3", "--speed", "300", "--duration", "0.03"]
    res = runner.invoke(app, [*args, "--out", str(out), "--quiet"])
    assert res.exit_code == 0, res.output
    res = runner.invoke(app, ["decode", str(out / "frames.log"), "--out", str(out / "all.csv")])
    assert res.exit_code == 0, res.output
    return out


def test_the_live_table_has_a_section_per_node() -> None:
    monitor = BusMonitor()
    for node in (3, 1):  # heard in this order, shown by node
        t = Transmitter(node=node)
        for k in range(3):
            monitor.feed(1e-3 * k, *t.encode(Feedback(0.0, 0.0, k)))
        monitor.feed(0.01, *t.encode(Status(State.OPERATION_ENABLED, Fault.NONE, 48.0, 0)))
    console = Console(width=80, file=io.StringIO(), record=True)
    console.print(LiveView(monitor, "test").render(1.0))
    lines = console.export_text().splitlines()
    rows = [line.split()[:2] for line in lines if line.split()[:1] in (["Feedback"], ["Status"])]
    assert rows == [["Feedback", "1"], ["Status", "1"], ["Feedback", "3"], ["Status", "3"]]
    first, second = (i for i, line in enumerate(lines) if line.split()[:1] == ["Feedback"])
    assert any(not line.strip() for line in lines[first + 1 : second])  # the sections' gap


def test_decode_and_read_choose_axes(two_axes: Path) -> None:
    with (two_axes / "all.csv").open(newline="") as f:
        assert {r["node"] for r in csv.DictReader(f)} == {"1", "3"}
    target = two_axes / "node3.csv"
    res = runner.invoke(
        app, ["decode", str(two_axes / "frames.log"), "--node", "3", "--out", str(target)]
    )
    assert res.exit_code == 0, res.output
    with target.open(newline="") as f:
        assert {r["node"] for r in csv.DictReader(f)} == {"3"}
    both = read_series(two_axes / "all.csv", {"speed_ref_rpm"})
    assert set(both) == {1, 3}
    assert set(read_series(two_axes / "frames.log", {"speed_ref_rpm"}, [3])) == {3}
    assert BusMonitor(node=[1, 3]).nodes == {1, 3}


def test_plot_draws_a_column_per_axis(two_axes: Path) -> None:
    one, both = two_axes / "one.png", two_axes / "both.png"
    for args, png in ((["--node", "1"], one), ([], both)):
        res = runner.invoke(app, ["plot", str(two_axes / "all.csv"), *args, "-o", str(png)])
        assert res.exit_code == 0, res.output
    assert png_width(both) > 1.1 * png_width(one)
    res = runner.invoke(app, ["plot", str(two_axes / "all.csv"), "--node", "2"])
    assert res.exit_code == 2 and "no value of node 2" in res.output
    trace = two_axes / "node1" / "trace.csv"
    res = runner.invoke(app, ["plot", str(trace), "--node", "1"])
    assert res.exit_code == 2 and "--node does not apply" in res.output
