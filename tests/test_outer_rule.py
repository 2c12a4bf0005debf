"""The outer-loop rule of the drive placement (drive.control.rules, docs/control.md "The outer
loop at its own rate"): the host's outer loop designed for its own rate over the board's
current loop, bounded by the delay it sees, and refused where a bandwidth exceeds it."""

from __future__ import annotations

from dataclasses import replace

import pytest

from drive.control import (
    PRESETS,
    Bandwidths,
    BoardLoop,
    EncoderParams,
    MotorParams,
    TuningError,
    outer_delay,
    over_board,
    resolve,
)
from drive.control.rules import ESO_PER_DELAY, SPEED_MAX_PER_DELAY, SPEED_PER_DELAY

MOTOR = MotorParams()
ENCODER = EncoderParams()


def test_the_delay_is_the_board_s_lag_its_computation_and_the_setpoint_s_transport() -> None:
    board = BoardLoop(3000.0, 1e-4)
    assert outer_delay(board, 1e-3) == pytest.approx(1 / 3000 + 1.5e-4 + 1.5e-3)
    # A deadbeat board (no bandwidth) lags a period.
    assert outer_delay(BoardLoop(None, 1e-4), 1e-3) == pytest.approx(1e-4 + 1.5e-4 + 1.5e-3)


@pytest.mark.parametrize("rate_hz", [1000, 250, 100])
@pytest.mark.parametrize("controller", ["baseline", "improved"])
def test_rates_below_the_motor_s_electrical_rate_are_designed_over_the_board(
    controller: str, rate_hz: int
) -> None:
    cfg = PRESETS[controller]
    T_o = 1.0 / rate_hz
    if rate_hz < 673:
        # Without the board, the whole controller is checked at T_o: Table 1's motor needs 673 Hz.
        with pytest.raises(TuningError, match="at least 673 Hz"):
            resolve(cfg, MOTOR, ENCODER, T_o)
    outer = over_board(cfg, MOTOR, ENCODER, 1e-4)
    assert outer.board is not None and outer.board.bandwidth == pytest.approx(3000.0)
    bw = resolve(outer, MOTOR, ENCODER, T_o).rule
    assert bw is not None and bw.speed is not None and bw.eso is not None
    T_d = outer_delay(outer.board, T_o)
    assert bw.speed * T_d <= SPEED_PER_DELAY + 1e-12
    assert bw.eso * T_d <= ESO_PER_DELAY + 1e-12
    # The estimator's rate limit binds at these rates, a little below the delay's: 83, 21, 8.3.
    assert bw.speed == pytest.approx(0.5 / T_o / 6.0)


def test_a_bandwidth_beyond_the_delay_s_ceiling_is_refused_with_one_line() -> None:
    outer = over_board(
        replace(PRESETS["improved"], rule=Bandwidths(speed=100.0)), MOTOR, ENCODER, 1e-4
    )
    with pytest.raises(TuningError) as e:
        resolve(outer, MOTOR, ENCODER, 1e-2)
    T_d = outer_delay(BoardLoop(3000.0, 1e-4), 1e-2)
    assert str(e.value) == (
        "tuning speed = 100 rad/s exceeds what a current loop of 3000 rad/s and a 100 Hz outer"
        f" loop's delay of 15.5 ms supports: at most {SPEED_MAX_PER_DELAY / T_d:.4g}"
    )
