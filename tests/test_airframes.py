"""Airframes: the attitude loops' clamp comes from the airframe, PX4 SIH's quadrotor ships beside
the paper's (``--airframe sih``), the fast sim flies it with every controller, the paper's flies
as it did."""

from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path

import pytest

from groundstation.analysis.arrays import load_log
from groundstation.analysis.trial import analyze_log
from groundstation.cli.main import build_parser, main
from groundstation.config.calibration_dir import (
    calibration_argument,
    load_calibration,
    resolve_calibration_dir,
)
from groundstation.config.calibration_loader import parse_vehicle
from groundstation.config.mission_loader import load_mission
from groundstation.core.attitude.px4_like import Px4LikeAttitude
from groundstation.errors import CalibrationError
from groundstation.sim.fast_sim import SimSetup, run_sim

REPO = Path(__file__).resolve().parents[1]
CAL = REPO / "calibration"
SIH = CAL / "airframes" / "sih.toml"
MISSIONS = sorted((REPO / "missions").glob("*.toml"))
CONTROLLERS = ("tube-mpc", "mpc", "lqr", "pid")
STEP_MISSIONS = {"takeoff", "point_to_point"}


def test_airframe_option_resolves_to_the_airframe_file_and_shares_the_rest() -> None:
    arg = calibration_argument(str(CAL), "sih")
    assert arg == str(SIH)
    assert resolve_calibration_dir(arg) == CAL
    sih, paper = load_calibration(arg), load_calibration(str(CAL))
    assert sih.airframe == "sih" and paper.airframe == "default"
    assert sih.directory == paper.directory == CAL
    assert sih.argument == str(SIH) and paper.argument == str(CAL)
    # controllers.toml, disturbance.toml shared: only the paper airframe's own CFO-MCC key differs
    assert sih.controllers.tube_mpc == paper.controllers.tube_mpc
    assert sih.controllers.px4_attitude == paper.controllers.px4_attitude
    assert replace(paper.controllers.cfo_mcc, torque_limit_nm=None) == sih.controllers.cfo_mcc
    assert calibration_argument(str(CAL), None) == str(CAL)
    assert calibration_argument(str(SIH), "default") == str(CAL)


def test_an_unknown_airframe_is_one_line_naming_those_offered() -> None:
    with pytest.raises(CalibrationError) as info:
        calibration_argument(str(CAL), "nope")
    assert "airframes here: default, sih" in str(info.value)
    with pytest.raises(CalibrationError, match="not a name"):
        calibration_argument(str(CAL), "../vehicle")


def test_sih_airframe_is_px4_sih_s_quadrotor() -> None:
    p = load_calibration(str(SIH)).params
    assert p.mass_kg == 1.0 and p.inertia_kgm2 == (0.025, 0.025, 0.03)
    assert p.drag_translational_nspm == (1.0, 1.0, 1.0)
    assert p.drag_rotational_nmsprad == (0.025, 0.025, 0.025)
    assert p.thrust_time_constant_s == p.torque_time_constant_s == 0.05
    assert p.full_throttle_thrust_n == pytest.approx(20.0, rel=1e-3)  # 4 x SIH_T_MAX 5 N
    assert p.max_torque_nm == (2.0, 2.0, 0.2)


def test_every_vehicle_file_states_its_torque_within_the_bound() -> None:
    text = (CAL / "vehicle.toml").read_text()
    without = "\n".join(ln for ln in text.splitlines() if not ln.startswith("max_torque_nm"))
    with pytest.raises(CalibrationError, match="max_torque_nm is missing"):
        parse_vehicle(without, "vehicle.toml")
    huge = text.replace("max_torque_nm = [0.15, 0.15, 0.03]", "max_torque_nm = [0.15, 1e3, 0.03]")
    with pytest.raises(CalibrationError, match=r"max_torque_nm = .*must be in \[0.0001, 100\]"):
        parse_vehicle(huge, "vehicle.toml")


def test_the_paper_airframe_keeps_its_clamps_with_and_without_the_directory() -> None:
    for cal in (load_calibration(str(CAL)), load_calibration(None)):
        att = cal.controllers
        assert att.px4_attitude.torque_limit_nm(cal.params) == (0.15, 0.15, 0.03)
        assert att.cfo_mcc.torque_limit_for(cal.params) == (0.1, 0.1, 0.03)
    sih = load_calibration(str(SIH))
    gains, _ = Px4LikeAttitude(sih.controllers.px4_attitude, sih.params).compiled_arrays()
    assert tuple(gains[18:21]) == (2.0, 2.0, 0.2)


