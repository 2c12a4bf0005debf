"""The tuning rules and the tuning file: gains against independent computations, bad input."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from cli.main import app
from drive.control import (
    PRESETS,
    RPM_PER_RAD_S,
    AdrcSpeedController,
    Bandwidths,
    DeadbeatCurrentController,
    DelayMode,
    EncoderParams,
    MotorParams,
    PiSpeedController,
    Setpoint,
    TuningError,
    min_rate_hz,
    resolve,
)
from drive.files import TuningFileError, load_motor_file, parse_tuning, with_overrides
from sim_backend.experiments import run_cell

T_S = 1e-4
EXAMPLES = Path(__file__).parent.parent / "examples" / "motors"
MOTORS = sorted(EXAMPLES.glob("*.toml"))


def current_step(motor: MotorParams, plant: MotorParams, alpha_c: float, n: int) -> np.ndarray:
    """i_q after a 1 A step of the reference, on an R-L plant (exact zero-order hold, as the
    rule-based current loop models it) with one period of delay."""
    ctrl = DeadbeatCurrentController(motor, DelayMode.TWO_STEP, T_S, bandwidth=alpha_c)
    ctrl.reset(0.0, 0.0)
    i = 0.0
    u_now = 0.0
    out = np.empty(n)
    for k in range(n):
        out[k] = i
        cmd = ctrl.compute(0.0, i, 0.0, 0.0, 1.0)
        ctrl.update(cmd, cmd.u_d, cmd.u_q)
        a = math.exp(-plant.R * T_S / plant.L_q)
        i = a * i + -math.expm1(-plant.R * T_S / plant.L_q) / plant.R * u_now
        u_now = cmd.u_q
    return out


def test_the_current_rule_bandwidth_is_recovered_from_a_step_response() -> None:
    cfg = resolve(PRESETS["baseline"], MotorParams(), EncoderParams(), T_S)
    alpha_c = cfg.current.bandwidth
    assert alpha_c == pytest.approx(0.3 / T_S)
    i = current_step(MotorParams(), MotorParams(), alpha_c, 40)
    e = 1.0 - i[3:]
    ratio = e[1:] / e[:-1]
    np.testing.assert_allclose(-np.log(ratio) / T_S, alpha_c, rtol=1e-9)


@pytest.mark.parametrize("r", [0.25, 2.0, 4.0])
def test_current_error_poles_under_an_inductance_mismatch(r: float) -> None:
    # z^2 + (g - 1) z + g (r - 1) = 0 with R negligible (docs/tuning.md).
    model = MotorParams(R=1e-9)
    plant = MotorParams(R=1e-9, L_d=model.L_d / r, L_q=model.L_q / r)
    alpha_c = 0.3 / T_S
    g = 1.0 - math.exp(-alpha_c * T_S)
    e = 1.0 - current_step(model, plant, alpha_c, 60)[2:]
    # The error obeys e(k+2) + (g - 1) e(k+1) + g (r - 1) e(k) = 0 for k >= 1.
    np.testing.assert_allclose(
        e[3:] + (g - 1.0) * e[2:-1] + g * (r - 1.0) * e[1:-2], 0.0, atol=1e-9
    )
    roots = np.roots([1.0, g - 1.0, g * (r - 1.0)])
    assert max(abs(roots)) < 1.0  # the rule's g keeps 0.25x-4x stable


def test_pi_rule_places_a_double_pole_at_alpha_s() -> None:
    m = MotorParams()
    cfg = resolve(PRESETS["baseline"], m, EncoderParams(), T_S)
    alpha_s = cfg.rule.speed
    # J w' = k_t (k_p e + k_i int e) with gains in A per rad/s: s^2 + k_t k_p / J s + k_t k_i / J.
    k_p = cfg.pi.kp * RPM_PER_RAD_S
    k_i = cfg.pi.ki * RPM_PER_RAD_S
    poles = np.roots([1.0, m.k_t * k_p / m.J, m.k_t * k_i / m.J])
    np.testing.assert_allclose(poles, [-alpha_s, -alpha_s], rtol=1e-6)
    assert cfg.pi.kr == pytest.approx(0.5 * cfg.pi.kp)


def electromechanical_damping(m: MotorParams, T_s: float) -> float:
    """Damping ratio of the roots of L J s^2 + R_v J s + k_t k_e, R_v the rule's current-loop
    stiffness g / b (an independent computation of the coupling rule's figure)."""
    g = 1.0 - math.exp(-0.3)
    b = (1.0 - math.exp(-m.R * T_s / m.L_q)) / m.R
    root = np.roots([m.L_q * m.J, g / b * m.J, m.k_t * m.p * m.psi_f])[0]
    return float(-root.real / abs(root))


@pytest.mark.parametrize("path", MOTORS, ids=lambda p: p.stem)
def test_every_example_motor_gets_gains_at_every_rate_it_resolves(path: Path) -> None:
    mf = load_motor_file(path)
    i_max = 20.0  # the presets' default current limit
    q = 2.0 * math.pi / mf.encoder.counts_per_rev
    speeds = []
    for rate in (1000.0, 2000.0, 4000.0, 10_000.0):
        if rate < min_rate_hz(mf.motor):
            with pytest.raises(TuningError, match=f"at least {math.ceil(min_rate_hz(mf.motor))}"):
                resolve(PRESETS["improved"], mf.motor, mf.encoder, 1.0 / rate)
            continue
        if electromechanical_damping(mf.motor, 1.0 / rate) < 0.3:
            with pytest.raises(TuningError, match="cannot damp the motor's electromechanical"):
                resolve(PRESETS["improved"], mf.motor, mf.encoder, 1.0 / rate)
            continue
        cfg = resolve(PRESETS["improved"], mf.motor, mf.encoder, 1.0 / rate)
        bw = cfg.rule
        assert bw.speed < bw.current / 4 and bw.eso <= 0.75 * bw.estimator
        assert bw.estimator <= 0.5 * rate
        # The noise budget: one count through the estimator and the proportional gain.
        assert 2.0 * bw.speed * mf.motor.J / mf.motor.k_t * bw.estimator * q <= 0.05 * i_max * (
            1.0 + 1e-9
        )
        speeds.append(bw.speed)
    # A faster rate never slows the speed loop down (the estimator does not take the budget).
    assert speeds == sorted(speeds)


def test_the_coupling_refusal_names_the_rate_that_damps_the_mode() -> None:
    mf = load_motor_file(EXAMPLES / "outrunner_24v_14pp.toml")
    with pytest.raises(TuningError) as exc:
        resolve(PRESETS["baseline"], mf.motor, mf.encoder, 1.0 / 4000.0)
    msg = str(exc.value)
    assert "\n" not in msg and "damping ratio of 0.22" in msg
    rate = int(msg.rsplit("at least ", 1)[1].split()[0])
    assert electromechanical_damping(mf.motor, 1.0 / rate) >= 0.3
    assert electromechanical_damping(mf.motor, 1.0 / (rate - 2)) < 0.3
    resolve(PRESETS["baseline"], mf.motor, mf.encoder, 1.0 / rate)


def test_a_bandwidth_above_what_the_rate_supports_is_refused() -> None:
    cfg = PRESETS["improved"]
    bad = type(cfg)(scheme=cfg.scheme, rule=Bandwidths(current=2.0 / T_S))
    with pytest.raises(TuningError, match="current = 20000 rad/s exceeds"):
        resolve(bad, MotorParams(), EncoderParams(), T_S)
    cfg = resolve(
        type(cfg)(scheme=cfg.scheme, rule=Bandwidths(eso=1500.0)),
        MotorParams(),
        EncoderParams(),
        T_S,
    )
    assert cfg.adrc.w0 == 1500.0


def test_tuning_file_and_options() -> None:
    bw = parse_tuning("[tuning]\nspeed = 200\neso = 1000.0\n")
    assert bw == Bandwidths(speed=200.0, eso=1000.0)
    assert with_overrides(bw, ["eso=1500"]) == Bandwidths(speed=200.0, eso=1500.0)
    for text, message in [
        ("[tuning]\nfoo = 1\n", "unknown bandwidth 'foo'"),
        ("[tuning]\nspeed = 'fast'\n", "speed is not a number"),
        ("[tuning]\nspeed = -1\n", "speed must be a positive"),
        ("[motor]\nR = 1\n", "no \\[tuning\\] table"),
        ("[tuning\n", "tuning file"),
    ]:
        with pytest.raises(TuningFileError, match=message):
            parse_tuning(text)
    with pytest.raises(TuningFileError, match="expected NAME=RAD_S"):
        with_overrides(bw, ["speed"])


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--bandwidth", "current=50000"], "exceeds what a 10000 Hz rate supports"),
        (["--bandwidth", "foo=3"], "unknown bandwidth"),
        (["--i-max", "-3"], "--i-max: must be positive"),
        (["--i-max", "1e9"], "--i-max: must lie in 0.001..10000 A"),
        (["--controller", "improved_paper", "--bandwidth", "eso=300"], "rule-based presets"),
        (
            ["--motor", str(MOTORS[-1]), "--rate", "1000"],
            "does not resolve the motor's electrical time constant",
        ),
        (
            ["--motor", str(EXAMPLES / "outrunner_24v_14pp.toml"), "--rate", "4000"],
            "cannot damp the motor's electromechanical mode",
        ),
    ],
)
def test_drive_run_refuses_bad_tuning_with_one_line_and_exit_2(
    args: list[str], message: str
) -> None:
    result = CliRunner().invoke(app, ["run", "--speed", "300", "--duration", "0.01", *args])
    assert result.exit_code == 2
    assert message in result.stderr
    assert "running" not in result.stderr  # refused before anything started


