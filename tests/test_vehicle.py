"""The simulated vehicle's read-outs and command handling (the fast sim's per-pose calls)."""

from __future__ import annotations

from groundstation.core.attitude.px4_like import Px4AttitudeConfig, Px4LikeAttitude
from groundstation.core.params import PAPER_VEHICLE
from groundstation.core.rotations import euler_to_quat
from groundstation.core.vehicle import RigidBodyState, SimulatedVehicle, VehicleCommand

P = PAPER_VEHICLE
START = RigidBodyState(
    t_s=0.25,
    p_world_m=(0.1, -0.2, 1.0),
    v_world_mps=(0.3, 0.0, -0.1),
    q_world_body=(1.0, 0.0, 0.0, 0.0),
    w_body_radps=(0.0, 0.1, 0.0),
    thrust_n=P.hover_thrust_n,
)


def vehicle() -> SimulatedVehicle:
    return SimulatedVehicle(P, Px4LikeAttitude(Px4AttitudeConfig(), P), initial=START)


def commands() -> list[tuple[tuple[float, float, float, float], float]]:
    """(attitude, normalized thrust) pairs that alternate, each held for several calls."""
    tilt = tuple(float(c) for c in euler_to_quat(0.1, -0.05, 0.2))
    q_tilt = (tilt[0], tilt[1], tilt[2], tilt[3])
    level = (1.0, 0.0, 0.0, 0.0)
    return [(level, 0.5)] * 3 + [(q_tilt, 0.55)] * 4 + [(level, 0.5)] * 2 + [(q_tilt, 0.45)] * 3


def test_pose_is_the_state_s_pose() -> None:
    v = vehicle()
    v.advance_to(0.3, VehicleCommand(q_world_body_sp=(1.0, 0.0, 0.0, 0.0), thrust_normalized=0.52))
    s = v.state
    assert v.pose() == (s.t_s, s.p_world_m, s.q_world_body)
    assert s.t_s == v.t_s


def test_a_held_command_object_flies_as_fresh_equal_commands_do() -> None:
    """The vehicle converts a command once and keeps it while the same object comes back: a
    changed command must still take effect, and holding one object must change nothing."""
    held, fresh = vehicle(), vehicle()
    objects: dict[tuple[tuple[float, float, float, float], float], VehicleCommand] = {}
    t = START.t_s
    for q, thrust in commands():
        t += 1.0 / 120.0
        cmd = objects.setdefault((q, thrust), VehicleCommand(q, thrust))
        held.advance_to(t, cmd)
        fresh.advance_to(t, VehicleCommand(q, thrust))
        assert held.state == fresh.state
    assert held.state != START
