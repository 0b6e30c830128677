"""The QP behind MPC and Tube-MPC: condensed over the horizon, all three axes in one OSQP problem.

Per axis a, with stacked predictions ``X_a = Phi x0_a + Gamma u_a`` (rows i = 1..Np of (p, v),
``u_a`` the Nc moves, move j applied over the b periods jb..jb+b-1 (move blocking; b = 1 at
the design rate), inputs after Nc b periods held at the last move), the cost
``(X_a - Xd_a)' Qbar (X_a - Xd_a) + (M u_a - ud_a)' Rbar (M u_a - ud_a)`` (M (Nc b, Nc) the
blocking map, ud_a the input reference of each of those periods) is a QP in ``u_a``
(initial state fixed) or in ``(x0_a, u_a)`` (initial nominal state free, Tube-MPC "optimize").
The axes are independent, so the Hessian is block diagonal; one OSQP problem holds all three
(one call per tick costs less than three). Everything that depends only on the configuration
(P, A, the maps from x0, Xd, ud to q, l, u) is built once; a tick forms q, l, u with three
small matrix products, updates them, solves warm-started and checks the status.
OSQP's form: ``min 1/2 z' P z + q' z  s.t.  l <= A z <= u``; here P = 2H and the reported cost
adds back the constant, so it is the paper's J.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import osqp
import scipy.sparse as sp
from scipy.linalg import block_diag, qr

from groundstation.core.axis_model import DiscreteAxisModel
from groundstation.core.controllers.mpc_config import OsqpSettings
from groundstation.core.sets import Box, HPolytope
from groundstation.core.signals import FloatArray

_SOLVED = osqp.SolverStatus.OSQP_SOLVED
_REFINE_ROUNDS = 20
"""Active-set corrections tried after the first KKT solve before giving up refinement."""


@dataclass(frozen=True)
class QpResult:
    """One OSQP solve."""

    ok: bool
    """True iff OSQP reports "solved"."""
    status: str
    """OSQP's status text ("solved", "primal infeasible", ...) or "error: ..." if it raised."""
    z: FloatArray | None
    """Primal solution (n,), None unless ``ok``."""
    objective: float
    """OSQP's ``1/2 z' P z + q' z`` (nan unless ``ok``)."""
    iterations: int
    """ADMM iterations."""
    solve_time_s: float
    """OSQP's run time for this call (update + solve + polish), s."""
    refined: bool = False
    """True if the active-set refinement replaced OSQP's iterate by the exact KKT solution."""


