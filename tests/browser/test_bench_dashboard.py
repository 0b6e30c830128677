"""``bench --only dashboard`` really flies with a browser on the dashboard, and measures it.

Timing figures are not asserted (speed is measured by the bench, not by tests): these tests check
that the bench's "browser" flights have a connected headless Chromium for the ticks they measure,
that its "idle" flights have none, and that it pairs them.
"""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from groundstation.bench import headless_browser
from groundstation.bench.e2e import REPO_CALIBRATION, bench_dashboard_cost
from groundstation.errors import UsageError


def test_the_dashboard_bench_measures_browser_flights_only_while_the_browser_is_connected(
    chromium_path: Path,
) -> None:
    r = bench_dashboard_cost(calibration=REPO_CALIBRATION, pairs=1, ticks=300, controller="lqr")
    runs = {run["dashboard"]: run for run in r["runs"]}
    assert set(runs) == {"idle", "browser"}
    assert all("error" not in run for run in r["runs"]), r["runs"]
    idle, browser = runs["idle"], runs["browser"]
    assert idle["browser_connected_t_s"] is None
    assert idle["window_start_t_s"] == idle["trial_start_t_s"]
    assert browser["browser_connected_t_s"] is not None
    # The measured window starts when the browser's client is connected (or at the trial start
    # if that is later), and holds at least half the trial.
    assert browser["window_start_t_s"] == max(
        browser["trial_start_t_s"], browser["browser_connected_t_s"]
    )
    assert browser["trial_ticks"] >= 150
    for cond in ("idle", "browser"):
        c = r["conditions"][cond]
        assert c["flights"] == 1 and c["failed_flights"] == 0
        assert math.isfinite(c["period_jitter_p99_ms_median"])
        assert c["period_jitter_p99_ms_median"] >= 0.0
    assert len(r["jitter_p99_browser_minus_idle_ms_pairs"]) == 1
    assert r["jitter_p99_browser_minus_idle_ms_median"] == pytest.approx(
        browser["period_jitter_p99_ms"] - idle["period_jitter_p99_ms"]
    )


def test_without_chromium_the_dashboard_bench_says_how_to_install_it(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    monkeypatch.setattr(headless_browser, "CHROMIUM", tmp_path / "no-chromium")
    with pytest.raises(UsageError, match=r"tests/browser/setup\.sh"):
        bench_dashboard_cost(calibration=REPO_CALIBRATION, pairs=1, ticks=300)
