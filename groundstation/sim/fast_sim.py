"""Fast simulator: the closed loop on virtual time, no sockets, far faster than real time.

The controller sees what it would see in the lab, never the true state: the simulated vehicle
is sampled like a mocap system (``MocapSimConfig``: rate, noise, latency), the poses feed the
estimator, and the control tick runs at the mission's rate on the estimate predicted to the
tick. All events sit on the physics grid (integer ticks), so runs are exactly reproducible from
the seed. The log has the same channels as the live service's.

The vehicle may differ from the calibration the controllers are designed on
(``SimSetup.mismatch``, ``sim/mismatch.py``): the plant, its attitude loop, the fan and the mocap
then take the mismatched values, while the controller, estimator, attitude mapping, thrust
conversion and PX4's onboard settings keep the nominal ones. A ``tick_hook`` sees every control
tick with the true state, so a campaign can take its metrics without writing a log.

Timeline: a pre-roll of ``preroll_s`` (controller already running, reference held at its start)
lets the estimator converge; mission time 0 is the trial start, metrics use [0, duration_s].
"""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from groundstation.core.attitude.base import AttitudeController
from groundstation.core.attitude.cfo_mcc import CfoMccAttitude
from groundstation.core.attitude.px4_like import Px4LikeAttitude
from groundstation.core.controllers.px4_position import default_gains, px4_tick_result
from groundstation.core.controllers.registry import PX4_CONTROLLER, make_controller
from groundstation.core.controllers.suite import ControllersConfig
from groundstation.core.controllers.tube_mpc_adaptive import controller_events
from groundstation.core.disturbance import Disturbance, Fan, PaperSigma, SumOfDisturbances
from groundstation.core.estimator import PoseEstimator
from groundstation.core.log_time import stamp
from groundstation.core.missions import Mission, Reference, TakeoffTrial
from groundstation.core.params import VehicleParams
from groundstation.core.pipeline import ControlPipeline, TickResult
from groundstation.core.rotations import Vec3, euler_to_quat, quat_mul
from groundstation.core.signals import FloatArray, PoseSample
from groundstation.core.tick_record import TickLog, TickRecord
from groundstation.core.vehicle import RigidBodyState, SimulatedVehicle, VehicleCommand
from groundstation.edges.mcap_log import LogWriter
from groundstation.edges.run_metadata import build_metadata
from groundstation.errors import UsageError
from groundstation.sim.mismatch import Mismatch, plant_controllers, plant_mission, plant_params
from groundstation.sim.px4_onboard import Px4Onboard, Px4OnboardConfig

ATTITUDE_LOOPS = ("px4", "cfo-mcc")


@dataclass(frozen=True)
class MocapSimConfig:
    """How the simulated mocap system samples the vehicle."""

    rate_hz: float = 120.0
    """Pose rate, Hz (the paper's lab: 120 Hz)."""
    position_noise_std_m: float = 0.0005
    """White position noise, 1-sigma per axis, m."""
    attitude_noise_std_rad: float = 0.002
    """White attitude noise, 1-sigma per axis (small-angle), rad."""
    latency_s: float = 0.005
    """Time from exposure to the pose reaching the estimator, s."""
    body: str = "quad"
    """Rigid-body name (``/mocap/<body>/pose``)."""


