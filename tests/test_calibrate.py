"""Calibration tools recover known parameters from simulated logs: hover throttle within 2 %,
disturbance bound within 10 %, mocap yaw offset within 1 deg; the commands show the change and
write only with --write, recording the source."""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import shutil
import tomllib
from pathlib import Path

import numpy as np
import pytest

from groundstation.analysis.arrays import load_log
from groundstation.analysis.calibrate import (
    estimate_disturbance,
    estimate_hover,
    estimate_yaw_offset,
)
from groundstation.cli import calibrate as cmd_calibrate
from groundstation.config.calibration_loader import load_vehicle, read_provenance
from groundstation.config.controller_config import load_disturbance
from groundstation.config.fields import load_table
from groundstation.config.mission_loader import parse_mission
from groundstation.core.controllers.suite import ControllersConfig
from groundstation.core.missions import Mission
from groundstation.core.params import PAPER_VEHICLE
from groundstation.edges.mcap_log import LogWriter, read_log, stamp
from groundstation.edges.run_metadata import build_metadata
from groundstation.errors import GroundstationError, UsageError
from groundstation.sim.fast_sim import SimSetup, run_sim

REPO = Path(__file__).resolve().parents[1]
TRUE_HOVER = 0.42
PAPER_W = (-0.5, 0.6)


def hover(duration_s: float, sigma: bool, name: str = "hover") -> Mission:
    return parse_mission(
        f"""
[mission]
name = "{name}"
kind = "fan"
rate_hz = 30.0
duration_s = {duration_s}
[geofence]
min_m = [-1.8, -1.8, 0.0]
max_m = [1.8, 1.8, 2.0]
[disturbance]
paper_sigma = {"true" if sigma else "false"}
[fan]
hover_m = [0.0, 0.0, 1.0]
""",
        "test hover",
    )


@pytest.fixture(scope="module")
def hover_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A vehicle whose hover throttle (0.42) differs from calibration/vehicle.toml (0.5)."""
    p = tmp_path_factory.mktemp("hover") / "hover.mcap"
    params = dataclasses.replace(PAPER_VEHICLE, hover_throttle=TRUE_HOVER)
    run_sim(SimSetup(hover(8.0, False), "lqr", 3, params, ControllersConfig()), p)
    return p


@pytest.fixture(scope="module")
def sigma_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """65 s of hover under the paper's sigma: the sine covers its whole range [-0.5, 0.6]."""
    p = tmp_path_factory.mktemp("sigma") / "sigma.mcap"
    run_sim(
        SimSetup(hover(65.0, True, "hover_sigma"), "lqr", 5, PAPER_VEHICLE, ControllersConfig()), p
    )
    return p


def calibration_copy(tmp: Path) -> Path:
    d = tmp / "calibration"
    shutil.copytree(REPO / "calibration", d)
    return d


def run_cmd(argv: list[str]) -> int:
    parser = argparse.ArgumentParser()
    cmd_calibrate.register(parser.add_subparsers(dest="command"))
    args = parser.parse_args(argv)
    return int(args.func(args))


def test_hover_throttle_within_2_percent(hover_log: Path) -> None:
    est = estimate_hover(load_log(hover_log))
    assert abs(est.hover_throttle - TRUE_HOVER) <= 0.02 * TRUE_HOVER
    assert est.samples > 100 and est.thrust_curve is None and "no thrust curve" in est.curve_note


