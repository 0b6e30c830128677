"""Timing figures of a live run and the bad-input counters it reports."""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from typing import Any

import numpy as np

BAD_LINK_COUNTERS = (
    "bad_data",
    "truncated_datagrams",
    "unknown_messages",
    "foreign_address",
    "other_system",
    "other_vehicle",
    "other_component",
    "wrongly_targeted",
    "socket_errors",
    "callback_errors",
    "unmatched_acks",
)
"""Link counters that count bad input (reported as ``bad_input`` events when they grow)."""

BAD_MOCAP_COUNTERS = (
    "malformed",
    "non_finite",
    "bad_quaternion",
    "duplicate",
    "out_of_order",
    "stale",
    "future",
    "jump",
    "out_of_range",
    "callback_errors",
)
"""Mocap gate counters that count rejected poses (``callback_errors``: exceptions in the zenoh
callback, each a pose lost)."""


QUANTILE_RELATIVE_ERROR = 0.005
"""Bound of :class:`QuantileSketch`'s percentiles: within this fraction of numpy's exact
(linearly interpolated) percentile of the same samples, for samples of one sign (plus
:data:`QUANTILE_ZERO_S` absolute)."""

QUANTILE_ZERO_S = 1e-9
"""Magnitude below which a sample counts as 0 in :class:`QuantileSketch`, s."""

QUANTILE_MAX_S = 1e6
"""Magnitude from which samples share the last bucket of :class:`QuantileSketch`, valued as the
exact maximum (minimum for negative samples), s."""

RECENT_TICKS = 2048
"""Tick starts kept in :attr:`LiveStats.recent_tick_t_s` (the last minute at 30 Hz)."""


class QuantileSketch:
    """Count, minimum, maximum and percentiles of a stream in fixed memory.

    Samples go to logarithmic buckets (one set for each sign, one for |x| <
    :data:`QUANTILE_ZERO_S`) of ratio ``gamma = (1 + a) / (1 - a)`` with ``a`` =
    :data:`QUANTILE_RELATIVE_ERROR`, as DDSketch (Masson et al., VLDB 2019) does; each bucket's
    value (``2 gamma^i / (gamma + 1)``) is within ``a`` relative of every sample in it. A
    percentile interpolates the values of the two order statistics numpy's linear method
    interpolates, so it is within ``a * ((1 - f) |x_lo| + f |x_hi|) + QUANTILE_ZERO_S`` of numpy's
    (``a`` relative for samples of one sign). Memory: 2 x ~3,500 counts, whatever the samples.
    Non-finite samples are counted (``non_finite``) and left out."""

    def __init__(self) -> None:
        a = QUANTILE_RELATIVE_ERROR
        self._gamma = (1.0 + a) / (1.0 - a)
        self._log_gamma = math.log(self._gamma)
        self._i0 = self._index(QUANTILE_ZERO_S)
        n = self._index(QUANTILE_MAX_S) - self._i0 + 1
        self._pos = np.zeros(n, dtype=np.int64)
        self._neg = np.zeros(n, dtype=np.int64)
        self._zero = 0
        self.count = 0
        self.non_finite = 0
        self.min: float | None = None
        self.max: float | None = None

    def _index(self, magnitude: float) -> int:
        return math.ceil(math.log(magnitude) / self._log_gamma)

    def add(self, x: float) -> None:
        """One sample."""
        if not math.isfinite(x):
            self.non_finite += 1
            return
        self.count += 1
        if self.min is None or x < self.min:
            self.min = x
        if self.max is None or x > self.max:
            self.max = x
        m = abs(x)
        if m < QUANTILE_ZERO_S:
            self._zero += 1
            return
        k = min(self._index(m) - self._i0, len(self._pos) - 1)
        (self._pos if x > 0 else self._neg)[k] += 1

    def _value(self, rank: int) -> float:
        """Value of the ``rank``-th smallest sample (0-based), within the bound."""
        assert self.min is not None and self.max is not None
        neg_total = int(self._neg.sum())
        if rank < neg_total:
            # Negative buckets from the most negative (largest magnitude) up.
            k = int(np.searchsorted(np.cumsum(self._neg[::-1]), rank, side="right"))
            k = len(self._neg) - 1 - k
            v = self.min if k == len(self._neg) - 1 else -self._bucket_value(k)
        elif rank < neg_total + self._zero:
            v = 0.0
        else:
            r = rank - neg_total - self._zero
            k = int(np.searchsorted(np.cumsum(self._pos), r, side="right"))
            v = self.max if k == len(self._pos) - 1 else self._bucket_value(k)
        return min(max(v, self.min), self.max)

    def _bucket_value(self, k: int) -> float:
        return 2.0 * self._gamma ** (k + self._i0) / (self._gamma + 1.0)

    def percentile(self, q: float) -> float | None:
        """The ``q``-th percentile (0..100; None without samples), as ``np.percentile``'s
        linear method within the bound of the class."""
        if self.count == 0:
            return None
        pos = (self.count - 1) * q / 100.0
        lo = math.floor(pos)
        hi = min(lo + 1, self.count - 1)
        f = pos - lo
        v_lo = self._value(lo)
        return v_lo if f == 0.0 else (1.0 - f) * v_lo + f * self._value(hi)


