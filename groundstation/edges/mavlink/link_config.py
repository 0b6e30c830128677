"""Configuration of the PX4 link: the vehicle URL, ids, timings and external-vision settings.

Read from TOML with :meth:`Px4LinkConfig.from_table` (unknown keys and bad values are errors that
name file, field and value); every field has the PX4 SITL / lab default shown.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal, cast
from urllib.parse import urlsplit

from groundstation.config.fields import Table
from groundstation.edges.mavlink.signing import SigningKey
from groundstation.errors import ConfigError, UsageError

DEFAULT_URL = "udpin://0.0.0.0:14540"
"""PX4's offboard-API link: the vehicle sends to 14540 (from its port 14580)."""
DEFAULT_SYSTEM_ID = 245
"""Our MAVLink system id: MAVSDK's ground-station default, so QGroundControl (255) can share."""
DEFAULT_COMPONENT_ID = 190
"""Our component id: MAV_COMP_ID_MISSIONPLANNER (190)."""


@dataclass(frozen=True)
class LinkEndpoint:
    """Where the UDP socket binds or sends, from a ``udpin://`` / ``udpout://`` / ``udp://`` URL."""

    mode: Literal["udpin", "udpout"]
    """udpin: bind host:port and learn the vehicle's address; udpout: send to host:port."""
    host: str
    """Bind address (udpin) or vehicle host (udpout)."""
    port: int
    """Bind port (udpin; 0 = any free port) or vehicle port (udpout)."""


def parse_link_url(url: str) -> LinkEndpoint:
    """``udpin://[host]:port`` (bind; host defaults to 0.0.0.0), ``udp://`` (the same, as MAVSDK
    and MAVProxy read it), ``udpout://host:port`` (send to). Raises UsageError otherwise."""
    allowed = "udpin://[HOST]:PORT, udp://[HOST]:PORT (= udpin) or udpout://HOST:PORT"
    parts = urlsplit(url)
    scheme = parts.scheme.lower()
    if scheme not in ("udpin", "udp", "udpout"):
        raise UsageError(f"vehicle link URL {url!r}: scheme {scheme!r} unsupported: use {allowed}")
    try:
        port = parts.port
    except ValueError:
        port = None
    if port is None or parts.path not in ("", "/") or parts.query or parts.username:
        raise UsageError(f"vehicle link URL {url!r}: not of the form {allowed}")
    host = parts.hostname or ""
    if scheme == "udpout":
        if not host or port == 0:
            raise UsageError(f"vehicle link URL {url!r}: udpout needs a host and a port > 0")
        return LinkEndpoint("udpout", host, port)
    return LinkEndpoint("udpin", host or "0.0.0.0", port)


@dataclass(frozen=True)
class VisionConfig:
    """External-vision forwarding (ODOMETRY, estimator_type VISION)."""

    rate_hz: float = 40.0
    """Most poses per second forwarded (EKF2 wants 30-50 Hz, not the mocap's 120)."""
    max_age_s: float = 0.1
    """A pose older than this (link clock minus its stamp) is stale and never sent, s."""
    pose_frame: Literal["frd", "ned"] = "frd"
    """ODOMETRY frame_id: "frd" = MAV_FRAME_LOCAL_FRD (EKF2 estimates the yaw offset of the
    vision frame), "ned" = MAV_FRAME_LOCAL_NED (the vision frame is taken as north-aligned)."""
    position_std_m: float | None = None
    """Position 1-sigma per axis, m; None = unknown (NaN: EKF2 uses EKF2_EVP_NOISE)."""
    angle_std_rad: float | None = None
    """Attitude 1-sigma per axis, rad; None = unknown (EKF2_EVA_NOISE)."""
    velocity_std_mps: float | None = None
    """Velocity 1-sigma per axis, m/s; None = unknown (EKF2_EVV_NOISE)."""
    quality: int = 100
    """ODOMETRY.quality, percent (0 = unknown); must pass EKF2_EV_QMIN."""

    def __post_init__(self) -> None:
        if not (0.0 < self.rate_hz <= 50.0):
            raise ConfigError(
                f"vision.rate_hz = {self.rate_hz!r}: must be in (0, 50] (EKF2 is not meant for "
                "faster external vision; 30-50 Hz is typical)"
            )
        if not (self.max_age_s > 0.0):
            raise ConfigError(f"vision.max_age_s = {self.max_age_s!r}: must be > 0")
        if self.pose_frame not in ("frd", "ned"):
            raise ConfigError(f"vision.pose_frame = {self.pose_frame!r}: must be frd or ned")
        for name in ("position_std_m", "angle_std_rad", "velocity_std_mps"):
            v = getattr(self, name)
            if v is not None and not (math.isfinite(v) and v > 0.0):
                raise ConfigError(f"vision.{name} = {v!r}: must be a finite number > 0 or absent")
        if not (-1 <= self.quality <= 100):
            raise ConfigError(f"vision.quality = {self.quality!r}: must be in -1..100")


