"""The live ground station: mocap over zenoh in, PX4 offboard over MAVLink out, on the wall clock.

One asyncio loop (one ``asyncio.run``); this module wires the parts and owns their life:
- mocap: zenoh's thread hands each accepted pose to the loop (``post_to_loop``); the loop feeds
  the estimator, runs the control tick if the pose is the one the tick waits for
  (:mod:`.scheduler`), forwards the pose to PX4 as external vision (rate-limited in the link)
  and logs it, in that order: the setpoint must not wait for logging;
- control tick (:mod:`.tick`) at the mission's rate: state machine, pipeline, touchdown loop;
  its setpoint goes out through the link's guarded call (maximum setpoint age), its PX4 request
  through :mod:`.requests`; in auto mode :mod:`.operator` plays the operator;
- supervisor (:mod:`.supervisor`): global origin, PX4 parameter read-back, counters;
- views (dashboard): a snapshot at ``view_hz``; their commands come back through :meth:`submit`;
  selections (:mod:`.selection`) are built off the loop and swapped in between two ticks.

Safety: a tick that raises still sends a level hover setpoint and counts as a controller
failure (the state machine hands to PX4 land after ``max_solver_fallbacks`` in a row). Every
exit path (end of mission, SIGINT/SIGTERM, errors) lands or hands to PX4 land first when
airborne, then closes the log; a second signal stops at once after asking PX4 to land. Exit
codes: :class:`.settings.ExitCode`, or 128 + signal number after a signal stop on the ground.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import signal
import time
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

from groundstation.core.estimator import PoseEstimator
from groundstation.core.flight_fsm import FlightState, reconfigure_refusal
from groundstation.core.live_view import (
    CommandKind,
    LiveSnapshot,
    MissionView,
    OperatorCommand,
)
from groundstation.core.mocap_gate import MocapSample
from groundstation.core.pipeline import ControlPipeline
from groundstation.core.signals import AttitudeSetpoint
from groundstation.edges.mavlink.px4_link import Px4Link
from groundstation.edges.mavlink.px4_modes import is_pilot_mode
from groundstation.edges.mavlink.wire import LandedState
from groundstation.edges.mcap_log import LogWriter
from groundstation.edges.mocap_zenoh import MocapSubscriber, post_to_loop
from groundstation.errors import LogError, UsageError
from groundstation.live.commands import CommandDesk
from groundstation.live.ending import StopRequest, run_end, with_log_failure
from groundstation.live.events import Event
from groundstation.live.operator import AutoOperator
from groundstation.live.preflight import PreflightRefusal, preflight_check
from groundstation.live.records import (
    LiveTickLog,
    LogSink,
    NamespacedLog,
    TickTiming,
    live_metadata,
    pose_message,
)
from groundstation.live.requests import Px4Requests
from groundstation.live.scheduler import TickScheduler, TickTrigger
from groundstation.live.selection import (
    Selection,
    build_selection,
    build_setup,
)
from groundstation.live.settings import (
    LIVE_CONTROLLERS,
    TICK_SOURCES,
    ExitCode,
    LiveSettings,
)
from groundstation.live.stats import LiveStats, timing_summary, timing_text
from groundstation.live.supervisor import Supervisor
from groundstation.live.tick import (
    PREFLIGHT_STATES,
    ControlTick,
    Output,
    Px4State,
    Sent,
    TickInputs,
)
from groundstation.live.view_feed import RateWindow, ViewFeed
from groundstation.live.views import live_snapshot
from groundstation.live.vision import send_vision, vision_link_config

if TYPE_CHECKING:
    import zenoh

_log = logging.getLogger(__name__)


class LiveService:
    """The flight-day service. ``await run()`` once; ``submit`` is safe from any thread.

    Alone (``fly``) it owns everything it uses. A fleet (:mod:`.fleet`) runs one per vehicle in
    one loop and injects what they share: ``log`` (the vehicle's namespaced view of the fleet's
    writer: the service then neither creates nor closes a log), ``zenoh_session`` (its mocap
    subscriber's, not closed by it), ``handle_signals=False`` (the fleet has the one handler)
    and ``auto_operator=False`` (the fleet plays the operator; with ``settings.auto`` the run
    still ends by itself once the vehicle is down after its flight, as an auto run does).
    """

    def __init__(
        self,
        settings: LiveSettings,
        *,
        views: list[Callable[[LiveSnapshot], None]] | None = None,
        mission_view: Callable[[MissionView], None] | None = None,
        clock: Callable[[], float] = time.monotonic,
        log: NamespacedLog | None = None,
        zenoh_session: zenoh.Session | None = None,
        handle_signals: bool = True,
        auto_operator: bool = True,
    ) -> None:
        self.s = settings
        self._sink = log
        self._frame_prefix = "" if log is None else log.frame_prefix
        self.zenoh_session = zenoh_session
        """The shared zenoh session its mocap subscriber uses (None: it opens its own); may be
        set until :meth:`run`."""
        self._label = "" if log is None else f"{log.name}: "
        self._handle_signals = handle_signals
        self._clock = clock
        self._feed = ViewFeed(views, mission_view)
        self.stats = LiveStats()
        self._estimator = PoseEstimator(settings.calibration.controllers.estimator)
        setup = build_setup(settings)
        self.tick = ControlTick(settings, setup, self._estimator)
        """The control tick (state machine, pipeline, touchdown loop)."""
        self._view = setup.view
        self.scheduler = TickScheduler(
            settings.tick_source,
            phase_gain=settings.tick_phase_gain,
            spin_s=settings.tick_spin_s,
            period_s=1.0 / settings.mission.rate_hz,
            mocap_rate_hz=settings.mocap.gate.expected_rate_hz,
        )
        self.stats.period_s = self.scheduler.period_s
        self._tick_log = LiveTickLog(settings.mission, settings.mocap.bodies[0], self._frame_prefix)
        self._desk = CommandDesk(
            refusal=self._selection_refusal, apply=self._apply_selection, on_event=self._event
        )
        self._auto = (
            AutoOperator(settings.auto_arm_timeout_s) if settings.auto and auto_operator else None
        )
        self._loop: asyncio.AbstractEventLoop | None = None
        self._commands = self._desk.queue
        self._done = asyncio.Event()
        self._exit_code: int = ExitCode.OK
        self._stop: StopRequest | None = None
        self._last_pose: MocapSample | None = None
        self._last_pose_handled: float | None = None
        # Each rigid body's pose topic, built on its first pose, not on every one.
        self._pose_topics: dict[str, str] = {}
        self._ev_sent = RateWindow()
        self._link_msgs = RateWindow()
        self._operator = -1
        self._preflight: PreflightRefusal | None = None
        self._preflight_ok = False
        self._log: LogSink | None = None
        self._log_failed = False
        self._link: Px4Link | None = None
        self._mocap: MocapSubscriber | None = None
        self._supervisor: Supervisor | None = None
        self._requests: Px4Requests | None = None

    @property
    def signing_rejected(self) -> int:
        """MAVLink messages the link dropped for failing the signature check (0: signing off,
        or none yet)."""
        return 0 if self._link is None else self._link.counters().signing_rejected

    @property
    def pipeline(self) -> ControlPipeline | None:
        """The control pipeline flown now (None for ``px4``); a selection replaces it."""
        return self.tick.pipeline

    def submit(self, cmd: OperatorCommand) -> None:
        """Queue an operator command (safe from any thread: posts into the service's loop)."""
        loop = self._loop
        if loop is None or loop.is_closed():
            return
        with contextlib.suppress(RuntimeError):
            loop.call_soon_threadsafe(self._commands.append, cmd)

    def command(self, cmd: OperatorCommand) -> None:
        """Queue ``cmd`` for the next tick, on the service's loop (the fleet's operator)."""
        self._commands.append(cmd)

    # ---- what a fleet's operator reads (on the loop) ---------------------------------------------

    @property
    def exit_code(self) -> int:
        """The run's exit code so far (final once :meth:`run` returned)."""
        return with_log_failure(self._exit_code, self._log_failed)

    @property
    def last_pose(self) -> MocapSample | None:
        """The newest accepted pose (None before the first)."""
        return self._last_pose

    @property
    def px4(self) -> Px4State:
        """PX4 as its newest HEARTBEAT shows it."""
        return self._px4_state()

    @property
    def preflight_ok(self) -> bool:
        """The newest tick on the ground found the arming checks passing (False before one)."""
        return self._preflight_ok

    @property
    def preflight_refusal(self) -> PreflightRefusal | None:
        """Why arming must wait, as the newest tick on the ground found (None: it need not)."""
        return self._preflight

    @property
    def last_result(self) -> str:
        """The newest command result."""
        return self._desk.last_result

    def show_result(self, text: str) -> None:
        """Show ``text`` as the newest command result (a fleet's refusal of a view's command
        for this vehicle, which never reached its state machine). On the loop thread."""
        self._desk.last_result = text

    # ---- life ------------------------------------------------------------------------------------

    async def run(self) -> int:
        """Fly (auto) or serve an operator until stopped; returns the exit code."""
        self._loop = asyncio.get_running_loop()
        s = self.s
        writer = self._open_log() if self._sink is None else None
        log = self._log = writer if writer is not None else self._sink
        assert log is not None
        if self._handle_signals:
            for sig in (signal.SIGINT, signal.SIGTERM):
                with contextlib.suppress(NotImplementedError, RuntimeError):
                    self._loop.add_signal_handler(sig, self.request_stop, int(sig))
        tasks: list[asyncio.Task[Any]] = []
        try:
            link = self._link = Px4Link(
                vision_link_config(s.link, s.calibration.controllers.estimator),
                clock=self._clock,
                on_message=self._on_mav_message,
            )
            try:
                await link.start()
            except OSError as exc:
                raise UsageError(
                    f"--vehicle {s.link.url}: cannot open the MAVLink socket "
                    f"({exc.strerror or exc}): is another ground station on that port?"
                ) from None
            self._requests = Px4Requests(
                link,
                clock=self._clock,
                arm_deadline_s=s.fsm.arm_deadline_s,
                on_event=self._event,
            )
            self._mocap = MocapSubscriber(
                s.mocap,
                on_sample=post_to_loop(self._loop, self._on_mocap),
                clock=self._clock,
                session=self.zenoh_session,
            )
            self._mocap.start()
            self._supervisor = Supervisor(
                s, link, self._mocap, log, clock=self._clock, on_event=self._event
            )
            self._event(
                Event(
                    "service_start",
                    f"live: {s.mission.name} with {s.controller} on {s.link.url}, "
                    f"{s.mission.rate_hz:g} Hz ticks on the {s.tick_source}",
                )
            )
            if writer is not None and writer.live is not None:
                self._event(Event("foxglove_live", f"Foxglove live view at {writer.live.url}"))
            self._feed.show_mission(self._view)
            tasks = [
                asyncio.create_task(
                    self.scheduler.run(self._clock, self._run_tick), name="control"
                ),
                asyncio.create_task(self._supervisor.run(), name="supervisor"),
                asyncio.create_task(
                    self._feed.run(1.0 / s.view_hz, lambda: self.snapshot(self._clock())),
                    name="views",
                ),
            ]
            await self._done.wait()
        finally:
            for t in tasks:
                t.cancel()
            for t in tasks:
                with contextlib.suppress(asyncio.CancelledError, Exception):
                    await t
            self._desk.selections.close()
            await self._final_handover()
            self._event(Event("service_stop", f"stopped in state {self.tick.state}"))
            if self._mocap is not None:
                self._mocap.close()
            if self._supervisor is not None:
                self._supervisor.log_counters(self._clock())
            self._event(Event("timing", timing_text(self.stats)))
            if self._link is not None:
                await self._link.close()
            if writer is not None:
                writer.close()
            if self._handle_signals:
                for sig in (signal.SIGINT, signal.SIGTERM):
                    with contextlib.suppress(NotImplementedError, RuntimeError, ValueError):
                        self._loop.remove_signal_handler(sig)
        return self.exit_code

    def _open_log(self) -> LogWriter:
        s = self.s
        return LogWriter(s.log_path, live_metadata(s), live=s.foxglove, on_error=self._on_log_error)

    def _on_log_error(self, exc: LogError) -> None:
        """The log stopped (a full disk): the flight goes on as it was, without it. Not a tick
        error: the tick's setpoint was sent before its messages were logged."""
        self._log_failed = True
        _log.error("%s", exc)

    def request_stop(self, signum: int | None = None) -> None:
        """SIGINT/SIGTERM: land (or hand to PX4 land) if flying, then stop. A second request
        stops at once (PX4 is asked to land on the way out; its offboard-loss failsafe would
        land it anyway)."""
        if self._stop is not None:
            self._event(Event("stop_forced", "second stop request: closing now", 3))
            if self._exit_code == ExitCode.OK:
                self._exit_code = 128 + signum if signum is not None else ExitCode.ENDED_EARLY
            self._done.set()
            return
        self._stop = StopRequest(self._clock(), signum)
        self._commands.append(OperatorCommand(CommandKind.STOP))
        name = signal.Signals(signum).name if signum is not None else "stop"
        self._event(Event("stop_requested", f"{name}: landing before exit"))

    async def _final_handover(self) -> None:
        """Leaving with PX4 armed in OFFBOARD (timeout, second signal): ask PX4 to land now
        rather than let its offboard-loss failsafe find out COM_OF_LOSS_T later."""
        px4 = self._px4_state()
        link = self._link
        if link is None or not px4.armed or not px4.offboard or not px4.link_up:
            return
        self._event(Event("final_handover", "exiting with PX4 armed in OFFBOARD: PX4 land", 3))
        try:
            ack = await asyncio.wait_for(link.set_mode_land(), self.s.final_land_timeout_s)
            self._event(Event("command", f"px4_land: {ack.result.name}"))
        except (TimeoutError, ConnectionError) as exc:
            self._event(Event("command_failed", f"px4_land on exit: {exc}", 4))

    # ---- inputs ----------------------------------------------------------------------------------

    def _on_mocap(self, sample: MocapSample) -> None:
        """On the loop thread: estimator, the control tick if it waits for this pose, external
        vision, log."""
        now = self._clock()
        self._last_pose = sample
        self._last_pose_handled = now
        pose = sample.pose
        self._estimator.update(pose)
        if self.scheduler.due_on_pose(now):
            self._run_tick(now, TickTrigger.MOCAP)
        if self._link is not None and send_vision(self._link, self._estimator, pose):
            self._ev_sent.add(now)
        if self._log is not None:
            body = sample.body
            topic = self._pose_topics.get(body) or self._pose_topics.setdefault(
                body, f"/mocap/{body}/pose"
            )
            self._log.write(topic, now, pose_message(sample, now))

    def _on_mav_message(
        self, direction: str, name: str, fields: dict[str, Any], t_s: float
    ) -> None:
        if direction == "in":
            self._link_msgs.add(t_s)
        if self._log is not None:
            self._log.write(
                "/vehicle/telemetry",
                t_s,
                {"t_s": t_s, "name": name, "direction": direction, "fields": fields},
            )

    def _px4_state(self) -> Px4State:
        link = self._link
        if link is None:
            return Px4State()
        tel = link.telemetry()
        hb = tel.heartbeat
        if hb is None:
            return Px4State(link_up=link.link_up())
        name = hb.mode.name
        ess = tel.extended_sys_state
        landed = ess is not None and ess.landed_state == LandedState.ON_GROUND
        return Px4State(
            link.link_up(),
            hb.armed,
            name == "OFFBOARD",
            name == "AUTO.LAND",
            name,
            landed,
            pilot=is_pilot_mode(name),
        )

    def _preflight_check(self, now: float) -> PreflightRefusal | None:
        assert self._supervisor is not None
        facts = self._supervisor.preflight_facts(now, self._last_pose, self.tick.state)
        return preflight_check(self.s.preflight, facts, now)

    # ---- commands and selections -----------------------------------------------------------------

    def _selection_refusal(self) -> str:
        """Why the mission or controller cannot change now ('' if it can)."""
        if self._stop is not None:
            return "the service is stopping"
        reason = reconfigure_refusal(self.tick.state, self._px4_state().armed)
        if reason:
            return reason
        if self.tick.trial_t0_s is not None:
            return "trial running: change it on the ground, disarmed"
        return ""

    def _apply_selection(self, kind: str, selection: Selection) -> None:
        setup = selection.setup
        self.s = setup.settings
        self.tick.install(setup)
        self._view = setup.view
        self._tick_log = LiveTickLog(self.s.mission, self.s.mocap.bodies[0], self._frame_prefix)
        self.scheduler.set_rate(
            1.0 / self.s.mission.rate_hz, self.s.mocap.gate.expected_rate_hz, self._clock()
        )
        self.stats.period_s = self.scheduler.period_s
        m = self.s.mission
        summary = (
            f"mission {m.name} ({m.source}, {m.kind}, {m.rate_hz:g} Hz, {m.duration_s:g} s) "
            f"with {self.s.controller}"
        )
        self._desk.last_result = f"{kind}: accepted: {summary}"
        records = json.dumps(selection.records, sort_keys=True)
        self._event(Event("selection", summary + "\n" + records))
        self._feed.show_mission(self._view)

    # ---- control ---------------------------------------------------------------------------------

    def _run_tick(self, now: float, trigger: TickTrigger) -> None:
        """One control tick for the current deadline, then the next deadline."""
        slot = self.scheduler.begin(now, trigger)
        st = self.stats
        st.tick_started(now, self.scheduler.period_s, slot.deadline_s)
        if trigger is TickTrigger.MOCAP:
            st.mocap_ticks += 1
        else:
            st.clock_ticks += 1
        try:
            self._tick(now, trigger, slot.deadline_s)
        except Exception as exc:  # any bug: never leave offboard without setpoints by crashing
            self._on_tick_error(now, exc)
        done = self._clock()
        st.tick_done(done, self.scheduler.period_s, slot.deadline_s)
        skipped = self.scheduler.end(slot, done)
        if skipped:
            st.missed_ticks += skipped
            self._event(
                Event(
                    "missed_ticks",
                    f"tick at {now - slot.deadline_s:+.3f} s from its deadline, done "
                    f"{done - slot.deadline_s:.3f} s after it: {skipped} deadline(s) skipped",
                    3,
                )
            )

    def _tick(self, now: float, trigger: TickTrigger, deadline_s: float) -> None:
        t0 = time.perf_counter()
        tick = self.tick
        state = tick.state
        refusal = None
        if state in PREFLIGHT_STATES:
            refusal = self._preflight_check(now)
            self._preflight, self._preflight_ok = refusal, refusal is None
        self._auto_command(now, state, refusal)
        assert self._requests is not None
        inputs = TickInputs(
            now_s=now,
            estimate=self._estimator.estimate(now),
            pose=self._last_pose,
            px4=self._px4_state(),
            command=self._desk.next(self._loop, self.s),
            arm_result=self._requests.arm_result,
            preflight_refusal="" if refusal is None else refusal.text,
        )
        out = tick.step(inputs)
        prev = out.previous_state
        if out.state != prev and FlightState.PREFLIGHT in (prev, out.state):
            self._requests.new_preflight(cancel_arm=prev == FlightState.PREFLIGHT)
        for e in out.events:
            self._event(e)
        if out.result is not None:
            self._desk.last_result = out.result
        if out.request is not None:
            self._requests.issue(out.request)
        sent = out.sent
        if self._send(sent):
            sent_s = self._clock()
            if sent.timed:
                self.stats.compute_s.add(time.perf_counter() - t0)
            pose = self._last_pose
            timing = TickTiming(
                controller=self.s.controller,
                trigger=trigger,
                deadline_s=deadline_s,
                sent_s=sent_s,
                pose_seq=pose.seq if pose is not None else None,
                pose_arrival_s=pose.t_arrival_s if pose is not None else None,
                pose_handled_s=self._last_pose_handled,
            )
            if sent.control is not None and timing.step_latency_s is not None:
                self.stats.step_latency_s.add(timing.step_latency_s)
            self._log_tick(now, sent, timing)
        self._finish(now, out.state)

    def _log_tick(self, now: float, sent: Sent, timing: TickTiming) -> None:
        if self._log is not None:
            for topic, t_s, msg in self._tick_log.messages(now, sent, timing):
                self._log.write(topic, t_s, msg)

    def _send(self, sent: Sent) -> bool:
        """Put ``sent`` on the link; False if there was nothing to send."""
        link = self._link
        if link is None or sent.output is Output.NOTHING:
            return False
        target = sent.position_target
        if sent.output is Output.POSITION and target is not None:
            link.send_position_target(
                target.p_world_m, target.yaw_rad, target.v_world_mps, target.a_world_mps2
            )
        elif sent.setpoint is not None:
            self._send_attitude(sent.setpoint)
        return True

    def _send_attitude(self, sp: AttitudeSetpoint) -> None:
        """Through the link's guarded call, which refuses a setpoint older than its maximum
        age (counted here too)."""
        assert self._link is not None
        link = self._link
        to_normalized = self.s.calibration.params.thrust_n_to_normalized
        pose = self._last_pose
        tag = None
        if self.s.tag_setpoints and pose is not None and pose.seq is not None:
            tag = pose.seq  # the bench's pairing tag (PX4 ignores time_boot_ms)
        if not link.send_attitude_setpoint(sp, to_normalized, time_boot_ms=tag):
            stale = link.counters().setpoints_stale
            if stale > self.stats.setpoints_refused:
                self.stats.setpoints_refused = stale

    def _on_tick_error(self, now: float, exc: Exception) -> None:
        self.stats.tick_errors += 1
        _log.error("control tick failed", exc_info=exc)
        r = self.tick.after_error(now, self._last_pose, self._px4_state())
        sent = "hover setpoint sent" if r.setpoint is not None else "nothing sent"
        self._event(Event("tick_error", f"control tick raised {exc!r}: {sent}", 4))
        if r.request is not None and self._requests is not None:
            self._event(
                Event(
                    "tick_failing",
                    f"{self.tick.fallbacks_in_row} control ticks in a row failed: PX4 land",
                    4,
                )
            )
            self._requests.issue(r.request)
        if r.setpoint is not None and self._link is not None:
            with contextlib.suppress(ValueError, OSError):
                self._send_attitude(r.setpoint)

    def _auto_command(
        self, now: float, state: FlightState, preflight: PreflightRefusal | None
    ) -> None:
        """Auto mode plays the operator (nothing while a command or a build is pending)."""
        auto = self._auto
        if (
            auto is None
            or self._commands
            or self._stop is not None
            or self.tick.flew
            or self._desk.selections.building is not None
        ):
            return
        step = auto.step(now, state, preflight, self._desk.last_result)
        if step.event is not None:
            self._event(step.event)
        if step.give_up:
            self._exit_code = ExitCode.NOT_ARMED
            self._done.set()
        elif step.command is not None:
            self._commands.append(step.command)

    def _finish(self, now: float, state: FlightState) -> None:
        if self._done.is_set():
            return
        px4, tick = self._px4_state(), self.tick
        end = run_end(
            self.s,
            now,
            state,
            armed=px4.armed,
            link_up=px4.link_up,
            stop=self._stop,
            flew=tick.flew,
            trial_completed=tick.trial_completed,
            ended_by=tick.ended_by,
            abort_t_s=tick.abort_t_s,
        )
        if end is None:
            return
        if end.event is not None:
            self._event(end.event)
        self._exit_code = end.code
        self._done.set()

    # ---- events and views ------------------------------------------------------------------------

    def _event(self, e: Event) -> None:
        _log.info("%s%s: %s", self._label, e.kind, e.message)
        if self._log is not None:
            self._log.event(self._clock(), e.kind, e.message, e.level)

    def mission_view(self) -> MissionView:
        """The static scene of the mission (reference path, geofence, fan)."""
        return self._view

    def snapshot(self, now: float) -> LiveSnapshot:
        """The live state for views."""
        mocap_rate = 0.0
        if self._mocap is not None:
            mocap_rate = self._mocap.status(self.s.mocap.bodies[0]).rate_hz
        px4 = self._px4_state()
        tel = self._link.telemetry() if self._link is not None else None
        return live_snapshot(
            now,
            self.s,
            self.tick,
            pose=self._last_pose,
            px4=px4,
            battery=tel.battery if tel is not None else None,
            link_rate_hz=self._link_msgs.rate_hz(now),
            mocap_rate_hz=mocap_rate,
            ev_rate_hz=self._ev_sent.rate_hz(now),
            operator_client_id=self._operator,
            last_command_result=self._desk.last_result,
        )


__all__ = [
    "LIVE_CONTROLLERS",
    "TICK_SOURCES",
    "ExitCode",
    "LiveService",
    "LiveSettings",
    "LiveStats",
    "build_selection",
    "timing_summary",
]
