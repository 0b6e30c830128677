"""The log records of the live side: each tick's (through ``core/tick_record``) and each pose's."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

from groundstation.core.missions import Mission
from groundstation.core.mocap_gate import MocapSample
from groundstation.core.tick_record import TickLog, TickRecord, reference_message, setpoint_message
from groundstation.edges.mcap_log import stamp
from groundstation.live.tick import Sent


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

    def __init__(self, mission: Mission, body: str) -> None:
        self._log = TickLog(mission, body)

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
