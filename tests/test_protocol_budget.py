"""Bus budget: frame lengths, the design's rate limits, and refusal of what cannot fit."""

from __future__ import annotations

import pytest

from can_protocol import budget
from can_protocol.budget import BusBudgetError, BusTraffic


def test_classic_frame_bits() -> None:
    assert budget.classic_frame_bits(8, worst_case_stuffing=False) == 111
    assert budget.classic_frame_bits(8) == 135
    assert budget.classic_frame_bits(0) == 47 + 8  # floor(33 / 4) = 8 stuff bits
    with pytest.raises(ValueError):
        budget.classic_frame_bits(9)


def test_fd_frame_bits() -> None:
    bits = budget.fd_frame_bits(8)
    # nominal: 17 arbitration + 4 stuff + 13 tail; data: ESI, DLC, 64, 17 stuff, 4 + 17 + 6 CRC
    assert (bits.nominal, bits.data) == (34, 113)
    assert budget.fd_frame_bits(8, worst_case_stuffing=False) == budget.FrameBits(30, 96)
    assert budget.fd_frame_bits(64).data > budget.fd_frame_bits(16).data + 8 * 48  # CRC-21
    with pytest.raises(ValueError):
        budget.fd_frame_bits(9)


def test_design_rate_limits_at_full_load() -> None:
    classic = BusTraffic(0.0, 1_000_000, status_hz=0.0, heartbeat_hz=0.0, ecu_info=False)
    assert budget.max_control_rate_hz(classic, 100.0) == pytest.approx(1e6 / 270)  # ~3.7 kHz
    fd = BusTraffic(
        0.0,
        1_000_000,
        fd=True,
        data_bitrate=5_000_000,
        status_hz=0.0,
        heartbeat_hz=0.0,
        ecu_info=False,
    )
    assert budget.max_control_rate_hz(fd, 100.0) == pytest.approx(8834, abs=1)  # ~8.8 kHz


def test_load_is_linear_and_consistent_with_max_rate() -> None:
    traffic = BusTraffic(2000.0, 1_000_000, telemetry_frames_per_s=500.0)
    load = budget.bus_load_percent(traffic)
    # Status and HostHeartbeat (8 bytes since protocol version 2) at 100 Hz; Identity, Limits
    # and Encoder at 1 Hz, Diagnostics at 10 Hz: 13 frames/s of 135 bits.
    expected = 100 * (2000 * 270e-6 + 100 * 135e-6 + 100 * 135e-6 + 500 * 135e-6 + 13 * 135e-6)
    assert load == pytest.approx(expected)
    best = budget.max_control_rate_hz(traffic, 80.0)
    at_best = BusTraffic(best, 1_000_000, telemetry_frames_per_s=500.0)
    assert budget.bus_load_percent(at_best) == pytest.approx(80.0)


def test_secoc_adds_its_freshness_sync_at_the_status_rate() -> None:
    plain = BusTraffic(2000.0, 1_000_000)
    secured = BusTraffic(2000.0, 1_000_000, authenticated=True)
    extra = budget.bus_load_percent(secured) - budget.bus_load_percent(plain)
    assert extra == pytest.approx(100 * 100 * 135e-6)  # one FreshnessSync per Status


def test_two_nodes_halve_the_rate() -> None:
    quiet = {"status_hz": 0, "heartbeat_hz": 0, "ecu_info": False}
    one = budget.max_control_rate_hz(BusTraffic(0.0, **quiet), 100.0)  # type: ignore[arg-type]
    two = budget.max_control_rate_hz(BusTraffic(0.0, nodes=2, **quiet), 100.0)  # type: ignore[arg-type]
    assert two == pytest.approx(one / 2)


def test_check_refuses_with_numbers() -> None:
    traffic = BusTraffic(10_000.0, 1_000_000)
    with pytest.raises(BusBudgetError) as info:
        budget.check_bus_budget(traffic)
    err = info.value
    assert err.load_percent > 80.0
    assert err.max_rate_hz == pytest.approx(budget.max_control_rate_hz(traffic))
    message = str(err)
    assert "10000 Hz" in message and "80 % limit" in message
    assert f"{int(err.max_rate_hz)} Hz" in message
    assert "\n" not in message


def test_check_accepts_what_fits() -> None:
    load = budget.check_bus_budget(BusTraffic(2000.0, 1_000_000))
    assert 0 < load <= 80.0


def test_background_alone_over_limit_gives_zero_rate() -> None:
    traffic = BusTraffic(0.0, 125_000, telemetry_frames_per_s=1000.0)
    assert budget.max_control_rate_hz(traffic, 80.0) == 0.0


def test_invalid_traffic_is_refused() -> None:
    with pytest.raises(ValueError):
        BusTraffic(-1.0)
    with pytest.raises(ValueError):
        BusTraffic(100.0, bitrate=0)
    with pytest.raises(ValueError):
        BusTraffic(100.0, nodes=0)


@pytest.mark.parametrize("decimation", [0, 10, 1])
def test_the_suggested_rate_is_independent_of_the_rate_asked_and_fits(decimation: int) -> None:
    """The suggestion of ``drive run``'s refusal (telemetry every ``decimation`` periods: its
    frames per second follow the rate) is one rate whatever the rate asked, the load there is
    the limit, and it is accepted while one hertz more is refused."""
    from cli.busopts import check_budget_or_fail
    from cli.exitcodes import exit_code_of
    from drive.runtime import BusConfig

    per_period = 4.0 / decimation if decimation else 0.0
    # By hand: 80 % less the fixed-rate frames (Status, HostHeartbeat at 100 Hz, 13 frames/s of
    # announcements, 135 bits each) over a period's Feedback, VoltageCommand and telemetry.
    by_hand = (0.8 - 213 * 135e-6) / (270e-6 + per_period * 135e-6)
    suggestions = set()
    for asked in (3_000.0, 10_000.0, 40_000.0):
        traffic = BusTraffic(asked, 1_000_000, telemetry_frames_per_period=per_period)
        with pytest.raises(BusBudgetError) as info:
            budget.check_bus_budget(traffic)
        best = info.value.max_rate_hz
        suggestions.add(round(best, 6))
        at_best = BusTraffic(best, 1_000_000, telemetry_frames_per_period=per_period)
        assert budget.bus_load_percent(at_best) == pytest.approx(80.0)
        assert f"fits is {int(best)} Hz" in str(info.value)
    assert len(suggestions) == 1
    best = suggestions.pop()
    assert best == pytest.approx(by_hand)

    def fps(rate_hz: float) -> float:  # telemetry frames per second as drive run gives them
        return 4.0 * rate_hz / decimation if decimation else 0.0

    on = BusConfig("socketcan", "can0", 1_000_000)
    load = check_budget_or_fail(on, float(int(best)), fps(int(best)))
    assert load is not None and load <= 80.0
    with pytest.raises(BusBudgetError) as refused:
        check_budget_or_fail(on, float(int(best) + 1), fps(int(best) + 1))
    assert exit_code_of(refused.value) == 2
