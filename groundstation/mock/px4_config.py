"""Configuration of the mock PX4: behaviour constants, the parameter table it serves (names and
defaults as PX4's), and the telemetry rates."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from groundstation.edges.mavlink.wire import ParamType


@dataclass(frozen=True)
class BatteryConfig:
    """A slowly draining LiPo."""

    cells: int = 3
    """Cells in series."""
    capacity_mah: float = 1500.0
    """Capacity, mAh."""
    idle_current_a: float = 0.4
    """Current drawn disarmed (avionics), A."""
    hover_current_a: float = 5.0
    """Extra current at hover thrust, A (scales with (thrust / hover)^1.5)."""
    internal_resistance_ohm: float = 0.05
    """Pack resistance (voltage sag under load), ohm."""
    initial_remaining: float = 1.0
    """State of charge at boot, 0..1."""


@dataclass(frozen=True)
class ParamDef:
    """One PX4 parameter the mock holds."""

    name: str
    """PX4 name (<= 16 characters)."""
    default: float | int
    """Default value (int for INT32)."""
    param_type: ParamType
    """INT32 or REAL32."""


DEFAULT_PARAMS: tuple[ParamDef, ...] = (
    ParamDef("COM_OF_LOSS_T", 1.0, ParamType.REAL32),
    ParamDef("COM_OBL_RC_ACT", 4, ParamType.INT32),
    ParamDef("COM_FAIL_ACT_T", 0.0, ParamType.REAL32),
    ParamDef("COM_DISARM_LAND", 2.0, ParamType.REAL32),
    ParamDef("COM_DISARM_PRFLT", 10.0, ParamType.REAL32),
    ParamDef("COM_RC_IN_MODE", 4, ParamType.INT32),
    ParamDef("NAV_DLL_ACT", 0, ParamType.INT32),
    ParamDef("EKF2_EV_CTRL", 15, ParamType.INT32),
    ParamDef("EKF2_HGT_REF", 3, ParamType.INT32),
    ParamDef("EKF2_EV_DELAY", 0.0, ParamType.REAL32),
    ParamDef("EKF2_GPS_CTRL", 0, ParamType.INT32),
    ParamDef("MPC_THR_HOVER", 0.5, ParamType.REAL32),
    ParamDef("MPC_THR_MIN", 0.08, ParamType.REAL32),
    ParamDef("MPC_THR_MAX", 1.0, ParamType.REAL32),
    ParamDef("MPC_XY_P", 0.95, ParamType.REAL32),
    ParamDef("MPC_Z_P", 1.0, ParamType.REAL32),
    ParamDef("MPC_XY_VEL_P_ACC", 1.8, ParamType.REAL32),
    ParamDef("MPC_XY_VEL_I_ACC", 0.4, ParamType.REAL32),
    ParamDef("MPC_Z_VEL_P_ACC", 4.0, ParamType.REAL32),
    ParamDef("MPC_Z_VEL_I_ACC", 2.0, ParamType.REAL32),
    ParamDef("MPC_XY_VEL_MAX", 3.0, ParamType.REAL32),
    ParamDef("MPC_Z_VEL_MAX_UP", 1.5, ParamType.REAL32),
    ParamDef("MPC_Z_VEL_MAX_DN", 1.0, ParamType.REAL32),
    ParamDef("MPC_TILTMAX_AIR", 35.0, ParamType.REAL32),
    ParamDef("MPC_LAND_SPEED", 0.7, ParamType.REAL32),
    ParamDef("MPC_TKO_SPEED", 1.0, ParamType.REAL32),
    ParamDef("MIS_TAKEOFF_ALT", 1.0, ParamType.REAL32),
    ParamDef("RTL_RETURN_ALT", 1.5, ParamType.REAL32),
    ParamDef("MAV_SYS_ID", 1, ParamType.INT32),
    ParamDef("MAV_TYPE", 2, ParamType.INT32),
    ParamDef("SYS_AUTOSTART", 4001, ParamType.INT32),
)
"""The parameters the mock serves: the offboard/EKF2 ones a ground station checks, the
position-controller gains its ``px4`` baseline reads, and a few a GCS asks for at connect.
Values are a mocap lab's configuration (vision height, land on offboard loss, no RC)."""

DEFAULT_STREAM_RATES_HZ: tuple[tuple[str, float], ...] = (
    ("HEARTBEAT", 1.0),
    ("ATTITUDE_QUATERNION", 50.0),
    ("ATTITUDE", 25.0),
    ("LOCAL_POSITION_NED", 30.0),
    ("GLOBAL_POSITION_INT", 10.0),
    ("ALTITUDE", 10.0),
    ("EXTENDED_SYS_STATE", 5.0),
    ("SYS_STATUS", 2.0),
    ("BATTERY_STATUS", 1.0),
    ("ESTIMATOR_STATUS", 2.0),
    ("HOME_POSITION", 0.5),
    ("GPS_GLOBAL_ORIGIN", 1.0),
    ("TIMESYNC", 1.0),
)
"""Telemetry rates, close to PX4's onboard-mode link (SET_MESSAGE_INTERVAL changes them)."""


@dataclass(frozen=True)
class MockPx4Config:
    """Behaviour constants of the mock PX4 (PX4 parameters live in the parameter table)."""

    system_id: int = 1
    """MAVLink system id."""
    component_id: int = 1
    """MAVLink component id (autopilot)."""
    ev_alignment_s: float = 2.0
    """Vision must have been fused without a gap this long before arming is allowed, s."""
    ev_timeout_s: float = 0.4
    """Vision fusion stops this long after the last accepted sample, s (EKF2)."""
    ev_gate_m: float = 0.5
    """A vision sample this far from the true position is rejected, m (<= 0: no gate)."""
    offboard_engage_s: float = 1.0
    """Setpoints must have streamed this long before OFFBOARD can be entered armed, s."""
    offboard_gap_s: float = 0.5
    """A gap longer than this between setpoints restarts the stream count, s (PX4: >= 2 Hz)."""
    land_detector_delay_s: float = 1.0
    """Ground contact this long -> landed, s."""
    origin_z_jump_m: float = 0.0
    """PX4's local z (up) shifts by this when the global origin is set, m (real PX4 may jump)."""
    require_global_origin: bool = True
    """Refuse arming without a global origin (PX4 with vision as the only position source)."""
    require_vision: bool = True
    """Refuse arming until vision has been fused for ``ev_alignment_s``."""
    flight_sw_version: tuple[int, int, int] = (1, 15, 0)
    """PX4 version reported in AUTOPILOT_VERSION."""
    uid: int = 0x4D4F434B50583401
    """Hardware uid reported in AUTOPILOT_VERSION."""
    battery: BatteryConfig = field(default_factory=BatteryConfig)
    """Battery model."""
    param_overrides: tuple[tuple[str, float | int], ...] = ()
    """(name, value) pairs replacing :data:`DEFAULT_PARAMS` values at boot."""
    stream_rates_hz: tuple[tuple[str, float], ...] = DEFAULT_STREAM_RATES_HZ
    """(message name, Hz) of the telemetry streams (0 = off)."""

    def __post_init__(self) -> None:
        for name in (
            "ev_alignment_s",
            "ev_timeout_s",
            "offboard_engage_s",
            "offboard_gap_s",
            "land_detector_delay_s",
        ):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0.0):
                raise ValueError(f"mock px4: {name} = {v}: must be finite and >= 0")
        known = {p.name for p in DEFAULT_PARAMS}
        for name, _ in self.param_overrides:
            if name not in known:
                raise ValueError(f"mock px4: param_overrides {name!r}: unknown parameter")