@dataclass
class LiveStats:
    """Timing figures of a run (also logged), in memory that does not grow with the run."""

    period_s: float = 0.0
    """Nominal control period, s."""
    ticks: int = 0
    """Control ticks run."""
    recent_tick_t_s: deque[float] = field(default_factory=lambda: deque(maxlen=RECENT_TICKS))
    """Start of each of the last :data:`RECENT_TICKS` control ticks, service clock, s."""
    period_jitter_s: QuantileSketch = field(default_factory=QuantileSketch)
    """|tick-to-tick period - nominal period| of consecutive ticks on the same grid, s (the pair
    across a change of rate measures the change, not jitter, and is left out)."""
    tick_lateness_s: QuantileSketch = field(default_factory=QuantileSketch)
    """Tick start minus its deadline, s (mocap ticks: the triggering pose's offset)."""
    step_latency_s: QuantileSketch = field(default_factory=QuantileSketch)
    """Newest pose's arrival (on zenoh's thread) -> setpoint sent, s."""
    compute_s: QuantileSketch = field(default_factory=QuantileSketch)
    """Tick start -> setpoint sent (state machine, estimate, controller, mapping), s."""
    missed_ticks: int = 0
    """Deadlines skipped because a tick came more than a period late."""
    late_ticks: int = 0
    """Ticks done after the next deadline (their setpoint, if any, left a period late or
    more), skipped or not: the deadline's own account, where ``missed_ticks`` is the grid's."""
    mocap_ticks: int = 0
    """Ticks started by a pose arrival."""
    clock_ticks: int = 0
    """Ticks started by the clock (clock mode, or no pose arrived in the window)."""
    tick_errors: int = 0
    """Ticks that raised (a hover setpoint was sent instead)."""
    setpoints_refused: int = 0
    """Attitude setpoints the link refused as older than its maximum setpoint age."""
    _last_tick: tuple[float, float] | None = None
    """(start, grid period) of the previous tick, s."""

    def tick_started(self, t_s: float, period_s: float, deadline_s: float) -> None:
        """A control tick started at ``t_s`` on a grid of ``period_s`` for ``deadline_s``."""
        self.ticks += 1
        self.recent_tick_t_s.append(t_s)
        self.tick_lateness_s.add(t_s - deadline_s)
        last = self._last_tick
        if last is not None and last[1] == period_s:
            self.period_jitter_s.add(abs(t_s - last[0] - period_s))
        self._last_tick = (t_s, period_s)

    def tick_done(self, done_s: float, period_s: float, deadline_s: float) -> None:
        """The tick for ``deadline_s`` on a grid of ``period_s`` ended at ``done_s`` (the
        scheduler's clock, s)."""
        if done_s - deadline_s > period_s:
            self.late_ticks += 1


def ms_text(v: float | None) -> str:
    """Seconds as milliseconds with two decimals ('n/a' for None)."""
    return "n/a" if v is None else f"{1e3 * v:.2f}"


def timing_summary(stats: LiveStats) -> dict[str, Any]:
    """Medians and p99 of the run's timing figures (fly --json, bench, notes); percentiles
    within :data:`QUANTILE_RELATIVE_ERROR` (see :class:`QuantileSketch`)."""
    return {
        "ticks": stats.ticks,
        "mocap_ticks": stats.mocap_ticks,
        "clock_ticks": stats.clock_ticks,
        "missed_ticks": stats.missed_ticks,
        "late_ticks": stats.late_ticks,
        "tick_errors": stats.tick_errors,
        "setpoints_refused": stats.setpoints_refused,
        "period_s": stats.period_s,
        "period_jitter_p50_s": stats.period_jitter_s.percentile(50),
        "period_jitter_p99_s": stats.period_jitter_s.percentile(99),
        "lateness_p50_s": stats.tick_lateness_s.percentile(50),
        "lateness_p99_s": stats.tick_lateness_s.percentile(99),
        "step_latency_p50_s": stats.step_latency_s.percentile(50),
        "step_latency_p99_s": stats.step_latency_s.percentile(99),
        "compute_median_s": stats.compute_s.percentile(50),
        "compute_p99_s": stats.compute_s.percentile(99),
        "percentile_relative_error": QUANTILE_RELATIVE_ERROR,
    }


def timing_text(stats: LiveStats) -> str:
    """One line of the run's timing, for the log's ``timing`` event."""
    t = timing_summary(stats)
    return (
        f"ticks {t['ticks']} ({t['mocap_ticks']} on a pose, {t['clock_ticks']} on the "
        f"clock), missed {t['missed_ticks']}, late {t['late_ticks']}, errors "
        f"{t['tick_errors']}, stale setpoints refused {t['setpoints_refused']}, period jitter "
        f"p50/p99 {ms_text(t['period_jitter_p50_s'])}/{ms_text(t['period_jitter_p99_s'])} ms, "
        f"step latency p50/p99 {ms_text(t['step_latency_p50_s'])}/"
        f"{ms_text(t['step_latency_p99_s'])} ms"
    )


class GrowthWatch:
    """Remembers counter values already reported, so that only growth is reported."""

    def __init__(self) -> None:
        self._reported: dict[str, int] = {}

    def grown(self, where: str, counts: dict[str, Any], names: tuple[str, ...]) -> list[str]:
        """'<where> <name> +<growth> (total <n>)' for every counter of ``names`` that grew."""
        out = []
        for name in names:
            key = f"{where}.{name}"
            n = int(counts.get(name, 0))
            before = self._reported.get(key, 0)
            if n > before:
                out.append(f"{where} {name} +{n - before} (total {n})")
                self._reported[key] = n
        return out
