"""Documented bounds of every value a user gives in a mission or calibration file.

A loader refuses a value outside its bound with a one-line error that states the bound (what is
allowed); the fuzz bench checks every accepted object against the same bounds. Bounds are
generous for a motion-capture lab and a small quadrotor, and tight enough that nothing derived
from them overflows, and that validation and simulation stay finite and bounded in cost.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class Bound:
    """A closed interval ``[lo, hi]`` in ``unit``; ``zero_ok`` also admits exactly 0 (off)."""

    lo: float
    """Smallest allowed value."""
    hi: float
    """Largest allowed value."""
    unit: str = ""
    """Unit, for messages ("m", "s", ...)."""
    why: str = ""
    """Why the bound is what it is, for messages."""
    zero_ok: bool = False
    """Whether 0 (meaning "off") is allowed besides the interval."""

    def contains(self, value: float) -> bool:
        """Whether ``value`` is finite and allowed."""
        return math.isfinite(value) and (
            self.lo <= value <= self.hi or (self.zero_ok and value == 0.0)
        )

    @property
    def allowed(self) -> str:
        """The rule as a message ("must be in [lo, hi] unit (why)")."""
        unit = f" {self.unit}" if self.unit else ""
        why = f" ({self.why})" if self.why else ""
        zero = "0 or " if self.zero_ok else ""
        return f"must be {zero}in [{self.lo:g}, {self.hi:g}]{unit}{why}"


ROOM_EXTENT_M = 1000.0
"""Largest |coordinate| of any position (world or mocap frame), m: a lab room, generously."""

SIM_PHYSICS_HZ = 1200.0
"""Physics rate of the fast sim and the mock vehicle, Hz; vehicle-side attitude loops run on it."""

# ---- missions
POSITION_M = Bound(-ROOM_EXTENT_M, ROOM_EXTENT_M, "m", "the room")
HEIGHT_M = Bound(0.05, ROOM_EXTENT_M, "m", "above the ground, within the room")
DURATION_S = Bound(1e-3, 3600.0, "s", "one hour at most")
TIME_S = Bound(0.0, 3600.0, "s", "within an hour-long mission")
MAX_SPEED_MPS = 5.0
"""Fastest reference speed a mission may ask for, m/s."""
SPEED_MPS = Bound(0.01, MAX_SPEED_MPS, "m/s", "the reference speed limit")
MAX_REFERENCE_ACCEL_MPS2 = 10.0
"""Largest centripetal acceleration a circle may ask for (about 1 g), m/s^2."""
RADIUS_M = Bound(0.05, ROOM_EXTENT_M, "m", "a circle in the room")
LAPS = Bound(0.05, 1000.0, "laps")
RAMP_S = Bound(0.1, 600.0, "s")
PERIOD_S = Bound(0.1, 3600.0, "s", "one lap within an hour")
HOLD_S = Bound(0.1, 3600.0, "s")
MAX_WAYPOINTS = 1000
"""Most waypoints a point-to-point trial may have."""
DIRECTION = Bound(-1e3, 1e3, "", "a direction, normalized on use")
SIGMA_ACCEL_MPS2 = Bound(0.0, 10.0, "m/s^2", "about 1 g")
SIGMA_OMEGA_RADPS = Bound(0.0, 100.0, "rad/s")
SIGMA_PERIOD_S = Bound(1e-3, 10.0, "s")
FAN_FORCE_N = Bound(0.0, 100.0, "N")
FAN_DISTANCE_M = Bound(0.01, ROOM_EXTENT_M, "m")
FAN_SPREAD_DEG = Bound(1.0, 90.0, "deg")
GUST_FRACTION = Bound(0.0, 1.0)
GUST_TIME_CONSTANT_S = Bound(0.01, 100.0, "s")

# ---- mocap gate
MOCAP_RATE_HZ = Bound(1.0, 10_000.0, "Hz")
GATE_SPEED_MPS = Bound(0.01, 100.0, "m/s")
GATE_JUMP_M = Bound(0.0, 10.0, "m")
GATE_STALENESS_S = Bound(1e-4, 10.0, "s")
GATE_WINDOW_S = Bound(0.01, 60.0, "s")
GATE_POSITION_M = Bound(1.0, ROOM_EXTENT_M, "m", "half the room's size")

# ---- vehicle calibration
MASS_KG = Bound(0.02, 20.0, "kg", "a small to medium multirotor")
INERTIA_KGM2 = Bound(1e-5, 10.0, "kg m^2")
DRAG_TRANSLATIONAL_NSPM = Bound(0.0, 10.0, "N s/m")
DRAG_ROTATIONAL_NMSPRAD = Bound(0.0, 1.0, "N m s/rad")
MAX_DECAY_RATE_PER_S = 1000.0
"""Largest drag / inertia (or drag / mass) rate, 1/s: the physics step (1/1200 s) must resolve it."""
LAG_S = Bound(0.002, 1.0, "s", "the physics step must resolve the lag", zero_ok=True)
TILT_DEG = Bound(1.0, 80.0, "deg")
THRUST_N = Bound(0.0, 5000.0, "N")
AIRFRAME_TORQUE_NM = Bound(1e-4, 100.0, "N m", "per body axis, a small to medium multirotor")
"""The torque an airframe's motors give about one body axis (vehicle ``max_torque_nm``)."""

