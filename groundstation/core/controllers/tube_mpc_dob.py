"""Tube-MPC with a disturbance observer (``tube-mpc-dob``): the estimate is fed forward and the
tube is sized for the observer's estimation error, not for the whole disturbance.

Per axis, with the observer of ``core/position_observer.py`` (estimate d_hat, error ``eps = d -
d_hat = eps_s + eps_f``) and the law ``u = u_bar - K (x - x_bar) - d_hat`` (K the proportional
ancillary LQR gain), the tracking error ``e = x - x_bar`` obeys ``e+ = A_K e + B_d eps``. With
the observer's rate-bounded error part as a state, the closed loop is one linear system

    z = (e_p, e_v, eps_s),   z+ = A_z z + E w,
    A_z = [[A_K, B_d], [0, lambda]],   E = [[B_d, 0], [0, 1]],
    w = (eps_f, Delta d_s) in [-w_f, w_f] x [-r Ts, r Ts],

driven by the jump part's error and the rate-bounded part's increments. Its tube S is the mRPI
set of (A_z, E W_z) (``core/sets.mrpi_outer``, 3-dimensional), so ``z(k) - A_z^k z(0)`` stays in
S for every k; with the observer started at the true d and x_bar = x, z stays in S. The state
constraints are tightened by the projection of S onto (e_p, e_v); the input by the range of
``-K e - d_hat = [-K, 1] z + eps_f - d`` over z in S, eps_f in [-w_f, w_f] and d in W (the
calibration's sigma bound): ``U_bar = U (-) ([-K, 1] S (+) [-w_f, w_f] (+) (-W))``.

The nominal MPC, horizons, weights, limits and solver are the ``[tube_mpc]`` table's; this
controller forces the proportional ancillary law, "propagate" and no input-disturbance
estimate (the observer takes its place). The guarantee assumes the design model (exact (p, v)),
d in W, and the disturbance model above; mocap noise and model mismatch are outside it.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from groundstation.core.axis_model import discretize_axis
from groundstation.core.controllers.mpc import drag_per_s_of
from groundstation.core.controllers.mpc_config import TubeMpcConfig
from groundstation.core.controllers.tube_mpc import TubeMpcController
from groundstation.core.lqr_design import dlqr
from groundstation.core.params import VehicleParams
from groundstation.core.position_observer import (
    DisturbanceObserver,
    observer_error_bound,
    observer_pole,
)
from groundstation.core.sets import Box, MrpiApproximation, Zonotope, mrpi_outer
from groundstation.core.signals import FloatArray
from groundstation.core.tube import AXES, AxisTube, DisturbanceSet, TubeDesign
from groundstation.errors import ControllerConfigError


@dataclass(frozen=True)
class TubeMpcDobConfig:
    """The observer and the disturbance model the ``tube-mpc-dob`` tube is sized for."""

    observer_bandwidth_radps: float = 4.0
    """omega_o, rad/s: the observer pole ``lambda = exp(-omega_o Ts)``."""
    rate_bound_mps3: float = 0.05
    """r, bound of the rate-bounded part's rate of change ``|d_s'|``, m/s^3 (paper: 0.5 * 0.1)."""
    jump_width_mps2: float = 0.1
    """w_f, width of the range of the part with no rate bound, m/s^2 (paper: U(0, 0.1))."""
    source: str = "TubeMpcDobConfig: "
    """Prefix naming the file and table, for messages."""

    def __post_init__(self) -> None:
        s = self.source
        w = self.observer_bandwidth_radps
        if not (np.isfinite(w) and w > 0.0):
            raise ControllerConfigError(
                f"{s}observer_bandwidth_radps = {w!r}: must be a finite number > 0"
            )
        for name in ("rate_bound_mps3", "jump_width_mps2"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v >= 0.0):
                raise ControllerConfigError(f"{s}{name} = {v!r}: must be a finite number >= 0")


def dob_tube_config(tube: TubeMpcConfig) -> TubeMpcConfig:
    """The [tube_mpc] configuration in the form this controller needs: proportional ancillary
    law, "propagate", no input-disturbance estimate (the observer replaces it)."""
    return dataclasses.replace(
        tube,
        mpc=dataclasses.replace(tube.mpc, disturbance_model="none"),
        ancillary="proportional",
        initial_nominal="propagate",
    )


@dataclass(frozen=True)
class DobAxisTube:
    """One axis' closed loop (tracking error and observer error) and its tube."""

    A_z: FloatArray
    """(3, 3) closed-loop matrix over z = (e_p, e_v, eps_s)."""
    W_z: Zonotope
    """One-step set E W_z of z (3-dimensional)."""
    S_z: MrpiApproximation
    """The tube over z: outer mRPI approximation (RPI)."""
    observer_error_mps2: float
    """Half-width of the interval d - d_hat stays in, m/s^2."""
    tube: AxisTube
    """The (e_p, e_v) projection as the Tube-MPC uses it (S, X_bar, U_bar, K)."""


