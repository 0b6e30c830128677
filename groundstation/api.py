"""The ground station's control pipeline as a library: build it, feed it poses, get setpoints.

For a simulator (or a vehicle) we did not write: it supplies poses and a clock, the pipeline
answers with the attitude/thrust setpoint its position controller asks for. The pieces are the
ones every driver uses (``config.calibration_dir.load_calibration``,
``core.controllers.registry.make_controller``, ``core.pipeline.ControlPipeline``: estimator ->
reference -> controller -> attitude mapping); nothing here re-implements them::

    from groundstation.api import build_pipeline

    pipe = build_pipeline("missions/circle.toml", "tube-mpc")   # ./calibration or embedded
    pipe.pose(t_s, p_world_m=(x, y, z), q_world_body=(w, qx, qy, qz))   # at the mocap rate
    sp = pipe.step(t_s)                          # at 1 / pipe.period_s (the mission's rate)
    if sp is not None:
        send(sp.thrust_n, sp.q_world_body_xyzw)  # scalar-last for scipy / RotorPy
        # sp.thrust_normalized is PX4's [0, 1] thrust; sp.diagnostics the controller's report

Frames are the ground station's (``DESIGN.md``): world ENU (z up), body FLU, quaternions
``(w, x, y, z)`` mapping body vectors into the world; ``q_world_body_xyzw`` is the same rotation
scalar-last. Time: ``t_s`` is the caller's clock (any origin, increasing); mission time is
``t_s - trial_start_s`` (the reference holds its start before 0). Poses must already be in the
world frame (a mocap frame's transform is the caller's, as the mocap adapter's is live).

``px4`` (PX4's own position control) has no ground-station controller: here it is PX4's cascade
(``core/controllers/px4_position.py``, the mock's mc_pos_control) stepped on this pipeline's
estimate with the reference at the step as its position target, as replay re-runs it; on a
real PX4 the cascade runs onboard on EKF2's estimate instead.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from groundstation.config.calibration_dir import Calibration, load_calibration
from groundstation.config.mission_loader import load_mission
from groundstation.core.controllers.base import ControlDiagnostics
from groundstation.core.controllers.px4_position import Px4OnEstimate
from groundstation.core.controllers.registry import PX4_CONTROLLER, SIM_CONTROLLERS, make_controller
from groundstation.core.estimator import PoseEstimator
from groundstation.core.formation import vehicle_mission
from groundstation.core.missions import Mission, Reference
from groundstation.core.params import VehicleParams
from groundstation.core.pipeline import ControlPipeline, TickResult
from groundstation.core.signals import Estimate, FloatArray, PoseSample, ReferenceSample
from groundstation.errors import UsageError

CONTROLLER_NAMES = SIM_CONTROLLERS
"""What :func:`build_pipeline` builds: the registry's controllers and ``px4``."""


@dataclass(frozen=True)
class Setpoint:
    """What one step asks of the vehicle's attitude loop, and why."""

    t_s: float
    """Step instant (caller's clock), s."""
    mission_t_s: float
    """Mission time of the step (the reference's clock), s."""
    q_world_body: FloatArray
    """Desired attitude, body FLU -> world ENU, (w, x, y, z), unit norm."""
    thrust_n: float
    """Desired collective thrust along body z, N (within the calibration's thrust limits)."""
    thrust_normalized: float
    """The same thrust as PX4 wants it, in [0, 1] (the calibration's linear thrust model,
    ``VehicleParams.thrust_n_to_normalized``)."""
    a_world_mps2: FloatArray
    """Desired acceleration u, world ENU, m/s^2, gravity excluded (the controller's output)."""
    estimate: Estimate
    """The estimate the controller acted on (predicted to ``t_s``)."""
    reference: ReferenceSample
    """The reference at the step."""
    diagnostics: ControlDiagnostics
    """The controller's report: status ("ok", "fallback:<why>", "px4"), cost, iterations, solve
    time, nominal plan and tube where it has them, extra scalars."""
    tick: TickResult
    """The pipeline's own record of the step (what the drivers log, ``core/tick_record.py``)."""

    @property
    def q_world_body_xyzw(self) -> FloatArray:
        """:attr:`q_world_body` scalar-last ``(x, y, z, w)`` (scipy, RotorPy)."""
        w, x, y, z = (float(c) for c in self.q_world_body)
        return np.array([x, y, z, w])


