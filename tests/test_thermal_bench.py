"""The ``thermal`` key of ``drive bench control --json``: a plant that heats, the host's
estimates judged on its truth, and an overload that derating keeps below the maximum."""

from __future__ import annotations

import json
import math

import pytest
from typer.testing import CliRunner

from cli.bench import thermal_json
from cli.main import app
from drive.control import TABLE_1, TABLE_1_LIMITS, ThermalParams
from sim_backend.experiments import ThermalBench
from sim_backend.experiments.thermal_bench import HEAT_RISE_K, _network
from sim_backend.thermal import ThermalNetwork

SHORT = ThermalBench(rate_hz=10_000.0, heating_s=3.0)
"""A heating run of seconds (its network is sized to the run's length); the overload's 10 s,
as the key's: in 4 s the winding heats at 40 K/s, and a derating behind an estimate of 0.5 s
memory lets it pass the maximum (160.2 C)."""


def test_the_network_is_sized_to_heat_the_winding_by_the_rise_in_the_run() -> None:
    current, duration = 12.0, 5.0
    net = _network(ThermalParams(), TABLE_1.R, current, HEAT_RISE_K, duration)
    model = ThermalNetwork(net)
    dt = 1e-3
    for _ in range(round(duration / dt)):
        r_now = net.resistance(TABLE_1.R, model.state.t_winding_c)
        model.step(1.5 * r_now * current * current, 0.0, dt)
    assert model.state.t_winding_c - net.t_ambient_c == pytest.approx(HEAT_RISE_K, abs=0.5)
    assert model.state.t_rotor_c > net.t_ambient_c + 5.0
    assert max(model.time_constants()) < 2.0 * duration  # shortened: seconds, not minutes
    assert (net.t_ref_c, net.alpha_cu, net.t_max_c) == (25.0, 0.00393, 155.0)


def test_the_thermal_key_heats_the_plant_and_derating_keeps_the_overload_below_the_maximum() -> (
    None
):
    out = thermal_json(SHORT)
    assert set(out) == {"setup", "heating", "overload"}
    assert out["setup"]["controller"] == "improved"
    assert out["setup"]["heating_s"] == 3.0
    heating = out["heating"]
    assert "shortened for the test" in heating["description"]
    # The plant's true winding heats by about the rise the network is sized for.
    assert heating["t_winding_rise_k"] == pytest.approx(HEAT_RISE_K, abs=8.0)
    assert 0.0 < heating["t_rotor_rise_k"] < heating["t_winding_rise_k"]
    for key in ("r_error_percent", "t_winding_error_k", "psi_f_error_percent"):
        assert math.isfinite(heating[key]) and heating[key] >= 0.0
    overload = out["overload"]
    assert overload["t_max_c"] == 155.0
    # Without derating the winding passes the maximum; with it, it stays below, no fault.
    assert overload["t_winding_peak_no_derating_c"] > overload["t_max_c"]
    assert overload["t_winding_peak_c"] < overload["t_max_c"]
    assert overload["current_share_min"] < 1.0
    assert overload["tripped"] is False
    assert TABLE_1_LIMITS.rated_current == 14.3  # what the loads are shares of


def test_no_thermal_leaves_the_key_out() -> None:
    args = ["bench", "control", "--json", "-s", "speed_step", "--controller", "baseline"]
    res = CliRunner().invoke(app, [*args, "--no-modes", "--no-thermal"])
    assert res.exit_code == 0, res.output
    assert "thermal" not in json.loads(res.stdout)
