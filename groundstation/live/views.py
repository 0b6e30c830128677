"""The live state as views (the dashboard) see it."""

from __future__ import annotations

from typing import Any

from groundstation.core.live_view import LiveSnapshot
from groundstation.core.mocap_gate import MocapSample
from groundstation.core.rotations import as_vec3
from groundstation.edges.mavlink.telemetry import BatteryTelemetry
from groundstation.live.settings import LiveSettings
from groundstation.live.tick import ControlTick, Px4State


def live_snapshot(
    now: float,
    s: LiveSettings,
    tick: ControlTick,
    *,
    pose: MocapSample | None,
    px4: Px4State,
    battery: BatteryTelemetry | None,
    link_rate_hz: float,
    mocap_rate_hz: float,
    ev_rate_hz: float,
    operator_client_id: int,
    last_command_result: str,
) -> LiveSnapshot:
    """One snapshot at ``now``."""
    res = tick.last_control
    d = res.output.diagnostics if res is not None else None
    ref_p = res.preview.p_world_m[0] if res is not None else None
    return LiveSnapshot(
        t_s=now,
        flight_state=tick.state,
        mission_name=s.mission.name,
        controller=s.controller,
        p_world_m=as_vec3(pose.p_world_m) if pose is not None else None,
        q_world_body=_quat(pose.q_world_body) if pose is not None else None,
        reference_p_world_m=as_vec3(ref_p) if ref_p is not None else None,
        nominal_p_world_m=tuple(as_vec3(r) for r in d.nominal_p_world_m)
        if d is not None and d.nominal_p_world_m is not None
        else (),
        tube_halfwidth_m=as_vec3(d.tube_halfwidth_m)
        if d is not None and d.tube_halfwidth_m is not None
        else None,
        tube_violation=tick.tube_violation,
        tube_violations=tick.tube_violations,
        position_error_m=as_vec3(pose.p_world_m - ref_p)
        if pose is not None and ref_p is not None
        else None,
        thrust_n=res.setpoint.thrust_n if res is not None else None,
        solve_time_s=d.solve_time_s if d is not None else None,
        link_up=px4.link_up,
        link_rate_hz=link_rate_hz,
        mocap_rate_hz=mocap_rate_hz,
        ev_rate_hz=ev_rate_hz,
        px4_mode=px4.mode,
        armed=px4.armed,
        battery_pct=100.0 * battery.remaining_fraction
        if battery is not None and battery.remaining_fraction >= 0
        else None,
        operator_client_id=operator_client_id,
        last_command_result=last_command_result,
        mission_source=s.mission.source,
        ready_for_trial=tick.ready_for_trial,
    )


def _quat(a: Any) -> tuple[float, float, float, float]:
    return (float(a[0]), float(a[1]), float(a[2]), float(a[3]))
