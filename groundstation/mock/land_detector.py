"""PX4's multicopter land detector as the mock plays it, after PX4 v1.15
``src/modules/land_detector/MulticopterLandDetector.cpp`` (and ``LandDetector.cpp``).

Three stages, each a hysteresis that needs its condition to hold for LNDMC_TRIG_TIME / 3 to turn
on and drops at once when it fails (``_set_hysteresis_factor(1)``: no distance sensor):

* **ground contact**: thrust at most 30 % of the way from MPC_THR_MIN to MPC_THR_HOVER, no
  vertical movement (|v_z| <= LNDMC_Z_VEL_MAX, widened 2.5x once landed), no horizontal movement
  (|v_xy| <= LNDMC_XY_VEL_MAX); with climb-rate control (position modes, AUTO) also a commanded
  descent faster than 1.1 LNDMC_Z_VEL_MAX until maybe-landed;
* **maybe landed**: thrust at most 10 % of that range (MPC_MANTHR_MIN + 0.01 without climb-rate
  control, e.g. attitude offboard), body x/y rate <= LNDMC_ROT_MAX (widened 2.5x once landed),
  and ground contact; without a vertical velocity estimate (vision lost) that minimum thrust
  held for 8 s instead;
* **landed**: maybe landed for another third.

Disarmed, every stage is true. Velocities are the estimator's (what PX4's land detector reads
from vehicle_local_position); without a valid estimate vertical movement counts as present.
Not modelled: free fall, ground effect.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from groundstation.core.rotations import Vec3


@dataclass(frozen=True)
class LandDetectorParams:
    """The parameters the land detector reads (PX4 names)."""

    trig_time_s: float
    """LNDMC_TRIG_TIME, s: all three stages."""
    z_vel_max_mps: float
    """LNDMC_Z_VEL_MAX, m/s."""
    xy_vel_max_mps: float
    """LNDMC_XY_VEL_MAX, m/s."""
    rot_max_radps: float
    """LNDMC_ROT_MAX, rad/s."""
    thr_min: float
    """MPC_THR_MIN, normalized."""
    thr_hover: float
    """MPC_THR_HOVER, normalized."""
    manthr_min: float
    """MPC_MANTHR_MIN, normalized."""


@dataclass(frozen=True)
class LandDetectorInput:
    """What the land detector sees at one update."""

    armed: bool
    """Motors armed."""
    thrust: float
    """Collective thrust setpoint, normalized (vehicle_thrust_setpoint)."""
    climb_rate_control: bool
    """The mode controls the climb rate (position, altitude and AUTO modes; not attitude
    offboard)."""
    vz_sp_down_mps: float
    """Trajectory setpoint vertical velocity, positive down, m/s (NaN if none)."""
    v_world_mps: Vec3 | None
    """Estimated velocity, world ENU, m/s; None without a valid local position."""
    w_body_radps: Vec3
    """Body rates, FLU, rad/s."""


_MINIMUM_THRUST_TIME_S = 8.0
"""MulticopterLandDetector's _minimum_thrust_8s_hysteresis: maybe landed without a vertical
velocity estimate, s."""


class _Hysteresis:
    """PX4's ``systemlib::Hysteresis`` with a delay only on false -> true."""

    def __init__(self, state: bool) -> None:
        self.state = state
        self._requested = state
        self._since = 0.0

    def update(self, requested: bool, t_s: float, delay_s: float) -> None:
        if requested != self._requested:
            self._requested = requested
            self._since = t_s
        if not requested:
            self.state = False
        elif not self.state and t_s - self._since >= delay_s:
            self.state = True


class LandDetector:
    """The three stages on a clock given by the caller (PX4 runs it at 50 Hz)."""

    def __init__(self) -> None:
        self._ground_contact = _Hysteresis(True)
        self._maybe_landed = _Hysteresis(True)
        self._landed = _Hysteresis(True)
        self._minimum_thrust_8s = _Hysteresis(False)

    @property
    def ground_contact(self) -> bool:
        """Stage 1."""
        return self._ground_contact.state

    @property
    def maybe_landed(self) -> bool:
        """Stage 2."""
        return self._maybe_landed.state

    @property
    def landed(self) -> bool:
        """Stage 3 (what EXTENDED_SYS_STATE reports and COM_DISARM_LAND waits for)."""
        return self._landed.state

    def update(self, t_s: float, i: LandDetectorInput, p: LandDetectorParams) -> None:
        """One update at ``t_s``."""
        delay = p.trig_time_s / 3.0
        landed = self._landed.state
        if i.v_world_mps is None:
            vertical_movement, horizontal_movement = True, False
        else:
            vz_max = p.z_vel_max_mps * (2.5 if landed else 1.0)
            vertical_movement = abs(i.v_world_mps[2]) > vz_max
            horizontal_movement = math.hypot(i.v_world_mps[0], i.v_world_mps[1]) > p.xy_vel_max_mps
        low_thrust = i.thrust <= p.thr_min + (p.thr_hover - p.thr_min) * 0.3
        contact = low_thrust
        if i.climb_rate_control and not (self._maybe_landed.state or landed):
            contact = contact and (
                math.isfinite(i.vz_sp_down_mps) and i.vz_sp_down_mps >= 1.1 * p.z_vel_max_mps
            )
        contact = not i.armed or (contact and not horizontal_movement and not vertical_movement)
        if i.climb_rate_control:
            min_thrust = p.thr_min + (p.thr_hover - p.thr_min) * 0.1
        else:
            min_thrust = p.manthr_min + 0.01
        rot_max = p.rot_max_radps * (2.5 if landed else 1.0)
        rotating = math.hypot(i.w_body_radps[0], i.w_body_radps[1]) > rot_max
        minimum_thrust_now = i.thrust <= min_thrust
        self._minimum_thrust_8s.update(minimum_thrust_now, t_s, _MINIMUM_THRUST_TIME_S)
        if i.v_world_mps is not None:
            settled = self._ground_contact.state
        else:
            settled = self._minimum_thrust_8s.state
        maybe = not i.armed or (minimum_thrust_now and not rotating and settled)
        # Every condition reads the stages as they were (LandDetector::Run), then all update.
        landed_now = not i.armed or self._maybe_landed.state
        self._ground_contact.update(contact, t_s, delay)
        self._maybe_landed.update(maybe, t_s, delay)
        self._landed.update(landed_now, t_s, delay)