class OsqpProblem:
    """``min 1/2 z'Pz + q'z s.t. l <= Az <= u`` set up once; each solve updates q, l, u only."""

    def __init__(
        self,
        p: sp.csc_matrix,
        a: sp.csc_matrix,
        q: FloatArray,
        lower: FloatArray,
        upper: FloatArray,
        settings: OsqpSettings,
    ) -> None:
        self.n = int(p.shape[0])
        self.m = int(a.shape[0])
        self._solver = osqp.OSQP()
        self._settings = settings
        self._solver.setup(
            sp.triu(p, format="csc"), q, a, lower, upper, **settings.as_osqp_kwargs()
        )
        self._p_dense = np.asarray(p.todense(), dtype=np.float64)
        self._a_dense = np.asarray(a.todense(), dtype=np.float64)
        # Most ticks have no active constraint: then the optimum is -P^-1 q, one product.
        try:
            self._p_inv: FloatArray | None = np.asarray(
                np.linalg.inv(self._p_dense), dtype=np.float64
            )
        except np.linalg.LinAlgError:
            self._p_inv = None

    def solve(self, q: FloatArray, lower: FloatArray, upper: FloatArray) -> QpResult:
        """Update the vectors and solve; never raises (a failure is a result with ok False)."""
        try:
            self._solver.update(q=q, l=lower, u=upper)
            res = self._solver.solve(raise_error=False)
        except (ValueError, RuntimeError, osqp.OSQPException) as exc:
            return QpResult(False, f"error: {exc}", None, float("nan"), 0, 0.0)
        info = res.info
        ok = info.status_val == _SOLVED and res.x is not None and bool(np.isfinite(res.x).all())
        z = np.array(res.x, dtype=np.float64) if ok else None
        objective = float(info.obj_val) if ok else float("nan")
        refined = False
        if ok and z is not None and self._settings.refine_active_set:
            z_ref = self._refine(z, np.asarray(res.y, dtype=np.float64), q, lower, upper)
            if z_ref is not None:
                z = z_ref
                objective = float(0.5 * z @ self._p_dense @ z + q @ z)
                refined = True
        return QpResult(
            ok=ok,
            status=str(info.status),
            z=z,
            objective=objective,
            iterations=int(info.iter),
            solve_time_s=float(info.run_time),
            refined=refined,
        )

    def _refine(
        self, z: FloatArray, y: FloatArray, q: FloatArray, lower: FloatArray, upper: FloatArray
    ) -> FloatArray | None:
        """Exact solution on the active set OSQP's duals name, or None if it does not verify.

        OSQP's own polishing does the same but prints a line on stdout at every solve without an
        active constraint, whatever ``verbose`` says (osqp issue #785), so it is done here: the
        rows with y > 0 (upper bound active) or y < 0 (lower) become equalities and the KKT
        system ``[[P, A_a'], [A_a, 0]] [z; lam] = [-q; b_a]`` is solved. A few primal-dual
        active-set corrections follow (add violated rows, drop rows whose multiplier has the
        wrong sign) for degenerate cases; the result is kept only if it is feasible and its
        multipliers have the signs of an optimum, i.e. it is a certified optimum.
        """
        scale = max(1.0, float(np.abs(y).max()) if y.size else 1.0)
        thr = 1e-7 * scale
        up = y > thr
        lo = y < -thr
        n = self.n
        if self._p_inv is not None and not (up.any() or lo.any()):
            z_free = -(self._p_inv @ q)
            tol = 1e-9 * (1.0 + float(np.abs(z_free).max()))
            az = self._a_dense @ z_free
            if (az <= upper + tol).all() and (az >= lower - tol).all():
                return z_free
        for _ in range(_REFINE_ROUNDS):
            act = up | lo
            if act.any():
                # Dependent active rows (a velocity bound met at several steps under a held
                # input, say) make the KKT matrix singular: keep an independent subset, the
                # others get zero multipliers (still a KKT point if the signs come out right).
                idx = np.flatnonzero(act)
                _, r_fac, piv = qr(self._a_dense[idx].T, mode="economic", pivoting=True)
                diag = np.abs(np.diag(r_fac))
                rank = int(np.sum(diag > 1e-10 * max(1.0, float(diag[0]))))
                keep = np.zeros(self.m, dtype=bool)
                keep[idx[piv[:rank]]] = True
                act_solve = keep
            else:
                act_solve = act
            a_act = self._a_dense[act_solve]
            b_act = np.where(up, upper, lower)[act_solve]
            k = int(a_act.shape[0])
            kkt = np.zeros((n + k, n + k))
            kkt[:n, :n] = self._p_dense
            kkt[:n, n:] = a_act.T
            kkt[n:, :n] = a_act
            try:
                sol = np.linalg.solve(kkt, np.concatenate([-q, b_act]))
            except np.linalg.LinAlgError:
                return None
            z_new, lam = sol[:n], sol[n:]
            if not np.isfinite(z_new).all():
                return None
            tol = 1e-9 * (1.0 + float(np.max(np.abs(z_new))))
            az = self._a_dense @ z_new
            over = (az > upper + tol) & ~act_solve
            under = (az < lower - tol) & ~act_solve
            lam_full = np.zeros(self.m)
            lam_full[act_solve] = lam
            wrong = (up & (lam_full < -tol * scale)) | (lo & (lam_full > tol * scale))
            if not (over.any() or under.any() or wrong.any()):
                return z_new
            up = (up & ~wrong) | over
            lo = (lo & ~wrong) | under
        return None

    def warm_start(self, z: FloatArray) -> None:
        """Seed the next solve's primal iterate."""
        if self._settings.warm_starting:
            self._solver.warm_start(x=z)


@dataclass(frozen=True)
class AxisPrediction:
    """``X = Phi x0 + Gamma u`` over i = 1..Np for one axis, inputs blocked after Nc."""

    phi: FloatArray
    """(2 Np, 2): rows 2(i-1), 2(i-1)+1 are A^i."""
    gamma: FloatArray
    """(2 Np, Nc): effect of the moves, move Nc-1 held to the end of the horizon."""


