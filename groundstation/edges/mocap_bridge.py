"""A real motion-capture system's rigid bodies -> zenoh, through libmotioncapture.

``motioncapture`` (libmotioncapture's Python bindings, as Crazyswarm2 uses them) speaks Vicon
(DataStream SDK), OptiTrack (NatNet), Qualisys (QTM RT) and VRPN, and has a ``mock`` type of
static rigid bodies (``rigid_bodies = "name(x,y,z,qw,qx,qy,qz);..."``, ``frequency`` Hz). Each
frame's bodies are published by the zenoh adapter's :class:`MocapPublisher`, so the key, the
payload (gs1 or ROS 2 PoseStamped with rmw_zenoh's attachment) and the session (endpoints, TLS)
are exactly what mocap.toml says and what ``fly``'s subscriber decodes.

Frames: by default poses go out in the mocap system's own frame, as every publisher of ours
sends them, and the ground station's mocap.toml ``[frame]`` (``up_axis`` "y" for Motive's
default Y-up, "z" for Vicon, Qualisys and Z-up streaming) takes them to world ENU. With
``frame="world"`` the bridge applies that same :class:`MocapFrame` itself (for consumers that
want ENU poses, e.g. a ROS 2 graph); the ground station reading them then needs an identity
``[frame]`` (``up_axis = "z"``, zero offsets).

Stamps: the bindings give no exposure time, so a frame is stamped with UNIX time when
``waitForNextFrame`` returns; the system's own latency (a few ms for Vicon and Motive) is not in
the stamp. Latency counted here is the bridge's: frame returned -> every body published.
"""

from __future__ import annotations

import math
import socket
import struct
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal, Protocol

import numpy as np

from groundstation.config.mocap_config import MocapConfig
from groundstation.core.mocap_frame import MocapFrame
from groundstation.errors import GroundstationError

MocapSystem = Literal["vicon", "optitrack", "qualisys", "vrpn", "mock"]
SYSTEMS: tuple[MocapSystem, ...] = ("vicon", "optitrack", "qualisys", "vrpn", "mock")
"""The types the PyPI build of motioncapture 1.x is compiled with (its ``connect`` raises
"Unknown motion capture type!" for nokov, motionanalysis and fzmotion)."""

BridgeFrame = Literal["mocap", "world"]
BRIDGE_FRAMES: tuple[BridgeFrame, ...] = ("mocap", "world")

GAP_FACTOR = 1.5
"""A frame interval beyond this many expected periods counts the frames it lost."""


class MocapSourceError(GroundstationError, ConnectionError):
    """The motion-capture system could not be reached or configured (one line)."""


class PoseSink(Protocol):
    """What the bridge needs of :class:`~groundstation.edges.mocap_zenoh.MocapPublisher`."""

    def publish(
        self,
        body: str,
        t_source_s: float,
        p_mocap_m: Sequence[float] | Any,
        q_mocap_rb: Sequence[float] | Any,
        seq: int,
    ) -> None: ...


def source_config(
    system: MocapSystem,
    host: str | None,
    options: Mapping[str, str],
    *,
    bodies: Sequence[str],
    rate_hz: float,
) -> dict[str, str]:
    """libmotioncapture's ``cfg`` for ``system``: ``hostname`` from ``host`` (not for mock),
    then ``options`` as given. The mock gets, unless set, every body level at the origin and
    ``frequency`` = ``rate_hz``."""
    cfg: dict[str, str] = {}
    if system == "mock":
        cfg["rigid_bodies"] = ";".join(f"{b}(0,0,0,1,0,0,0)" for b in bodies)
        cfg["frequency"] = str(max(1, round(rate_hz)))
    elif host is not None:
        cfg["hostname"] = host
    cfg.update(options)
    return cfg


VICON_PORT = 801
"""Vicon DataStream SDK's TCP port."""
NATNET_COMMAND_PORT = 1510
"""Motive's NatNet command port (UDP), libmotioncapture's ``port_command`` default."""
NAT_CONNECT = 0
"""NatNet message id of a client's connect request (answered with NAT_SERVERINFO)."""


