"""The live ground station: mocap over zenoh in, PX4 offboard over MAVLink out, on the wall clock.

One asyncio loop (one ``asyncio.run``). Work:
- mocap: zenoh's thread hands each accepted pose to the loop (``post_to_loop``); the loop feeds
  the estimator, runs the control tick if the pose is the one the tick waits for (below),
  forwards the pose to PX4 as external vision (rate-limited in the link) and logs it;
- control tick at the mission's rate: flight state machine, then the pipeline (estimate
  predicted to the tick -> reference -> controller -> attitude mapping), then
  SET_ATTITUDE_TARGET (or SET_POSITION_TARGET_LOCAL_NED for the ``px4`` baseline);
- supervisor: global origin, PX4 parameter read-back, link and mocap counters to the log;
- views (dashboard): a snapshot at ``view_hz``; their commands come back through :meth:`submit`.

Selections (``select_mission`` with a mission file, ``select_controller`` with a name of
LIVE_CONTROLLERS) are honoured only on the ground and disarmed (``reconfigure_refusal``: the
state machine streams nothing there), else refused with the reason, like any other command.
An accepted one is built off the loop, on the service's build thread (a Tube-MPC designs its
tube: 0.1-0.3 s of CPU, during which poses, external vision and ticks go on), then swapped in
on the loop between two ticks in one step (:class:`ControlSetup`: settings, reference,
controller, pipeline, control period, mocap window), logged as a ``selection`` event (mission
name and text, controller and its config) and pushed to the views. Arming waits for it.

Tick timing (``LiveSettings.tick_source``):
- ``"mocap"`` (default): the tick for deadline D runs on the arrival of the first pose in
  [D - w, D + w] (w = half a mocap period), so the setpoint leaves a few hundred microseconds
  after the newest pose instead of up to a mocap period later; the deadline grid is pulled
  towards the arrivals (a phase lock, gain ``tick_phase_gain``), so with 120 Hz mocap and a
  30 Hz tick every fourth pose triggers one. No pose by D + w: the tick runs then, on the
  estimate predicted from the older pose. Period jitter is then the mocap stream's own.
- ``"clock"``: on absolute deadlines, asyncio sleep to ``tick_spin_s`` before the deadline and a
  busy wait for the rest (asyncio's sleep wakes up to ~1 ms late: epoll has a 1 ms timeout).
A tick that starts so late that the next one's window has passed counts the skipped deadlines as
missed. On a loaded host the OS scheduler, not this loop, is the limit: ``fly --realtime`` runs
the process under SCHED_FIFO (see groundstation/cli/fly.py).

Safety: setpoints are only ever sent from a fresh control tick; the state machine decides when
streaming stops, and it only stops in the air after PX4 reports AUTO.LAND (a hand-over on
purpose). A tick that raises still sends a level hover setpoint and counts as a controller
failure (the state machine hands to PX4 land after ``max_solver_fallbacks`` in a row). Every
exit path (end of mission, SIGINT/SIGTERM, errors) lands or hands to PX4 land first when
airborne, then closes the log; a second signal stops at once after asking PX4 to land.

Exit codes of :meth:`LiveService.run`: 0 trial flown and landed (operator mode: stopped on the
ground); 2 the flight ended early (failsafe or abort) with the vehicle landed and disarmed;
3 could not arm in auto mode; 4 stop requested but landing not confirmed in time; 5 link to PX4
lost in auto mode; 128 + signal number after a SIGINT/SIGTERM stop with the vehicle on the ground.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import math
import signal
import statistics
import time
from collections import deque
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from groundstation.config.calibration_dir import Calibration
from groundstation.config.mission_loader import load_mission
from groundstation.config.mocap_config import MocapConfig
from groundstation.core.controllers.base import PositionController
from groundstation.core.controllers.registry import make_controller
from groundstation.core.estimator import PoseEstimator
from groundstation.core.flight_fsm import (
    AIRBORNE,
    Action,
    FlightStateMachine,
    FsmConfig,
    FsmInputs,
    reconfigure_refusal,
)
from groundstation.core.live_view import (
    COMMAND_KINDS,
    SELECT_KINDS,
    LiveSnapshot,
    MissionView,
    OperatorCommand,
    mission_view,
)
from groundstation.core.maneuvers import LinearMove, ReferenceSource, landing_move, takeoff_move
from groundstation.core.missions import Mission, Reference
from groundstation.core.mocap_gate import MocapSample
from groundstation.core.params import GRAVITY_MPS2
from groundstation.core.pipeline import ControlPipeline, TickResult
from groundstation.core.rotations import euler_to_quat, yaw_of_quat
from groundstation.edges.mavlink.commands import MavResult
from groundstation.edges.mavlink.link_config import Px4LinkConfig
from groundstation.edges.mavlink.px4_link import Px4Link
from groundstation.edges.mavlink.telemetry import GlobalOrigin
from groundstation.edges.mcap_log import LogWriter, stamp
from groundstation.edges.mocap_zenoh import MocapSubscriber, post_to_loop
from groundstation.edges.realtime import to_normal_priority
from groundstation.edges.run_metadata import build_metadata
from groundstation.errors import GroundstationError, UsageError

_log = logging.getLogger(__name__)

LIVE_CONTROLLERS = ("tube-mpc", "mpc", "lqr", "pid", "px4")

TICK_SOURCES = ("mocap", "clock")
"""What starts a control tick: a pose arrival near the deadline, or the deadline itself."""

PX4_PARAMS = ("COM_OF_LOSS_T", "COM_OBL_RC_ACT", "EKF2_EV_CTRL", "EKF2_HGT_REF", "EKF2_EV_DELAY")

BAD_LINK_COUNTERS = (
    "bad_data",
    "truncated_datagrams",
    "unknown_messages",
    "foreign_address",
    "other_system",
    "other_vehicle",
    "other_component",
    "wrongly_targeted",
    "socket_errors",
    "callback_errors",
    "unmatched_acks",
)
"""Link counters that count bad input (reported as ``bad_input`` events when they grow)."""

BAD_MOCAP_COUNTERS = (
    "malformed",
    "non_finite",
    "bad_quaternion",
    "duplicate",
    "out_of_order",
    "stale",
    "future",
    "jump",
)
"""Mocap gate counters that count rejected poses."""

EXIT_OK = 0
EXIT_ENDED_EARLY = 2
EXIT_NOT_ARMED = 3
EXIT_SHUTDOWN_TIMEOUT = 4
EXIT_LINK_LOST = 5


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
    auto: bool = True
    """Fly without an operator: arm, take off, trial, land, then exit."""
    fsm: FsmConfig = field(default_factory=FsmConfig)
    """State machine timings."""
    takeoff_speed_mps: float = 0.5
    """Climb/transfer speed to the trial's start point, m/s."""
    landing_speed_mps: float = 0.4
    """Descent speed, m/s."""
    touchdown_height_m: float = 0.15
    """Landing below this height hands the position controller's descent to a touchdown loop
    (level, descent-rate control on thrust): the tube MPC keeps its nominal inside the tightened
    geofence, above the floor, and near the ground the air cushion holds any controller up, m."""
    touchdown_speed_mps: float = 0.25
    """Descent rate the touchdown loop holds, m/s."""
    touchdown_gain_per_s: float = 2.0
    """Its gain: commanded vertical acceleration per m/s of descent-rate error, 1/s."""
    ground_contact_m: float = 0.03
    """Below this height the touchdown loop counts ground contact and spools the thrust down to
    idle within ``spool_down_s`` (the state machine disarms after ``touchdown_hold_s``), m."""
    spool_down_s: float = 0.5
    """Thrust -> idle after ground contact, s."""
    mocap_stale_s: float = 0.1
    """A pose older than this (arrival) is stale, s."""
    ev_agreement_m: float = 0.25
    """PX4's local position must agree with mocap (horizontally) this well to count as fused, m."""
    min_battery_pct: float = 20.0
    """Arming is refused below this battery level, %."""
    idle_thrust_normalized: float = 0.05
    """Thrust of the ground stream before take-off (PX4 needs a thrust in every setpoint)."""
    auto_arm_timeout_s: float = 30.0
    """In auto mode, how long preflight may keep failing before the flight is given up, s."""
    view_hz: float = 15.0
    """Snapshot rate to views (dashboard), Hz."""
    shutdown_timeout_s: float = 30.0
    """On a stop signal, how long to wait for the landing before closing anyway, s."""
    link_lost_exit_s: float = 10.0
    """Auto mode: after an abort for a lost link, exit when it stays lost this long, s."""
    tick_source: str = "mocap"
    """"mocap" or "clock" (TICK_SOURCES; see the module docstring)."""
    tick_spin_s: float = 0.0015
    """Clock ticks: the last this-long before a deadline is busy-waited, s."""
    tick_phase_gain: float = 0.2
    """Mocap ticks: fraction of a pose's offset from its deadline the tick grid moves per tick."""
    tag_setpoints: bool = False
    """Bench: carry the mocap ``seq`` of the newest pose in SET_ATTITUDE_TARGET.time_boot_ms
    (PX4 ignores the field), so the mock can pair each setpoint with the pose that caused it."""
    counters_interval_s: float = 1.0
    """Link and mocap-gate counters are logged this often, s."""

    def __post_init__(self) -> None:
        if self.controller not in LIVE_CONTROLLERS:
            raise UsageError(
                f"controller {self.controller!r}: unknown (allowed: {', '.join(LIVE_CONTROLLERS)})"
            )
        if self.tick_source not in TICK_SOURCES:
            raise UsageError(
                f"tick_source {self.tick_source!r}: unknown (allowed: {', '.join(TICK_SOURCES)})"
            )
        if not 0.0 <= self.tick_spin_s <= 0.01:
            raise UsageError(f"tick_spin_s = {self.tick_spin_s}: must be in [0, 0.01] s")
        if not 0.0 <= self.tick_phase_gain <= 1.0:
            raise UsageError(f"tick_phase_gain = {self.tick_phase_gain}: must be in [0, 1]")


