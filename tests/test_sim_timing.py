"""The simulated ECU's latency histogram against the exact quantiles of the same values."""

from __future__ import annotations

import math

from hypothesis import given, settings
from hypothesis import strategies as st

from sim_backend.experiments.perf import percentile
from sim_backend.timing import Histogram


@settings(max_examples=60, deadline=None)
@given(
    values=st.lists(st.floats(0.0, 2_000.0), min_size=1, max_size=300),
    q=st.sampled_from([0.0, 0.5, 0.9, 0.99, 1.0]),
)
def test_a_quantile_lies_in_the_bin_of_the_exact_one(values: list[float], q: float) -> None:
    h = Histogram(width=5.0, top=1_000.0)
    for v in values:
        h.add(v)
    exact = percentile(sorted(values), q)
    assert h.count == len(values) and h.max == max(values)
    got = h.quantile(q)
    assert got <= h.max
    if exact < 1_000.0:  # below the top the upper edge of the exact value's bin, or the max
        assert got == min((math.floor(exact / 5.0) + 1) * 5.0, h.max)
    else:  # beyond the top every value shares the last bin
        assert got == h.max


def test_an_empty_histogram_has_no_quantile() -> None:
    assert math.isnan(Histogram().quantile(0.5))
