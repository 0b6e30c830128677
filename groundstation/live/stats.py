"""Timing figures of a live run and the bad-input counters it reports."""

from __future__ import annotations

import statistics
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


@dataclass
class LiveStats:
    """Timing figures of a run (also logged)."""

    period_s: float = 0.0
    """Nominal control period, s."""
    tick_t_s: list[float] = field(default_factory=list)
    """Start of every control tick, service clock, s."""
    tick_period_s: list[float] = field(default_factory=list)
    """Nominal period of the grid each tick ran on, s (changes with a selected mission's rate)."""
    tick_lateness_s: list[float] = field(default_factory=list)
    """Tick start minus its deadline, s (mocap ticks: the triggering pose's offset)."""
    step_latency_s: list[float] = field(default_factory=list)
    """Newest pose's arrival (on zenoh's thread) -> setpoint sent, s."""
    compute_s: list[float] = field(default_factory=list)
    """Tick start -> setpoint sent (state machine, estimate, controller, mapping), s."""
    missed_ticks: int = 0
    """Deadlines skipped because a tick came more than a period late."""
    mocap_ticks: int = 0
    """Ticks started by a pose arrival."""
    clock_ticks: int = 0
    """Ticks started by the clock (clock mode, or no pose arrived in the window)."""
    tick_errors: int = 0
    """Ticks that raised (a hover setpoint was sent instead)."""
    setpoints_refused: int = 0
    """Attitude setpoints the link refused as older than its maximum setpoint age."""

    def period_jitter_s(self) -> list[float]:
        """|tick-to-tick period - nominal period| for every pair of consecutive ticks on the
        same grid, s (the pair across a change of rate measures the change, not jitter)."""
        if len(self.tick_t_s) < 2:
            return []
        dt = np.diff(np.asarray(self.tick_t_s))
        if len(self.tick_period_s) != len(self.tick_t_s):
            return [float(x) for x in np.abs(dt - self.period_s)]
        period = np.asarray(self.tick_period_s)
        same = period[1:] == period[:-1]
        return [float(x) for x in np.abs(dt - period[1:])[same]]


def _pct(xs: list[float], q: float) -> float | None:
    return float(np.percentile(np.asarray(xs), q)) if xs else None


def ms_text(v: float | None) -> str:
    """Seconds as milliseconds with two decimals ('n/a' for None)."""
    return "n/a" if v is None else f"{1e3 * v:.2f}"


def timing_summary(stats: LiveStats) -> dict[str, Any]:
    """Medians and p99 of the run's timing figures (fly --json, bench, notes)."""
    jitter = stats.period_jitter_s()
    return {
        "ticks": len(stats.tick_t_s),
        "mocap_ticks": stats.mocap_ticks,
        "clock_ticks": stats.clock_ticks,
        "missed_ticks": stats.missed_ticks,
        "tick_errors": stats.tick_errors,
        "setpoints_refused": stats.setpoints_refused,
        "period_s": stats.period_s,
        "period_jitter_p50_s": _pct(jitter, 50),
        "period_jitter_p99_s": _pct(jitter, 99),
        "lateness_p50_s": _pct(stats.tick_lateness_s, 50),
        "lateness_p99_s": _pct(stats.tick_lateness_s, 99),
        "step_latency_p50_s": _pct(stats.step_latency_s, 50),
        "step_latency_p99_s": _pct(stats.step_latency_s, 99),
        "compute_median_s": statistics.median(stats.compute_s) if stats.compute_s else None,
        "compute_p99_s": _pct(stats.compute_s, 99),
    }


def timing_text(stats: LiveStats) -> str:
    """One line of the run's timing, for the log's ``timing`` event."""
    t = timing_summary(stats)
    return (
        f"ticks {t['ticks']} ({t['mocap_ticks']} on a pose, {t['clock_ticks']} on the "
        f"clock), missed {t['missed_ticks']}, errors {t['tick_errors']}, stale setpoints "
        f"refused {t['setpoints_refused']}, period jitter "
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
