"""Model mismatch in the fast sim and the robustness campaign: the nominal draw changes nothing,
the draws are in their ranges and shared by every controller, the plant (not the design) is
what changes, and the command writes its CSV, report and plots."""

from __future__ import annotations

import csv
import dataclasses
import json
import math
from pathlib import Path
from typing import Any

import pytest

from groundstation.analysis.trial import analyze_log
from groundstation.cli.main import main
from groundstation.config.calibration_dir import load_calibration
from groundstation.config.mission_loader import load_mission
from groundstation.core.controllers.registry import SIM_CONTROLLERS
from groundstation.sim.fast_sim import MocapSimConfig, SimSetup, run_sim
from groundstation.sim.mismatch import (
    FACTORS,
    Mismatch,
    MismatchRanges,
    draw_mismatches,
    nominal_mismatch,
    plant_params,
)
from groundstation.sim.robustness import NOMINAL_DRAW, RobustRun, RunMetrics, run_one, runs_for

REPO = Path(__file__).resolve().parents[1]
FAN = REPO / "missions" / "fan.toml"
CAL = load_calibration(str(REPO / "calibration"))
MOCAP = MocapSimConfig()


def _run(controller: str, mismatch: Mismatch | None, duration_s: float = 2.0) -> dict[str, Any]:
    mission = dataclasses.replace(load_mission(FAN), duration_s=duration_s)
    return run_one(
        RobustRun(
            mission, controller, "", CAL.params, CAL.controllers, "default", "px4", 0, 7,
            mismatch,
        )
    )  # fmt: skip


FIGURES = ("rmse_m", "rmse_x_m", "rmse_y_m", "rmse_z_m", "max_error_m", "samples", "fallbacks")


@pytest.mark.parametrize("controller", ["mpc", "px4"])
def test_the_nominal_draw_gives_exactly_the_nominal_run(controller: str) -> None:
    nominal = _run(controller, None)
    same = _run(
        controller, nominal_mismatch(CAL.params, MOCAP.latency_s, MOCAP.position_noise_std_m)
    )
    assert nominal["samples"] > 50 and not nominal["error"]
    assert {k: nominal[k] for k in FIGURES} == {k: same[k] for k in FIGURES}


def test_in_process_metrics_agree_with_the_logged_run(tmp_path: Path) -> None:
    mission = dataclasses.replace(load_mission(FAN), duration_s=3.0)
    setup = SimSetup(mission, "lqr", 3, CAL.params, CAL.controllers)
    metrics = RunMetrics(mission)
    run_sim(setup, tmp_path / "run.mcap", tick_hook=metrics)
    logged = analyze_log(tmp_path / "run.mcap").as_json()
    # The log's figure uses the measured (0.5 mm noise) position, ours the true one.
    assert metrics.row()["rmse_m"] == pytest.approx(logged["rmse_m"], abs=1e-3)
    assert metrics.row()["max_error_m"] == pytest.approx(logged["max_error_m"], abs=3e-3)


def test_draws_are_in_their_ranges_and_reproducible() -> None:
    ranges = MismatchRanges()
    draws = draw_mismatches(300, 11)
    for d in draws:
        for f in FACTORS:
            lo, hi = getattr(ranges, f)
            assert lo <= getattr(d, f) <= hi, (f, getattr(d, f))
    assert draw_mismatches(300, 11) == draws
    assert draw_mismatches(5, 11) == draws[:5]
    assert draw_mismatches(5, 12) != draws[:5]
    # The draws span their ranges (not stuck at one end).
    masses = [d.mass_factor for d in draws]
    assert min(masses) < 0.75 and max(masses) > 1.25


