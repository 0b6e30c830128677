"""``groundstation tube``: the numbers it prints are the design's, in text and JSON."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import pytest

from groundstation.cli import tube as cmd_tube
from groundstation.core.controllers.mpc import drag_per_s_of
from groundstation.core.controllers.mpc_config import TubeMpcConfig
from groundstation.core.params import PAPER_VEHICLE
from groundstation.core.tube import DisturbanceSet, design_tube


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser()
    cmd_tube.register(p.add_subparsers())
    return p


def calibration(tmp_path: Path, lower: float = -0.5, upper: float = 0.6) -> Path:
    (tmp_path / "disturbance.toml").write_text(
        f"[sigma]\nlower_mps2 = [{lower}, {lower}, {lower}]\n"
        f'upper_mps2 = [{upper}, {upper}, {upper}]\nnote = "test bound"\n',
        encoding="utf-8",
    )
    return tmp_path


def test_json_output_matches_the_design(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    d = calibration(tmp_path, -0.3, 0.4)
    args = parser().parse_args(["tube", "--json", "--calibration", str(d)])
    assert args.func(args) == 0
    report = json.loads(capsys.readouterr().out)
    drag = drag_per_s_of(PAPER_VEHICLE)
    design = design_tube(TubeMpcConfig(), drag, 1.0 / 30.0, DisturbanceSet((-0.3,) * 3, (0.4,) * 3))
    assert len(report["axes"]) == 3
    for got, ax in zip(report["axes"], design.axes, strict=True):
        np.testing.assert_allclose(got["K"], ax.K.reshape(-1))
        np.testing.assert_allclose(got["S_position_m"], [ax.S_box.lower[0], ax.S_box.upper[0]])
        np.testing.assert_allclose(got["U_bar_mps2"], [ax.U_bar.lower[0], ax.U_bar.upper[0]])
        np.testing.assert_allclose(
            got["X_bar_velocity_mps"], [ax.X_bar.lower[1], ax.X_bar.upper[1]]
        )
        assert got["sigma_bounds_mps2"] == [-0.3, 0.4]
        assert got["epsilon"] <= got["epsilon_requested"]
    assert report["paper_S_m"] == [-0.527, 0.527]
    assert report["computation_time_s"] > 0.0
    assert any("test bound" in n for n in report["inputs"])


def test_text_output_names_every_part(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    args = parser().parse_args(["tube", "--calibration", str(calibration(tmp_path))])
    assert args.func(args) == 0
    out = capsys.readouterr().out
    for part in (
        "K = [",
        "W = B_d",
        "S: position error",
        "X_bar = X - S",
        "U_bar",
        "epsilon",
        "computation time",
        "paper: S = [-0.527, 0.527]",
    ):
        assert part in out


def test_cli_reports_a_bad_disturbance_file_in_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from groundstation.cli.main import main

    d = calibration(tmp_path, 0.7, 0.6)
    assert main(["tube", "--calibration", str(d)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "empty" in err


def test_json_prints_the_augmented_gain_and_tube_with_the_integral_law(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    d = calibration(tmp_path)
    base = "horizon_np = 10\ncontrol_horizon_nc = 5\nq = [3.0, 0.0, 0.0, 1.0]\nr = 0.1\n"
    (d / "controllers.toml").write_text(
        f'[tube_mpc]\n{base}u_max_mps2 = 3.5\nv_max_mps = 2.0\nancillary = "integral"\n',
        encoding="utf-8",
    )
    args = parser().parse_args(["tube", "--json", "--calibration", str(d)])
    assert args.func(args) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["ancillary"] == "integral" and report["integral_weight"] == 3.0
    design = design_tube(
        TubeMpcConfig(ancillary="integral"),
        drag_per_s_of(PAPER_VEHICLE),
        1.0 / 30.0,
        DisturbanceSet((-0.5,) * 3, (0.6,) * 3),
    )
    for got, ax in zip(report["axes"], design.axes, strict=True):
        assert len(got["K"]) == 3 and got["ancillary"] == "integral"
        np.testing.assert_allclose(got["K"], ax.K.reshape(-1))
        np.testing.assert_allclose(got["K_x"], ax.K.reshape(-1)[:2])
        assert got["K_z"] == pytest.approx(ax.K[0, 2])
        np.testing.assert_allclose(got["A_aug"][2], [1.0 / 30.0, 0.0, 1.0])
        np.testing.assert_allclose(got["S_integrator_ms"], [ax.S_box.lower[2], ax.S_box.upper[2]])
        np.testing.assert_allclose(got["S_position_m"], [ax.S_box.lower[0], ax.S_box.upper[0]])
        np.testing.assert_allclose(got["U_bar_mps2"], [ax.U_bar.lower[0], ax.U_bar.upper[0]])
        assert len(got["S_center"]) == 3 and got["S_generators"] == ax.S.n_generators
        # the printed points are S's extreme points: each attains S's support in some direction
        pts = np.array(got["S_vertices_sample"])
        assert pts.shape == (26, 3)
        dirs = cmd_tube.DIRECTIONS_3D
        np.testing.assert_allclose(
            np.sum(pts * dirs, axis=1), ax.S.support_many(dirs), rtol=1e-9, atol=1e-12
        )
        assert got["S_pv_vertices"] > 0 and len(got["S_pv_vertices_sample"][0]) == 2
    assert "integrator" in report["explanation"]


def test_text_output_names_the_integral_parts(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    d = calibration(tmp_path)
    base = "horizon_np = 10\ncontrol_horizon_nc = 5\nq = [3.0, 0.0, 0.0, 1.0]\nr = 0.1\n"
    (d / "controllers.toml").write_text(
        f'[tube_mpc]\n{base}u_max_mps2 = 3.5\nv_max_mps = 2.0\nancillary = "integral"\n',
        encoding="utf-8",
    )
    args = parser().parse_args(["tube", "--calibration", str(d)])
    assert args.func(args) == 0
    out = capsys.readouterr().out
    for part in ("ancillary law: integral", "K_aug = [", "A_aug", "integrator [", "proj_(p,v) S"):
        assert part in out
