"""What the mock PX4 sends unasked: its telemetry streams (rates as PX4's onboard link, changed
by SET_MESSAGE_INTERVAL as in PX4's ``src/modules/mavlink/mavlink_main.cpp``), the messages they
carry, the battery model behind SYS_STATUS / BATTERY_STATUS, and the commander's battery
failsafe.

A base class of :class:`~groundstation.mock.px4.MockPx4`: it reads the commander's state, which
the class body declares.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from groundstation.core.rotations import Vec3, yaw_of_quat
from groundstation.core.vehicle import RigidBodyState, SimulatedVehicle, VehicleCommand
from groundstation.edges.mavlink import px4_modes as modes
from groundstation.edges.mavlink.px4_modes import AUTO_RTL, AUTO_TAKEOFF, Px4Mode
from groundstation.edges.mavlink.vehicle_messages import (
    AltitudeOut,
    AttitudeOut,
    AttitudeQuaternionOut,
    AutopilotVersionOut,
    BatteryStatusOut,
    EstimatorStatusOut,
    ExtendedSysStateOut,
    GlobalPositionOut,
    GpsGlobalOriginOut,
    HeartbeatOut,
    HomePositionOut,
    LocalPositionOut,
    Outbound,
    SysStatusOut,
    TimesyncOut,
)
from groundstation.edges.mavlink.wire import (
    GlobalOrigin,
    LandedState,
    MavResult,
    Severity,
    SystemStatus,
    message_name,
)
from groundstation.mock.foreign_dialect import (
    ForeignMessage,
    current_event_sequence,
    link_node_status,
    time_estimate_to_target,
)
from groundstation.mock.px4_config import MockPx4Config

BATTERY_WARNING_NONE = 0
BATTERY_WARNING_LOW = 1
BATTERY_WARNING_CRITICAL = 2
BATTERY_WARNING_EMERGENCY = 3
"""PX4's battery_status.warning levels (uORB battery_status.msg)."""

EARTH_RADIUS_M = 6_371_000.0
"""Mean Earth radius for the flat-earth local <-> global conversion, m."""


@dataclass(frozen=True)
class Home:
    """Home position (set on arming)."""

    p_local_m: Vec3
    """Home in PX4's local frame, ENU axes, m."""
    yaw_rad: float
    """Heading at home, rad (ENU)."""


@dataclass
class _Stream:
    name: str
    default_hz: float
    hz: float
    next_t: float = 0.0


