"""The live tick's take-off on a fake clock with Tube-MPC: it flies to, and arrives at, the trial's
start point clipped into what the controller can hold; every event of a tick is logged."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import numpy.typing as npt

from groundstation.config.calibration_dir import load_calibration
from groundstation.config.mission_loader import load_mission
from groundstation.config.mocap_config import load_mocap_config
from groundstation.core.estimator import PoseEstimator
from groundstation.core.flight_fsm import FlightState, FsmState
from groundstation.core.live_view import CommandKind
from groundstation.core.maneuvers import takeoff_target
from groundstation.core.mocap_gate import MocapSample
from groundstation.core.signals import Estimate
from groundstation.edges.mavlink.link_config import Px4LinkConfig
from groundstation.live.selection import build_setup
from groundstation.live.settings import LiveSettings
from groundstation.live.tick import ControlTick, Px4State, TickInputs, TickOutput

REPO = Path(__file__).resolve().parents[1]
CAL = load_calibration(str(REPO / "calibration"))
TAKEOFF = load_mission(REPO / "missions" / "takeoff.toml")
FLYING = Px4State(link_up=True, armed=True, offboard=True, mode="OFFBOARD")
LEVEL_Q = np.array([1.0, 0.0, 0.0, 0.0])
DT_S = 1.0 / TAKEOFF.rate_hz


def tube_mpc_tick() -> ControlTick:
    s = LiveSettings(
        mission=TAKEOFF,
        controller="tube-mpc",
        calibration=CAL,
        mocap=load_mocap_config(REPO / "calibration" / "mocap.toml"),
        link=Px4LinkConfig(),
        log_path=Path("unused.mcap"),
    )
    return ControlTick(s, build_setup(s), PoseEstimator(CAL.controllers.estimator))


def at(
    tick: ControlTick, t: float, p: npt.NDArray[np.float64], command: CommandKind | None = None
) -> TickOutput:
    """One tick at ``t`` with the vehicle at rest at ``p`` (world ENU), mocap fresh."""
    est = Estimate(t_s=t, p_world_m=p.copy(), v_world_mps=np.zeros(3), q_world_body=LEVEL_Q)
    pose = MocapSample(
        body="quad1",
        seq=int(t / DT_S) + 1,
        t_source_s=t,
        t_arrival_s=t,
        latency_s=0.0,
        p_world_m=p.copy(),
        q_world_body=LEVEL_Q,
    )
    return tick.step(TickInputs(now_s=t, estimate=est, pose=pose, px4=FLYING, command=command))


def test_a_take_off_beside_a_floor_start_flies_to_and_arrives_where_tube_mpc_holds() -> None:
    tick = tube_mpc_tick()
    box = tick.controller.holdable_box_m  # type: ignore[union-attr]
    start = tick.reference.start_position()
    target = takeoff_target(start, box)
    assert target[2] > tick.s.fsm.arrive_tolerance_m  # above the floor start by more than it
    beside = start + np.array([0.2, 0.0, 0.0])
    tick.fsm.memory = FsmState(state=FlightState.ARMED, since_s=0.0)
    out = at(tick, 0.0, beside, CommandKind.TAKEOFF)
    assert out.state == FlightState.TAKEOFF
    t, k = 0.0, 0
    outs = []
    while t < 4.0:
        k += 1
        t = k * DT_S
        outs.append(at(tick, t, target))  # hovering at the target from the first tick on
        if outs[-1].state != FlightState.TAKEOFF:
            break
    control = outs[-2].sent.control  # the take-off's last tick: its move has ended
    assert control is not None
    np.testing.assert_allclose(
        control.preview.p_world_m, np.tile(target, (len(control.preview.t_s), 1)), atol=1e-9
    )
    last = outs[-1]
    assert last.state == FlightState.TRIAL
    assert abs(last.now_s - (DT_S + tick.s.fsm.takeoff_hold_s)) <= 1.5 * DT_S
    kinds = [e.kind for o in outs for e in o.events]
    assert "trial_start" in kinds
    assert not any(e.message.startswith("warning") for o in outs for e in o.events)


def test_on_the_ground_at_a_floor_start_tube_mpc_still_starts_the_trial_from_there() -> None:
    tick = tube_mpc_tick()
    tick.fsm.memory = FsmState(state=FlightState.ARMED, since_s=0.0)
    out = at(tick, 1.0, tick.reference.start_position(), CommandKind.TAKEOFF)
    assert out.state == FlightState.TRIAL
    assert "trial_start" in [e.kind for e in out.events]


def test_the_tick_logs_the_late_take_off_warning_on_the_tick_the_late_trial_starts() -> None:
    tick = tube_mpc_tick()
    target = takeoff_target(tick.reference.start_position(), tick.controller.holdable_box_m)  # type: ignore[union-attr]
    tick.fsm.memory = FsmState(state=FlightState.TAKEOFF, since_s=0.0)
    late_s = tick.s.fsm.takeoff_timeout_s
    out = at(tick, late_s, target + np.array([0.2, 0.0, 0.0]))  # inside the wider band only
    assert out.state == FlightState.TRIAL
    fsm = [(e.message, e.level) for e in out.events if e.kind == "fsm"]
    assert len(fsm) == 2
    assert fsm[0][0].startswith("warning: take-off not") and fsm[0][1] == 3
    assert fsm[1][0].startswith("trial start (late")
