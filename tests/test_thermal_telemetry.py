"""TelemetryThermal: sent with the host's decimated telemetry only while it tracks temperature,
and read back from a dump as the trace's columns."""

from __future__ import annotations

import csv
from dataclasses import replace
from pathlib import Path

import can
import pytest
from typer.testing import CliRunner

from can_protocol import TelemetryObserver, TelemetryThermal, codec
from can_protocol.monitor import BusMonitor, CsvLayout, Record
from cli.main import app
from cli.plot_csv import read_dump_csv
from drive.control import TABLE_1, ThermalTracking, preset
from sim_backend.experiments.bus_run import BusRunResult, run_lockstep
from sim_backend.experiments.closed_loop import BenchConfig
from sim_backend.experiments.scenarios import PlantRatios
from tests.test_derating import hot_scenario

THERMAL_ID = codec.LAYOUT_OF[TelemetryThermal].frame_id()


class Frames(can.Listener):
    """Every frame on the bus, in order."""

    def __init__(self) -> None:
        self.frames: list[tuple[float, int, bytes]] = []

    def on_message_received(self, msg: can.Message) -> None:
        self.frames.append((msg.timestamp, msg.arbitration_id, bytes(msg.data)))


def _run(tracking: ThermalTracking | None) -> tuple[Frames, BusRunResult]:
    log = Frames()
    cfg = replace(preset("improved"), thermal=tracking)
    res = run_lockstep(hot_scenario(0.4, PlantRatios(R=1.3)), cfg, TABLE_1, BenchConfig(), log=log)
    return log, res


def test_the_host_sends_its_tracked_temperatures_only_while_it_tracks_them(
    tmp_path: Path,
) -> None:
    untracked, _ = _run(None)
    assert THERMAL_ID not in {fid for _, fid, _ in untracked.frames}
    log, res = _run(ThermalTracking(derate=False))
    thermal = [(t, data) for t, fid, data in log.frames if fid == THERMAL_ID]
    observer_id = codec.LAYOUT_OF[TelemetryObserver].frame_id()
    assert len(thermal) == sum(fid == observer_id for _, fid, _ in log.frames) > 20
    decoded = codec.decode(THERMAL_ID, thermal[-1][1])
    assert isinstance(decoded, codec.Decoded)
    last = decoded.message
    assert isinstance(last, TelemetryThermal)
    th = res.trace.thermal
    assert th is not None
    # R 1.3x: the winding reads about 100 C, within the frame's whole degree of the trace's.
    assert th.t_winding_c[-1] > 80.0
    assert last.t_winding_hat_c == pytest.approx(th.t_winding_c[-1], abs=1.5)
    assert last.r_hat_ratio == pytest.approx(th.R[-1] / TABLE_1.R, abs=2e-3)
    assert last.current_limit_share == 1.0
    # A dump of the bus: drive plot reads the temperatures under the trace's column names.
    path = tmp_path / "dump.csv"
    mon, layout = BusMonitor(), CsvLayout()
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(layout.columns)
        for t, fid, data in log.frames:
            rec = mon.feed(t, fid, data)
            if isinstance(rec, Record):
                w.writerow(layout.cells(rec))
    series = read_dump_csv(path, {"t_winding_hat_c", "t_magnet_hat_c", "current_limit_share"})
    winding = series[1]["t_winding_hat_c"].values
    assert len(winding) == len(thermal) and winding[-1] == last.t_winding_hat_c


def test_the_bus_budget_counts_the_fifth_telemetry_frame_while_tracking() -> None:
    args = ["run", "-i", "socketcan", "-c", "can0", "-b", "1000000", "--rate", "10000"]
    plain = CliRunner().invoke(app, args)
    tracked = CliRunner().invoke(app, [*args, "--thermal", "derate"])
    assert plain.exit_code == tracked.exit_code == 2
    assert "4000 telemetry frames/s" in plain.output
    assert "5000 telemetry frames/s" in tracked.output
