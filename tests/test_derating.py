"""Derating from the estimated winding temperature, and OVERTEMPERATURE latched on the host."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from can_protocol.errors import InvalidInput
from can_protocol.values import State
from cli.main import app
from cli.panels import PANELS, THERMAL_PANELS, TORQUE_PANELS, panels_for
from cli.web.live import KeepAlive, SupervisedHost, host_for
from drive.api import bus_host
from drive.control import (
    OVERTEMPERATURE,
    TABLE_1,
    EncoderParams,
    ThermalLimits,
    ThermalTracking,
    preset,
)
from drive.files import MotorFile, Profile
from drive.host import HostConfig
from drive.host.trace import SIGNALS, THERMAL_COLUMNS, TORQUE_COLUMNS
from sim_backend.experiments.bus_run import run_lockstep
from sim_backend.experiments.closed_loop import BenchConfig, run_in_process
from sim_backend.experiments.scenarios import MetricKind, PlantRatios, Scenario
from tests.test_bad_input import refused


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("t_ref_c", math.nan),
        ("alpha_cu", -0.00393),
        ("alpha_cu", 0.0),
        ("alpha_psi", 0.001),
        ("t_warning_c", 160.0),
        ("t_max_c", math.inf),
        ("floor", 1.0),
        ("floor", -0.1),
    ],
)
def test_bad_thermal_limits_are_refused_in_one_line(field: str, value: float) -> None:
    with pytest.raises(InvalidInput) as err:
        ThermalLimits(**{field: value})
    assert "\n" not in str(err.value)
    assert "thermal" in str(err.value)


def test_the_limit_derates_linearly_from_the_warning_to_the_maximum() -> None:
    limits = ThermalLimits(t_warning_c=120.0, t_max_c=160.0, floor=0.2)
    assert limits.share(25.0) == 1.0
    assert limits.share(120.0) == 1.0
    assert limits.share(140.0) == pytest.approx(0.6)
    assert limits.share(160.0) == pytest.approx(0.2)
    assert limits.share(200.0) == pytest.approx(0.2)
    assert limits.fault(160.0) is None
    fault = limits.fault(160.5)
    assert fault is not None and fault.startswith(OVERTEMPERATURE)


def test_temperatures_of_r_and_psi_f_at_the_reference() -> None:
    limits = ThermalLimits()
    assert limits.winding_c(TABLE_1.R, TABLE_1.R) == 25.0
    assert limits.winding_c(1.5 * TABLE_1.R, TABLE_1.R) == pytest.approx(25.0 + 0.5 / 0.00393)
    assert limits.magnet_c(0.9 * TABLE_1.psi_f, TABLE_1.psi_f) == pytest.approx(125.0)


def hot_scenario(duration: float, ratios: PlantRatios) -> Scenario:
    """1000 r/min under 3 N m (about 2.9 A) on a winding hotter than the model's, and a step
    to 2000 r/min at 1 s."""
    return Scenario(
        name="hot",
        description="a hot winding under load",
        duration=duration,
        speed_ref_rpm=Profile.steps([(0.0, 0.0), (0.05, 1000.0), (1.0, 2000.0)]),
        tau_load=Profile.ramp(0.05, 0.1, 0.0, 3.0),
        kind=MetricKind.SPEED_STEP,
        plant=ratios,
        events=(0.05,),
    )


def test_the_derated_limit_caps_the_current_reference() -> None:
    # R 1.4x reads about 127 C: half of the way from 60 to 200 C, a limit of about half
    # (10 A), which the speed step would pass.
    tracking = ThermalTracking(limits=ThermalLimits(t_warning_c=60.0, t_max_c=200.0))
    cfg = replace(preset("improved"), thermal=tracking)
    trace = run_in_process(hot_scenario(1.2, PlantRatios(R=1.4)), cfg, TABLE_1, BenchConfig())
    th = trace.thermal
    assert th is not None
    late = trace.t > 0.9
    share = th.share[late]
    assert np.all(share < 0.7) and np.all(share > 0.3)
    limit = share * cfg.limits.i_q_max
    i_q_ref = trace["i_q_ref"][late]
    # A period's reference is clamped to the share after the period before (the trace's is
    # after its own block), and the reference filter follows a falling limit down: it never
    # rises above the limit.
    assert np.all(np.abs(i_q_ref[1:]) <= np.maximum(limit[:-1], np.abs(i_q_ref[:-1])) + 1e-9)
    assert np.max(i_q_ref / limit) > 0.99  # the step asks more: the limit holds it


def test_beyond_the_maximum_the_host_latches_overtemperature() -> None:
    # R 1.6x reads 178 C, beyond the 155 C maximum, once R is tracked: the host stops.
    cfg = replace(preset("improved"), thermal=ThermalTracking())
    res = run_lockstep(hot_scenario(0.8, PlantRatios(R=1.6)), cfg, TABLE_1, BenchConfig())
    host = res.host
    assert host.faults == [OVERTEMPERATURE]
    assert host.host_fault is not None and host.host_fault.startswith(OVERTEMPERATURE)
    assert host.final_state in (State.SWITCH_ON_DISABLED, State.READY_TO_SWITCH_ON)
    assert res.ecu_fault == "NONE"
    th = res.trace.thermal
    assert th is not None
    assert th.t_winding_c[-1] > 155.0
    assert res.trace.t[-1] < 0.7


def test_a_trace_with_the_thermal_columns_gets_their_panels_under_its_modes() -> None:
    velocity = {"t", *SIGNALS}
    assert panels_for({*velocity, *THERMAL_COLUMNS})[-2:] == list(THERMAL_PANELS)
    assert panels_for(velocity) == [p for p in PANELS if set(p.signals) & velocity]
    torque = panels_for({*velocity, *TORQUE_COLUMNS, *THERMAL_COLUMNS})
    assert torque == [*TORQUE_PANELS, *THERMAL_PANELS]


def test_the_dashboard_reads_the_tracked_temperatures_where_the_host_tracks_them() -> None:
    mf = MotorFile(TABLE_1, EncoderParams())
    host = host_for(mf, "improved", 1e-4, HostConfig())
    assert SupervisedHost(host, KeepAlive()).snapshot()["thermal"] is None
    tracked = bus_host(mf, replace(preset("improved"), thermal=ThermalTracking()), HostConfig())
    shown = SupervisedHost(tracked, KeepAlive()).snapshot()["thermal"]
    assert shown == {
        "r_hat_ohm": TABLE_1.R,
        "psi_f_hat_wb": TABLE_1.psi_f,
        "t_winding_hat_c": 25.0,
        "t_magnet_hat_c": 25.0,
        "current_limit_share": 1.0,
    }


def test_drive_run_thermal_writes_the_columns_and_the_drive_placement_refuses_it(
    tmp_path: Path,
) -> None:
    runner = CliRunner()
    args = ["run", "--speed", "1000", "--duration", "0.1", "-q"]
    res = runner.invoke(app, [*args, "--thermal", "derate", "--out", str(tmp_path)])
    assert res.exit_code == 0, res.output
    header = (tmp_path / "trace.csv").read_text(encoding="utf-8").splitlines()[0].split(",")
    names = [h.split(" ")[0].split("[")[0] for h in header]
    assert names[-len(THERMAL_COLUMNS) :] == list(THERMAL_COLUMNS), header
    res = runner.invoke(app, [*args, "--thermal", "estimate", "--placement", "drive"])
    refused(res, "--thermal", "--placement host")
