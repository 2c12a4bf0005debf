"""`drive bench loop` runs and reports the keys of docs/design.md (no timing is asserted)."""

from __future__ import annotations

import importlib.util
import json
from typing import Any

import pytest
from typer.testing import CliRunner

from can_protocol import EXTENDED_FLAG, Rejection, decode
from can_protocol.filters import host_ids
from cli.main import app
from sim_backend.experiments import axes_cpu
from sim_backend.experiments.perf import (
    LockstepFigures,
    PartCosts,
    breakdown,
    breakdown_in_situ,
    ceiling_periods_per_s,
    extra_frames,
    histogram,
    report,
)
from tests.udp import requires_msgpack

PLACEMENT_KEYS = (
    "rate_hz",
    "periods",
    "missed_deadlines",
    "faults",
    "speed_error_true_percent",
    "dip_true_rpm",
    "load_average",
)
"""The keys of each placement case that the issue asks for."""


UDP = importlib.util.find_spec("msgpack") is not None
"""The two-process parts run over udp_multicast (``tests.udp.requires_msgpack``)."""


@pytest.fixture(scope="module")
def loop_json() -> dict[str, Any]:
    """One `drive bench loop --json` for every key test: with its two-process parts where
    udp_multicast runs (the placement cases at their shortest, 1 s each, without a background
    load), else without them. One run, not one per test: each costs a minute."""
    args = ["bench", "loop", "--json", "--repeats", "1", "--lockstep-s", "0.05"]
    args += ["--periods", "100", "--placement-s", "1", "--placement-load", "0"]
    res = CliRunner().invoke(app, args if UDP else [*args, "--no-realtime"])
    assert res.exit_code == 0, res.output
    out: dict[str, Any] = json.loads(res.stdout)
    return out


def test_bench_loop_json_keys(loop_json: dict[str, Any]) -> None:
    out = loop_json
    for key in ("lockstep_periods_per_s", "control_step_us", "codec_roundtrip_us", "plant_step_us"):
        assert out[key] > 0
    parts = out["breakdown_us_per_period"]
    assert set(parts) >= {"period_us", "control_us", "plant_us", "codec_us", "bus_us"}
    in_situ = out["breakdown_in_situ_us_per_period"]
    assert set(in_situ) == {
        "period_us",
        "control_and_plant_us",
        "codec_e2e_nodes_us",
        "bus_and_scheduler_us",
    }
    assert out["nodes_without_bus_periods_per_s"] > 0
    assert out["parts_together_periods_per_s"] > 0
    assert out["ceiling_periods_per_s"] > out["lockstep_periods_per_s"]
    limits = out["bus_limit_hz_at_100_percent"]
    assert 3500 < limits["classic_1mbit"] < 3750
    assert 8500 < limits["fd_1_5mbit"] < 8900
    axes = out["axes_cpu"]["axes"]
    assert set(axes) == {"1", "2", "4"}
    for n, figures in axes.items():
        for how in ("unfiltered", "filtered", "kernel_filtered"):
            assert figures[f"{how}_us"] > 0
            assert figures[f"{how}_us_per_axis"] == figures[f"{how}_us"] / int(n)
        # The background is heard unfiltered and never passes; each axis adds its own frames.
        assert 0 < figures["frames_passed_per_period"] < figures["frames_heard_per_period"]
    assert axes["1"]["frames_passed_per_period"] < axes["4"]["frames_passed_per_period"]


@requires_msgpack
def test_bench_loop_placement_keys_agree_with_a_short_run(loop_json: dict[str, Any]) -> None:
    """Each case two processes over udp_multicast for 1 s, no background load: the keys of
    docs/json.md, the host's rate, the load step seen in the simulator's true speed."""
    placement = loop_json["placement"]
    assert set(placement) == {"host_1000", "drive_1000", "drive_250", "setup"}
    assert placement["setup"]["duration_s"] == 1.0
    for name, rate in (("host_1000", 1000.0), ("drive_1000", 1000.0), ("drive_250", 250.0)):
        case = placement[name]
        assert set(case) >= set(PLACEMENT_KEYS), name
        assert case["rate_hz"] == rate
        assert case["load_average"] > 0.0
        if case["refused"] is not None:  # drive_250 where the rules refuse 250 Hz
            assert (case["outcome"], case["periods"], case["faults"]) == ("refused", 0, [])
            continue
        assert case["placement"] == name.split("_")[0]
        if case["outcome"] == "completed":
            assert case["periods"] == rate
            # The load came on at a third of the run and off at two thirds, in the sim's time.
            assert case["load_off_s"] - case["load_on_s"] == pytest.approx(1.0 / 3.0, abs=0.1)
            assert case["dip_true_rpm"] > 0.0
            assert case["speed_error_true_percent"] >= 0.0


