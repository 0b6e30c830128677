"""Tube-MPC after the paper and Mayne, Seron, Rakovic (2005), per world axis, one OSQP problem.

Nominal model ``x_bar+ = A_d x_bar + B_d u_bar``; the QP of ``core/controllers/qp.py`` plans
u_bar over Np (Nc free moves) with the paper's cost on the *nominal* predictions, subject to the
tightened sets ``x_bar(k+i|k) in X_bar = X (-) S`` (i = 1..Np) and ``u_bar in U_bar =
U (-) (-K S)``. The applied input is the ancillary law ``u = u_bar(k) - K (x(k) - x_bar(k))``.

Initial nominal state (``TubeMpcConfig.initial_nominal``):
- "propagate" (default): x_bar(k) = A_d x_bar(k-1) + B_d u_bar(k-1); at reset
  x_bar = x - c_S (c_S the centre of S, so the first error is inside S), clipped into X_bar. The error then obeys
  ``e+ = A_K e + w`` exactly when the plant is the model plus w in W: e stays in S, so
  ``x = x_bar + e in X`` and ``u in U`` for every tick.
- "optimize": x_bar(k) is a decision variable with ``x(k) - x_bar(k) in S_in`` (Mayne 2005's
  formulation), S_in a polygon inscribed in S (its vertices are vertices of S), so the
  guarantee holds as well and the nominal state follows the measurement.

X is the position box handed in (the mission's geofence cut by its keep-out walls) and
|v| <= v_max; the tightened constraints are hard, which is what the guarantee is stated for. The
reference is clipped into X_bar before it enters the cost (a target outside the geofence
would pull the plan into the bound at speed). There is no terminal constraint set (the issue asks
for the DARE terminal cost only), so recursive feasibility is not proven: a QP that turns out
infeasible takes the fallback below. With ``disturbance_model = "input"`` the estimate d_hat is
subtracted from u, and the tube was built for sigma - d_hat (see ``core/tube.py``).

Integral ancillary (``TubeMpcConfig.ancillary = "integral"``, "propagate" only): per axis
``u = u_bar - K_x (x - x_bar) - K_z z`` with ``z(k+1) = z(k) + Ts (p(k) - p_bar(k))``, z = c_S,z
at reset (the augmented error starts at the centre of S). That start is the steady state under
sigma at the centre of W (K_z c_S,z = (lo + hi) / 2 per axis), so the law cancels that centre
from the first tick: the start that is closest, in the worst case over W, to the integrator's
final value. A sigma elsewhere in W (0 is in S as well, so the guarantee holds) leaves the
integral loop's transient to the difference: with the paper's W ([-0.5, 0.6] m/s^2, centre
0.05) and no disturbance at all, a perfect hover of the paper's vehicle drifts by 4.4 mm on x
and y, 4.7 mm on z, at 1.1 s on the design model, and is back within 0.4 mm at 10 s (RotorPy's
nominal hover on its Crazyflie: 9.3 mm from the hover at 1.0 s, 8.1 mm on the design model;
tests/test_tube_mpc.py, tests/test_rotorpy.py). While the augmented error stays in
S (sigma in W), u is in U by the tightening and nothing saturates. Anti-windup: when the law
asks for more than U (only possible once e_aug has left S: a disturbance outside W, a model
mismatch, a clipped reset), u is clamped and that axis' integrator holds for the tick
(conditional integration), so z does not wind up against the limit; such ticks are counted
(``integrator_holds`` in the diagnostics). z is not clamped to the projection of S otherwise:
a bias beyond W is then still integrated away, without the tube's guarantee (which the
disturbance has already voided).

The applied u is clamped to U, so the input constraint holds even when e leaves S (a
disturbance outside W, model mismatch). Failure of the QP takes the fallback: the ancillary law
about the previous nominal plan shifted by the ticks elapsed (u_bar from that plan; once it is
used up, u_bar = clip(u_d - K (x_bar - x_d), U_bar) about the reference), counted and reported in
the status; ``step`` never raises.
"""

from __future__ import annotations

import numpy as np

from groundstation.core.controllers.base import ControlDiagnostics, ControlOutput
from groundstation.core.controllers.mpc import (
    InputDisturbanceEstimator,
    drag_per_s_of,
    expand_moves,
    hold_trajectory,
    measured_state,
    preview_targets,
    safe_output,
)
from groundstation.core.controllers.mpc_config import TubeMpcConfig
from groundstation.core.controllers.qp import AxisQpData, CondensedTrackingQp
from groundstation.core.lqr_design import dlqr
from groundstation.core.params import VehicleParams
from groundstation.core.sets import HPolytope, Zonotope
from groundstation.core.signals import Estimate, FloatArray, Preview
from groundstation.core.tube import DisturbanceSet, TubeDesign, design_tube