@dataclass(frozen=True)
class SimSetup:
    """Everything a fast-sim run depends on (with the seed, it fixes the run)."""

    mission: Mission
    """The mission."""
    controller: str
    """Position controller name."""
    seed: int
    """Seeds the disturbance and the mocap noise."""
    params: VehicleParams
    """The calibration the ground station's side is designed on (and the true vehicle, unless
    ``mismatch`` says otherwise)."""
    controllers: ControllersConfig
    """Controller configurations (the vehicle's attitude loop too, unless ``mismatch``)."""
    attitude: str = "px4"
    """Vehicle attitude loop: "px4" or "cfo-mcc"."""
    mocap: MocapSimConfig = MocapSimConfig()
    """Simulated mocap."""
    physics_hz: float = 1200.0
    """RK4 rate, Hz (mocap, attitude and control periods are rounded to its grid)."""
    preroll_s: float = 0.5
    """Closed-loop time before the trial starts, s."""
    px4: Px4OnboardConfig = field(default_factory=Px4OnboardConfig)
    """PX4's estimator and position-control rate (the ``px4`` controller only)."""
    mismatch: Mismatch | None = None
    """How the true vehicle and mocap differ from ``params``/``mocap``/the mission's fan; None:
    the vehicle is the design model."""

    @property
    def plant_params(self) -> VehicleParams:
        """The true vehicle's parameters."""
        return self.params if self.mismatch is None else plant_params(self.params, self.mismatch)

    @property
    def plant_mocap(self) -> MocapSimConfig:
        """The true mocap system (latency and noise)."""
        m = self.mismatch
        if m is None:
            return self.mocap
        return replace(
            self.mocap,
            latency_s=self.mocap.latency_s if m.mocap_latency_s is None else m.mocap_latency_s,
            position_noise_std_m=(
                self.mocap.position_noise_std_m if m.mocap_noise_m is None else m.mocap_noise_m
            ),
        )


@dataclass(frozen=True)
class SimResult:
    """Summary of a run."""

    log_path: Path | None
    """Where the log was written."""
    sim_time_s: float
    """Simulated time, s."""
    wall_time_s: float
    """Wall time of the loop, s."""
    ticks: int
    """Control ticks."""
    fallback_count: int
    """Controller steps that took the safe fallback."""
    step_latency_s: tuple[float, ...]
    """Wall time of every control tick (estimate -> setpoint), s."""
    final_state: RigidBodyState
    """True state at the end."""

    @property
    def realtime_factor(self) -> float:
        """Simulated seconds per wall second."""
        return self.sim_time_s / self.wall_time_s if self.wall_time_s > 0 else math.inf


def make_attitude(name: str, setup: SimSetup) -> AttitudeController:
    """The vehicle's attitude loop by name, on the true vehicle (mismatched bandwidth too)."""
    controllers, params = setup.controllers, setup.plant_params
    if setup.mismatch is not None:
        controllers = plant_controllers(controllers, setup.mismatch)
    if name == "px4":
        return Px4LikeAttitude(controllers.px4_attitude, params)
    if name == "cfo-mcc":
        return CfoMccAttitude(controllers.cfo_mcc, params)
    raise UsageError(
        f"--attitude {name!r}: unknown attitude loop (allowed: {', '.join(ATTITUDE_LOOPS)})"
    )


def make_disturbance(mission: Mission, params: VehicleParams, seed: int) -> Disturbance | None:
    """The mission's simulated disturbance, seeded."""
    parts: list[Disturbance] = []
    if mission.disturbance.paper_sigma is not None:
        parts.append(PaperSigma(mission.disturbance.paper_sigma, seed))
    if mission.disturbance.fan is not None:
        parts.append(Fan(mission.disturbance.fan, params.mass_kg, seed))
    if not parts:
        return None
    return parts[0] if len(parts) == 1 else SumOfDisturbances(parts)


class _TimeShifted:
    """A disturbance on mission time while the vehicle runs on sim time (t_mission = t - shift)."""

    def __init__(self, inner: Disturbance, shift_s: float) -> None:
        self._inner = inner
        self._shift = shift_s

    def accel_world_mps2(
        self,
        t_s: float,
        p_world_m: tuple[float, float, float],
        v_world_mps: tuple[float, float, float],
    ) -> tuple[float, float, float]:
        """The inner disturbance at mission time t_s - shift (never before the trial's t = 0)."""
        return self._inner.accel_world_mps2(max(0.0, t_s - self._shift), p_world_m, v_world_mps)


def initial_state(mission: Mission, reference: Reference, params: VehicleParams) -> RigidBodyState:
    """On the ground for take-off; hovering at the trial's start point otherwise."""
    p0 = reference.start_position()
    q0 = tuple(float(c) for c in euler_to_quat(0.0, 0.0, mission.yaw_rad))
    on_ground = isinstance(mission.trial, TakeoffTrial)
    return RigidBodyState(
        t_s=0.0,
        p_world_m=(float(p0[0]), float(p0[1]), 0.0 if on_ground else float(p0[2])),
        v_world_mps=(0.0, 0.0, 0.0),
        q_world_body=(q0[0], q0[1], q0[2], q0[3]),
        w_body_radps=(0.0, 0.0, 0.0),
        thrust_n=0.0 if on_ground else params.hover_thrust_n,
    )


