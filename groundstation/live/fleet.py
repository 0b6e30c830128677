"""A formation from one station: one :class:`LiveService` per vehicle in one asyncio loop.

What the vehicles share, :class:`FleetService` owns: one zenoh session (every vehicle's mocap
subscriber), one MCAP log (each vehicle writes through its :class:`NamespacedLog`: channels
under ``/<name>``, ``/tf`` frames ``<name>/<body>``; the fleet's own events on ``/events`` and
``/formation/separation``), one SIGINT/SIGTERM handler, and the operator
(:mod:`.fleet_operator`: arm all, take off all, start every trial together, the formation's
rule when a vehicle leaves it or two come too close).

Vehicle i (the formation's order) flies :func:`~groundstation.core.formation.vehicle_mission`
with its own controller, state machine (``start_on_command``) and MAVLink link, PX4 SITL's
instance convention: the ``--vehicle`` URL's port + i (default udpin://0.0.0.0:14540 + i),
vehicle system id i + 1, mocap rigid body = its name.

A monitor task at the control rate gives the operator every vehicle's status, queues its
commands into the services (each takes them at its next tick) and logs the closest pair on
``/formation/separation``. A monitor step that raises leaves the formation without its
operator (no rule, no separation watch): that is an event and every vehicle's stop, never a
formation flying on unwatched; the exit is then non-zero. Signals: the first SIGINT/SIGTERM is
every vehicle's stop (land, or hand to PX4 land, as ``fly`` does) and ends the operator's
sequence, the second stops every vehicle at once; the log closes after the last vehicle's run.
Exit code: :func:`~.fleet_operator.fleet_exit_code`.

The view API (a fleet dashboard's :class:`~groundstation.edges.dashboard.fleet.FleetSource`):
:attr:`vehicles`, :meth:`snapshot`, :meth:`mission_views` (on the loop, from the pumps given
as ``pumps``, called at the view rate), :meth:`submit` (any thread; vehicle None = the whole
formation, through the operator so that the trials still start together; a command for one
vehicle the operator's sequence does not allow is refused, see
:meth:`~.fleet_operator.FleetOperator.vehicle_command_refusal`).
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import signal
import time
from collections.abc import Callable
from dataclasses import replace
from typing import Any

from groundstation.core.formation import (
    Formation,
    FormationVehicle,
    closest_pair,
    vehicle_mission,
)
from groundstation.core.live_view import LiveSnapshot, MissionView, OperatorCommand
from groundstation.core.rotations import as_vec3
from groundstation.edges.mavlink.link_config import parse_link_url
from groundstation.edges.mcap_log import LogWriter
from groundstation.edges.mocap_zenoh import open_session
from groundstation.errors import LogError, UsageError
from groundstation.live.ending import with_log_failure
from groundstation.live.events import Event
from groundstation.live.fleet_operator import (
    FleetConfig,
    FleetOperator,
    VehicleStatus,
    fleet_exit_code,
)
from groundstation.live.records import NamespacedLog, live_metadata
from groundstation.live.service import LiveService
from groundstation.live.settings import LiveSettings
from groundstation.live.view_feed import call_every

_log = logging.getLogger(__name__)

LOITER_MARGIN_S = 5.0
"""A vehicle's own loiter timeout is at least the formation's hold this much longer, s: the
fleet's land after the hold (queued at its next monitor step, taken at the vehicle's next tick,
again every resend_s if not acted on) must reach it before its state machine lands by itself."""


def instance_url(url: str, index: int) -> str:
    """Vehicle ``index``'s link URL: ``url``'s port + index (PX4 SITL's instance ports)."""
    ep = parse_link_url(url)
    if ep.port == 0:
        raise UsageError(f"--vehicle {url}: a formation needs a base port (vehicle i: port + i)")
    if ep.port + index > 65535:
        raise UsageError(f"--vehicle {url}: port + {index} is past 65535")
    host = f"[{ep.host}]" if ":" in ep.host else ep.host
    return f"{ep.mode}://{host}:{ep.port + index}"


def vehicle_settings(s: LiveSettings, vehicle: FormationVehicle) -> LiveSettings:
    """What vehicle ``vehicle`` of the formation mission ``s.mission`` flies with."""
    formation = s.mission.formation
    assert formation is not None
    hold_s = formation.hold_timeout_s
    return replace(
        s,
        mission=vehicle_mission(s.mission, vehicle),
        mocap=replace(s.mocap, bodies=(vehicle.name,)),
        link=replace(
            s.link,
            url=instance_url(s.link.url, vehicle.index),
            vehicle_system_id=vehicle.index + 1,
        ),
        foxglove=None,  # the fleet's writer serves the live view
        # The fleet lands a hold after hold_timeout_s; the state machine's own loiter timeout
        # must not come first.
        fsm=replace(
            s.fsm,
            start_on_command=True,
            loiter_timeout_s=max(s.fsm.loiter_timeout_s, hold_s + LOITER_MARGIN_S),
        ),
    )


def fleet_metadata(s: LiveSettings, formation: Formation) -> dict[str, dict[str, str]]:
    """A single vehicle's metadata records for the formation mission, plus ``formation``."""
    meta = live_metadata(s, {"vehicles": ",".join(formation.names)})
    vehicles = [
        {
            "name": v.name,
            "index": v.index,
            "offset_m": list(v.offset_m),
            "mission": f"{s.mission.name}/{v.name}",
            "vehicle_url": instance_url(s.link.url, v.index),
            "system_id": v.index + 1,
        }
        for v in formation.vehicles
    ]
    meta["formation"] = {
        "vehicles": json.dumps(vehicles),
        "on_failsafe": str(formation.on_failsafe),
        "min_separation_m": repr(formation.min_separation_m),
        "hold_timeout_s": repr(formation.hold_timeout_s),
    }
    return meta


class FleetService:
    """Flies a formation mission. ``await run()`` once; :meth:`submit` is safe from any thread."""

    def __init__(
        self,
        settings: LiveSettings,
        *,
        pumps: list[Callable[[float], None]] | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        formation = settings.mission.formation
        if formation is None:
            raise UsageError(f"mission {settings.mission.name}: no [formation]: fly one vehicle")
        self.s = settings
        self.formation = formation
        self._clock = clock
        self.pumps = pumps if pumps is not None else []
        """Called with the clock's time at the view rate, on the loop (a dashboard's pump)."""
        self._logs = {v.name: NamespacedLog(v.name) for v in formation.vehicles}
        self.services = {
            v.name: LiveService(
                vehicle_settings(settings, v),
                clock=clock,
                log=self._logs[v.name],
                handle_signals=False,
                auto_operator=False,
            )
            for v in formation.vehicles
        }
        """The vehicles' services, by name, in the formation's order."""
        self.operator = FleetOperator(
            FleetConfig(
                rule=formation.on_failsafe,
                hold_timeout_s=formation.hold_timeout_s,
                min_separation_m=formation.min_separation_m,
                arm_timeout_s=settings.auto_arm_timeout_s,
                auto=settings.auto,
            ),
            formation.names,
        )
        self._loop: asyncio.AbstractEventLoop | None = None
        self._writer: LogWriter | None = None
        self._log_failed = False
        self._tasks: dict[str, asyncio.Task[int]] = {}
        self._stops = 0
        self._gave_up = False
        self._monitor_failed = False

    # ---- the view API ----------------------------------------------------------------------------

    @property
    def vehicles(self) -> tuple[str, ...]:
        """The vehicles' names, in the formation's order."""
        return self.formation.names

    def snapshot(self, now: float) -> dict[str, LiveSnapshot]:
        """Every vehicle's live state (on the loop)."""
        return {name: svc.snapshot(now) for name, svc in self.services.items()}

    def mission_views(self) -> dict[str, MissionView]:
        """Every vehicle's mission scene."""
        return {name: svc.mission_view() for name, svc in self.services.items()}

    def submit(self, vehicle: str | None, cmd: OperatorCommand) -> None:
        """A view's command for ``vehicle`` (None: the whole formation); any thread."""
        if vehicle is not None and vehicle not in self.services:
            _log.warning("command for %r: no such vehicle (%s)", vehicle, ", ".join(self.vehicles))
            return
        loop = self._loop
        if loop is None or loop.is_closed():
            return
        with contextlib.suppress(RuntimeError):
            loop.call_soon_threadsafe(self._command, vehicle, cmd)

    def _command(self, vehicle: str | None, cmd: OperatorCommand) -> None:
        if vehicle is not None:
            refusal = self.operator.vehicle_command_refusal(vehicle, cmd.kind)
            if refusal is None:
                self.services[vehicle].command(cmd)
            else:
                self._event(refusal)
                self.services[vehicle].show_result(refusal.message)
            return
        refusal = self.operator.formation_command(cmd.kind)
        if refusal is not None:
            self._event(refusal)
            for svc in self.services.values():
                svc.show_result(refusal.message)

    # ---- life ------------------------------------------------------------------------------------

    async def run(self) -> int:
        """Fly the formation (auto) or serve an operator until stopped; the exit code."""
        loop = self._loop = asyncio.get_running_loop()
        s = self.s
        writer = self._writer = LogWriter(
            s.log_path,
            fleet_metadata(s, self.formation),
            live=s.foxglove,
            on_error=self._on_log_error,
        )
        for log in self._logs.values():
            log.writer = writer
        for sig in (signal.SIGINT, signal.SIGTERM):
            with contextlib.suppress(NotImplementedError, RuntimeError):
                loop.add_signal_handler(sig, self.request_stop, int(sig))
        helpers: list[asyncio.Task[Any]] = []
        session = None
        try:
            session = open_session(s.mocap.zenoh)
            for svc in self.services.values():
                svc.zenoh_session = session
            names = ", ".join(self.vehicles)
            self._event(
                Event(
                    "fleet_start",
                    f"formation {s.mission.name}: {names} with {s.controller}, on failsafe "
                    f"{self.formation.on_failsafe}",
                )
            )
            if writer.live is not None:
                self._event(Event("foxglove_live", f"Foxglove live view at {writer.live.url}"))
            self._tasks = {
                name: asyncio.create_task(svc.run(), name=f"vehicle {name}")
                for name, svc in self.services.items()
            }
            helpers = [
                asyncio.create_task(self._monitor(), name="formation"),
                asyncio.create_task(
                    call_every(1.0 / s.view_hz, self.pumps, self._clock, "fleet view update"),
                    name="fleet views",
                ),
            ]
            await self._until_done()
        finally:
            for t in helpers:
                t.cancel()
            for t in helpers:
                with contextlib.suppress(asyncio.CancelledError, Exception):
                    await t
            await self._stop_remaining()
            if session is not None:
                session.close()
            codes = {n: t.result() for n, t in self._tasks.items() if _returned(t)}
            code = fleet_exit_code(
                codes, self.vehicles, self.operator.out, self._gave_up, self._monitor_failed
            )
            text = ", ".join(f"{n} {c}" for n, c in codes.items())
            self._event(Event("fleet_stop", f"exit {code} (vehicles: {text})"))
            writer.close()
            for sig in (signal.SIGINT, signal.SIGTERM):
                with contextlib.suppress(NotImplementedError, RuntimeError, ValueError):
                    loop.remove_signal_handler(sig)
        return with_log_failure(code, self._log_failed)

    async def _until_done(self) -> None:
        """Until every vehicle's run is over; a run that raised stops the others (on the
        ground they stop at once; in the air they land first) and is raised."""
        pending = set(self._tasks.values())
        while pending:
            done, pending = await asyncio.wait(pending, return_when=asyncio.FIRST_COMPLETED)
            for t in done:
                if t.exception() is not None:
                    self.request_stop()
                    await asyncio.wait(pending)
                    raise t.exception()  # type: ignore[misc]

    async def _stop_remaining(self) -> None:
        """After an error: every vehicle still running is stopped (twice: at once)."""
        running = [t for t in self._tasks.values() if not t.done()]
        if not running:
            return
        for svc in self.services.values():
            svc.request_stop()
            svc.request_stop()
        await asyncio.wait(running, timeout=self.s.shutdown_timeout_s)

    def request_stop(self, signum: int | None = None) -> None:
        """SIGINT/SIGTERM: every vehicle lands (or hands to PX4 land) and stops; a second
        request stops every vehicle at once."""
        self._stops += 1
        self.operator.stop()
        name = signal.Signals(signum).name if signum is not None else "stop"
        what = "every vehicle lands before exit" if self._stops == 1 else "closing now"
        self._event(Event("stop_requested", f"{name}: {what}", 2 if self._stops == 1 else 3))
        for svc in self.services.values():
            svc.request_stop(signum)

    def _on_log_error(self, exc: LogError) -> None:
        self._log_failed = True
        _log.error("%s", exc)

    # ---- the formation ---------------------------------------------------------------------------

    def status(self, name: str, now_s: float) -> VehicleStatus:
        """Vehicle ``name`` as the fleet's operator sees it at ``now_s`` (service clock; a stale
        pose is none: a vehicle whose mocap is lost has no position to keep apart)."""
        svc = self.services[name]
        task = self._tasks.get(name)
        pose = svc.last_pose
        if pose is not None and not pose.fresh(now_s, svc.s.mocap_stale_s):
            pose = None
        tick = svc.tick
        return VehicleStatus(
            name=name,
            state=tick.state,
            armed=svc.px4.armed,
            preflight_ok=svc.preflight_ok,
            ready_for_trial=tick.ready_for_trial,
            flew=tick.flew,
            trial_completed=tick.trial_completed,
            ended=task is not None and task.done(),
            p_world_m=None if pose is None else as_vec3(pose.p_world_m),
            tick_failing=tick.controller_failing,
        )

    def monitor_once(self, now_s: float) -> None:
        """One step of the formation at ``now_s`` (service clock): the operator's commands, its
        events, the separation."""
        statuses = [self.status(n, now_s) for n in self.vehicles]
        step = self.operator.step(now_s, statuses)
        for e in step.events:
            self._event(e)
        for name, kind in step.commands:
            self.services[name].command(OperatorCommand(kind))
        if step.give_up and not self._gave_up:
            self._gave_up = True
            for svc in self.services.values():
                svc.request_stop()
        positions = {
            v.name: v.p_world_m for v in statuses if v.p_world_m is not None and not v.ended
        }
        pair = closest_pair(positions)
        if pair is not None and self._writer is not None:
            a, b, d = pair
            self._writer.write(
                "/formation/separation", now_s, {"t_s": now_s, "min_m": d, "a": a, "b": b}
            )

    async def _monitor(self) -> None:
        period = 1.0 / self.s.mission.rate_hz
        while True:
            await asyncio.sleep(period)
            try:
                self.monitor_once(self._clock())
            except Exception as exc:  # a bug: the formation must not fly on without its operator
                self.on_monitor_failure(exc)
                return

    def on_monitor_failure(self, exc: Exception) -> None:
        """The monitor raised: no rule and no separation watch from now on, so every vehicle
        stops (lands, or PX4 land in the air), as on a signal; the exit is non-zero."""
        _log.error("formation monitor failed", exc_info=exc)
        self._monitor_failed = True
        self._event(
            Event(
                "formation_monitor_failed",
                f"formation monitor raised {exc!r}: no formation rule or separation watch: "
                "every vehicle stops",
                4,
            )
        )
        if self._stops == 0:
            self.request_stop()

    def _event(self, e: Event) -> None:
        _log.info("formation: %s: %s", e.kind, e.message)
        if self._writer is not None:
            self._writer.event(self._clock(), e.kind, e.message, e.level)


def _returned(t: asyncio.Task[int]) -> bool:
    return t.done() and not t.cancelled() and t.exception() is None