def test_every_controller_airframe_and_trial_flies_the_same_draws() -> None:
    rows = ["tube-mpc", "mpc+offset-free", "lqr", "px4"]
    sih = load_calibration(str(REPO / "calibration" / "airframes" / "sih.toml"))
    airframes = [("default", CAL.params, CAL.controllers), ("sih", sih.params, sih.controllers)]
    missions = [load_mission(FAN), load_mission(REPO / "missions" / "circle.toml")]
    runs = runs_for(missions, rows, airframes, 4, 5, "px4", None, SIM_CONTROLLERS)
    assert len(runs) == len(rows) * len(airframes) * len(missions) * (4 + 1)
    by_draw: dict[int, set[tuple[int, Mismatch | None]]] = {}
    for r in runs:
        by_draw.setdefault(r.draw, set()).add((r.seed, r.mismatch))
    assert sorted(by_draw) == [NOMINAL_DRAW, 0, 1, 2, 3]
    assert all(len(v) == 1 for v in by_draw.values())
    assert [next(iter(by_draw[i]))[1] for i in range(4)] == draw_mismatches(4, 5)


def test_the_mismatch_changes_the_plant_only() -> None:
    m = Mismatch(mass_factor=1.2, hover_throttle_error=0.05, drag_factor=2.0, thrust_lag_s=0.03)
    plant = plant_params(CAL.params, m)
    assert plant.mass_kg == pytest.approx(1.2 * CAL.params.mass_kg)
    assert plant.hover_throttle == pytest.approx(CAL.params.hover_throttle * 1.2 * 1.05)
    # Same motors (up to the curve error): full throttle is the calibration's / (1 + e).
    assert plant.full_throttle_thrust_n == pytest.approx(CAL.params.full_throttle_thrust_n / 1.05)
    assert plant.drag_translational_nspm[0] == pytest.approx(2.0 * 0.602)
    assert plant.thrust_time_constant_s == 0.03
    setup = SimSetup(load_mission(FAN), "lqr", 0, CAL.params, CAL.controllers, mismatch=m)
    assert setup.params == CAL.params and setup.plant_params == plant
    with pytest.raises(ValueError, match="cannot hover"):
        plant_params(CAL.params, Mismatch(mass_factor=2.5))


def test_a_heavier_vehicle_sags_under_a_controller_without_integral_action() -> None:
    """LQR maps its acceleration to thrust with the calibrated mass: a 30 % heavier vehicle
    gets too little thrust and settles below the reference (offset ~ 0.3 g / 1.3 / K_p)."""
    light = _run("lqr", None, 3.0)
    heavy = _run("lqr", Mismatch(mass_factor=1.3), 3.0)
    assert heavy["rmse_z_m"] > 3.0 * light["rmse_z_m"]
    assert heavy["rmse_z_m"] > 0.05
    assert heavy["rmse_x_m"] == pytest.approx(light["rmse_x_m"], rel=0.5)


@pytest.mark.parametrize(
    ("argv", "words"),
    [
        (["--draws", "0"], "--draws 0: must be >= 1"),
        (["--draws", "2", "--controllers", "lqr,warp"], "unknown controller 'warp'"),
        (["--draws", "2", "--controllers", "lqr+paper"], "unknown variant"),
        (["--draws", "2", "--trials", "loop"], "--trials 'loop': unknown"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(
    argv: list[str], words: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["robustness", *argv, "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and words in err, err


def test_a_tiny_campaign_writes_csv_report_and_plots(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(REPO)
    out = tmp_path / "rob"
    argv = ["robustness", "--mismatch", "2", "--trials", "fan", "--controllers", "lqr,pid"]
    argv += ["--duration", "1", "--jobs", "1", "--out", str(out), "--json"]
    assert main(argv) == 0
    summary = json.loads(capsys.readouterr().out)
    with open(out / "robustness.csv", encoding="utf-8") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 2 * 2 * (2 + 1) == summary["runs"]  # rows x airframes x (draws + nominal)
    assert {r["draw"] for r in rows} == {"nominal", "0", "1"}
    assert {r["airframe"] for r in rows} == {"default", "sih"}
    for rec in summary["summary"]:
        assert rec["draws"] == 2 and math.isfinite(rec["rmse_p95_m"])
        assert rec["rmse_median_m"] <= rec["rmse_p95_m"]
        assert rec["constraint_violation_runs"] is None  # no state constraint in the fan trial
    report = (out / "report.md").read_text(encoding="utf-8")
    assert "| lqr |" in report and "RMSE p95" in report and "n/a" in report
    for name in ("default-fan-rmse.png", "default-fan-factors.png", "sih-fan-rmse.png"):
        png = out / "plots" / name
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert f"plots/{name}" in report