TickHook = Callable[[float, TickResult, RigidBodyState], None]
"""Called on every control tick that produced a setpoint: (mission time s, the tick, the true
state at the tick)."""


def run_sim(
    setup: SimSetup,
    log_path: Path | None,
    progress: Callable[[float], None] | None = None,
    tick_hook: TickHook | None = None,
) -> SimResult:
    """Fly ``setup`` on virtual time; write the log to ``log_path`` (closed on every exit);
    ``tick_hook`` sees every control tick (metrics without a log).

    With ``px4`` (:data:`PX4_CONTROLLER`) the ground station's tick sends the reference as a
    position target and PX4's side (:class:`~groundstation.sim.px4_onboard.Px4Onboard`: EKF2 on
    the forwarded poses, PX4's cascade at its own rate) commands the attitude loop; poses then
    reach the estimator and EKF2 as they arrive, as the live service forwards them.
    """
    mission = setup.mission
    reference = Reference(mission)
    estimator = PoseEstimator(setup.controllers.estimator)
    onboard: Px4Onboard | None = None
    pipeline: ControlPipeline | None = None
    if setup.controller == PX4_CONTROLLER:
        onboard = Px4Onboard(
            setup.px4,
            setup.params,
            ev_delay_s=setup.mocap.latency_s,
            position_std_m=setup.controllers.estimator.position_std_m,
            seed=setup.seed,
        )
        controller_name = PX4_CONTROLLER
    else:
        controller = make_controller(setup.controller, setup.controllers, setup.params, mission)
        pipeline = ControlPipeline(reference, controller, estimator, setup.params)
        controller_name = controller.name
    attitude = make_attitude(setup.attitude, setup)
    plant = setup.plant_params
    mocap = setup.plant_mocap
    plant_m = mission if setup.mismatch is None else plant_mission(mission, setup.mismatch)
    dist = make_disturbance(plant_m, plant, setup.seed)
    shift = setup.preroll_s
    vehicle = SimulatedVehicle(
        plant,
        attitude,
        physics_hz=setup.physics_hz,
        disturbance=_TimeShifted(dist, shift) if dist is not None else None,
        initial=initial_state(mission, reference, plant),
    )
    rng = np.random.default_rng(setup.seed + 1_000_003)
    hz = setup.physics_hz
    mocap_every = max(1, round(hz / mocap.rate_hz))
    control_every = max(1, round(hz / mission.rate_hz))
    px4_every = max(1, round(hz / setup.px4.rate_hz))
    latency_ticks = max(0, round(mocap.latency_s * hz))
    end_tick = round((shift + mission.duration_s) * hz)
    never = end_tick + 1
    dt = 1.0 / hz
    topic_pose = f"/mocap/{setup.mocap.body}/pose"

    log: LogWriter | None = None
    if log_path is not None:
        extra = {
            "mission_start_t_s": repr(shift),
            "mocap_latency_s": repr(setup.mocap.latency_s),
        }
        if setup.mismatch is not None:
            extra.update({k: repr(v) for k, v in setup.mismatch.as_row().items()})
        if onboard is not None:
            extra["px4_position_rate_hz"] = repr(setup.px4.rate_hz)
            extra["px4_ekf2_evp_noise_m"] = repr(setup.px4.evp_noise_m)
        log = LogWriter(
            log_path,
            build_metadata(
                driver="sim",
                mission=mission,
                params=setup.params,
                controller=setup.controller,
                controller_config=(
                    default_gains(setup.params.hover_throttle)
                    if onboard is not None
                    else getattr(setup.controllers, setup.controller.replace("-", "_"), None)
                ),
                controllers_text=setup.controllers.text,
                seed=setup.seed,
                attitude=setup.attitude,
                extra=extra,
            ),
        )
    pose_log = _PoseLog(log, topic_pose) if log is not None else None
    tick_log = TickLog(mission, setup.mocap.body)
    # The command the vehicle starts with is its own hover (the true thrust curve).
    command = VehicleCommand(
        q_world_body_sp=vehicle.state.q_world_body,
        thrust_normalized=plant.thrust_n_to_normalized(vehicle.state.thrust_n),
    )
    fallbacks = 0
    pending: deque[tuple[int, PoseSample]] = deque()
    latencies: list[float] = []
    ticks = 0
    wall0 = time.perf_counter()
    try:
        if log is not None:
            log.event(0.0, "sim_start", f"fast sim: {mission.name} with {setup.controller}")
        next_sample, next_control = 0, 0
        next_px4 = 0 if onboard is not None else never
        trial_started = False
        noise = _NoiseBlocks(rng)
        while True:
            k = min(next_sample, next_control, next_px4)
            if onboard is not None and pending and pending[0][0] < k:
                k = pending[0][0]
            if k > end_tick:
                break
            t = k * dt
            vehicle.advance_to(t, command)
            if k == next_sample:
                # The mocap needs the true pose only; the whole state is read at control ticks.
                pose_t, p_true, q_true = vehicle.pose()
                pending.append(
                    (k + latency_ticks, _mocap_sample(pose_t, p_true, q_true, mocap, noise))
                )
                next_sample += mocap_every
            if onboard is not None:
                # Each pose as it arrives: to the estimator, then on to EKF2 with its velocity.
                while pending and pending[0][0] <= k:
                    arrival, pose = pending.popleft()
                    estimator.update(pose)
                    est_pose = estimator.estimate(pose.t_s)
                    onboard.on_vision(
                        arrival * dt,
                        pose,
                        None if est_pose is None else _vec3(est_pose.v_world_mps),
                        estimator.velocity_std_mps,
                        vehicle.state.v_world_mps,
                    )
                    if pose_log is not None:
                        pose_log.write(arrival * dt, pose)
                if k == next_px4:
                    px4_command = onboard.step(t, vehicle.state)
                    if px4_command is not None:
                        command = px4_command
                    next_px4 += px4_every
            if k == next_control:
                if onboard is None:
                    # Poses reach the estimator after the mocap latency: deliver those that have.
                    while pending and pending[0][0] <= k:
                        arrival, pose = pending.popleft()
                        estimator.update(pose)
                        if pose_log is not None:
                            pose_log.write(arrival * dt, pose)
                mission_t = t - shift
                if not trial_started and mission_t >= 0.0:
                    trial_started = True
                    if log is not None:
                        log.event(t, "trial_start", f"trial {mission.name} starts")
                w0 = time.perf_counter()
                if pipeline is not None:
                    res = pipeline.tick(t, mission_t)
                else:
                    assert onboard is not None
                    res = _px4_tick(t, mission_t, estimator, reference, onboard, command, setup)
                lat = time.perf_counter() - w0
                if pipeline is not None and log is not None:
                    for ev in controller_events(pipeline.controller):
                        log.event(t, ev.kind, ev.message, ev.level)
                if res is not None:
                    ticks += 1
                    latencies.append(lat)
                    fallbacks = res.output.diagnostics.fallback_count
                    if pipeline is not None:
                        qw, qx, qy, qz = res.setpoint.q_world_body.tolist()
                        command = VehicleCommand(
                            q_world_body_sp=(qw, qx, qy, qz),
                            thrust_normalized=setup.params.thrust_n_to_normalized(
                                res.setpoint.thrust_n
                            ),
                        )
                    if tick_hook is not None:
                        tick_hook(mission_t, res, vehicle.state)
                    if log is not None:
                        rec = TickRecord.from_tick(
                            t,
                            res,
                            mission_t_s=mission_t,
                            thrust_normalized=command.thrust_normalized,
                            step_latency_s=lat,
                            controller=controller_name,
                            true_state=vehicle.state,
                        )
                        for topic, t_s, msg in tick_log.messages(rec):
                            log.write(topic, t_s, msg)
                next_control += control_every
                if progress is not None:
                    progress(mission_t)
        if log is not None:
            log.event(end_tick * dt, "trial_end", f"trial {mission.name} ends")
    finally:
        wall = time.perf_counter() - wall0
        if log is not None:
            log.close()
    return SimResult(
        log_path=log_path,
        sim_time_s=end_tick * dt,
        wall_time_s=wall,
        ticks=ticks,
        fallback_count=fallbacks,
        step_latency_s=tuple(latencies),
        final_state=vehicle.state,
    )


