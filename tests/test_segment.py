"""Segmentation of logs into trials: repeated trials, aborted trials, missing events."""

from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from groundstation.analysis.arrays import load_log
from groundstation.analysis.segment import (
    Event,
    segment_log,
    segment_trials,
    trial_metrics,
)
from groundstation.config.mission_loader import parse_mission
from groundstation.core.missions import Mission
from groundstation.core.params import PAPER_VEHICLE
from groundstation.edges.mcap_log import LogWriter, stamp
from groundstation.edges.run_metadata import build_metadata

RATE_HZ = 30.0
DURATION_S = 4.0


def hover_mission() -> Mission:
    return parse_mission(
        f"""
[mission]
name = "hover"
kind = "fan"
rate_hz = {RATE_HZ}
duration_s = {DURATION_S}
[geofence]
min_m = [-2.0, -2.0, 0.0]
max_m = [2.0, 2.0, 2.0]
[fan]
hover_m = [0.0, 0.0, 1.0]
""",
        "test mission",
    )


def _pose(t_s: float, p: np.ndarray) -> dict[str, object]:
    return {
        "timestamp": stamp(t_s),
        "frame_id": "world",
        "pose": {
            "position": {"x": float(p[0]), "y": float(p[1]), "z": float(p[2])},
            "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0},
        },
        "t_s": t_s,
        "arrival_t_s": t_s,
    }


class FakeFlight:
    """Writes a live-like log: trials of the hover mission at chosen driver times."""

    def __init__(self, path: Path) -> None:
        self.mission = hover_mission()
        meta = build_metadata(
            driver="live",
            mission=self.mission,
            params=PAPER_VEHICLE,
            controller="lqr",
            controller_config=None,
            controllers_text="",
            seed=None,
            attitude="px4",
        )
        self.log = LogWriter(path, meta)
        self.path = path

    def trial(
        self,
        t0: float,
        offset_x_m: float,
        *,
        length_s: float = DURATION_S,
        events: bool = True,
        end_event: bool = True,
    ) -> None:
        """Hover with a constant x error, reference at 30 Hz, mocap at 120 Hz."""
        if events:
            self.log.event(t0, "trial_start", "trial hover starts")
        n_ref = round(length_s * RATE_HZ)
        for k in range(4 * n_ref + 1):
            t = t0 + k / (4 * RATE_HZ)
            self.log.write("/mocap/quad/pose", t, _pose(t, np.array([offset_x_m, 0.0, 1.0])))
            if k % 4 == 0:
                self.log.write(
                    "/reference",
                    t,
                    {
                        "t_s": t,
                        "mission_t_s": t - t0,
                        "p_world_m": [0.0, 0.0, 1.0],
                        "v_world_mps": [0.0, 0.0, 0.0],
                        "a_world_mps2": [0.0, 0.0, 0.0],
                        "yaw_rad": 0.0,
                    },
                )
        if events and end_event:
            self.log.event(t0 + length_s, "trial_end", "trial hover ends")

    def event(self, t: float, kind: str, message: str = "") -> None:
        self.log.event(t, kind, message)

    def close(self) -> None:
        self.log.close()


def test_repeated_trials_are_separate_with_their_own_metrics(tmp_path: Path) -> None:
    f = FakeFlight(tmp_path / "repeat.mcap")
    f.event(0.0, "takeoff")
    f.trial(2.0, 0.1)
    f.trial(10.0, 0.2)
    f.event(15.0, "landing")
    f.close()
    log = load_log(f.path)
    segs = segment_log(log)
    assert [s.status for s in segs] == ["complete", "complete"]
    assert [s.start_t_s for s in segs] == [2.0, 10.0]
    assert segs[0].takeoff_t_s == 0.0 and segs[1].landing_t_s == 15.0
    rmse = [trial_metrics(log, f.mission, s).metrics.rmse_m for s in segs]
    assert rmse == pytest.approx([0.1, 0.2], abs=1e-12)
    windows = [trial_metrics(log, f.mission, s).window_s for s in segs]
    assert windows == [(0.0, pytest.approx(DURATION_S)), (0.0, pytest.approx(DURATION_S))]
    # Without segmentation both trials are pooled (what analyze does with such a log).
    pooled = trial_metrics(log, f.mission, None).metrics.rmse_m
    assert 0.1 < pooled < 0.2