class Pipeline:
    """One vehicle's control pipeline: :meth:`pose` at the mocap rate, :meth:`step` at the
    control rate (``period_s``). Built by :func:`build_pipeline`."""

    def __init__(
        self,
        mission: Mission,
        controller: str,
        calibration: Calibration,
        trial_start_s: float = 0.0,
    ) -> None:
        self.mission = mission
        self.controller = controller
        self.calibration = calibration
        self.trial_start_s = trial_start_s
        self.reference = Reference(mission)
        self.estimator = PoseEstimator(calibration.controllers.estimator)
        self.period_s = 1.0 / mission.rate_hz
        """Control period, s (the mission's rate; the controllers are designed for it)."""
        self._core: ControlPipeline | None = None
        self._px4: Px4OnEstimate | None = None
        if controller == PX4_CONTROLLER:
            self._px4 = Px4OnEstimate(self.params, self.reference, self.period_s)
        else:
            ctrl = make_controller(controller, calibration.controllers, self.params, mission)
            self._core = ControlPipeline(self.reference, ctrl, self.estimator, self.params)

    @property
    def params(self) -> VehicleParams:
        """The vehicle the controllers are designed on (the calibration's airframe)."""
        return self.calibration.params

    def reset(self) -> None:
        """Forget every pose and the controller's state (integrators, warm starts, plans)."""
        self.estimator.reset()
        if self._core is not None:
            self._core.controller.reset()
        if self._px4 is not None:
            self._px4.reset()

    def pose(
        self,
        t_s: float,
        p_world_m: Sequence[float] | FloatArray,
        q_world_body: Sequence[float] | FloatArray,
    ) -> bool:
        """One measured pose valid at ``t_s``: position world ENU (m), attitude body FLU ->
        world ENU (w, x, y, z). False if it was refused (not newer than the last one)."""
        p = np.asarray(p_world_m, dtype=float)
        q = np.asarray(q_world_body, dtype=float)
        if p.shape != (3,) or q.shape != (4,):
            raise ValueError(
                f"pose: p_world_m needs 3 values and q_world_body 4 (w, x, y, z), got "
                f"{p.shape} and {q.shape}"
            )
        norm = float(np.linalg.norm(q))
        if not (np.all(np.isfinite(p)) and np.isfinite(norm) and norm > 0.0):
            raise ValueError("pose: position and attitude must be finite, the quaternion non-zero")
        return self.estimator.update(PoseSample(t_s=t_s, p_world_m=p, q_world_body=q / norm))

    def step(self, t_s: float, mission_t_s: float | None = None) -> Setpoint | None:
        """The setpoint at ``t_s`` on the reference at ``mission_t_s`` (default ``t_s -
        trial_start_s``); None before the first pose (send nothing then)."""
        mt = t_s - self.trial_start_s if mission_t_s is None else mission_t_s
        res = self._core.tick(t_s, mt) if self._core is not None else self._px4_tick(t_s, mt)
        if res is None:
            return None
        return Setpoint(
            t_s=t_s,
            mission_t_s=mt,
            q_world_body=res.setpoint.q_world_body,
            thrust_n=res.setpoint.thrust_n,
            thrust_normalized=self.params.thrust_n_to_normalized(res.setpoint.thrust_n),
            a_world_mps2=res.output.a_world_mps2,
            estimate=res.estimate,
            reference=res.preview.now,
            diagnostics=res.output.diagnostics,
            tick=res,
        )

    def _px4_tick(self, t_s: float, mission_t_s: float) -> TickResult | None:
        assert self._px4 is not None
        est = self.estimator.estimate(t_s)
        if est is None:
            return None
        return self._px4.tick(t_s, est, mission_t_s)


def build_pipeline(
    mission: str | Path | Mission,
    controller: str,
    calibration: str | Path | Calibration | None = None,
    trial_start_s: float = 0.0,
    vehicle: str | None = None,
) -> Pipeline:
    """The pipeline flying ``controller`` (one of :data:`CONTROLLER_NAMES`) on ``mission`` (a
    mission file or a loaded mission), designed on ``calibration`` (a calibration directory,
    an airframe file ``DIR/airframes/NAME.toml``, a loaded :class:`Calibration`, or None for
    ``./calibration`` or the embedded defaults). Mission time 0 is ``t_s = trial_start_s``.
    A formation mission flies one of its vehicles: ``vehicle`` names it (its own mission, the
    shared reference shifted by its offset); required for a formation, refused otherwise.

    Bad files raise the loaders' one-line errors (MissionError, CalibrationError); an unknown
    controller or vehicle raises UsageError naming the allowed ones.
    """
    if controller not in CONTROLLER_NAMES:
        raise UsageError(
            f"controller {controller!r}: unknown (allowed: {', '.join(CONTROLLER_NAMES)})"
        )
    m = _one_vehicle(mission if isinstance(mission, Mission) else load_mission(mission), vehicle)
    cal = (
        calibration
        if isinstance(calibration, Calibration)
        else load_calibration(None if calibration is None else str(calibration))
    )
    return Pipeline(m, controller, cal, trial_start_s)


def _one_vehicle(mission: Mission, vehicle: str | None) -> Mission:
    """The single-vehicle mission to fly: ``mission`` itself, or a formation's ``vehicle``'s."""
    f = mission.formation
    if f is None:
        if vehicle is not None:
            raise UsageError(f"vehicle {vehicle!r}: mission {mission.name!r} is no formation")
        return mission
    if vehicle is None:
        raise UsageError(
            f"mission {mission.name!r} is a formation: name the vehicle to fly "
            f"(vehicles: {', '.join(f.names)})"
        )
    try:
        return vehicle_mission(mission, f.vehicle(vehicle))
    except KeyError as exc:
        raise UsageError(str(exc.args[0])) from None