def _px4_tick(
    t_s: float,
    mission_t_s: float,
    estimator: PoseEstimator,
    reference: Reference,
    onboard: Px4Onboard,
    command: VehicleCommand,
    setup: SimSetup,
) -> TickResult | None:
    """A ``px4`` tick: the ground station sends the reference at the tick as PX4's position
    target; the record holds its estimate, that reference and what PX4's cascade commands now
    (``command``). None before the first pose (nothing is sent, as live)."""
    est = estimator.estimate(t_s)
    if est is None:
        return None
    preview = reference.preview(mission_t_s, 1.0 / setup.mission.rate_hz, 0)
    onboard.set_setpoint(preview.now)
    offset = onboard.estimate_offset_m(_vec3(est.p_world_m))
    return px4_tick_result(
        t_s, est, preview, onboard.cascade, command, setup.params, {"ekf2_offset_m": offset}
    )


def _vec3(a: FloatArray) -> Vec3:
    return (float(a[0]), float(a[1]), float(a[2]))


class _NoiseBlocks:
    """Standard-normal draws in blocks (one generator call per 1024 samples, not per sample)."""

    def __init__(self, rng: np.random.Generator) -> None:
        self._rng = rng
        self._block: list[list[float]] = []
        self._i = 0

    def next6(self) -> list[float]:
        if self._i >= len(self._block):
            self._block = self._rng.standard_normal((1024, 6)).tolist()
            self._i = 0
        row = self._block[self._i]
        self._i += 1
        return row