@dataclass
class LiveStats:
    """Timing figures of a run (also logged)."""

    period_s: float = 0.0
    """Nominal control period, s."""
    tick_t_s: list[float] = field(default_factory=list)
    """Start of every control tick, service clock, s."""
    tick_period_s: list[float] = field(default_factory=list)
    """Nominal period of the grid each tick ran on, s (changes with a selected mission's rate)."""
    tick_lateness_s: list[float] = field(default_factory=list)
    """Tick start minus its deadline, s (mocap ticks: the triggering pose's offset)."""
    step_latency_s: list[float] = field(default_factory=list)
    """Newest pose's arrival (on zenoh's thread) -> setpoint sent, s."""
    compute_s: list[float] = field(default_factory=list)
    """Tick start -> setpoint sent (state machine, estimate, controller, mapping), s."""
    missed_ticks: int = 0
    """Deadlines skipped because a tick came more than a period late."""
    mocap_ticks: int = 0
    """Ticks started by a pose arrival."""
    clock_ticks: int = 0
    """Ticks started by the clock (clock mode, or no pose arrived in the window)."""
    tick_errors: int = 0
    """Ticks that raised (a hover setpoint was sent instead)."""

    def period_jitter_s(self) -> list[float]:
        """|tick-to-tick period - nominal period| for every pair of consecutive ticks on the
        same grid, s (the pair across a change of rate measures the change, not jitter)."""
        if len(self.tick_t_s) < 2:
            return []
        dt = np.diff(np.asarray(self.tick_t_s))
        if len(self.tick_period_s) != len(self.tick_t_s):
            return [float(x) for x in np.abs(dt - self.period_s)]
        period = np.asarray(self.tick_period_s)
        same = period[1:] == period[:-1]
        return [float(x) for x in np.abs(dt - period[1:])[same]]


def _pct(xs: list[float], q: float) -> float | None:
    return float(np.percentile(np.asarray(xs), q)) if xs else None


@dataclass(frozen=True)
class ControlSetup:
    """What the control tick takes from the choice of mission and controller, built together so
    that the service swaps it in one step."""

    settings: LiveSettings
    """The settings, with this mission and controller."""
    reference: Reference
    """The mission's reference."""
    controller: PositionController | None
    """The position controller, built for the mission's rate and geofence (None for ``px4``)."""
    view: MissionView
    """The mission's static scene, for views."""


def build_setup(settings: LiveSettings) -> ControlSetup:
    """Reference, controller and scene of ``settings`` (CPU work only: a Tube-MPC designs its
    tube here, 0.1-0.3 s)."""
    controller = (
        None
        if settings.controller == "px4"
        else make_controller(
            settings.controller,
            settings.calibration.controllers,
            settings.calibration.params,
            settings.mission,
        )
    )
    return ControlSetup(
        settings=settings,
        reference=Reference(settings.mission),
        controller=controller,
        view=mission_view(settings.mission),
    )


@dataclass(frozen=True)
class Selection:
    """A selected mission and controller, built and ready to swap in."""

    setup: ControlSetup
    """What the control tick will use."""
    records: dict[str, dict[str, str]]
    """Its ``mission`` and ``controller`` metadata records, as a log's metadata has them (the
    controllers file's text, unchanged, left out)."""


def build_selection(current: LiveSettings, mission_path: str | None, controller: str) -> Selection:
    """Load ``mission_path`` (None: keep the current mission) and build ``controller`` for it.

    Runs on the service's build thread. A bad file raises MissionError (one line: file, field,
    value); a controller that cannot be built for the mission raises ConfigError/ValueError.
    """
    mission = current.mission if mission_path is None else load_mission(mission_path)
    settings = replace(current, mission=mission, controller=controller)
    setup = build_setup(settings)
    md = build_metadata(
        driver="live",
        mission=mission,
        params=settings.calibration.params,
        controller=controller,
        controller_config=_controller_config(settings),
        controllers_text="",
        seed=None,
        attitude="px4",
    )
    ctrl = {k: v for k, v in md["controller"].items() if k != "file_text"}
    return Selection(setup=setup, records={"mission": md["mission"], "controller": ctrl})


def _controller_config(s: LiveSettings) -> Any:
    return getattr(s.calibration.controllers, s.controller.replace("-", "_"), None)


@dataclass(frozen=True)
class _Building:
    """A selection on the build thread."""

    command: OperatorCommand
    """What asked for it."""
    what: str
    """"<controller> for <mission>", for messages."""
    future: asyncio.Future[Selection]
    """Its result, resolved on the loop."""


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    return text or type(exc).__name__


