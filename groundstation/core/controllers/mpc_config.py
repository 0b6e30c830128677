"""Configurations of the MPC baseline and the Tube-MPC (the paper's values by default).

Both optimize, per world axis and with the per-axis model x = (p, v) of ``core/axis_model.py``,

    J = sum_{i=1}^{Np-1} ||x(k+i|k) - x_d(k+i)||_Q^2 + ||x(k+Np|k) - x_d(k+Np)||_P^2
        + sum_{j=1}^{Nc} ||u(k+j-1|k) - u_d(k+j-1)||_R^2

with inputs after Nc held at the last move, |u| <= u_max and |v| <= v_max. P is the DARE
solution for (A_d, B_d, Q, R) ("dare") or Q ("stage"). u_d is 0 by default (the paper's cost
on u); ``input_reference = "model"`` uses the input that makes the model follow the reference
exactly, ``u_d = a_d + (K_i / m) v_d``, a standard tracking form offered for comparison.

Offset-free option (``disturbance_model = "input"``, off by default): the paper's cost has no
integral action, so a slowly varying disturbance (the paper's 0.5 sin(0.1 t) is almost constant
over a trial) leaves a tracking offset of about sigma / K_p. With the option on, a constant input
disturbance d per axis is estimated from the one-step prediction residual of the model,
``d_meas = B_d^+ (x(k) - A_d x(k-1) - B_d u(k-1))``, filtered ``d_hat += L (d_meas - d_hat)``,
clamped to the sigma bound, and cancelled, ``u = ... - d_hat``: the input-disturbance model of
offset-free MPC (Pannocchia and Rawlings 2003; Maeder and Morari 2007). For the Tube-MPC the tube
is then built for what is left, ``sigma - d_hat in [lo - hi, hi - lo]`` (twice as wide as W, so
the guarantee keeps holding), and U_bar is shrunk by the range of d_hat; that combination is our
construction, not taken from a paper.

Integral ancillary option (``TubeMpcConfig.ancillary = "integral"``, off by default): the paper's
ancillary law is proportional, ``u = u_bar - K e``; the issue allows a documented alternative.
With the option, each axis integrates the position error about the nominal,
``z(k+1) = z(k) + Ts (p(k) - p_bar(k))``, and ``u = u_bar - K_x e - K_z z``, with
``K_aug = [K_x, K_z]`` the LQR gain of the error system augmented with z. The tube is the mRPI
set of that 3-state error system (see ``core/tube.py``). The integrator weight q_z defaults to
the ancillary position weight, ``q_z = Q_anc[0, 0] * (1 s)^-2``: the integral of the position
error over one second costs as much as the position error itself. That rule is a convention
fixed before any campaign was run (the textbook starting point of LQI design), not a value
searched for a figure.

Horizon in time (``MpcConfig.horizon_at``): Np, Nc and the offset-free filter gain are stated
at ``design_rate_hz`` (30 Hz, the paper's rate: Np = 10 is 1/3 s, Nc = 5 moves of 1/30 s). At
another control rate the horizon keeps its time (Np = 40 at 120 Hz) and each of the Nc moves is
held over the periods of one design step (4 at 120 Hz), so the QP keeps 3 Nc variables while the
plan is re-solved every period; the input cost sums R over every period a move is held. The
model, the LQR gains and the tube are computed at the control period itself (Q and R weigh one
period each, so their ratio, and with it the continuous-time design they approximate, does not
change with the rate).

Validation raises :class:`ControllerConfigError` naming ``source`` (file and table), the field,
the value and what is allowed, on one line.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from groundstation.errors import ControllerConfigError

Matrix2 = tuple[tuple[float, float], tuple[float, float]]

TERMINAL_COSTS = ("dare", "stage")
INPUT_REFERENCES = ("zero", "model")
DISTURBANCE_MODELS = ("none", "input")
INITIAL_NOMINAL_MODES = ("propagate", "optimize")
ANCILLARY_LAWS = ("proportional", "integral")

PAPER_Q: Matrix2 = ((3.0, 0.0), (0.0, 1.0))
"""The paper's Q = diag(3, 1) on (position, velocity)."""


