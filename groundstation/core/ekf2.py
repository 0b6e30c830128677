"""EKF2 with external vision as the only aiding source, as the mock PX4 and the fast sim's
``px4`` baseline play it: when vision is fused, when the estimate has converged, and the
position/velocity estimate PX4's own controllers and telemetry use (after PX4 v1.15
``src/modules/ekf2/``).

* **Fusion start** (``EKF2/ev_control.cpp``): no vision is fused until ``ekf2_fusion_delay_s``
  after boot (EKF2 first aligns tilt and heading; PX4 v1.15.2 SIH, vision only: 28-40 s
  measured); the first fused sample resets the position to vision ("reset position to external
  vision"). Fusion stops ``ev_timeout_s`` after the last sample.
* **Convergence** (``EstimatorChecks``' pre-flight innovation checks): arming is refused with
  "Preflight Fail: horizontal position unstable" until vision has been fused for
  ``ev_alignment_s`` without a gap.
* **Estimate**: propagated with the airframe's true acceleration plus white accelerometer noise
  and a residual bias (the IMU; EKF2_ACC_NOISE is what the filter assumes of it), corrected by
  each vision sample at the time EKF2 takes it to have been measured: EKF2_EV_DELAY (ms) before
  it arrived. The correction is the steady-state Kalman gain of a constant-velocity filter
  (alpha-beta, Kalata's tracking index lambda = sigma_a T^2 / sigma_p) with the vision noise
  sigma_p = EKF2_EVP_NOISE, or max(EKF2_EVP_NOISE, the message's standard deviation) when the
  message carries a covariance and EKF2_EV_NOISE_MD = 0; a vision velocity (EKF2_EV_CTRL bit 2)
  is fused likewise with EKF2_EVV_NOISE. So a large noise floor makes the estimate follow vision
  slowly and wander with the IMU, a delay makes it lag, as on PX4.

Simplified (stated): one filter per axis, no attitude or bias states, no height/EV-yaw modes.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from groundstation.core.rotations import Vec3


@dataclass(frozen=True)
class VisionSample:
    """One external-vision sample as EKF2 gets it."""

    t_arrival_s: float
    """When it arrived, s (the driver's clock)."""
    p_world_m: Vec3
    """Position, lab world ENU, m."""
    v_world_mps: Vec3 | None
    """Velocity, world ENU, m/s, if the message gave a finite one."""
    position_std_m: float | None
    """Standard deviation the message's covariance gives the position (largest axis), m."""
    velocity_std_mps: float | None
    """Likewise for the velocity, m/s."""


@dataclass(frozen=True)
class Ekf2Noise:
    """The EKF2 parameters the estimate reads."""

    ev_delay_s: float
    """EKF2_EV_DELAY / 1000, s."""
    evp_noise_m: float
    """EKF2_EVP_NOISE, m."""
    evv_noise_mps: float
    """EKF2_EVV_NOISE, m/s."""
    noise_from_message: bool
    """EKF2_EV_NOISE_MD == 0: the message's covariance, floored by the parameters."""
    acc_noise_mps2: float
    """EKF2_ACC_NOISE, m/s^2."""
    fuse_velocity: bool
    """EKF2_EV_CTRL bit 2 (velocity)."""


def alpha_beta_gains(sigma_a: float, sigma_p: float, period_s: float) -> tuple[float, float]:
    """Steady-state gains (alpha, beta) of a constant-velocity Kalman filter with white
    acceleration noise ``sigma_a`` and position noise ``sigma_p`` sampled every ``period_s``
    (Kalata 1984): lambda = sigma_a T^2 / sigma_p, r = (4 + lambda - sqrt(8 lambda + lambda^2)) / 4,
    alpha = 1 - r^2, beta = 2 (2 - alpha) - 4 sqrt(1 - alpha)."""
    lam = sigma_a * period_s * period_s / max(sigma_p, 1e-9)
    r = (4.0 + lam - math.sqrt(8.0 * lam + lam * lam)) / 4.0
    alpha = 1.0 - r * r
    beta = 2.0 * (2.0 - alpha) - 4.0 * math.sqrt(max(0.0, 1.0 - alpha))
    return alpha, max(0.0, beta)


def random_walk_gain(sigma_a: float, sigma_v: float, period_s: float) -> float:
    """Steady-state Kalman gain of a random-walk state (the velocity driven by white
    acceleration ``sigma_a``) measured with noise ``sigma_v`` every ``period_s``:
    k = (-lambda^2 + sqrt(lambda^4 + 4 lambda^2)) / 2 with lambda = sigma_a T / sigma_v."""
    lam = sigma_a * period_s / max(sigma_v, 1e-9)
    lam2 = lam * lam
    return (-lam2 + math.sqrt(lam2 * lam2 + 4.0 * lam2)) / 2.0


class Ekf2Vision:
    """Fusion state and estimate; time is an argument (the driver's clock)."""

    def __init__(
        self,
        t_boot_s: float,
        fusion_delay_s: float,
        alignment_s: float,
        timeout_s: float,
        imu_noise_mps2: float,
        imu_bias_mps2: Vec3,
        seed: int,
    ) -> None:
        self._t_fusion_allowed = t_boot_s + fusion_delay_s
        self._alignment_s = alignment_s
        self._timeout_s = timeout_s
        self._imu_noise = imu_noise_mps2
        self._bias = np.asarray(imu_bias_mps2, dtype=float)
        self._rng = np.random.default_rng(seed + 7_070)
        self._last_t: float | None = None
        self._run_start_t = 0.0
        self._last_sample_t: float | None = None
        self._p = np.zeros(3)
        self._v = np.zeros(3)
        self._t = t_boot_s
        self._history: deque[tuple[float, np.ndarray, np.ndarray]] = deque(maxlen=400)

    @property
    def fusion_allowed_t_s(self) -> float:
        """When EKF2 will first fuse vision, s (the driver's clock)."""
        return self._t_fusion_allowed

    def fused(self, t_s: float) -> bool:
        """Vision is being fused at ``t_s``."""
        return self._last_t is not None and t_s - self._last_t <= self._timeout_s

    def converged(self, t_s: float) -> bool:
        """Fused without a gap for ``alignment_s`` (EKF2's pre-flight checks pass)."""
        return self.fused(t_s) and t_s - self._run_start_t >= self._alignment_s

    @property
    def last_fused_t_s(self) -> float | None:
        """When the last sample was fused, s."""
        return self._last_t

    def estimate(self) -> tuple[Vec3, Vec3]:
        """(position world ENU m, velocity world ENU m/s) now."""
        p, v = self._p, self._v
        return (float(p[0]), float(p[1]), float(p[2])), (float(v[0]), float(v[1]), float(v[2]))

    def predict(self, t_s: float, a_true_world_mps2: Vec3) -> None:
        """Propagate to ``t_s`` with the IMU (true specific acceleration + noise + bias)."""
        dt = t_s - self._t
        if dt <= 0.0:
            return
        self._t = t_s
        a = np.asarray(a_true_world_mps2, dtype=float) + self._bias
        if self._imu_noise > 0.0:
            a = a + self._imu_noise * self._rng.standard_normal(3)
        self._p = self._p + self._v * dt + 0.5 * a * dt * dt
        self._v = self._v + a * dt
        self._history.append((t_s, self._p.copy(), self._v.copy()))

    def _at(self, t_s: float) -> tuple[np.ndarray, np.ndarray]:
        """The estimate as it was at ``t_s`` (the newest stored at or before it)."""
        for t, p, v in reversed(self._history):
            if t <= t_s:
                return p, v
        if self._history:
            return self._history[0][1], self._history[0][2]
        return self._p, self._v

    def fuse(self, sample: VisionSample, noise: Ekf2Noise, v_true_world_mps: Vec3) -> str:
        """Take one vision sample; returns "fused", "started" (fusion (re)started: the position
        reset to vision) or "waiting" (before ``fusion_delay_s`` after boot)."""
        t = sample.t_arrival_s
        if t < self._t_fusion_allowed:
            return "waiting"
        z = np.asarray(sample.p_world_m, dtype=float)
        if not self.fused(t):
            # EKF2 resets its position to vision when EV fusion starts; velocity comes from the
            # IMU-aided filter, which has kept it (taken as the true one here).
            self._p = z.copy()
            self._v = np.asarray(v_true_world_mps, dtype=float)
            self._history.clear()
            self._history.append((t, self._p.copy(), self._v.copy()))
            self._run_start_t = t
            self._last_t = t
            self._last_sample_t = t
            return "started"
        period = min(0.5, max(1e-3, t - (self._last_sample_t or t)))
        self._last_sample_t = t
        sigma_p = noise.evp_noise_m
        if noise.noise_from_message and sample.position_std_m is not None:
            sigma_p = max(sigma_p, sample.position_std_m)
        alpha, beta = alpha_beta_gains(noise.acc_noise_mps2, sigma_p, period)
        t_meas = t - noise.ev_delay_s
        p_then, v_then = self._at(t_meas)
        innovation = z - p_then
        dp = alpha * innovation
        dv = (beta / period) * innovation
        if noise.fuse_velocity and sample.v_world_mps is not None:
            sigma_v = noise.evv_noise_mps
            if noise.noise_from_message and sample.velocity_std_mps is not None:
                sigma_v = max(sigma_v, sample.velocity_std_mps)
            k_v = random_walk_gain(noise.acc_noise_mps2, sigma_v, period)
            dv = dv + k_v * (np.asarray(sample.v_world_mps, dtype=float) - v_then)
        # The correction made at the delayed horizon carries forward to now (EKF2's output
        # predictor); the stored past moves with it so the next innovation is not counted twice.
        self._p = self._p + dp
        self._v = self._v + dv
        # The history is in time order: only its tail is at or after the measurement.
        history = self._history
        for k in range(len(history) - 1, -1, -1):
            tk, pk, vk = history[k]
            if tk < t_meas:
                break
            history[k] = (tk, pk + dp, vk + dv)
        self._last_t = t
        return "fused"