def test_axes_cpu_replays_what_one_host_process_hears_of_a_run() -> None:
    """Every frame of the recorded run but the host process's own (its hosts' commands and
    telemetry, its dynamometers' load): a controller does not receive its own frames."""
    heard = axes_cpu.record(2, 0.05)
    frames = [fid for _, batch in heard.periods for fid, _ in batch]
    ecu = {fid for fid in frames if fid in host_ids([1, 2])}
    assert {fid & 0xF for fid in ecu} == {1, 2}
    assert {fid >> 4 for fid in ecu} >= {0x01, 0x04, 0x60}  # Feedback, Status, Identity
    assert not {fid >> 4 for fid in ecu} & {0x02, 0x03, 0x05}  # none of the hosts' commands
    standard = {fid for fid in frames if fid < EXTENDED_FLAG}
    assert all(decode(fid, b"") is Rejection.UNKNOWN_ID for fid in standard - ecu)
    assert len(standard) < len(set(frames))  # the background's extended frames too
    assert axes_cpu.host_us_per_period(heard, 0.05, axes_cpu.Filtering.PYTHON_CAN) > 0


def test_breakdowns_split_the_period_into_the_parts_measured() -> None:
    # 12,500 periods/s is 80 us; 2.5 frames a period: codec 2 x 2.5 = 5, bus 3 x 2.5 = 7.5,
    # and 80 - 6 - 4 - 5 - 7.5 = 57.5 left; in place, 15 (maths), 45 - 15 (nodes), 80 - 45.
    ls = LockstepFigures(
        periods_per_s=12_500.0,
        frames_per_period=2.5,
        runs=[12_500.0],
        period_us=80.0,
        nodes_us=45.0,
        maths_us=15.0,
        parts_us=30.0,
    )
    parts = PartCosts(control_us=6.0, codec_us=2.0, plant_us=4.0, bus_us=3.0)
    assert breakdown(parts, ls) == {
        "period_us": 80.0,
        "control_us": 6.0,
        "plant_us": 4.0,
        "codec_us": 5.0,
        "bus_us": 7.5,
        "supervisor_and_rest_us": 57.5,
    }
    assert breakdown_in_situ(ls) == {
        "period_us": 80.0,
        "control_and_plant_us": 15.0,
        "codec_e2e_nodes_us": 30.0,
        "bus_and_scheduler_us": 35.0,
    }
    # The parts alone: 6 + 4 + 5 + 7.5 = 22.5 us, so at most 1e6 / 22.5 periods/s.
    assert ceiling_periods_per_s(parts, ls.frames_per_period) == 1e6 / 22.5


def test_the_parts_loop_carries_the_lockstep_frames_per_period() -> None:
    # 2.415 frames a period: 2 in each, and 415 more in 1000 periods, never two in one.
    extra = extra_frames(1000, 2.415)
    assert len(extra) == 1000
    assert sum(extra) == 415
    assert set(extra) == {0, 1}
    assert extra_frames(10, 2.0) == [0] * 10
    assert sum(extra_frames(7, 3.5)) == 10  # 1.5 more a period: 1 or 2 in each


def test_the_report_gives_the_rate_of_the_parts_in_one_loop() -> None:
    ls = LockstepFigures(12_500.0, 2.5, [12_500.0], 80.0, 45.0, 15.0, parts_us=40.0)
    parts = PartCosts(control_us=6.0, codec_us=2.0, plant_us=4.0, bus_us=3.0)
    out = report(parts, ls)
    assert out["parts_together_periods_per_s"] == 1e6 / 40.0
    assert out["ceiling_periods_per_s"] == 1e6 / 22.5


def test_histogram_bins() -> None:
    h = histogram([10.0, 60.0, 60.0, 250.0, 5000.0])
    assert h["<=25"] == 1
    assert h["<=100"] == 2
    assert h["<=300"] == 1
    assert h[">2000"] == 1
    assert sum(h.values()) == 5


def test_table_cells_are_rounded_to_four_digits_without_needless_exponents() -> None:
    from cli.common import table_cell

    cells = [table_cell(x) for x in (10940.3, 7.1564, 0.0075201, 0.007000000000000006, 1.5e-5)]
    assert cells == ["10940", "7.156", "0.007520", "0.007000", "1.5e-05"]
    assert [table_cell(x) for x in (True, False, 0.0, 3)] == ["yes", "NO", "0", "3"]


def test_the_loop_table_has_no_dict_in_a_cell() -> None:
    result = CliRunner().invoke(
        app, ["bench", "loop", "--no-realtime", "--repeats", "1", "--lockstep-s", "0.05"]
    )
    assert result.exit_code == 0, result.output
    assert "{" not in result.stdout
    assert "bus_limit_hz_at_100_percent.classic_1mbit" in result.stdout


def test_summary_lines_show_nested_objects_without_a_repr() -> None:
    from cli.common import summary_lines

    lines = summary_lines(
        {"outcome": "completed", "rejected": {"crc": 2, "auth": 0}, "injected": {}, "x": 0.0070001}
    )
    assert lines == [
        " outcome: completed",
        "rejected: crc 2, auth 0",
        "injected: none",
        "       x: 0.007000",
    ]
