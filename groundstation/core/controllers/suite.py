"""The configuration of every controller and loop, as one value (loaded from controllers.toml)."""

from __future__ import annotations

from dataclasses import dataclass, field

from groundstation.core.adaptive_tube import AdaptiveTubeConfig
from groundstation.core.attitude.cfo_mcc import DEFAULT_CFO_MCC, CfoMccConfig
from groundstation.core.attitude.px4_like import Px4AttitudeConfig
from groundstation.core.controllers.lqr import LqrConfig
from groundstation.core.controllers.mpc_config import MpcConfig, TubeMpcConfig
from groundstation.core.controllers.pid import PidConfig
from groundstation.core.controllers.tube_mpc_dob import TubeMpcDobConfig
from groundstation.core.estimator import EstimatorConfig
from groundstation.core.tube import DisturbanceSet

PAPER_DISTURBANCE = DisturbanceSet(
    sigma_lower_mps2=(-0.5, -0.5, -0.5),
    sigma_upper_mps2=(0.6, 0.6, 0.6),
    note="paper: sigma_i = 0.5 sin(0.1 t) + rand(0, 0.1) on x, y, z",
    origin="embedded default",
)
"""The paper's sigma bound, used when calibration/disturbance.toml is absent."""


@dataclass(frozen=True)
class ControllersConfig:
    """Every controller's configuration (defaults: the paper's values where it gives them)."""

    pid: PidConfig = field(default_factory=PidConfig)
    """Cascaded PID."""
    lqr: LqrConfig = field(default_factory=LqrConfig)
    """LQR."""
    mpc: MpcConfig = field(default_factory=MpcConfig)
    """MPC baseline (no tube)."""
    tube_mpc: TubeMpcConfig = field(default_factory=TubeMpcConfig)
    """Tube-MPC."""
    tube_mpc_dob: TubeMpcDobConfig = field(default_factory=TubeMpcDobConfig)
    """Tube-MPC with the disturbance observer (the nominal problem is ``tube_mpc``'s)."""
    tube_mpc_adaptive: AdaptiveTubeConfig = field(default_factory=AdaptiveTubeConfig)
    """Tube-MPC with the adaptive tube (the tube and nominal problem are ``tube_mpc``'s)."""
    disturbance: DisturbanceSet = PAPER_DISTURBANCE
    """Bound of the position disturbance sigma (the tube's W), from calibration/disturbance.toml."""
    estimator: EstimatorConfig = field(default_factory=EstimatorConfig)
    """Pose Kalman filter."""
    px4_attitude: Px4AttitudeConfig = field(default_factory=Px4AttitudeConfig)
    """Simulated vehicle's PX4-like attitude loop."""
    cfo_mcc: CfoMccConfig = DEFAULT_CFO_MCC
    """Simulated vehicle's CFO-MCC attitude loop (the paper's)."""
    text: str = ""
    """The file's text (recorded in log metadata)."""
