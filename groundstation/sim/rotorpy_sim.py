"""Our controllers flown inside RotorPy, a simulator we did not write, on its Crazyflie.

RotorPy (``rotorpy``, a dev dependency, imported only inside these functions) integrates its
``Multirotor`` (rotor thrust k_eta w^2, first-order motors tau_m, rotor drag, ground contact)
under ``control_abstraction="cmd_ctatt"``: each physics step takes a collective thrust (N) and
an attitude quaternion (scalar-last) and RotorPy's own attitude PD (kp_att, kd_att) turns them
into motor speeds. RotorPy's world is z up with gravity along -z and its body z is the thrust
axis (rotor positions +-x, +-y): the ground station's world ENU and body FLU, so positions and
rotations pass unchanged; only the quaternion order differs (RotorPy and scipy: x, y, z, w).

The loop: the true pose at ``mocap_hz`` (120 Hz, no noise, no latency) feeds the pipeline of
``groundstation.api`` (estimator -> reference -> controller -> attitude mapping) and every
``1 / mission.rate_hz`` (30 Hz) its setpoint becomes RotorPy's command, held until the next
tick. ``rotorpy-se3`` is RotorPy's own ``SE3Control`` on the same reference, the same estimate
(velocity from our estimator: mocap gives poses only; body rates are not used by its thrust and
attitude outputs) and the same rate. The missions' simulated disturbances (the paper's sigma,
the fan) are the fast sim's and are not applied here: RotorPy runs are nominal, with an optional
constant wind (acting through RotorPy's rotor drag) and a true mass off the model's.

The controllers are designed on a calibration derived from RotorPy's own Crazyflie parameters
(:func:`crazyflie_vehicle_toml`, validated like any airframe file); the rest of the calibration
directory (controllers.toml, disturbance.toml) is shared, as for every airframe.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping
from dataclasses import dataclass, replace
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np

from groundstation.api import CONTROLLER_NAMES, Pipeline, build_pipeline
from groundstation.config.calibration_dir import Calibration, load_calibration
from groundstation.config.calibration_loader import parse_vehicle
from groundstation.core.controllers.base import ControlDiagnostics, ControlOutput
from groundstation.core.estimator import PoseEstimator
from groundstation.core.metrics import TrackingMetrics, tracking_errors
from groundstation.core.missions import Mission, Reference, TakeoffTrial
from groundstation.core.params import GRAVITY_MPS2, VehicleParams
from groundstation.core.pipeline import TickResult
from groundstation.core.rotations import Vec3, euler_to_quat
from groundstation.core.signals import AttitudeSetpoint, PoseSample
from groundstation.core.tick_record import TickLog, TickRecord
from groundstation.core.vehicle import RigidBodyState
from groundstation.edges.mcap_log import LogWriter
from groundstation.edges.run_metadata import build_metadata
from groundstation.errors import UsageError
from groundstation.sim.fast_sim import _PoseLog

SE3_CONTROLLER = "rotorpy-se3"
"""RotorPy's own geometric controller (``rotorpy.controllers.quadrotor_control.SE3Control``)."""

ROTORPY_CONTROLLERS = (*CONTROLLER_NAMES, SE3_CONTROLLER)
"""What :func:`run_rotorpy` flies."""

CRAZYFLIE_AIRFRAME = "rotorpy-crazyflie"
"""Airframe name of the calibration derived from RotorPy's Crazyflie (log metadata)."""

MAPPING_MAX_TILT_DEG = 35.0
"""Tilt limit of our attitude mapping on the Crazyflie, deg (as on every airframe we fly)."""


def require_rotorpy() -> ModuleType:
    """The ``rotorpy`` package, or one UsageError line saying how to get it."""
    try:
        import rotorpy
    except ImportError:
        raise UsageError(
            "--simulator rotorpy needs the rotorpy package (a dev dependency): "
            "pip install -e '.[dev]' or pip install 'rotorpy>=3.0,<4'"
        ) from None
    return rotorpy


def rotorpy_crazyflie() -> dict[str, Any]:
    """A copy of RotorPy's ``crazyflie_params.quad_params``."""
    require_rotorpy()
    from rotorpy.vehicles.crazyflie_params import quad_params

    return dict(quad_params)


def hover_rotor_speed_radps(quad: Mapping[str, Any]) -> float:
    """Rotor speed that holds ``quad`` in hover: m g = n k_eta w^2, rad/s."""
    return math.sqrt(quad["mass"] * GRAVITY_MPS2 / (quad["num_rotors"] * quad["k_eta"]))


