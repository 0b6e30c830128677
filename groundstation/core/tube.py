"""Offline tube of the Tube-MPC (Mayne, Seron, Rakovic 2005), per world axis.

Per axis, the model ``x+ = A_d x + B_d u + w`` (x = (p, v), ZOH at Ts, drag K_i/m) with the
ancillary law ``u = u_bar - K (x - x_bar)`` gives the error dynamics
``e+ = A_K e + w``, ``A_K = A_d - B_d K``, K the discrete LQR gain for the ancillary (Q, R).

Integral form (``TubeMpcConfig.ancillary = "integral"``): the error state is augmented with the
integral of the position error about the nominal, ``e_aug = (p - p_bar, v - v_bar, z)``,
``z(k+1) = z(k) + Ts (p(k) - p_bar(k))``, so

    e_aug+ = A_aug e_aug + B_aug u_e + w,   A_aug = [[A_d, 0], [Ts e_1', 1]],  B_aug = [B_d; 0],

``u_e = -K_aug e_aug`` with K_aug the LQR gain of (A_aug, B_aug, blkdiag(Q_anc, q_z), R), and
``A_K = A_aug - B_aug K_aug``. The disturbance enters (p, v) only (z is computed from measured
quantities), so W is the segment ``(B_d, 0) [sigma_lo, sigma_hi]`` in R^3. Everything below is
the same in 2 or 3 dimensions; the state constraints see S through its projection onto (p, v).

The disturbance: the paper's sigma is an acceleration (m/s^2) entering ``v' = ... + sigma``;
held constant over a control period it enters the discrete state through the ZOH input matrix,
``w = B_d sigma``, so ``W = B_d [sigma_lo, sigma_hi]`` (a segment in the (p, v) plane). A sigma
that varies inside the period gives a slightly larger one-step set (a lens of position
thickness about ``(sigma_hi - sigma_lo) Ts^2 / 8`` around that segment) that W does not cover.

S is the outer mRPI approximation of ``core/sets.py`` (RPI, within epsilon of F_inf). The
tightened sets are ``X_bar = X (-) proj_(p,v) S`` and ``U_bar = U (-) (-K S)`` (u = u_bar - K e,
e in S), computed exactly from support functions. An empty tightened set is a configuration
error.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from groundstation.core.axis_model import DiscreteAxisModel, discretize_axis
from groundstation.core.controllers.mpc_config import TubeMpcConfig
from groundstation.core.lqr_design import dlqr
from groundstation.core.sets import Box, MrpiApproximation, Zonotope, mrpi_outer
from groundstation.core.signals import FloatArray
from groundstation.errors import CalibrationError, ControllerConfigError

AXES = ("x", "y", "z")


@dataclass(frozen=True)
class DisturbanceSet:
    """Bound of the position-loop disturbance sigma_D per world axis (an acceleration)."""

    sigma_lower_mps2: tuple[float, float, float]
    """Lower bound of sigma on x, y, z (world ENU), m/s^2."""
    sigma_upper_mps2: tuple[float, float, float]
    """Upper bound of sigma on x, y, z (world ENU), m/s^2."""
    note: str = ""
    """Where the bound comes from (recorded in the calibration file)."""
    origin: str = "DisturbanceSet"
    """File the bound was read from, for messages."""

    def __post_init__(self) -> None:
        for i, axis in enumerate(AXES):
            lo, hi = self.sigma_lower_mps2[i], self.sigma_upper_mps2[i]
            if not (np.isfinite(lo) and np.isfinite(hi)):
                raise CalibrationError(
                    f"{self.origin}: sigma bound on {axis} = [{lo}, {hi}]: must be finite"
                )
            if lo > hi:
                raise CalibrationError(
                    f"{self.origin}: sigma bound on {axis} = [{lo}, {hi}]: empty set W "
                    "(lower must be <= upper)"
                )


PAPER_DISTURBANCE = DisturbanceSet(
    sigma_lower_mps2=(-0.5, -0.5, -0.5),
    sigma_upper_mps2=(0.6, 0.6, 0.6),
    note="paper: sigma_i = 0.5 sin(0.1 t) + rand(0, 0.1) on x, y, z",
    origin="PAPER_DISTURBANCE",
)
"""The bound of the paper's sigma, sigma_i in [-0.5, 0.6] m/s^2."""


