"""The ground-station side of MAVLink to PX4: one asyncio UDP endpoint, pymavlink as codec only.

What it does:

- binds UDP (``udpin://0.0.0.0:14540`` by default, PX4's offboard-API link: the vehicle sends to
  14540 from its port 14580) and learns the vehicle's address from its first autopilot
  HEARTBEAT, or sends to a fixed address (``udpout://host:port``) (``vehicle_filter.py``);
- sends a GCS HEARTBEAT at 1 Hz once it knows where to, and TIMESYNC requests (1 Hz) to
  estimate the clock offset (``timesync.py``); answers the vehicle's TIMESYNC requests (PX4 uses
  that offset to place our ODOMETRY stamps on its clock);
- parses HEARTBEAT, ATTITUDE_QUATERNION, LOCAL_POSITION_NED, EXTENDED_SYS_STATE, SYS_STATUS,
  BATTERY_STATUS, ESTIMATOR_STATUS, GPS_GLOBAL_ORIGIN, STATUSTEXT and PARAM_VALUE into frozen
  dataclasses in ENU/FLU (``telemetry.py``);
- runs commands with COMMAND_ACK matching and retries (``commands.py``): arm, disarm, mode,
  offboard, land, global origin, message requests; reads parameters;
- streams external vision and setpoints as non-blocking sends (``streams.py``).

Anything malformed, unknown, from another address or system, or addressed to someone else is
counted (:class:`LinkCounters`), logged and dropped; so is a well-formed message whose content
cannot be right (non-finite, a zero quaternion, out of bounds: ``InvalidTelemetry``, counted as
``bad_data``, logged once per message kind and then every 100th time). Every message in and out can be observed
with ``on_message(direction, msg_name, fields, t_s)``.

Time: ``clock`` (monotonic seconds) stamps arrivals, drives link-up, staleness and deadlines, and
is the time base of the TIMESYNC answers and ODOMETRY ``time_usec``; poses handed to
:meth:`Px4Link.send_vision_pose` must carry stamps on the same clock. Waiting (ACK timeouts,
heartbeat period) uses the event loop's timers.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import socket
import time
from collections.abc import Callable
from dataclasses import replace
from typing import Any

import numpy.typing as npt

from groundstation.core.signals import AttitudeSetpoint, PoseSample
from groundstation.edges.mavlink import streams
from groundstation.edges.mavlink.commands import (
    CommandAck,
    CommandTimeoutError,
    CommandTracker,
    NotConnectedError,
    ParamTimeoutError,
    retry_while_temporarily_rejected,
)
from groundstation.edges.mavlink.counters import LinkCounters
from groundstation.edges.mavlink.link_config import Px4LinkConfig, parse_link_url
from groundstation.edges.mavlink.px4_modes import AUTO_LAND, OFFBOARD, Px4Mode
from groundstation.edges.mavlink.streams import (
    VisionSkip,
    thrust_to_normalized,
    yaw_enu_to_ned,
)
from groundstation.edges.mavlink.telemetry import (
    InvalidTelemetry,
    ParamValue,
    StatusText,
    Telemetry,
    TelemetrySnapshot,
    TelemetryStore,
    VehicleInfo,
)
from groundstation.edges.mavlink.timesync import TimesyncEstimate, TimesyncTracker
from groundstation.edges.mavlink.udp import Address, MavlinkUdpEndpoint, RateLimitedLog
from groundstation.edges.mavlink.vehicle_filter import VehicleFilter
from groundstation.edges.mavlink.wire import (
    ARM_DISARM_FORCE_MAGIC,
    DIALECT_NAME,
    GlobalOrigin,
    MavCmd,
)
from groundstation.edges.mavlink.wire import dialect as mavlink2

__all__ = [
    "LinkCounters",
    "MessageObserver",
    "Px4Link",
    "TelemetryObserver",
    "TimesyncEstimate",
    "thrust_to_normalized",
    "yaw_enu_to_ned",
]

log = logging.getLogger(__name__)

ArrayLike = npt.ArrayLike
MessageObserver = Callable[[str, str, dict[str, Any], float], None]
"""``on_message(direction, msg_name, fields, t_s)``: direction "in" or "out"; fields are the
message's fields plus ``_sysid`` / ``_compid`` of the sender; ``BAD_DATA`` reports garbage."""
TelemetryObserver = Callable[[Telemetry], None]

