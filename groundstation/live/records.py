"""The log records of one live tick (one function, so that the tick record shared with the sim
and replay can replace it in one place)."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

from groundstation.core.mocap_gate import MocapSample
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


def tick_messages(
    now: float, sent: Sent, timing: TickTiming
) -> Iterator[tuple[str, float, dict[str, Any]]]:
    """``(topic, t_s, message)`` of every channel the tick logs."""
    res = sent.control
    if res is None:
        if sent.setpoint is not None:
            sp = sent.setpoint
            yield (
                "/control/setpoint",
                now,
                _setpoint(
                    now,
                    [0.0, 0.0, 0.0],
                    sp.q_world_body,
                    sp.thrust_n,
                    sent.thrust_normalized,
                    sent.phase,
                ),
            )
        if sent.reference is not None:
            r = sent.reference
            yield (
                "/reference",
                now,
                _reference(
                    now,
                    sent.mission_t_s,
                    r.p_world_m,
                    r.v_world_mps,
                    r.a_world_mps2,
                    r.yaw_rad,
                    sent.phase,
                ),
            )
        return
    e, pv, d = res.estimate, res.preview, res.output.diagnostics
    yield (
        "/estimate",
        now,
        {
            "t_s": now,
            "p_world_m": e.p_world_m,
            "v_world_mps": e.v_world_mps,
            "q_world_body": e.q_world_body,
        },
    )
    yield (
        "/reference",
        now,
        _reference(
            now,
            sent.mission_t_s,
            pv.p_world_m[0],
            pv.v_world_mps[0],
            pv.a_world_mps2[0],
            float(pv.yaw_rad[0]),
            sent.phase,
        ),
    )
    yield (
        "/control/setpoint",
        now,
        _setpoint(
            now,
            res.output.a_world_mps2,
            res.setpoint.q_world_body,
            res.setpoint.thrust_n,
            sent.thrust_normalized,
            sent.phase,
        ),
    )
    yield (
        "/control/diagnostics",
        now,
        {
            "t_s": now,
            "controller": timing.controller,
            "status": d.status,
            "cost": d.cost,
            "iterations": d.iterations,
            "solve_time_s": d.solve_time_s,
            "fallback_count": d.fallback_count,
            "step_latency_s": timing.step_latency_s,
            "tube_violation": sent.tube_violation,
            "tick_trigger": timing.trigger,
            "deadline_t_s": timing.deadline_s,
            "sent_t_s": timing.sent_s,
            "pose_seq": timing.pose_seq,
            "pose_arrival_t_s": timing.pose_arrival_s,
            "pose_handled_t_s": timing.pose_handled_s,
        },
    )
    if d.nominal_p_world_m is not None:
        v = d.nominal_v_world_mps
        yield (
            "/control/nominal",
            now,
            {
                "t_s": now,
                "p_world_m": d.nominal_p_world_m,
                "v_world_mps": v if v is not None else [],
            },
        )
    if d.tube_halfwidth_m is not None:
        center = d.nominal_p_world_m[0] if d.nominal_p_world_m is not None else e.p_world_m
        yield (
            "/control/tube",
            now,
            {
                "t_s": now,
                "halfwidth_m": d.tube_halfwidth_m,
                "center_world_m": center,
            },
        )


def _setpoint(t: float, a: Any, q: Any, thrust_n: float, thrust_norm: float, phase: str) -> Any:
    return {
        "t_s": t,
        "a_world_mps2": a,
        "q_world_body": q,
        "thrust_n": thrust_n,
        "thrust_normalized": thrust_norm,
        "phase": phase,
    }


def _reference(t: float, mission_t: float, p: Any, v: Any, a: Any, yaw: float, phase: str) -> Any:
    return {
        "t_s": t,
        "mission_t_s": mission_t,
        "p_world_m": p,
        "v_world_mps": v,
        "a_world_mps2": a,
        "yaw_rad": yaw,
        "phase": phase,
    }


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