def probe_server(system: MocapSystem, cfg: Mapping[str, str], timeout_s: float) -> None:
    """Check that a Vicon or OptiTrack server answers before ``connect_source``.

    libmotioncapture's Vicon and NatNet clients wait for their server with no timeout and
    without releasing Python's GIL, so an absent server would hang the process beyond reach of
    signals. Vicon: a TCP connection to port 801; OptiTrack: a NatNet NAT_CONNECT on the
    command port, answered by any datagram. Other systems fail or return on their own.
    """
    host = cfg.get("hostname", "localhost")
    if system == "vicon":
        try:
            socket.create_connection((host, VICON_PORT), timeout=timeout_s).close()
        except OSError as exc:
            raise MocapSourceError(
                f"no Vicon DataStream at {host}:{VICON_PORT}: {exc.strerror or exc}"
            ) from None
    elif system == "optitrack":
        try:
            port = int(cfg.get("port_command", str(NATNET_COMMAND_PORT)))
        except ValueError:
            raise MocapSourceError(f"port_command {cfg['port_command']!r}: not a port") from None
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
            sock.settimeout(timeout_s)
            try:
                sock.sendto(struct.pack("<HH", NAT_CONNECT, 0), (host, port))
                sock.recvfrom(65536)
            except OSError as exc:  # TimeoutError included
                why = "no answer" if isinstance(exc, TimeoutError) else exc.strerror or str(exc)
                raise MocapSourceError(
                    f"no NatNet server (Motive) at {host}:{port} within {timeout_s:g} s: {why}"
                ) from None


def connect_source(system: MocapSystem, cfg: Mapping[str, str]) -> Any:
    """``motioncapture.connect``; what it raises becomes a one-line :class:`MocapSourceError`."""
    import motioncapture  # the native extension: imported only when a bridge starts

    try:
        return motioncapture.connect(system, dict(cfg))
    except (RuntimeError, ValueError, OSError) as exc:
        where = cfg.get("hostname", "")
        raise MocapSourceError(
            f"cannot connect to {system}{' at ' + where if where else ''}: {exc}"
        ) from None


@dataclass
class BridgeStats:
    """Counters of a running bridge (thread-safe through :meth:`snapshot`)."""

    frames: int = 0
    """Frames the system delivered."""
    published: dict[str, int] = field(default_factory=dict)
    """Poses published per body."""
    missing: dict[str, int] = field(default_factory=dict)
    """Frames without the body (not tracked, or not in the system's model)."""
    invalid: dict[str, int] = field(default_factory=dict)
    """Poses not published: non-finite values or a zero quaternion (an occluded body)."""
    dropped_frames: int = 0
    """Frames lost to gaps: intervals over ``GAP_FACTOR`` periods, counted in periods."""
    latency_s: list[float] = field(default_factory=list)
    """Frame returned -> all bodies published, s, since the last window was taken."""
    frame_t_s: list[float] = field(default_factory=list)
    """Monotonic times of the frames since the last window was taken, s."""
    all_latency_s: list[float] = field(default_factory=list)
    """Every frame's latency since the start, s (for the totals)."""


@dataclass(frozen=True)
class BridgeWindow:
    """Rate and latency over the frames since the previous window."""

    frames: int
    rate_hz: float | None
    latency_p50_ms: float | None
    latency_p99_ms: float | None


