"""Controller names -> instances, so every driver builds controllers the same way."""

from __future__ import annotations

from groundstation.core.controllers.base import PositionController
from groundstation.core.controllers.lqr import LqrController
from groundstation.core.controllers.mpc import build_mpc
from groundstation.core.controllers.mpc import drag_per_s_of as drag_per_s
from groundstation.core.controllers.pid import PidController
from groundstation.core.controllers.suite import ControllersConfig
from groundstation.core.controllers.tube_mpc import build_tube_mpc
from groundstation.core.controllers.tube_mpc_adaptive import build_tube_mpc_adaptive
from groundstation.core.controllers.tube_mpc_dob import build_tube_mpc_dob
from groundstation.core.missions import Mission
from groundstation.core.params import VehicleParams
from groundstation.errors import UsageError

CONTROLLERS = ("tube-mpc", "mpc", "lqr", "pid")
"""Position controllers the ground station runs itself."""

PX4_CONTROLLER = "px4"
"""PX4's own position control (the paper's fourth baseline): the ground station sends the
reference as position/velocity/acceleration setpoints and PX4's cascade
(``core/controllers/px4_position.py``) flies them, so it has no :class:`PositionController`
here; each driver wires it (live: position targets; fast sim: the cascade on an EKF2-like
estimate; replay: the cascade on the logged estimates)."""

OBSERVER_CONTROLLERS = ("tube-mpc-dob", "tube-mpc-adaptive")
"""Tube-MPC with a disturbance observer, and with an adaptive tube (fast-sim drivers)."""

SIM_CONTROLLERS = (*CONTROLLERS, *OBSERVER_CONTROLLERS, PX4_CONTROLLER)
"""What ``sim``, ``campaign`` and ``replay`` fly."""


def make_controller(
    name: str, config: ControllersConfig, params: VehicleParams, mission: Mission
) -> PositionController:
    """Build controller ``name`` for ``mission`` (its rate sets the control period)."""
    period_s = 1.0 / mission.rate_hz
    if name == "pid":
        return PidController(config.pid, period_s, drag_per_s(params))
    if name == "lqr":
        return LqrController(config.lqr, period_s, drag_per_s(params))
    bounds = mission.state_bounds_m()  # the geofence, cut by the mission's keep-out walls
    if name == "mpc":
        return build_mpc(config.mpc, params, period_s, bounds)
    if name == "tube-mpc":
        return build_tube_mpc(config.tube_mpc, params, period_s, config.disturbance, bounds)
    if name == "tube-mpc-dob":
        w = config.disturbance
        return build_tube_mpc_dob(config.tube_mpc_dob, config.tube_mpc, params, period_s, w, bounds)
    if name == "tube-mpc-adaptive":
        w = config.disturbance
        cfg = config.tube_mpc_adaptive
        return build_tube_mpc_adaptive(cfg, config.tube_mpc, params, period_s, w, bounds)
    if name == PX4_CONTROLLER:
        raise UsageError(
            f"--controller {name!r}: PX4's own position control, flown by the driver on PX4's "
            "cascade, not built here"
        )
    raise UsageError(
        f"--controller {name!r}: unknown controller (allowed: {', '.join(CONTROLLERS)})"
    )
