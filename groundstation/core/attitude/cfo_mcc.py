"""The paper's CFO-MCC attitude controller, per Euler axis, discretized at the attitude rate.

Per axis (roll phi, pitch theta, yaw psi: the paper's Z-Y-X Euler angles) the plant is taken as
``phi'' = f + b u`` with ``b = 1 / J_axis`` and ``f`` the lumped total disturbance (gyroscopic and
Euler-kinematics coupling, drag, external torque / J). Three parts, with the paper's symbols:

* HOD (high-order differentiator) on the desired angle ``phi_d``, e_h = phi_d - v1::

      v1' = v2 + l_h1 e_h,   v2' = v3 + l_h2 e_h,   v3' = l_h3 e_h

  estimates phi_d_hat = v1, phi_d_dot_hat = v2, phi_d_ddot_hat = v3.
* CFO (compensation function observer) on the measured angle ``phi``, e_c = phi - z1::

      z1' = z2 + l_c1 e_c,   z2' = z3 + l_c2 e_c + b u,   z3' = l_c3 e_c

  estimates phi_hat = z1, p_hat = z2, f_hat = z3. Gains l_c = (3 a_c, 3 a_c^2, a_c^3), i.e.
  the observer polynomial (s + a_c)^3.
* Model compensation law::

      u = (1 / b) [k_p (phi_d_hat - phi_hat) + k_d (phi_d_dot_hat - p_hat) + phi_d_ddot_hat - f_hat]

  and the body torque about the axis is u (N m), clamped to the configured limit.

**HOD gains.** The paper's l_h = (a_h, a_h^2, a_h^3) give the error polynomial
s^3 + a_h s^2 + a_h^2 s + a_h^3 = (s + a_h)(s^2 + a_h^2): two poles sit on the imaginary axis, so
the HOD error never decays (it rings at a_h rad/s forever after any setpoint jump). It is kept as
``hod_form = "paper"`` for reproduction, but the default ``"binomial"`` uses
l_h = (3 a_h, 3 a_h^2, a_h^3) = (s + a_h)^3, the same form as the paper's CFO, which converges.

**Discretization (why).** Each observer is the continuous linear system above; we discretize it
by *exact pole mapping*: the chain-of-integrators model is discretized exactly for a torque held
over the period (zero-order hold, which is what the vehicle applies) and ``f`` (resp. phi_d'')
constant over the period::

      Phi = [[1, T, T^2/2], [0, 1, T], [0, 0, 1]],   Gamma = b [T^2/2, T, 0]

and the observer is run as a current estimator (predict with Phi, Gamma; correct with the sample
of this tick: no one-tick lag in the estimate the law uses) with a gain L chosen so that the
discrete error dynamics ``(I - L C) Phi`` have exactly the eigenvalues ``exp(s_i T)``, s_i the
roots of the paper's continuous observer polynomial. Hence the discrete error dynamics are stable
for every a_c > 0 at every rate (|exp(-a_c T)| < 1), with no step-size condition. Forward Euler
instead has error eigenvalues 1 - a_c h: stable only for a_c h < 2, faithful only for
a_c h << 1 (several substeps per tick at these bandwidths), at a pass per substep. As T -> 0,
L / T tends to the paper's (l_1, l_2, l_3): this is the paper's observer, sampled. The HOD is the
same construction without an input. The sampled closed loop (plant + CFO + law, exact model) has
the law's poles, eig(Phi_2 - Gamma_2 [k_p, k_d]), and the observer's (separation); the config
checks the former at its rate.

**Limits of the paper's design.** Tracking a smooth phi_d is limited by the HOD: its derivative
estimates are off by ~3 (w / a_h)^(3-k) of the k-th derivative at frequency w, which leaves an
angle error ~ amp (w / a_h)^3 (l_h2 + k_d l_h1) / k_p. Under torque saturation (large steps, mostly
yaw with its small limit) the linear law overshoots: there is no setpoint shaping in the paper.

**Rate estimate.** As in the paper the law uses the observer's p_hat = z2 (an estimate of the
*Euler-angle* rate), not the measured body rate; ``w_body_radps`` only initializes z2 (through
the paper's W) on the first tick after a reset, for a bumpless start. Per-axis torque is applied
about the body axis (the paper's decoupled design; W ~ I near hover, the rest is in f).

Plain floats and ``__slots__`` in the per-tick path: ``update()`` runs at >= 250 Hz inside the fast
simulator's inner loop.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from groundstation.core.attitude.base import Quat, Vec3
from groundstation.core.params import VehicleParams
from groundstation.core.signals import FloatArray
from groundstation.errors import ControllerConfigError

HOD_FORMS = ("binomial", "paper")
"""Allowed ``hod_form`` values: (3a, 3a^2, a^3) converges; the paper's (a, a^2, a^3) is marginal."""

