"""Current sensors, encoder and the bench's determinism."""

from __future__ import annotations

import math
import random
import statistics

import pytest
from hypothesis import given
from hypothesis import strategies as st

from drive.control import TABLE_1, EncoderParams, InverterParams, clarke, wrap_angle
from sim_backend.bench import MotorBench, Sample
from sim_backend.plant import PlantState
from sim_backend.sensors import CurrentSensor, CurrentSensorParams, Encoder

TWO_PI = 2.0 * math.pi


def test_quantisation_is_mid_tread_and_saturates() -> None:
    params = CurrentSensorParams(full_scale=50.0, bits=12, noise_rms=0.0)
    sensor = CurrentSensor(params, random.Random(0))
    lsb = 100.0 / 4096.0
    assert params.lsb == pytest.approx(lsb)
    assert sensor.sample(0.0, 0.004) == (0.0, 0.0)
    for x in [0.013, -7.31, 14.3, 49.9]:
        a, b = sensor.sample(x, -x)
        assert abs(a - x) <= 0.5 * lsb
        assert abs(b + x) <= 0.5 * lsb
        assert a / lsb == pytest.approx(round(a / lsb), abs=1e-9)  # on the ADC grid
    assert sensor.sample(80.0, -80.0) == (2047 * lsb, -2048 * lsb)


def test_ideal_sensor_passes_the_current_through() -> None:
    sensor = CurrentSensor(CurrentSensorParams.ideal(), random.Random(0))
    assert sensor.sample(3.14159, -2.71828) == (3.14159, -2.71828)
    assert sensor.sample(70.0, -70.0) == (50.0, -50.0)


def test_noise_and_offset_statistics_with_a_fixed_seed() -> None:
    params = CurrentSensorParams(noise_rms=0.2, offset_a=0.3, offset_b=-0.1)
    sensor = CurrentSensor(params, random.Random(1234))
    samples = [sensor.sample(5.0, -2.0) for _ in range(20000)]
    a = [s[0] for s in samples]
    b = [s[1] for s in samples]
    # Standard error of the mean 0.2 / sqrt(20000) = 1.4e-3 A; quantisation adds lsb^2/12 to
    # the variance (0.7 % of 0.2^2).
    assert statistics.fmean(a) == pytest.approx(5.3, abs=6e-3)
    assert statistics.fmean(b) == pytest.approx(-2.1, abs=6e-3)
    expected_sd = math.sqrt(0.2**2 + params.lsb**2 / 12.0)
    assert statistics.stdev(a) == pytest.approx(expected_sd, rel=0.03)
    assert statistics.stdev(b) == pytest.approx(expected_sd, rel=0.03)
    # The two channels are independent.
    assert abs(statistics.correlation(a, b)) < 0.03


def test_rejects_bad_sensor_parameters() -> None:
    for kwargs in [{"full_scale": 0.0}, {"bits": 0}, {"bits": 2.5}, {"noise_rms": -1.0}]:
        with pytest.raises(ValueError):
            CurrentSensorParams(**kwargs)  # type: ignore[arg-type]


@given(
    theta_m=st.floats(0.0, TWO_PI, exclude_max=True),
    offset=st.floats(-10.0, 10.0),
    p=st.integers(1, 8),
    cpr=st.sampled_from([64, 1000, 4096, 16384, 1 << 20]),
)
def test_encoder_round_trip_with_offset(theta_m: float, offset: float, p: int, cpr: int) -> None:
    params = EncoderParams(counts_per_rev=cpr, offset=offset)
    count = Encoder(params, p).count(theta_m)
    assert isinstance(count, int)
    assert 0 <= count < cpr
    # Truncation: the recovered electrical angle is behind the true one by less than one count.
    lag = wrap_angle(p * theta_m - params.theta_e(count, p))
    assert -1e-9 <= lag < p * TWO_PI / cpr + 1e-9


def test_encoder_counts_up_with_the_angle_from_the_offset() -> None:
    enc = Encoder(EncoderParams(counts_per_rev=1000, offset=0.8), p=4)
    zero = 0.8 / 4  # mechanical angle of count 0
    assert enc.count(zero + 1e-9) == 0
    assert enc.count(zero - 1e-9) == 999
    assert enc.count(zero + TWO_PI * 0.2505) == 250


def test_encoder_glitches() -> None:
    enc = Encoder(EncoderParams(counts_per_rev=1000), p=4)
    theta = TWO_PI * 0.1005
    assert enc.count(theta) == 100
    enc.glitch(-150)
    assert enc.count(theta) == 950  # one reading off, wrapped
    assert enc.count(theta) == 100
    enc.glitch(7, persistent=True)
    assert [enc.count(theta), enc.count(theta)] == [107, 107]
    enc.clear_glitches()
    assert enc.count(theta) == 100


def run_bench(seed: int, periods: int = 300) -> list[Sample]:
    bench = MotorBench(
        TABLE_1, inverter=InverterParams(t_dead=2e-6), seed=seed, state=PlantState(w_m=50.0)
    )
    out = []
    for k in range(periods):
        out.append(bench.sample())
        bench.step((40.0 * math.cos(k * 0.02), 40.0 * math.sin(k * 0.02)), 1.0, 1e-4)
    return out


def test_bench_is_deterministic_from_its_seed() -> None:
    a, b, c = run_bench(7), run_bench(7), run_bench(8)
    assert a == b
    assert a != c
    # Only the noise differs with the seed: the encoder follows the same plant.
    assert [s.encoder_count for s in a] == [s.encoder_count for s in c]


def test_bench_samples_the_present_instant_and_returns_the_applied_voltage() -> None:
    state = PlantState(i_alpha=4.0, i_beta=-3.0, w_m=20.0, theta_m=1.0)
    bench = MotorBench(TABLE_1, sensors=CurrentSensorParams.ideal(), state=state)
    s = bench.sample()
    assert clarke(s.i_a, s.i_b) == pytest.approx((4.0, -3.0))
    assert s.encoder_count == Encoder(EncoderParams(), TABLE_1.p).count(1.0)
    assert bench.t == 0.0
    applied = bench.step((1000.0, 0.0), 0.0, 1e-4)
    assert applied == pytest.approx((360.0, 0.0))  # hexagon vertex of 540 V
    assert bench.t == pytest.approx(1e-4)
    assert bench.k == 1
    assert bench.plant.state.i_alpha != 4.0


def test_bench_set_motor() -> None:
    bench = MotorBench(TABLE_1)
    bench.set_motor(TABLE_1.scaled(L=2.0))
    assert bench.motor.L_d == pytest.approx(2.0 * TABLE_1.L_d)
    assert bench.plant.motor is bench.motor
    with pytest.raises(ValueError, match="pole pairs"):
        bench.set_motor(TABLE_1.__class__(p=2))