def test_matrix_smoke_one_cell_runs_and_one_is_refused() -> None:
    # The whole matrix is a benchmark (`drive bench control --matrix`); one cell of each kind.
    by_name = {p.stem: p for p in MOTORS}
    table1 = load_motor_file(by_name["paper_table1"])
    cell = run_cell("paper_table1", table1, 10_000.0, "improved", PRESETS["improved"])
    assert cell.refused is None and cell.faults == () and cell.stable
    assert cell.dip_true_rpm > 0.0
    servo = load_motor_file(by_name["servo_48v_7pp"])
    refused = run_cell("servo_48v_7pp", servo, 1000.0, "baseline", PRESETS["baseline"])
    assert refused.refused is not None and "at least 1867 Hz" in refused.refused
    paper = run_cell("servo_48v_7pp", servo, 10_000.0, "baseline_paper", PRESETS["baseline_paper"])
    assert paper.refused is not None and "printed gains are for Table 1" in paper.refused


def speed_step(
    cfg_name: str, motor: MotorParams, encoder: EncoderParams, w_ref: float, tau: float, n: int
) -> np.ndarray:
    """Speed of a rigid rotor (no friction, ideal current loop, exact speed) under a preset's speed
    controller as the rules tune it: a reference step of ``w_ref`` or a load step of ``tau``."""
    cfg = resolve(PRESETS[cfg_name], motor, encoder, T_S)
    ctrl: PiSpeedController | AdrcSpeedController
    if cfg_name == "baseline":
        ctrl = PiSpeedController(motor, cfg.pi, cfg.limits, T_S)
    else:
        ctrl = AdrcSpeedController(motor, cfg.adrc, cfg.limits, T_S)
    ctrl.reset(0.0)
    w = 0.0
    out = np.empty(n)
    for k in range(n):
        out[k] = w
        cmd = ctrl.compute(Setpoint.speed(w_ref), 0.0, w)
        ctrl.update(Setpoint.speed(w_ref), 0.0, w, cmd, cmd.i_q_ref, cmd.i_q_ref)
        w += T_S * (motor.k_t * cmd.i_q_ref - tau) / motor.J
    return out