def _fly(cal_arg: str, mission: Path, controller: str, attitude: str, log: Path) -> dict:
    cal = load_calibration(cal_arg)
    setup = SimSetup(
        mission=load_mission(mission),
        controller=controller,
        seed=0,
        params=cal.params,
        controllers=cal.controllers,
        attitude=attitude,
    )
    res = run_sim(setup, log)
    s = res.final_state
    assert all(math.isfinite(c) for c in (*s.p_world_m, *s.v_world_mps, *s.w_body_radps))
    assert math.hypot(*s.v_world_mps) < 1.0  # at rest at the end, not flying away
    return analyze_log(log).as_json()


FLIGHTS = [(m, c, "px4") for m in MISSIONS for c in CONTROLLERS] + [
    (m, c, "cfo-mcc") for m in MISSIONS for c in ("tube-mpc", "lqr")
]


@pytest.mark.parametrize(
    ("mission", "controller", "attitude"),
    FLIGHTS,
    ids=[f"{m.stem}-{c}-{a}" for m, c, a in FLIGHTS],
)
def test_the_sim_flies_the_sih_airframe_without_instability(
    mission: Path, controller: str, attitude: str, tmp_path: Path
) -> None:
    # Measured (seed 0), worst over the controllers and both loops: steps (takeoff,
    # point_to_point) overshoot 13.5 % (mpc), max error 1.105 m (lqr; the 1 m step itself),
    # RMSE 0.29 m; circle and fan max error 0.263 m, RMSE 0.194 m (mpc). Before the clamp came
    # from the airframe: point_to_point overshoot 202 %, max error 2.02 m.
    m = _fly(str(SIH), mission, controller, attitude, tmp_path / "run.mcap")
    assert m["complete"]
    if mission.stem in STEP_MISSIONS:
        assert m["overshoot_pct"] is not None and m["overshoot_pct"] < 25.0
        assert m["max_error_m"] < 1.25
        assert m["rmse_m"] < 0.4
    else:
        assert m["max_error_m"] < 0.4
        assert m["rmse_m"] < 0.3


def test_the_paper_airframe_flies_as_with_the_clamps_written_in_the_loops(tmp_path: Path) -> None:
    """The airframe-derived clamps are the values controllers.toml used to state."""
    cal = load_calibration(str(CAL))
    explicit = replace(
        cal.controllers,
        px4_attitude=replace(cal.controllers.px4_attitude, max_torque_nm=(0.15, 0.15, 0.03)),
        cfo_mcc=replace(cal.controllers.cfo_mcc, torque_limit_nm=(0.1, 0.1, 0.03)),
    )
    mission = load_mission(REPO / "missions" / "point_to_point.toml")
    for attitude in ("px4", "cfo-mcc"):
        figures = []
        for i, controllers in enumerate((cal.controllers, explicit)):
            log = tmp_path / f"{attitude}-{i}.mcap"
            setup = SimSetup(mission, "tube-mpc", 0, cal.params, controllers, attitude=attitude)
            run_sim(setup, log)
            m = analyze_log(log).as_json()
            figures.append((m["rmse_m"], m["max_error_m"], m["overshoot_pct"]))
        assert figures[0] == pytest.approx(figures[1], rel=1e-12, abs=1e-15)


def test_every_command_taking_a_calibration_takes_an_airframe() -> None:
    sub = next(a for a in build_parser()._actions if a.dest == "command")
    for name in ("sim", "campaign", "mock", "fly", "replay", "demo", "tube", "bench"):
        parser = sub.choices[name]  # type: ignore[attr-defined]
        options = {s for a in parser._actions for s in a.option_strings}
        assert "--airframe" in options and "--calibration" in options, name
        assert "sih" in parser.format_help(), name


def test_sim_command_records_the_airframe_in_the_log(tmp_path: Path, monkeypatch) -> None:
    monkeypatch.chdir(REPO)
    log = tmp_path / "sih.mcap"
    argv = ["sim", "missions/takeoff.toml", "--airframe", "sih", "--log", str(log), "--json"]
    assert main([*argv, "--controller", "lqr"]) == 0
    vehicle = json.loads(load_log(log).metadata["calibration"]["vehicle"])
    assert vehicle["airframe"] == "sih" and vehicle["mass_kg"] == 1.0
    assert main(["sim", "missions/takeoff.toml", "--airframe", "nope", "--log", str(log)]) == 2