def axis_prediction(
    model: DiscreteAxisModel, np_: int, nc: int, block_steps: int = 1
) -> AxisPrediction:
    """Build Phi and Gamma for one axis: the input of period j is move min(j // b, Nc - 1),
    b = ``block_steps`` (b = 1: input j < Nc is move j, later inputs repeat move Nc-1)."""
    a, b = model.A, model.B.reshape(2)
    phi = np.zeros((2 * np_, 2))
    gamma = np.zeros((2 * np_, nc))
    powers = [np.eye(2)]
    for _ in range(np_):
        powers.append(a @ powers[-1])
    for i in range(1, np_ + 1):
        phi[2 * (i - 1) : 2 * i] = powers[i]
        for j in range(i):  # input applied at step j reaches x_i through A^(i-1-j) B
            move = min(j // block_steps, nc - 1)
            gamma[2 * (i - 1) : 2 * i, move] += powers[i - 1 - j] @ b
    return AxisPrediction(phi=phi, gamma=gamma)


@dataclass(frozen=True)
class AxisQpData:
    """What the condensed QP needs of one axis."""

    model: DiscreteAxisModel
    """A_d, B_d."""
    terminal_weight: FloatArray
    """Weight (2, 2) on the last predicted state (P of the DARE or Q)."""
    state_bounds: Box
    """Bounds (2,) on (p, v) at i = 1..Np (infinite sides add no rows)."""
    input_bounds: Box
    """Bounds (1,) on every move."""
    initial_set: HPolytope | None
    """If given, x0 is free with ``F (x_meas - x0) <= g`` (Tube-MPC "optimize"); else fixed."""


@dataclass(frozen=True)
class TrackingSolution:
    """The condensed QP's answer, per axis."""

    result: QpResult
    """Solver outcome."""
    moves: FloatArray
    """(3, Nc) input moves (clipped into the input bounds), m/s^2."""
    x0: FloatArray
    """(3, 2) initial (nominal) state used: the given one, or the optimized one."""
    cost: float
    """The paper's J summed over axes (nan if not ok)."""


class CondensedTrackingQp:
    """Three axes, one OSQP problem. See the module docstring for the formulation."""

    def __init__(
        self,
        axes: tuple[AxisQpData, AxisQpData, AxisQpData],
        np_: int,
        nc: int,
        q: FloatArray,
        r: float,
        settings: OsqpSettings,
        block_steps: int = 1,
    ) -> None:
        self.np_ = np_
        self.nc = nc
        self.block_steps = block_steps
        """Periods each move is held over (move blocking)."""
        n_in = nc * block_steps
        self.input_steps = n_in
        """Periods of the input cost, Nc b: the columns of the input reference ud."""
        # blocking map M: the input of period i is move i // b
        m_map = np.zeros((n_in, nc))
        m_map[np.arange(n_in), np.arange(n_in) // block_steps] = 1.0
        self.free_x0 = axes[0].initial_set is not None
        if any((ax.initial_set is not None) != self.free_x0 for ax in axes):
            raise ValueError("either all axes or none have a free initial state")
        self.predictions = tuple(axis_prediction(ax.model, np_, nc, block_steps) for ax in axes)
        nv = nc + (2 if self.free_x0 else 0)
        self._nv = nv

        h_blocks, fx, fd, fu = [], [], [], []
        c_x, c_d = [], []
        a_rows, l0, u0, lx = [], [], [], []
        self._qbar = []
        for ax, pred in zip(axes, self.predictions, strict=True):
            qbar = block_diag(*([q] * (np_ - 1) + [ax.terminal_weight]))
            rbar = r * np.eye(n_in)
            r_moves = m_map.T @ rbar @ m_map  # b R on each move's diagonal
            self._qbar.append(qbar)
            # Decision vector per axis: [x0 (2) if free] + moves (Nc); X = E z (+ Phi x0 if fixed).
            e = np.hstack([pred.phi, pred.gamma]) if self.free_x0 else pred.gamma
            r_full = block_diag(np.zeros((2, 2)), r_moves) if self.free_x0 else r_moves
            sel_u = np.hstack([np.zeros((nc, 2)), np.eye(nc)]) if self.free_x0 else np.eye(nc)
            sel_u = m_map @ sel_u  # decision vector -> the input of each period
            h_blocks.append(e.T @ qbar @ e + r_full)
            # f = E' Qbar (Phi x0 - Xd) - S_u' Rbar ud   (the Phi x0 term only if x0 is fixed)
            fx.append(e.T @ qbar @ pred.phi if not self.free_x0 else np.zeros((nv, 2)))
            fd.append(-e.T @ qbar)
            fu.append(-sel_u.T @ rbar)
            c_x.append(pred.phi if not self.free_x0 else np.zeros_like(pred.phi))
            c_d.append(np.eye(2 * np_))

            rows, lo, hi, gx = [], [], [], []
            sb = ax.state_bounds
            for i in range(np_):
                for comp in range(2):
                    if not (np.isfinite(sb.lower[comp]) or np.isfinite(sb.upper[comp])):
                        continue
                    k = 2 * i + comp
                    rows.append(e[k])
                    lo.append(sb.lower[comp])
                    hi.append(sb.upper[comp])
                    # Fixed x0: the row is Gamma_k u in [lo - Phi_k x0, hi - Phi_k x0].
                    gx.append(-pred.phi[k] if not self.free_x0 else np.zeros(2))
            for j in range(nc):
                row = np.zeros(nv)
                row[(2 if self.free_x0 else 0) + j] = 1.0
                rows.append(row)
                lo.append(ax.input_bounds.lower[0])
                hi.append(ax.input_bounds.upper[0])
                gx.append(np.zeros(2))
            if ax.initial_set is not None:
                # F (x - x0) <= g  <=>  F x0 >= F x - g: lower side moves with the measurement.
                for f_row, g_val in zip(ax.initial_set.F, ax.initial_set.g, strict=True):
                    row = np.zeros(nv)
                    row[:2] = f_row
                    rows.append(row)
                    lo.append(-g_val)
                    hi.append(np.inf)
                    gx.append(f_row)
            a_rows.append(np.array(rows))
            l0.append(np.array(lo))
            u0.append(np.array(hi))
            lx.append(np.array(gx))

        # q = 2 [Fx Fd Fu] [x0; xd; ud]: one product per tick.
        self._f_all = 2.0 * np.hstack([block_diag(*fx), block_diag(*fd), block_diag(*fu)])
        self._cx = block_diag(*c_x)
        self._phi_all = block_diag(*[pr.phi for pr in self.predictions])
        self._gamma_all = block_diag(*[pr.gamma for pr in self.predictions])
        self._qbar_all = block_diag(*self._qbar)
        self._r = float(r)
        self._l0 = np.concatenate(l0)
        self._u0 = np.concatenate(u0)
        self._lx = block_diag(*lx)
        self._u_is_offset = not self.free_x0
        self._in_lo = np.array([ax.input_bounds.lower[0] for ax in axes])
        self._in_hi = np.array([ax.input_bounds.upper[0] for ax in axes])
        h = block_diag(*h_blocks)
        self._h = 0.5 * (h + h.T)
        a_mat = block_diag(*a_rows)
        self.n_variables = 3 * nv
        self.n_constraints = int(a_mat.shape[0])
        q0 = np.zeros(self.n_variables)
        lo_init, hi_init = self._bounds(np.zeros(6))
        self._problem = OsqpProblem(
            sp.csc_matrix(2.0 * self._h), sp.csc_matrix(a_mat), q0, lo_init, hi_init, settings
        )
        self._a_dense = a_mat

    def _bounds(self, x0_all: FloatArray) -> tuple[FloatArray, FloatArray]:
        shift = self._lx @ x0_all
        if self._u_is_offset:
            return self._l0 + shift, self._u0 + shift
        return self._l0 + shift, self._u0

    def vectors(
        self, x0: FloatArray, xd: FloatArray, ud: FloatArray
    ) -> tuple[FloatArray, FloatArray, FloatArray, float]:
        """(q, l, u, constant) for initial/measured states x0 (3, 2), references xd (3, 2 Np)
        (rows i = 1..Np of (p, v) interleaved) and input references ud (3, Nc b), one per
        period of the moves."""
        x0_all = x0.reshape(6)
        xd_all = xd.reshape(-1)
        ud_all = ud.reshape(-1)
        q = self._f_all @ np.concatenate([x0_all, xd_all, ud_all])
        lo, hi = self._bounds(x0_all)
        dev = self._cx @ x0_all - xd_all
        const = float(dev @ self._qbar_all @ dev + self._r * (ud_all @ ud_all))
        return q, lo, hi, const

    def solve(self, x0: FloatArray, xd: FloatArray, ud: FloatArray) -> TrackingSolution:
        """Solve for states x0 (3, 2) (measured or nominal), references xd (3, 2 Np), ud
        (3, Nc b)."""
        q, lo, hi, const = self.vectors(x0, xd, ud)
        res = self._problem.solve(q, lo, hi)
        if not res.ok or res.z is None:
            return TrackingSolution(res, np.zeros((3, self.nc)), x0.copy(), float("nan"))
        z = res.z.reshape(3, self._nv)
        if self.free_x0:
            x0_used = z[:, :2].copy()
            moves = z[:, 2:].copy()
        else:
            x0_used = x0.copy()
            moves = z.copy()
        # OSQP meets the bounds to its tolerance only; the applied moves meet them exactly.
        moves = np.clip(moves, self._in_lo[:, None], self._in_hi[:, None])
        return TrackingSolution(res, moves, x0_used, res.objective + const)

    def predict(self, x0: FloatArray, moves: FloatArray) -> FloatArray:
        """Predicted states (3, Np + 1, 2): row 0 is x0, rows 1..Np from the model."""
        out = np.empty((3, self.np_ + 1, 2))
        out[:, 0] = x0
        pred = self._phi_all @ x0.reshape(6) + self._gamma_all @ moves.reshape(-1)
        out[:, 1:] = pred.reshape(3, self.np_, 2)
        return out

    def warm_start(self, z: FloatArray) -> None:
        """Seed the next solve with a full decision vector."""
        self._problem.warm_start(z)

    @property
    def hessian(self) -> FloatArray:
        """H (n, n) of the cost z'Hz + 2 f'z (for tests against other solvers)."""
        return self._h.copy()

    @property
    def constraint_matrix(self) -> FloatArray:
        """A (m, n) of l <= A z <= u (for tests against other solvers)."""
        return self._a_dense.copy()
