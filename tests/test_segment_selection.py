"""Logs whose mission and controller change between trials (the live service's ground
selection): each trial segmented and judged on its own mission, ``analyze`` on the last one,
replay on the first one, bad selection payloads in one line."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from groundstation.analysis.arrays import load_log
from groundstation.analysis.replay import Player
from groundstation.analysis.report import write_report
from groundstation.analysis.report_tables import load_trials
from groundstation.analysis.segment import (
    Event,
    MissionSpan,
    analyzed_trial,
    first_trial_span,
    mission_spans,
    segment_log,
    segment_spans,
    spans_of_log,
    trial_metrics,
)
from groundstation.analysis.trial import analyze_log
from groundstation.cli.main import main
from groundstation.config.mission_loader import parse_mission
from groundstation.core.missions import Mission, Reference
from groundstation.core.params import PAPER_VEHICLE
from groundstation.edges.mcap_log import LogWriter, read_log, stamp
from groundstation.edges.run_metadata import build_metadata
from groundstation.errors import LogError

MOCAP_HZ = 120.0
CIRCLE_OFFSET_M = 0.1
"""Constant x error flown on the circle: its RMSE."""
TAKEOFF_TAU_S = 0.4
"""Time constant of the take-off's first-order climb: rise time (10-90 %) = tau ln 9."""

CIRCLE = parse_mission(
    """
[mission]
name = "circle"
kind = "circle"
rate_hz = 30.0
duration_s = 4.0
[geofence]
min_m = [-1.8, -1.8, 0.0]
max_m = [1.8, 1.8, 2.0]
[circle]
center_m = [0.0, 0.0]
radius_m = 0.5
height_m = 1.0
speed_mps = 0.5
laps = 0.25
ramp_s = 0.5
start_s = 0.5
""",
    "test circle",
)
TAKEOFF = parse_mission(
    """
[mission]
name = "takeoff"
kind = "takeoff"
rate_hz = 20.0
duration_s = 6.0
[geofence]
min_m = [-1.5, -1.5, 0.0]
max_m = [1.5, 1.5, 2.0]
[takeoff]
start_m = [0.0, 0.0]
height_m = 1.0
""",
    "test takeoff",
)


def _metadata(mission: Mission, controller: str) -> dict[str, dict[str, str]]:
    return build_metadata(
        driver="live",
        mission=mission,
        params=PAPER_VEHICLE,
        controller=controller,
        controller_config=None,
        controllers_text="",
        seed=None,
        attitude="px4",
    )


def selection_message(mission: Mission, controller: str) -> str:
    """A ``selection`` event's message as the live service writes it (``_apply_selection``:
    summary line, then ``Selection.records``, which ``build_selection`` takes from the metadata
    without the controllers file's text)."""
    md = _metadata(mission, controller)
    records = {
        "mission": md["mission"],
        "controller": {k: v for k, v in md["controller"].items() if k != "file_text"},
    }
    summary = (
        f"mission {mission.name} ({mission.source}, {mission.kind}, {mission.rate_hz:g} Hz, "
        f"{mission.duration_s:g} s) with {controller}"
    )
    return summary + "\n" + json.dumps(records, sort_keys=True)


class SelectingFlight:
    """Writes a live-like log that starts on ``mission`` with ``controller`` (its metadata)."""

    def __init__(self, path: Path, mission: Mission = CIRCLE, controller: str = "lqr") -> None:
        self.path = path
        self.log = LogWriter(path, _metadata(mission, controller))

    def select(self, t_s: float, mission: Mission, controller: str) -> None:
        self.log.event(t_s, "selection", selection_message(mission, controller))

    def trial(self, t0: float, mission: Mission, offset_m: tuple[float, float, float]) -> None:
        """Fly ``mission`` from driver time ``t0``: reference at its rate, mocap at 120 Hz on the
        reference plus ``offset_m`` (a take-off instead climbs first order with TAKEOFF_TAU_S)."""
        self.log.event(t0, "trial_start", f"trial {mission.name} starts")
        ref = Reference(mission)
        dt_ref = 1.0 / mission.rate_hz
        n_ref = round(mission.duration_s * mission.rate_hz)
        n_pose = round(mission.duration_s * MOCAP_HZ)
        p_pose = ref.preview(0.0, 1.0 / MOCAP_HZ, n_pose).p_world_m + np.array(offset_m)
        if mission.kind == "takeoff":
            mt = np.arange(n_pose + 1) / MOCAP_HZ
            p_pose[:, 2] = 1.0 - np.exp(-mt / TAKEOFF_TAU_S)
        rows: list[tuple[float, str, dict[str, object]]] = []
        for k, p in enumerate(p_pose):
            t = t0 + k / MOCAP_HZ
            rows.append(("/mocap/quad/pose", t, _pose(t, p)))
        p_ref = ref.preview(0.0, dt_ref, n_ref).p_world_m
        for k, p in enumerate(p_ref):
            t = t0 + k * dt_ref
            rows.append(("/reference", t, _reference(t, k * dt_ref, p)))
        for topic, t, m in sorted(rows, key=lambda r: r[1]):
            self.log.write(topic, t, m)
        self.log.event(t0 + mission.duration_s, "trial_end", f"trial {mission.name} ends")

    def close(self) -> None:
        self.log.close()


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


