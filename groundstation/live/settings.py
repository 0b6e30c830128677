"""What a live flight is configured with: :class:`LiveSettings`, the controllers it can fly, what
starts a tick, and the exit codes of a run."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import IntEnum, StrEnum
from pathlib import Path

from groundstation.config.calibration_dir import Calibration
from groundstation.config.mocap_config import MocapConfig
from groundstation.core.flight_fsm import FsmConfig
from groundstation.core.missions import Mission
from groundstation.edges.foxglove_live import LiveViewConfig
from groundstation.edges.mavlink.link_config import Px4LinkConfig
from groundstation.errors import UsageError
from groundstation.live.preflight import PreflightConfig
from groundstation.live.touchdown import TouchdownConfig

LIVE_CONTROLLERS = ("tube-mpc", "mpc", "lqr", "pid", "px4")


class TickSource(StrEnum):
    """What starts a control tick (see groundstation/live/scheduler.py)."""

    MOCAP = "mocap"
    """The first pose arriving in the window around a deadline (the deadline if none does)."""
    CLOCK = "clock"
    """The deadline itself."""


TICK_SOURCES = tuple(TickSource)


class ExitCode(IntEnum):
    """What :meth:`LiveService.run` returns (``128 + signal`` after a signal stop on the ground)."""

    OK = 0
    """Trial flown and landed (operator mode: stopped on the ground)."""
    ENDED_EARLY = 2
    """The flight ended early (failsafe or abort) with the vehicle landed and disarmed."""
    NOT_ARMED = 3
    """Auto mode could not arm."""
    SHUTDOWN_TIMEOUT = 4
    """Stop requested but the landing was not confirmed in time."""
    LINK_LOST = 5
    """Auto mode: link to PX4 lost after an abort."""
    LOG_FAILED = 6
    """Flown and landed (as for OK) but the log could not be written to its end (a full disk):
    it reads up to the failure. Any other code outranks it."""


@dataclass(frozen=True)
class LiveSettings:
    """Everything a flight needs."""

    mission: Mission
    """The mission to fly."""
    controller: str
    """Position controller (LIVE_CONTROLLERS); ``px4`` streams position setpoints instead."""
    calibration: Calibration
    """Vehicle and controller configs."""
    mocap: MocapConfig
    """Mocap stream, frame and lab origin."""
    link: Px4LinkConfig
    """MAVLink link to PX4."""
    log_path: Path
    """MCAP log to write."""
    foxglove: LiveViewConfig | None = None
    """Serve the log's channels live to Foxglove over WebSocket (None: no live view)."""
    auto: bool = True
    """Fly without an operator: arm, take off, trial, land, then exit."""
    fsm: FsmConfig = field(default_factory=FsmConfig)
    """State machine timings."""
    preflight: PreflightConfig = field(default_factory=PreflightConfig)
    """Arming checks."""
    touchdown: TouchdownConfig = field(default_factory=TouchdownConfig)
    """The last centimetres of a landing and the on-ground detector."""
    takeoff_speed_mps: float = 0.5
    """Climb/transfer speed to the trial's start point, m/s."""
    landing_speed_mps: float = 0.4
    """Descent speed, m/s."""
    mocap_stale_s: float = 0.1
    """A pose older than this (arrival) is stale, s."""
    geofence_floor_margin_m: float = 0.2
    """The geofence's floor is this much lower than the mission's: near the floor mocap noise
    and the touchdown put z around 0, m."""
    idle_thrust_normalized: float = 0.05
    """Thrust of the ground stream before take-off (PX4 needs a thrust in every setpoint)."""
    auto_arm_timeout_s: float = 90.0
    """In auto mode, how long from start-up the vehicle may stay unarmed before the flight is
    given up (exit NOT_ARMED), s. EKF2 on external vision alone needs 28-40 s after PX4 boots
    before it fuses vision (measured on PX4 v1.15.2 SIH), so the default covers a cold boot."""
    view_hz: float = 15.0
    """Snapshot rate to views (dashboard), Hz."""
    shutdown_timeout_s: float = 30.0
    """On a stop signal, how long to wait for the landing before closing anyway, s."""
    link_lost_exit_s: float = 10.0
    """Auto mode: after an abort for a lost link, exit when it stays lost this long, s."""
    tick_source: TickSource = TickSource.MOCAP
    """What starts a control tick."""
    tick_spin_s: float = 0.0015
    """Clock ticks: the last this-long before a deadline is busy-waited, s."""
    tick_phase_gain: float = 0.2
    """Mocap ticks: fraction of a pose's offset from its deadline the tick grid moves per tick."""
    tag_setpoints: bool = False
    """Bench: carry the mocap ``seq`` of the newest pose in SET_ATTITUDE_TARGET.time_boot_ms
    (PX4 ignores the field), so the mock can pair each setpoint with the pose that caused it."""
    counters_interval_s: float = 1.0
    """Link and mocap-gate counters are logged this often, s."""
    final_land_timeout_s: float = 2.0
    """Leaving with PX4 armed in OFFBOARD: how long to wait for the ACK of the land request, s."""

    def __post_init__(self) -> None:
        if self.controller not in LIVE_CONTROLLERS:
            raise UsageError(
                f"controller {self.controller!r}: unknown (allowed: {', '.join(LIVE_CONTROLLERS)})"
            )
        if self.tick_source not in TICK_SOURCES:
            raise UsageError(
                f"tick_source {self.tick_source!r}: unknown (allowed: {', '.join(TICK_SOURCES)})"
            )
        object.__setattr__(self, "tick_source", TickSource(self.tick_source))
        if not 0.0 <= self.tick_spin_s <= 0.01:
            raise UsageError(f"tick_spin_s = {self.tick_spin_s}: must be in [0, 0.01] s")
        if not (math.isfinite(self.auto_arm_timeout_s) and self.auto_arm_timeout_s > 0.0):
            raise UsageError(f"arm timeout {self.auto_arm_timeout_s!r} s: must be > 0")
        if not 0.0 <= self.tick_phase_gain <= 1.0:
            raise UsageError(f"tick_phase_gain = {self.tick_phase_gain}: must be in [0, 1]")
