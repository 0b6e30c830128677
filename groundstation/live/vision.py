"""External vision as the live service sends it: the mocap pose with the estimator's velocity,
and covariances from the mocap noise model.

EKF2 fuses vision velocity only if the ODOMETRY carries one (EKF2_EV_CTRL bit 2), and with
EKF2_EV_NOISE_MD = 0 it weights the vision data by the message's covariance (never better than
EKF2_EVP_NOISE / EKF2_EVV_NOISE). The position 1-sigma is the mocap noise the estimator is
configured with (``[estimator] position_std_m``) unless the link's vision config names one; the
velocity 1-sigma is the estimator's own, per pose.
"""

from __future__ import annotations

from dataclasses import replace

from groundstation.core.estimator import EstimatorConfig, PoseEstimator
from groundstation.core.signals import PoseSample
from groundstation.edges.mavlink.link_config import Px4LinkConfig
from groundstation.edges.mavlink.px4_link import Px4Link


def vision_link_config(link: Px4LinkConfig, estimator: EstimatorConfig) -> Px4LinkConfig:
    """``link`` with the vision position noise taken from the estimator's mocap noise where the
    link's vision config leaves it unknown."""
    vision = link.vision
    if vision.position_std_m is not None:
        return link
    return replace(link, vision=replace(vision, position_std_m=estimator.position_std_m))


def send_vision(link: Px4Link, estimator: PoseEstimator, pose: PoseSample) -> bool:
    """Forward ``pose`` (already taken by ``estimator``) with the estimator's velocity at the
    pose's instant and its 1-sigma; True if sent."""
    est = estimator.estimate(pose.t_s)
    if est is None:
        return link.send_vision_pose(pose)
    return link.send_vision_pose(pose, est.v_world_mps, velocity_std_mps=estimator.velocity_std_mps)
