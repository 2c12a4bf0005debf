"""Real time with the default options: the busy-wait window measured at start on each side,
and the terminal summary's deadline lines, across two processes."""

from __future__ import annotations

import re

import pytest

from drive.runtime.realtime import (
    ECU_SPIN_SHARE,
    FIFO_SPIN_SHARE,
    HOST_SPIN_SHARE,
    SPIN_MARGIN,
    SPIN_MIN_S,
    default_spin_s,
    wakeup_lateness_s,
)
from tests.udp import run_against_sim

PERIOD_S = 1.0 / 2000.0
CHOSEN = re.compile(r"spin (\d+) us \(auto: wake-up lateness p90 (\d+) us\)")


def test_the_default_spin_follows_the_lateness_within_the_period() -> None:
    assert default_spin_s(PERIOD_S, 0.0, HOST_SPIN_SHARE) == SPIN_MIN_S
    assert default_spin_s(PERIOD_S, 60e-6, HOST_SPIN_SHARE) == pytest.approx(SPIN_MARGIN * 60e-6)
    # A machine that wakes up later than a third of the period: the host polls all the time,
    # the ECU for half of each period.
    assert default_spin_s(PERIOD_S, 400e-6, HOST_SPIN_SHARE) == PERIOD_S
    assert default_spin_s(PERIOD_S, 400e-6, ECU_SPIN_SHARE) == 0.5 * PERIOD_S
    assert wakeup_lateness_s(waits=5) >= 0.0


def _chosen(text: str) -> tuple[float, float]:
    found = CHOSEN.search(re.sub(r"\s+", " ", text))
    assert found is not None, text
    return int(found[1]) * 1e-6, int(found[2]) * 1e-6


def test_realtime_at_2_khz_with_default_options_chooses_the_spin_and_reports_deadlines() -> None:
    host, _, sim_err = run_against_sim(
        ["--realtime", "--rate", "2000"], ["--rate", "2000", "--speed", "300", "--duration", "1"]
    )
    # Completed or not is the machine's load (the misses are counted, not asserted); the run
    # itself went through and said what it chose and what it missed.
    assert host.returncode in (0, 3), host.stderr
    # Under SCHED_FIFO (granted here as root) the host's spin leaves half the period free.
    host_share = FIFO_SPIN_SHARE if "SCHED_FIFO" in host.stderr else HOST_SPIN_SHARE
    for text, share in ((host.stderr, host_share), (sim_err, ECU_SPIN_SHARE)):
        spin, late = _chosen(text)
        assert spin == pytest.approx(default_spin_s(PERIOD_S, late, share), abs=2.5e-6)
    lines = host.stdout.splitlines()
    for key in ("missed_deadlines", "late_commands"):
        assert any(re.fullmatch(rf"\s*{key}: \d+", line) for line in lines), host.stdout