def crazyflie_vehicle_toml(quad: Mapping[str, Any]) -> str:
    """A vehicle file (``calibration/vehicle.toml`` layout) derived from RotorPy's parameters.

    - mass, inertia diagonal: as given (Ixy = Iyz = Ixz = 0 for the Crazyflie);
    - full-throttle thrust n k_eta w_max^2; ``hover_throttle`` = m g over it (thrust linear in
      the normalized command, as our model has it); max thrust 90 % of full (attitude headroom,
      as the SIH airframe), min thrust 10 % of hover;
    - translational drag: RotorPy's rotor drag H = -w_i diag(k_d, k_d, k_z) v per rotor, linear
      in the airspeed, summed over the rotors at hover speed: K = n w_hover (k_d, k_d, k_z)
      (body axes, taken as world axes near level; the quadratic parasitic drag c_D is 0 here);
    - thrust and torque lags: the motors' tau_m (w follows first order; T ~ w^2 keeps the time
      constant for small changes);
    - torque per axis: roll/pitch 2 f_max |r_y| (two rotors full, two off), yaw 2 f_max k_m/k_eta.
    """
    n = int(quad["num_rotors"])
    f_max = quad["k_eta"] * quad["rotor_speed_max"] ** 2
    full = n * f_max
    hover = quad["mass"] * GRAVITY_MPS2
    w_hover = hover_rotor_speed_radps(quad)
    kd_xy = n * w_hover * quad["k_d"]
    kd_z = n * w_hover * quad["k_z"]
    arm_x = max(abs(float(r[0])) for r in quad["rotor_pos"].values())
    arm_y = max(abs(float(r[1])) for r in quad["rotor_pos"].values())
    yaw_arm = quad["k_m"] / quad["k_eta"]
    inertia = [quad["Ixx"], quad["Iyy"], quad["Izz"]]
    return "\n".join(
        [
            "# Derived from RotorPy's crazyflie_params.quad_params (rotorpy/vehicles/crazyflie_params.py)",
            "[vehicle]",
            f"mass_kg = {quad['mass']!r}",
            f"inertia_kgm2 = [{', '.join(repr(float(j)) for j in inertia)}]",
            f"drag_translational_nspm = [{kd_xy!r}, {kd_xy!r}, {kd_z!r}]",
            "drag_rotational_nmsprad = [0.0, 0.0, 0.0]",
            f"hover_throttle = {hover / full!r}",
            f"thrust_time_constant_s = {float(quad['tau_m'])!r}",
            f"torque_time_constant_s = {float(quad['tau_m'])!r}",
            f"max_tilt_deg = {MAPPING_MAX_TILT_DEG!r}",
            f"min_thrust_n = {0.1 * hover!r}",
            f"max_thrust_n = {0.9 * full!r}",
            f"max_torque_nm = [{2 * f_max * arm_y!r}, {2 * f_max * arm_x!r}, {2 * f_max * yaw_arm!r}]",
            "[source]",
            'method = "derived in code from RotorPy crazyflie_params (groundstation/sim/rotorpy_sim.py)"',
            'date = ""',
            'log = ""',
            "",
        ]
    )


def crazyflie_params(quad: Mapping[str, Any]) -> VehicleParams:
    """:func:`crazyflie_vehicle_toml`, validated as every airframe file is."""
    params, _ = parse_vehicle(
        crazyflie_vehicle_toml(quad), "RotorPy crazyflie_params (derived)", CRAZYFLIE_AIRFRAME
    )
    return params


def crazyflie_calibration(
    calibration: str | Calibration | None, quad: Mapping[str, Any]
) -> Calibration:
    """The calibration ``calibration`` (a directory, or one already loaded: its controllers and
    disturbance bounds) with the vehicle replaced by RotorPy's Crazyflie."""
    cal = calibration if isinstance(calibration, Calibration) else load_calibration(calibration)
    return replace(cal, params=crazyflie_params(quad), vehicle_path=None)


