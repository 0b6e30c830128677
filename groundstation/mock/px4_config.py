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
    ParamDef("COM_LOW_BAT_ACT", 0, ParamType.INT32),
    ParamDef("BAT_LOW_THR", 0.15, ParamType.REAL32),
    ParamDef("BAT_CRIT_THR", 0.07, ParamType.REAL32),
    ParamDef("BAT_EMERGEN_THR", 0.05, ParamType.REAL32),
    ParamDef("EKF2_EV_CTRL", 15, ParamType.INT32),
    ParamDef("EKF2_HGT_REF", 3, ParamType.INT32),
    ParamDef("EKF2_EV_DELAY", 0.0, ParamType.REAL32),
    ParamDef("EKF2_EVP_NOISE", 0.1, ParamType.REAL32),
    ParamDef("EKF2_EVV_NOISE", 0.1, ParamType.REAL32),
    ParamDef("EKF2_EV_NOISE_MD", 0, ParamType.INT32),
    ParamDef("EKF2_ACC_NOISE", 0.35, ParamType.REAL32),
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
    ParamDef("MPC_MANTHR_MIN", 0.08, ParamType.REAL32),
    ParamDef("LNDMC_TRIG_TIME", 1.0, ParamType.REAL32),
    ParamDef("LNDMC_Z_VEL_MAX", 0.25, ParamType.REAL32),
    ParamDef("LNDMC_XY_VEL_MAX", 1.5, ParamType.REAL32),
    ParamDef("LNDMC_ROT_MAX", 20.0, ParamType.REAL32),
    ParamDef("MPC_LAND_SPEED", 0.7, ParamType.REAL32),
    ParamDef("MPC_TKO_SPEED", 1.0, ParamType.REAL32),
    ParamDef("MIS_TAKEOFF_ALT", 1.0, ParamType.REAL32),
    ParamDef("RTL_RETURN_ALT", 1.5, ParamType.REAL32),
    ParamDef("MAV_SYS_ID", 1, ParamType.INT32),
    ParamDef("MAV_TYPE", 2, ParamType.INT32),
    ParamDef("SYS_AUTOSTART", 4001, ParamType.INT32),
)
"""The parameters the mock serves: the offboard/EKF2 ones a ground station checks, the
position-controller gains its ``px4`` baseline reads, the land detector's (LNDMC_*), and a few a
GCS asks for at connect. Values are PX4 v1.15's defaults (``src/modules/ekf2/params_*.yaml``,
``src/modules/land_detector/land_detector_params_mc.c``, ``mc_pos_control``'s) except where a
mocap lab must set them (vision height EKF2_HGT_REF 3, vision fusion EKF2_EV_CTRL 15, no GPS,
land on offboard loss COM_OBL_RC_ACT 4, no RC COM_RC_IN_MODE 4)."""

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
    """Behaviour constants of the mock PX4 (PX4 parameters live in the parameter table).

    Time constants default to PX4 v1.15's; tests and CI shorten some (each says so)."""

    system_id: int = 1
    """MAVLink system id."""
    component_id: int = 1
    """MAVLink component id (autopilot)."""
    ekf2_fusion_delay_s: float = 30.0
    """EKF2 fuses no vision until this long after boot, s. PX4 v1.15.2 SIH with external vision
    as the only aiding source was measured at 28-40 s (EKF2 first aligns tilt and heading,
    then starts EV fusion and resets its position to vision); 30 s is in that range."""
    ev_alignment_s: float = 2.0
    """After vision fusion starts, EKF2's pre-flight innovation checks pass once vision has been
    fused without a gap this long, s (``EstimatorChecks``: "horizontal position unstable"
    until then); arming is refused meanwhile."""
    ev_timeout_s: float = 0.4
    """Vision fusion stops this long after the last accepted sample, s (EKF2)."""
    ev_gate_m: float = 0.5
    """A vision sample this far from the estimate is rejected, m (EKF2's innovation gate;
    <= 0: no gate)."""
    health_check_period_s: float = 0.1
    """Commander runs its health and arming checks (offboard signal, estimator) at 10 Hz, s;
    a mode switch or an arming request sees the state of the last run."""
    imu_accel_noise_mps2: float = 0.05
    """White noise of the accelerometer EKF2 propagates with, 1-sigma per axis at each step,
    m/s^2 (with the vision noise it sets how much the estimate wanders)."""
    imu_bias_mps2: tuple[float, float, float] = (0.02, -0.015, 0.01)
    """Accelerometer bias EKF2 has not learned, world ENU, m/s^2: against a high vision noise
    floor (EKF2_EVP_NOISE) it offsets the position and velocity estimate (about 2 cm and
    1.5 cm/s at 0.1 m; a tenth of that at 0.01 m)."""
    origin_z_jump_m: float = 0.0
    """PX4's local z (up) shifts by this when the global origin is set, m (real PX4 may jump)."""
    require_global_origin: bool = True
    """Refuse arming without a global origin (PX4 with vision as the only position source)."""
    require_vision: bool = True
    """Refuse arming until vision is fused and converged (False: the estimator is taken to know
    the true state at once; a test mode)."""
    foreign_messages: bool = True
    """Send, about once a second, the messages PX4 v1.15 streams that are outside the common
    dialect (LINK_NODE_STATUS 8, TIME_ESTIMATE_TO_TARGET 380, CURRENT_EVENT_SEQUENCE 411)."""
    seed: int = 0
    """Seeds the estimator's IMU noise."""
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
            "ekf2_fusion_delay_s",
            "ev_alignment_s",
            "ev_timeout_s",
            "health_check_period_s",
            "imu_accel_noise_mps2",
        ):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0.0):
                raise ValueError(f"mock px4: {name} = {v}: must be finite and >= 0")
        if not all(math.isfinite(b) and abs(b) <= 1.0 for b in self.imu_bias_mps2):
            raise ValueError(f"mock px4: imu_bias_mps2 = {self.imu_bias_mps2}: |b| <= 1 m/s^2")
        known = {p.name for p in DEFAULT_PARAMS}
        for name, _ in self.param_overrides:
            if name not in known:
                raise ValueError(f"mock px4: param_overrides {name!r}: unknown parameter")