@dataclass(frozen=True)
class DobTubeDesign:
    """The ``tube-mpc-dob`` tube for x, y, z at one period."""

    axes: tuple[DobAxisTube, DobAxisTube, DobAxisTube]
    """x, y, z."""
    pole: float
    """lambda of the observer."""
    config: TubeMpcDobConfig
    """Observer and disturbance model."""
    tube_config: TubeMpcConfig
    """The nominal problem's configuration (proportional, "propagate")."""
    tube: TubeDesign
    """What :class:`TubeMpcController` runs on."""


def design_dob_tube(
    config: TubeMpcDobConfig,
    tube: TubeMpcConfig,
    drag_per_s: tuple[float, float, float],
    period_s: float,
    disturbance: DisturbanceSet,
    position_bounds_m: tuple[FloatArray, FloatArray] | None = None,
) -> DobTubeDesign:
    """K, the closed-loop tube S and the tightened sets per axis (see the module docstring).

    Raises ControllerConfigError (one line) if the LQR does not stabilize, the mRPI set cannot
    be approximated, or a tightened set is empty.
    """
    tcfg = dob_tube_config(tube)
    src, mpc = tcfg.source, tcfg.mpc
    if not (np.isfinite(period_s) and period_s > 0.0):
        raise ControllerConfigError(f"{src}period_s = {period_s!r}: must be a number > 0")
    if position_bounds_m is not None:
        p_lo = np.asarray(position_bounds_m[0], dtype=np.float64).reshape(3)
        p_hi = np.asarray(position_bounds_m[1], dtype=np.float64).reshape(3)
    else:
        p_lo, p_hi = np.full(3, -np.inf), np.full(3, np.inf)
    lam = observer_pole(config.observer_bandwidth_radps, period_s)
    delta = config.rate_bound_mps3 * period_s
    w_f = config.jump_width_mps2
    eps_max = observer_error_bound(lam, config.rate_bound_mps3, w_f, period_s)
    axes: list[DobAxisTube] = []
    for i, axis in enumerate(AXES):
        model = discretize_axis(float(drag_per_s[i]), period_s)
        try:
            k, p = dlqr(model.A, model.B, tcfg.ancillary_q_matrix, tcfg.ancillary_r_matrix)
        except (np.linalg.LinAlgError, ValueError) as exc:
            raise ControllerConfigError(
                f"{src}ancillary_q = {tcfg.ancillary_q_matrix.tolist()}: no stabilizing "
                f"ancillary LQR on axis {axis} ({exc})"
            ) from None
        a_k = model.A - model.B @ k
        a_z = np.zeros((3, 3))
        a_z[:2, :2] = a_k
        a_z[:2, 2] = model.B.reshape(2)
        a_z[2, 2] = lam
        b3 = np.array([model.B[0, 0], model.B[1, 0], 0.0])
        w_z = Zonotope(np.zeros(3), np.column_stack([w_f * b3, [0.0, 0.0, delta]]))
        try:
            approx = mrpi_outer(a_z, w_z, tcfg.mrpi_epsilon, tcfg.mrpi_max_terms)
        except ValueError as exc:
            raise ControllerConfigError(
                f"{src}mrpi_epsilon = {tcfg.mrpi_epsilon!r}: no observer tube on axis {axis} "
                f"({exc})"
            ) from None
        proj = np.eye(2, 3)
        s_pv = approx.outer.linear_map(proj)
        x_box = Box(np.array([p_lo[i], -mpc.v_max_mps]), np.array([p_hi[i], mpc.v_max_mps]))
        x_bar = x_box.pontryagin_diff(s_pv)
        lo, hi = disturbance.sigma_lower_mps2[i], disturbance.sigma_upper_mps2[i]
        feedback = (
            approx.outer.linear_map(np.array([[-k[0, 0], -k[0, 1], 1.0]]))
            .minkowski_sum(Zonotope.from_segment([1.0], -w_f, w_f))
            .minkowski_sum(Zonotope.from_segment([1.0], -hi, -lo))
        )
        u_box = Box(np.array([-mpc.u_max_mps2]), np.array([mpc.u_max_mps2]))
        u_bar = u_box.pontryagin_diff(feedback)
        s_box = s_pv.interval_hull()
        if x_bar.lower[1] > x_bar.upper[1]:
            raise ControllerConfigError(
                f"{src}v_max_mps = {mpc.v_max_mps!r}: tightened velocity set on {axis} is empty "
                f"(S spans +-{s_box.upper[1]:.4g} m/s); allowed: a larger v_max_mps or a "
                "smaller rate/jump bound"
            )
        if x_bar.lower[0] > x_bar.upper[0]:
            raise ControllerConfigError(
                f"{src}position bounds on {axis} = [{p_lo[i]}, {p_hi[i]}] m: tightened position "
                f"set is empty (S spans +-{s_box.upper[0]:.4g} m); allowed: a wider geofence"
            )
        if not (u_bar.lower[0] <= 0.0 <= u_bar.upper[0]):
            raise ControllerConfigError(
                f"{src}u_max_mps2 = {mpc.u_max_mps2!r}: tightened input set on {axis} is "
                f"[{u_bar.lower[0]:.4g}, {u_bar.upper[0]:.4g}] (ancillary, observer error and "
                f"-d_hat over W from {disturbance.origin}); allowed: a tightened set containing "
                "0, i.e. a larger u_max_mps2, a smaller W or smaller rate/jump bounds"
            )
        mrpi_pv = MrpiApproximation(
            outer=s_pv,
            inner=approx.inner.linear_map(proj),
            epsilon=approx.epsilon,
            epsilon_requested=approx.epsilon_requested,
            terms=approx.terms,
            alpha=approx.alpha,
            inflation=approx.inflation,
        )
        axis_tube = AxisTube(
            axis=axis,
            model=model,
            K=k,
            P=p,
            A_K=a_k,
            sigma_bounds_mps2=(lo, hi),
            W=Zonotope.from_segment(model.B.reshape(2), -eps_max, eps_max),
            mrpi=mrpi_pv,
            X=x_box,
            X_bar=x_bar,
            U=u_box,
            U_bar=u_bar,
            K_proportional=k,
            ancillary="proportional",
        )
        axes.append(DobAxisTube(a_z, w_z, approx, eps_max, axis_tube))
    design = TubeDesign(
        axes=(axes[0].tube, axes[1].tube, axes[2].tube),
        period_s=period_s,
        drag_per_s=(float(drag_per_s[0]), float(drag_per_s[1]), float(drag_per_s[2])),
        disturbance=disturbance,
    )
    return DobTubeDesign(
        axes=(axes[0], axes[1], axes[2]),
        pole=lam,
        config=config,
        tube_config=tcfg,
        tube=design,
    )