@dataclass(frozen=True)
class RotorPySetup:
    """One RotorPy flight."""

    mission: Mission
    """The mission (its reference and control rate; its simulated disturbances are not used)."""
    controller: str
    """One of :data:`ROTORPY_CONTROLLERS`."""
    calibration: str | Calibration | None = None
    """Calibration directory, or one loaded, for controllers.toml and disturbance.toml (the
    vehicle is RotorPy's)."""
    physics_hz: float = 240.0
    """RotorPy step rate, Hz: also its attitude PD's rate (RotorPy computes motor speeds once
    per step); a multiple of ``mocap_hz`` and of the mission's rate. RotorPy's own Environment
    steps at 100 Hz; 480 Hz moved the circle's RMSE by 0.02 mm (Tube-MPC and SE3, 8 s)."""
    mocap_hz: float = 120.0
    """True-pose rate, Hz."""
    preroll_s: float = 0.5
    """Closed-loop time before the trial starts (reference held at its start), s."""
    duration_s: float | None = None
    """Trial time flown, s (None: the mission's ``duration_s``)."""
    wind_world_mps: Vec3 = (0.0, 0.0, 0.0)
    """Constant wind, world ENU, m/s (RotorPy applies it through rotor drag)."""
    mass_scale: float = 1.0
    """True mass over the model's (the controllers stay designed on the model)."""


@dataclass(frozen=True)
class RotorPyResult:
    """A RotorPy flight's figures (the log, if written, has the rest)."""

    tracking: TrackingMetrics
    """True position against the reference at the control ticks of the trial window."""
    final_error_m: float
    """|true position - reference| at the last tick of the window, m."""
    sim_time_s: float
    """Simulated time, s."""
    wall_time_s: float
    """Wall time of the loop, s."""
    ticks: int
    """Control ticks that produced a setpoint."""
    fallbacks: int
    """Ticks whose status was not the controller's nominal answer ("ok", "px4")."""
    thrust_range_n: tuple[float, float]
    """Smallest and largest commanded collective thrust, N."""
    max_rotor_speed_fraction: float
    """Largest true rotor speed over RotorPy's rotor_speed_max (1 = a motor saturated)."""
    max_tilt_rad: float
    """Largest true tilt (body z from world z) during the trial, rad."""
    left_geofence: bool
    """The true position left the mission's geofence during the trial (the run stops 1 m out)."""
    params: VehicleParams
    """The vehicle the controllers were designed on."""
    log_path: Path | None
    """The MCAP log, if one was written."""


def _initial_state(mission: Mission, quad: Mapping[str, Any]) -> dict[str, Any]:
    """RotorPy's state dict: on the ground (rotors still) for take-off, hovering at the trial's
    start otherwise; heading the mission's."""
    p0 = Reference(mission).start_position()
    on_ground = isinstance(mission.trial, TakeoffTrial)
    w, x, y, z = (float(c) for c in euler_to_quat(0.0, 0.0, mission.yaw_rad))
    speed = 0.0 if on_ground else hover_rotor_speed_radps(quad)
    return {
        "x": np.array([p0[0], p0[1], 0.0 if on_ground else p0[2]], dtype=float),
        "v": np.zeros(3),
        "q": np.array([x, y, z, w]),
        "w": np.zeros(3),
        "wind": np.zeros(3),
        "rotor_speeds": np.full(int(quad["num_rotors"]), speed),
    }


def _grid(setup: RotorPySetup) -> tuple[int, int]:
    """Physics steps per pose and per control tick (both must be whole)."""
    hz = setup.physics_hz
    per_pose, per_tick = hz / setup.mocap_hz, hz / setup.mission.rate_hz
    if abs(per_pose - round(per_pose)) > 1e-9 or abs(per_tick - round(per_tick)) > 1e-9:
        raise UsageError(
            f"physics rate {hz:g} Hz: must be a multiple of the mocap rate {setup.mocap_hz:g} Hz "
            f"and of the control rate {setup.mission.rate_hz:g} Hz"
        )
    return round(per_pose), round(per_tick)


class _Se3Stepper:
    """RotorPy's SE3Control on our estimate and reference, as a pipeline step."""

    def __init__(self, quad: Mapping[str, Any], mission: Mission, cal: Calibration) -> None:
        from rotorpy.controllers.quadrotor_control import SE3Control

        self._se3 = SE3Control(dict(quad))
        self._reference = Reference(mission)
        self._period_s = 1.0 / mission.rate_hz
        self._estimator = PoseEstimator(cal.controllers.estimator)

    def pose(self, t_s: float, p: np.ndarray, q_wxyz: np.ndarray) -> None:
        self._estimator.update(PoseSample(t_s, p, q_wxyz))

    def step(self, t_s: float, mission_t_s: float) -> TickResult | None:
        est = self._estimator.estimate(t_s)
        if est is None:
            return None
        preview = self._reference.preview(mission_t_s, self._period_s, 0)
        r = preview.now
        w, x, y, z = (float(c) for c in est.q_world_body)
        state = {
            "x": est.p_world_m,
            "v": est.v_world_mps,
            "q": np.array([x, y, z, w]),
            "w": np.zeros(3),
        }
        flat = {
            "x": r.p_world_m,
            "x_dot": r.v_world_mps,
            "x_ddot": r.a_world_mps2,
            "x_dddot": np.zeros(3),
            "x_ddddot": np.zeros(3),
            "yaw": r.yaw_rad,
            "yaw_dot": 0.0,
        }
        cmd = self._se3.update(t_s, state, flat)
        qx, qy, qz, qw = (float(c) for c in cmd["cmd_q"])
        a = np.asarray(cmd["cmd_acc"], dtype=float) - np.array([0.0, 0.0, GRAVITY_MPS2])
        return TickResult(
            estimate=est,
            preview=preview,
            output=ControlOutput(a, ControlDiagnostics(status="ok")),
            setpoint=AttitudeSetpoint(t_s, np.array([qw, qx, qy, qz]), float(cmd["cmd_thrust"])),
        )


