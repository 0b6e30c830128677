"""The dashboard in a process of its own: the live service's GIL is the control loop's alone.

viser serializes and sends the scene from its own threads, which would compete with the
control loop for the GIL in the service's process (`bench --only dashboard` measures what a
connected browser costs the tick jitter). :class:`DashboardProcess` has the interface the
drivers use (``start``, ``stop``, ``update``, ``show_mission``, ``url``) and runs a
:class:`~groundstation.edges.dashboard.server.Dashboard` in a spawned child at normal
scheduling priority:

* snapshots and mission views go to the child through a bounded queue; when the child falls
  behind, a snapshot is dropped (the next one supersedes it), never waited for;
* the operator's commands come back through a second queue, read by a thread here that hands
  them to ``submit`` (the service's thread-safe submit): the same path as in-process.

A dashboard that fails to start (a busy port) raises its one-line :class:`DashboardError` here.
If the child dies, the flight goes on without a dashboard (logged once).

:class:`FleetDashboardProcess` does the same for a fleet's
:class:`~groundstation.edges.dashboard.fleet.FleetDashboard`: ``{vehicle: snapshot}`` and
``{vehicle: view}`` go to the child, ``(vehicle or None, command)`` come back to the fleet's
``submit``.
"""

from __future__ import annotations

import contextlib
import logging
import multiprocessing
import os
import queue
import signal
import threading
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from multiprocessing.queues import Queue
from typing import TYPE_CHECKING, Any

from groundstation.core.live_view import LiveSnapshot, MissionView, OperatorCommand
from groundstation.edges.dashboard.server import DashboardConfig, DashboardError

if TYPE_CHECKING:
    from groundstation.edges.dashboard.fleet import FleetSource

_log = logging.getLogger(__name__)

START_TIMEOUT_S = 90.0
"""How long the child may take to import viser and bind (seconds; a cold machine is slow)."""

_INBOX_SIZE = 8
"""Snapshots in flight to the child at most (about half a second at the view rate)."""


@dataclass(frozen=True)
class _FleetSpec:
    """What the child needs to build a fleet's dashboard (picklable)."""

    vehicles: tuple[str, ...]
    min_separation_m: float | None


def _child_main(
    config: DashboardConfig,
    missions: list[str],
    controllers: list[str],
    inbox: Queue[tuple[str, Any]],
    outbox: Queue[tuple[str, Any]],
    parent_pid: int,
    fleet_spec: _FleetSpec | None = None,
) -> None:
    """The child: run the dashboard until told to stop (or the parent's queue closes, or the
    parent dies: the queue holds this child's own end open, so only the kernel can tell)."""
    from groundstation.edges.dashboard.server import Dashboard
    from groundstation.edges.parent_watch import die_with_parent
    from groundstation.edges.realtime import to_normal_priority

    die_with_parent(parent_pid)
    to_normal_priority()
    # Ctrl-C reaches the whole process group: the parent lands and then stops this child.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    dash: Dashboard
    if fleet_spec is not None:
        from groundstation.edges.dashboard.fleet import FleetDashboard

        fleet = FleetDashboard(
            config,
            fleet_spec.vehicles,
            lambda vehicle, cmd: outbox.put(("fleet_command", (vehicle, cmd))),
            min_separation_m=fleet_spec.min_separation_m,
        )
        dash = fleet
        handlers: dict[str, Callable[[Any], None]] = {
            "update": fleet.update_fleet,
            "mission": fleet.show_missions,
        }
    else:
        dash = Dashboard(config, lambda cmd: outbox.put(("command", cmd)), missions, controllers)
        handlers = {"update": dash.update, "mission": dash.show_mission}
    try:
        dash.start()
    except (DashboardError, OSError, ValueError) as exc:
        outbox.put(("error", str(exc)))
        return
    outbox.put(("ready", dash.url))
    try:
        while True:
            try:
                kind, payload = inbox.get()
            except (EOFError, OSError):
                break
            if kind == "stop":
                break
            handler = handlers.get(kind)
            if handler is not None:
                handler(payload)
    finally:
        dash.stop()