_PI = math.pi
_TWO_PI = 2.0 * math.pi
_remainder = math.remainder
_atan2 = math.atan2
_asin = math.asin


@dataclass(frozen=True)
class CfoMccConfig:
    """Bandwidths, gains, rate and torque limits of the CFO-MCC attitude loop (all three axes)."""

    a_h_radps: float
    """HOD bandwidth a_h, rad/s (> 0)."""
    a_c_radps: float
    """CFO bandwidth a_c, rad/s (> 0); gains l_c = (3 a_c, 3 a_c^2, a_c^3)."""
    k_p_per_s2: float
    """Angle gain k_p of the law, 1/s^2 (> 0); k_p = w_c^2 for a critically damped w_c."""
    k_d_per_s: float
    """Rate gain k_d of the law, 1/s (> 0); k_d = 2 w_c for a critically damped w_c."""
    rate_hz: float
    """Attitude-loop rate, Hz (> 0); the observers are discretized at T = 1 / rate_hz."""
    torque_limit_nm: tuple[float, float, float] | None
    """Largest |torque| per body axis (roll x, pitch y, yaw z), N m (> 0); None = the airframe's
    (``VehicleParams.max_torque_nm``). The law is scaled by J (b = 1 / J), so the clamp is the
    only airframe-specific value of this loop."""
    hod_form: str = "binomial"
    """HOD gain form: "binomial" (3a_h, 3a_h^2, a_h^3), or "paper" (a_h, a_h^2, a_h^3, marginal)."""

    def __post_init__(self) -> None:
        for key in ("a_h_radps", "a_c_radps", "k_p_per_s2", "k_d_per_s", "rate_hz"):
            v = getattr(self, key)
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
                raise _config_error(key, v, "must be a finite number")
            if v <= 0.0:
                raise _config_error(key, v, "must be > 0")
        lim = self.torque_limit_nm
        if lim is not None and (
            not isinstance(lim, tuple)
            or len(lim) != 3
            or any(isinstance(c, bool) or not isinstance(c, int | float) for c in lim)
            or not all(math.isfinite(c) and c > 0.0 for c in lim)
        ):
            raise _config_error("torque_limit_nm", lim, "must be 3 finite numbers > 0 (N m)")
        if self.hod_form not in HOD_FORMS:
            raise _config_error("hod_form", self.hod_form, f"must be one of {', '.join(HOD_FORMS)}")
        rho = float(np.max(np.abs(np.linalg.eigvals(law_error_matrix(self)))))
        if rho >= 1.0:
            raise _config_error(
                "k_d_per_s",
                self.k_d_per_s,
                f"with k_p_per_s2 = {self.k_p_per_s2!r} the sampled loop at rate_hz = "
                f"{self.rate_hz!r} is unstable (spectral radius {rho:.4f} >= 1; need "
                "k_p T / 2 < k_d < 2 / T: lower the gains or raise the rate)",
            )

    def torque_limit_for(self, vehicle: VehicleParams) -> tuple[float, float, float]:
        """The clamp this loop applies on the airframe ``vehicle``, N m per body axis."""
        lim = self.torque_limit_nm
        return lim if lim is not None else vehicle.max_torque_nm

    @property
    def period_s(self) -> float:
        """T = 1 / rate_hz, s."""
        return 1.0 / self.rate_hz

    def hod_continuous_gains(self) -> tuple[float, float, float]:
        """(l_h1, l_h2, l_h3) of the continuous HOD for ``hod_form``."""
        a = self.a_h_radps
        if self.hod_form == "paper":
            return (a, a * a, a**3)
        return (3.0 * a, 3.0 * a * a, a**3)

    def cfo_continuous_gains(self) -> tuple[float, float, float]:
        """The paper's (l_c1, l_c2, l_c3) = (3 a_c, 3 a_c^2, a_c^3)."""
        a = self.a_c_radps
        return (3.0 * a, 3.0 * a * a, a**3)