INNER_POLYGON_DIRECTIONS = 24
"""Directions whose extreme vertices of S span the inscribed polygon S_in ("optimize" mode)."""


def inscribed_polygon(s: Zonotope, n_directions: int = INNER_POLYGON_DIRECTIONS) -> HPolytope:
    """A polygon inside the planar zonotope ``s`` spanned by its extreme vertices along
    ``n_directions`` evenly spaced directions (the convex hull of vertices of s is inside s)."""
    v = s.vertices_2d()
    ang = np.linspace(0.0, 2.0 * np.pi, n_directions, endpoint=False)
    d = np.column_stack([np.cos(ang), np.sin(ang)])
    idx = np.unique(np.argmax(v @ d.T, axis=0))
    poly = v[idx]  # vertices_2d is counter-clockwise, so are these
    # Drop vertices that (nearly) coincide with or lie on the line of their neighbours: they
    # would give tiny edges whose constraints are dependent and badly conditioned in the QP.
    size = float(np.max(np.ptp(v, axis=0)))
    changed = True
    while changed and poly.shape[0] > 3:
        prev, nxt = np.roll(poly, 1, axis=0), np.roll(poly, -1, axis=0)
        a, b = poly - prev, nxt - poly
        turn = a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]
        bad = np.flatnonzero(turn <= 1e-4 * size * size)
        changed = bad.size > 0
        if changed:
            poly = np.delete(poly, bad[np.argmin(turn[bad])], axis=0)
    edge = np.roll(poly, -1, axis=0) - poly
    normals = np.column_stack([edge[:, 1], -edge[:, 0]])
    normals = normals / np.linalg.norm(normals, axis=1, keepdims=True)
    return HPolytope(normals, np.sum(normals * poly, axis=1))


def into_box(x: FloatArray, lo: FloatArray, hi: FloatArray) -> FloatArray:
    """Per-axis states ``x`` (3, 2) = (p, v) clipped into the box [lo, hi]; on an axis whose
    position is clipped onto a bound, a velocity out through that bound is zeroed.

    A nominal on a bound moving out of it leaves the box at the first step whatever u_bar in
    U_bar does once Ts |v| exceeds the Ts^2 max|U_bar| / 2 it can brake (a few cm/s: mocap noise
    on a vehicle resting below X_bar's floor), and every QP from it is infeasible; at rest on the
    bound it may stay there.
    """
    out = np.clip(x, lo, hi)
    below, above = x[:, 0] <= lo[:, 0], x[:, 0] >= hi[:, 0]
    out[:, 1] = np.where(below, np.maximum(out[:, 1], 0.0), out[:, 1])
    out[:, 1] = np.where(above, np.minimum(out[:, 1], 0.0), out[:, 1])
    return out


