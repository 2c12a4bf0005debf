"""The speed loop's margins: the injection measurement against the discrete model."""

from __future__ import annotations

import json
import math
from dataclasses import replace

import numpy as np
import pytest
from typer.testing import CliRunner

from cli.bench import margins_json
from cli.main import app
from drive.control import (
    PRESETS,
    Bandwidths,
    DriveController,
    EncoderParams,
    InverterParams,
    Measurement,
    MotorParams,
    Setpoint,
    resolve,
    scheme_speed_loop,
)
from sim_backend.experiments.margins import (
    GAIN_MIN_DB,
    PHASE_MIN_DEG,
    InjectedLoop,
    MarginCell,
    MarginGrid,
    MarginSetup,
    margin_cell,
    margins_of,
)
from sim_backend.experiments.scenarios import PlantRatios
from tests.test_json_schema import covered, documented, paths

PHASE_TOL_DEG = 2.0
"""How far the injection's phase margin may be from the model's, degrees."""
GAIN_TOL_DB = 0.5
"""How far its gain margin may be, dB (twice that where the margin is above 20 dB)."""


def test_margins_of_an_integrator_with_a_delay() -> None:
    """L = w_c e^(-s tau) / s: PM = 90 - w_c tau (deg), GM = pi / (2 tau w_c) at pi / (2 tau)."""
    w_c, tau = 100.0, 2e-3
    w = np.geomspace(1.0, 2000.0, 3000)
    m = margins_of(w, w_c * np.exp(-1j * w * tau) / (1j * w))
    assert m.phase_deg == pytest.approx(90.0 - math.degrees(w_c * tau), abs=0.05)
    assert m.w_c == pytest.approx(w_c, rel=1e-3)
    assert m.w_180 == pytest.approx(math.pi / (2.0 * tau), rel=1e-3)
    assert m.gain_db == pytest.approx(20.0 * math.log10(math.pi / (2.0 * tau * w_c)), abs=0.01)


@pytest.mark.parametrize(
    ("scheme", "rate_hz", "plant", "gain_tol_db"),
    [
        ("baseline", 10_000.0, PlantRatios(), GAIN_TOL_DB),
        ("improved", 10_000.0, PlantRatios(), GAIN_TOL_DB),
        # GM 28 dB: |L| is 0.04 at the phase crossover, the response there small.
        ("baseline", 10_000.0, PlantRatios(J=10.0), 2.0 * GAIN_TOL_DB),
        ("baseline", 2_000.0, PlantRatios(), GAIN_TOL_DB),
    ],
)
def test_injection_agrees_with_the_model(
    scheme: str, rate_hz: float, plant: PlantRatios, gain_tol_db: float
) -> None:
    """Table 1's motor: the margins by loop-breaking injection on the simulated bench are the
    discrete model's within the stated tolerance, and the run stayed linear (at 2 kHz the
    baseline's back-EMF error through its current loop counts: 3.6 degrees without it)."""
    r = margin_cell(
        MarginCell(scheme, rate_hz, plant, None), PRESETS[scheme], MotorParams(), MarginSetup()
    )
    assert r.linear
    assert r.measured.phase_deg == pytest.approx(r.model.phase_deg, abs=PHASE_TOL_DEG)
    assert r.measured.gain_db == pytest.approx(r.model.gain_db, abs=gain_tol_db)
    assert r.measured.w_c == pytest.approx(r.model.w_c, rel=0.05)


def test_too_fast_a_speed_loop_misses_the_targets() -> None:
    """The PI at a speed-loop bandwidth twice the rule's: both margins below the targets,
    measured (the run stable, nothing limited) and modelled."""
    config = replace(PRESETS["baseline"], rule=Bandwidths(speed=450.0))
    r = margin_cell(
        MarginCell("baseline", 10_000.0, PlantRatios(), None), config, MotorParams(), MarginSetup()
    )
    assert r.limited == 0
    assert r.measured.phase_deg < PHASE_MIN_DEG
    assert r.model.phase_deg < PHASE_MIN_DEG
    assert r.measured.gain_db < GAIN_MIN_DB
    assert r.model.gain_db < GAIN_MIN_DB


def test_injection_off_is_the_speed_loop() -> None:
    """With no excitation the broken loop gives the controller bit for bit the same outputs."""
    motor, encoder, T_s = MotorParams(), EncoderParams(), 1e-4
    outputs = []
    for wrap in (False, True):
        config = resolve(PRESETS["improved"], motor, encoder, T_s)
        loop = scheme_speed_loop(motor, config, T_s)
        ctrl = DriveController(
            motor,
            encoder,
            InverterParams(),
            config,
            T_s,
            outer_loop=InjectedLoop(loop, []) if wrap else loop,
            resolved=True,
        )
        ctrl.reset(Measurement(0.0, 0.0, 0), 10.0)
        run = [
            ctrl.step(Measurement(0.3 * math.sin(k), 0.1, 3 * k), Setpoint.speed(12.0))
            for k in range(200)
        ]
        outputs.append(run)
    assert outputs[0] == outputs[1]


def test_the_margins_key_has_the_documented_keys() -> None:
    """``drive bench control --json``'s ``margins`` over a one-cell grid: every key it has is
    documented in docs/json.md, and every documented one but the benchmark's cells is there
    (the command's own schema test runs with ``--no-margins``, for its CPU)."""
    grid = MarginGrid(("baseline",), (10_000.0,), (1.0,), (1.0,), (1.0,), (None,))
    found = paths({"margins": margins_json(grid)})
    keys = {k for k in documented("bench control")[0] if k.startswith("margins.")}
    assert {p for p in found if not any(covered(p, k) for k in keys)} == set()
    assert {k for k in keys if not any(covered(p, k) for p in found)} == {
        "margins.cells[].*",
        "margins.not_linear_at[].*",
    }


def test_no_margins_leaves_the_key_out() -> None:
    """``drive bench control --json --no-margins`` has no ``margins`` key."""
    res = CliRunner().invoke(
        app,
        [
            *("bench", "control", "--json", "-s", "speed_step", "--controller", "baseline"),
            *(
                "--in-process",
                "--no-modes",
                "--no-margins",
                "--no-limit-cycle-lowl",
                "--no-thermal",
            ),
        ],
    )
    assert res.exit_code == 0, res.output
    assert "margins" not in json.loads(res.stdout)