def run_rotorpy(setup: RotorPySetup, log_path: Path | None = None) -> RotorPyResult:
    """Fly ``setup`` in RotorPy; write the fast sim's log channels to ``log_path`` if given."""
    if setup.controller not in ROTORPY_CONTROLLERS:
        raise UsageError(
            f"--controller {setup.controller!r}: unknown in RotorPy "
            f"(allowed: {', '.join(ROTORPY_CONTROLLERS)})"
        )
    if not setup.mass_scale > 0.0:
        raise UsageError(f"mass scale {setup.mass_scale!r}: must be > 0")
    require_rotorpy()
    from rotorpy.vehicles.multirotor import Multirotor

    quad = rotorpy_crazyflie()
    cal = crazyflie_calibration(setup.calibration, quad)
    mission = setup.mission
    duration = mission.duration_s if setup.duration_s is None else setup.duration_s
    per_pose, per_tick = _grid(setup)
    dt = 1.0 / setup.physics_hz
    se3: _Se3Stepper | None = None
    pipe: Pipeline | None = None
    if setup.controller == SE3_CONTROLLER:
        se3 = _Se3Stepper(quad, mission, cal)
    else:
        pipe = build_pipeline(mission, setup.controller, cal, trial_start_s=setup.preroll_s)
    truth = dict(quad, mass=quad["mass"] * setup.mass_scale)
    vehicle = Multirotor(
        truth,
        initial_state=_initial_state(mission, quad),
        control_abstraction="cmd_ctatt",
        aero=True,
        enable_ground=True,
        # One RK23 step per physics step unless its error control asks for more.
        integrator_kwargs={"method": "RK23", "first_step": dt},
    )
    state = {k: np.array(v, dtype=float) for k, v in vehicle.initial_state.items()}
    wind = np.array(setup.wind_world_mps, dtype=float)
    params = cal.params
    hover_n = params.hover_thrust_n
    control = {
        "cmd_thrust": 0.0 if state["rotor_speeds"][0] == 0.0 else hover_n,
        "cmd_q": state["q"].copy(),
    }
    log = _open_log(log_path, setup, params, cal) if log_path is not None else None
    pose_log = _PoseLog(log, "/mocap/quad/pose") if log is not None else None
    tick_log = TickLog(mission, "quad")
    end_k = round((setup.preroll_s + duration) * setup.physics_hz)
    p_true: list[np.ndarray] = []
    p_ref: list[np.ndarray] = []
    thrusts: list[float] = []
    ticks = fallbacks = 0
    rotor_max, tilt_max, left = 0.0, 0.0, False
    fence = mission.geofence
    wall0 = time.perf_counter()
    try:
        for k in range(end_k + 1):
            t = k * dt
            mission_t = t - setup.preroll_s
            x, q = state["x"], state["q"]
            if not (np.all(np.isfinite(x)) and np.all(np.isfinite(q))):
                left = True
                break
            q_wxyz = np.array([q[3], q[0], q[1], q[2]])
            if k % per_pose == 0:
                if se3 is not None:
                    se3.pose(t, x.copy(), q_wxyz)
                elif pipe is not None:
                    pipe.pose(t, x, q_wxyz)
                if pose_log is not None:
                    pose_log.write(t, PoseSample(t, x.copy(), q_wxyz))
            if k % per_tick == 0:
                w0 = time.perf_counter()
                res = se3.step(t, mission_t) if se3 is not None else _tick(pipe, t)
                lat = time.perf_counter() - w0
                if res is not None:
                    ticks += 1
                    status = res.output.diagnostics.status
                    fallbacks += int(status not in ("ok", "px4"))
                    thrust = res.setpoint.thrust_n
                    thrusts.append(thrust)
                    sq = res.setpoint.q_world_body
                    control = {
                        "cmd_thrust": thrust,
                        "cmd_q": np.array([sq[1], sq[2], sq[3], sq[0]], dtype=float),
                    }
                    if 0.0 <= mission_t <= duration + 1e-9:
                        p_true.append(x.copy())
                        p_ref.append(res.preview.p_world_m[0].copy())
                    if log is not None:
                        rec = TickRecord.from_tick(
                            t,
                            res,
                            mission_t_s=mission_t,
                            thrust_normalized=params.thrust_n_to_normalized(thrust),
                            step_latency_s=lat,
                            controller=setup.controller,
                            true_state=_true_state(t, state, thrust),
                        )
                        for topic, t_s, msg in tick_log.messages(rec):
                            log.write(topic, t_s, msg)
            if mission_t >= 0.0:
                rotor_max = max(rotor_max, float(np.max(state["rotor_speeds"])))
                tilt_max = max(tilt_max, _tilt_rad(q))
                if not fence.contains(x):
                    left = True
                    if _outside_by_m(fence.min_m, fence.max_m, x) > 1.0:
                        break
            if k == end_k:
                break
            state["wind"] = wind
            state = vehicle.step(state, control, dt)
    finally:
        wall = time.perf_counter() - wall0
        if log is not None:
            log.close()
    if not p_true:
        raise UsageError(f"RotorPy {mission.name} with {setup.controller}: no tick in the trial")
    return RotorPyResult(
        tracking=tracking_errors(np.array(p_true), np.array(p_ref)),
        final_error_m=float(np.linalg.norm(p_true[-1] - p_ref[-1])),
        sim_time_s=end_k * dt,
        wall_time_s=wall,
        ticks=ticks,
        fallbacks=fallbacks,
        thrust_range_n=(min(thrusts), max(thrusts)),
        max_rotor_speed_fraction=rotor_max / float(quad["rotor_speed_max"]),
        max_tilt_rad=tilt_max,
        left_geofence=left,
        params=params,
        log_path=log_path,
    )