def _wrap_pi(angle_rad: float) -> float:
    """Wrap to (-pi, pi] (math.remainder gives [-pi, pi]); called only when out of range."""
    r = _remainder(angle_rad, _TWO_PI)
    return r + _TWO_PI if r <= -_PI else r


def _config_error(key: str, value: object, allowed: str) -> ControllerConfigError:
    return ControllerConfigError(f"cfo_mcc.{key} = {value!r}: {allowed}")


def integrator_chain(period_s: float) -> FloatArray:
    """Phi: exact discretization of x1' = x2, x2' = x3, x3' = 0 over T."""
    t = period_s
    return np.array([[1.0, t, 0.5 * t * t], [0.0, 1.0, t], [0.0, 0.0, 1.0]])


def discrete_observer_gains(
    continuous_gains: tuple[float, float, float], period_s: float
) -> tuple[float, float, float]:
    """Current-estimator gain L with eig((I - L C) Phi) = exp(s_i T).

    s_i are the roots of s^3 + l1 s^2 + l2 s + l3 (the continuous observer's error polynomial),
    C = [1, 0, 0]. Ackermann's formula on the pair (Phi, C Phi), since (I - L C) Phi =
    Phi - L (C Phi).
    """
    l1, l2, l3 = continuous_gains
    s_roots = np.roots([1.0, l1, l2, l3])
    phi = integrator_chain(period_s)
    c_phi = phi[0:1, :]
    obs = np.vstack([c_phi, c_phi @ phi, c_phi @ phi @ phi])
    # p(Phi) = prod (Phi - z_i I) with z_i = exp(s_i T), written as prod (N + w_i I) with the
    # nilpotent N = Phi - I (N^3 = 0) and w_i = 1 - z_i from expm1: at a small |s_i| T the z_i
    # sit next to 1 and the expanded polynomial in Phi would lose most digits to cancellation.
    w = -np.expm1(s_roots * period_s)
    e1 = float(np.real(w.sum()))
    e2 = float(np.real(w[0] * w[1] + w[0] * w[2] + w[1] * w[2]))
    e3 = float(np.real(w.prod()))
    n = phi - np.eye(3)
    p_of_phi = e1 * (n @ n) + e2 * n + e3 * np.eye(3)
    gain = p_of_phi @ np.linalg.solve(obs, np.array([0.0, 0.0, 1.0]))
    return (float(gain[0]), float(gain[1]), float(gain[2]))


def observer_error_matrix(gains: tuple[float, float, float], period_s: float) -> FloatArray:
    """(I - L C) Phi: the current estimator's error map for f (or phi_d'') constant."""
    lc = np.array(gains).reshape(3, 1) @ np.array([[1.0, 0.0, 0.0]])
    return (np.eye(3) - lc) @ integrator_chain(period_s)


def law_error_matrix(config: CfoMccConfig) -> FloatArray:
    """Phi_2 - Gamma_2 [k_p, k_d]: sampled tracking-error map of the law with exact estimates."""
    t = config.period_s
    phi2 = np.array([[1.0, t], [0.0, 1.0]])
    gamma2 = np.array([[0.5 * t * t], [t]])
    return phi2 - gamma2 @ np.array([[config.k_p_per_s2, config.k_d_per_s]])