class DashboardProcess:
    """A :class:`Dashboard` in a child process, for the live service (see the module doc)."""

    def __init__(
        self,
        config: DashboardConfig,
        submit: Callable[[OperatorCommand], None],
        missions: Sequence[str],
        controllers: Sequence[str],
    ) -> None:
        self._init(config, submit, list(missions), list(controllers), None)

    def _init(
        self,
        config: DashboardConfig,
        submit: Callable[[Any], None],
        missions: list[str],
        controllers: list[str],
        fleet_spec: _FleetSpec | None,
    ) -> None:
        self.config = config
        self._submit = submit
        self._missions = missions
        self._controllers = controllers
        ctx = multiprocessing.get_context("spawn")
        self._inbox: Queue[tuple[str, Any]] = ctx.Queue(maxsize=_INBOX_SIZE)
        self._outbox: Queue[tuple[str, Any]] = ctx.Queue()
        self._proc = ctx.Process(
            target=_child_main,
            args=(
                config,
                self._missions,
                self._controllers,
                self._inbox,
                self._outbox,
                os.getpid(),
                fleet_spec,
            ),
            name="groundstation-dashboard",
            daemon=True,
        )
        self._url: str | None = None
        self._reader: threading.Thread | None = None
        self._dropped = 0
        self._dead_logged = False
        self._stopped = False

    @property
    def url(self) -> str:
        """The address to open (after :meth:`start`)."""
        if self._url is None:
            raise RuntimeError("dashboard not started")
        return self._url

    @property
    def dropped_snapshots(self) -> int:
        """Snapshots not sent because the child was behind."""
        return self._dropped

    def start(self) -> None:
        """Start the child and wait until it serves (or raise its one-line error)."""
        self._proc.start()
        try:
            kind, payload = self._outbox.get(timeout=START_TIMEOUT_S)
        except queue.Empty:
            self._kill()
            raise DashboardError(
                f"the dashboard process did not start within {START_TIMEOUT_S:.0f} s"
            ) from None
        if kind == "error":
            self._proc.join(timeout=5.0)
            raise DashboardError(str(payload))
        self._url = str(payload)  # the child's Dashboard.start() has printed it, once
        self._reader = threading.Thread(
            target=self._read_commands, name="dashboard-commands", daemon=True
        )
        self._reader.start()

    def _read_commands(self) -> None:
        while True:
            try:
                kind, payload = self._outbox.get()
            except (EOFError, OSError, ValueError):
                return
            if kind == "closed":
                return
            if kind in ("command", "fleet_command"):
                self._submit(payload)

    def update(self, snapshot: LiveSnapshot) -> None:
        """Hand over the newest snapshot (never blocks; dropped if the child is behind)."""
        self._send("update", snapshot)

    def show_mission(self, view: MissionView) -> None:
        """Show a mission's reference path, geofence and fan (never blocks)."""
        self._send("mission", view)

    def _send(self, kind: str, payload: Any) -> None:
        if self._stopped:
            return
        if not self._proc.is_alive():
            if not self._dead_logged:
                self._dead_logged = True
                _log.error(
                    "the dashboard process exited (code %s): flying on without it",
                    self._proc.exitcode,
                )
            return
        try:
            self._inbox.put_nowait((kind, payload))
        except queue.Full:
            self._dropped += 1

    def stop(self) -> None:
        """Stop the child and the command reader (idempotent)."""
        if self._stopped:
            return
        self._stopped = True
        if self._proc.is_alive():
            with contextlib.suppress(queue.Full):
                self._inbox.put(("stop", None), timeout=2.0)
            self._proc.join(timeout=5.0)
        self._kill()
        self._outbox.put(("closed", None))
        if self._reader is not None:
            self._reader.join(timeout=2.0)

    def _kill(self) -> None:
        if self._proc.is_alive():
            self._proc.terminate()
            self._proc.join(timeout=5.0)
        if self._proc.is_alive():
            self._proc.kill()
            self._proc.join(timeout=5.0)


class FleetDashboardProcess(DashboardProcess):
    """A fleet's :class:`~groundstation.edges.dashboard.fleet.FleetDashboard` in a child
    process: ``update_fleet``/``show_missions`` as on the dashboard itself (never blocking; a
    fleet snapshot dropped when the child is behind), clicks back to ``submit(vehicle, cmd)``.
    A vehicle list the dashboard cannot show is its one-line UsageError here, before the child
    starts."""

    def __init__(
        self, config: DashboardConfig, fleet: FleetSource, *, min_separation_m: float | None = None
    ) -> None:
        from groundstation.edges.dashboard.fleet_status import check_vehicle_names

        names = check_vehicle_names(fleet.vehicles)
        submit = fleet.submit

        def submit_pair(payload: tuple[str | None, OperatorCommand]) -> None:
            submit(*payload)

        self._init(config, submit_pair, [], [], _FleetSpec(names, min_separation_m))

    def update_fleet(self, snapshots: Mapping[str, LiveSnapshot]) -> None:
        """Hand over every vehicle's newest snapshot (never blocks)."""
        self._send("update", dict(snapshots))

    def show_missions(self, views: Mapping[str, MissionView]) -> None:
        """Hand over every vehicle's trial (never blocks)."""
        self._send("mission", dict(views))

    def update(self, snapshot: LiveSnapshot) -> None:
        """A fleet's dashboard takes :meth:`update_fleet`."""
        raise TypeError("a fleet's dashboard takes update_fleet({vehicle: snapshot})")

    def show_mission(self, view: MissionView) -> None:
        """A fleet's dashboard takes :meth:`show_missions`."""
        raise TypeError("a fleet's dashboard takes show_missions({vehicle: view})")
