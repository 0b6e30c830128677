"""The touchdown loop and the on-ground detector (pure, time is an argument).

Below ``height_m`` a landing hands the position controller's descent to this loop: level
attitude, descent rate on thrust. The tube MPC keeps its nominal inside the tightened geofence,
above the floor, and near the ground the air cushion holds any position controller up.

Descent: a_z = k (-v_td - v_z), clipped to +-``max_accel_g`` g; thrust = hover (1 + a_z / g),
within [idle, 1]. After ground contact that thrust falls linearly to idle over ``spool_down_s``
(the state machine disarms after its ``touchdown_hold_s`` on the ground).
"""

from __future__ import annotations

from dataclasses import dataclass

from groundstation.core.params import GRAVITY_MPS2


@dataclass(frozen=True)
class TouchdownConfig:
    """Thresholds and gains of the touchdown loop and the on-ground detector."""

    height_m: float = 0.15
    """A landing below this height (world z) is flown by the touchdown loop, m."""
    speed_mps: float = 0.25
    """Descent rate the touchdown loop holds, m/s."""
    gain_per_s: float = 2.0
    """Commanded vertical acceleration per m/s of descent-rate error, 1/s."""
    max_accel_g: float = 0.3
    """Bound on the commanded vertical acceleration, in units of g."""
    ground_contact_m: float = 0.03
    """Below this height the loop counts ground contact and spools the thrust down, m."""
    spool_down_s: float = 0.5
    """Thrust -> idle after ground contact, s."""
    on_ground_height_m: float = 0.08
    """The on-ground detector: lower than this (world z), m ..."""
    on_ground_speed_mps: float = 0.15
    """... and slower than this vertically, m/s."""


def on_ground(c: TouchdownConfig, z_m: float, vz_mps: float) -> bool:
    """Low and slow: the vehicle sits on the floor (world z up)."""
    return z_m < c.on_ground_height_m and abs(vz_mps) < c.on_ground_speed_mps


class TouchdownLaw:
    """The touchdown loop's memory across the ticks of one landing."""

    def __init__(self, config: TouchdownConfig) -> None:
        self.config = config
        self.started_s: float | None = None
        """When the landing came below ``height_m`` (None: not yet), s."""
        self.contact_s: float | None = None
        """When ground contact was first seen (None: not yet), s."""
        self._last_normalized = 0.0

    def reset(self) -> None:
        """Not landing any more: the next landing starts above the loop's height."""
        self.started_s = self.contact_s = None

    def thrust(
        self,
        now_s: float,
        z_m: float,
        vz_mps: float,
        hover_normalized: float,
        idle_normalized: float,
    ) -> float | None:
        """Normalized thrust at ``now_s`` for height ``z_m`` and vertical speed ``vz_mps`` (world
        ENU), or None while the landing is above ``height_m`` (the position controller flies)."""
        c = self.config
        if self.started_s is None:
            if z_m >= c.height_m:
                return None
            self.started_s = now_s
        if self.contact_s is None and z_m < c.ground_contact_m:
            self.contact_s = now_s
        if self.contact_s is not None:
            left = max(0.0, 1.0 - (now_s - self.contact_s) / c.spool_down_s)
            return max(idle_normalized, left * self._last_normalized)
        a_max = c.max_accel_g * GRAVITY_MPS2
        a_z = min(max(c.gain_per_s * (-c.speed_mps - vz_mps), -a_max), a_max)
        self._last_normalized = min(
            1.0, max(idle_normalized, hover_normalized * (1.0 + a_z / GRAVITY_MPS2))
        )
        return self._last_normalized
