"""External vision as the live service sends it: the estimator's velocity and covariances from
the mocap noise (through a real link to a fake vehicle)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from test_px4_link import FakeClock, connected, fast_config, run

from groundstation.core.estimator import EstimatorConfig, PoseEstimator
from groundstation.core.signals import PoseSample
from groundstation.edges.mavlink.link_config import VisionConfig
from groundstation.edges.mavlink.wire import dialect as mavlink2
from groundstation.live.vision import send_vision, vision_link_config

EST = EstimatorConfig(position_std_m=0.002, accel_psd=4.0, initial_velocity_std_mps=1.0)


def test_ev_messages_carry_finite_velocity_and_covariance() -> None:
    """A vehicle moving east at 0.5 m/s facing east (ENU yaw 0): after 1 s of 120 Hz poses the
    ODOMETRY carries the estimator's velocity in body FRD (forward = +x), its variance, and the
    mocap position variance; frames as PX4's handle_message_odometry reads them."""
    clock = FakeClock(0.0)
    est = PoseEstimator(EST)
    cfg = vision_link_config(fast_config(vision=VisionConfig(rate_hz=40.0)), EST)
    assert cfg.vision.position_std_m == EST.position_std_m

    async def body() -> None:
        async with connected(cfg, clock=clock) as (link, fake):
            sent = 0
            for k in range(121):
                t = k / 120.0
                clock.t_s = t + 0.002
                pose = PoseSample(t, np.array([0.5 * t, 0.0, 1.0]), np.array([1.0, 0, 0, 0]))
                est.update(pose)
                sent += send_vision(link, est, pose)
            odos = await fake.wait_for("ODOMETRY", count=sent)
            odo = odos[-1]
            assert odo.frame_id == mavlink2.MAV_FRAME_LOCAL_FRD
            assert odo.child_frame_id == mavlink2.MAV_FRAME_BODY_FRD
            v = est.estimate(1.0)
            assert v is not None
            assert (odo.vx, odo.vy, odo.vz) == pytest.approx(
                (v.v_world_mps[0], -v.v_world_mps[1], -v.v_world_mps[2]), abs=1e-5
            )
            assert odo.vx == pytest.approx(0.5, abs=0.02)  # the estimator converged
            std = est.velocity_std_mps
            # shrunk from its initial 1-sigma to the steady state of 120 Hz poses
            assert std is not None and 0.0 < std < 0.5 * EST.initial_velocity_std_mps
            vc, pc = odo.velocity_covariance, odo.pose_covariance
            assert [vc[i] for i in (0, 6, 11)] == pytest.approx([std**2] * 3, rel=1e-4)
            assert [pc[i] for i in (0, 6, 11)] == pytest.approx([EST.position_std_m**2] * 3)
            # Off-diagonal terms are zero, not NaN: the matrices are known.
            assert pc[1] == 0.0 and vc[1] == 0.0
            for o in odos:
                assert all(math.isfinite(x) for x in (o.vx, o.vy, o.vz))
                assert math.isfinite(o.velocity_covariance[0])
                assert math.isfinite(o.pose_covariance[0])

    run(body())


def test_a_configured_vision_noise_wins_over_the_estimators() -> None:
    cfg = fast_config(vision=VisionConfig(position_std_m=0.01))
    assert vision_link_config(cfg, EST) is cfg