class Px4Telemetry:
    """Streams, message building and the battery of the mock PX4."""

    _c: MockPx4Config
    _vehicle: SimulatedVehicle
    _t_boot: float
    _streams: dict[str, _Stream]
    _outbox: list[Outbound]
    _armed: bool
    _mode: Px4Mode
    _failsafe: str | None
    _landed: bool
    _rtl_landing: bool
    _origin: GlobalOrigin | None
    _home: Home | None
    _ev_error_m: float
    _command: VehicleCommand
    _consumed_mah: float
    _current_a: float
    _remaining_override: float | None
    _next_foreign_t: float
    _event_sequence: int
    _t_last_step: float
    _battery_warning: int = BATTERY_WARNING_NONE
    """The battery warning level (PX4's battery_status.warning); it only rises while armed."""
    _battery_warning_at_arming: int = BATTERY_WARNING_NONE

    def position_valid(self, t_s: float) -> bool:
        raise NotImplementedError

    def ev_fused(self, t_s: float) -> bool:
        raise NotImplementedError

    def p_local_of_world(self, p_world_m: Vec3) -> Vec3:
        raise NotImplementedError

    def _nav_state(self, t_s: float) -> RigidBodyState:
        raise NotImplementedError

    def param(self, name: str) -> float | int:
        raise NotImplementedError

    def _event(self, t_s: float, text: str, severity: Severity | None = None) -> None:
        raise NotImplementedError

    def _enter_mode(self, t_s: float, mode: Px4Mode, *, user: bool) -> None:
        raise NotImplementedError

    def foreign_messages(
        self, t_s: float, messages_sent: int, messages_received: int
    ) -> list[ForeignMessage]:
        """The messages outside the common dialect due at ``t_s`` (about once a second, as PX4
        v1.15 streams them on its onboard link); empty if ``foreign_messages`` is off."""
        if not self._c.foreign_messages or t_s < self._next_foreign_t:
            return []
        self._next_foreign_t = max(self._next_foreign_t + 1.0, t_s + 0.5)
        t_boot_ms = round((t_s - self._t_boot) * 1e3)
        return [
            link_node_status(t_boot_ms, messages_sent, messages_received),
            time_estimate_to_target(),
            current_event_sequence(self._event_sequence),
        ]

    def _origin_message(self, t_s: float) -> GpsGlobalOriginOut:
        assert self._origin is not None
        return GpsGlobalOriginOut(t_s - self._t_boot, self._origin)

    def _set_interval(self, t_s: float, msg_id: int, interval_us: float) -> MavResult:
        name = message_name(msg_id)
        stream = None if name is None else self._streams.get(name)
        if stream is None:
            return MavResult.FAILED
        if interval_us < 0:
            stream.hz = 0.0
        elif interval_us == 0:
            stream.hz = stream.default_hz
        else:
            stream.hz = 1e6 / interval_us
        stream.next_t = t_s
        return MavResult.ACCEPTED

    def _battery(self, dt: float) -> None:
        b = self._c.battery
        current = b.idle_current_a
        if self._armed:
            hover = self._vehicle.params.hover_throttle
            ratio = max(0.0, self._command.thrust_normalized) / hover
            current += b.hover_current_a * ratio**1.5
        self._current_a = current
        self._consumed_mah += current * dt / 3.6
        self._battery_failsafe(self._t_last_step)

    def _battery_failsafe(self, t_s: float) -> None:
        """PX4 v1.15's battery failsafe. The warning level from the state of charge against
        BAT_LOW_THR / BAT_CRIT_THR / BAT_EMERGEN_THR (``src/lib/battery/battery.cpp``
        determineWarning; it does not fall back while armed); a rise while armed acts as
        ``failsafe.cpp`` fromBatteryWarningActParam maps COM_LOW_BAT_ACT: low -> warn;
        critical -> warn (0), land (2), return (3); emergency -> warn (0), land (2, 3); a level
        no worse than at arming only warns. OFFBOARD has no exception: PX4 takes the vehicle."""
        remaining = self._battery_remaining()
        level = BATTERY_WARNING_NONE
        for lvl, name in (
            (BATTERY_WARNING_EMERGENCY, "BAT_EMERGEN_THR"),
            (BATTERY_WARNING_CRITICAL, "BAT_CRIT_THR"),
            (BATTERY_WARNING_LOW, "BAT_LOW_THR"),
        ):
            if remaining < float(self.param(name)):
                level = lvl
                break
        if not self._armed:
            self._battery_warning = self._battery_warning_at_arming = level
            return
        if level <= self._battery_warning:
            return
        self._battery_warning = level
        action = int(self.param("COM_LOW_BAT_ACT"))
        if level <= self._battery_warning_at_arming or level == BATTERY_WARNING_LOW:
            action = 0
        what = {
            BATTERY_WARNING_LOW: "Low",
            BATTERY_WARNING_CRITICAL: "Critical",
            BATTERY_WARNING_EMERGENCY: "Emergency",
        }[level]
        if action == 3 and level == BATTERY_WARNING_CRITICAL:
            self._failsafe = "battery"
            self._event(t_s, f"{what} battery level: returning", Severity.CRITICAL)
            self._enter_mode(t_s, AUTO_RTL, user=False)
        elif action in (2, 3):
            self._failsafe = "battery"
            self._event(t_s, f"{what} battery level: landing", Severity.CRITICAL)
            self._enter_mode(t_s, modes.AUTO_LAND, user=False)
        else:
            self._event(t_s, f"{what} battery level", Severity.WARNING)

    def _battery_remaining(self) -> float:
        if self._remaining_override is not None:
            return self._remaining_override
        b = self._c.battery
        return max(0.0, b.initial_remaining - self._consumed_mah / b.capacity_mah)

    def _battery_voltage(self) -> float:
        b = self._c.battery
        cell = 3.5 + 0.7 * self._battery_remaining()
        return b.cells * cell - self._current_a * b.internal_resistance_ohm

    # -- telemetry ----------------------------------------------------------------------------

    def _now_ns(self, t_s: float) -> int:
        return round((t_s - self._t_boot) * 1e9)

    def telemetry(self, t_s: float) -> list[Outbound]:
        """Messages due at ``t_s``: queued status texts, then every stream whose time has come."""
        out: list[Outbound] = self._outbox
        self._outbox = []
        for stream in self._streams.values():
            if stream.hz <= 0.0 or t_s < stream.next_t:
                continue
            period = 1.0 / stream.hz
            stream.next_t += period
            if stream.next_t <= t_s:
                # Late (a stalled loop): resynchronise instead of sending a burst.
                stream.next_t = t_s + period
            msg = self._build(stream.name, t_s, requested=False)
            if msg is not None:
                out.append(msg)
        return out

    def heartbeat(self) -> HeartbeatOut:
        """The HEARTBEAT PX4 would send now."""
        base = modes.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if self._armed:
            base |= modes.MAV_MODE_FLAG_SAFETY_ARMED
        if self._failsafe is not None:
            status = SystemStatus.CRITICAL
        elif self._armed:
            status = SystemStatus.ACTIVE
        else:
            status = SystemStatus.STANDBY
        return HeartbeatOut(base, self._mode.custom_mode, status)

    def landed_state(self) -> LandedState:
        """EXTENDED_SYS_STATE's landed state."""
        if self._landed:
            return LandedState.ON_GROUND
        if self._mode == modes.AUTO_LAND or (self._mode == AUTO_RTL and self._rtl_landing):
            return LandedState.LANDING
        if self._mode == AUTO_TAKEOFF:
            return LandedState.TAKEOFF
        return LandedState.IN_AIR

    def _global(self, p_local: Vec3) -> tuple[float, float, float]:
        """Flat-earth local -> (lat, lon, alt AMSL); latitude clamped to the poles and longitude
        wrapped to [-180, 180), so an origin near a pole still gives coordinates MAVLink's
        degE7 integers can carry."""
        assert self._origin is not None
        o = self._origin
        lat = o.lat_deg + math.degrees(p_local[1] / EARTH_RADIUS_M)
        lon = o.lon_deg + math.degrees(
            p_local[0] / (EARTH_RADIUS_M * math.cos(math.radians(o.lat_deg)))
        )
        return max(-90.0, min(90.0, lat)), (lon + 180.0) % 360.0 - 180.0, o.alt_m + p_local[2]

    def _build(self, name: str, t_s: float, *, requested: bool) -> Outbound | None:
        """One message of stream ``name`` now, or None if PX4 would not have it to send."""
        tb = t_s - self._t_boot
        true_state = self._vehicle.state
        # Position and velocity as EKF2 estimates them; attitude as the airframe has it.
        s = self._nav_state(t_s)
        pos_ok = self.position_valid(t_s)
        p_local = self.p_local_of_world(s.p_world_m)
        if name == "HEARTBEAT":
            return self.heartbeat()
        if name == "ATTITUDE_QUATERNION":
            return AttitudeQuaternionOut(tb, s.q_world_body, s.w_body_radps)
        if name == "ATTITUDE":
            return AttitudeOut(tb, s.q_world_body, s.w_body_radps)
        if name == "LOCAL_POSITION_NED":
            return LocalPositionOut(tb, p_local, s.v_world_mps) if pos_ok else None
        if name == "GLOBAL_POSITION_INT":
            if not pos_ok or self._origin is None:
                return None
            lat, lon, alt = self._global(p_local)
            home_up = self._home.p_local_m[2] if self._home is not None else 0.0
            return GlobalPositionOut(
                tb, lat, lon, alt, p_local[2] - home_up, s.v_world_mps, yaw_of_quat(s.q_world_body)
            )
        if name == "ALTITUDE":
            if not pos_ok:
                return None
            home_up = self._home.p_local_m[2] if self._home is not None else 0.0
            amsl = self._origin.alt_m + p_local[2] if self._origin is not None else math.nan
            return AltitudeOut(tb, amsl, p_local[2], p_local[2] - home_up, true_state.p_world_m[2])
        if name == "EXTENDED_SYS_STATE":
            return ExtendedSysStateOut(self.landed_state())
        if name == "SYS_STATUS":
            return SysStatusOut(
                self._battery_voltage(),
                self._current_a,
                self._battery_remaining(),
                self.ev_fused(t_s),
                self._armed,
            )
        if name == "BATTERY_STATUS":
            return BatteryStatusOut(
                self._battery_voltage(),
                self._current_a,
                self._consumed_mah,
                self._battery_remaining(),
            )
        if name == "ESTIMATOR_STATUS":
            gate = self._c.ev_gate_m if self._c.ev_gate_m > 0.0 else 1.0
            return EstimatorStatusOut(
                tb,
                attitude_ok=True,
                velocity_ok=pos_ok,
                pos_horiz_rel_ok=pos_ok,
                pos_horiz_abs_ok=pos_ok and self._origin is not None,
                pos_vert_ok=pos_ok,
                pos_horiz_accuracy_m=0.01 if pos_ok else 100.0,
                pos_vert_accuracy_m=0.01 if pos_ok else 100.0,
                pos_test_ratio=min(1.0, self._ev_error_m / gate) if pos_ok else 0.0,
            )
        if name == "HOME_POSITION":
            if self._home is None or self._origin is None:
                return None
            lat, lon, alt = self._global(self._home.p_local_m)
            return HomePositionOut(tb, lat, lon, alt, self._home.p_local_m)
        if name == "GPS_GLOBAL_ORIGIN":
            return None if self._origin is None else self._origin_message(t_s)
        if name == "TIMESYNC":
            return TimesyncOut(tc1_ns=0, ts1_ns=self._now_ns(t_s))
        if name == "AUTOPILOT_VERSION" and requested:
            return AutopilotVersionOut(self._c.flight_sw_version, self._c.uid)
        return None
