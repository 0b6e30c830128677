"""The mock PX4 on the ground: its land detector fed as PX4 feeds MulticopterLandDetector
(thrust setpoint, EKF2's velocity, body rates, the mode's climb-rate control and descent
setpoint), take-off and landing as commander records them, and commander's auto-disarm
(``Commander::checkForAutoDisarm``: COM_DISARM_LAND after landing, COM_DISARM_PRFLT after arming
without taking off).

A base class of :class:`~groundstation.mock.px4.MockPx4`, whose state it declares.
"""

from __future__ import annotations

import math

from groundstation.core.rotations import Vec3
from groundstation.core.vehicle import RigidBodyState, SimulatedVehicle, VehicleCommand
from groundstation.edges.mavlink import px4_modes as modes
from groundstation.edges.mavlink.px4_modes import AUTO_RTL, TERMINATION, Px4Mode
from groundstation.edges.mavlink.vehicle_messages import PositionTargetIn
from groundstation.edges.mavlink.wire import Severity
from groundstation.mock.land_detector import LandDetector, LandDetectorInput, LandDetectorParams


class Px4Ground:
    """Land detector wiring and auto-disarm."""

    _vehicle: SimulatedVehicle
    _land: LandDetector
    _armed: bool
    _armed_t: float
    _mode: Px4Mode
    _landed: bool
    _landed_since: float
    _have_taken_off: bool
    _rtl_landing: bool
    _sp_kind: str | None
    _pos_sp: PositionTargetIn | None
    _command: VehicleCommand
    _hold_p_world: Vec3

    def param(self, name: str) -> float | int:
        raise NotImplementedError

    def position_valid(self, t_s: float) -> bool:
        raise NotImplementedError

    def _nav_state(self, t_s: float) -> RigidBodyState:
        raise NotImplementedError

    def _event(self, t_s: float, text: str, severity: Severity | None = None) -> None:
        raise NotImplementedError

    def _disarm(self, t_s: float, reason: str) -> None:
        raise NotImplementedError

    def _land_detector(self, t_s: float) -> None:
        s = self._vehicle.state
        pos_ok = self.position_valid(t_s)
        climb_rate_control = not (
            self._mode == TERMINATION
            or (self._mode == modes.OFFBOARD and self._sp_kind == "attitude")
        )
        self._land.update(
            t_s,
            LandDetectorInput(
                armed=self._armed,
                thrust=self._command.thrust_normalized,
                climb_rate_control=climb_rate_control,
                vz_sp_down_mps=self._vz_setpoint_down(),
                v_world_mps=self._nav_state(t_s).v_world_mps if pos_ok else None,
                w_body_radps=s.w_body_radps,
            ),
            LandDetectorParams(
                trig_time_s=float(self.param("LNDMC_TRIG_TIME")),
                z_vel_max_mps=float(self.param("LNDMC_Z_VEL_MAX")),
                xy_vel_max_mps=float(self.param("LNDMC_XY_VEL_MAX")),
                rot_max_radps=math.radians(float(self.param("LNDMC_ROT_MAX"))),
                thr_min=float(self.param("MPC_THR_MIN")),
                thr_hover=float(self.param("MPC_THR_HOVER")),
                manthr_min=float(self.param("MPC_MANTHR_MIN")),
            ),
        )
        if self._land.landed and not self._landed:
            self._landed = True
            self._landed_since = t_s
            self._event(t_s, "landed")
        elif not self._land.landed and self._landed:
            self._landed = False
            self._event(t_s, "takeoff detected")
        if self._armed and not self._landed:
            # Commander: _have_taken_off_since_arming once the land detector says not landed.
            self._have_taken_off = True

    def _vz_setpoint_down(self) -> float:
        """The trajectory setpoint's vertical velocity, positive down (PX4's NED), m/s."""
        if self._mode == modes.AUTO_LAND or (self._mode == AUTO_RTL and self._rtl_landing):
            return float(self.param("MPC_LAND_SPEED"))
        if self._mode == modes.OFFBOARD and self._sp_kind == "position" and self._pos_sp:
            return -self._pos_sp.v_world_mps[2]
        return math.nan

    def _auto_disarm(self, t_s: float) -> None:
        if not self._armed or not self._landed:
            return
        if self._have_taken_off:
            delay = float(self.param("COM_DISARM_LAND"))
            if delay > 0.0 and t_s - self._landed_since >= delay:
                self._disarm(t_s, "landing")
        else:
            delay = float(self.param("COM_DISARM_PRFLT"))
            if delay > 0.0 and t_s - self._armed_t >= delay:
                self._disarm(t_s, "auto preflight disarming")