def _tick(pipe: Pipeline | None, t_s: float) -> TickResult | None:
    assert pipe is not None
    sp = pipe.step(t_s)
    return None if sp is None else sp.tick


def _tilt_rad(q_xyzw: np.ndarray) -> float:
    """Angle between body z and world z of a scalar-last quaternion, rad."""
    x, y = float(q_xyzw[0]), float(q_xyzw[1])
    return math.acos(max(-1.0, min(1.0, 1.0 - 2.0 * (x * x + y * y))))


def _outside_by_m(lo: Vec3, hi: Vec3, p: np.ndarray) -> float:
    return max(max(a - float(v), float(v) - b, 0.0) for a, v, b in zip(lo, p, hi, strict=True))


def _true_state(t_s: float, state: Mapping[str, Any], thrust_n: float) -> RigidBodyState:
    x, v, q, w = state["x"], state["v"], state["q"], state["w"]
    return RigidBodyState(
        t_s=t_s,
        p_world_m=(float(x[0]), float(x[1]), float(x[2])),
        v_world_mps=(float(v[0]), float(v[1]), float(v[2])),
        q_world_body=(float(q[3]), float(q[0]), float(q[1]), float(q[2])),
        w_body_radps=(float(w[0]), float(w[1]), float(w[2])),
        thrust_n=thrust_n,
    )


def _open_log(
    path: Path, setup: RotorPySetup, params: VehicleParams, cal: Calibration
) -> LogWriter:
    from importlib.metadata import version

    require_rotorpy()
    extra = {
        "mission_start_t_s": repr(setup.preroll_s),
        "mocap_latency_s": "0.0",
        "simulator": f"rotorpy {version('rotorpy')}",
        "rotorpy_vehicle": "crazyflie_params, cmd_ctatt",
        "physics_hz": repr(setup.physics_hz),
        "wind_world_mps": repr(list(setup.wind_world_mps)),
        "mass_scale": repr(setup.mass_scale),
    }
    name = setup.controller
    config = getattr(cal.controllers, name.replace("-", "_"), None)
    return LogWriter(
        path,
        build_metadata(
            driver="rotorpy",
            mission=setup.mission,
            params=params,
            controller=name,
            controller_config=config,
            controllers_text=cal.controllers.text,
            seed=None,
            attitude="rotorpy-cmd_ctatt",
            extra=extra,
        ),
    )