class LiveService:
    """The flight-day service. ``await run()`` once; ``submit`` is safe from any thread."""

    def __init__(
        self,
        settings: LiveSettings,
        *,
        views: list[Callable[[LiveSnapshot], None]] | None = None,
        mission_view: Callable[[MissionView], None] | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.s = settings
        self._clock = clock
        self._views = views or []
        self._mission_view = mission_view
        self.stats = LiveStats()
        self._sync_mocap = settings.tick_source == "mocap"
        # Set by _install (the mission's rate and the controller's choice decide them).
        self._period_s: float
        self._window_s: float
        self._reference: Reference
        self._controller: PositionController | None
        self._pipeline: ControlPipeline | None
        self._view: MissionView
        self._building: _Building | None = None
        self._build_pool: ThreadPoolExecutor | None = None
        self._deadline: float | None = None
        self._tick_trigger = ""
        self._tick_deadline = 0.0
        self._loop: asyncio.AbstractEventLoop | None = None
        self._fsm = FlightStateMachine(settings.fsm)
        self._commands: deque[OperatorCommand] = deque()
        self._inflight: dict[str, asyncio.Task[None]] = {}
        self._arm_result = ""
        self._preflight_id = 0
        self._last_result = ""
        self._done = asyncio.Event()
        self._exit_code = EXIT_OK
        self._stop_requested = False
        self._stop_signal: int | None = None
        self._stop_t = 0.0
        self._trial_t0: float | None = None
        self._trial_completed = False
        self._flew = False
        self._ended_by = ""
        self._abort_t: float | None = None
        self._phase = ""
        self._maneuver: ReferenceSource | None = None
        self._maneuver_t0 = 0.0
        self._touchdown_t0: float | None = None
        self._contact_t0: float | None = None
        self._touchdown_last = 0.0
        self._last_pose: MocapSample | None = None
        self._last_pose_arrival: float | None = None
        self._last_pose_handled: float | None = None
        self._last_tick: TickResult | None = None
        self._fallbacks_in_row = 0
        self._tube_violations = 0
        self._tube_violation = False
        self._params: dict[str, float] = {}
        self._param_warnings: list[str] = []
        self._params_done = False
        self._origin_sent = False
        self._ev_sent: deque[float] = deque()
        self._link_msgs: deque[float] = deque()
        self._reported_bad: dict[str, int] = {}
        self._operator = -1
        self._trial_ran = False
        self._auto_t0: float | None = None
        self._waiting_for = ""
        self._estimator = PoseEstimator(settings.calibration.controllers.estimator)
        self._log: LogWriter | None = None
        self._link: Px4Link | None = None
        self._mocap: MocapSubscriber | None = None
        self._install(build_setup(settings))

    def _install(self, setup: ControlSetup) -> None:
        """Make ``setup`` the one flown: settings, reference, controller, pipeline, and what the
        mission's rate decides (control period, the stats' period, the mocap tick window). In
        the constructor, and for a selection on the loop between two ticks."""
        s = setup.settings
        self.s = s
        self._reference = setup.reference
        self._controller = setup.controller
        self._view = setup.view
        # The estimator is the vehicle's, tuned by calibration, not by the mission: it keeps its
        # state, so the on-ground detector and the preflight checks stay fed across the swap.
        self._pipeline = (
            ControlPipeline(
                self._reference, setup.controller, self._estimator, s.calibration.params
            )
            if setup.controller is not None
            else None
        )
        self._period_s = 1.0 / s.mission.rate_hz
        self.stats.period_s = self._period_s
        # Half a mocap period (a pose always falls in a window this wide), at most half a tick.
        self._window_s = (
            min(0.5 / s.mocap.gate.expected_rate_hz, 0.5 * self._period_s)
            if self._sync_mocap
            else 0.0
        )
        # What the previous controller produced is not this one's: no stale nominal plan or tube
        # (a switch away from Tube-MPC must not leave its tube on the dashboard).
        self._last_tick = None
        self._tube_violation = False
        self._tube_violations = 0
        self._fallbacks_in_row = 0
        self._maneuver = None
        self._phase = ""

    @property
    def pipeline(self) -> ControlPipeline | None:
        """The control pipeline flown now (None for ``px4``); a selection replaces it."""
        return self._pipeline

    # ---- views -------------------------------------------------------------------------------

    def submit(self, cmd: OperatorCommand) -> None:
        """Queue an operator command (safe from any thread: posts into the service's loop)."""
        loop = self._loop
        if loop is None or loop.is_closed():
            return
        with contextlib.suppress(RuntimeError):
            loop.call_soon_threadsafe(self._commands.append, cmd)

    # ---- life ------------------------------------------------------------------------------------

    async def run(self) -> int:
        """Fly (auto) or serve an operator until stopped; returns the exit code."""
        self._loop = asyncio.get_running_loop()
        s = self.s
        self._log = LogWriter(
            s.log_path,
            build_metadata(
                driver="live",
                mission=s.mission,
                params=s.calibration.params,
                controller=s.controller,
                controller_config=_controller_config(s),
                controllers_text=s.calibration.controllers.text,
                seed=None,
                attitude="px4",
                extra={
                    "vehicle_url": s.link.url,
                    "tick_source": s.tick_source,
                    "control_rate_hz": repr(s.mission.rate_hz),
                },
            ),
        )
        for sig in (signal.SIGINT, signal.SIGTERM):
            with contextlib.suppress(NotImplementedError, RuntimeError):
                self._loop.add_signal_handler(sig, self.request_stop, int(sig))
        tasks: list[asyncio.Task[Any]] = []
        try:
            self._link = Px4Link(s.link, clock=self._clock, on_message=self._on_mav_message)
            try:
                await self._link.start()
            except OSError as exc:
                raise UsageError(
                    f"--vehicle {s.link.url}: cannot open the MAVLink socket "
                    f"({exc.strerror or exc}): is another ground station on that port?"
                ) from None
            self._mocap = MocapSubscriber(
                s.mocap, on_sample=post_to_loop(self._loop, self._on_mocap), clock=self._clock
            )
            self._mocap.start()
            self._event(
                "service_start",
                f"live: {s.mission.name} with {s.controller} on {s.link.url}, "
                f"{s.mission.rate_hz:g} Hz ticks on the {s.tick_source}",
            )
            self._show_mission()
            tasks = [
                asyncio.create_task(self._control_loop(), name="control"),
                asyncio.create_task(self._supervisor(), name="supervisor"),
                asyncio.create_task(self._view_loop(), name="views"),
            ]
            await self._done.wait()
        finally:
            for t in tasks:
                t.cancel()
            for t in tasks:
                with contextlib.suppress(asyncio.CancelledError, Exception):
                    await t
            if self._building is not None:
                self._building.future.cancel()
                self._building = None
            if self._build_pool is not None:
                self._build_pool.shutdown(wait=False, cancel_futures=True)
            await self._final_handover()
            self._event("service_stop", f"stopped in state {self._fsm.state}")
            if self._mocap is not None:
                self._mocap.close()
            if self._log is not None:
                self._log_counters(self._clock())
                self._write_stats()
            if self._link is not None:
                await self._link.close()
            if self._log is not None:
                self._log.close()
            for sig in (signal.SIGINT, signal.SIGTERM):
                with contextlib.suppress(NotImplementedError, RuntimeError, ValueError):
                    self._loop.remove_signal_handler(sig)
        return self._exit_code

    def request_stop(self, signum: int | None = None) -> None:
        """SIGINT/SIGTERM: land (or hand to PX4 land) if flying, then stop. A second request
        stops at once (PX4 is asked to land on the way out; its offboard-loss failsafe would
        land it anyway)."""
        if self._stop_requested:
            self._event("stop_forced", "second stop request: closing now", level=3)
            if self._exit_code == EXIT_OK:
                self._exit_code = 128 + signum if signum is not None else EXIT_ENDED_EARLY
            self._done.set()
            return
        self._stop_requested = True
        self._stop_signal = signum
        self._stop_t = self._clock()
        self._commands.append(OperatorCommand("stop"))
        name = signal.Signals(signum).name if signum is not None else "stop"
        self._event("stop_requested", f"{name}: landing before exit")

    async def _final_handover(self) -> None:
        """Leaving with PX4 armed in OFFBOARD (timeout, second signal): ask PX4 to land now
        rather than let its offboard-loss failsafe find out COM_OF_LOSS_T later."""
        armed, offboard, _, _ = self._px4_state()
        link = self._link
        if link is None or not armed or not offboard or not link.link_up():
            return
        self._event("final_handover", "exiting with PX4 armed in OFFBOARD: PX4 land", level=3)
        try:
            ack = await asyncio.wait_for(link.set_mode_land(), 2.0)
            self._event("command", f"px4_land: {ack.result.name}")
        except (TimeoutError, ConnectionError) as exc:
            self._event("command_failed", f"px4_land on exit: {exc}", level=4)

    # ---- mocap -----------------------------------------------------------------------------------

    def _on_mocap(self, sample: MocapSample) -> None:
        """On the loop thread: estimator, the control tick if it waits for this pose, external
        vision, log (in that order: the setpoint must not wait for logging)."""
        now = self._clock()
        self._last_pose = sample
        self._last_pose_arrival = sample.t_arrival_s
        self._last_pose_handled = now
        pose = sample.pose
        self._estimator.update(pose)
        if (
            self._sync_mocap
            and self._deadline is not None
            and now >= self._deadline - self._window_s
        ):
            self._run_tick(now, "mocap")
        if self._link is not None and self._link.send_vision_pose(pose):
            self._ev_sent.append(now)
        if self._log is not None:
            p, q = pose.p_world_m, pose.q_world_body
            self._log.write(
                f"/mocap/{sample.body}/pose",
                now,
                {
                    "timestamp": stamp(pose.t_s),
                    "frame_id": "world",
                    "pose": {
                        "position": {"x": p[0], "y": p[1], "z": p[2]},
                        "orientation": {"x": q[1], "y": q[2], "z": q[3], "w": q[0]},
                    },
                    "t_s": pose.t_s,
                    "arrival_t_s": sample.t_arrival_s,
                    "handled_t_s": now,
                    "latency_s": sample.latency_s,
                    "seq": sample.seq,
                },
            )

    # ---- MAVLink -----------------------------------------------------------------------------------

    def _on_mav_message(
        self, direction: str, name: str, fields: dict[str, Any], t_s: float
    ) -> None:
        if direction == "in":
            self._link_msgs.append(t_s)
        if self._log is not None:
            self._log.write(
                "/vehicle/telemetry",
                t_s,
                {"t_s": t_s, "name": name, "direction": direction, "fields": fields},
            )

    def _px4_state(self) -> tuple[bool, bool, bool, str]:
        """(armed, offboard, auto_land, mode name) from the newest HEARTBEAT."""
        if self._link is None:
            return False, False, False, ""
        hb = self._link.telemetry().heartbeat
        if hb is None:
            return False, False, False, ""
        name = hb.mode.name
        return hb.armed, name == "OFFBOARD", name == "AUTO.LAND", name

    async def _supervisor(self) -> None:
        """Origin, parameters, counters to the log."""
        link = self._link
        assert link is not None
        s = self.s
        next_counters = self._clock() + s.counters_interval_s
        while True:
            if link.vehicle is not None and not self._origin_sent:
                o = s.mocap.origin
                try:
                    await link.set_global_origin(GlobalOrigin(o.lat_deg, o.lon_deg, o.alt_m))
                    self._origin_sent = True
                    self._event(
                        "origin",
                        f"global origin set: {o.lat_deg:.6f}, {o.lon_deg:.6f}, {o.alt_m:.1f} m",
                    )
                except (TimeoutError, ConnectionError) as exc:
                    self._event("origin_failed", f"global origin: {exc}", level=3)
            if link.vehicle is not None and not self._params_done:
                await self._read_params(link)
            now = self._clock()
            if now >= next_counters:
                self._log_counters(now)
                next_counters = now + s.counters_interval_s
            await asyncio.sleep(0.2)

    async def _read_params(self, link: Px4Link) -> None:
        for name in PX4_PARAMS:
            if name in self._params:
                continue
            try:
                pv = await link.read_param(name)
                self._params[name] = float(pv.value)
            except (TimeoutError, ConnectionError) as exc:
                self._param_warnings.append(f"{name}: not read ({exc})")
        self._params_done = True
        self._param_warnings.extend(check_px4_params(self._params))
        for w in self._param_warnings:
            self._event("param_warning", w, level=3)
        self._event("params", ", ".join(f"{k}={v:g}" for k, v in self._params.items()))

    def _log_counters(self, now: float) -> None:
        """Link and mocap-gate counters as telemetry records; growth of a bad-input counter is
        also an event (``bad_input``), so bad input is both counted and logged."""
        if self._log is None:
            return
        grown: list[str] = []
        if self._link is not None:
            link = asdict(self._link.counters())
            self._log.write(
                "/vehicle/telemetry",
                now,
                {"t_s": now, "name": "LINK_COUNTERS", "direction": "local", "fields": link},
            )
            grown += self._grown("link", link, BAD_LINK_COUNTERS)
        if self._mocap is not None:
            for body in self.s.mocap.bodies:
                st = self._mocap.status(body)
                gate: dict[str, Any] = asdict(st.counters)
                gate.update(
                    body=body,
                    rate_hz=st.rate_hz,
                    callback_errors=self._mocap.callback_errors,
                )
                self._log.write(
                    "/vehicle/telemetry",
                    now,
                    {"t_s": now, "name": "MOCAP_GATE", "direction": "local", "fields": gate},
                )
                grown += self._grown(f"mocap {body}", gate, BAD_MOCAP_COUNTERS)
        if grown:
            self._event("bad_input", "counted and dropped: " + ", ".join(grown), level=3)

    def _grown(self, where: str, counts: dict[str, Any], names: tuple[str, ...]) -> list[str]:
        out = []
        for name in names:
            key = f"{where}.{name}"
            n = int(counts.get(name, 0))
            before = self._reported_bad.get(key, 0)
            if n > before:
                out.append(f"{where} {name} +{n - before} (total {n})")
                self._reported_bad[key] = n
        return out

    def _issue(self, request: str) -> None:
        if request in self._inflight or self._link is None:
            return
        task = asyncio.create_task(self._do_request(request), name=f"px4-{request}")
        self._inflight[request] = task
        task.add_done_callback(lambda _t: self._inflight.pop(request, None))

    async def _do_request(self, request: str) -> None:
        link = self._link
        assert link is not None
        preflight = self._preflight_id
        try:
            if request == "offboard":
                ack = await link.set_offboard()
            elif request == "arm":
                ack = await link.arm_until(self._clock() + self.s.fsm.arm_deadline_s)
                if preflight == self._preflight_id:
                    # An answer counts for the preflight that asked, not for a later one.
                    self._arm_result = (
                        "accepted"
                        if ack.result == MavResult.ACCEPTED
                        else f"rejected:{ack.result.name}"
                    )
            elif request == "disarm":
                ack = await link.disarm()
                if ack.result != MavResult.ACCEPTED and self._on_ground():
                    # On the ground PX4's land detector may not have caught up: force it.
                    ack = await link.disarm(force=True)
            elif request == "px4_land":
                ack = await link.set_mode_land()
            else:
                return
            self._event(
                "command",
                f"{request}: {ack.result.name}",
                level=2 if ack.result == MavResult.ACCEPTED else 3,
            )
        except (TimeoutError, ConnectionError) as exc:
            if request == "arm" and preflight == self._preflight_id:
                self._arm_result = f"rejected:{exc}"
            self._event("command_failed", f"{request}: {exc}", level=4)

    # ---- commands and selections ------------------------------------------------------------------

    def _next_command(self) -> str:
        """The next operator command for this tick's state machine ('' if none).

        Selections are started here (and built off the loop); an arm waits for a selection being
        built; a kind the service does not know is refused. The rest goes to the state machine.
        """
        if not self._commands:
            return ""
        cmd = self._commands.popleft()
        kind = cmd.kind
        if kind != "stop":
            self._last_result = ""
        if kind in SELECT_KINDS:
            self._start_selection(cmd)
            return ""
        if kind != "stop" and kind not in COMMAND_KINDS:
            self._refuse(kind, f"unknown command (allowed: {', '.join(COMMAND_KINDS)})")
            return ""
        if kind == "arm" and self._building is not None:
            self._refuse(
                kind, f"{self._building.what} is being built: try again when it is accepted"
            )
            return ""
        return kind

    def _refuse(self, kind: str, reason: str) -> None:
        self._last_result = f"{kind}: refused: {reason}"
        self._event("refused", self._last_result, level=3)

    def _selection_refusal(self) -> str:
        """Why the mission or controller cannot change now ('' if it can)."""
        if self._stop_requested:
            return "the service is stopping"
        reason = reconfigure_refusal(self._fsm.state, self._px4_state()[0])
        if reason:
            return reason
        if self._trial_t0 is not None:
            return "trial running: change it on the ground, disarmed"
        return ""

    def _start_selection(self, cmd: OperatorCommand) -> None:
        kind, arg = cmd.kind, cmd.arg.strip()
        reason = self._selection_refusal()
        if not reason and self._building is not None:
            reason = f"{self._building.what} is still being built: try again when it is done"
        if not reason and kind == "select_controller" and arg not in LIVE_CONTROLLERS:
            reason = f"unknown controller {arg!r} (allowed: {', '.join(LIVE_CONTROLLERS)})"
        if not reason and kind == "select_mission" and not arg:
            reason = "no mission file given"
        loop = self._loop
        if not reason and loop is None:
            reason = "the service is not running"
        if reason or loop is None:
            self._refuse(kind, reason)
            return
        mission_path = arg if kind == "select_mission" else None
        controller = arg if kind == "select_controller" else self.s.controller
        what = f"{controller} for {mission_path or self.s.mission.name}"
        if self._build_pool is None:
            self._build_pool = ThreadPoolExecutor(
                max_workers=1, thread_name_prefix="selection-build", initializer=to_normal_priority
            )
        future = loop.run_in_executor(
            self._build_pool, build_selection, self.s, mission_path, controller
        )
        self._building = _Building(cmd, what, future)
        self._last_result = f"{kind}: building {what}"
        self._event("selecting", f"{kind} {arg!r}: building {what}")
        future.add_done_callback(self._on_selection_built)

    def _on_selection_built(self, future: asyncio.Future[Selection]) -> None:
        """On the loop, between ticks: swap the built selection in, or refuse it."""
        building = self._building
        if building is None or building.future is not future or future.cancelled():
            return
        self._building = None
        kind = building.command.kind
        exc = future.exception()
        if isinstance(exc, GroundstationError | ValueError | ArithmeticError | OSError):
            # A bad mission file, or a controller that cannot be built for it: nothing changes.
            self._refuse(kind, _one_line(exc))
            return
        if exc is not None:
            _log.error("building %s failed", building.what, exc_info=exc)
            self._refuse(kind, f"building {building.what} failed: {_one_line(exc)}")
            return
        reason = self._selection_refusal()
        if reason:
            self._refuse(kind, f"{reason} (the state changed while it was built)")
            return
        self._apply_selection(kind, future.result())

    def _apply_selection(self, kind: str, selection: Selection) -> None:
        old_period_s = self._period_s
        self._install(selection.setup)
        if self._deadline is not None and self._period_s != old_period_s:
            # The tick grid restarts at the new rate (the stats keep the two grids apart).
            self._deadline = self._clock() + self._period_s
        m = self.s.mission
        summary = (
            f"mission {m.name} ({m.source}, {m.kind}, {m.rate_hz:g} Hz, {m.duration_s:g} s) "
            f"with {self.s.controller}"
        )
        self._last_result = f"{kind}: accepted: {summary}"
        self._event("selection", summary + "\n" + json.dumps(selection.records, sort_keys=True))
        self._show_mission()

    # ---- control -----------------------------------------------------------------------------------

    async def _sleep_until(self, t: float, *, spin: bool) -> None:
        remaining = t - self._clock()
        margin = self.s.tick_spin_s if spin else 0.0
        if remaining > margin:
            await asyncio.sleep(remaining - margin)
        if spin:
            # asyncio wakes up to ~1 ms late (epoll's ms timeout): busy-wait the last bit.
            while self._clock() < t:
                pass

    async def _control_loop(self) -> None:
        self._deadline = self._clock() + self._period_s
        while True:
            deadline = self._deadline
            await self._sleep_until(deadline + self._window_s, spin=not self._sync_mocap)
            if self._deadline != deadline:
                continue  # a pose arrival ran this tick while we slept
            self._run_tick(self._clock(), "clock")

    def _run_tick(self, now: float, trigger: str) -> None:
        """One control tick for the current deadline, then the next deadline."""
        deadline = self._deadline if self._deadline is not None else now
        st = self.stats
        st.tick_t_s.append(now)
        st.tick_period_s.append(self._period_s)
        st.tick_lateness_s.append(now - deadline)
        if trigger == "mocap":
            st.mocap_ticks += 1
        else:
            st.clock_ticks += 1
        self._tick_trigger = trigger
        self._tick_deadline = deadline
        try:
            self._tick(now)
        except Exception as exc:  # any bug: never leave offboard without setpoints by crashing
            self._on_tick_error(now, exc)
        nxt = deadline + self._period_s
        if trigger == "mocap":
            w = self._window_s
            nxt += self.s.tick_phase_gain * min(max(now - deadline, -w), w)
        after = self._clock()
        limit = nxt + self._window_s
        if after > limit:
            skipped = math.floor((after - limit) / self._period_s) + 1
            st.missed_ticks += skipped
            nxt += skipped * self._period_s
            self._event(
                "missed_ticks",
                f"tick at {now - deadline:+.3f} s from its deadline, done "
                f"{after - deadline:.3f} s after it: {skipped} deadline(s) skipped",
                level=3,
            )
        self._deadline = nxt

    def _on_tick_error(self, now: float, exc: Exception) -> None:
        self.stats.tick_errors += 1
        _log.error("control tick failed", exc_info=exc)
        self._event("tick_error", f"control tick raised {exc!r}: hover setpoint sent", level=4)
        self._fallbacks_in_row += 1
        if self._fsm.state in (*AIRBORNE, "hold", "px4_land") and self._link is not None:
            p = self.s.calibration.params
            yaw = self.s.mission.yaw_rad
            if self._last_pose is not None:
                yaw = yaw_of_quat(self._last_pose.q_world_body)
            with contextlib.suppress(ValueError, OSError):
                self._send_attitude(euler_to_quat(0.0, 0.0, yaw), p.hover_throttle)

    def _send_attitude(self, q: Any, thrust_normalized: float) -> None:
        assert self._link is not None
        tag = None
        if self.s.tag_setpoints and self._last_pose is not None:
            tag = self._last_pose.seq
        self._link.send_attitude_target(q, thrust_normalized, time_boot_ms=tag)

    def _on_ground(self) -> bool:
        est = self._estimator.estimate(self._clock())
        return est is not None and est.p_world_m[2] < 0.08 and abs(est.v_world_mps[2]) < 0.15

    def _fsm_inputs(self, now: float, cmd: str) -> FsmInputs:
        s = self.s
        link_up = self._link is not None and self._link.link_up()
        fresh = (
            self._last_pose_arrival is not None and now - self._last_pose_arrival < s.mocap_stale_s
        )
        armed, offboard, px4_land, _ = self._px4_state()
        est = self._estimator.estimate(now)
        start = self._reference.start_position()
        near = (
            est is not None
            and float(np.linalg.norm(est.p_world_m - start)) < s.fsm.arrive_tolerance_m
        )
        fence = s.mission.geofence
        inside = True
        if est is not None:
            p = est.p_world_m
            # Near the floor mocap noise and touchdown put z around 0: the fence's floor is loose.
            inside = all(fence.min_m[i] <= p[i] <= fence.max_m[i] for i in range(2)) and (
                fence.min_m[2] - 0.2 <= p[2] <= fence.max_m[2]
            )
        # Preflight matters only where arming is decided (and costs a tick's worth of work).
        ok, reason = (
            self._preflight(now, link_up, fresh)
            if self._fsm.state in ("idle", "landed", "preflight")
            else (True, "")
        )
        return FsmInputs(
            now_s=now,
            link_up=link_up,
            mocap_fresh=fresh,
            preflight_ok=ok,
            preflight_reason=reason,
            armed=armed,
            offboard=offboard,
            px4_landing=px4_land,
            near_start=near,
            trial_done=self._trial_t0 is not None and now - self._trial_t0 >= s.mission.duration_s,
            on_ground=self._on_ground(),
            geofence_ok=inside,
            solver_fallbacks_in_row=self._fallbacks_in_row,
            command=cmd,
            arm_result=self._arm_result,
        )

    def _preflight(self, now: float, link_up: bool, fresh: bool) -> tuple[bool, str]:
        if not link_up:
            return False, "no PX4 heartbeat"
        if not fresh:
            return False, "no fresh mocap"
        if self._mocap is not None:
            body = self.s.mocap.bodies[0]
            st = self._mocap.status(body)
            if not st.window_full:
                return False, "mocap rate not measured yet (stream younger than its rate window)"
            if not st.rate_ok:
                return (
                    False,
                    f"mocap rate {st.rate_hz:.0f} Hz below {self.s.mocap.gate.min_rate_hz:.0f} Hz",
                )
        if not self._origin_sent:
            return False, "global origin not set yet"
        if not self._params_done:
            return False, "PX4 parameters not read yet"
        tel = self._link.telemetry() if self._link is not None else None
        lp = tel.local_position if tel is not None else None
        if lp is None or now - lp.t_s > 0.5 or self._last_pose is None:
            return False, "PX4 reports no local position (external vision not fused)"
        d = float(np.linalg.norm(lp.p_world_m[:2] - self._last_pose.p_world_m[:2]))
        if d > self.s.ev_agreement_m:
            return False, f"PX4 local position {d:.2f} m from mocap (vision not fused yet)"
        bat = tel.battery if tel is not None else None
        if (
            bat is not None
            and bat.remaining_fraction >= 0
            and 100 * bat.remaining_fraction < self.s.min_battery_pct
        ):
            return (
                False,
                f"battery {100 * bat.remaining_fraction:.0f} % below {self.s.min_battery_pct:.0f} %",
            )
        return True, ""

    def _auto_command(self, now: float, state: str) -> None:
        """Auto mode plays the operator: arm, take off; gives up if preflight never passes."""
        if (
            not self.s.auto
            or self._commands
            or self._stop_requested
            or self._flew
            or self._building is not None
        ):
            return
        if self._auto_t0 is None:
            self._auto_t0 = now
        if state == "idle":
            link_up = self._link is not None and self._link.link_up()
            fresh = (
                self._last_pose_arrival is not None
                and now - self._last_pose_arrival < self.s.mocap_stale_s
            )
            ok, reason = self._preflight(now, link_up, fresh)
            if now - self._auto_t0 > self.s.auto_arm_timeout_s:
                self._event(
                    "auto_gave_up",
                    f"could not arm: {self._last_result or reason or 'preflight failing'}",
                    level=4,
                )
                self._exit_code = EXIT_NOT_ARMED
                self._done.set()
                return
            if ok:
                self._commands.append(OperatorCommand("arm"))
            elif reason != self._waiting_for:
                # Said once per reason, not refused at every tick.
                self._event("preflight_wait", f"waiting to arm: {reason}")
            self._waiting_for = reason
        elif state == "armed":
            self._commands.append(OperatorCommand("takeoff"))

    def _tick(self, now: float) -> None:
        t0 = time.perf_counter()
        self._auto_command(now, self._fsm.state)
        inputs = self._fsm_inputs(now, self._next_command())
        prev_state = self._fsm.state
        action = self._fsm.update(inputs)
        state = self._fsm.state
        if state != prev_state:
            self._on_state_change(now, prev_state, state, inputs, action)
        if action.event:
            self._event("fsm", action.event, level=3 if action.event.startswith("fault") else 2)
        if action.refusal:
            self._last_result = action.refusal
            self._event("refused", action.refusal, level=3)
        elif inputs.command and inputs.command != "stop":
            self._last_result = f"{inputs.command}: accepted"
        if action.request:
            self._issue(action.request)
        if action.start_trial:
            self._trial_t0 = now
            self._trial_ran = True
            self._event("trial_start", f"trial {self.s.mission.name} starts")
        if self._trial_t0 is not None and state not in ("trial", "hold"):
            # A mocap hold pauses nothing: the mission clock runs on, the trial resumes after it.
            self._event("trial_end", f"trial {self.s.mission.name} ends ({action.event})")
            self._trial_t0 = None
        self._stream(now, action, t0)
        self._maybe_finish(now, state)

    def _on_state_change(
        self, now: float, prev: str, state: str, inputs: FsmInputs, action: Action
    ) -> None:
        self._event("state", f"{prev} -> {state}", extra_kind=f"state:{state}")
        if prev == "preflight" or state == "preflight":
            self._arm_result = ""
            self._preflight_id += 1
            arming = self._inflight.get("arm")
            if arming is not None and prev == "preflight":
                arming.cancel()  # its answer would belong to a preflight that is over
        if state in AIRBORNE:
            self._flew = True
        if prev == "trial" and state == "landing" and inputs.trial_done:
            self._trial_completed = True
        if state in ("px4_land", "abort") and not self._ended_by:
            self._ended_by = action.event or state
        self._abort_t = now if state == "abort" else None

    def _maybe_finish(self, now: float, state: str) -> None:
        armed = self._px4_state()[0]
        on_ground = state in ("landed", "idle") and not armed
        link_up = self._link is not None and self._link.link_up()
        if self._stop_requested:
            if on_ground:
                if self._stop_signal is not None:
                    self._exit_code = 128 + self._stop_signal
                elif self._flew and not self._trial_completed:
                    self._exit_code = EXIT_ENDED_EARLY
                self._done.set()
            elif now - self._stop_t > self.s.shutdown_timeout_s:
                self._event(
                    "shutdown_timeout", "landing not confirmed in time: closing anyway", level=4
                )
                self._exit_code = EXIT_SHUTDOWN_TIMEOUT
                self._done.set()
            return
        if not self.s.auto:
            return
        if self._flew and on_ground:
            self._exit_code = EXIT_OK if self._trial_completed else EXIT_ENDED_EARLY
            if self._exit_code != EXIT_OK:
                self._event("flight_ended_early", f"landed after: {self._ended_by}", level=3)
            self._done.set()
        elif (
            state == "abort"
            and not link_up
            and self._abort_t is not None
            and now - self._abort_t > self.s.link_lost_exit_s
        ):
            self._event(
                "link_lost_exit",
                f"no link to PX4 for {self.s.link_lost_exit_s:g} s after the abort: exiting "
                "(PX4's offboard-loss failsafe has the vehicle)",
                level=4,
            )
            self._exit_code = EXIT_LINK_LOST
            self._done.set()

    def _stream(self, now: float, action: Action, t0: float) -> None:
        kind = action.stream
        link = self._link
        if kind != "landing":
            self._touchdown_t0 = self._contact_t0 = None
        if link is None or kind == "none":
            self._phase = kind
            return
        p = self.s.calibration.params
        est = self._estimator.estimate(now)
        yaw = self.s.mission.yaw_rad
        if kind == "landing" and est is not None and self._pipeline is not None:
            thrust_td = self._touchdown_thrust(
                now, float(est.p_world_m[2]), float(est.v_world_mps[2])
            )
            if thrust_td is not None:
                q = euler_to_quat(0.0, 0.0, yaw_of_quat(est.q_world_body))
                self._send_attitude(q, thrust_td)
                self._phase = kind
                self._log_setpoint(
                    now, q, p.normalized_to_thrust_n(thrust_td), thrust_td, "touchdown"
                )
                return
        if kind in ("ground", "hold") or est is None:
            # Level at the mission's heading; idle thrust on the ground, hover thrust in a hold.
            q = euler_to_quat(0.0, 0.0, yaw if est is None else yaw_of_quat(est.q_world_body))
            thrust = self.s.idle_thrust_normalized if kind == "ground" else p.hover_throttle
            if self._controller is None and kind == "ground" and est is not None:
                link.send_position_target(est.p_world_m, yaw)
            else:
                self._send_attitude(q, thrust)
            self._phase = kind
            self._log_setpoint(now, q, p.normalized_to_thrust_n(thrust), thrust, kind)
            return
        ref, ref_t = self._reference_for(kind, now, est.p_world_m)
        if self._pipeline is None:
            r = ref.sample(ref_t)
            link.send_position_target(r.p_world_m, r.yaw_rad, r.v_world_mps, r.a_world_mps2)
            self._log_reference(
                now, ref_t, r.p_world_m, r.v_world_mps, r.a_world_mps2, r.yaw_rad, kind
            )
            self.stats.compute_s.append(time.perf_counter() - t0)
            return
        res = self._pipeline.tick(now, ref_t, ref)
        if res is None:
            return
        thrust_norm = p.thrust_n_to_normalized(res.setpoint.thrust_n)
        self._send_attitude(res.setpoint.q_world_body, thrust_norm)
        sent = self._clock()
        self.stats.compute_s.append(time.perf_counter() - t0)
        if self._last_pose_arrival is not None:
            self.stats.step_latency_s.append(sent - self._last_pose_arrival)
        self._last_tick = res
        status = res.output.diagnostics.status
        self._fallbacks_in_row = self._fallbacks_in_row + 1 if status.startswith("fallback") else 0
        self._check_tube(res)
        self._log_tick(now, ref_t, res, thrust_norm, kind, sent)

    def _touchdown_thrust(self, now: float, z_m: float, vz_mps: float) -> float | None:
        """Normalized thrust of the touchdown loop once the landing is below
        ``touchdown_height_m`` (None above it; level attitude goes with it).

        Descent: a_z = k (-v_td - v_z), thrust = hover (1 + a_z / g), a_z within +-0.3 g.
        After ground contact: that thrust falls linearly to idle over ``spool_down_s``.
        """
        s = self.s
        if self._touchdown_t0 is None:
            if z_m >= s.touchdown_height_m:
                return None
            self._touchdown_t0 = now
            self._event(
                "touchdown",
                f"landing below {s.touchdown_height_m:g} m: descending at "
                f"{s.touchdown_speed_mps:g} m/s to the ground",
            )
        hover = s.calibration.params.hover_throttle
        idle = s.idle_thrust_normalized
        if self._contact_t0 is None and z_m < s.ground_contact_m:
            self._contact_t0 = now
        if self._contact_t0 is not None:
            left = max(0.0, 1.0 - (now - self._contact_t0) / s.spool_down_s)
            return max(idle, left * self._touchdown_last)
        a_z = s.touchdown_gain_per_s * (-s.touchdown_speed_mps - vz_mps)
        a_z = min(max(a_z, -0.3 * GRAVITY_MPS2), 0.3 * GRAVITY_MPS2)
        self._touchdown_last = min(1.0, max(idle, hover * (1.0 + a_z / GRAVITY_MPS2)))
        return self._touchdown_last

    def _reference_for(
        self, kind: str, now: float, p_now: np.ndarray
    ) -> tuple[ReferenceSource, float]:
        if kind == "trial" and self._trial_t0 is not None:
            return self._reference, now - self._trial_t0
        if kind != self._phase or self._maneuver is None:
            self._maneuver_t0 = now
            if kind == "takeoff":
                self._maneuver = takeoff_move(
                    p_now,
                    self._reference.start_position(),
                    self.s.takeoff_speed_mps,
                    self.s.mission.yaw_rad,
                    0.0,
                )
            else:
                self._maneuver = landing_move(
                    p_now, self.s.landing_speed_mps, self.s.mission.yaw_rad, 0.0
                )
            if self._controller is not None:
                self._controller.reset()
        self._phase = kind
        return self._maneuver, now - self._maneuver_t0

    def _check_tube(self, res: TickResult) -> None:
        d = res.output.diagnostics
        if d.tube_halfwidth_m is None or d.nominal_p_world_m is None or self._last_pose is None:
            self._tube_violation = False
            return
        err = np.abs(self._last_pose.p_world_m - d.nominal_p_world_m[0])
        self._tube_violation = bool(np.any(err > d.tube_halfwidth_m))
        if self._tube_violation:
            self._tube_violations += 1

    # ---- logging ---------------------------------------------------------------------------------

    def _event(
        self, kind: str, message: str, level: int = 2, extra_kind: str | None = None
    ) -> None:
        _log.info("%s: %s", kind, message)
        if self._log is not None:
            self._log.event(self._clock(), extra_kind or kind, message, level)

    def _log_setpoint(
        self, now: float, q: Any, thrust_n: float, thrust_norm: float, kind: str
    ) -> None:
        if self._log is not None:
            self._log.write(
                "/control/setpoint",
                now,
                {
                    "t_s": now,
                    "a_world_mps2": [0.0, 0.0, 0.0],
                    "q_world_body": q,
                    "thrust_n": thrust_n,
                    "thrust_normalized": thrust_norm,
                    "phase": kind,
                },
            )

    def _log_reference(
        self, now: float, ref_t: float, p: Any, v: Any, a: Any, yaw: float, kind: str
    ) -> None:
        if self._log is None:
            return
        mission_t = ref_t if kind == "trial" else -1.0
        self._log.write(
            "/reference",
            now,
            {
                "t_s": now,
                "mission_t_s": mission_t,
                "p_world_m": p,
                "v_world_mps": v,
                "a_world_mps2": a,
                "yaw_rad": yaw,
                "phase": kind,
            },
        )

    def _log_tick(
        self, now: float, ref_t: float, res: TickResult, thrust_norm: float, kind: str, sent: float
    ) -> None:
        log = self._log
        if log is None:
            return
        e, pv, d = res.estimate, res.preview, res.output.diagnostics
        log.write(
            "/estimate",
            now,
            {
                "t_s": now,
                "p_world_m": e.p_world_m,
                "v_world_mps": e.v_world_mps,
                "q_world_body": e.q_world_body,
            },
        )
        self._log_reference(
            now,
            ref_t,
            pv.p_world_m[0],
            pv.v_world_mps[0],
            pv.a_world_mps2[0],
            float(pv.yaw_rad[0]),
            kind,
        )
        log.write(
            "/control/setpoint",
            now,
            {
                "t_s": now,
                "a_world_mps2": res.output.a_world_mps2,
                "q_world_body": res.setpoint.q_world_body,
                "thrust_n": res.setpoint.thrust_n,
                "thrust_normalized": thrust_norm,
                "phase": kind,
            },
        )
        arrival = self._last_pose_arrival
        pose = self._last_pose
        log.write(
            "/control/diagnostics",
            now,
            {
                "t_s": now,
                "controller": self.s.controller,
                "status": d.status,
                "cost": d.cost,
                "iterations": d.iterations,
                "solve_time_s": d.solve_time_s,
                "fallback_count": d.fallback_count,
                "step_latency_s": sent - arrival if arrival is not None else None,
                "tube_violation": self._tube_violation,
                "tick_trigger": self._tick_trigger,
                "deadline_t_s": self._tick_deadline,
                "sent_t_s": sent,
                "pose_seq": pose.seq if pose is not None else None,
                "pose_arrival_t_s": arrival,
                "pose_handled_t_s": self._last_pose_handled,
            },
        )
        if d.nominal_p_world_m is not None:
            log.write(
                "/control/nominal",
                now,
                {
                    "t_s": now,
                    "p_world_m": d.nominal_p_world_m,
                    "v_world_mps": d.nominal_v_world_mps
                    if d.nominal_v_world_mps is not None
                    else [],
                },
            )
        if d.tube_halfwidth_m is not None:
            center = d.nominal_p_world_m[0] if d.nominal_p_world_m is not None else e.p_world_m
            log.write(
                "/control/tube",
                now,
                {"t_s": now, "halfwidth_m": d.tube_halfwidth_m, "center_world_m": center},
            )

    def _write_stats(self) -> None:
        t = timing_summary(self.stats)
        msg = (
            f"ticks {t['ticks']} ({t['mocap_ticks']} on a pose, {t['clock_ticks']} on the "
            f"clock), missed {t['missed_ticks']}, errors {t['tick_errors']}, period jitter "
            f"p50/p99 {_ms(t['period_jitter_p50_s'])}/{_ms(t['period_jitter_p99_s'])} ms, "
            f"step latency p50/p99 {_ms(t['step_latency_p50_s'])}/"
            f"{_ms(t['step_latency_p99_s'])} ms"
        )
        self._event("timing", msg)

    # ---- views ------------------------------------------------------------------------------------

    def mission_view(self) -> MissionView:
        """The static scene of the mission (reference path, geofence, fan)."""
        return self._view

    def _show_mission(self) -> None:
        if self._mission_view is None:
            return
        try:
            self._mission_view(self._view)
        except Exception:  # a view must never disturb the flight
            _log.exception("mission view update failed")

    def snapshot(self, now: float) -> LiveSnapshot:
        """The live state for views."""
        armed, _, _, mode = self._px4_state()
        pose = self._last_pose
        res = self._last_tick
        d = res.output.diagnostics if res is not None else None
        tel = self._link.telemetry() if self._link is not None else None
        bat = tel.battery if tel is not None else None
        for dq in (self._ev_sent, self._link_msgs):
            while dq and now - dq[0] > 1.0:
                dq.popleft()
        mocap_rate = 0.0
        if self._mocap is not None:
            mocap_rate = self._mocap.status(self.s.mocap.bodies[0]).rate_hz
        ref_p = res.preview.p_world_m[0] if res is not None else None
        return LiveSnapshot(
            t_s=now,
            flight_state=self._fsm.state,
            mission_name=self.s.mission.name,
            controller=self.s.controller,
            p_world_m=_vec(pose.p_world_m) if pose is not None else None,
            q_world_body=_quat(pose.q_world_body) if pose is not None else None,
            reference_p_world_m=_vec(ref_p) if ref_p is not None else None,
            nominal_p_world_m=tuple(_vec(r) for r in d.nominal_p_world_m)
            if d is not None and d.nominal_p_world_m is not None
            else (),
            tube_halfwidth_m=_vec(d.tube_halfwidth_m)
            if d is not None and d.tube_halfwidth_m is not None
            else None,
            tube_violation=self._tube_violation,
            tube_violations=self._tube_violations,
            position_error_m=_vec(pose.p_world_m - ref_p)
            if pose is not None and ref_p is not None
            else None,
            thrust_n=res.setpoint.thrust_n if res is not None else None,
            solve_time_s=d.solve_time_s if d is not None else None,
            link_up=self._link is not None and self._link.link_up(),
            link_rate_hz=float(len(self._link_msgs)),
            mocap_rate_hz=mocap_rate,
            ev_rate_hz=float(len(self._ev_sent)),
            px4_mode=mode,
            armed=armed,
            battery_pct=100.0 * bat.remaining_fraction
            if bat is not None and bat.remaining_fraction >= 0
            else None,
            operator_client_id=self._operator,
            last_command_result=self._last_result,
            mission_source=self.s.mission.source,
        )

    async def _view_loop(self) -> None:
        period = 1.0 / self.s.view_hz
        while True:
            await asyncio.sleep(period)
            if not self._views:
                continue
            snap = self.snapshot(self._clock())
            for view in self._views:
                try:
                    view(snap)
                except Exception:  # a view must never disturb the flight
                    _log.exception("view update failed")


def _vec(a: Any) -> tuple[float, float, float]:
    return (float(a[0]), float(a[1]), float(a[2]))


def _quat(a: Any) -> tuple[float, float, float, float]:
    return (float(a[0]), float(a[1]), float(a[2]), float(a[3]))


def _ms(v: float | None) -> str:
    return "n/a" if v is None else f"{1e3 * v:.2f}"


def check_px4_params(params: dict[str, float]) -> list[str]:
    """Warnings for PX4 parameters that make offboard in a mocap lab unsafe or not work."""
    w = []
    if "COM_OF_LOSS_T" in params and params["COM_OF_LOSS_T"] > 1.0:
        w.append(
            f"COM_OF_LOSS_T = {params['COM_OF_LOSS_T']:g} s: offboard loss is detected late (want <= 1 s)"
        )
    if "COM_OBL_RC_ACT" in params and int(params["COM_OBL_RC_ACT"]) not in (4, 7):
        w.append(
            f"COM_OBL_RC_ACT = {params['COM_OBL_RC_ACT']:g}: offboard-loss action is not Land (4)"
        )
    if "EKF2_EV_CTRL" in params and (int(params["EKF2_EV_CTRL"]) & 3) != 3:
        w.append(
            f"EKF2_EV_CTRL = {params['EKF2_EV_CTRL']:g}: EKF2 does not fuse vision position (want bits 0 and 1)"
        )
    if "EKF2_HGT_REF" in params and int(params["EKF2_HGT_REF"]) != 3:
        w.append(f"EKF2_HGT_REF = {params['EKF2_HGT_REF']:g}: height reference is not vision (3)")
    if "EKF2_EV_DELAY" in params and params["EKF2_EV_DELAY"] > 50.0:
        w.append(
            f"EKF2_EV_DELAY = {params['EKF2_EV_DELAY']:g} ms: larger than a mocap link's delay"
        )
    return w


def timing_summary(stats: LiveStats) -> dict[str, Any]:
    """Medians and p99 of the run's timing figures (fly --json, bench, notes)."""
    jitter = stats.period_jitter_s()
    return {
        "ticks": len(stats.tick_t_s),
        "mocap_ticks": stats.mocap_ticks,
        "clock_ticks": stats.clock_ticks,
        "missed_ticks": stats.missed_ticks,
        "tick_errors": stats.tick_errors,
        "period_s": stats.period_s,
        "period_jitter_p50_s": _pct(jitter, 50),
        "period_jitter_p99_s": _pct(jitter, 99),
        "lateness_p50_s": _pct(stats.tick_lateness_s, 50),
        "lateness_p99_s": _pct(stats.tick_lateness_s, 99),
        "step_latency_p50_s": _pct(stats.step_latency_s, 50),
        "step_latency_p99_s": _pct(stats.step_latency_s, 99),
        "compute_median_s": statistics.median(stats.compute_s) if stats.compute_s else None,
        "compute_p99_s": _pct(stats.compute_s, 99),
    }


__all__ = [
    "LIVE_CONTROLLERS",
    "TICK_SOURCES",
    "LinearMove",
    "LiveService",
    "LiveSettings",
    "LiveStats",
    "check_px4_params",
    "timing_summary",
]
