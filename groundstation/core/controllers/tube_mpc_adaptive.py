"""Tube-MPC with an adaptive tube (``tube-mpc-adaptive``): the ``[tube_mpc]`` controller whose W
is re-estimated online and whose tube is swapped when a new one is safe to take over.

It holds the active :class:`TubeMpcController` (first the calibration's tube) and the residual
window of ``core/adaptive_tube.py``. Each step: the residual of the last tick is folded in; a
finished design is taken over if :func:`~groundstation.core.adaptive_tube.switch_refusal` has
no objection (the new controller adopts the nominal state, integrator, plan and counters, so
the nominal trajectory carries on); every ``recompute_every_s`` (once the window is full) W_est
goes to the designer; then the active controller steps. Switches, refusals and failed designs
are kept as :class:`ControllerEvent` for the driver (``drain_events``) and counted in the
diagnostics (``tube_switches``, ``tube_refusals``, ``tube_design_failures``, ``w_lo_*``,
``w_hi_*`` the W in use).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from groundstation.core.adaptive_tube import (
    AdaptiveTubeConfig,
    InlineDesigner,
    ResidualWindow,
    TubeDesigner,
    switch_refusal,
)
from groundstation.core.controllers.base import ControlOutput
from groundstation.core.controllers.mpc import measured_state
from groundstation.core.controllers.mpc_config import TubeMpcConfig
from groundstation.core.controllers.tube_mpc import TubeMpcController, build_tube_mpc
from groundstation.core.params import VehicleParams
from groundstation.core.signals import Estimate, FloatArray, Preview
from groundstation.core.tube import DisturbanceSet


@dataclass(frozen=True)
class ControllerEvent:
    """Something a controller did that belongs on ``/events``."""

    t_s: float
    """Driver clock, s."""
    kind: str
    """"tube_switch", "tube_switch_refused" or "tube_design_failed"."""
    message: str
    """One line for people."""
    level: int = 2
    """foxglove.Log level (2 INFO, 3 WARNING)."""


def _w_text(w: DisturbanceSet) -> str:
    return ", ".join(
        f"{a} [{lo:.3f}, {hi:.3f}]"
        for a, lo, hi in zip("xyz", w.sigma_lower_mps2, w.sigma_upper_mps2, strict=True)
    )


class AdaptiveTubeMpcController:
    """Tube-MPC with online W and safe switch-over (``PositionController``)."""

    name = "tube-mpc-adaptive"

    def __init__(
        self,
        initial: TubeMpcController,
        build: Callable[[DisturbanceSet], TubeMpcController],
        config: AdaptiveTubeConfig,
        designer: TubeDesigner | None = None,
    ) -> None:
        self.config = config
        self._initial = initial
        self._designer: TubeDesigner = designer if designer is not None else InlineDesigner(build)
        self.period_s = initial.period_s
        self.horizon_steps = initial.horizon_steps
        self.window = ResidualWindow(initial._a, initial._b, config, initial.period_s)
        self.events: list[ControllerEvent] = []
        """Events not yet taken by the driver."""
        self.reset()

    @property
    def active(self) -> TubeMpcController:
        """The Tube-MPC running now."""
        return self._active

    @property
    def holdable_box_m(self) -> tuple[FloatArray, FloatArray]:
        """The active Tube-MPC's (:attr:`TubeMpcController.holdable_box_m`)."""
        return self._active.holdable_box_m

    def reset(self) -> None:
        """Back to the calibration's tube; forget residuals, counters and pending events."""
        self._initial.reset()
        self._active = self._initial
        self.window.reset()
        self._last_request_t: float | None = None
        self.switches = 0
        self.refusals = 0
        self.design_failures = 0
        self.events = []
        while self._designer.poll() is not None:
            pass

    def drain_events(self) -> list[ControllerEvent]:
        """The events since the last call (the driver logs them)."""
        out, self.events = self.events, []
        return out

    def step(self, t_s: float, estimate: Estimate, preview: Preview) -> ControlOutput:
        """Residual in, maybe switch, maybe request a redesign, then the active Tube-MPC."""
        x = measured_state(estimate)
        if np.isfinite(x).all():
            self.window.update(t_s, x)
            self._take_offer(t_s, x)
            due = self._last_request_t is None or (
                t_s - self._last_request_t >= self.config.recompute_every_s
            )
            if due and self.window.full(t_s):
                w = self.window.estimate()
                if w is not None and self._designer.submit(t_s, w):
                    self._last_request_t = t_s
        out = self._active.step(t_s, estimate, preview)
        self.window.applied(out.a_world_mps2)
        w_now = self._active.design.disturbance
        extra = {
            **out.diagnostics.extra,
            "tube_switches": float(self.switches),
            "tube_refusals": float(self.refusals),
            "tube_design_failures": float(self.design_failures),
        }
        for i, a in enumerate("xyz"):
            extra[f"w_lo_{a}"] = float(w_now.sigma_lower_mps2[i])
            extra[f"w_hi_{a}"] = float(w_now.sigma_upper_mps2[i])
        diag = dataclasses.replace(out.diagnostics, extra=extra)
        return ControlOutput(a_world_mps2=out.a_world_mps2, diagnostics=diag)

    def _take_offer(self, t_s: float, x: np.ndarray) -> None:
        offer = self._designer.poll()
        if offer is None:
            return
        if offer.result is None:
            self.design_failures += 1
            self.events.append(
                ControllerEvent(
                    t_s,
                    "tube_design_failed",
                    f"adaptive tube: W_est {_w_text(offer.disturbance)} m/s^2 gives no tube "
                    f"({offer.error}); keeping the current tube",
                    3,
                )
            )
            return
        new = offer.result
        assert isinstance(new, TubeMpcController)
        old = self._active
        nominal = old.nominal_state
        if nominal is not None:
            error = np.column_stack([x - nominal, old.integrator_state])
            reason = switch_refusal(new.design, nominal, error)
            if reason is not None:
                self.refusals += 1
                self.events.append(
                    ControllerEvent(
                        t_s,
                        "tube_switch_refused",
                        f"adaptive tube: keeping the current tube, the new one (W "
                        f"{_w_text(offer.disturbance)} m/s^2) is not safe now: {reason}",
                        3,
                    )
                )
                return
        adopt_state(new, old)
        self._active = new
        self.switches += 1
        self.events.append(
            ControllerEvent(
                t_s,
                "tube_switch",
                f"adaptive tube: switched to W {_w_text(offer.disturbance)} m/s^2 (tube "
                f"half-width {np.round(new.design.tube_halfwidth_m, 4).tolist()} m, requested "
                f"at t = {offer.requested_t_s:.2f} s)",
            )
        )