# ---- controller and loop configurations
GAIN = Bound(0.0, 1e4, "", "a finite gain")
WEIGHT = Bound(-1e6, 1e6, "", "a finite weight")
POSITIVE_WEIGHT = Bound(1e-9, 1e6, "", "a finite weight > 0")
ACCEL_LIMIT_MPS2 = Bound(0.01, 50.0, "m/s^2")
SPEED_LIMIT_MPS = Bound(0.01, 50.0, "m/s")
RATE_LIMIT_RADPS = Bound(0.0, 100.0, "rad/s")
TORQUE_NM = Bound(1e-6, 100.0, "N m")
BANDWIDTH_RADPS = Bound(0.01, 1e4, "rad/s")
STD_M = Bound(1e-6, 10.0, "m")
STD_MPS = Bound(1e-6, 100.0, "m/s")
ACCEL_PSD = Bound(1e-9, 1e6, "(m/s^2)^2/Hz")
HORIZON_STEPS = (1, 200)
"""Allowed range of MPC horizons, steps (the QP's size grows with it)."""
MRPI_MAX_TERMS = (1, 100_000)
"""Allowed range of the mRPI series' term cap (the tube's set-up cost grows with it)."""
MRPI_EPSILON = Bound(1e-9, 1.0, "", "in (p [m], v [m/s])")
FILTER_GAIN = Bound(1e-6, 1.0)
SOLVER_EPS = Bound(1e-12, 1.0)
SOLVER_RHO = Bound(1e-9, 1e6)
SOLVER_MAX_ITER = (1, 1_000_000)
SOLVER_TIME_S = Bound(0.0, 10.0, "s", "0 = no limit")
SIGMA_BOUND_MPS2 = Bound(-50.0, 50.0, "m/s^2", "the disturbance bound")
RESIDUAL_AVERAGE_S = Bound(0.0, 10.0, "s", "under 1.5 control periods: the one-step residual")


def divides_physics_rate(rate_hz: float) -> bool:
    """Whether a vehicle-side loop at ``rate_hz`` sits on the physics grid (SIM_PHYSICS_HZ / k)."""
    if not (math.isfinite(rate_hz) and 1.0 <= rate_hz <= SIM_PHYSICS_HZ):
        return False
    k = round(SIM_PHYSICS_HZ / rate_hz)
    return k >= 1 and abs(k * rate_hz - SIM_PHYSICS_HZ) <= 1e-6 * SIM_PHYSICS_HZ


def physics_rate_divisors(min_hz: float) -> str:
    """The allowed rates >= ``min_hz``, for messages ("1200, 600, 400, 300")."""
    out = []
    k = 1
    while SIM_PHYSICS_HZ / k >= min_hz and k <= 48:
        out.append(f"{SIM_PHYSICS_HZ / k:g}")
        k += 1
    return ", ".join(out)
