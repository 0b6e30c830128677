"""The ``px4`` baseline (PX4's own position control) in the fast sim: one cascade in the core,
the same one the mock flies, fed with the reference as the live service sends it, flying every
trial on both airframes; logged through the tick record like every controller."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import pytest

from groundstation.analysis.trial import analyze_log
from groundstation.config.calibration_dir import load_calibration
from groundstation.config.mission_loader import load_mission
from groundstation.core.attitude.px4_like import Px4AttitudeConfig, Px4LikeAttitude
from groundstation.core.controllers.px4_position import (
    MPC_DEFAULTS,
    Px4PositionControl,
    body_z_to_attitude,
    default_gains,
    gains_from_params,
)
from groundstation.core.controllers.registry import PX4_CONTROLLER, SIM_CONTROLLERS
from groundstation.core.missions import Reference
from groundstation.core.params import PAPER_VEHICLE
from groundstation.core.rotations import quat_to_matrix
from groundstation.core.vehicle import SimulatedVehicle
from groundstation.edges.mavlink import px4_modes as modes
from groundstation.edges.mavlink.vehicle_messages import (
    CommandIn,
    Inbound,
    PositionTargetIn,
    Received,
    SetGlobalOriginIn,
    VisionPoseIn,
)
from groundstation.edges.mavlink.wire import EstimatorType, GlobalOrigin, MavCmd
from groundstation.edges.mcap_log import read_log
from groundstation.errors import UsageError
from groundstation.mock.px4 import MockPx4, MockPx4Config
from groundstation.mock.px4_config import DEFAULT_PARAMS
from groundstation.sim.fast_sim import SimSetup, run_sim

REPO = Path(__file__).resolve().parents[1]
AIRFRAMES = {
    "default": REPO / "calibration",
    "sih": REPO / "calibration" / "airframes" / "sih.toml",
}
TRIALS = ("takeoff", "point_to_point", "circle", "fan")

# Bounds on seed 0, about 1.3x the figures measured when the baseline was added
# (RMSE / max error / distance from the end reference at the end, m):
#   default: takeoff 0.254 / 1.000 / 0.132, point_to_point 0.352 / 1.154 / 0.085,
#            circle 0.417 / 0.561 / 0.087, fan 0.113 / 0.190 / 0.116
#   sih:     takeoff 0.267 / 1.000 / 0.126, point_to_point 0.316 / 1.112 / 0.065,
#            circle 0.257 / 0.364 / 0.139, fan 0.101 / 0.154 / 0.128
# (a take-off's max error is its start on the ground 1 m below the reference; a step's is the
# step).
BOUNDS_M = {
    ("default", "takeoff"): (0.33, 1.05, 0.18),
    ("default", "point_to_point"): (0.46, 1.25, 0.12),
    ("default", "circle"): (0.55, 0.73, 0.12),
    ("default", "fan"): (0.15, 0.25, 0.16),
    ("sih", "takeoff"): (0.35, 1.05, 0.17),
    ("sih", "point_to_point"): (0.42, 1.2, 0.09),
    ("sih", "circle"): (0.34, 0.48, 0.18),
    ("sih", "fan"): (0.14, 0.21, 0.17),
}


@pytest.mark.parametrize("airframe", sorted(AIRFRAMES))
@pytest.mark.parametrize("trial", TRIALS)
def test_px4_flies_every_trial_on_both_airframes(airframe: str, trial: str, tmp_path: Path) -> None:
    cal = load_calibration(str(AIRFRAMES[airframe]))
    mission = load_mission(REPO / "missions" / f"{trial}.toml")
    log = tmp_path / "px4.mcap"
    res = run_sim(SimSetup(mission, PX4_CONTROLLER, 0, cal.params, cal.controllers), log)
    m = analyze_log(log).as_json()
    rmse, max_error, final = BOUNDS_M[(airframe, trial)]
    end = Reference(mission).sample(mission.duration_s).p_world_m
    assert m["rmse_m"] < rmse
    assert m["max_error_m"] < max_error
    assert math.dist(res.final_state.p_world_m, end) < final
    # Upright all the way (PX4's tilt limit MPC_TILTMAX_AIR = 35 deg, with the attitude loop's
    # tracking on top).
    tilts = [
        math.degrees(math.acos(max(-1.0, min(1.0, quat_to_matrix(q)[2][2]))))
        for q in (msg["q_world_body"] for msg in read_log(log).topic("/vehicle/true_state"))
    ]
    assert max(tilts) < 40.0


def test_a_px4_run_logs_the_tick_record_with_px4_s_commands(tmp_path: Path) -> None:
    mission = replace(load_mission(REPO / "missions" / "circle.toml"), duration_s=3.0)
    log = tmp_path / "px4.mcap"
    res = run_sim(
        SimSetup(mission, "px4", 0, PAPER_VEHICLE, load_calibration(None).controllers), log
    )
    raw = read_log(log)
    diag = raw.topic("/control/diagnostics")
    assert len(diag) == res.ticks == len(raw.topic("/estimate")) == len(raw.topic("/reference"))
    assert {d["controller"] for d in diag} == {"px4"} and {d["status"] for d in diag} == {"px4"}
    # EKF2 follows the forwarded mocap: its estimate stays near the ground station's.
    assert max(d["ekf2_offset_m"] for d in diag) < 0.02
    assert raw.topic("/control/nominal") == [] and raw.topic("/control/tube") == []
    assert len(raw.topic("/vehicle/true_state")) == res.ticks
    sp = raw.topic("/control/setpoint")
    # The setpoint is PX4's: thrust within MPC_THR_MIN..MPC_THR_MAX, hover-scaled.
    assert all(0.08 <= s["thrust_normalized"] <= 1.0 for s in sp)
    assert sum(s["thrust_normalized"] for s in sp) / len(sp) == pytest.approx(
        PAPER_VEHICLE.hover_throttle, abs=0.05
    )
    assert raw.metadata["controller"]["name"] == "px4"


def test_px4_is_a_sim_controller_but_not_one_the_registry_builds() -> None:
    assert SIM_CONTROLLERS[-1] == "px4" and "px4" not in SIM_CONTROLLERS[:-1]
    from groundstation.core.controllers.registry import make_controller

    mission = load_mission(REPO / "missions" / "circle.toml")
    cal = load_calibration(None)
    with pytest.raises(UsageError, match="PX4's own position control"):
        make_controller("px4", cal.controllers, cal.params, mission)


def test_the_mock_s_parameter_defaults_are_the_core_s() -> None:
    mock = {p.name: p.default for p in DEFAULT_PARAMS}
    for name, value in MPC_DEFAULTS.items():
        assert float(mock[name]) == pytest.approx(value, abs=1e-9), name
    assert default_gains(0.42).thr_hover == 0.42
    assert default_gains(0.5) == gains_from_params(MPC_DEFAULTS.__getitem__)


def test_body_z_to_attitude_puts_body_z_on_the_thrust_and_keeps_the_heading() -> None:
    for z, yaw in (((0.0, 0.0, 1.0), 0.7), ((0.3, -0.2, 0.9), -2.0), ((0.0, 0.5, 0.8), 3.0)):
        n = math.sqrt(sum(c * c for c in z))
        zu = tuple(c / n for c in z)
        r = quat_to_matrix(body_z_to_attitude((zu[0], zu[1], zu[2]), yaw))
        assert [r[i][2] for i in range(3)] == pytest.approx(list(zu), abs=1e-12)
        # Body x lies in the vertical plane of the heading.
        assert -math.sin(yaw) * r[0][0] + math.cos(yaw) * r[1][0] == pytest.approx(0.0, abs=1e-12)


GCS = ("127.0.0.1", 14540)
DT = 0.004


def test_the_mock_flies_the_core_cascade(tmp_path: Path) -> None:
    """The mock PX4 in OFFBOARD with a position target carrying velocity and acceleration
    feed-forward commands, step for step, what the core cascade commands on the mock's EKF2
    estimate for the same target (the mock's local-frame conversion and setpoint intake in
    between): equal to 1e-12 in attitude and thrust."""
    vehicle = SimulatedVehicle(PAPER_VEHICLE, Px4LikeAttitude(Px4AttitudeConfig(), PAPER_VEHICLE))
    px4 = MockPx4(MockPx4Config(ekf2_fusion_delay_s=0.0), vehicle)
    t = 0.0

    def send(msg: Inbound) -> None:
        px4.handle(t, Received(t, GCS, 255, 190, msg))

    def command(cmd: int, *params: float) -> None:
        p = [*params, *([0.0] * (7 - len(params)))]
        send(CommandIn(cmd, (p[0], p[1], p[2], p[3], p[4], p[5], p[6]), 1, 1, 0, None))

    send(SetGlobalOriginIn(1, GlobalOrigin(47.397742, 8.545594, 488.0)))
    shadow = Px4PositionControl()
    diffs: list[float] = []
    last_t = t
    flying = False
    next_vision = 0.0
    steps = 0
    while t < 8.0:
        t += DT
        s = px4.vehicle.state
        if t >= next_vision:
            send(
                VisionPoseIn("odometry", t, s.p_world_m, s.q_world_body, EstimatorType.VISION, True)
            )
            next_vision = t + 1.0 / 30.0
        # A moving target: 0.3 m/s along x at 1 m, with its velocity and a small acceleration.
        p_world = (0.3 * max(0.0, t - 3.0), 0.1, 1.0)
        v_ff, a_ff, yaw = (0.3 if t > 3.0 else 0.0, 0.0, 0.0), (0.05, -0.02, 0.0), 0.4
        send(
            PositionTargetIn(
                1, 1, t, 1, 0, px4.p_local_of_world(p_world), v_ff, a_ff, yaw, math.nan
            )
        )
        if not flying and t > 2.5:
            command(MavCmd.DO_SET_MODE, *modes.OFFBOARD.do_set_mode_params)
            command(MavCmd.COMPONENT_ARM_DISARM, 1.0)
            flying = px4.armed and px4.mode == modes.OFFBOARD
            if flying:
                shadow.reset()
        px4.step(t)
        if flying:
            p_est, v_est = px4.ekf2.estimate()
            want = shadow.update(
                t - last_t, p_est, v_est, p_world, v_ff, a_ff, yaw, gains_from_params(px4.param)
            )
            got = px4.last_command
            diffs.append(abs(got.thrust_normalized - want.thrust_normalized))
            diffs.extend(
                abs(a - b) for a, b in zip(got.q_world_body_sp, want.q_world_body_sp, strict=True)
            )
            steps += 1
        last_t = t
    assert flying and steps > 1000
    assert max(diffs) < 1e-12
    assert px4.vehicle.state.p_world_m[2] > 0.8  # it flew
