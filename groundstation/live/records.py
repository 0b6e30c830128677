"""The log records of the live side: each tick's (through ``core/tick_record``) and each pose's,
and where they go: a :class:`LogSink` (a whole :class:`LogWriter`, or one vehicle's
:class:`NamespacedLog` of a fleet's writer)."""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from typing import Any, Protocol

from groundstation.core.missions import Mission
from groundstation.core.mocap_gate import MocapSample
from groundstation.core.tick_record import TickLog, TickRecord, reference_message, setpoint_message
from groundstation.edges.mcap_log import LogWriter, stamp
from groundstation.edges.run_metadata import build_metadata
from groundstation.live.selection import controller_config
from groundstation.live.settings import LiveSettings
from groundstation.live.tick import Sent


def live_metadata(
    s: LiveSettings, extra: Mapping[str, str] | None = None
) -> dict[str, dict[str, str]]:
    """The metadata records of a live log of ``s`` (``extra``: more fields of the run record)."""
    return build_metadata(
        driver="live",
        mission=s.mission,
        params=s.calibration.params,
        controller=s.controller,
        controller_config=controller_config(s),
        controllers_text=s.calibration.controllers.text,
        seed=None,
        attitude="px4",
        extra={
            "vehicle_url": s.link.url,
            "mavlink_signing": (
                "off" if s.link.signing_key is None else f"on (key id {s.link.signing_key.key_id})"
            ),
            "tick_source": str(s.tick_source),
            "control_rate_hz": repr(s.mission.rate_hz),
            **(extra or {}),
        },
    )


class LogSink(Protocol):
    """What the live service writes its records and events to."""

    def write(self, topic: str, t_s: float, message: Mapping[str, Any]) -> None: ...

    def event(self, t_s: float, kind: str, message: str, level: int = 2) -> None: ...


class NamespacedLog:
    """One vehicle's view of a fleet's :class:`LogWriter`: every topic under ``/<name>``
    (``/quad2/estimate``, ``/quad2/mocap/quad2/pose``), events on ``/<name>/events``. The writer
    is the fleet's: this view neither creates nor closes it."""

    def __init__(self, name: str, writer: LogWriter | None = None) -> None:
        if not name or "/" in name:
            raise ValueError(f"vehicle name {name!r}: must be non-empty, without '/'")
        self.writer = writer
        """The fleet's writer (None until the fleet opens it: nothing is written before)."""
        self.name = name
        self.prefix = "/" + name
        """Topic prefix."""
        self.frame_prefix = name + "/"
        """Prefix of the vehicle's frame ids in ``/tf`` (the world frame is shared)."""
        self._events_topic = self.prefix + "/events"
        # Each topic's full name, built on its first message, not on every one.
        self._topics: dict[str, str] = {}

    def write(self, topic: str, t_s: float, message: Mapping[str, Any]) -> None:
        """``message`` on ``/<name><topic>``."""
        if self.writer is not None:
            full = self._topics.get(topic) or self._topics.setdefault(topic, self.prefix + topic)
            self.writer.write(full, t_s, message)

    def event(self, t_s: float, kind: str, message: str, level: int = 2) -> None:
        """An event on ``/<name>/events``."""
        if self.writer is not None:
            self.writer.event(t_s, kind, message, level, topic=self._events_topic)


@dataclass(frozen=True)
class TickTiming:
    """The live scheduling facts of one tick, known once its setpoint is sent."""

    controller: str
    """Position controller name."""
    trigger: str
    """What started the tick ("mocap" or "clock")."""
    deadline_s: float
    """The deadline it ran for, s."""
    sent_s: float
    """When its setpoint left, s."""
    pose_seq: int | None
    """The newest pose's sequence number."""
    pose_arrival_s: float | None
    """Its arrival on zenoh's thread, s."""
    pose_handled_s: float | None
    """When the loop handled it, s."""

    @property
    def step_latency_s(self) -> float | None:
        """Pose arrival -> setpoint sent, s."""
        return None if self.pose_arrival_s is None else self.sent_s - self.pose_arrival_s


class LiveTickLog:
    """The log records of the live ticks of one mission, through the tick record every driver
    shares (so a live log has the sim's channels, Foxglove views included)."""

    def __init__(self, mission: Mission, body: str, frame_prefix: str = "") -> None:
        self._log = TickLog(mission, body, frame_prefix=frame_prefix)

    def messages(
        self, now: float, sent: Sent, timing: TickTiming
    ) -> Iterator[tuple[str, float, dict[str, Any]]]:
        """``(topic, t_s, message)`` of every channel the tick at ``now`` logs."""
        res = sent.control
        if res is not None:
            rec = TickRecord.from_tick(
                now,
                res,
                mission_t_s=sent.mission_t_s,
                thrust_normalized=sent.thrust_normalized,
                step_latency_s=timing.step_latency_s,
                controller=timing.controller,
                phase=sent.phase,
                driver_diagnostics={
                    "tube_violation": sent.tube_violation,
                    "tick_trigger": timing.trigger,
                    "deadline_t_s": timing.deadline_s,
                    "sent_t_s": timing.sent_s,
                    "pose_seq": timing.pose_seq,
                    "pose_arrival_t_s": timing.pose_arrival_s,
                    "pose_handled_t_s": timing.pose_handled_s,
                },
            )
            yield from self._log.messages(rec)
            return
        sp = sent.setpoint
        if sp is not None:
            msg = setpoint_message(
                now, _ZERO3, sp.q_world_body, sp.thrust_n, sent.thrust_normalized, sent.phase
            )
            yield "/control/setpoint", now, msg
        r = sent.reference
        if r is not None:
            msg = reference_message(
                now,
                sent.mission_t_s,
                r.p_world_m,
                r.v_world_mps,
                r.a_world_mps2,
                r.yaw_rad,
                sent.phase,
            )
            yield "/reference", now, msg


_ZERO3 = (0.0, 0.0, 0.0)


def pose_message(sample: MocapSample, handled_s: float) -> dict[str, Any]:
    """``/mocap/<body>/pose``: a foxglove PoseInFrame (world frame) plus its timing, for a pose
    the loop handled at ``handled_s``."""
    pose = sample.pose
    p, q = pose.p_world_m, pose.q_world_body
    return {
        "timestamp": stamp(pose.t_s),
        "frame_id": "world",
        "pose": {
            "position": {"x": p[0], "y": p[1], "z": p[2]},
            "orientation": {"x": q[1], "y": q[2], "z": q[3], "w": q[0]},
        },
        "t_s": pose.t_s,
        "arrival_t_s": sample.t_arrival_s,
        "handled_t_s": handled_s,
        "latency_s": sample.latency_s,
        "seq": sample.seq,
    }