class MocapBridge:
    """Reads frames from a libmotioncapture source and publishes the configured bodies.

    ``source`` is a ``motioncapture.MotionCapture`` (or anything with ``waitForNextFrame()`` and
    ``rigidBodies``, a mapping of name -> body with ``position`` (3,) and ``rotation`` .w .x .y
    .z); ``bodies`` None publishes every body the system tracks. :meth:`run` blocks until
    :meth:`stop` (from any thread) or ``max_frames``.
    """

    def __init__(
        self,
        source: Any,
        sink: PoseSink,
        config: MocapConfig,
        *,
        bodies: Sequence[str] | None,
        frame: BridgeFrame = "mocap",
        unix_clock: Callable[[], float] = time.time,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self._source = source
        self._sink = sink
        self._bodies = tuple(bodies) if bodies is not None else None
        self._to_world: MocapFrame | None = config.frame if frame == "world" else None
        self._period_s = 1.0 / config.gate.expected_rate_hz
        self._unix = unix_clock
        self._clock = clock
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._stats = BridgeStats()
        self._seq: dict[str, int] = {}
        self._last_frame_t: float | None = None

    def stop(self) -> None:
        """Ask :meth:`run` to return after the frame it waits for."""
        self._stop.set()

    def run(self, max_frames: int | None = None) -> None:
        """Publish frames until stopped (or ``max_frames`` frames)."""
        n = 0
        while not self._stop.is_set() and (max_frames is None or n < max_frames):
            self._source.waitForNextFrame()
            self.handle_frame(self._source.rigidBodies)
            n += 1

    def handle_frame(self, rigid_bodies: Mapping[str, Any]) -> None:
        """Publish one frame's bodies (stamped now) and count it."""
        t_unix, t0 = self._unix(), self._clock()
        names = self._bodies if self._bodies is not None else tuple(sorted(rigid_bodies))
        published: list[str] = []
        missing: list[str] = []
        invalid: list[str] = []
        for name in names:
            rb = rigid_bodies.get(name)
            if rb is None:
                missing.append(name)
                continue
            p = np.asarray(rb.position, dtype=float)
            r = rb.rotation
            q = np.array([r.w, r.x, r.y, r.z], dtype=float)
            norm = float(np.linalg.norm(q))
            if (
                p.shape != (3,)
                or not (np.all(np.isfinite(p)) and math.isfinite(norm))
                or norm < 0.5
            ):
                invalid.append(name)
                continue
            q = q / norm  # float32 on the wire from the system: re-normalised in double
            if self._to_world is not None:
                p, q = self._to_world.to_world(p, q)
            seq = self._seq.get(name, 0)
            self._sink.publish(name, t_unix, p, q, seq)
            self._seq[name] = seq + 1
            published.append(name)
        t1 = self._clock()
        with self._lock:
            s = self._stats
            s.frames += 1
            for name in published:
                s.published[name] = s.published.get(name, 0) + 1
            for name in missing:
                s.missing[name] = s.missing.get(name, 0) + 1
            for name in invalid:
                s.invalid[name] = s.invalid.get(name, 0) + 1
            if self._last_frame_t is not None:
                periods = (t0 - self._last_frame_t) / self._period_s
                if periods > GAP_FACTOR:
                    s.dropped_frames += round(periods) - 1
            self._last_frame_t = t0
            s.frame_t_s.append(t0)
            if published:
                s.latency_s.append(t1 - t0)
                s.all_latency_s.append(t1 - t0)

    def window(self) -> BridgeWindow:
        """Rate and latency since the previous call (its samples are then cleared)."""
        with self._lock:
            ts, lat = self._stats.frame_t_s, self._stats.latency_s
            self._stats.frame_t_s, self._stats.latency_s = ts[-1:], []
        rate = (len(ts) - 1) / (ts[-1] - ts[0]) if len(ts) >= 2 and ts[-1] > ts[0] else None
        return BridgeWindow(max(0, len(ts) - 1), rate, _pct_ms(lat, 50), _pct_ms(lat, 99))

    def totals(self) -> dict[str, Any]:
        """Counters since the start (JSON-able)."""
        with self._lock:
            s = self._stats
            return {
                "frames": s.frames,
                "published": dict(s.published),
                "missing": dict(s.missing),
                "invalid": dict(s.invalid),
                "dropped_frames": s.dropped_frames,
                "latency_p50_ms": _pct_ms(s.all_latency_s, 50),
                "latency_p99_ms": _pct_ms(s.all_latency_s, 99),
            }


def _pct_ms(xs: Sequence[float], q: float) -> float | None:
    return float(1e3 * np.percentile(np.asarray(xs), q)) if len(xs) else None