DEFAULT_CFO_MCC = CfoMccConfig(
    a_h_radps=30.0,
    a_c_radps=60.0,
    k_p_per_s2=225.0,
    k_d_per_s=30.0,
    rate_hz=300.0,
    torque_limit_nm=None,
)
"""Defaults: a critically damped law at w_c = 15 rad/s (k_p = w_c^2, k_d = 2 w_c), CFO at 4 w_c
(its estimates settle well inside the loop's response), HOD at 2 w_c (smooths the position
loop's 30 Hz setpoint staircase yet does not lag smooth references: its error is zero for any
quadratic phi_d). Sampled closed-loop spectral radius ~0.95 at 250 Hz, ~0.97 at 500 Hz; stays
stable for a first-order torque lag up to ~25 ms and for J off by 0.3x..3x. Faster
(w_c = 20, a_c = 80) is stable without lag but tolerates only ~17 ms of torque lag.

Torque limits are lab estimates for the paper's 0.318 kg 150-size frame (the paper gives none).
"""


@dataclass(frozen=True)
class CfoMccAxisEstimates:
    """What one axis's HOD and CFO estimate after the latest tick, and the torque it applied."""

    phi_d_hat_rad: float
    """HOD v1: desired angle, rad."""
    phi_d_dot_hat_radps: float
    """HOD v2: desired angle rate, rad/s."""
    phi_d_ddot_hat_radps2: float
    """HOD v3: desired angle acceleration, rad/s^2."""
    phi_hat_rad: float
    """CFO z1: angle, rad."""
    p_hat_radps: float
    """CFO z2: Euler-angle rate, rad/s."""
    f_hat_radps2: float
    """CFO z3: total disturbance f in phi'' = f + b u, rad/s^2 (J f_hat is a torque, N m)."""
    torque_nm: float
    """Torque u applied this tick (after the limit), N m."""


