"""The public pipeline API (groundstation/api.py): the same setpoints as the core pieces wired by
hand, frames and units as documented, one-line errors for bad input."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from groundstation.api import CONTROLLER_NAMES, build_pipeline
from groundstation.config.calibration_dir import load_calibration
from groundstation.config.mission_loader import load_mission
from groundstation.core.controllers.registry import CONTROLLERS, make_controller
from groundstation.core.estimator import PoseEstimator
from groundstation.core.missions import Reference
from groundstation.core.params import GRAVITY_MPS2
from groundstation.core.pipeline import ControlPipeline
from groundstation.core.rotations import euler_to_quat, quat_to_matrix
from groundstation.core.signals import PoseSample
from groundstation.errors import UsageError

REPO = Path(__file__).resolve().parents[1]
CIRCLE = REPO / "missions" / "circle.toml"
CALIBRATION = REPO / "calibration"


def _poses(n: int) -> list[tuple[float, np.ndarray, np.ndarray]]:
    """A pose stream at 120 Hz wandering near the circle's start point, tilted a little."""
    start = Reference(load_mission(CIRCLE)).start_position()
    out = []
    for i in range(n):
        t = i / 120.0
        p = start + np.array([0.02 * np.sin(3 * t), -0.01 * t, 0.03 * np.cos(2 * t) - 0.03])
        q = euler_to_quat(0.02 * np.sin(t), -0.01, 0.05 * t)
        out.append((t, p, q))
    return out


@pytest.mark.parametrize("name", CONTROLLERS)
def test_setpoints_are_the_core_pipelines_wired_by_hand(name: str) -> None:
    api = build_pipeline(CIRCLE, name, CALIBRATION, trial_start_s=0.25)
    mission = load_mission(CIRCLE)
    cal = load_calibration(str(CALIBRATION))
    ctrl = make_controller(name, cal.controllers, cal.params, mission)
    by_hand = ControlPipeline(
        Reference(mission), ctrl, PoseEstimator(cal.controllers.estimator), cal.params
    )
    compared = 0
    for i, (t, p, q) in enumerate(_poses(240)):
        assert api.pose(t, p, q)
        by_hand.on_pose(PoseSample(t, p, q))
        if i % 4 == 0:
            sp = api.step(t)
            res = by_hand.tick(t, t - 0.25)
            assert sp is not None and res is not None
            assert sp.mission_t_s == pytest.approx(t - 0.25, abs=1e-12)
            np.testing.assert_allclose(sp.q_world_body, res.setpoint.q_world_body, atol=1e-9)
            assert sp.thrust_n == pytest.approx(res.setpoint.thrust_n, abs=1e-9)
            np.testing.assert_allclose(sp.a_world_mps2, res.output.a_world_mps2, atol=1e-9)
            assert sp.diagnostics.status == res.output.diagnostics.status
            compared += 1
    assert compared == 60


@pytest.mark.parametrize("name", CONTROLLER_NAMES)
def test_hovering_on_the_reference_asks_for_hover_thrust_level(name: str) -> None:
    """At rest on the circle's start point (where the reference holds before the trial), every
    controller asks for about m g, level, at the mission's heading; normalized as PX4 wants."""
    pipe = build_pipeline(CIRCLE, name, CALIBRATION, trial_start_s=10.0)
    start = pipe.reference.start_position()
    q_level = euler_to_quat(0.0, 0.0, pipe.mission.yaw_rad)
    assert pipe.step(0.0) is None  # no pose yet: nothing to send
    sp = None
    for i in range(60):
        t = i / 120.0
        pipe.pose(t, start, q_level)
        if i % 4 == 0:
            sp = pipe.step(t)
    assert sp is not None
    hover = pipe.params.mass_kg * GRAVITY_MPS2
    assert sp.thrust_n == pytest.approx(hover, rel=0.02)
    assert sp.thrust_normalized == pytest.approx(pipe.params.hover_throttle, rel=0.02)
    assert 0.0 <= sp.thrust_normalized <= 1.0
    # Same rotation up to sign, within a small tilt.
    assert abs(float(np.dot(sp.q_world_body, q_level))) == pytest.approx(1.0, abs=1e-3)
    assert np.linalg.norm(sp.estimate.p_world_m - start) < 1e-6


def test_scalar_last_quaternion_is_the_same_rotation() -> None:
    pipe = build_pipeline(CIRCLE, "lqr", CALIBRATION)
    for t, p, q in _poses(40):
        pipe.pose(t, p + np.array([0.3, -0.2, 0.1]), q)
    sp = pipe.step(40 / 120.0)
    assert sp is not None
    r_scipy = Rotation.from_quat(sp.q_world_body_xyzw).as_matrix()
    np.testing.assert_allclose(r_scipy, quat_to_matrix(sp.q_world_body), atol=1e-12)
    # Tilted away from the error (the controller pulls back towards the reference).
    assert r_scipy[:, 2][0] < 0.0 and r_scipy[:, 2][1] > 0.0


def test_bad_input_is_one_clear_error() -> None:
    with pytest.raises(UsageError, match="allowed: tube-mpc"):
        build_pipeline(CIRCLE, "nope", CALIBRATION)
    pipe = build_pipeline(CIRCLE, "pid", CALIBRATION)
    with pytest.raises(ValueError, match="w, x, y, z"):
        pipe.pose(0.0, (0.0, 0.0, 1.0), (0.0, 0.0, 1.0))
    with pytest.raises(ValueError, match="finite"):
        pipe.pose(0.0, (0.0, float("nan"), 1.0), (1.0, 0.0, 0.0, 0.0))
    assert pipe.pose(1.0, (0.0, 0.0, 1.0), (2.0, 0.0, 0.0, 0.0))  # normalized on the way in
    assert not pipe.pose(1.0, (0.0, 0.0, 1.0), (1.0, 0.0, 0.0, 0.0))  # not newer: refused


def test_reset_forgets_poses_and_state() -> None:
    pipe = build_pipeline(CIRCLE, "tube-mpc", CALIBRATION)
    for t, p, q in _poses(20):
        pipe.pose(t, p, q)
    first = pipe.step(20 / 120.0)
    assert first is not None
    pipe.reset()
    assert pipe.step(21 / 120.0) is None
    for t, p, q in _poses(20):
        pipe.pose(t, p, q)
    again = pipe.step(20 / 120.0)
    assert again is not None
    assert again.thrust_n == pytest.approx(first.thrust_n, abs=1e-9)


def test_a_formation_flies_the_named_vehicles_own_mission() -> None:
    formation = REPO / "missions" / "formation_circle.toml"
    with pytest.raises(UsageError, match=r"name the vehicle to fly.*quad1, quad2, quad3"):
        build_pipeline(formation, "pid", CALIBRATION)
    with pytest.raises(UsageError, match="no vehicle 'quad9'"):
        build_pipeline(formation, "pid", CALIBRATION, vehicle="quad9")
    with pytest.raises(UsageError, match="is no formation"):
        build_pipeline(CIRCLE, "pid", CALIBRATION, vehicle="quad1")
    shared = Reference(load_mission(formation)).start_position()
    for name, dx in (("quad1", -1.2), ("quad3", 1.2)):
        pipe = build_pipeline(formation, "pid", CALIBRATION, vehicle=name)
        start = Reference(pipe.mission).start_position()
        np.testing.assert_allclose(start - shared, [dx, 0.0, 0.0], atol=1e-12)
