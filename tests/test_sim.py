"""Fast sim end to end: every shipped mission with LQR and PID flies and is analyzed; runs are
reproducible from the seed; one run through the CLI gives the same numbers as the Python API.

Bounds are set from measured figures (seeds 0-2, paper disturbance on, default calibration),
with margin, and say so where they are set. The runs use the Python API (``run_sim`` +
``analyze_log``) and share one module-level cache, so each (mission, controller, seed) flies once.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

from groundstation.analysis.trial import analyze_log
from groundstation.cli.main import main
from groundstation.config.calibration_dir import load_calibration
from groundstation.config.mission_loader import load_mission, parse_mission
from groundstation.core.missions import Mission, PointToPointTrial, Reference, TakeoffTrial
from groundstation.edges.mcap_log import read_log
from groundstation.sim.fast_sim import SimSetup, run_sim

REPO = Path(__file__).resolve().parent.parent
MISSIONS = REPO / "missions"
CAL = load_calibration(str(REPO / "calibration"))


@dataclass(frozen=True)
class Run:
    """One flown and analyzed run."""

    log: Path
    metrics: dict[str, Any]
    final_p_world_m: tuple[float, float, float]


class Runs:
    """Flies each (mission, controller, seed, variant) once per test module."""

    def __init__(self, directory: Path) -> None:
        self._dir = directory
        self._runs: dict[tuple[str, str, int, str], Run] = {}

    def get(self, name: str, controller: str, seed: int = 0, variant: str = "") -> Run:
        key = (name, controller, seed, variant)
        if key not in self._runs:
            mission = mission_variant(name, variant)
            log = self._dir / f"{name}-{controller}-s{seed}{variant}.mcap"
            setup = SimSetup(
                mission=mission,
                controller=controller,
                seed=seed,
                params=CAL.params,
                controllers=CAL.controllers,
            )
            result = run_sim(setup, log)
            self._runs[key] = Run(log, analyze_log(log).as_json(), result.final_state.p_world_m)
        return self._runs[key]


def mission_variant(name: str, variant: str) -> Mission:
    path = MISSIONS / f"{name}.toml"
    if not variant:
        return load_mission(path)
    assert variant == "-calm"
    text = path.read_text(encoding="utf-8").replace("paper_sigma = true", "paper_sigma = false")
    return parse_mission(text, f"{path} (no disturbance)")


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> Runs:
    return Runs(tmp_path_factory.mktemp("sim"))


STEP_KEYS = ("rise_time_s", "overshoot_pct", "settling_time_s")

# Measured with the paper's disturbance, seeds 0-2 (RMSE / max error, m):
#   circle LQR 0.129-0.130 / 0.197-0.203, PID 0.094-0.096 / 0.123-0.132;
#   fan LQR 0.157-0.160 / 0.210-0.215, PID 0.022-0.024 / 0.044-0.054.
# The bounds below are those plus ~20-30 %.
SMOOTH_BOUNDS = {
    ("circle", "lqr"): (0.16, 0.25),
    ("circle", "pid"): (0.12, 0.16),
    ("fan", "lqr"): (0.20, 0.26),
    ("fan", "pid"): (0.035, 0.07),
}


@pytest.mark.parametrize("controller", ["lqr", "pid"])
@pytest.mark.parametrize("name", ["takeoff", "point_to_point", "circle", "fan"])
def test_every_mission_flies_and_is_analyzed(runs: Runs, name: str, controller: str) -> None:
    run = runs.get(name, controller)
    m = run.metrics
    mission = load_mission(MISSIONS / f"{name}.toml")
    assert m["complete"] is True
    assert m["mission"] == name
    assert m["controller"] == controller
    assert m["seed"] == "0"
    assert m["window_s"][0] == pytest.approx(0.0, abs=1e-9)
    # The window ends at the last control tick that a mocap pose brackets: the trial's end, less
    # up to two control periods (mocap period and latency).
    assert mission.duration_s - 2.0 / mission.rate_hz <= m["window_s"][1] <= mission.duration_s
    assert m["samples"] >= int(mission.duration_s * mission.rate_hz)
    for key in ("rmse_m", "max_error_m"):
        assert math.isfinite(m[key])
    assert set(m["rmse_axis_m"]) == {"x", "y", "z"}
    # Never left the geofence.
    assert mission.geofence.contains(run.final_p_world_m)
    if mission.step_like:
        # Step figures are reported; rise and overshoot always exist for a step that is flown.
        assert m["rise_time_s"] is not None and 0.3 < m["rise_time_s"] < 3.0
        assert m["overshoot_pct"] is not None and 0.0 <= m["overshoot_pct"] < 15.0
        assert len(m["steps"]) == len(Reference(mission).step_times_s())
        for s in m["steps"]:
            assert s["rise_time_s"] is not None and 0.3 < s["rise_time_s"] < 8.0
            assert 0.0 <= s["overshoot_pct"] < 15.0
            assert s["settling_time_s"] is None or 0.0 < s["settling_time_s"] < 20.0
    else:
        for key in STEP_KEYS:
            assert m[key] is None
        assert m["steps"] == []
        rmse_max, max_err_max = SMOOTH_BOUNDS[(name, controller)]
        assert m["rmse_m"] < rmse_max
        assert m["max_error_m"] < max_err_max


@pytest.mark.parametrize("controller", ["lqr", "pid"])
def test_takeoff_reaches_the_height(runs: Runs, controller: str) -> None:
    mission = load_mission(MISSIONS / "takeoff.toml")
    assert isinstance(mission.trial, TakeoffTrial)
    run = runs.get("takeoff", controller)
    # Measured final height: LQR 1.100-1.103 m (it has no integral action: the paper's sigma_z,
    # ~0.5 m/s^2 at the end, over K_p ~ 5 gives ~0.1 m), PID 1.007-1.009 m.
    tolerance = {"lqr": 0.12, "pid": 0.02}[controller]
    assert run.final_p_world_m[2] == pytest.approx(mission.trial.height_m, abs=tolerance)
    if controller == "pid":
        # The integrator removes the disturbance: it settles in the 2 % band (measured 2.6-2.8 s).
        assert run.metrics["settling_time_s"] is not None
        assert run.metrics["settling_time_s"] < 4.0


@pytest.mark.parametrize("controller", ["lqr", "pid"])
def test_takeoff_without_disturbance_settles(runs: Runs, controller: str) -> None:
    m = runs.get("takeoff", controller, variant="-calm").metrics
    # Measured: LQR rise 1.43 s, overshoot 1.3 %, settling 2.47 s; PID 0.83 s, 0.6 %, 4.57 s.
    assert m["rise_time_s"] < 2.0
    assert m["overshoot_pct"] < 3.0
    assert m["settling_time_s"] is not None and m["settling_time_s"] < 6.0


def test_circle_without_disturbance_is_tracked_closely(runs: Runs) -> None:
    # Measured 0.011 m RMSE, 0.020 m max with LQR (estimator, latency, attitude loop all in).
    m = runs.get("circle", "lqr", variant="-calm").metrics
    assert m["rmse_m"] < 0.02
    assert m["max_error_m"] < 0.035


def test_point_to_point_visits_each_waypoint(runs: Runs) -> None:
    mission = load_mission(MISSIONS / "point_to_point.toml")
    assert isinstance(mission.trial, PointToPointTrial)
    run = runs.get("point_to_point", "pid")
    last = mission.trial.waypoints[-1].p_world_m
    assert math.dist(run.final_p_world_m, last) < 0.05
    sizes = [s["size_m"] for s in run.metrics["steps"]]
    assert sizes == pytest.approx([1.0, 1.0])


def _without_path(m: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in m.items() if k != "log"}


def test_same_seed_same_numbers(runs: Runs, tmp_path: Path) -> None:
    a = runs.get("takeoff", "lqr", seed=0).metrics
    mission = load_mission(MISSIONS / "takeoff.toml")
    setup = SimSetup(
        mission=mission, controller="lqr", seed=0, params=CAL.params, controllers=CAL.controllers
    )
    run_sim(setup, tmp_path / "again.mcap")
    b = analyze_log(tmp_path / "again.mcap").as_json()
    assert json.dumps(_without_path(a), sort_keys=True) == json.dumps(
        _without_path(b), sort_keys=True
    )
    # Message by message, the same log: every channel, log time and field, but the one field
    # that is the wall clock's (how long the step took on this machine).
    first = read_log(runs.get("takeoff", "lqr", seed=0).log)
    again = read_log(tmp_path / "again.mcap")
    assert first.metadata["run"]["seed"] == again.metadata["run"]["seed"] == "0"
    assert first.topics.keys() == again.topics.keys()
    for topic, records in first.topics.items():
        other = again.topics[topic]
        assert records.log_time_ns == other.log_time_ns, topic
        for m_a, m_b in zip(first.messages[topic], again.messages[topic], strict=True):
            if topic == "/control/diagnostics":
                m_a, m_b = dict(m_a), dict(m_b)
                assert isinstance(m_a.pop("step_latency_s"), float | None)
                m_b.pop("step_latency_s")
            assert m_a == m_b, topic


def test_different_seeds_differ(runs: Runs) -> None:
    a = runs.get("takeoff", "lqr", seed=0).metrics
    b = runs.get("takeoff", "lqr", seed=1).metrics
    assert a["rmse_m"] != b["rmse_m"]
    assert a["max_error_m"] != b["max_error_m"]


def test_log_records_what_the_run_depends_on(runs: Runs) -> None:
    run = runs.get("circle", "lqr")
    log = read_log(run.log)
    meta = log.metadata
    assert meta["run"]["seed"] == "0"
    assert meta["run"]["driver"] == "sim"
    assert meta["run"]["git_commit"]
    assert meta["run"]["groundstation_version"]
    assert "ENU" in meta["run"]["frames"] and "(w, x, y, z)" in meta["run"]["frames"]
    assert meta["mission"]["text"] == (MISSIONS / "circle.toml").read_text(encoding="utf-8")
    assert json.loads(meta["calibration"]["vehicle"])["mass_kg"] == CAL.params.mass_kg
    assert meta["controller"]["name"] == "lqr"
    assert json.loads(meta["controller"]["config"])["r"] == CAL.controllers.lqr.r
    for topic in (
        "/mocap/quad/pose",
        "/estimate",
        "/reference",
        "/control/setpoint",
        "/control/diagnostics",
        "/vehicle/true_state",
        "/events",
    ):
        assert log.topic(topic), topic
    # Mocap at 120 Hz, control at the mission's 30 Hz.
    duration = float(meta["mission"]["duration_s"]) + 0.5
    assert len(log.topic("/mocap/quad/pose")) == pytest.approx(120 * duration, rel=0.01)
    assert len(log.topic("/reference")) == pytest.approx(30 * duration, rel=0.01)


def test_cli_sim_then_analyze_gives_the_api_numbers(
    runs: Runs, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    log = tmp_path / "cli.mcap"
    res = subprocess.run(
        [
            sys.executable,
            "-m",
            "groundstation",
            "sim",
            "missions/takeoff.toml",
            "--controller",
            "pid",
            "--seed",
            "0",
            "--log",
            str(log),
        ],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert res.returncode == 0, res.stderr
    assert "RMSE" in res.stdout and "rise time" in res.stdout and "settling" in res.stdout
    assert main(["analyze", str(log), "--json"]) == 0
    (rec,) = json.loads(capsys.readouterr().out)
    api = runs.get("takeoff", "pid", seed=0).metrics
    assert _without_path(rec) == _without_path(api)


def test_cli_sim_flies_px4_as_the_api_does(
    runs: Runs, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    log = tmp_path / "px4.mcap"
    argv = ["sim", str(MISSIONS / "point_to_point.toml"), "--controller", "px4", "--seed", "0"]
    argv += ["--log", str(log), "--calibration", str(REPO / "calibration"), "--json"]
    assert main(argv) == 0
    rec = json.loads(capsys.readouterr().out)
    assert rec.pop("realtime_factor") > 1.0
    api = runs.get("point_to_point", "px4", seed=0).metrics
    assert _without_path(rec) == _without_path(api)
    assert runs.get("point_to_point", "px4", seed=1).metrics["rmse_m"] != api["rmse_m"]


def test_px4_circle_stays_fast(tmp_path: Path) -> None:
    # Measured 117x real time with its log (135x without) on a shared 2-core machine; the bound
    # only catches a gross slow-down (the cost of EKF2 and PX4's 50 Hz cascade).
    setup = SimSetup(
        mission=load_mission(MISSIONS / "circle.toml"),
        controller="px4",
        seed=0,
        params=CAL.params,
        controllers=CAL.controllers,
    )
    run_sim(setup, None)
    assert run_sim(setup, tmp_path / "px4.mcap").realtime_factor > 40.0
