"""`drive commission` in one process: the CommissionNode against a simulated ECU in lockstep.

The simulated motors are far from Table 1 (R, L, psi_f, J off by 20-70 %, B off too, the
encoder offset about a radian, the rotor not at the encoder's zero) with the default sensor
noise; the node sees only the frames. Checked: the accuracy targets of the issue, the limits
(on the plant's true currents, speed and applied voltage, not only on what the host saw), the
ways a run stops early (each with the power stage off), the CLI, and the round trip: the paper's
scenarios run with the motor file found come out close to runs with the true parameters.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import can
import pytest
from typer.testing import CliRunner

from can_protocol import PROTOCOL_VERSION, Fault, HostState, Identity, State, Transmitter
from cli.main import app
from drive.commission import (
    CommissionConfig,
    CommissionLimits,
    CommissionNode,
    Findings,
    PeriodInput,
    Step,
)
from drive.commission.fit import line_fit, mechanical_fit, oscillation_fit, step_time_constant
from drive.control import (
    PRESETS,
    TABLE_1,
    DriveController,
    EncoderParams,
    InverterParams,
    MotorParams,
    RatedLimits,
    ThermalParams,
    rad_s_to_rpm,
    speed_setpoints,
)
from drive.files import MotorFile, format_motor_file, load_motor_file, save_motor_file
from drive.host import HostConfig, HostNode
from drive.runtime import Lockstep, unique_virtual_channel
from sim_backend.dyno import DynoNode
from sim_backend.ecu import EcuConfig, EcuNode
from sim_backend.experiments import (
    BAND_RPM,
    PAPER_SCENARIOS,
    BenchConfig,
    Scenario,
    TruthRecorder,
    commission_simulated,
    make_bench,
    matrix_scenario,
)

TARGETS = {"R": 0.02, "L": 0.03, "psi_f": 0.02, "J": 0.05, "B": 0.25}
"""Largest relative error of each parameter (the issue's targets)."""
OFFSET_TOL = 0.02
"""Largest encoder offset error, rad."""

FAR_UP = MotorFile(
    TABLE_1.scaled(R=1.45, L=0.6, psi_f=1.3, J=1.7, B=1.5), EncoderParams(offset=1.0)
)
EXAMPLES = Path(__file__).resolve().parents[1] / "examples" / "motors"
DEAD_TIME = InverterParams(t_dead=2e-6)


def example(
    name: str, offset: float, counts: int, p: int | None = None, **scale: float
) -> MotorFile:
    """An example motor with its parameters moved off the file's, an offset and an encoder."""
    mf = load_motor_file(EXAMPLES / f"{name}.toml")
    motor = mf.motor.scaled(**scale)
    if p is not None:
        motor = replace(motor, p=p)
    enc = EncoderParams(counts_per_rev=counts, offset=offset)
    return replace(mf, motor=motor, encoder=enc, inverter=replace(mf.inverter, t_dead=2e-6))


FAR_DOWN = MotorFile(
    TABLE_1.scaled(R=0.7, L=1.6, psi_f=0.75, J=0.6, B=0.6), EncoderParams(offset=-1.2)
)


@dataclass
class Run:
    node: CommissionNode
    ecu: EcuNode
    rec: TruthRecorder
    true: MotorFile
    extra: dict[str, Any] = field(default_factory=dict)


def commission(
    true: MotorFile,
    *,
    limits: CommissionLimits | None = None,
    pole_pairs: int | None = None,
    theta_m0: float = 0.35,
    w_m0: float = 0.0,
    seed: int = 1,
    node: CommissionNode | None = None,
    stop_after: int | None = None,
    on_period: Any = None,
    rate: float = 10_000.0,
    inverter: InverterParams | None = None,
) -> Run:
    """Commission a simulated motor in lockstep; ``stop_after`` ECU periods aborts the run."""
    cfg = CommissionConfig(
        pole_pairs=pole_pairs or true.motor.p,
        counts_per_rev=true.encoder.counts_per_rev,
        limits=limits or CommissionLimits(),
        T_s=1.0 / rate,
    )
    node = node or CommissionNode(cfg)

    def each_round(ecu: EcuNode, node: CommissionNode, send: Any) -> None:
        if on_period is not None:
            on_period(ecu, node)
        if stop_after is not None and ecu.k >= stop_after and node.error is None:
            send(node.abort())  # as the CLI does on Ctrl-C: the request goes out at once

    sim = commission_simulated(
        node,
        true,
        inverter=inverter,
        theta_m0=theta_m0,
        w_m0=w_m0,
        seed=seed,
        on_period=each_round,
    )
    return Run(sim.node, sim.ecu, sim.truth, true)


def errors(run: Run) -> dict[str, float]:
    """Relative errors of the parameters and the offset error (rad)."""
    r = run.node.result
    assert r is not None, run.node.error
    m = run.true.motor
    return {
        "R": r.R / m.R - 1.0,
        "L": r.L / m.L - 1.0,
        "psi_f": r.psi_f / m.psi_f - 1.0,
        "J": r.J / m.J - 1.0,
        "B": r.B / m.B - 1.0,
        "offset": math.remainder(r.encoder_offset - run.true.encoder.offset, 2.0 * math.pi),
    }


def assert_on_target(run: Run) -> None:
    err = errors(run)
    for name, tol in TARGETS.items():
        assert abs(err[name]) < tol, f"{name} off by {100 * err[name]:+.2f} %: {err}"
    assert abs(err["offset"]) < OFFSET_TOL, err
    r = run.node.result
    assert r is not None
    assert abs(r.p_measured - run.true.motor.p) < 0.05


def assert_power_off(run: Run) -> None:
    assert run.node.done
    assert run.ecu.state in (State.SWITCH_ON_DISABLED, State.FAULT)
    assert not run.ecu.power_stage_on


def assert_within(run: Run, limits: CommissionLimits) -> None:
    # The plant's truth, sampled at every frame: nothing the host could hide.
    assert run.rec.i_max <= limits.i_max, run.rec.i_max
    assert run.rec.w_max <= limits.speed_max, rad_s_to_rpm(run.rec.w_max)
    assert run.rec.u_max <= limits.u_max + 1e-9, run.rec.u_max
    st = run.node.stats
    assert st.i_max <= limits.i_max
    assert st.speed_max_rpm <= limits.speed_max_rpm
    assert st.u_max <= limits.u_max + 1e-9


@pytest.fixture(scope="module")
def far_run() -> Run:
    """FAR_UP commissioned once for the module (FAR_DOWN is the CLI test's motor)."""
    return commission(FAR_UP, theta_m0=0.35)


# -- accuracy -------------------------------------------------------------------------------


def test_far_motor_is_identified_within_the_targets(far_run: Run) -> None:
    assert far_run.node.error is None
    assert_on_target(far_run)
    assert_power_off(far_run)
    assert far_run.ecu.state is State.SWITCH_ON_DISABLED
    assert far_run.ecu.fault.name == "NONE"
    # The rotor was brought to rest before the power stage went off.
    assert abs(far_run.ecu.bench.plant.state.w_m) < 0.5


def test_progress_walks_every_step_in_order(far_run: Run) -> None:
    node = far_run.node
    assert node.progress[0] == node.progress[1] == len(node.plan)
    titles = [line.split(":")[0] for line in node.log]
    assert len(titles) == len(node.plan)
    assert "psi_f" in node.log[5] and "J " in node.log[6]


def test_default_limits_are_never_exceeded(far_run: Run) -> None:
    assert_within(far_run, CommissionLimits())
    # ... and the tests did come near them: the references use most of the room.
    assert far_run.rec.i_max > 0.7 * CommissionLimits().i_max


def test_tight_limits_are_never_exceeded_and_the_targets_still_met() -> None:
    limits = CommissionLimits(i_max=3.0, speed_max_rpm=600.0, u_max=40.0)
    run = commission(FAR_UP, limits=limits, theta_m0=1.0, seed=4)
    assert_within(run, limits)
    assert_on_target(run)
    # 40 V is below the back-EMF at half of 600 r/min (+ margin): the test speed drops.
    r = run.node.result
    assert r is not None
    assert r.notes["test_speed_rpm"] < 300.0
    assert run.node.stats.u_max > 0.6 * limits.u_max


def test_same_frames_same_findings() -> None:
    # Through alignment, R, L and into the rotation: the same frames give the same numbers.
    a = commission(FAR_UP, theta_m0=1.5, stop_after=11000)
    b = commission(FAR_UP, theta_m0=1.5, stop_after=11000)
    fa, fb = a.node.findings, b.node.findings
    assert fa.L is not None
    assert (fa.R, fa.L, fa.offsets, fa.notes) == (fb.R, fb.L, fb.offsets, fb.notes)
    assert a.node.log == b.node.log


# -- the ways out -------------------------------------------------------------------------


def test_wrong_pole_pairs_stop_with_the_power_stage_off() -> None:
    run = commission(FAR_UP, pole_pairs=3)
    assert run.node.result is None
    assert run.node.error is not None
    assert "pole pairs, not 3" in run.node.error
    assert "4.00" in run.node.error
    assert "the pole pairs given are likely wrong (the encoder fits 4)" in run.node.error
    assert_power_off(run)


def test_wrong_counts_per_turn_name_the_count_that_fits() -> None:
    """7 pole pairs and an encoder of 16384 counts given as 8192: 3.5 pole pairs seen, so the
    counts are what is wrong, and 16384 is what fits."""
    true = example("servo_48v_7pp", 0.3, 16384)
    given = CommissionConfig(pole_pairs=7, counts_per_rev=8192, limits=CommissionLimits())
    run = commission(true, node=CommissionNode(given))
    assert run.node.error is not None
    assert "3.50 pole pairs, not 7" in run.node.error
    assert "counts per turn given (8192) are likely wrong: 16384 counts a turn" in run.node.error
    assert_power_off(run)


def test_a_turning_rotor_is_refused_before_the_power_stage_goes_on() -> None:
    run = commission(FAR_UP, w_m0=10.0)
    assert run.node.error is not None
    assert "rotor turns" in run.node.error
    assert run.node.stats.enabled_periods == 0
    assert_power_off(run)


@pytest.mark.parametrize("ecu_rate", [1000.0, 10_000.0])
def test_an_ecu_at_another_rate_fails_the_run_before_the_power_stage_is_on(
    ecu_rate: float,
) -> None:
    """Against a 1 kHz ECU a 10 kHz commissioning ended in HOST_HEARTBEAT_LOST (its
    heartbeats counted in the wrong periods), with the ECU's rate nowhere in the message."""
    node = CommissionNode(CommissionConfig(T_s=1e-4))
    ecu = Transmitter(1)
    node.on_frame(*ecu.encode(Identity(PROTOCOL_VERSION, 20, 1.0 / ecu_rate, 0.05)), 0.0)
    if ecu_rate == 10_000.0:
        assert node.error is None and node.state is HostState.HANDSHAKE
    else:
        assert node.error is not None and node.state is HostState.FAULT
        assert "the ECU runs at 1000 Hz, this commissioning at 10000 Hz" in node.error


def test_abort_switches_the_power_stage_off() -> None:
    run = commission(FAR_UP, stop_after=3000)
    assert run.node.error == "interrupted"
    assert run.node.result is None
    assert_power_off(run)
    assert run.ecu.k <= 3002  # off at the next period


def test_a_voltage_limit_too_low_for_the_current_is_a_clear_error() -> None:
    run = commission(FAR_UP, limits=CommissionLimits(u_max=1.0))
    assert run.node.error is not None
    assert "raise the voltage limit" in run.node.error
    assert run.rec.u_max <= 1.0
    assert_power_off(run)


def test_an_ecu_fault_stops_the_run() -> None:
    def overvoltage(ecu: EcuNode, node: CommissionNode) -> None:
        if ecu.k == 5000:
            ecu.set_u_dc(800.0)

    run = commission(FAR_UP, on_period=overvoltage)
    assert run.node.error == "the ECU reports OVERVOLTAGE"
    assert_power_off(run)


HOLD_S = 0.02


class HoldThenFound(Step):
    """A stand-in for the plan: 2 V on the alpha axis for ``HOLD_S`` (a current flows), then
    the true parameters as its findings, so that the run goes on to switch off."""

    name = "hold"
    title = "hold"

    def update(self, inp: PeriodInput) -> tuple[float, float]:
        self.n += 1
        if self.n >= self.periods(HOLD_S):
            m, f = FAR_UP.motor, self.f
            f.R, f.L, f.psi_f, f.J, f.B = m.R, m.L_d, m.psi_f, m.J, m.B
            f.offset, f.p_measured = FAR_UP.encoder.offset, float(m.p)
            self.done = True
        return 2.0, 0.0


def test_an_ecu_fault_while_switching_off_ends_the_run_with_the_power_stage_off() -> None:
    node = CommissionNode(CommissionConfig(), plan=[("hold", HoldThenFound)])
    last = node.config.periods(HOLD_S)
    at_fault: list[State] = []
    last_k = [0]

    def overvoltage_at_the_stop(ecu: EcuNode, node: CommissionNode, send: Any) -> None:
        last_k[0] = ecu.k
        # The DC link goes out of range for the ECU's next sample, whose Feedback ends the last
        # step: the host asks for DISABLE_VOLTAGE, then hears of the fault in the Status after.
        if node.stats.enabled_periods == last - 1 and not at_fault:
            at_fault.append(ecu.state)
            ecu.set_u_dc(800.0)

    # Bounded, so that a stop that never ends fails here instead of hanging.
    sim = commission_simulated(
        node, FAR_UP, on_period=overvoltage_at_the_stop, done=lambda: node.done or last_k[0] > 2000
    )
    assert at_fault == [State.OPERATION_ENABLED]  # the drive faulted before it was off
    assert node.done and node.state is HostState.FAULT
    assert node.error == "the ECU reports OVERVOLTAGE while switching off"
    assert node.result is None
    assert (sim.ecu.state, sim.ecu.fault) == (State.FAULT, Fault.OVERVOLTAGE)  # left latched
    assert sim.ecu.k < 500
    # The plant's truth: a current flowed while the step ran, and none flows now.
    assert sim.truth.i_max > 0.1
    plant = sim.ecu.bench.plant.state
    assert sim.ecu.u_ab_applied is None and (plant.i_alpha, plant.i_beta) == (0.0, 0.0)


class Runaway(Step):
    """A broken step: asks for 1 kV forever."""

    name = "runaway"
    title = "runaway"

    def update(self, inp: PeriodInput) -> tuple[float, float]:
        self.n += 1
        return 1000.0, 0.0


def test_every_command_is_clipped_and_overcurrent_stops_the_run() -> None:
    limits = CommissionLimits(u_max=20.0)
    node = CommissionNode(CommissionConfig(limits=limits), plan=[("runaway", Runaway)])
    run = commission(FAR_UP, node=node)
    assert node.stats.u_max == pytest.approx(limits.u_max)
    assert run.rec.u_max <= limits.u_max + 1e-9
    assert node.error is not None
    assert "beyond the limit of 5 A" in node.error
    assert_power_off(run)


def test_limits_and_config_are_checked() -> None:
    with pytest.raises(ValueError, match="i_max"):
        CommissionLimits(i_max=0.0)
    with pytest.raises(ValueError, match="u_max"):
        CommissionLimits(u_max=float("nan"))
    with pytest.raises(ValueError, match="pole_pairs"):
        CommissionConfig(pole_pairs=0)
    with pytest.raises(ValueError, match="counts_per_rev"):
        CommissionConfig(counts_per_rev=10)


# -- the fits on plain numbers -------------------------------------------------------------


def test_line_fit_slope_ignores_the_offset() -> None:
    slope, intercept = line_fit([1.0, 2.0, 3.0, 4.0], [3.7, 6.5, 9.3, 12.1])
    assert slope == pytest.approx(2.8)
    assert intercept == pytest.approx(0.9)
    with pytest.raises(ValueError):
        line_fit([1.0, 1.0], [2.0, 3.0])


@pytest.mark.parametrize("tau_periods", [0.8, 1.0, 30.0])
def test_step_time_constant_is_exact_on_a_sampled_exponential(tau_periods: float) -> None:
    # Exact at any ratio of tau to T_s; the area under the samples is 9 % off at tau = T_s.
    T_s = 1e-3
    tau = tau_periods * T_s
    i = [2.0 - 1.5 * math.exp(-k * T_s / tau) for k in range(2000)]  # i[0]: the old state
    assert step_time_constant(i, 0.5, 2.0, T_s) == pytest.approx(tau, rel=1e-9)
    assert step_time_constant([0.5, 2.0, 2.0], 0.5, 2.0, T_s) == 0.0  # settled in a period


def test_mechanical_fit_recovers_j_and_b_of_an_exact_record() -> None:
    J, B, k_t, T_s = 0.004, 0.01, 1.1, 1e-4
    theta, iq, w, th = [], [], 0.0, 0.0
    for k in range(8000):
        i = 3.0 if k < 1500 else 0.0
        theta.append(th)
        iq.append(i)
        # Exact constant-torque step of J dw/dt = k_t i - B w over one period.
        w_inf = k_t * i / B
        a = math.exp(-B / J * T_s)
        th += w_inf * T_s + (w - w_inf) * J / B * (1.0 - a)
        w = w_inf + (w - w_inf) * a
    J_hat, B_hat = mechanical_fit(theta, iq, T_s, k_t)
    assert J_hat == pytest.approx(J, rel=1e-3)
    assert B_hat == pytest.approx(B, rel=1e-3)


def test_mechanical_fit_with_a_known_inertia_fits_b_on_a_coast_down_alone() -> None:
    # A coast-down at zero current fixes only B/J: with J given, B follows.
    J, B, T_s = 3e-5, 2e-5, 1e-3
    t = [k * T_s for k in range(1500)]
    theta = [30.0 * J / B * (1.0 - math.exp(-B / J * x)) for x in t]
    J_hat, B_hat = mechanical_fit(theta, [0.0] * len(t), T_s, 0.1, J=J)
    assert J_hat == J
    assert B_hat == pytest.approx(B, rel=1e-3)


@pytest.mark.parametrize(("J", "B", "rate"), [(2.8e-5, 2e-5, 1000.0), (0.035, 0.024, 10000.0)])
def test_oscillation_fit_recovers_j_under_a_drifting_speed(J: float, B: float, rate: float) -> None:
    # Reference: J w' + B w = k_t i integrated by scipy (independent of the fit's algebra), a
    # sinusoidal current on a mean speed that decays (a transient no polynomial follows).
    from scipy.integrate import solve_ivp

    k_t, T_s, w_o, amp = 0.11, 1.0 / rate, 2.0 * math.pi * 25.0, 0.4

    def rhs(t: float, y: list[float]) -> list[float]:
        i = 0.02 + amp * math.sin(w_o * t)
        # The drift: 8 times the speed's swing, decaying with 0.1 s.
        return [y[1], (k_t * (i - 0.5 * amp * math.exp(-t / 0.1)) - B * y[1]) / J]

    t = [k * T_s for k in range(round(0.4 / T_s))]
    sol = solve_ivp(rhs, (0.0, t[-1]), [0.0, 30.0], t_eval=t, rtol=1e-10, atol=1e-12)
    i_q = [0.02 + amp * math.sin(w_o * x) for x in t]
    J_hat, _ = oscillation_fit(list(sol.y[0]), i_q, T_s, w_o, k_t)
    assert J_hat == pytest.approx(J, rel=0.005)


def test_oscillation_fit_corrects_for_the_current_between_the_samples() -> None:
    # The 48 V servo at 1 kHz, driven by a sinusoidal q voltage held over each period (as the
    # inertia step does): L/R 1.7 ms and J R / (k_e k_t) 1.2 ms, so the current changes
    # shape between the samples. Reference: the q-axis equations integrated by scipy period
    # by period (independent of the fit's discrete model).
    from scipy.integrate import solve_ivp

    R, L, k_e, J, B = 0.336, 5.6e-4, 0.0732, 2.8e-5, 2e-5
    k_t, T_s, w_o = 1.5 * k_e, 1e-3, 2.0 * math.pi * 25.0
    u0, amp = 2.0, 0.3
    w0 = k_t * u0 / (R * B + k_e * k_t)
    y = [B * w0 / k_t, w0, 0.0]
    theta, i_q = [], []
    for k in range(400):
        theta.append(y[2])
        i_q.append(y[0])
        u = u0 + amp * math.sin(w_o * (k + 0.5) * T_s)

        def rhs(t: float, x: list[float], u: float = u) -> list[float]:
            return [(u - R * x[0] - k_e * x[1]) / L, (k_t * x[0] - B * x[1]) / J, x[1]]

        y = list(solve_ivp(rhs, (0.0, T_s), y, rtol=1e-10, atol=1e-12).y[:, -1])
    J_plain, _ = oscillation_fit(theta, i_q, T_s, w_o, k_t)
    J_hat, _ = oscillation_fit(theta, i_q, T_s, w_o, k_t, (R, L, k_e))
    assert abs(J_plain / J - 1.0) > 0.02  # the bias the correction is there for
    assert J_hat == pytest.approx(J, rel=0.003)


def test_findings_refuse_a_value_not_measured_yet() -> None:
    from drive.commission import CommissionError

    f = Findings(CommissionConfig())
    with pytest.raises(CommissionError, match="offset"):
        f.theta_e(100)


# -- the command line ----------------------------------------------------------------------


def test_cli_embedded_writes_the_motor_file_and_the_json(tmp_path: Path) -> None:
    true = tmp_path / "true.toml"
    save_motor_file(true, FAR_DOWN)
    out = tmp_path / "found.toml"
    out.write_text("previous\n")  # replaced whole, atomically
    res = CliRunner().invoke(
        app,
        [
            "commission",
            "--sim-motor",
            str(true),
            "--out",
            str(out),
            "--json",
            "--rate",
            "2500",
            "--max-current",
            "3",
        ],
    )
    assert res.exit_code == 0, res.output
    summary = json.loads(res.stdout)
    keys = {"R_ohm", "L_h", "psi_f_wb", "J_kgm2", "B_nms", "encoder_offset_rad", "motor_file"}
    assert keys <= summary.keys()
    assert summary["motor_file"] == str(out)
    found = load_motor_file(out)
    # The JSON keeps full precision, the file what is read (6 digits, offsets to 1e-6 rad).
    assert pytest.approx(summary["R_ohm"], rel=5e-6) == found.motor.R
    assert abs(found.encoder.offset - summary["encoder_offset_rad"]) <= 5e-7
    m = FAR_DOWN.motor
    got = {"R": found.motor.R, "L": found.motor.L, "psi_f": found.motor.psi_f}
    got |= {"J": found.motor.J, "B": found.motor.B}
    for name, tol in TARGETS.items():
        assert abs(got[name] / getattr(m, name) - 1) < tol, (name, got, m)
    offset_error = math.remainder(found.encoder.offset - FAR_DOWN.encoder.offset, 2 * math.pi)
    assert abs(offset_error) < OFFSET_TOL
    assert found.motor.p == 4
    assert summary["final_state"] == "SWITCH_ON_DISABLED"
    assert summary["seen"]["i_max_a"] <= summary["limits"]["i_max_a"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["found.toml", "true.toml"]
    assert found.inverter.u_dc == pytest.approx(540.0, abs=0.1)  # the DC link from Status
    # What commissioning was limited to, and no dead time it never measured.
    assert found.limits == RatedLimits(i_max=3.0, speed_max_rpm=CommissionLimits().speed_max_rpm)
    text = out.read_text()
    assert "t_dead =" not in text and "t_dead: not measured" in text
    refused = CliRunner().invoke(app, ["run", "--motor", str(out), "--i-max", "20"])
    assert refused.exit_code == 2 and "[limits] i_max (3 A)" in refused.output


def test_cli_out_is_checked_before_anything_is_energised(tmp_path: Path) -> None:
    for out, words in (
        (tmp_path, "is a directory"),
        (tmp_path / "missing" / "found.toml", "does not exist"),
    ):
        res = CliRunner().invoke(app, ["commission", "--out", str(out)])
        assert res.exit_code == 2, res.output
        lines = [line for line in res.output.splitlines() if line.strip()]
        assert len(lines) == 1 and lines[0].startswith("error: --out"), res.output
        assert words in lines[0]
        assert "commissioning on" not in res.output  # nothing started


def test_atomic_write_keeps_the_previous_file_on_any_failure(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import os

    from cli.common import atomic_write_text

    path = tmp_path / "motor.toml"
    atomic_write_text(path, "first\n")
    assert path.read_text() == "first\n"

    def broken_replace(src: str, dst: str) -> None:
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(os, "replace", broken_replace)
    with pytest.raises(OSError):
        atomic_write_text(path, "second\n")
    assert path.read_text() == "first\n"
    assert [p.name for p in tmp_path.iterdir()] == ["motor.toml"]  # no temporary file left


def test_cli_wrong_pole_pairs_is_one_line_and_exit_2(tmp_path: Path) -> None:
    out = tmp_path / "found.toml"
    res = CliRunner().invoke(app, ["commission", "--pole-pairs", "2", "--out", str(out)])
    assert res.exit_code == 2
    errors_ = [line for line in res.output.splitlines() if line.startswith("error:")]
    assert len(errors_) == 1
    assert "pole pairs, not 2" in errors_[0]
    assert "power stage is off" in errors_[0]
    assert not out.exists()


@pytest.mark.parametrize("counts", ["0", "63", "1048577", "99999999"])
def test_cli_refuses_encoder_counts_the_protocol_cannot_carry_before_energising(
    tmp_path: Path, counts: str
) -> None:
    out = tmp_path / "found.toml"
    res = CliRunner().invoke(app, ["commission", "--counts-per-rev", counts, "--out", str(out)])
    assert res.exit_code == 2
    errors_ = [line for line in res.output.splitlines() if line.startswith("error:")]
    assert errors_ == [f"error: counts_per_rev must be a whole number in 64..1048576, got {counts}"]
    assert "R by DC injection" not in res.output  # nothing was energised
    assert not out.exists()


@pytest.mark.parametrize("rate", ["1000", "1500"])
def test_cli_refuses_a_rate_too_low_for_the_expected_motor_before_energising(
    tmp_path: Path, rate: str
) -> None:
    # The outrunner's datasheet L/R is 1 ms: drive run's resolve rule (T_s <= L/(2 R)) needs
    # 2 kHz; 1.5 kHz would let the voltage steps find L, but not drive run use it. The refusal
    # comes before any bus or simulator is started (the embedded one would run).
    out = tmp_path / "found.toml"
    expected = EXAMPLES / "outrunner_24v_14pp.toml"
    args = ["commission", "--expect-motor", str(expected), "--pole-pairs", "14"]
    res = CliRunner().invoke(app, [*args, "--rate", rate, "--out", str(out)])
    assert res.exit_code == 2, res.output
    errors_ = [line for line in res.output.splitlines() if line.startswith("error:")]
    assert errors_ == [
        f"error: --expect-motor {expected}: a control rate of {rate} Hz does not resolve the"
        " motor's electrical time constant L/R = 1 ms: the rules need T_s <= L/(2 R), a rate of"
        " at least 2000 Hz; nothing was energised"
    ]
    assert "commissioning on" not in res.output  # the run never began
    assert not out.exists()


def test_cli_refuses_bad_limits(tmp_path: Path) -> None:
    res = CliRunner().invoke(app, ["commission", "--max-current", "-1", "--out", str(tmp_path)])
    assert res.exit_code == 2
    assert "i_max must be a positive" in res.output


# -- the round trip ------------------------------------------------------------------------


def run_scenario(sc: Scenario, model: MotorFile, true: MotorFile) -> dict[str, Any]:
    """A paper scenario with the controller built from ``model`` on a plant that is ``true``.

    ``drive run``'s embedded ECU simulates the motor file it is given, so it cannot show a
    model error; this is the same wiring (``sim_backend.experiments.bus_run``) with plant and model
    apart.
    """
    T_s = 1e-4
    bench = BenchConfig(T_s=T_s, inverter=true.inverter, encoder=true.encoder)
    mb = make_bench(sc, true.motor, bench)
    ecu_config = EcuConfig.sized_for(
        true.inverter, true.limits, lockstep=True, hold_speed_while_disabled=True
    )
    ecu = EcuNode(mb, ecu_config)
    # The drive's data that commissioning does not measure (dead time, ratings) are the user's.
    inverter = replace(model.inverter, t_dead=true.inverter.t_dead)
    ctrl = DriveController(model.motor, model.encoder, inverter, PRESETS["improved"], T_s)
    host = HostNode(ctrl, speed_setpoints(sc.speed_ref_rpm.value), sc.duration, HostConfig(T_s=T_s))
    dyno = DynoNode(sc.tau_load.value, T_s, 1)
    channel = unique_virtual_channel("roundtrip")
    buses = [
        can.Bus(interface="virtual", channel=channel, preserve_timestamps=True) for _ in range(3)
    ]
    try:
        sched = Lockstep(
            buses, [ecu, host, dyno], timestamp=lambda: ecu.t, node_clock=lambda: ecu.t
        )
        sched.start([ecu.start(0.0), [], dyno.start()])
        sched.run(lambda: host.done)
    finally:
        for b in buses:
            b.shutdown()
    assert host.report.faults == [], host.report.faults
    assert host.recorder is not None
    return sc.evaluate(host.recorder.build())


ROUND_TRIP_TOLERANCE = {
    # Absolute tolerances for metrics of a few r/min and tens of ms; speed deviations are
    # also allowed 5 % of their size (``_tolerance``), for drives whose response is large.
    "overshoot_rpm": 1.0,
    # Settling to +-2 r/min is the first time the speed stays in a band that the response's
    # ripple grazes: with the true file alone, sensor-noise seeds 0-3 give 42.5, 29.8, 29.9
    # and 30.0 ms on the 3-pole-pair cell. A tolerance under that spread would judge the seed.
    "settling_s": 0.015,
    "dip_rpm": 1.0,
    "rise_rpm": 1.0,
    "recovery_s": 0.01,
    "id_pp_a": 0.3,
}


def motor_scenarios(true: MotorFile) -> tuple[Scenario, Scenario]:
    """The paper's speed step and the motor's own load step (``drive bench control
    --matrix``'s: a quarter of its peak torque at a tenth of its top speed; the paper's 5 N m
    is beyond a small motor's torque)."""
    return PAPER_SCENARIOS["speed_step"], matrix_scenario(true)


def assert_round_trip(
    found: MotorFile, true: MotorFile, scenarios: tuple[Scenario, ...] | None = None
) -> dict[str, dict[str, Any]]:
    """Speed step and load step (the paper's by default) with the found file close to the same
    runs with the truth."""
    out: dict[str, dict[str, Any]] = {}
    paper = (PAPER_SCENARIOS["speed_step"], PAPER_SCENARIOS["load_step"])
    for sc in scenarios or paper:
        name = sc.name
        with_true = run_scenario(sc, true, true)
        with_found = run_scenario(sc, found, true)
        out[name] = {"true": with_true, "found": with_found}
        for key, tol in ROUND_TRIP_TOLERANCE.items():
            if key in with_true:
                a, b = with_true[key], with_found[key]
                assert a is not None and math.isfinite(a), (name, key, with_true)
                if key == "settling_s" and _near_band(with_true, with_found):
                    # An overshoot at the edge of the +-2 r/min band: 0.5 r/min more or less
                    # moves the settling time by the length of a ripple (servo at 2 kHz:
                    # 1.74 -> 2.22 r/min took it from 0.018 to 0.26 s, while putting back any
                    # one of J, psi_f, R or L, each within 1 %, put it back). The overshoot is
                    # compared; the settling must still exist.
                    assert math.isfinite(b), (name, key, with_true, with_found)
                    continue
                assert abs(b - a) <= _tolerance(key, tol, a), (name, key, with_true, with_found)
    return out


def _tolerance(key: str, absolute: float, value: float) -> float:
    """The round trip's tolerance: absolute, or for a speed deviation 5 % of its size when
    that is larger (the 48 V servo's 200 r/min step overshoots by about 100 r/min under the
    rule-based preset: 1 r/min would ask the identified file for 1 %), and for the recovery
    20 % of it: after a motor's own load step (an 85 r/min dip on the servo at 2 kHz) the
    recovery into the +-2 r/min band ends on the slow tail of the response, where a fraction
    of a r/min moves it by milliseconds (69.1 ms with the true file, 81.4 ms with the one
    found, for dips of 85.48 and 85.68 r/min)."""
    if key.endswith("_rpm"):
        return max(absolute, 0.05 * abs(value))
    if key == "recovery_s":
        return max(absolute, 0.2 * abs(value))
    return absolute


def _near_band(a: dict[str, Any], b: dict[str, Any]) -> bool:
    """Either run's speed-step overshoot within 0.5 r/min of the settling band."""
    return any(abs(x["overshoot_rpm"] - BAND_RPM) < 0.5 for x in (a, b))


def test_round_trip_found_file_runs_the_paper_scenarios_like_the_truth(
    far_run: Run, tmp_path: Path
) -> None:
    r = far_run.node.result
    assert r is not None
    path = tmp_path / "found.toml"
    save_motor_file(path, r.motor_file())
    found = load_motor_file(path)
    assert format_motor_file(found) == format_motor_file(r.motor_file())
    assert_round_trip(found, far_run.true)


def test_round_trip_check_can_fail_on_a_wrong_model() -> None:
    # The comparison is not vacuous: a model with J off by 60 % is caught.
    wrong = MotorFile(
        MotorParams(**{**vars(FAR_UP.motor), "J": FAR_UP.motor.J * 0.4}), FAR_UP.encoder
    )
    with pytest.raises(AssertionError):
        assert_round_trip(wrong, FAR_UP)


def test_ctrl_c_switches_the_power_stage_off_before_exit(tmp_path: Path) -> None:
    import os
    import selectors
    import signal
    import subprocess
    import sys

    root = Path(__file__).resolve().parents[1]
    env = {**os.environ, "PYTHONPATH": str(root), "PYTHONUNBUFFERED": "1"}
    out = tmp_path / "found.toml"
    proc = subprocess.Popen(
        [sys.executable, "-m", "cli.main", "commission", "--out", str(out)],
        cwd=root,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        bufsize=0,
    )
    try:
        assert proc.stderr is not None
        sel = selectors.DefaultSelector()
        sel.register(proc.stderr, selectors.EVENT_READ)
        seen = b""
        try:
            while b"R by DC injection" not in seen:  # the power stage is on by then
                assert sel.select(30.0), seen
                chunk = os.read(proc.stderr.fileno(), 4096)
                assert chunk, seen
                seen += chunk
        finally:
            sel.close()
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    text = (seen + err).decode()
    assert proc.returncode == 130, text
    assert "interrupted: DISABLE_VOLTAGE sent; the ECU reports SWITCH_ON_DISABLED" in text, text
    assert "Traceback" not in text
    assert not out.exists()


# -- any motor, at the rates of a classic CAN bus --------------------------------------------

CELLS = {
    # The failure: 3 pole pairs, 8192 counts, offset -2.1 rad (the stop never settled).
    "3pp_8192_-2.1rad_2kHz": (
        example("paper_table1", -2.1, 8192, p=3, R=1.2, L=0.8, psi_f=1.1, J=1.3, B=0.8),
        2000.0,
        CommissionLimits(i_max=5.0, speed_max_rpm=1000.0),
    ),
    "servo_7pp_2kHz": (
        example("servo_48v_7pp", 2.6, 4096, R=0.8, L=1.25, psi_f=1.1, J=0.8, B=1.3),
        2000.0,
        CommissionLimits(i_max=12.0, speed_max_rpm=1000.0),
    ),
    "industrial_2pp_2^20_2.5kHz": (
        example("industrial_600v_2pp", -0.7, 1 << 20, R=0.85, L=1.2, psi_f=1.1, J=0.7, B=1.2),
        2500.0,
        CommissionLimits(i_max=3.0, speed_max_rpm=1000.0),
    ),
}


@pytest.fixture(scope="module", params=list(CELLS))
def cell_run(request: pytest.FixtureRequest) -> tuple[Run, CommissionLimits]:
    true, rate, limits = CELLS[request.param]
    return commission(true, limits=limits, rate=rate, theta_m0=0.8), limits


def test_any_motor_at_a_classic_can_rate_meets_the_targets(
    cell_run: tuple[Run, CommissionLimits],
) -> None:
    run, _ = cell_run
    assert run.node.error is None, run.node.log
    assert_on_target(run)
    assert_power_off(run)


def test_any_motor_stays_within_the_limits_in_the_plant(
    cell_run: tuple[Run, CommissionLimits],
) -> None:
    run, limits = cell_run
    assert_within(run, limits)


def test_reported_speed_is_the_true_one(cell_run: tuple[Run, CommissionLimits]) -> None:
    run, _ = cell_run
    true_peak = rad_s_to_rpm(run.rec.w_max)
    assert run.node.stats.speed_max_rpm == pytest.approx(true_peak, rel=0.02)
    r = run.node.result
    assert r is not None
    # The back-EMF test speed, from the counts, against the plant's speed then (held).
    assert r.notes["test_speed_rpm"] <= true_peak * 1.02


def test_round_trip_of_any_motor_runs_like_its_true_file(
    cell_run: tuple[Run, CommissionLimits],
) -> None:
    run, _ = cell_run
    r = run.node.result
    assert r is not None
    out = assert_round_trip(r.motor_file(), run.true, motor_scenarios(run.true))
    # The load step is a real one for the motor: it moves the speed by more than the noise.
    assert out["matrix_load_step"]["true"]["dip_rpm"] > 2.0 * ROUND_TRIP_TOLERANCE["dip_rpm"]


def test_a_rate_too_low_for_the_time_constant_is_refused_naming_the_rate() -> None:
    # L/R = 0.43 ms: 1 kHz cannot resolve it.
    true = example("servo_48v_7pp", 0.3, 4096, L=0.4)
    limits = CommissionLimits(i_max=12.0, speed_max_rpm=1000.0)
    run = commission(true, limits=limits, rate=1000.0)
    assert run.node.error is not None
    assert "too short to be resolved at 1000 Hz; commission at" in run.node.error
    assert run.node.result is None
    assert_power_off(run)
    assert run.rec.i_max <= limits.i_max
    # The refusal comes at the first voltage step, before the rotor is turned on purpose.
    assert [line.split(":")[0] for line in run.node.log] == [
        "d-axis alignment",
        "R by DC injection",
        "stopped",
    ]


OUTRUNNER = example("outrunner_24v_14pp", 2.5, 4096, R=1.2, L=1.3, psi_f=0.9, J=1.4, B=0.8)
OUTRUNNER_LIMITS = CommissionLimits(i_max=10.0, speed_max_rpm=600.0)


@pytest.mark.parametrize("rate", [2000.0, 2500.0])
def test_a_light_low_inductance_motor_coasts_with_the_bridge_open_and_meets_the_targets(
    rate: float,
) -> None:
    # The 24 V outrunner (J R / (k_e k_t) = 0.29 ms, under a period): its friction current,
    # 1.7 mA, is far below the current sensors' noise, so the coast-down must carry no current
    # at all. The plant's currents are checked while the ECU reports the bridge open.
    true = OUTRUNNER
    limits = OUTRUNNER_LIMITS
    opened: list[float] = []

    def look(ecu: EcuNode, node: CommissionNode) -> None:
        if node.state is HostState.RUNNING and ecu.state is State.SWITCHED_ON:
            st = ecu.bench.plant.state
            opened.append(math.hypot(st.i_alpha, st.i_beta))

    run = commission(true, limits=limits, rate=rate, on_period=look)
    assert run.node.error is None, run.node.log
    assert_on_target(run)
    assert_within(run, limits)
    assert_power_off(run)
    r = run.node.result
    assert r is not None
    # Open for the whole record of the coast (its notes say how long), and without current.
    assert len(opened) * run.node.config.T_s >= r.notes["coast_s"]
    assert max(opened) == 0.0


def test_round_trip_of_the_outrunner_found_at_2_khz_runs_at_10_khz_like_its_true_file(
    tmp_path: Path,
) -> None:
    # drive run refuses the outrunner below 5.7 kHz (the coupling rule), so the file found at
    # the rate of a classic CAN bus (1 Mbit/s: 2.4-2.9 kHz at 80 % load) is run at 10 kHz,
    # read back from disk as drive run --motor reads it. The inverter is the file's own MOSFET
    # stage (0.3 us): with the 2 us of the cells above, the drive holds no steady speed on this
    # motor at no load at 10 kHz, with the true file too (a limit cycle, 140-278 r/min around
    # 200), and the load step's dip would time the cycle's phase, not the model.
    true = replace(
        OUTRUNNER, inverter=load_motor_file(EXAMPLES / "outrunner_24v_14pp.toml").inverter
    )
    run = commission(true, limits=OUTRUNNER_LIMITS, rate=2000.0)
    assert run.node.error is None, run.node.log
    assert_on_target(run)
    r = run.node.result
    assert r is not None
    path = tmp_path / "found.toml"
    save_motor_file(path, r.motor_file())
    out = assert_round_trip(load_motor_file(path), true, motor_scenarios(true))
    assert out["matrix_load_step"]["true"]["dip_rpm"] > 2.0 * ROUND_TRIP_TOLERANCE["dip_rpm"]


def test_cli_writes_the_ambient_it_measured_at_as_the_thermal_reference(tmp_path: Path) -> None:
    # The simulated motor sits at 45 C, 20 K above its file's reference: its R reads 7.9 % high,
    # and the file written refers R and psi_f to 45 C.
    network = ThermalParams(t_ambient_c=45.0, t_ref_c=25.0)
    heated = replace(FAR_DOWN, thermal=network)
    true = tmp_path / "true.toml"
    save_motor_file(true, heated)
    out = tmp_path / "found.toml"
    args = ["commission", "--sim-motor", str(true), "--out", str(out), "--rate", "2500"]
    res = CliRunner().invoke(app, [*args, "--max-current", "3"])
    assert res.exit_code == 0, res.output
    found = load_motor_file(out)
    assert found.thermal is not None
    assert (found.thermal.t_ref_c, found.thermal.t_ambient_c) == (45.0, 45.0)
    hot_R = network.resistance(FAR_DOWN.motor.R, 45.0)
    assert abs(found.motor.R / hot_R - 1.0) < TARGETS["R"]
    assert "measured at an ambient of 45 C" in out.read_text()
    refused = CliRunner().invoke(app, [*args, "--ambient-c", "150"])
    assert refused.exit_code == 2
    assert refused.output.count("\n") == 1 and "--ambient-c" in refused.output