class TubeMpcController:
    """Tube-MPC (``PositionController``): nominal MPC in the tightened sets + ancillary law."""

    name = "tube-mpc"

    def __init__(self, config: TubeMpcConfig, design: TubeDesign) -> None:
        self.config = config
        self.design = design
        self.period_s = design.period_s
        mpc = config.mpc
        self.steps = mpc.horizon_at(design.period_s)
        """Np, moves and move block at the tube's period (the horizon kept in time)."""
        self.horizon_steps = self.steps.prediction_steps
        self._drag = np.asarray(design.drag_per_s, dtype=np.float64)
        q, r = mpc.q_matrix, mpc.r_matrix
        data = []
        for ax in design.axes:
            if mpc.terminal_cost == "dare":
                _, terminal = dlqr(ax.model.A, ax.model.B, q, r)
            else:
                terminal = q
            data.append(
                AxisQpData(
                    model=ax.model,
                    terminal_weight=terminal,
                    state_bounds=ax.X_bar,
                    input_bounds=ax.U_bar,
                    initial_set=(
                        inscribed_polygon(ax.S) if config.initial_nominal == "optimize" else None
                    ),
                )
            )
        self.qp = CondensedTrackingQp(
            (data[0], data[1], data[2]),
            self.steps.prediction_steps,
            self.steps.moves,
            q,
            mpc.r,
            mpc.osqp,
            self.steps.block_steps,
        )
        self.integral = design.axes[0].ancillary == "integral"
        """True for the integral ancillary law (augmented error (p, v, z))."""
        self.K = np.array([ax.K.reshape(-1)[:2] for ax in design.axes])
        """(3, 2) ancillary gains on x - x_bar (K_x of K_aug in the integral form)."""
        self.K_z = np.array([ax.K.reshape(-1)[2] if self.integral else 0.0 for ax in design.axes])
        """(3,) ancillary gains on the integrator z (0 in the proportional form)."""
        self._k_nominal = np.array([ax.K_proportional.reshape(2) for ax in design.axes])
        self._z_center = np.array([ax.S.center[2] if self.integral else 0.0 for ax in design.axes])
        self._a = np.array([ax.model.A for ax in design.axes])
        self._b = np.array([ax.model.B.reshape(2) for ax in design.axes])
        self._xbar_lo = np.array([ax.X_bar.lower for ax in design.axes])
        self._xbar_hi = np.array([ax.X_bar.upper for ax in design.axes])
        self._s_center = np.array([ax.S.center[:2] for ax in design.axes])
        self._s_lo = np.array([ax.S_box.lower for ax in design.axes])
        self._s_hi = np.array([ax.S_box.upper for ax in design.axes])
        self._ts = design.period_s
        self._ubar_lo = np.array([ax.U_bar.lower[0] for ax in design.axes])
        self._ubar_hi = np.array([ax.U_bar.upper[0] for ax in design.axes])
        self._u_lo = np.array([ax.U.lower[0] for ax in design.axes])
        self._u_hi = np.array([ax.U.upper[0] for ax in design.axes])
        self._halfwidth = design.tube_halfwidth_m
        self.disturbance: InputDisturbanceEstimator | None = (
            InputDisturbanceEstimator(
                self._a,
                self._b,
                mpc.filter_gain_at(design.period_s),
                np.array(design.disturbance.sigma_lower_mps2),
                np.array(design.disturbance.sigma_upper_mps2),
            )
            if mpc.disturbance_model == "input"
            else None
        )
        """Offset-free option: the input-disturbance estimate, clamped to the sigma bound."""
        self.reset()

    def reset(self) -> None:
        """Forget the nominal state, the plan, the disturbance estimate and the fallback count."""
        if self.disturbance is not None:
            self.disturbance.reset()
        self._nominal: FloatArray | None = None
        self._plan_states: FloatArray | None = None
        self._plan_inputs: FloatArray | None = None
        self._plan_age = 0
        self.fallback_count = 0
        self._z = self._z_center.copy()
        self.integrator_holds = 0
        """Ticks on which some axis saturated and its integrator held (integral form)."""

    @property
    def integrator_state(self) -> FloatArray:
        """z per axis (3,), m s: the integral of p - p_bar (zeros in the proportional form)."""
        return self._z.copy()

    @property
    def nominal_state(self) -> FloatArray | None:
        """x_bar for the next tick (3, 2) in "propagate" mode (None before the first step)."""
        return None if self._nominal is None else self._nominal.copy()

    @property
    def holdable_box_m(self) -> tuple[FloatArray, FloatArray]:
        """X_bar's position bounds (lo, hi) per axis, world ENU, m: where the nominal may hover
        (a reference outside is clipped into it, so a point outside is held at the nearest one
        inside)."""
        return self._xbar_lo[:, 0].copy(), self._xbar_hi[:, 0].copy()

    def step(self, t_s: float, estimate: Estimate, preview: Preview) -> ControlOutput:
        """Plan the nominal inputs, apply u = u_bar - K (x - x_bar), clamp to U."""
        mpc = self.config.mpc
        np_ = self.steps.prediction_steps
        x = measured_state(estimate)
        if not np.isfinite(x).all():
            self.fallback_count += 1
            return safe_output(self.fallback_count, "non-finite-estimate")
        xd, ud, x_ref_now = preview_targets(
            preview,
            np_,
            self.steps.input_steps,
            self._drag,
            mpc.input_reference == "model",
            self._xbar_lo,
            self._xbar_hi,
        )
        if not (np.isfinite(xd).all() and np.isfinite(ud).all()):
            self.fallback_count += 1
            return safe_output(self.fallback_count, "non-finite-reference")

        d_hat = self.disturbance.update(x) if self.disturbance is not None else None
        optimize = self.config.initial_nominal == "optimize"
        if optimize or self._nominal is None:
            # x - c_S puts the first error at the centre of S; clipped into X_bar, because a
            # state outside it (on the ground below a geofence floor at z = 0, say) would make
            # the first QPs infeasible. (In "optimize" mode this is only the no-plan fallback.)
            x_nom0 = into_box(x - self._s_center, self._xbar_lo, self._xbar_hi)
        else:
            x_nom0 = self._nominal
        sol = self.qp.solve(x if optimize else x_nom0, xd, ud)
        if sol.result.ok:
            x_nom0 = sol.x0
            traj = self.qp.predict(x_nom0, sol.moves)
            self._plan_states = traj
            self._plan_inputs = expand_moves(sol.moves, np_, self.steps.block_steps)
            self._plan_age = 0
            u_bar = sol.moves[:, 0]
            status = "ok"
            cost: float | None = sol.cost
        else:
            self.fallback_count += 1
            self._plan_age += 1
            status = f"fallback:{sol.result.status.replace(' ', '-')}"
            cost = None
            x_nom0, u_bar, traj = self._fallback_nominal(x, x_nom0, x_ref_now, ud[:, 0])
        e = x - x_nom0
        z = self._z
        u = u_bar - np.sum(self.K * e, axis=1) - self.K_z * z
        extra = {}
        if self.disturbance is not None and d_hat is not None:
            # the tube and U_bar were built for sigma - d_hat and for this extra term
            u = u - d_hat
            extra = {
                "d_hat_x": float(d_hat[0]),
                "d_hat_y": float(d_hat[1]),
                "d_hat_z": float(d_hat[2]),
            }
        u_clamped = np.clip(u, self._u_lo, self._u_hi)
        if self.disturbance is not None:
            self.disturbance.applied(u_clamped)
        if not optimize:
            self._nominal = np.einsum("aij,aj->ai", self._a, x_nom0) + self._b * u_bar[:, None]
        if self.integral:
            # Conditional integration: an axis whose input saturated keeps its z (anti-windup).
            free = u_clamped == u
            if not free.all():
                self.integrator_holds += 1
            self._z = np.where(free, z + self._ts * e[:, 0], z)
            e_full = np.column_stack([e, z])
            extra.update(
                {
                    "z_x": float(z[0]),
                    "z_y": float(z[1]),
                    "z_z": float(z[2]),
                    "integrator_holds": float(self.integrator_holds),
                }
            )
        else:
            e_full = e
        u = u_clamped
        excess = float(
            np.max(np.maximum(np.maximum(self._s_lo - e_full, e_full - self._s_hi), 0.0))
        )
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
                tube_halfwidth_m=self._halfwidth.copy(),
                extra={"tube_box_excess": excess, **extra},
            ),
        )

    def _fallback_nominal(
        self, x: FloatArray, x_nom0: FloatArray, x_ref_now: FloatArray, u_ref_now: FloatArray
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """(x_bar, u_bar, logged plan) when the QP failed: the shifted plan, else the reference."""
        np_ = self.steps.prediction_steps
        age = self._plan_age
        have_plan = self._plan_states is not None and self._plan_inputs is not None
        if have_plan and age < np_:
            assert self._plan_states is not None and self._plan_inputs is not None
            if self.config.initial_nominal == "optimize":
                x_nom0 = self._plan_states[:, age]
            u_bar = self._plan_inputs[:, age]
            traj = np.concatenate(
                [self._plan_states[:, age:], np.repeat(self._plan_states[:, -1:], age, axis=1)],
                axis=1,
            )
            return x_nom0, u_bar, traj
        u_bar = np.clip(
            u_ref_now - np.sum(self._k_nominal * (x_nom0 - x_ref_now), axis=1),
            self._ubar_lo,
            self._ubar_hi,
        )
        return x_nom0, u_bar, hold_trajectory(self._a, self._b, x_nom0, u_bar, np_)


def build_tube_mpc(
    config: TubeMpcConfig,
    vehicle: VehicleParams,
    period_s: float,
    disturbance: DisturbanceSet,
    position_bounds_m: tuple[FloatArray, FloatArray] | None = None,
) -> TubeMpcController:
    """Design the tube for this vehicle and period, then the controller.

    Raises ControllerConfigError when the tube does not fit (empty tightened sets) and for the
    other design failures of :func:`groundstation.core.tube.design_tube`.
    """
    design = design_tube(config, drag_per_s_of(vehicle), period_s, disturbance, position_bounds_m)
    return TubeMpcController(config, design)
