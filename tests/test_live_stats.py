"""The live run's timing figures: fixed memory, percentiles within the stated bound."""

from __future__ import annotations

import math
import pickle

import numpy as np
import pytest

from groundstation.live.stats import (
    QUANTILE_RELATIVE_ERROR,
    QUANTILE_ZERO_S,
    RECENT_TICKS,
    LiveStats,
    QuantileSketch,
    timing_summary,
    timing_text,
)

QS = (0.0, 1.0, 10.0, 25.0, 50.0, 90.0, 99.0, 99.9, 100.0)


def _bound(xs: np.ndarray, q: float) -> float:
    """The class's bound: a * ((1 - f)|x_lo| + f|x_hi|) + zero, with numpy's order statistics."""
    s = np.sort(xs)
    pos = (len(s) - 1) * q / 100.0
    lo = math.floor(pos)
    hi = min(lo + 1, len(s) - 1)
    f = pos - lo
    return QUANTILE_RELATIVE_ERROR * ((1 - f) * abs(s[lo]) + f * abs(s[hi])) + QUANTILE_ZERO_S


@pytest.mark.parametrize(
    "name",
    ["lognormal_latency", "uniform_ms", "signed_lateness", "with_zeros", "two_values", "tiny_n"],
)
def test_percentiles_are_within_the_stated_bound_of_numpy(name: str) -> None:
    rng = np.random.default_rng(7)
    xs = {
        "lognormal_latency": rng.lognormal(math.log(2e-3), 0.8, 20_000),
        "uniform_ms": rng.uniform(0.0, 5e-3, 20_000),
        "signed_lateness": rng.normal(0.0, 4e-3, 20_000),
        "with_zeros": np.concatenate([np.zeros(3000), rng.exponential(1e-3, 7000)]),
        "two_values": np.array([1e-3] * 500 + [0.5] * 500),
        "tiny_n": np.array([3e-3]),
    }[name]
    sketch = QuantileSketch()
    for x in xs:
        sketch.add(float(x))
    assert sketch.count == len(xs)
    assert sketch.min == float(xs.min()) and sketch.max == float(xs.max())
    for q in QS:
        est = sketch.percentile(q)
        assert est is not None
        exact = float(np.percentile(xs, q))
        # 1e-12: float rounding at a bucket's edge.
        assert abs(est - exact) <= _bound(xs, q) * (1 + 1e-9) + 1e-12, (q, est, exact)


def test_percentiles_of_one_sign_are_within_the_relative_bound() -> None:
    rng = np.random.default_rng(3)
    xs = rng.gamma(2.0, 1e-3, 50_000) + 1e-6
    sketch = QuantileSketch()
    for x in xs:
        sketch.add(float(x))
    for q in QS:
        est = sketch.percentile(q)
        exact = float(np.percentile(xs, q))
        assert est is not None
        assert abs(est - exact) <= QUANTILE_RELATIVE_ERROR * exact * (1 + 1e-9), q


def test_the_bound_is_not_loose_by_orders_of_magnitude() -> None:
    # Samples spread over many buckets: the error is of the order of the bound, not 0 (the
    # sketch does approximate) and not beyond it.
    xs = np.geomspace(1e-4, 1e-1, 10_001)
    sketch = QuantileSketch()
    for x in xs:
        sketch.add(float(x))
    rel = [abs(sketch.percentile(q) - np.percentile(xs, q)) / np.percentile(xs, q) for q in QS]  # type: ignore[operator]
    assert max(rel) <= QUANTILE_RELATIVE_ERROR * (1 + 1e-9)
    assert max(rel) > 0.1 * QUANTILE_RELATIVE_ERROR


def test_empty_non_finite_and_huge_samples() -> None:
    sketch = QuantileSketch()
    assert sketch.percentile(50) is None
    for x in (math.nan, math.inf, -math.inf):
        sketch.add(x)
    assert sketch.count == 0 and sketch.non_finite == 3 and sketch.percentile(99) is None
    sketch.add(1e300)
    sketch.add(-1e300)
    assert sketch.percentile(100) == 1e300 and sketch.percentile(0) == -1e300


def _size_bytes(stats: LiveStats) -> int:
    return len(pickle.dumps(stats))


def test_the_stats_do_not_grow_with_the_ticks() -> None:
    rng = np.random.default_rng(11)
    st = LiveStats(period_s=1 / 30)
    t = 0.0

    def run(n: int) -> None:
        nonlocal t
        for _ in range(n):
            t += 1 / 30 + float(rng.normal(0.0, 5e-4))
            st.tick_started(t, 1 / 30, t - float(rng.normal(0.0, 1e-3)))
            st.compute_s.add(float(rng.lognormal(math.log(1e-3), 0.5)))
            st.step_latency_s.add(float(rng.lognormal(math.log(2e-3), 0.5)))

    run(RECENT_TICKS + 100)
    size_early = _size_bytes(st)
    run(100_000)
    assert st.ticks == RECENT_TICKS + 100 + 100_000
    assert len(st.recent_tick_t_s) == RECENT_TICKS
    # Same buckets, same ring: the pickled size is the same to a few bytes (ints that widen).
    assert abs(_size_bytes(st) - size_early) < 64, (size_early, _size_bytes(st))
    s = timing_summary(st)
    assert s["ticks"] == st.ticks
    assert s["period_jitter_p50_s"] is not None and 0.0 < s["period_jitter_p50_s"] < 2e-3
    assert s["compute_median_s"] == pytest.approx(1e-3, rel=0.03)
    assert s["step_latency_p99_s"] == pytest.approx(2e-3 * math.exp(0.5 * 2.326), rel=0.05)


def test_jitter_skips_the_pair_across_a_rate_change_and_measures_the_rest() -> None:
    st = LiveStats(period_s=0.025)
    for t, p in ((0.0, 0.05), (0.052, 0.05), (0.1, 0.05), (0.137, 0.025), (0.163, 0.025)):
        st.tick_started(t, p, t)
    assert st.period_jitter_s.count == 3
    # |0.052 - 0.05|, |0.048 - 0.05|, |0.026 - 0.025| s
    assert st.period_jitter_s.max == pytest.approx(0.002, abs=1e-12)
    assert st.period_jitter_s.min == pytest.approx(0.001, abs=1e-12)
    assert list(st.recent_tick_t_s) == [0.0, 0.052, 0.1, 0.137, 0.163]


def test_the_service_rate_windows_hold_one_second_without_a_view() -> None:
    from groundstation.live.view_feed import RateWindow

    window = RateWindow()
    for i in range(100_000):  # 1 kHz for 100 s, no snapshot taken
        window.add(i * 1e-3)
    assert len(window) == 1001
    assert window.rate_hz(99.999) == 1001.0 and window.rate_hz(100.9985) == 1.0


def test_a_tick_done_after_the_next_deadline_is_late() -> None:
    """The deadline's own account: done more than a period after its deadline (whether or not
    the grid skipped one), not a tick started late that finished in time."""
    st = LiveStats()
    period = 1.0 / 120.0
    for deadline, done in ((0.0, 0.004), (1.0, 1.0 + 0.99 * period), (2.0, 2.0 + 1.01 * period)):
        st.tick_done(done, period, deadline)
    st.tick_done(3.0 + 2.5 * period, period, 3.0)
    assert st.late_ticks == 2
    assert timing_summary(st)["late_ticks"] == 2 and "late 2," in timing_text(st)
