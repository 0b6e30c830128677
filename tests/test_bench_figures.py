"""The benches' shared log figures and fly's --json summary reader (no flight: made-up records)."""

from __future__ import annotations

import pytest

from groundstation.bench.figures import (
    ms_or_none,
    percentile_or_none,
    periods_skipped,
    trial_window,
)
from groundstation.bench.proc_watch import json_summary

P = 1.0 / 30.0


def test_periods_skipped_counts_each_gap_in_whole_periods_less_one() -> None:
    assert periods_skipped([], P) == 0 and periods_skipped([1.0], P) == 0
    # on the grid, a little jitter (0.4 P), one gap of 2 P and one of 3.4 P (rounded to 3)
    t = [0.0, P, 2.4 * P, 3 * P, 5 * P, 8.4 * P]
    assert periods_skipped(t, P) == 1 + 2


def test_the_trial_window_is_the_first_start_to_its_end_or_the_log_end() -> None:
    events = [
        {"t_s": 1.0, "kind": "state:takeoff"},
        {"t_s": 2.0, "kind": "trial_start"},
        {"t_s": 5.0, "kind": "trial_end"},
        {"t_s": 6.0, "kind": "trial_start"},
        {"t_s": 7.0, "kind": "trial_end"},
    ]
    assert trial_window(events, 9.0) == (2.0, 5.0)
    assert trial_window(iter(events[:2]), 9.0) == (2.0, 9.0)
    assert trial_window(events[:2], None) == (2.0, 2.0)
    assert trial_window(events[:1], 9.0) is None


def test_percentiles_and_milliseconds_keep_none_without_samples() -> None:
    assert percentile_or_none([], 99) is None and ms_or_none(None) is None
    assert percentile_or_none([1.0, 2.0, 3.0], 50) == pytest.approx(2.0, abs=1e-12)
    assert ms_or_none(0.0125) == pytest.approx(12.5, abs=1e-12)


def test_the_summary_is_the_last_object_starting_a_line_among_progress_lines() -> None:
    text = (
        "groundstation fly: armed {not json}\n"
        '{"early": 1}\n'
        "groundstation fly: landed\n"
        '{\n  "missed_ticks": 2,\n  "vehicles": {"quad1": {"missed_ticks": 2}}\n}\n'
    )
    assert json_summary(text) == {"missed_ticks": 2, "vehicles": {"quad1": {"missed_ticks": 2}}}
    assert json_summary("no summary\n") == {}