class CfoMccAxis:
    """One Euler axis: HOD + CFO (current estimators) + model compensation law, plain floats.

    The state holds the corrected estimates of the latest tick and the torque applied then
    (which the CFO's prediction uses: the *limited* torque, so saturation cannot wind it up).
    """

    __slots__ = (
        "_b",
        "_half_t2",
        "_inertia",
        "_kd",
        "_kp",
        "_lag_a",
        "_lag_mean",
        "_lagged",
        "_lc1",
        "_lc2",
        "_lc3",
        "_lh1",
        "_lh2",
        "_lh3",
        "_limit",
        "_t",
        "_wrap",
        "u",
        "u_applied",
        "v1",
        "v2",
        "v3",
        "z1",
        "z2",
        "z3",
    )

    def __init__(
        self,
        config: CfoMccConfig,
        inertia_kgm2: float,
        torque_limit_nm: float,
        *,
        wrap: bool,
        torque_time_constant_s: float = 0.0,
    ) -> None:
        """``wrap``: the angle is periodic (roll, yaw): innovations and error wrap to (-pi, pi].

        ``torque_time_constant_s`` is the airframe's first-order torque lag (0 = none): the CFO
        then predicts with the torque the motors deliver over the period (the lag applied to the
        commanded torque), not the command. Without it, a lag beyond ~25 ms (PX4 SIH's motors:
        50 ms) lands in f_hat, which the law feeds straight back, and the loop rings.
        """
        if not (math.isfinite(inertia_kgm2) and inertia_kgm2 > 0.0):
            raise ControllerConfigError(
                f"vehicle.inertia_kgm2 = {inertia_kgm2!r}: must be > 0 (b = 1 / J)"
            )
        t = config.period_s
        self._t = t
        self._half_t2 = 0.5 * t * t
        self._inertia = float(inertia_kgm2)
        self._b = 1.0 / self._inertia
        self._kp = config.k_p_per_s2
        self._kd = config.k_d_per_s
        self._limit = float(torque_limit_nm)
        self._wrap = wrap
        self._lh1, self._lh2, self._lh3 = discrete_observer_gains(config.hod_continuous_gains(), t)
        self._lc1, self._lc2, self._lc3 = discrete_observer_gains(config.cfo_continuous_gains(), t)
        self.v1 = self.v2 = self.v3 = 0.0
        self.z1 = self.z2 = self.z3 = 0.0
        self.u = 0.0
        self.u_applied = 0.0
        tau = float(torque_time_constant_s)
        self._lagged = tau > 0.0
        # Over a period with the command u held, y' = (u - y) / tau gives
        # y(T) = u + (y0 - u) a and a period mean u + (y0 - u) tau (1 - a) / T, a = exp(-T / tau).
        self._lag_a = math.exp(-t / tau) if self._lagged else 0.0
        self._lag_mean = tau * (1.0 - self._lag_a) / t if self._lagged else 0.0

    @property
    def hod_gains(self) -> tuple[float, float, float]:
        """Discrete HOD gain L_h (current-estimator form)."""
        return (self._lh1, self._lh2, self._lh3)

    @property
    def cfo_gains(self) -> tuple[float, float, float]:
        """Discrete CFO gain L_c (current-estimator form)."""
        return (self._lc1, self._lc2, self._lc3)

    @property
    def inertia_kgm2(self) -> float:
        """J of this axis, kg m^2 (b = 1 / J)."""
        return self._inertia

    def start(self, phi_rad: float, phi_dot_radps: float, phi_d_rad: float) -> None:
        """Seed the observers so that the next ``step``'s prediction lands on these samples.

        No initial error to ring out: the HOD starts at rest on phi_d, the CFO on (phi, phi_dot)
        with f_hat = 0 and no torque applied yet. ``step`` predicts before it corrects, hence z1
        one period back along phi_dot.
        """
        self.v1, self.v2, self.v3 = phi_d_rad, 0.0, 0.0
        self.z1, self.z2, self.z3 = phi_rad - self._t * phi_dot_radps, phi_dot_radps, 0.0
        self.u = 0.0
        self.u_applied = 0.0

    def step(self, phi_rad: float, phi_d_rad: float) -> float:
        """One tick: predict, correct with this tick's samples, apply the law; torque in N m."""
        t = self._t
        h2 = self._half_t2
        wrap = self._wrap
        # HOD: predict over T (phi_d'' held), correct with phi_d.
        v2 = self.v2
        v3 = self.v3
        v1 = self.v1 + t * v2 + h2 * v3
        v2 += t * v3
        e = phi_d_rad - v1
        if wrap and (e > _PI or e <= -_PI):
            e = _wrap_pi(e)
        v1 += self._lh1 * e
        v2 += self._lh2 * e
        v3 += self._lh3 * e
        # CFO: predict with the torque applied over the last period, correct with phi.
        z2 = self.z2
        z3 = self.z3
        if self._lagged:
            du = self.u_applied - self.u
            acc = z3 + self._b * (self.u + du * self._lag_mean)
            self.u_applied = self.u + du * self._lag_a
        else:
            acc = z3 + self._b * self.u
        z1 = self.z1 + t * z2 + h2 * acc
        z2 += t * acc
        e = phi_rad - z1
        if wrap and (e > _PI or e <= -_PI):
            e = _wrap_pi(e)
        z1 += self._lc1 * e
        z2 += self._lc2 * e
        z3 += self._lc3 * e
        # Model compensation law.
        e = v1 - z1
        if wrap:
            if e > _PI or e <= -_PI:
                e = _wrap_pi(e)
            # Keep the angle states in range; every use above is through a wrapped difference.
            if v1 > _PI or v1 <= -_PI:
                v1 = _wrap_pi(v1)
            if z1 > _PI or z1 <= -_PI:
                z1 = _wrap_pi(z1)
        u = self._inertia * (self._kp * e + self._kd * (v2 - z2) + v3 - z3)
        lim = self._limit
        if u > lim:
            u = lim
        elif u < -lim:
            u = -lim
        self.v1 = v1
        self.v2 = v2
        self.v3 = v3
        self.z1 = z1
        self.z2 = z2
        self.z3 = z3
        self.u = u
        return u

    def estimates(self) -> CfoMccAxisEstimates:
        """The latest tick's estimates and torque."""
        return CfoMccAxisEstimates(
            phi_d_hat_rad=self.v1,
            phi_d_dot_hat_radps=self.v2,
            phi_d_ddot_hat_radps2=self.v3,
            phi_hat_rad=self.z1,
            p_hat_radps=self.z2,
            f_hat_radps2=self.z3,
            torque_nm=self.u,
        )