def _mocap_sample(
    t_s: float,
    p_world_m: tuple[float, float, float],
    q_world_body: tuple[float, float, float, float],
    m: MocapSimConfig,
    noise: _NoiseBlocks,
) -> PoseSample:
    """The pose a mocap system reports of the true pose: position noise, small-angle attitude
    noise."""
    n = noise.next6()
    sp, sa = m.position_noise_std_m, 0.5 * m.attitude_noise_std_rad
    px, py, pz = p_world_m
    q = quat_mul(q_world_body, (1.0, sa * n[3], sa * n[4], sa * n[5]))
    qn = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    return PoseSample(
        t_s=t_s,
        p_world_m=np.array([px + sp * n[0], py + sp * n[1], pz + sp * n[2]]),
        q_world_body=np.array([q[0] / qn, q[1] / qn, q[2] / qn, q[3] / qn]),
    )


class _PoseLog:
    """Writes ``/mocap/<body>/pose`` (foxglove.PoseInFrame), the most frequent channel (120 Hz).

    The message's nested dicts are made once and refilled for each pose: LogWriter.write encodes
    a message before it returns, and this is the most frequent message of the sim's log.
    """

    def __init__(self, log: LogWriter, topic: str) -> None:
        self._write = log.write
        self._topic = topic
        self._position = {"x": 0.0, "y": 0.0, "z": 0.0}
        self._orientation = {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}
        self._message: dict[str, object] = {
            "timestamp": stamp(0.0),
            "frame_id": "world",
            "pose": {"position": self._position, "orientation": self._orientation},
            "t_s": 0.0,
            "arrival_t_s": 0.0,
        }

    def write(self, arrival_t_s: float, pose: PoseSample) -> None:
        """Log ``pose``, which reached the estimator at ``arrival_t_s``."""
        p, o, m = self._position, self._orientation, self._message
        p["x"], p["y"], p["z"] = pose.p_world_m.tolist()
        o["w"], o["x"], o["y"], o["z"] = pose.q_world_body.tolist()
        m["timestamp"] = stamp(pose.t_s)
        m["t_s"] = pose.t_s
        m["arrival_t_s"] = arrival_t_s
        self._write(self._topic, arrival_t_s, m)