def test_calibrate_hover_writes_only_with_write(
    hover_log: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    d = calibration_copy(tmp_path)
    before = (d / "vehicle.toml").read_text()
    assert run_cmd(["calibrate", "hover", str(hover_log), "--calibration", str(d)]) == 0
    out = capsys.readouterr().out
    assert "-hover_throttle = 0.5" in out and "+hover_throttle = 0.4" in out
    assert "not written" in out and (d / "vehicle.toml").read_text() == before
    assert run_cmd(["calibrate", "hover", str(hover_log), "--calibration", str(d), "--write"]) == 0
    params, prov = load_vehicle(d / "vehicle.toml")
    assert abs(params.hover_throttle - TRUE_HOVER) <= 0.02 * TRUE_HOVER
    assert prov.log == str(hover_log) and "calibrate hover" in prov.method
    assert "paper parameter table" in prov.method  # the other values keep their origin
    assert len(prov.date) == 10
    after = (d / "vehicle.toml").read_text()
    assert "# PX4 normalized thrust that hovers (MPC_THR_HOVER)" in after  # comment kept
    assert params.mass_kg == PAPER_VEHICLE.mass_kg


def test_disturbance_bound_within_10_percent(sigma_log: Path) -> None:
    log = load_log(sigma_log)
    est = estimate_disturbance(log, quantile=0.999, margin_fraction=0.0, input_kind="achieved")
    for i in range(3):
        assert abs(est.lower_mps2[i] - PAPER_W[0]) <= 0.1 * abs(PAPER_W[0])
        assert abs(est.upper_mps2[i] - PAPER_W[1]) <= 0.1 * abs(PAPER_W[1])
    # Against the commanded acceleration the residual also holds the attitude loop's lag: a
    # wider set that still contains the true one.
    cmd = estimate_disturbance(log, quantile=0.999, margin_fraction=0.0)
    for i in range(3):
        assert cmd.lower_mps2[i] <= est.lower_mps2[i] + 0.01
        assert cmd.upper_mps2[i] >= est.upper_mps2[i] - 0.01
    wider = estimate_disturbance(log, quantile=0.999, margin_fraction=0.2, input_kind="achieved")
    width = np.array(est.upper_mps2) - np.array(est.lower_mps2)
    assert np.allclose(np.array(wider.upper_mps2) - est.upper_mps2, 0.2 * width)


def test_calibrate_disturbance_writes_a_loadable_file_and_recomputes_the_tube(
    sigma_log: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    d = calibration_copy(tmp_path)
    argv = [
        "calibrate",
        "disturbance",
        str(sigma_log),
        "--calibration",
        str(d),
        "--input",
        "achieved",
    ]
    assert run_cmd([*argv, "--quantile", "0.999", "--margin", "0.05", "--write"]) == 0
    out = capsys.readouterr().out
    assert "tube (current W)" in out and "tube (proposed W)" in out and "written" in out
    w = load_disturbance(d / "disturbance.toml")
    for i in range(3):
        assert abs(w.sigma_lower_mps2[i] - PAPER_W[0]) <= 0.15 * abs(PAPER_W[0])
        assert abs(w.sigma_upper_mps2[i] - PAPER_W[1]) <= 0.15 * abs(PAPER_W[1])
    text = (d / "disturbance.toml").read_text()
    assert str(sigma_log) in w.note and "quantiles" in w.note
    assert "Estimated by `groundstation calibrate disturbance`" in text


def test_calibrate_refuses_a_bad_quantile(sigma_log: Path, tmp_path: Path) -> None:
    d = calibration_copy(tmp_path)
    with pytest.raises(GroundstationError, match="quantile"):
        run_cmd(
            [
                "calibrate",
                "disturbance",
                str(sigma_log),
                "--calibration",
                str(d),
                "--quantile",
                "0.2",
            ]
        )


def q_z(a: float) -> np.ndarray:
    return np.array([math.cos(a / 2), 0.0, 0.0, math.sin(a / 2)])


def qmul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return np.array(
        [
            w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
            w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
            w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
        ]
    )


def yaw_log(path: Path, offset_deg: float, seed: int = 0) -> Path:
    """Mocap poses at 120 Hz and PX4 attitude at 50 Hz whose frame is turned by offset_deg."""
    rng = np.random.default_rng(seed)
    mission = hover(10.0, False)
    meta = build_metadata(
        driver="live",
        mission=mission,
        params=PAPER_VEHICLE,
        controller="lqr",
        controller_config=None,
        controllers_text="",
        seed=None,
        attitude="px4",
    )
    delta = math.radians(offset_deg)

    def attitude(t: float) -> np.ndarray:
        yaw = 0.8 * math.sin(0.5 * t)
        roll, pitch = 0.1 * math.sin(1.3 * t), 0.08 * math.cos(0.9 * t)
        qr = np.array([math.cos(roll / 2), math.sin(roll / 2), 0.0, 0.0])
        qp = np.array([math.cos(pitch / 2), 0.0, math.sin(pitch / 2), 0.0])
        return qmul(q_z(yaw), qmul(qp, qr))

    def noisy(q: np.ndarray, std: float) -> np.ndarray:
        n = rng.normal(0.0, std / 2, 3)
        out = qmul(q, np.array([1.0, *n]))
        return out / np.linalg.norm(out)

    with LogWriter(path, meta) as w:
        for k in range(1200):
            t = k / 120.0
            q = noisy(attitude(t), 0.003)
            w.write(
                "/mocap/quad/pose",
                t + 0.005,
                {
                    "timestamp": stamp(t),
                    "frame_id": "world",
                    "pose": {
                        "position": {"x": 0.0, "y": 0.0, "z": 1.0},
                        "orientation": {"x": q[1], "y": q[2], "z": q[3], "w": q[0]},
                    },
                    "t_s": t,
                    "arrival_t_s": t + 0.005,
                },
            )
            if k % 12 == 0 or k % 12 == 5:
                tp = t + 0.012
                q_px4 = noisy(qmul(q_z(delta), attitude(t)), 0.01)
                w.write(
                    "/vehicle/telemetry",
                    tp,
                    {
                        "t_s": tp,
                        "name": "ATTITUDE_QUATERNION",
                        "time_boot_s": 100.0 + t,
                        "q_world_body": [float(c) for c in q_px4],
                        "omega_body_radps": [0.0, 0.0, 0.0],
                    },
                )
    return path


@pytest.mark.parametrize("offset_deg", [23.4, -170.0, 179.6, 0.0])
def test_yaw_offset_within_1_deg(tmp_path: Path, offset_deg: float) -> None:
    est = estimate_yaw_offset(load_log(yaw_log(tmp_path / "yaw.mcap", offset_deg)))
    err = (est.offset_deg - offset_deg + 180.0) % 360.0 - 180.0
    assert abs(err) <= 1.0
    assert est.residual_tilt_deg < 2.0 and est.samples > 150


def test_calibrate_mocap_updates_yaw_offset(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    d = calibration_copy(tmp_path)
    log = yaw_log(tmp_path / "yaw.mcap", 12.5)
    assert run_cmd(["calibrate", "mocap", str(log), "--calibration", str(d), "--write"]) == 0
    data = tomllib.loads((d / "mocap.toml").read_text())
    assert abs(data["frame"]["yaw_offset_deg"] - 12.5) <= 1.0
    prov = read_provenance(load_table(d / "mocap.toml"))
    assert prov.log == str(log) and "calibrate mocap" in prov.method
    assert "+yaw_offset_deg = 12." in capsys.readouterr().out


def test_yaw_offset_needs_px4_attitude(hover_log: Path) -> None:
    with pytest.raises(GroundstationError, match="/vehicle/telemetry"):
        estimate_yaw_offset(load_log(hover_log))


def test_calibrate_reads_one_vehicle_of_a_fleet_log(
    hover_log: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A fleet log holds every vehicle's channels under /<name>: each vehicle is its own
    airframe, so the vehicle must be named; the named one calibrates as its own log would."""
    raw = read_log(hover_log)
    fleet = tmp_path / "fleet.mcap"
    meta = {k: dict(v) for k, v in raw.metadata.items()}
    meta["formation"] = {"vehicles": json.dumps([{"name": "quad1"}, {"name": "quad2"}])}
    with LogWriter(fleet, meta) as w:
        for t, topic, m in raw.merged():
            for name in ("quad1", "quad2"):
                w.write(f"/{name}{topic}", t, m)
    d = calibration_copy(tmp_path)
    with pytest.raises(UsageError, match=r"give --vehicle NAME \(vehicles: quad1, quad2\)"):
        run_cmd(["calibrate", "hover", str(fleet), "--calibration", str(d)])
    with pytest.raises(GroundstationError, match="quad7"):
        run_cmd(["calibrate", "hover", str(fleet), "--calibration", str(d), "--vehicle", "quad7"])
    argv = ["calibrate", "hover", str(fleet), "--calibration", str(d), "--vehicle", "quad2"]
    assert run_cmd([*argv, "--write"]) == 0
    params, _ = load_vehicle(d / "vehicle.toml")
    assert abs(params.hover_throttle - TRUE_HOVER) <= 0.02 * TRUE_HOVER