def _reference(t_s: float, mission_t_s: float, p: np.ndarray) -> dict[str, object]:
    return {
        "t_s": t_s,
        "mission_t_s": mission_t_s,
        "p_world_m": [float(v) for v in p],
        "v_world_mps": [0.0, 0.0, 0.0],
        "a_world_mps2": [0.0, 0.0, 0.0],
        "yaw_rad": 0.0,
    }


def two_trial_log(path: Path) -> Path:
    """A circle with lqr (the metadata's), then on the ground a take-off at 20 Hz with pid."""
    f = SelectingFlight(path)
    f.log.event(0.5, "takeoff", "")
    f.trial(1.0, CIRCLE, (CIRCLE_OFFSET_M, 0.0, 0.0))
    f.log.event(5.5, "landed", "")
    f.select(7.0, TAKEOFF, "pid")
    f.trial(9.0, TAKEOFF, (0.0, 0.0, 0.0))
    f.close()
    return path


@pytest.fixture(scope="module")
def selected(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return two_trial_log(tmp_path_factory.mktemp("sel") / "selected.mcap")


def test_spans_name_the_metadata_then_each_selection(selected: Path) -> None:
    spans = spans_of_log(load_log(selected))
    assert [(s.start_t_s, s.mission.name, s.controller, s.origin) for s in spans] == [
        (-math.inf, "circle", "lqr", "metadata"),
        (7.0, "takeoff", "pid", "selection"),
    ]
    assert spans[1].mission.rate_hz == 20.0 and spans[1].mission.duration_s == 6.0


def test_each_trial_is_segmented_with_its_own_mission_and_controller(selected: Path) -> None:
    segs = segment_log(load_log(selected))
    assert [s.status for s in segs] == ["complete", "complete"]
    assert [s.start_t_s for s in segs] == [1.0, 9.0]
    assert [(s.mission.name if s.mission else None, s.controller) for s in segs] == [
        ("circle", "lqr"),
        ("takeoff", "pid"),
    ]
    assert segs[0].landing_t_s == 5.5 and segs[1].takeoff_t_s == 0.5


def test_each_trial_is_measured_against_its_own_reference(selected: Path) -> None:
    log = load_log(selected)
    circle, takeoff = segment_log(log)
    assert circle.mission is not None and takeoff.mission is not None
    a = trial_metrics(log, circle.mission, circle)
    assert (a.mission, a.kind, a.controller) == ("circle", "circle", "lqr")
    assert a.metrics.rmse_m == pytest.approx(CIRCLE_OFFSET_M, abs=1e-9)
    assert a.metrics.steps == () and a.window_s == (0.0, pytest.approx(4.0))
    assert a.metrics.samples == 4 * 30 + 1
    b = trial_metrics(log, takeoff.mission, takeoff)
    assert (b.mission, b.kind, b.controller) == ("takeoff", "takeoff", "pid")
    # The take-off's own duration (6 s) and rate (20 Hz), not the metadata's circle.
    assert b.window_s == (0.0, pytest.approx(6.0)) and b.metrics.samples == 6 * 20 + 1
    first = b.metrics.first_step
    assert first is not None and first.size_m == pytest.approx(1.0)
    # First-order climb sampled at the reference's 20 Hz: rise time tau ln 9 to one sample.
    assert first.rise_time_s == pytest.approx(TAKEOFF_TAU_S * math.log(9.0), abs=0.05 + 1e-9)
    assert first.overshoot_pct == pytest.approx(0.0, abs=1e-9)


def test_analyze_measures_the_last_trial_and_says_so(selected: Path) -> None:
    lm = analyze_log(selected)
    log = load_log(selected)
    last = segment_log(log)[-1]
    assert last.mission is not None
    assert lm.as_json() == trial_metrics(log, last.mission, last).as_json()
    assert (lm.mission, lm.controller, lm.kind) == ("takeoff", "pid", "takeoff")
    assert "trial 2 of 2" in lm.scope
    # The JSON keys are those of any other log.
    plain = analyze_log(_one_trial_log(selected.parent / "plain.mcap"))
    assert plain.scope == "" and set(lm.as_json()) == set(plain.as_json())


def _one_trial_log(path: Path) -> Path:
    f = SelectingFlight(path)
    f.trial(1.0, CIRCLE, (CIRCLE_OFFSET_M, 0.0, 0.0))
    f.close()
    return path


def test_a_log_without_selections_keeps_its_metadata_mission(tmp_path: Path) -> None:
    path = _one_trial_log(tmp_path / "plain.mcap")
    log = load_log(path)
    spans = spans_of_log(log)
    assert len(spans) == 1 and spans[0].origin == "metadata"
    segs = segment_log(log)
    assert [(s.mission, s.controller) for s in segs] == [(spans[0].mission, "lqr")]
    assert analyzed_trial(spans, segs) == (spans[0].mission, None)
    assert analyze_log(path).as_json() == trial_metrics(log, CIRCLE, None).as_json()


def test_a_selection_before_the_first_trial_is_what_it_flew(tmp_path: Path) -> None:
    f = SelectingFlight(tmp_path / "early.mcap")
    f.select(0.5, TAKEOFF, "pid")
    f.trial(2.0, TAKEOFF, (0.0, 0.0, 0.0))
    f.close()
    lm = analyze_log(f.path)
    assert (lm.mission, lm.controller, lm.window_s[1]) == ("takeoff", "pid", pytest.approx(6.0))
    assert "trial 1 of 1" in lm.scope
    rep = load_trials(f.path)
    assert [t.mission for t in rep.trials] == ["takeoff"] and rep.selections == 1
    assert rep.analyze_record() == lm.as_json()
    player = Player(read_log(f.path))
    assert player.mission is not None and player.mission.text == TAKEOFF.text
    assert (player.state.mission_name, player.state.controller) == ("takeoff", "pid")


def test_replay_uses_the_mission_of_the_first_trial(selected: Path) -> None:
    player = Player(read_log(selected))
    assert player.mission is not None and player.mission.name == "circle"
    assert (player.state.mission_name, player.state.controller) == ("circle", "lqr")
    assert first_trial_span(load_log(selected)).origin == "metadata"


def test_report_judges_each_trial_on_its_mission(
    selected: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    rep = write_report([selected], tmp_path / "rep")
    assert set(rep.tables) == {"circle", "takeoff"}
    assert [(r.controller, r.source) for r in rep.tables["circle"]] == [("lqr", "live")]
    assert [(r.controller, r.source) for r in rep.tables["takeoff"]] == [("pid", "live")]
    assert rep.tables["takeoff"][0].stats["rise_time_s"].mean is not None
    assert any("changed 1 time" in n for n in rep.notes)
    md = rep.markdown.read_text()
    assert "## Mission `takeoff` (takeoff, 6 s)" in md and "## Mission `circle` (circle, 4 s)" in md
    names = {p.name for p in rep.figures}
    assert {"circle_error.png", "takeoff_error.png"} <= names
    records = json.loads(rep.json.read_text())["trials"]
    expected = analyze_log(selected).as_json()
    assert {k: records[1][k] for k in expected} == expected
    assert records[0]["mission"] == "circle" and records[0]["rmse_m"] == pytest.approx(0.1)
    # --json with --report prints what --json alone prints: the last trial.
    assert main(["analyze", str(selected), "--json"]) == 0
    alone = json.loads(capsys.readouterr().out)
    assert (
        main(["analyze", str(selected), "--json", "--report", str(tmp_path / "r2"), "--no-figures"])
        == 0
    )
    assert json.loads(capsys.readouterr().out) == alone == [expected]


def test_cli_analyze_prints_the_second_mission(selected: Path) -> None:
    out = subprocess.run(
        [sys.executable, "-m", "groundstation", "analyze", str(selected)],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert out.returncode == 0, out.stderr
    first = out.stdout.splitlines()[0]
    assert first == f"{selected}: takeoff with pid (seed )"
    assert "measured: trial 2 of 2" in out.stdout and "circle" not in out.stdout


def test_help_says_which_trial_is_measured(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        main(["analyze", "--help"])
    assert "LAST trial" in " ".join(capsys.readouterr().out.split())


BAD_PAYLOADS = [
    ("mission takeoff with pid", "no records line"),
    ("summary\n{not json", "records are not JSON"),
    ("summary\n[1, 2]", "not a JSON object"),
    ('summary\n{"controller": {"name": "pid"}}', "no mission.text record"),
    (
        'summary\n{"mission": {"text": "x"}, "controller": {"config": "null"}}',
        "no controller.name record",
    ),
    (
        'summary\n{"mission": {"text": "x"}, "controller": {"name": ""}}',
        "controller.name is empty",
    ),
    (
        "summary\n"
        + json.dumps(
            {
                "mission": {"text": TAKEOFF.text.replace("rate_hz = 20.0", "rate_hz = 0.0")},
                "controller": {"name": "pid"},
            }
        ),
        "rate_hz",
    ),
]


@pytest.mark.parametrize(("message", "what"), BAD_PAYLOADS)
def test_a_malformed_selection_is_one_clear_line(tmp_path: Path, message: str, what: str) -> None:
    f = SelectingFlight(tmp_path / "bad.mcap")
    f.trial(1.0, CIRCLE, (0.0, 0.0, 0.0))
    f.log.event(7.0, "selection", message)
    f.close()
    with pytest.raises(LogError) as err:
        segment_log(load_log(f.path))
    text = str(err.value)
    assert len(text.splitlines()) == 1
    assert str(f.path) in text and "selection event at t = 7.000 s" in text and what in text


def test_cli_gives_the_malformed_selection_in_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    f = SelectingFlight(tmp_path / "bad.mcap")
    f.trial(1.0, CIRCLE, (0.0, 0.0, 0.0))
    f.log.event(7.0, "selection", "summary\n{not json")
    f.close()
    assert main(["analyze", str(f.path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "selection event at t = 7.000 s" in err[0]


def test_without_trial_events_each_span_is_cut_on_its_own_duration() -> None:
    """The reference fallback: runs never cross a selection, each judged on its own mission."""
    spans = [
        MissionSpan(-math.inf, CIRCLE, "lqr", "metadata"),
        MissionSpan(10.0, TAKEOFF, "pid", "selection"),
    ]
    # Circle trial 1..5 s at 30 Hz, then a take-off 12..18 s at 20 Hz.
    t1 = 1.0 + np.arange(4 * 30 + 1) / 30.0
    t2 = 12.0 + np.arange(6 * 20 + 1) / 20.0
    ref_t = np.concatenate([t1, t2])
    ref_mt = np.concatenate([t1 - 1.0, t2 - 12.0])
    segs = segment_spans([], ref_t, ref_mt, spans, True, 18.0)
    assert [(s.source, s.status, s.controller) for s in segs] == [
        ("reference", "complete", "lqr"),
        ("reference", "complete", "pid"),
    ]
    assert segs[1].start_t_s == pytest.approx(12.0) and segs[1].end_t_s == pytest.approx(18.0)


def test_a_selection_under_an_open_trial_ends_it() -> None:
    spans = [
        MissionSpan(-math.inf, CIRCLE, "lqr", "metadata"),
        MissionSpan(3.0, TAKEOFF, "pid", "selection"),
    ]
    ref_t = 1.0 + np.arange(61) / 30.0
    events = [Event(1.0, "trial_start", ""), Event(3.0, "selection", "")]
    segs = segment_spans(events, ref_t, ref_t - 1.0, spans, True, 4.0)
    assert [s.status for s in segs] == ["aborted"] and "selection" in segs[0].reason
    assert segs[0].end_t_s == 3.0 and segs[0].controller == "lqr"


def test_mission_spans_parse_a_mission_once(tmp_path: Path) -> None:
    cache: dict[str, Mission] = {}
    events = [
        Event(1.0, "selection", selection_message(TAKEOFF, "pid")),
        Event(2.0, "selection", selection_message(TAKEOFF, "lqr")),
    ]
    spans = mission_spans(tmp_path / "x.mcap", CIRCLE, "lqr", events, cache)
    assert [s.controller for s in spans] == ["lqr", "pid", "lqr"]
    assert spans[1].mission is spans[2].mission and list(cache) == [TAKEOFF.text]


def test_the_live_services_own_selection_records_are_read(tmp_path: Path) -> None:
    """The payload built by ``live_service.build_selection`` itself (not this file's copy)."""
    from groundstation.config.calibration_dir import load_calibration
    from groundstation.config.mocap_config import load_mocap_config
    from groundstation.edges.mavlink.link_config import Px4LinkConfig
    from groundstation.live.service import LiveSettings, build_selection

    cal_dir = Path(__file__).resolve().parents[1] / "calibration"
    settings = LiveSettings(
        mission=CIRCLE,
        controller="lqr",
        calibration=load_calibration(str(cal_dir)),
        mocap=load_mocap_config(cal_dir / "mocap.toml"),
        link=Px4LinkConfig(url="udpin://127.0.0.1:14540"),
        log_path=tmp_path / "unused.mcap",
    )
    mission_file = tmp_path / "takeoff.toml"
    mission_file.write_text(TAKEOFF.text)
    sel = build_selection(settings, str(mission_file), "pid")
    message = "mission takeoff with pid\n" + json.dumps(sel.records, sort_keys=True)
    spans = mission_spans(tmp_path / "x.mcap", CIRCLE, "lqr", [Event(1.0, "selection", message)])
    assert spans[1].mission.text == TAKEOFF.text and spans[1].mission.rate_hz == 20.0
    assert spans[1].controller == "pid"
