"""The whole stack over python-can: host and simulated ECU back to back, one channel per test."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import can
import cantools
import pytest
from typer.testing import CliRunner

from can_protocol import Receiver
from cli.main import app
from drive.control import PRESETS, MotorParams
from sim_backend.experiments import PAPER_SCENARIOS, BenchConfig, run_in_process, run_lockstep
from sim_backend.sensors import CurrentSensorParams
from tests.udp import requires_msgpack, run_against_sim

MOTOR = MotorParams()
IDEAL = BenchConfig(sensors=CurrentSensorParams.ideal())
SHORT_LOAD_STEP = replace(PAPER_SCENARIOS["load_step"], duration=0.35)


class Collect(can.Listener):
    def __init__(self) -> None:
        self.frames: list[tuple[float, int, bytes]] = []

    def on_message_received(self, msg: can.Message) -> None:
        self.frames.append((msg.timestamp, msg.arbitration_id, bytes(msg.data)))


@pytest.mark.parametrize("controller", ["baseline", "improved"])
def test_back_to_back_run_completes_cleanly(controller: str) -> None:
    res = run_lockstep(SHORT_LOAD_STEP, PRESETS[controller], MOTOR)
    assert res.ecu_state == "SWITCH_ON_DISABLED"
    assert res.ecu_fault == "NONE"
    assert res.host.faults == []
    assert res.host.running_periods == round(SHORT_LOAD_STEP.duration / 1e-4)
    assert sum(res.frames.rejected.values()) == 0
    assert sum(res.ecu_rejected.values()) == 0
    assert res.missed_deadlines == 0


@pytest.mark.parametrize(
    ("name", "controller"),
    [("speed_step", "improved"), ("load_step", "baseline"), ("inductance_2x", "improved")],
)
def test_bus_gives_the_in_process_metrics_within_codec_quantisation(
    name: str, controller: str
) -> None:
    """Stated tolerance: currents travel in 5 mA steps and voltages in 20 mV steps; that moves
    speed extremes by well under 0.5 r/min, band-crossing times by a few periods and ripple
    figures by a few LSB."""
    sc = PAPER_SCENARIOS[name]
    bus = sc.evaluate(run_lockstep(sc, PRESETS[controller], MOTOR, IDEAL).trace)
    ref = sc.evaluate(run_in_process(sc, PRESETS[controller], MOTOR, IDEAL))
    # Both paths read the plant's true shaft speed too (the ECU's bench, aligned by period).
    assert set(bus) == set(ref) and any("_true_" in key for key in ref)
    for key, want in ref.items():
        got = bus[key]
        if isinstance(want, bool):
            assert got == want, key
        elif key.endswith("_s"):
            assert got == pytest.approx(want, abs=3e-3), key
        elif key.endswith("_rpm"):
            assert got == pytest.approx(want, abs=0.5), key
        else:
            assert got == pytest.approx(want, rel=0.1, abs=0.02), key


def test_two_lockstep_runs_put_exactly_the_same_frames_on_the_bus() -> None:
    sc = replace(SHORT_LOAD_STEP, duration=0.15)
    logs = []
    for _ in range(2):
        log = Collect()
        run_lockstep(sc, PRESETS["improved"], MOTOR, log=log)
        logs.append(log.frames)
    assert len(logs[0]) > 3000
    assert logs[0] == logs[1]


@pytest.mark.parametrize("ext", [".log", ".blf", ".asc"])
def test_every_logged_frame_decodes_with_cantools_against_drive_dbc(
    tmp_path: Path, ext: str
) -> None:
    dbc = CliRunner().invoke(app, ["dbc"])
    assert dbc.exit_code == 0
    db = cantools.database.load_string(dbc.stdout, database_format="dbc")
    path = tmp_path / f"frames{ext}"
    logger = can.Logger(str(path))
    run_lockstep(replace(SHORT_LOAD_STEP, duration=0.12), PRESETS["improved"], MOTOR, log=logger)
    logger.stop()
    seen: dict[str, int] = {}
    n = 0
    for msg in can.LogReader(str(path)):
        decoded = db.decode_message(msg.arbitration_id, msg.data)
        assert decoded
        name = db.get_message_by_frame_id(msg.arbitration_id).name
        seen[name] = seen.get(name, 0) + 1
        n += 1
    assert n > 2000
    assert {"Feedback", "VoltageCommand", "Status", "Control", "HostHeartbeat"} <= set(seen)
    assert {"TelemetrySpeed", "TelemetryCurrent", "TelemetryObserver", "LoadCommand"} <= set(seen)


def test_drive_run_json_summary_and_out_dir(tmp_path: Path) -> None:
    out = tmp_path / "run"
    res = CliRunner().invoke(
        app, ["run", "--scenario", "speed_step", "--duration", "0.12", "--json", "--out", str(out)]
    )
    assert res.exit_code == 0, res.output
    summary = json.loads(res.stdout)
    for key in (
        "controller",
        "scenario",
        "periods",
        "final_state",
        "faults",
        "frames",
        "injected",
        "missed_deadlines",
        "metrics",
        "out_dir",
    ):
        assert key in summary
    assert set(summary["frames"]) >= {"sent", "received", "rejected"}
    assert set(summary["frames"]["rejected"]) >= {"crc", "counter", "length", "unknown_id"}
    assert summary["final_state"] == "SWITCH_ON_DISABLED"
    assert summary["periods"] == 1200
    assert {p.name for p in out.iterdir()} >= {"frames.log", "trace.csv", "run.png"}
    # The raw log holds one Feedback per ECU period, all accepted by a fresh receiver.
    rx = Receiver(node=None)
    feedback = 0
    for msg in can.LogReader(str(out / "frames.log")):
        decoded = rx.receive(msg.arbitration_id, bytes(msg.data))
        assert decoded is not None
        feedback += type(decoded.message).__name__ == "Feedback"
    assert feedback >= 1200


def test_a_rate_over_the_bus_budget_is_refused_before_the_bus_is_opened() -> None:
    res = CliRunner().invoke(
        app, ["run", "-i", "socketcan", "-c", "can0", "-b", "1000000", "--rate", "10000"]
    )
    assert res.exit_code == 2
    assert "exceeds the 80 % limit" in res.output
    assert "highest control rate that fits is" in res.output


@requires_msgpack
def test_host_and_drive_sim_in_two_processes_over_udp_multicast() -> None:
    host, sim_out, sim_err = run_against_sim(
        ["--initial-speed", "300", "--json"],
        ["--scenario", "load_step", "--duration", "0.3", "--dyno", "--json"],
    )
    assert host.returncode == 0, host.stderr
    summary = json.loads(host.stdout)
    assert summary["final_state"] == "SWITCH_ON_DISABLED"
    assert summary["faults"] == []
    assert summary["periods"] == 3000
    assert 10.0 < summary["metrics"]["dip_rpm"] < 40.0
    ecu = json.loads(sim_out)
    assert ecu["fault"] == "NONE", sim_err
    assert ecu["periods"] >= 3000