def adopt_state(new: TubeMpcController, old: TubeMpcController) -> None:
    """Carry the running state of ``old`` over to ``new``: nominal state, integrator, plan,
    disturbance estimate and counters (the two share the nominal problem's structure)."""
    new._nominal = old._nominal
    new._z = old._z.copy()
    new._plan_states = old._plan_states
    new._plan_inputs = old._plan_inputs
    new._plan_age = old._plan_age
    new.fallback_count = old.fallback_count
    new.integrator_holds = old.integrator_holds
    if new.disturbance is not None and old.disturbance is not None:
        new.disturbance = old.disturbance


def build_tube_mpc_adaptive(
    config: AdaptiveTubeConfig,
    tube: TubeMpcConfig,
    vehicle: VehicleParams,
    period_s: float,
    disturbance: DisturbanceSet,
    position_bounds_m: tuple[FloatArray, FloatArray] | None = None,
    designer: TubeDesigner | None = None,
) -> AdaptiveTubeMpcController:
    """The [tube_mpc] controller on the calibration's W, re-tubed online (the fast sim's
    :class:`InlineDesigner` unless the driver gives a background ``designer``)."""

    def build(w: DisturbanceSet) -> TubeMpcController:
        return build_tube_mpc(tube, vehicle, period_s, w, position_bounds_m)

    return AdaptiveTubeMpcController(build(disturbance), build, config, designer)


def controller_events(controller: object) -> list[ControllerEvent]:
    """The events a controller has for ``/events`` since the last call (none for most)."""
    if isinstance(controller, AdaptiveTubeMpcController):
        return controller.drain_events()
    return []
