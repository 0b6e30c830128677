"""Figures of the benches' flights from their logs: percentiles that may have no samples, s ->
ms, ticks skipped on a grid, a log's trial window."""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import numpy as np


def percentile_or_none(xs: Sequence[float], q: float) -> float | None:
    """The ``q``-th percentile (0..100, numpy's linear interpolation) of ``xs``, in their unit;
    None without samples."""
    return float(np.percentile(np.asarray(xs), q)) if len(xs) else None


def ms_or_none(x: float | None) -> float | None:
    """Seconds to milliseconds, None kept."""
    return None if x is None else 1e3 * x


def periods_skipped(t_s: Sequence[float] | np.ndarray, period_s: float) -> int:
    """Grid points skipped between consecutive times ``t_s`` (s, one clock): each gap rounded
    to whole periods, less the one it should be."""
    gaps = np.diff(np.asarray(t_s, dtype=float)) / period_s
    return int(np.sum(np.maximum(np.round(gaps) - 1.0, 0.0)))


def trial_window(
    events: Iterable[Mapping[str, Any]], end_t_s: float | None
) -> tuple[float, float] | None:
    """The first trial of a log's ``/events``: its ``trial_start`` to its ``trial_end``, or to
    the log's end ``end_t_s`` without one (log clock, s); None without a ``trial_start``."""
    ev = list(events)
    t0 = next((e["t_s"] for e in ev if e["kind"] == "trial_start"), None)
    if t0 is None:
        return None
    return t0, next((e["t_s"] for e in ev if e["kind"] == "trial_end"), float(end_t_s or t0))