@pytest.mark.parametrize("preset", ["baseline", "improved"])
@pytest.mark.parametrize("motor_name", ["paper_table1", "industrial_600v_2pp"])
def test_the_speed_rule_bandwidth_is_recovered_from_a_step_response(
    preset: str, motor_name: str
) -> None:
    # Both schemes answer a reference step as alpha_s / (s + alpha_s): the 2DOF PI (double
    # pole at alpha_s, reference through k_r) and eq. 8 with an exact b0.
    mf = load_motor_file(EXAMPLES / f"{motor_name}.toml")
    alpha_s = resolve(PRESETS[preset], mf.motor, mf.encoder, T_S).rule.speed
    n = round(4.0 / alpha_s / T_S)
    w = speed_step(preset, mf.motor, mf.encoder, 1.0, 0.0, n)
    t = np.arange(n) * T_S
    fit = (t > 0.3 / alpha_s) & (t < 3.0 / alpha_s)
    slope = np.polyfit(t[fit], np.log(1.0 - w[fit]), 1)[0]
    assert -slope == pytest.approx(alpha_s, rel=0.03)


def test_the_pi_rule_load_response_peaks_at_one_over_alpha_s() -> None:
    # Double pole at -alpha_s: the speed answers a load step with t exp(-alpha_s t), whose
    # largest deviation is at t = 1 / alpha_s.
    motor = MotorParams()
    alpha_s = resolve(PRESETS["baseline"], motor, EncoderParams(), T_S).rule.speed
    w = speed_step("baseline", motor, EncoderParams(), 0.0, 1.0, round(5.0 / alpha_s / T_S))
    assert np.argmin(w) * T_S == pytest.approx(1.0 / alpha_s, rel=0.03)