@dataclass(frozen=True)
class AxisTube:
    """The tube of one world axis: gain, disturbance set, S, tightened constraints."""

    axis: str
    """"x", "y" or "z"."""
    model: DiscreteAxisModel
    """A_d, B_d at Ts with this axis' drag."""
    K: FloatArray
    """Ancillary gain (1, n) over the error state, n = 2 (p, v) or 3 (p, v, z) in the integral
    form: u = u_bar - K e."""
    P: FloatArray
    """DARE solution (n, n) of the ancillary LQR."""
    A_K: FloatArray
    """Closed-loop error matrix (n, n), Schur stable: A_d - B_d K, or A_aug - B_aug K_aug."""
    sigma_bounds_mps2: tuple[float, float]
    """[sigma_lo, sigma_hi] of the calibration, m/s^2."""
    W: Zonotope
    """One-step disturbance set in the error coordinates (p [m], v [m/s][, z [m s]]):
    B_d [sigma_lo, sigma_hi], 0 on z (with the offset-free option, [lo - hi, hi - lo], the
    range of sigma - d_hat)."""
    mrpi: MrpiApproximation
    """S (outer, RPI), its inner estimate, epsilon, terms."""
    X: Box
    """State constraints on (p, v): position box (infinite if none) and |v| <= v_max."""
    X_bar: Box
    """Tightened X (-) proj_(p,v) S."""
    U: Box
    """Input constraints (1,), m/s^2."""
    U_bar: Box
    """Tightened U (-) (-K S)."""
    K_proportional: FloatArray
    """LQR gain (1, 2) of (A_d, B_d, Q_anc, R): the ancillary K of the proportional form, and in
    the integral form the law that steers the nominal state in the solver-failure fallback."""
    ancillary: str = "proportional"
    """"proportional" (e = (p, v) error) or "integral" (e = (p, v) error and z)."""
    integral_weight: float | None = None
    """q_z of the integral form's LQR, 1 / (m^2 s^2) (None in the proportional form)."""

    @property
    def error_dim(self) -> int:
        """n, the dimension of the error state (2, or 3 with the integrator)."""
        return int(self.A_K.shape[0])

    @property
    def S(self) -> Zonotope:
        """The tube cross-section S (error set, n-dimensional), outer mRPI approximation."""
        return self.mrpi.outer

    @property
    def S_pv(self) -> Zonotope:
        """Projection of S onto (p - p_bar, v - v_bar): the set the state constraints see."""
        s = self.mrpi.outer
        return s if s.dim == 2 else s.linear_map(np.eye(2, s.dim))

    @property
    def S_box(self) -> Box:
        """Interval hull of S: bounds of the position error (m), velocity error (m/s) and, in
        the integral form, of the integrator state z (m s)."""
        return self.mrpi.outer.interval_hull()

    @property
    def feedback_bounds_mps2(self) -> tuple[float, float]:
        """Range of the ancillary term -K e over e in S, m/s^2."""
        k = self.K.reshape(-1)
        s = self.mrpi.outer
        return (-s.support(k), s.support(-k))


@dataclass(frozen=True)
class TubeDesign:
    """The offline tube for all three world axes at one control period."""

    axes: tuple[AxisTube, AxisTube, AxisTube]
    """x, y, z."""
    period_s: float
    """Ts, s."""
    drag_per_s: tuple[float, float, float]
    """K_i / m per axis, 1/s."""
    disturbance: DisturbanceSet
    """The sigma bound W was built from."""

    @property
    def tube_halfwidth_m(self) -> FloatArray:
        """max |p - p_bar| over S per axis (x, y, z), m: the radius about the nominal position."""
        return np.array(
            [max(-a.S_box.lower[0], a.S_box.upper[0]) for a in self.axes], dtype=np.float64
        )


