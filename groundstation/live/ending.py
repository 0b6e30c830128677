"""When a live run ends, and with which exit code (pure)."""

from __future__ import annotations

from dataclasses import dataclass

from groundstation.core.flight_fsm import GROUND_STATES, FlightState
from groundstation.live.events import Event
from groundstation.live.settings import ExitCode, LiveSettings


@dataclass(frozen=True)
class StopRequest:
    """A stop asked for (SIGINT/SIGTERM, or the caller)."""

    t_s: float
    """When, s."""
    signal: int | None
    """The signal number (None: not a signal)."""


@dataclass(frozen=True)
class RunEnd:
    """The run is over."""

    code: int
    """Exit code (an :class:`ExitCode`, or 128 + signal)."""
    event: Event | None = None
    """What to log about it (None: nothing)."""


def with_log_failure(code: int, log_failed: bool) -> int:
    """The exit code once the log is closed: LOG_FAILED where the run would have exited OK and
    its log failed; the flight's own outcome (ended early, a signal stop...) otherwise."""
    return ExitCode.LOG_FAILED if log_failed and code == ExitCode.OK else code


def run_end(
    s: LiveSettings,
    now_s: float,
    state: FlightState,
    *,
    armed: bool,
    link_up: bool,
    stop: StopRequest | None,
    flew: bool,
    trial_completed: bool,
    ended_by: str,
    abort_t_s: float | None,
) -> RunEnd | None:
    """The end of the run at ``now_s`` (None: it goes on)."""
    on_ground = state in GROUND_STATES and not armed
    if stop is not None:
        if on_ground:
            if stop.signal is not None:
                return RunEnd(128 + stop.signal)
            return RunEnd(ExitCode.ENDED_EARLY if flew and not trial_completed else ExitCode.OK)
        if now_s - stop.t_s > s.shutdown_timeout_s:
            why = "landing not confirmed in time: closing anyway"
            return RunEnd(ExitCode.SHUTDOWN_TIMEOUT, Event("shutdown_timeout", why, 4))
        return None
    if not s.auto:
        return None
    if flew and on_ground:
        if trial_completed:
            return RunEnd(ExitCode.OK)
        return RunEnd(
            ExitCode.ENDED_EARLY, Event("flight_ended_early", f"landed after: {ended_by}", 3)
        )
    if (
        state == FlightState.ABORT
        and not link_up
        and abort_t_s is not None
        and now_s - abort_t_s > s.link_lost_exit_s
    ):
        return RunEnd(
            ExitCode.LINK_LOST,
            Event(
                "link_lost_exit",
                f"no link to PX4 for {s.link_lost_exit_s:g} s after the abort: exiting "
                "(PX4's offboard-loss failsafe has the vehicle)",
                4,
            ),
        )
    return None
