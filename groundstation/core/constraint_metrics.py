"""State-constraint violations of a flown trajectory, and the disturbance the design model saw.

The state constraint is the MPCs' X: a position box (world ENU, m: the geofence cut by the
mission's keep-out walls) and ``|v_i| <= v_max`` per world axis (m/s). Samples are the true
states at the control ticks (the instants at which the discrete-time guarantee of the tube is
stated); what happens between two ticks is not seen here.

- a *violation* is one excursion: a maximal run of consecutive samples outside X (so a vehicle
  that scrapes a wall for half a second counts once, not fifteen times);
- *max depth* is the largest distance outside the position box over the run, m (the
  infinity norm over axes of ``max(lo - p, p - hi, 0)``);
- *time outside* is the sum, over samples outside X, of the time to the next sample, s;
- the velocity part is reported beside it (samples over v_max, the largest excess, m/s).

``effective_sigma`` gives, per axis and tick, the acceleration disturbance that explains the
true state's step under the design model ``x+ = A_d x + B_d (u + sigma)``: the least-squares
``sigma = B_d^+ (x(k+1) - A_d x(k) - B_d u(k))`` and the part of the step no sigma explains.
The tube's guarantee needs that step inside ``W = B_d [sigma_lo, sigma_hi]``; a model mismatch
(attitude loop, thrust lag, estimation error) shows up here as sigma beyond the bound or as a
residual off W's segment.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from groundstation.core.signals import FloatArray


@dataclass(frozen=True)
class ConstraintViolations:
    """Violations of X over one run (see the module docstring for the definitions)."""

    samples: int
    """Samples checked."""
    violations: int
    """Excursions out of X (position box or velocity bound)."""
    samples_outside: int
    """Samples outside X."""
    max_depth_m: float
    """Largest distance outside the position box, m (0 if never outside)."""
    time_outside_s: float
    """Time spent outside X, s."""
    position_samples_outside: int
    """Samples outside the position box."""
    velocity_samples_outside: int
    """Samples with some |v_i| > v_max."""
    max_speed_excess_mps: float
    """Largest max_i |v_i| - v_max, m/s (0 if never over)."""

    def as_json(self) -> dict[str, float]:
        """The figures by name."""
        return {
            "samples": float(self.samples),
            "violations": float(self.violations),
            "samples_outside": float(self.samples_outside),
            "max_depth_m": self.max_depth_m,
            "time_outside_s": self.time_outside_s,
            "position_samples_outside": float(self.position_samples_outside),
            "velocity_samples_outside": float(self.velocity_samples_outside),
            "max_speed_excess_mps": self.max_speed_excess_mps,
        }


def box_depth_m(p_world_m: FloatArray, lower_m: FloatArray, upper_m: FloatArray) -> FloatArray:
    """(N,) distance outside the box per sample (infinity norm over axes), 0 inside, m."""
    p = np.asarray(p_world_m, dtype=np.float64).reshape(-1, 3)
    over = np.maximum(np.maximum(lower_m - p, p - upper_m), 0.0)
    return np.asarray(np.max(over, axis=1), dtype=np.float64)


def count_violations(
    t_s: FloatArray,
    p_world_m: FloatArray,
    v_world_mps: FloatArray,
    lower_m: FloatArray,
    upper_m: FloatArray,
    v_max_mps: float,
) -> ConstraintViolations:
    """Violations of X = box x {|v_i| <= v_max} by samples at times ``t_s`` (N,), increasing.

    ``p_world_m``, ``v_world_mps`` are (N, 3); the last sample's duration is the median period.
    A sample exactly on the boundary is inside.
    """
    t = np.asarray(t_s, dtype=np.float64).reshape(-1)
    n = t.shape[0]
    if n == 0:
        return ConstraintViolations(0, 0, 0, 0.0, 0.0, 0, 0, 0.0)
    lo = np.asarray(lower_m, dtype=np.float64).reshape(3)
    hi = np.asarray(upper_m, dtype=np.float64).reshape(3)
    depth = box_depth_m(p_world_m, lo, hi)
    speed_excess = np.max(np.abs(np.asarray(v_world_mps, dtype=np.float64).reshape(-1, 3)), axis=1)
    speed_excess = speed_excess - v_max_mps
    pos_out = depth > 0.0
    vel_out = speed_excess > 0.0
    out = pos_out | vel_out
    dt = np.diff(t)
    period = float(np.median(dt)) if dt.size else 0.0
    durations = np.append(dt, period)
    entries = int(np.count_nonzero(out[1:] & ~out[:-1])) + int(out[0])
    return ConstraintViolations(
        samples=n,
        violations=entries,
        samples_outside=int(np.count_nonzero(out)),
        max_depth_m=float(np.max(depth)),
        time_outside_s=float(np.sum(durations[out])),
        position_samples_outside=int(np.count_nonzero(pos_out)),
        velocity_samples_outside=int(np.count_nonzero(vel_out)),
        max_speed_excess_mps=float(max(0.0, float(np.max(speed_excess)))),
    )


@dataclass(frozen=True)
class EffectiveDisturbance:
    """The disturbance the design model needs to explain a trajectory, per world axis."""

    sigma_min_mps2: FloatArray
    """(3,) smallest least-squares sigma over the ticks, m/s^2."""
    sigma_max_mps2: FloatArray
    """(3,) largest, m/s^2."""
    outside_share: float
    """Share of ticks on which some axis' sigma left [sigma_lo, sigma_hi]."""
    max_residual: FloatArray
    """(3,) largest part of a step off W's direction B_d (2-norm over (p [m], v [m/s]))."""


def effective_sigma(
    a_d: FloatArray,
    b_d: FloatArray,
    x_world: FloatArray,
    u_world_mps2: FloatArray,
    sigma_lower_mps2: FloatArray,
    sigma_upper_mps2: FloatArray,
) -> EffectiveDisturbance:
    """Per-axis sigma that explains ``x(k+1)`` from ``x(k)``, ``u(k)`` under the design model.

    ``a_d`` (3, 2, 2), ``b_d`` (3, 2) per axis; ``x_world`` (N, 3, 2) true (p, v) per axis at
    consecutive control ticks; ``u_world_mps2`` (N, 3) the input applied from each tick.
    """
    x = np.asarray(x_world, dtype=np.float64)
    u = np.asarray(u_world_mps2, dtype=np.float64)
    if x.shape[0] < 2:
        z = np.zeros(3)
        return EffectiveDisturbance(z, z.copy(), 0.0, z.copy())
    pred = np.einsum("aij,naj->nai", a_d, x[:-1]) + b_d[None] * u[:-1, :, None]
    step = x[1:] - pred  # (N-1, 3, 2): B_d sigma + what the model cannot explain
    bb = np.sum(b_d * b_d, axis=1)  # (3,)
    sigma = np.sum(step * b_d[None], axis=2) / bb[None]
    resid = step - sigma[:, :, None] * b_d[None]
    lo = np.asarray(sigma_lower_mps2, dtype=np.float64).reshape(3)
    hi = np.asarray(sigma_upper_mps2, dtype=np.float64).reshape(3)
    outside = np.any((sigma < lo) | (sigma > hi), axis=1)
    return EffectiveDisturbance(
        sigma_min_mps2=np.min(sigma, axis=0),
        sigma_max_mps2=np.max(sigma, axis=0),
        outside_share=float(np.mean(outside)),
        max_residual=np.max(np.linalg.norm(resid, axis=2), axis=0),
    )
