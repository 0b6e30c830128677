"""MPC baseline: the Tube-MPC's cost, horizon and solver without the tube.

The measured state is the initial state, the constraints are the untightened |u| <= u_max,
|v| <= v_max (and the position box, if given: the mission's geofence cut by its keep-out walls,
``Mission.state_bounds_m``; the reference is clipped into it), and the first move is applied.
The state constraints are hard, as the Tube-MPC's are (the same problem without the tube, so the
comparison isolates the tube): once the measured state is beyond a bound and cannot be brought
back in one step, the QP is infeasible and the fallback below flies the tick (counted). With ``disturbance_model = "input"`` an estimated input disturbance is cancelled
(clamped to +-u_max / 2, as the MPC knows no sigma bound). Failure of the QP
(any OSQP status but "solved") takes a safe fallback, logged in the status and counted: the
LQR law about the previous plan shifted by the ticks elapsed, ``u = u_plan - K (x - x_plan)``,
or about the current reference once that plan is used up; clamped to |u| <= u_max. It never
raises in ``step``.
"""

from __future__ import annotations

import math

import numpy as np

from groundstation.core.axis_model import DiscreteAxisModel, discretize_axis
from groundstation.core.controllers.base import ControlDiagnostics, ControlOutput
from groundstation.core.controllers.mpc_config import MpcConfig
from groundstation.core.controllers.qp import AxisQpData, CondensedTrackingQp
from groundstation.core.lqr_design import dlqr
from groundstation.core.params import VehicleParams
from groundstation.core.sets import Box
from groundstation.core.signals import Estimate, FloatArray, Preview


def drag_per_s_of(vehicle: VehicleParams) -> tuple[float, float, float]:
    """K_i / m per world axis, 1/s (the drag of the per-axis model)."""
    k = vehicle.drag_translational_nspm
    m = vehicle.mass_kg
    return (k[0] / m, k[1] / m, k[2] / m)


