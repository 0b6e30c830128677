"""The control pipeline, written once for every driver: estimator -> reference -> controller ->
attitude mapping.

Two clocks meet here and are kept apart by name: ``t_s`` is the driver's clock (pose stamps,
estimates; virtual in the fast sim, monotonic in the live service) and ``mission_t_s`` is time
since the trial started (the reference's clock).
"""

from __future__ import annotations

from dataclasses import dataclass

from groundstation.core.attitude_mapping import map_acceleration
from groundstation.core.controllers.base import ControlOutput, PositionController
from groundstation.core.estimator import PoseEstimator
from groundstation.core.maneuvers import ReferenceSource
from groundstation.core.missions import Reference
from groundstation.core.params import VehicleParams
from groundstation.core.signals import AttitudeSetpoint, Estimate, PoseSample, Preview


@dataclass(frozen=True)
class TickResult:
    """Everything one control tick produced (logged, and sent to the vehicle)."""

    estimate: Estimate
    """The estimate the controller saw (predicted to the tick)."""
    preview: Preview
    """The reference over the horizon (row 0 = now)."""
    output: ControlOutput
    """Desired acceleration and diagnostics."""
    setpoint: AttitudeSetpoint
    """Attitude and collective thrust (N)."""


class ControlPipeline:
    """Holds the stages; the driver feeds poses and calls :meth:`tick` on its control clock."""

    def __init__(
        self,
        reference: Reference,
        controller: PositionController,
        estimator: PoseEstimator,
        params: VehicleParams,
    ) -> None:
        self.reference = reference
        self.controller = controller
        self.estimator = estimator
        self.params = params
        self._preview_steps = max(controller.horizon_steps, 0)

    def on_pose(self, pose: PoseSample) -> bool:
        """Feed one gated world-frame pose; False if the estimator refused it (not newer)."""
        return self.estimator.update(pose)

    def tick(
        self,
        t_s: float,
        reference_t_s: float,
        reference: ReferenceSource | None = None,
        estimate: Estimate | None = None,
    ) -> TickResult | None:
        """One control step at driver time ``t_s`` on ``reference`` (the mission's by default)
        sampled at its own time ``reference_t_s`` (mission time for the trial), from
        ``estimate`` (the estimator's prediction to ``t_s`` by default).

        None until the estimator has a pose: the caller must then not send a setpoint.
        """
        est = estimate if estimate is not None else self.estimator.estimate(t_s)
        if est is None:
            return None
        ref = reference if reference is not None else self.reference
        preview = ref.preview(reference_t_s, self.controller.period_s, self._preview_steps)
        out = self.controller.step(t_s, est, preview)
        sp = map_acceleration(t_s, out.a_world_mps2, float(preview.yaw_rad[0]), self.params)
        return TickResult(estimate=est, preview=preview, output=out, setpoint=sp)