class TubeMpcDobController(TubeMpcController):
    """Tube-MPC whose ancillary law cancels the observer's estimate (``PositionController``).

    The nominal MPC, the propagation of x_bar and the fallbacks are the Tube-MPC's; the
    disturbance hook of the Tube-MPC (``u = ... - d_hat``, the applied u fed back) carries the
    observer, and d_hat is logged as ``d_hat_x/y/z``.
    """

    name = "tube-mpc-dob"

    def __init__(self, design: DobTubeDesign) -> None:
        super().__init__(design.tube_config, design.tube)
        self.dob = design
        """The observer tube design (closed-loop S per axis, observer error bound)."""
        limit = design.tube_config.mpc.u_max_mps2
        self.disturbance = DisturbanceObserver(self._a, self._b, design.pole, limit)
        self.reset()

    @property
    def observer(self) -> DisturbanceObserver:
        """The disturbance observer (its ``d_hat`` is the estimate now)."""
        assert isinstance(self.disturbance, DisturbanceObserver)
        return self.disturbance


def build_tube_mpc_dob(
    config: TubeMpcDobConfig,
    tube: TubeMpcConfig,
    vehicle: VehicleParams,
    period_s: float,
    disturbance: DisturbanceSet,
    position_bounds_m: tuple[FloatArray, FloatArray] | None = None,
) -> TubeMpcDobController:
    """Design the observer tube for this vehicle and period, then the controller."""
    design = design_dob_tube(
        config, tube, drag_per_s_of(vehicle), period_s, disturbance, position_bounds_m
    )
    return TubeMpcDobController(design)