def preview_targets(
    preview: Preview,
    np_: int,
    nc: int,
    drag_per_s: FloatArray,
    model_input: bool,
    state_lower: FloatArray | None = None,
    state_upper: FloatArray | None = None,
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """(xd (3, 2 Np), ud (3, n_in), x_now (3, 2)) from the preview rows 0..Np.

    xd interleaves (p, v) of rows 1..Np per axis; ud is 0 or, with ``model_input``, the input
    that makes the model follow the reference, ``a_d + (K_i/m) v_d`` at rows 0..n_in-1 (``nc``
    = n_in, the periods the free moves cover: Nc times the move block). A preview
    shorter than Np + 1 rows is extended with its last row (the reference holds still).
    ``state_lower`` / ``state_upper`` (3, 2) clip the reference into the (tightened) state set:
    a reference outside the geofence would otherwise pull the plan into the bound at speed,
    where the short horizon may see the wall too late to stop (an infeasible QP).
    """
    p = np.asarray(preview.p_world_m, dtype=np.float64).reshape(-1, 3)
    v = np.asarray(preview.v_world_mps, dtype=np.float64).reshape(-1, 3)
    if state_lower is not None and state_upper is not None:
        p = np.clip(p, state_lower[:, 0], state_upper[:, 0])
        v = np.clip(v, state_lower[:, 1], state_upper[:, 1])
    n_rows = p.shape[0]
    if n_rows < np_ + 1:
        idx = np.minimum(np.arange(np_ + 1), n_rows - 1)
        p, v = p[idx], v[idx]
    xd = np.empty((3, np_, 2))
    xd[:, :, 0] = p[1 : np_ + 1].T
    xd[:, :, 1] = v[1 : np_ + 1].T
    x_now = np.empty((3, 2))
    x_now[:, 0] = p[0]
    x_now[:, 1] = v[0]
    if model_input:
        a = np.asarray(preview.a_world_mps2, dtype=np.float64).reshape(-1, 3)
        idx = np.minimum(np.arange(nc), a.shape[0] - 1)
        ud = (a[idx] + v[np.minimum(np.arange(nc), v.shape[0] - 1)] * drag_per_s).T.copy()
    else:
        ud = np.zeros((3, nc))
    return xd.reshape(3, 2 * np_), ud, x_now


def measured_state(estimate: Estimate) -> FloatArray:
    """(3, 2): per axis (p, v) from the estimate."""
    x = np.empty((3, 2))
    x[:, 0] = estimate.p_world_m
    x[:, 1] = estimate.v_world_mps
    return x


def expand_moves(moves: FloatArray, np_: int, block_steps: int = 1) -> FloatArray:
    """(3, Nc) moves -> (3, Np) inputs, move j over periods j b..j b + b - 1, the last held."""
    nc = moves.shape[1]
    idx = np.minimum(np.arange(np_) // block_steps, nc - 1)
    return moves[:, idx]


def safe_output(fallback_count: int, reason: str) -> ControlOutput:
    """Zero acceleration (hover, the mapping adds gravity) when the inputs themselves are bad."""
    return ControlOutput(
        a_world_mps2=np.zeros(3),
        diagnostics=ControlDiagnostics(status=f"fallback:{reason}", fallback_count=fallback_count),
    )


class InputDisturbanceEstimator:
    """Estimate of a constant input disturbance d per axis (``x+ = A x + B (u + d)``).

    ``d_meas = B^+ (x(k) - A x(k-1) - B u(k-1))`` (least squares over (p, v)), then
    ``d_hat += L (d_meas - d_hat)``, clamped to [lower, upper]. u(k-1) is the input applied.
    """

    def __init__(
        self, a: FloatArray, b: FloatArray, gain: float, lower: FloatArray, upper: FloatArray
    ) -> None:
        self._a = a
        self._b = b
        self._pinv = b / np.sum(b * b, axis=1, keepdims=True)
        self._gain = gain
        self._lower = lower
        self._upper = upper
        self.reset()

    def reset(self) -> None:
        """Forget the estimate and the previous step."""
        self.d_hat = np.zeros(3)
        self._prev_x: FloatArray | None = None
        self._prev_u: FloatArray | None = None

    def update(self, x: FloatArray) -> FloatArray:
        """Fold in the state x (3, 2) measured now; returns d_hat (3,)."""
        if self._prev_x is not None and self._prev_u is not None:
            pred = np.einsum("aij,aj->ai", self._a, self._prev_x) + self._b * self._prev_u[:, None]
            d_meas = np.sum(self._pinv * (x - pred), axis=1)
            self.d_hat = np.clip(
                self.d_hat + self._gain * (d_meas - self.d_hat), self._lower, self._upper
            )
        self._prev_x = x.copy()
        return self.d_hat

    def applied(self, u: FloatArray) -> None:
        """Record the input applied this tick (used by the next update)."""
        self._prev_u = u.copy()


class MpcController:
    """Linear MPC on the per-axis model, all axes in one OSQP problem (``PositionController``)."""

    name = "mpc"

    def __init__(
        self,
        config: MpcConfig,
        period_s: float,
        drag_per_s: tuple[float, float, float],
        position_bounds_m: tuple[FloatArray, FloatArray] | None = None,
    ) -> None:
        self.config = config
        self.period_s = float(period_s)
        self.steps = config.horizon_at(self.period_s)
        """Np, moves and move block at this period (the horizon kept in time)."""
        self.horizon_steps = self.steps.prediction_steps
        self._drag = np.asarray(drag_per_s, dtype=np.float64).reshape(3)
        p_lo, p_hi = _position_bounds(position_bounds_m)
        self.models: tuple[DiscreteAxisModel, ...] = tuple(
            discretize_axis(float(d), self.period_s) for d in self._drag
        )
        q, r = config.q_matrix, config.r_matrix
        gains, data = [], []
        for i, model in enumerate(self.models):
            k, p = dlqr(model.A, model.B, q, r)
            gains.append(k.reshape(2))
            data.append(
                AxisQpData(
                    model=model,
                    terminal_weight=p if config.terminal_cost == "dare" else q,
                    state_bounds=Box(
                        np.array([p_lo[i], -config.v_max_mps]),
                        np.array([p_hi[i], config.v_max_mps]),
                    ),
                    input_bounds=Box(np.array([-config.u_max_mps2]), np.array([config.u_max_mps2])),
                    initial_set=None,
                )
            )
        self._x_lo = np.array([d.state_bounds.lower for d in data])
        self._x_hi = np.array([d.state_bounds.upper for d in data])
        self.K = np.array(gains)
        """(3, 2) LQR gains of the fallback law, u = u_plan - K (x - x_plan)."""
        self.qp = CondensedTrackingQp(
            (data[0], data[1], data[2]),
            self.steps.prediction_steps,
            self.steps.moves,
            q,
            config.r,
            config.osqp,
            self.steps.block_steps,
        )
        self._a = np.array([m.A for m in self.models])
        self._b = np.array([m.B.reshape(2) for m in self.models])
        umax = np.full(3, config.u_max_mps2)
        self.disturbance: InputDisturbanceEstimator | None = (
            InputDisturbanceEstimator(
                self._a, self._b, config.filter_gain_at(self.period_s), -0.5 * umax, 0.5 * umax
            )
            if config.disturbance_model == "input"
            else None
        )
        """Offset-free option: the input-disturbance estimate (None = the paper's form)."""
        self.reset()

    def reset(self) -> None:
        """Forget the plan, the disturbance estimate and the fallback count."""
        if self.disturbance is not None:
            self.disturbance.reset()
        self._plan_states: FloatArray | None = None
        self._plan_inputs: FloatArray | None = None
        self._plan_age = 0
        self.fallback_count = 0

    def step(self, t_s: float, estimate: Estimate, preview: Preview) -> ControlOutput:
        """Solve the MPC QP from the measured state and apply the first move."""
        cfg = self.config
        x = measured_state(estimate)
        if not np.isfinite(x).all():
            self.fallback_count += 1
            return safe_output(self.fallback_count, "non-finite-estimate")
        xd, ud, x_ref_now = preview_targets(
            preview,
            self.steps.prediction_steps,
            self.steps.input_steps,
            self._drag,
            cfg.input_reference == "model",
            self._x_lo,
            self._x_hi,
        )
        if not (np.isfinite(xd).all() and np.isfinite(ud).all()):
            self.fallback_count += 1
            return safe_output(self.fallback_count, "non-finite-reference")
        d_hat = self.disturbance.update(x) if self.disturbance is not None else None
        sol = self.qp.solve(x, xd, ud)
        umax = cfg.u_max_mps2
        if sol.result.ok:
            traj = self.qp.predict(x, sol.moves)
            self._plan_states = traj
            self._plan_inputs = expand_moves(
                sol.moves, self.steps.prediction_steps, self.steps.block_steps
            )
            self._plan_age = 0
            u = np.clip(sol.moves[:, 0], -umax, umax)
            status = "ok"
            cost: float | None = sol.cost
        else:
            self.fallback_count += 1
            self._plan_age += 1
            status = f"fallback:{sol.result.status.replace(' ', '-')}"
            cost = None
            traj, u = self._fallback(x, x_ref_now, ud[:, 0])
        extra: dict[str, float] = {}
        if self.disturbance is not None and d_hat is not None:
            u = np.clip(u - d_hat, -umax, umax)
            self.disturbance.applied(u)
            extra = {
                "d_hat_x": float(d_hat[0]),
                "d_hat_y": float(d_hat[1]),
                "d_hat_z": float(d_hat[2]),
            }
        return ControlOutput(
            a_world_mps2=u,
            diagnostics=ControlDiagnostics(
                status=status,
                cost=cost,
                iterations=sol.result.iterations,
                solve_time_s=sol.result.solve_time_s,
                fallback_count=self.fallback_count,
                nominal_p_world_m=traj[:, :, 0].T.copy(),
                nominal_v_world_mps=traj[:, :, 1].T.copy(),
                extra=extra,
            ),
        )

    def _fallback(
        self, x: FloatArray, x_ref_now: FloatArray, u_ref_now: FloatArray
    ) -> tuple[FloatArray, FloatArray]:
        """LQR about the shifted plan, or about the reference once the plan is used up."""
        np_ = self.steps.prediction_steps
        umax = self.config.u_max_mps2
        age = self._plan_age
        if self._plan_states is not None and self._plan_inputs is not None and age < np_:
            x_nom = self._plan_states[:, age]
            u_nom = self._plan_inputs[:, age]
        else:
            x_nom = x_ref_now
            u_nom = u_ref_now
        u = np.clip(u_nom - np.sum(self.K * (x - x_nom), axis=1), -umax, umax)
        return hold_trajectory(self._a, self._b, x, u, np_), u


def hold_trajectory(
    a: FloatArray, b: FloatArray, x0: FloatArray, u: FloatArray, np_: int
) -> FloatArray:
    """(3, Np + 1, 2) states from x0 under u held (the plan logged while falling back)."""
    out = np.empty((3, np_ + 1, 2))
    out[:, 0] = x0
    for i in range(np_):
        out[:, i + 1] = np.einsum("aij,aj->ai", a, out[:, i]) + b * u[:, None]
    return out


def _position_bounds(
    bounds: tuple[FloatArray, FloatArray] | None,
) -> tuple[FloatArray, FloatArray]:
    if bounds is None:
        return np.full(3, -math.inf), np.full(3, math.inf)
    lo = np.asarray(bounds[0], dtype=np.float64).reshape(3)
    hi = np.asarray(bounds[1], dtype=np.float64).reshape(3)
    return lo, hi


def build_mpc(
    config: MpcConfig,
    vehicle: VehicleParams,
    period_s: float,
    position_bounds_m: tuple[FloatArray, FloatArray] | None = None,
) -> MpcController:
    """MPC for this vehicle's drag at control period ``period_s`` (optional geofence box)."""
    return MpcController(config, period_s, drag_per_s_of(vehicle), position_bounds_m)