def _euler_zyx(q: Quat) -> tuple[float, float, float]:
    """The paper's (phi, theta, psi) of (w, x, y, z): rotations.quat_to_euler, minus its per-call
    float() generator (about 3x faster; the two must agree, see the tests)."""
    w, x, y, z = q
    s = 2.0 * (w * y - z * x)
    if s > 1.0:
        s = 1.0
    elif s < -1.0:
        s = -1.0
    if s > 1.0 - 1e-12 or s < -1.0 + 1e-12:
        # Gimbal lock: roll and yaw are not separable; as rotations.quat_to_euler, phi = 0.
        r01, r02 = 2.0 * (x * y - w * z), 2.0 * (x * z + w * y)
        return (0.0, _asin(s), -_atan2(r01, r02) if s > 0.0 else _atan2(-r01, -r02))
    return (
        _atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y)),
        _asin(s),
        _atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z)),
    )


class CfoMccAttitude:
    """The paper's CFO-MCC in the attitude slot (``AttitudeController``): roll, pitch, yaw axes.

    Call ``update`` once per period 1 / ``rate_hz`` (the observers are discretized at that period;
    ``t_s`` is not used to re-derive it).
    """

    name = "cfo-mcc"

    def __init__(self, config: CfoMccConfig, vehicle: VehicleParams) -> None:
        """``vehicle.inertia_kgm2`` gives b = 1 / J per axis, ``vehicle.torque_time_constant_s``
        the torque lag the CFO models, ``vehicle.max_torque_nm`` the clamp unless the config
        sets one."""
        self.config = config
        self.rate_hz = config.rate_hz
        jx, jy, jz = vehicle.inertia_kgm2
        lx, ly, lz = config.torque_limit_for(vehicle)
        lag = vehicle.torque_time_constant_s
        self.roll = CfoMccAxis(config, jx, lx, wrap=True, torque_time_constant_s=lag)
        self.pitch = CfoMccAxis(config, jy, ly, wrap=False, torque_time_constant_s=lag)
        self.yaw = CfoMccAxis(config, jz, lz, wrap=True, torque_time_constant_s=lag)
        self._started = False

    def reset(self) -> None:
        """Forget the observers; the next ``update`` re-initializes them from its samples."""
        self._started = False

    def update(
        self, t_s: float, q_world_body: Quat, w_body_radps: Vec3, q_world_body_sp: Quat
    ) -> Vec3:
        """Body torque (FLU, N m) from attitude, setpoint and (first tick only) body rates."""
        phi, theta, psi = _euler_zyx(q_world_body)
        phi_d, theta_d, psi_d = _euler_zyx(q_world_body_sp)
        if not self._started:
            self._start(phi, theta, psi, phi_d, theta_d, psi_d, w_body_radps)
        return (
            self.roll.step(phi, phi_d),
            self.pitch.step(theta, theta_d),
            self.yaw.step(psi, psi_d),
        )

    def _start(
        self,
        phi: float,
        theta: float,
        psi: float,
        phi_d: float,
        theta_d: float,
        psi_d: float,
        w_body_radps: Vec3,
    ) -> None:
        p, q, r = w_body_radps
        sf, cf = math.sin(phi), math.cos(phi)
        # Psi' = W omega (the paper's W), guarded at the pitch singularity.
        ct = max(math.cos(theta), 1e-6)
        tt = math.sin(theta) / ct
        phi_dot = p + sf * tt * q + cf * tt * r
        theta_dot = cf * q - sf * r
        psi_dot = (sf * q + cf * r) / ct
        self.roll.start(phi, phi_dot, phi_d)
        self.pitch.start(theta, theta_dot, theta_d)
        self.yaw.start(psi, psi_dot, psi_d)
        self._started = True

    def estimates(self) -> tuple[CfoMccAxisEstimates, CfoMccAxisEstimates, CfoMccAxisEstimates]:
        """(roll, pitch, yaw) estimates of the latest tick."""
        return (self.roll.estimates(), self.pitch.estimates(), self.yaw.estimates())

    def disturbance_torque_nm(self) -> Vec3:
        """J f_hat per axis, N m: the lumped disturbance as a torque (for logs)."""
        return (
            self.roll.inertia_kgm2 * self.roll.z3,
            self.pitch.inertia_kgm2 * self.pitch.z3,
            self.yaw.inertia_kgm2 * self.yaw.z3,
        )
