"""Physical parameters of the vehicle (the paper's table by default; loaded from calibration/)."""

from __future__ import annotations

from dataclasses import dataclass

GRAVITY_MPS2 = 9.81
"""Standard gravity used throughout, m/s^2 (the paper's g)."""

PAPER_MAX_TORQUE_NM = (0.15, 0.15, 0.03)
"""Torque the paper's quadrotor's motors give about each body axis, N m (lab estimate)."""

DEFAULT_AIRFRAME = "default"
"""Name of the airframe in a calibration directory's vehicle.toml (as shipped: the paper's)."""


@dataclass(frozen=True)
class VehicleParams:
    """Rigid-body, drag and actuator parameters of the quadrotor.

    Drag follows the paper: D = -K_D V / m is an acceleration after division by m in
    ``V' = R F / m + G + D``; we keep K_D in N s/m as the paper's table gives it, so the drag
    *force* is -K_D V and the model divides by m (see ``core/model.py``).
    """

    mass_kg: float
    """m, kg."""
    inertia_kgm2: tuple[float, float, float]
    """Diagonal of J (Jx, Jy, Jz), body FLU, kg m^2."""
    drag_translational_nspm: tuple[float, float, float]
    """K_D diagonal (K1, K2, K3), world axes, N s/m."""
    drag_rotational_nmsprad: tuple[float, float, float]
    """K_d diagonal, body axes, N m s/rad."""
    hover_throttle: float
    """Normalized thrust (0..1) that holds the vehicle level in hover; thrust is linear in it."""
    thrust_time_constant_s: float
    """First-order lag of collective thrust, s (0 = no lag)."""
    torque_time_constant_s: float
    """First-order lag of body torques, s (0 = no lag)."""
    max_tilt_rad: float
    """Largest tilt the attitude mapping commands, rad."""
    min_thrust_n: float
    """Smallest collective thrust the mapping commands (keeps attitude authority), N."""
    max_thrust_n: float
    """Largest collective thrust the mapping commands, N (must not exceed full throttle)."""
    max_torque_nm: tuple[float, float, float] = PAPER_MAX_TORQUE_NM
    """Torque the motors give about each body axis (roll x, pitch y, yaw z, FLU), N m: the
    attitude loops' clamp unless controllers.toml sets one. Every vehicle file states it; the
    default is the paper's, so a vehicle record without it (logs written before it was
    recorded) reads back as the vehicle it flew."""
    airframe: str = DEFAULT_AIRFRAME
    """Which airframe calibration these values came from: ``default`` (vehicle.toml) or the
    name of ``airframes/<name>.toml`` in the calibration directory; recorded in log metadata."""

    @property
    def hover_thrust_n(self) -> float:
        """m g, N."""
        return self.mass_kg * GRAVITY_MPS2

    @property
    def full_throttle_thrust_n(self) -> float:
        """Thrust at normalized thrust 1.0, N, from the linear model T = (u / u_hover) m g."""
        return self.hover_thrust_n / self.hover_throttle

    def thrust_n_to_normalized(self, thrust_n: float) -> float:
        """Collective thrust (N) -> PX4's normalized thrust in [0, 1]."""
        return min(1.0, max(0.0, thrust_n / self.full_throttle_thrust_n))

    def normalized_to_thrust_n(self, normalized: float) -> float:
        """PX4's normalized thrust in [0, 1] -> collective thrust (N)."""
        return min(1.0, max(0.0, normalized)) * self.full_throttle_thrust_n


PAPER_VEHICLE = VehicleParams(
    mass_kg=0.318,
    inertia_kgm2=(4.5243e-3, 6.933e-3, 8.825e-3),
    drag_translational_nspm=(0.602, 0.602, 0.0),
    drag_rotational_nmsprad=(0.0, 0.0, 0.0),
    hover_throttle=0.5,
    thrust_time_constant_s=0.0,
    torque_time_constant_s=0.0,
    max_tilt_rad=0.6108652381980153,  # 35 deg
    min_thrust_n=0.3,
    max_thrust_n=5.5,
)
"""The paper's table (m, J, K1..K3); actuator values are lab defaults, see calibration/vehicle.toml."""