def _fail(source: str, name: str, value: Any, allowed: str) -> ControllerConfigError:
    return ControllerConfigError(f"{source}{name} = {value!r}: {allowed}")


def check_psd(source: str, name: str, m: Matrix2, *, definite: bool = False) -> None:
    """Raise unless ``m`` is a symmetric positive semidefinite (or definite) 2x2 matrix."""
    a = np.array(m, dtype=np.float64)
    flat = [float(v) for v in a.reshape(-1)]
    if a.shape != (2, 2) or not np.all(np.isfinite(a)):
        raise _fail(source, name, flat, "must be a finite 2x2 matrix (row-major list of 4)")
    if not np.allclose(a, a.T, rtol=0.0, atol=1e-12 * max(1.0, float(np.max(np.abs(a))))):
        raise _fail(source, name, flat, "must be symmetric")
    low = float(np.min(np.linalg.eigvalsh(a)))
    if definite and low <= 0.0:
        raise _fail(source, name, flat, f"must be positive definite (smallest eigenvalue {low:g})")
    if low < -1e-12 * max(1.0, float(np.max(np.abs(a)))):
        raise _fail(
            source, name, flat, f"must be positive semidefinite (smallest eigenvalue {low:g})"
        )


@dataclass(frozen=True)
class OsqpSettings:
    """OSQP settings used for every solve (names as OSQP 1.x spells them, time in s)."""

    eps_abs: float = 1e-5
    """Absolute tolerance."""
    eps_rel: float = 1e-5
    """Relative tolerance."""
    max_iter: int = 4000
    """Iteration cap per solve; reaching it is a solver failure (fallback)."""
    polishing: bool = False
    """OSQP's own polishing. Off: OSQP 1.x prints a line on stdout at every solve with no active
    constraint whatever ``verbose`` says (osqp issue #785); ``refine_active_set`` does the same
    job without printing."""
    refine_active_set: bool = True
    """After each solve, solve the KKT system on the active set named by OSQP's duals and keep
    the result if it verifies (feasible, multipliers of the right sign): exact small QPs."""
    warm_starting: bool = True
    """Start each solve from the previous solution."""
    rho: float = 0.1
    """Initial ADMM step."""
    adaptive_rho: bool = True
    """Let OSQP adapt rho."""
    time_limit_s: float = 0.0
    """Wall-time cap per solve, s; 0 = none (the iteration cap bounds the time)."""

    def validate(self, source: str) -> None:
        """Raise ControllerConfigError for an invalid setting (``source`` prefixes the field)."""
        for name in ("eps_abs", "eps_rel", "rho"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0.0):
                raise _fail(source, name, v, "must be a finite number > 0")
        if self.max_iter < 1:
            raise _fail(source, "max_iter", self.max_iter, "must be an integer >= 1")
        if not (np.isfinite(self.time_limit_s) and self.time_limit_s >= 0.0):
            raise _fail(source, "time_limit_s", self.time_limit_s, "must be >= 0 (0 = none)")

    def as_osqp_kwargs(self) -> dict[str, Any]:
        """Keyword arguments for ``osqp.OSQP.setup``."""
        kwargs: dict[str, Any] = {
            "eps_abs": self.eps_abs,
            "eps_rel": self.eps_rel,
            "max_iter": self.max_iter,
            "polishing": self.polishing,
            "warm_starting": self.warm_starting,
            "rho": self.rho,
            "adaptive_rho": self.adaptive_rho,
            "verbose": False,
        }
        if self.time_limit_s > 0.0:  # OSQP rejects 0; leaving it out means no limit
            kwargs["time_limit"] = self.time_limit_s
        return kwargs


@dataclass(frozen=True)
class HorizonSteps:
    """The MPC horizon counted in control periods (:meth:`MpcConfig.horizon_at`)."""

    prediction_steps: int
    """Np at this period: predicted states x(k+1..k+Np)."""
    moves: int
    """Free input moves of the QP."""
    block_steps: int
    """Control periods each move is held over (1 at the design rate); inputs after
    ``moves * block_steps`` periods hold the last move."""

    @property
    def input_steps(self) -> int:
        """Control periods covered by the free moves (the input cost's length)."""
        return self.moves * self.block_steps


