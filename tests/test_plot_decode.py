"""`drive decode` and `drive plot` on what a run writes: its candump log (and the same frames as
.blf and .asc), its trace.csv, the decoded CSV; signal choice and time window."""

from __future__ import annotations

import csv
from pathlib import Path

import can
import pytest
from typer.testing import CliRunner

from cli.main import app
from cli.panels import Series
from cli.plot_csv import crop, read_series

runner = CliRunner()
PNG = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("run") / "run"
    result = runner.invoke(app, ["run", "--speed", "300", "--duration", "0.05", "--out", str(out)])
    assert result.exit_code == 0, result.output
    log = out / "frames.log"
    for suffix in (".blf", ".asc"):
        with can.LogReader(str(log)) as reader, can.Logger(str(log.with_suffix(suffix))) as w:
            for msg in reader:
                w.on_message_received(msg)
    return out


def test_decode_writes_the_dump_columns_and_every_accepted_frame(run_dir: Path) -> None:
    target = run_dir / "decoded.csv"
    result = runner.invoke(app, ["decode", str(run_dir / "frames.log"), "--out", str(target)])
    assert result.exit_code == 0, result.output
    with target.open(newline="") as f:
        rows = list(csv.DictReader(f))
    with can.LogReader(str(run_dir / "frames.log")) as reader:
        frames = sum(1 for _ in reader)
    assert len(rows) == frames  # a clean run: every frame accepted
    feedback = [r for r in rows if r["message"] == "Feedback"]
    assert feedback and all(r["i_a"] != "" for r in feedback)
    assert list(rows[0])[:3] == ["timestamp", "message", "node"]


@pytest.mark.parametrize("name", ["frames.log", "frames.blf", "frames.asc", "trace.csv"])
def test_plot_takes_a_log_of_any_format_and_the_trace(run_dir: Path, name: str) -> None:
    png = run_dir / f"{name}.png"
    result = runner.invoke(app, ["plot", str(run_dir / name), "-o", str(png)])
    assert result.exit_code == 0, result.output
    assert png.read_bytes()[:8] == PNG


def test_a_log_and_the_trace_give_the_same_speed_reference(run_dir: Path) -> None:
    from_log = read_series(run_dir / "frames.log", {"speed_ref_rpm"})[1]["speed_ref_rpm"]
    from_trace = read_series(run_dir / "trace.csv", {"speed_ref_rpm"})[None]["speed_ref_rpm"]
    assert set(from_log.values) == set(from_trace.values) == {300.0}
    assert from_trace.t[0] == 0.0 and from_trace.t[-1] == pytest.approx(0.05, abs=2e-3)


def test_signal_choice_and_time_window(run_dir: Path) -> None:
    png = run_dir / "window.png"
    args = ["plot", str(run_dir / "trace.csv"), "-s", "i_q", "--signal", "i_q_ref", "-o", str(png)]
    result = runner.invoke(app, [*args, "--from", "0.01", "--to", "0.02"])
    assert result.exit_code == 0, result.output
    for bad, words in (
        (["-s", "nope"], "no value of nope"),
        (["--from", "0.03", "--to", "0.02"], "must be after --from"),
        (["--from", "10"], "no sample between 10 s"),
    ):
        result = runner.invoke(app, ["plot", str(run_dir / "trace.csv"), *bad])
        assert result.exit_code == 2 and words in result.output


def test_crop_keeps_the_window_and_drops_empty_signals() -> None:
    series = {"a": Series([0.0, 1.0, 2.0, 3.0], [1.0, 2.0, 3.0, 4.0]), "b": Series([3.0], [9.0])}
    assert crop(series, 1.0, 2.0) == {"a": Series([1.0, 2.0], [2.0, 3.0])}


def test_decode_refuses_a_file_that_is_not_a_log(tmp_path: Path) -> None:
    bogus = tmp_path / "x.blf"
    bogus.write_bytes(b"not a blf file at all")
    result = runner.invoke(app, ["decode", str(bogus)])
    assert result.exit_code == 2
    assert not (tmp_path / "x.csv").exists()
    result = runner.invoke(app, ["decode", str(tmp_path / "x.unknown")])
    assert result.exit_code == 2