_VISION_SKIP_COUNTER = {
    VisionSkip.STALE: "ev_stale",
    VisionSkip.RATE_LIMITED: "ev_rate_limited",
    VisionSkip.INVALID: "ev_invalid",
}


class Px4Link:
    """The ground station's MAVLink endpoint towards one PX4 vehicle.

    Life: ``link = Px4Link(cfg)``, ``await link.start()``, ..., ``await link.close()`` (or
    ``async with Px4Link(cfg) as link``). Nothing happens before ``start()``.
    """

    def __init__(
        self,
        config: Px4LinkConfig | None = None,
        *,
        clock: Callable[[], float] = time.monotonic,
        on_message: MessageObserver | None = None,
        on_telemetry: TelemetryObserver | None = None,
    ):
        self.config = config if config is not None else Px4LinkConfig()
        cfg = self.config
        self._url = parse_link_url(cfg.url)
        self._clock = clock
        self._on_message = on_message
        self._on_telemetry = on_telemetry
        self._t0 = clock()
        self._counts = LinkCounters()
        self._log_bad = RateLimitedLog(log)
        self._endpoint = MavlinkUdpEndpoint(
            system_id=cfg.system_id,
            component_id=cfg.component_id,
            on_messages=self._on_messages,
            on_bad=self._on_bad_data,
            clock=clock,
            log_bad=self._log_bad,
            counts=self._counts,
            on_unknown=self._on_unknown,
            signing_key=cfg.signing_key,
        )
        self._mav = self._endpoint.mav
        self._undecoded_ids: dict[int, int] = {}
        self._tasks: list[asyncio.Task[None]] = []
        self._vehicle_found: asyncio.Event | None = None
        self._filter = VehicleFilter(
            our_ids=(cfg.system_id, cfg.component_id),
            vehicle_system_id=cfg.vehicle_system_id,
            udpin=self._url.mode == "udpin",
            peer=None,
            counts=self._counts,
            log_bad=self._log_bad,
            link_up=self.link_up,
            on_discovered=self._on_discovered,
        )
        self._last_vehicle_message_t: float | None = None
        self._commands = CommandTracker(clock)
        self._param_waiters: dict[str, list[asyncio.Future[ParamValue]]] = {}
        self._timesync = TimesyncTracker(cfg.timesync_max_rtt_s)
        self._vision = streams.VisionForwarder(cfg.vision)
        self._telemetry = TelemetryStore()

    # ----------------------------------------------------------------- life

    async def start(self) -> None:
        """Open the socket and start the heartbeat and timesync tasks."""
        if self._endpoint.is_open:
            return
        loop = asyncio.get_running_loop()
        self._vehicle_found = asyncio.Event()
        url = self._url
        if url.mode == "udpin":
            await self._endpoint.open(url.host, url.port)
        else:
            infos = await loop.getaddrinfo(url.host, url.port, type=socket.SOCK_DGRAM)
            family, _, _, _, sockaddr = infos[0]
            self._filter.peer = (str(sockaddr[0]), int(sockaddr[1]))
            await self._endpoint.open("0.0.0.0", 0, family=family)
        self._tasks.append(asyncio.create_task(self._heartbeat_loop(), name="px4-heartbeat"))
        if self.config.timesync_rate_hz > 0.0:
            self._tasks.append(asyncio.create_task(self._timesync_loop(), name="px4-timesync"))

    async def close(self) -> None:
        """Stop the tasks (awaiting their cancellation) and close the socket; idempotent."""
        for task in self._tasks:
            task.cancel()
        for task in self._tasks:
            with contextlib.suppress(asyncio.CancelledError):
                await task
        self._tasks.clear()
        self._endpoint.close()
        for waiters in self._param_waiters.values():
            for fut in waiters:
                if not fut.done():
                    fut.cancel()
        self._param_waiters.clear()

    async def __aenter__(self) -> Px4Link:
        await self.start()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    # ----------------------------------------------------------------- state

    @property
    def local_address(self) -> tuple[str, int]:
        """The (host, port) our socket is bound to (after start())."""
        if not self._endpoint.is_open:
            raise NotConnectedError("px4 link: not started")
        return self._endpoint.local_address

    @property
    def vehicle(self) -> VehicleInfo | None:
        """The discovered vehicle, or None."""
        return self._filter.vehicle

    async def wait_for_vehicle(self, timeout_s: float) -> VehicleInfo:
        """Wait until a vehicle HEARTBEAT has been seen; TimeoutError after ``timeout_s``."""
        if self._filter.vehicle is not None:
            return self._filter.vehicle
        if self._vehicle_found is None:
            raise NotConnectedError("px4 link: not started")
        await asyncio.wait_for(self._vehicle_found.wait(), timeout_s)
        assert self._filter.vehicle is not None
        return self._filter.vehicle

    def link_up(self) -> bool:
        """A valid message from the vehicle's autopilot arrived within ``link_timeout_s``.

        Any message counts, not only HEARTBEAT: PX4 sends HEARTBEAT at 1 Hz, so on a link
        losing 30 % of datagrams three heartbeats in a row go missing about once a minute
        (0.3^3 per second), while the 30-50 Hz telemetry never leaves a 3 s gap."""
        t = self._last_vehicle_message_t
        return t is not None and self._clock() - t <= self.config.link_timeout_s

    def vehicle_message_age_s(self) -> float:
        """Time since the last valid message from the vehicle's autopilot, s (inf before one)."""
        t = self._last_vehicle_message_t
        return math.inf if t is None else self._clock() - t

    def telemetry(self) -> TelemetrySnapshot:
        """The latest sample of every telemetry kind."""
        return self._telemetry.snapshot()

    def status_texts(self) -> tuple[StatusText, ...]:
        """The last (up to 50) STATUSTEXTs, oldest first."""
        return self._telemetry.status_texts()

    def counters(self) -> LinkCounters:
        """A copy of the counters."""
        return replace(self._counts)

    def undecoded_ids(self) -> dict[int, int]:
        """Message ids the vehicle sent that the dialect lacks -> how many (a copy)."""
        return dict(self._undecoded_ids)

    def timesync(self) -> TimesyncEstimate | None:
        """The clock-offset estimate, or None before the first accepted round trip."""
        return self._timesync.estimate

    # ----------------------------------------------------------------- commands

    async def command_long(
        self,
        command: int,
        params: tuple[float, float, float, float, float, float, float] = (0.0,) * 7,
    ) -> CommandAck:
        """Send COMMAND_LONG to the vehicle's autopilot; the final ACK (any result).

        Raises NotConnectedError before discovery, CommandTimeoutError without an ACK.
        """
        vehicle = self._require_vehicle()

        def transmit(confirmation: int) -> None:
            self._counts.commands_sent += 1
            self._send(
                self._mav.command_long_encode(
                    vehicle.system_id, vehicle.component_id, command, confirmation, *params
                )
            )

        return await self._run_command(command, transmit)

    async def command_int(
        self,
        command: int,
        *,
        frame: int,
        params: tuple[float, float, float, float] = (0.0,) * 4,
        x: int = 0,
        y: int = 0,
        z: float = 0.0,
    ) -> CommandAck:
        """Send COMMAND_INT (no confirmation field; retransmitted alike); the final ACK."""
        vehicle = self._require_vehicle()

        def transmit(confirmation: int) -> None:
            self._counts.commands_sent += 1
            self._send(
                self._mav.command_int_encode(
                    vehicle.system_id, vehicle.component_id, frame, command, 0, 0, *params, x, y, z
                )
            )

        return await self._run_command(command, transmit)

    async def arm(self, *, force: bool = False) -> CommandAck:
        """MAV_CMD_COMPONENT_ARM_DISARM, param1 = 1 (force: param2 = 21196)."""
        return await self.command_long(
            MavCmd.COMPONENT_ARM_DISARM,
            (1.0, float(ARM_DISARM_FORCE_MAGIC) if force else 0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
        )

    async def disarm(self, *, force: bool = False) -> CommandAck:
        """MAV_CMD_COMPONENT_ARM_DISARM, param1 = 0 (force disarms in the air too: cuts motors)."""
        return await self.command_long(
            MavCmd.COMPONENT_ARM_DISARM,
            (0.0, float(ARM_DISARM_FORCE_MAGIC) if force else 0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
        )

    async def arm_until(self, deadline_s: float, *, retry_interval_s: float = 0.5) -> CommandAck:
        """Arm, retrying while PX4 answers TEMPORARILY_REJECTED (estimator not aligned yet) or
        does not answer, until ``deadline_s`` (link clock). Returns the deciding ACK."""
        return await retry_while_temporarily_rejected(
            self.arm, clock=self._clock, deadline_s=deadline_s, interval_s=retry_interval_s
        )

    async def set_mode(self, mode: Px4Mode) -> CommandAck:
        """MAV_CMD_DO_SET_MODE with param1 = 1 (custom), param2 = main mode, param3 = sub mode."""
        p1, p2, p3 = mode.do_set_mode_params
        return await self.command_long(MavCmd.DO_SET_MODE, (p1, p2, p3, 0.0, 0.0, 0.0, 0.0))

    async def set_offboard(self) -> CommandAck:
        """Switch to OFFBOARD (param2 = 6). PX4 refuses it while armed unless setpoints stream."""
        return await self.set_mode(OFFBOARD)

    async def land(self) -> CommandAck:
        """MAV_CMD_NAV_LAND at the current position (lat/lon/alt/yaw NaN = here)."""
        nan = math.nan
        return await self.command_long(MavCmd.NAV_LAND, (0.0, 0.0, 0.0, nan, nan, nan, nan))

    async def set_mode_land(self) -> CommandAck:
        """Switch to AUTO.LAND (the alternative to :meth:`land`)."""
        return await self.set_mode(AUTO_LAND)

    async def request_message(self, message_id: int) -> CommandAck:
        """MAV_CMD_REQUEST_MESSAGE (e.g. GPS_GLOBAL_ORIGIN = 49, AUTOPILOT_VERSION = 148)."""
        return await self.command_long(
            MavCmd.REQUEST_MESSAGE, (float(message_id), 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
        )

    async def set_global_origin(
        self, origin: GlobalOrigin, *, use_command: bool = False
    ) -> CommandAck | None:
        """Set the EKF origin: SET_GPS_GLOBAL_ORIGIN (no ACK exists for it), and, with
        ``use_command``, MAV_CMD_DO_SET_GLOBAL_ORIGIN as COMMAND_INT (newer PX4; older ones
        answer UNSUPPORTED). Returns that ACK, or None. The vehicle's GPS_GLOBAL_ORIGIN (see
        ``telemetry().global_origin``, or :meth:`request_message` (49)) confirms the origin."""
        vehicle = self._require_vehicle()
        lat_e7, lon_e7, alt_mm = origin.to_wire()
        self._send(
            self._mav.set_gps_global_origin_encode(
                vehicle.system_id, lat_e7, lon_e7, alt_mm, streams.time_usec(self._clock())
            )
        )
        if not use_command:
            return None
        return await self.command_int(
            MavCmd.DO_SET_GLOBAL_ORIGIN,
            frame=mavlink2.MAV_FRAME_GLOBAL,
            x=lat_e7,
            y=lon_e7,
            z=float(origin.alt_m),
        )

    async def read_param(self, name: str) -> ParamValue:
        """PARAM_REQUEST_READ by name until its PARAM_VALUE; integers decoded byte-wise.

        Raises ParamTimeoutError after ``param_retries`` re-sends without an answer.
        """
        vehicle = self._require_vehicle()
        if not (0 < len(name) <= 16) or not name.isascii():
            raise ValueError(f"parameter name {name!r}: must be 1..16 ASCII characters")
        loop = asyncio.get_running_loop()
        for _ in range(self.config.param_retries + 1):
            fut: asyncio.Future[ParamValue] = loop.create_future()
            self._param_waiters.setdefault(name, []).append(fut)
            self._send(
                self._mav.param_request_read_encode(
                    vehicle.system_id, vehicle.component_id, name.encode("ascii"), -1
                )
            )
            try:
                return await asyncio.wait_for(fut, self.config.param_timeout_s)
            except TimeoutError:
                continue
            finally:
                waiters = self._param_waiters.get(name, [])
                if fut in waiters:
                    waiters.remove(fut)
                if not waiters:
                    self._param_waiters.pop(name, None)
        raise ParamTimeoutError(
            f"PX4 parameter {name}: no PARAM_VALUE after {self.config.param_retries + 1} requests"
        )

    # ----------------------------------------------------------------- streams (sync)

    def send_vision_pose(
        self,
        pose: PoseSample,
        v_world_mps: ArrayLike | None = None,
        *,
        velocity_std_mps: float | None = None,
    ) -> bool:
        """Forward one mocap pose as ODOMETRY (VISION, NED/FRD); True if it was sent.

        Not sent (and counted) when no vehicle is known, when ``pose.t_s`` is not newer than the
        last pose sent or older than ``vision.max_age_s``, when it comes sooner than the rate
        limit allows, or when it is not finite / not a unit quaternion. ``v_world_mps`` (ENU),
        if given, is sent in body FRD (child_frame_id BODY_FRD) with ``velocity_std_mps`` (or the
        vision config's) as its per-axis 1-sigma; otherwise velocity is NaN.
        """
        if self._connected_vehicle() is None:
            return False
        msg = self._vision.message(self._mav, pose, v_world_mps, self._clock(), velocity_std_mps)
        if isinstance(msg, VisionSkip):
            name = _VISION_SKIP_COUNTER[msg]
            setattr(self._counts, name, getattr(self._counts, name) + 1)
            return False
        self._counts.ev_sent += 1
        self._send(msg)
        return True

    def send_attitude_target(
        self, q_world_body: ArrayLike, thrust_normalized: float, *, time_boot_ms: int | None = None
    ) -> bool:
        """SET_ATTITUDE_TARGET: attitude (ENU/FLU in, LOCAL_NED -> BODY_FRD out) and normalized
        thrust in [0, 1], body rates ignored. True if sent (False before discovery).

        ``time_boot_ms`` replaces the link's boot time in the message (PX4 does not use it): the
        end-to-end bench carries the causing mocap sample's sequence number in it.

        Raises ValueError for a non-finite or non-unit quaternion or a thrust outside [0, 1]:
        a bad setpoint is the caller's fault and is never put on the wire.
        """
        q_ned_frd = streams.checked_attitude(q_world_body, thrust_normalized)
        vehicle = self._connected_vehicle()
        if vehicle is None:
            return False
        stamp = self._time_boot_ms() if time_boot_ms is None else time_boot_ms
        self._counts.setpoints_sent += 1
        self._send(
            streams.attitude_target(
                self._mav, _ids(vehicle), stamp, q_ned_frd, float(thrust_normalized)
            )
        )
        return True

    def send_attitude_setpoint(
        self,
        setpoint: AttitudeSetpoint,
        thrust_n_to_normalized: Callable[[float], float],
        *,
        time_boot_ms: int | None = None,
    ) -> bool:
        """The control tick's output as SET_ATTITUDE_TARGET; thrust N -> normalized here.

        ``thrust_n_to_normalized`` is the calibration, e.g.
        ``VehicleParams.thrust_n_to_normalized``; ``time_boot_ms`` as in
        :meth:`send_attitude_target` (the bench's pairing tag).
        Not sent (False, counted) if ``setpoint.t_s`` is older than ``setpoint_max_age_s`` on the
        link clock: only fresh control ticks reach the vehicle.
        """
        if self._clock() - setpoint.t_s > self.config.setpoint_max_age_s:
            self._counts.setpoints_stale += 1
            return False
        return self.send_attitude_target(
            setpoint.q_world_body,
            thrust_to_normalized(setpoint.thrust_n, thrust_n_to_normalized),
            time_boot_ms=time_boot_ms,
        )

    def send_position_target(
        self,
        p_world_m: ArrayLike,
        yaw_rad: float,
        v_world_mps: ArrayLike | None = None,
        a_world_mps2: ArrayLike | None = None,
    ) -> bool:
        """SET_POSITION_TARGET_LOCAL_NED for PX4's own position controller (the ``px4`` baseline).

        Position (ENU, m), yaw (ENU, rad, 0 = east, counter-clockwise), optional velocity and
        acceleration feed-forward (ENU); what is None is flagged ignored; yaw rate always ignored.
        Raises ValueError for non-finite input. True if sent.
        """
        vehicle = self._vehicle_or_none()
        msg = streams.position_target(
            self._mav,
            (0, 0) if vehicle is None else _ids(vehicle),
            self._time_boot_ms(),
            p_world_m,
            yaw_rad,
            v_world_mps,
            a_world_mps2,
        )
        if self._connected_vehicle() is None:
            return False
        self._counts.setpoints_sent += 1
        self._send(msg)
        return True

    # ----------------------------------------------------------------- internals: sending

    def _vehicle_or_none(self) -> VehicleInfo | None:
        return self._filter.vehicle if self._endpoint.is_open else None

    def _connected_vehicle(self) -> VehicleInfo | None:
        """The vehicle, or None (counted as a streamed message dropped) before discovery."""
        vehicle = self._vehicle_or_none()
        if vehicle is None:
            self._counts.not_connected_drops += 1
        return vehicle

    def _require_vehicle(self) -> VehicleInfo:
        vehicle = self._vehicle_or_none()
        if vehicle is None:
            raise NotConnectedError("px4 link: no vehicle discovered yet (no autopilot HEARTBEAT)")
        return vehicle

    async def _run_command(self, command: int, transmit: Callable[[int], None]) -> CommandAck:
        def on_retry(confirmation: int) -> None:
            self._counts.command_retransmissions += 1
            log.info("MAVLink command %d: no ACK, retransmitting (%d)", command, confirmation)

        try:
            return await self._commands.run(
                command,
                transmit,
                ack_timeout_s=self.config.ack_timeout_s,
                retries=self.config.command_retries,
                in_progress_timeout_s=self.config.in_progress_timeout_s,
                on_retry=on_retry,
            )
        except CommandTimeoutError:
            self._counts.command_timeouts += 1
            raise

    def _send(self, msg: Any) -> None:
        peer = self._filter.peer
        if not self._endpoint.is_open or peer is None:
            self._counts.not_connected_drops += 1
            return
        self._endpoint.transmit(self._endpoint.pack(msg), (peer,))
        if self._on_message is not None:
            fields = _fields(msg)
            fields["_sysid"] = self.config.system_id
            fields["_compid"] = self.config.component_id
            self._notify_message("out", msg.get_type(), fields)

    def _time_boot_ms(self) -> int:
        return int((self._clock() - self._t0) * 1e3) & 0xFFFFFFFF

    def _now_ns(self) -> int:
        # tc1 == 0 marks a TIMESYNC request, so our stamp must never be 0.
        return max(1, round(self._clock() * 1e9))

    async def _heartbeat_loop(self) -> None:
        period = 1.0 / self.config.heartbeat_rate_hz
        loop = asyncio.get_running_loop()
        next_t = loop.time()
        while True:
            if self._filter.peer is not None:
                self._send(
                    self._mav.heartbeat_encode(
                        mavlink2.MAV_TYPE_GCS,
                        mavlink2.MAV_AUTOPILOT_INVALID,
                        0,
                        0,
                        mavlink2.MAV_STATE_ACTIVE,
                    )
                )
            next_t += period
            await asyncio.sleep(max(0.0, next_t - loop.time()))

    async def _timesync_loop(self) -> None:
        period = 1.0 / self.config.timesync_rate_hz
        while True:
            await asyncio.sleep(period)
            if self._filter.vehicle is not None:
                self._send(self._mav.timesync_encode(0, self._timesync.request(self._now_ns())))

    # ----------------------------------------------------------------- internals: receiving

    def _on_bad_data(self, reason: str, data: bytes, source: Address) -> None:
        if self._on_message is not None:
            self._notify_message("in", "BAD_DATA", {"reason": reason, "data": data.hex()})

    def _on_unknown(self, msg_id: int, sysid: int, addr: Address) -> None:
        vehicle = self._filter.vehicle
        if vehicle is None or sysid != vehicle.system_id or addr != self._filter.peer:
            self._counts.unknown_messages += 1
            self._log_bad(
                "unknown",
                "MAVLink message id %d (not in the dialect) from sysid %d at %s",
                msg_id,
                sysid,
                addr,
            )
            return
        self._counts.undecoded_messages += 1
        n = self._undecoded_ids.get(msg_id, 0)
        self._undecoded_ids[msg_id] = n + 1
        if n == 0:
            log.info(
                "vehicle sends MAVLink message id %d, not in the %s dialect: counted, not decoded",
                msg_id,
                DIALECT_NAME,
            )

    def _on_messages(self, msgs: list[Any], addr: Address, t_s: float) -> None:
        for msg in msgs:
            self._on_message_in(msg, addr, t_s)

    def _on_message_in(self, msg: Any, addr: Address, t_s: float) -> None:
        if self._on_message is not None:
            fields = _fields(msg)
            fields["_sysid"] = msg.get_srcSystem()
            fields["_compid"] = msg.get_srcComponent()
            self._notify_message("in", msg.get_type(), fields)
        if not self._filter.accept(msg, addr, t_s):
            return
        kind = msg.get_type()
        if kind == "COMMAND_ACK":
            self._handle_command_ack(msg)
        elif kind == "TIMESYNC":
            self._handle_timesync(msg)
        try:
            sample = self._telemetry.update(msg, t_s)
        except InvalidTelemetry as exc:
            # Valid framing, impossible content: bad input, like a bad CRC.
            self._counts.bad_data += 1
            self._log_bad(f"invalid:{kind}", "MAVLink %s from the vehicle dropped: %s", kind, exc)
            return
        self._last_vehicle_message_t = t_s
        if sample is None:
            return
        if isinstance(sample, ParamValue):
            for fut in self._param_waiters.pop(sample.name, []):
                if not fut.done():
                    fut.set_result(sample)
        self._publish(sample)

    def _on_discovered(self, vehicle: VehicleInfo) -> None:
        if self._vehicle_found is not None:
            self._vehicle_found.set()

    def _publish(self, sample: Telemetry) -> None:
        if self._on_telemetry is not None:
            self._endpoint.guarded("on_telemetry", self._on_telemetry, sample)

    def _notify_message(self, direction: str, name: str, fields: dict[str, Any]) -> None:
        assert self._on_message is not None
        self._endpoint.guarded(
            "on_message", self._on_message, direction, name, fields, self._clock()
        )

    def _handle_command_ack(self, msg: Any) -> None:
        matched = self._commands.on_ack(
            int(msg.command),
            int(msg.result),
            int(getattr(msg, "progress", 0)),
            int(getattr(msg, "result_param2", 0)),
        )
        if not matched:
            self._counts.unmatched_acks += 1
            self._log_bad("unmatched_ack", "COMMAND_ACK for command %d not in flight", msg.command)

    def _handle_timesync(self, msg: Any) -> None:
        now_ns = self._now_ns()
        tc1, ts1 = int(msg.tc1), int(msg.ts1)
        if tc1 == 0:
            self._counts.timesync_answered += 1
            self._send(self._mav.timesync_encode(now_ns, ts1))
        elif self._timesync.on_answer(tc1, ts1, now_ns):
            self._counts.timesync_samples += 1


def _ids(vehicle: VehicleInfo) -> tuple[int, int]:
    return (vehicle.system_id, vehicle.component_id)


def _fields(msg: Any) -> dict[str, Any]:
    d = msg.to_dict()
    d.pop("mavpackettype", None)
    return dict(d)