def disturbance_set_axis(
    model: DiscreteAxisModel, lower: float, upper: float, error_dim: int = 2
) -> Zonotope:
    """``W = B_d [lower, upper]``: sigma held over one period, through the ZOH input matrix
    (zero on the integrator state when ``error_dim`` is 3)."""
    b = np.zeros(error_dim)
    b[:2] = model.B.reshape(-1)
    return Zonotope.from_segment(b, lower, upper)


def augmented_error_model(
    model: DiscreteAxisModel,
) -> tuple[FloatArray, FloatArray]:
    """(A_aug (3, 3), B_aug (3, 1)) of (p - p_bar, v - v_bar, z), z+ = z + Ts (p - p_bar)."""
    a = np.zeros((3, 3))
    a[:2, :2] = model.A
    a[2, 0] = model.period_s
    a[2, 2] = 1.0
    b = np.zeros((3, 1))
    b[:2] = model.B
    return a, b


def design_tube(
    config: TubeMpcConfig,
    drag_per_s: tuple[float, float, float],
    period_s: float,
    disturbance: DisturbanceSet,
    position_bounds_m: tuple[FloatArray, FloatArray] | None = None,
) -> TubeDesign:
    """Compute K, S and the tightened constraints for x, y, z.

    ``position_bounds_m`` = (lower (3,), upper (3,)) world ENU, m (the geofence), or None.
    Raises ControllerConfigError if the ancillary LQR does not stabilize, the mRPI set cannot
    be approximated, or a tightened set is empty (the tube does not fit in the constraints).
    """
    src = config.source
    mpc = config.mpc
    if not (np.isfinite(period_s) and period_s > 0.0):
        raise ControllerConfigError(f"{src}period_s = {period_s!r}: must be a number > 0")
    if position_bounds_m is not None:
        p_lo = np.asarray(position_bounds_m[0], dtype=np.float64).reshape(3)
        p_hi = np.asarray(position_bounds_m[1], dtype=np.float64).reshape(3)
    else:
        p_lo = np.full(3, -np.inf)
        p_hi = np.full(3, np.inf)
    integral = config.ancillary == "integral"
    axes: list[AxisTube] = []
    for i, axis in enumerate(AXES):
        model = discretize_axis(float(drag_per_s[i]), period_s)
        k_prop, p = _ancillary_lqr(config, model.A, model.B, config.ancillary_q_matrix, axis)
        rho = float(np.max(np.abs(np.linalg.eigvals(model.A - model.B @ k_prop))))
        if not rho < 1.0:
            # A Q_anc that does not see the position leaves an unstable (or marginal) mode;
            # the proportional gain is the ancillary law, or the nominal's fallback law.
            raise ControllerConfigError(
                f"{src}ancillary_q = {config.ancillary_q_matrix.tolist()}: the ancillary LQR "
                f"does not stabilize axis {axis} (spectral radius {rho:.6g}); allowed: a Q "
                "with a positive position weight"
            )
        a_e, b_e, k = model.A, model.B, k_prop
        if integral:
            a_e, b_e = augmented_error_model(model)
            k, p = _ancillary_lqr(config, a_e, b_e, config.ancillary_state_weight, axis)
        a_k = a_e - b_e @ k
        lo, hi = disturbance.sigma_lower_mps2[i], disturbance.sigma_upper_mps2[i]
        offset_free = mpc.disturbance_model == "input"
        # Offset-free option: the error sees sigma - d_hat, d_hat clamped to [lo, hi].
        w_lo, w_hi = (lo - hi, hi - lo) if offset_free else (lo, hi)
        w = disturbance_set_axis(model, w_lo, w_hi, a_e.shape[0])
        try:
            approx = mrpi_outer(a_k, w, config.mrpi_epsilon, config.mrpi_max_terms)
        except ValueError as exc:
            raise ControllerConfigError(
                f"{src}mrpi_epsilon = {config.mrpi_epsilon!r}: no tube on axis {axis} ({exc})"
            ) from None
        x_box = Box(np.array([p_lo[i], -mpc.v_max_mps]), np.array([p_hi[i], mpc.v_max_mps]))
        s_pv = approx.outer.linear_map(np.eye(2, a_e.shape[0]))
        x_bar = x_box.pontryagin_diff(s_pv)
        u_box = Box(np.array([-mpc.u_max_mps2]), np.array([mpc.u_max_mps2]))
        feedback = approx.outer.linear_map(-k)
        if offset_free:  # u = u_bar - K e - d_hat, -d_hat in [-hi, -lo]
            feedback = feedback.minkowski_sum(Zonotope.from_segment([1.0], -hi, -lo))
        u_bar = u_box.pontryagin_diff(feedback)
        s_box = s_pv.interval_hull()
        if x_bar.lower[1] > x_bar.upper[1]:
            raise ControllerConfigError(
                f"{src}v_max_mps = {mpc.v_max_mps!r}: tightened velocity set on {axis} is empty "
                f"(S spans [{s_box.lower[1]:.4g}, {s_box.upper[1]:.4g}] m/s for W from "
                f"{disturbance.origin}); allowed: v_max_mps > {s_box.upper[1]:.4g} or a smaller W"
            )
        if x_bar.lower[0] > x_bar.upper[0]:
            raise ControllerConfigError(
                f"{src}position bounds on {axis} = [{p_lo[i]}, {p_hi[i]}] m: tightened position "
                f"set is empty (S spans [{s_box.lower[0]:.4g}, {s_box.upper[0]:.4g}] m); "
                "allowed: a wider geofence or a smaller W"
            )
        if u_bar.lower[0] > u_bar.upper[0] or not (u_bar.lower[0] <= 0.0 <= u_bar.upper[0]):
            fb = (-approx.outer.support(k.reshape(-1)), approx.outer.support(-k.reshape(-1)))
            raise ControllerConfigError(
                f"{src}u_max_mps2 = {mpc.u_max_mps2!r}: tightened input set on {axis} is "
                f"[{u_bar.lower[0]:.4g}, {u_bar.upper[0]:.4g}] (ancillary -K e spans "
                f"[{fb[0]:.4g}, {fb[1]:.4g}] m/s^2 over S"
                f"{', plus -d_hat in [-hi, -lo]' if offset_free else ''}, "
                f"W from {disturbance.origin}); "
                "allowed: a tightened set containing 0, i.e. a larger u_max_mps2 or a smaller W"
            )
        axes.append(
            AxisTube(
                axis=axis,
                model=model,
                K=k,
                P=p,
                A_K=a_k,
                sigma_bounds_mps2=(lo, hi),
                W=w,
                mrpi=approx,
                X=x_box,
                X_bar=x_bar,
                U=u_box,
                U_bar=u_bar,
                K_proportional=k_prop,
                ancillary=config.ancillary,
                integral_weight=config.integral_weight if integral else None,
            )
        )
    return TubeDesign(
        axes=(axes[0], axes[1], axes[2]),
        period_s=period_s,
        drag_per_s=(float(drag_per_s[0]), float(drag_per_s[1]), float(drag_per_s[2])),
        disturbance=disturbance,
    )


def _ancillary_lqr(
    config: TubeMpcConfig, a: FloatArray, b: FloatArray, q: FloatArray, axis: str
) -> tuple[FloatArray, FloatArray]:
    """dlqr for the ancillary gain, its failure as a one-line configuration error."""
    try:
        return dlqr(a, b, q, config.ancillary_r_matrix)
    except (np.linalg.LinAlgError, ValueError) as exc:
        name = "ancillary_q" if q.shape == (2, 2) else "ancillary_q / ancillary_integral_weight"
        raise ControllerConfigError(
            f"{config.source}{name} = {q.tolist()}: the ancillary LQR has no stabilizing "
            f"solution on axis {axis} ({exc})"
        ) from None