@dataclass(frozen=True)
class Px4LinkConfig:
    """Everything the link is configured with (defaults are PX4 SITL's offboard link)."""

    url: str = DEFAULT_URL
    """Where to bind or send: udpin://HOST:PORT, udp://HOST:PORT or udpout://HOST:PORT."""
    system_id: int = DEFAULT_SYSTEM_ID
    """Our MAVLink system id (1..255)."""
    component_id: int = DEFAULT_COMPONENT_ID
    """Our MAVLink component id (1..255)."""
    vehicle_system_id: int | None = None
    """Accept only this vehicle sysid; None = the first autopilot that sends a HEARTBEAT."""
    heartbeat_rate_hz: float = 1.0
    """Our HEARTBEAT rate, Hz."""
    link_timeout_s: float = 3.0
    """The link is down when no valid message from the vehicle arrived for this long, s."""
    timesync_rate_hz: float = 1.0
    """Our TIMESYNC requests per second (0 = never ask; PX4's requests are answered anyway)."""
    timesync_max_rtt_s: float = 0.05
    """Round trips longer than this do not update the offset estimate, s."""
    ack_timeout_s: float = 0.5
    """Wait for a COMMAND_ACK before retransmitting, s."""
    command_retries: int = 3
    """Retransmissions after the first send (confirmation 1..retries)."""
    in_progress_timeout_s: float = 5.0
    """After an IN_PROGRESS ACK, wait this long for the final one, s."""
    param_timeout_s: float = 0.5
    """Wait for a PARAM_VALUE before asking again, s."""
    param_retries: int = 3
    """PARAM_REQUEST_READ re-sends after the first."""
    setpoint_max_age_s: float = 0.1
    """An AttitudeSetpoint older than this (clock minus its t_s) is not sent, s."""
    vision: VisionConfig = field(default_factory=VisionConfig)
    """External-vision forwarding."""
    signing_key: SigningKey | None = None
    """MAVLink 2 signing (``--signing-key FILE``, never from the TOML): everything we send is
    signed, and vehicle messages unsigned or wrongly signed are dropped and counted unless PX4
    sends that id unsigned (``signing.UNSIGNED_ALLOWED``). None: signing off."""

    def __post_init__(self) -> None:
        parse_link_url(self.url)
        for name in ("system_id", "component_id"):
            v = getattr(self, name)
            if not (1 <= v <= 255):
                raise ConfigError(f"px4 link: {name} = {v!r}: must be 1..255")
        if self.vehicle_system_id is not None and not (1 <= self.vehicle_system_id <= 255):
            raise ConfigError(
                f"px4 link: vehicle_system_id = {self.vehicle_system_id!r}: must be 1..255"
            )
        for name in (
            "heartbeat_rate_hz",
            "link_timeout_s",
            "timesync_max_rtt_s",
            "ack_timeout_s",
            "in_progress_timeout_s",
            "param_timeout_s",
            "setpoint_max_age_s",
        ):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise ConfigError(f"px4 link: {name} = {v!r}: must be a finite number > 0")
        if not (math.isfinite(self.timesync_rate_hz) and self.timesync_rate_hz >= 0.0):
            raise ConfigError(
                f"px4 link: timesync_rate_hz = {self.timesync_rate_hz!r}: must be >= 0"
            )
        for name in ("command_retries", "param_retries"):
            v = getattr(self, name)
            if not (0 <= v <= 20):
                raise ConfigError(f"px4 link: {name} = {v!r}: must be 0..20")

    @classmethod
    def from_table(cls, t: Table) -> Px4LinkConfig:
        """Read a ``[px4]``-style table (keys as the fields; ``[vision]`` sub-table); unknown
        keys and bad values raise the table's error class naming file, field and value."""
        d = cls()
        url = t.string("url", d.url)
        try:
            parse_link_url(url)
        except UsageError as exc:
            raise t.error("url", url, str(exc).split(": ", 1)[-1]) from None
        vt = t.optional_table("vision")
        vision = d.vision
        if vt is not None:
            dv = VisionConfig()

            def opt(key: str) -> float | None:
                return vt.number(key, positive=True) if vt.has(key) else None

            vision = VisionConfig(
                rate_hz=vt.number("rate_hz", dv.rate_hz, positive=True, max_value=50.0),
                max_age_s=vt.number("max_age_s", dv.max_age_s, positive=True),
                pose_frame=cast(
                    Literal["frd", "ned"],
                    vt.string("pose_frame", dv.pose_frame, choices=("frd", "ned")),
                ),
                position_std_m=opt("position_std_m"),
                angle_std_rad=opt("angle_std_rad"),
                velocity_std_mps=opt("velocity_std_mps"),
                quality=vt.integer("quality", dv.quality, min_value=-1, max_value=100),
            )
            vt.done()
        vehicle_sysid = (
            t.integer("vehicle_system_id", min_value=1, max_value=255)
            if t.has("vehicle_system_id")
            else None
        )
        cfg = cls(
            url=url,
            system_id=t.integer("system_id", d.system_id, min_value=1, max_value=255),
            component_id=t.integer("component_id", d.component_id, min_value=1, max_value=255),
            vehicle_system_id=vehicle_sysid,
            heartbeat_rate_hz=t.number("heartbeat_rate_hz", d.heartbeat_rate_hz, positive=True),
            link_timeout_s=t.number("link_timeout_s", d.link_timeout_s, positive=True),
            timesync_rate_hz=t.number("timesync_rate_hz", d.timesync_rate_hz, nonnegative=True),
            timesync_max_rtt_s=t.number("timesync_max_rtt_s", d.timesync_max_rtt_s, positive=True),
            ack_timeout_s=t.number("ack_timeout_s", d.ack_timeout_s, positive=True),
            command_retries=t.integer(
                "command_retries", d.command_retries, min_value=0, max_value=20
            ),
            in_progress_timeout_s=t.number(
                "in_progress_timeout_s", d.in_progress_timeout_s, positive=True
            ),
            param_timeout_s=t.number("param_timeout_s", d.param_timeout_s, positive=True),
            param_retries=t.integer("param_retries", d.param_retries, min_value=0, max_value=20),
            setpoint_max_age_s=t.number("setpoint_max_age_s", d.setpoint_max_age_s, positive=True),
            vision=vision,
        )
        t.done()
        return cfg