def test_abort_and_landing_end_a_trial_early(tmp_path: Path) -> None:
    f = FakeFlight(tmp_path / "abort.mcap")
    f.trial(1.0, 0.1, length_s=2.0, end_event=False)
    f.event(3.0, "abort", "geofence breach")
    f.trial(6.0, 0.05, length_s=1.5, end_event=False)
    f.event(7.5, "landing")
    f.trial(9.0, 0.3)
    f.close()
    segs = segment_log(load_log(f.path))
    assert [s.status for s in segs] == ["aborted", "aborted", "complete"]
    assert "geofence breach" in segs[0].reason and segs[0].end_t_s == 3.0
    assert "landing" in segs[1].reason and segs[1].landing_t_s == 7.5


def test_restart_without_end_aborts_the_first(tmp_path: Path) -> None:
    f = FakeFlight(tmp_path / "restart.mcap")
    f.trial(0.5, 0.1, length_s=1.0, end_event=False)
    f.trial(2.0, 0.1)
    f.close()
    segs = segment_log(load_log(f.path))
    assert [s.status for s in segs] == ["aborted", "complete"]
    assert "restarted" in segs[0].reason and segs[0].end_t_s == 2.0


def test_missing_events_fall_back_to_the_reference(tmp_path: Path) -> None:
    f = FakeFlight(tmp_path / "noevents.mcap")
    f.trial(1.0, 0.1, events=False)
    f.trial(8.0, 0.2, length_s=2.0, events=False)
    f.close()
    log = load_log(f.path)
    segs = segment_log(log)
    assert [s.source for s in segs] == ["reference", "reference"]
    assert [s.status for s in segs] == ["complete", "aborted"]
    assert segs[0].start_t_s == pytest.approx(1.0) and segs[1].start_t_s == pytest.approx(8.0)
    rmse = [trial_metrics(log, f.mission, s).metrics.rmse_m for s in segs]
    assert rmse == pytest.approx([0.1, 0.2], abs=1e-12)


def test_truncated_log_marks_the_open_trial(tmp_path: Path) -> None:
    f = FakeFlight(tmp_path / "crash.mcap")
    f.trial(1.0, 0.1)
    f.trial(6.0, 0.1, end_event=False)
    f.log.flush()
    data = f.path.read_bytes()
    f.close()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(len(data) * 0.8)])
    log = load_log(cut)
    assert not log.complete
    segs = segment_log(log)
    assert segs[0].status == "complete"
    assert segs[-1].status == "truncated" and "truncated" in segs[-1].reason


def test_trial_end_missing_but_reference_complete_counts_as_complete(tmp_path: Path) -> None:
    f = FakeFlight(tmp_path / "noend.mcap")
    f.trial(1.0, 0.1, end_event=False)
    f.close()
    segs = segment_log(load_log(f.path))
    assert [s.status for s in segs] == ["complete"]
    assert "no trial_end" in segs[0].reason


kinds = st.sampled_from(["trial_start", "trial_end", "abort", "landing", "takeoff", "other"])


@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(st.floats(0.0, 100.0), kinds), max_size=25), st.booleans())
def test_segments_are_ordered_disjoint_one_per_start(
    raw: list[tuple[float, str]], complete: bool
) -> None:
    events = sorted((Event(t, k, "") for t, k in raw), key=lambda e: e.t_s)
    ref_t = np.linspace(0.0, 100.0, 301)
    segs = segment_trials(events, ref_t, ref_t - 0.0, 4.0, 1 / 30, complete, 100.0)
    starts = sum(e.kind == "trial_start" for e in events)
    if starts:
        assert len(segs) == starts
        assert all(s.source == "events" for s in segs)
    for a, b in itertools.pairwise(segs):
        assert a.end_t_s <= b.start_t_s
    for i, s in enumerate(segs):
        assert s.index == i
        assert s.start_t_s <= s.end_t_s
        assert s.status in ("complete", "aborted", "truncated")
        if s.status == "truncated":
            assert not complete