@dataclass(frozen=True)
class MpcConfig:
    """The MPC problem: horizons, weights, limits, solver. Shared by MPC and Tube-MPC."""

    horizon_np: int = 10
    """Np, prediction horizon in steps of ``1 / design_rate_hz`` (the horizon's time is
    ``Np / design_rate_hz``, kept at every control rate: :meth:`horizon_at`)."""
    control_horizon_nc: int = 5
    """Nc <= Np, free input moves, each one step of ``1 / design_rate_hz`` long (held over the
    control periods of that step); inputs after Nc are held at the last move."""
    design_rate_hz: float = 30.0
    """The control rate the step-counted values (Np, Nc, ``disturbance_filter_gain``) are
    stated at, Hz (the paper's 30 Hz). At that rate they are used as given."""
    q: Matrix2 = PAPER_Q
    """Q, state weight on (p - p_d, v - v_d), symmetric PSD (units 1/m^2, s^2/m^2)."""
    r: float = 0.1
    """R > 0, input weight (s^4/m^2)."""
    u_max_mps2: float = 3.5
    """Input bound |u| <= u_max per axis, m/s^2 (u is the desired acceleration, no gravity)."""
    v_max_mps: float = 2.0
    """State bound |v| <= v_max per axis, m/s."""
    terminal_cost: str = "dare"
    """"dare": P from the discrete algebraic Riccati equation of (A_d, B_d, Q, R); "stage": Q."""
    input_reference: str = "zero"
    """"zero": the paper's ||u||_R; "model": ||u - u_d||_R, u_d = a_d + (K_i/m) v_d."""
    disturbance_model: str = "none"
    """"none": the paper's form; "input": estimate and cancel a constant input disturbance."""
    disturbance_filter_gain: float = 0.05
    """L in (0, 1] of the disturbance estimate's first-order filter per step of
    ``1 / design_rate_hz`` (decay (1 - L) per step; :meth:`filter_gain_at` gives the per-period
    gain with the same decay per second at another rate)."""
    osqp: OsqpSettings = field(default_factory=OsqpSettings)
    """Solver settings."""
    source: str = "MpcConfig: "
    """Prefix naming the file and table these values came from, for messages."""

    def __post_init__(self) -> None:
        s = self.source
        if isinstance(self.horizon_np, bool) or not isinstance(self.horizon_np, int):
            raise _fail(s, "horizon_np", self.horizon_np, "must be an integer >= 1")
        if self.horizon_np < 1:
            raise _fail(s, "horizon_np", self.horizon_np, "must be an integer >= 1")
        if isinstance(self.control_horizon_nc, bool) or not isinstance(
            self.control_horizon_nc, int
        ):
            raise _fail(s, "control_horizon_nc", self.control_horizon_nc, "must be an integer")
        if not 1 <= self.control_horizon_nc <= self.horizon_np:
            raise _fail(
                s,
                "control_horizon_nc",
                self.control_horizon_nc,
                f"must be an integer in [1, horizon_np = {self.horizon_np}]",
            )
        if not (np.isfinite(self.design_rate_hz) and self.design_rate_hz > 0.0):
            raise _fail(s, "design_rate_hz", self.design_rate_hz, "must be a finite number > 0")
        check_psd(s, "q", self.q)
        if not (np.isfinite(self.r) and self.r > 0.0):
            raise _fail(s, "r", self.r, "must be a finite number > 0")
        if not (np.isfinite(self.u_max_mps2) and self.u_max_mps2 > 0.0):
            raise _fail(s, "u_max_mps2", self.u_max_mps2, "must be a finite number > 0")
        if not (self.v_max_mps > 0.0):
            raise _fail(s, "v_max_mps", self.v_max_mps, "must be > 0 (inf = unbounded)")
        if self.terminal_cost not in TERMINAL_COSTS:
            raise _fail(s, "terminal_cost", self.terminal_cost, f"must be one of {TERMINAL_COSTS}")
        if self.input_reference not in INPUT_REFERENCES:
            raise _fail(
                s, "input_reference", self.input_reference, f"must be one of {INPUT_REFERENCES}"
            )
        if self.disturbance_model not in DISTURBANCE_MODELS:
            raise _fail(
                s,
                "disturbance_model",
                self.disturbance_model,
                f"must be one of {DISTURBANCE_MODELS}",
            )
        if not (0.0 < self.disturbance_filter_gain <= 1.0):
            raise _fail(
                s, "disturbance_filter_gain", self.disturbance_filter_gain, "must be in (0, 1]"
            )
        self.osqp.validate(f"{s}osqp.")

    @property
    def horizon_s(self) -> float:
        """The prediction horizon, s: ``Np / design_rate_hz``."""
        return self.horizon_np / self.design_rate_hz

    def horizon_at(self, period_s: float) -> HorizonSteps:
        """Np, Nc and the move block at control period ``period_s`` (the horizon kept in time).

        Np = round(horizon_s / Ts); each move is held over b = round(Ts_design / Ts) >= 1
        periods (move blocking: the QP keeps Nc moves at a faster rate), Nc = min(Nc, Np // b);
        below the design rate b = 1 and the Nc moves span more time (more freedom, not less).
        At ``design_rate_hz`` this is (Np, Nc, 1), today's problem exactly. Raises
        ControllerConfigError (one line) when the horizon is shorter than 2 periods.
        """
        s = self.source
        if not (np.isfinite(period_s) and period_s > 0.0):
            raise _fail(s, "period_s", period_s, "must be a finite number > 0")
        ratio = self.design_rate_hz * period_s  # Ts / Ts_design
        np_ = self.horizon_np if ratio == 1.0 else round(self.horizon_np / ratio)
        if np_ < 2:
            raise _fail(
                s,
                "horizon_np",
                self.horizon_np,
                f"the horizon {self.horizon_s:g} s is {self.horizon_s / period_s:.3g} periods "
                f"of {period_s:g} s; allowed: a horizon of >= 2 control periods (horizon_np >= "
                f"{math.ceil(2.0 * ratio - 1e-9)} at design_rate_hz = {self.design_rate_hz:g})",
            )
        block = max(1, round(1.0 / ratio))
        nc = max(1, min(self.control_horizon_nc, np_ // block))
        return HorizonSteps(prediction_steps=np_, moves=nc, block_steps=block)

    def filter_gain_at(self, period_s: float) -> float:
        """``disturbance_filter_gain`` per control period ``period_s``: the gain L' with
        (1 - L')^(1 / Ts) = (1 - L)^(design_rate_hz), L itself at the design rate."""
        ratio = self.design_rate_hz * period_s
        if ratio == 1.0:
            return self.disturbance_filter_gain
        return float(1.0 - (1.0 - self.disturbance_filter_gain) ** ratio)

    @property
    def q_matrix(self) -> np.ndarray:
        """Q as a 2x2 array."""
        return np.array(self.q, dtype=np.float64)

    @property
    def r_matrix(self) -> np.ndarray:
        """R as a 1x1 array."""
        return np.array([[self.r]], dtype=np.float64)


@dataclass(frozen=True)
class TubeMpcConfig:
    """Tube-MPC: the MPC problem on the nominal model, plus the ancillary law and the tube."""

    mpc: MpcConfig = field(default_factory=MpcConfig)
    """Cost, horizons, limits and solver of the nominal problem."""
    initial_nominal: str = "propagate"
    """"propagate": x_bar(k) = A_d x_bar(k-1) + B_d u_bar(k-1) (x - c_S clipped into X_bar at reset);
    "optimize": x_bar(k) is a decision variable with x(k) - x_bar(k) in S (Mayne et al. 2005),
    imposed on a polygon inside S."""
    ancillary_q: Matrix2 | None = None
    """Q of the LQR that gives the ancillary gain K (None = ``mpc.q``)."""
    ancillary_r: float | None = None
    """R of that LQR (None = ``mpc.r``)."""
    ancillary: str = "proportional"
    """"proportional": the paper's u = u_bar - K (x - x_bar); "integral": u = u_bar - K_x (x -
    x_bar) - K_z z with z(k+1) = z(k) + Ts (p - p_bar), K_aug from the LQR of the error system
    augmented with z (the tube is then that system's mRPI set). "integral" needs
    ``initial_nominal = "propagate"`` (z integrates the error about a nominal state that
    follows the model; "optimize" would re-pick that error every tick)."""
    ancillary_integral_weight: float | None = None
    """q_z > 0, the LQR weight of the integrator state z (1 / (m^2 s^2)) in the integral form
    (None = the ancillary position weight ``ancillary_q[0][0]`` numerically, i.e. q_z = Q_pp /
    (1 s)^2: one second of integrated position error costs as much as that position error)."""
    mrpi_epsilon: float = 1e-5
    """epsilon of the mRPI outer approximation S, infinity norm over (p [m], v [m/s])."""
    mrpi_max_terms: int = 5000
    """Cap on the series terms s of the mRPI approximation."""
    source: str = "TubeMpcConfig: "
    """Prefix naming the file and table these values came from, for messages."""

    def __post_init__(self) -> None:
        s = self.source
        if self.initial_nominal not in INITIAL_NOMINAL_MODES:
            raise _fail(
                s,
                "initial_nominal",
                self.initial_nominal,
                f"must be one of {INITIAL_NOMINAL_MODES}",
            )
        if self.ancillary_q is not None:
            check_psd(s, "ancillary_q", self.ancillary_q)
        if self.ancillary_r is not None and not (
            np.isfinite(self.ancillary_r) and self.ancillary_r > 0.0
        ):
            raise _fail(s, "ancillary_r", self.ancillary_r, "must be a finite number > 0")
        if self.ancillary not in ANCILLARY_LAWS:
            raise _fail(s, "ancillary", self.ancillary, f"must be one of {ANCILLARY_LAWS}")
        w_z = self.ancillary_integral_weight
        if w_z is not None and not (np.isfinite(w_z) and w_z > 0.0):
            raise _fail(s, "ancillary_integral_weight", w_z, "must be a finite number > 0")
        if self.ancillary == "integral":
            if self.initial_nominal != "propagate":
                raise _fail(
                    s,
                    "initial_nominal",
                    self.initial_nominal,
                    'must be "propagate" with ancillary = "integral" (the integrator sums the '
                    "error about a propagated nominal state)",
                )
            if w_z is None and not self.ancillary_q_matrix[0, 0] > 0.0:
                raise _fail(
                    s,
                    "ancillary_integral_weight",
                    None,
                    "defaults to the ancillary position weight, which is 0 here; the "
                    "integrator needs a weight > 0 (set ancillary_integral_weight)",
                )
        if not (np.isfinite(self.mrpi_epsilon) and self.mrpi_epsilon > 0.0):
            raise _fail(s, "mrpi_epsilon", self.mrpi_epsilon, "must be a finite number > 0")
        if self.mrpi_max_terms < 1:
            raise _fail(s, "mrpi_max_terms", self.mrpi_max_terms, "must be an integer >= 1")

    @property
    def ancillary_q_matrix(self) -> np.ndarray:
        """Q of the ancillary LQR as a 2x2 array."""
        return np.array(self.ancillary_q if self.ancillary_q is not None else self.mpc.q, float)

    @property
    def ancillary_r_matrix(self) -> np.ndarray:
        """R of the ancillary LQR as a 1x1 array."""
        return np.array([[self.ancillary_r if self.ancillary_r is not None else self.mpc.r]])

    @property
    def integral_weight(self) -> float:
        """q_z of the integral form, 1 / (m^2 s^2): the configured value or the position weight."""
        w_z = self.ancillary_integral_weight
        return float(w_z) if w_z is not None else float(self.ancillary_q_matrix[0, 0])

    @property
    def ancillary_state_weight(self) -> np.ndarray:
        """Q of the ancillary LQR over the error state: Q_anc (2x2), or blkdiag(Q_anc, q_z)
        (3x3) over (p - p_bar, v - v_bar, z) in the integral form."""
        q = self.ancillary_q_matrix
        if self.ancillary != "integral":
            return q
        out = np.zeros((3, 3))
        out[:2, :2] = q
        out[2, 2] = self.integral_weight
        return out
