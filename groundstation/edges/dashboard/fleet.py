"""The dashboard of a fleet (issue 15): every vehicle in one scene, a status row per vehicle, and
one operator for the whole station whose buttons act on the vehicle chosen in a selector (one
vehicle, or ALL_VEHICLES: the formation, through the fleet).

It is a :class:`~groundstation.edges.dashboard.server.Dashboard` (same binding, token, threads
and one-operator rule: one client holds control of every vehicle, the others watch) with:

- :meth:`FleetDashboard.update_fleet` (``{vehicle: LiveSnapshot}``) and
  :meth:`FleetDashboard.show_missions` (``{vehicle: MissionView}``) in place of ``update`` and
  ``show_mission``; both only store a reference, as those do;
- a ``submit(vehicle, OperatorCommand)`` whose vehicle is None for the whole formation: the
  FleetService's ``submit``;
- no mission or controller selector (a formation flies its mission with its controller).

A fleet (``FleetService``, or a test's fake) is anything with the :class:`FleetSource` view API;
:class:`FleetPump` pulls its views into a dashboard, from the fleet's own loop.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import Protocol

import viser

from groundstation.core.live_view import LiveSnapshot, MissionView, OperatorCommand
from groundstation.edges.dashboard.fleet_scene import FleetSceneView
from groundstation.edges.dashboard.fleet_status import check_vehicle_names, fleet_markdown
from groundstation.edges.dashboard.history import Trail
from groundstation.edges.dashboard.panel import (
    ALL_VEHICLES,
    BUTTON_LABELS,
    ORDER_STATUS,
    ClientControls,
)
from groundstation.edges.dashboard.server import Dashboard, DashboardConfig

FleetSubmit = Callable[[str | None, OperatorCommand], None]
"""A fleet's thread-safe submit: (vehicle name, or None for the whole formation; command)."""


FLEET_BUTTON_LABELS = {
    **{k: v for k, v in BUTTON_LABELS.items() if k != "abort"},
    "hold": "Hold",
    "abort": BUTTON_LABELS["abort"],
}
"""The fleet's flight buttons: the single vehicle's, and Hold (before Abort, which stays last)."""


class FleetSource(Protocol):
    """The view API of a fleet (FleetService): what the fleet's dashboard reads and sends."""

    @property
    def vehicles(self) -> tuple[str, ...]:
        """The vehicles' names, formation order."""
        ...

    def snapshot(self, now: float) -> dict[str, LiveSnapshot]:
        """Every vehicle's live state now."""
        ...

    def mission_views(self) -> dict[str, MissionView]:
        """Every vehicle's trial (static part)."""
        ...

    def submit(self, vehicle: str | None, cmd: OperatorCommand) -> None:
        """A command for one vehicle, or for the formation (None); thread-safe."""
        ...


class FleetTarget(Protocol):
    """Where a fleet's views go: a :class:`FleetDashboard` or its process."""

    def update_fleet(self, snapshots: Mapping[str, LiveSnapshot]) -> None: ...

    def show_missions(self, views: Mapping[str, MissionView]) -> None: ...


class FleetPump:
    """Pulls a fleet's snapshots (and its mission views, when they change) into a dashboard.

    Call it from the thread that owns the fleet's state (its loop) at the view rate, as the live
    service calls its views: ``pump(now)``.
    """

    def __init__(self, fleet: FleetSource, target: FleetTarget) -> None:
        self._fleet = fleet
        self._target = target
        self._views: dict[str, MissionView] | None = None

    def __call__(self, now: float) -> None:
        views = self._fleet.mission_views()
        if self._views is None or not _same_views(views, self._views):
            self._target.show_missions(views)
            self._views = dict(views)
        self._target.update_fleet(self._fleet.snapshot(now))


def _same_views(a: Mapping[str, MissionView], b: Mapping[str, MissionView]) -> bool:
    # Identity first: a fleet hands the same views until a vehicle's mission changes.
    if a.keys() != b.keys():
        return False
    return all(a[k] is b[k] or a[k] == b[k] for k in a)


class _FleetStatusPanel:
    """The shared status block of a fleet."""

    def __init__(self, gui: viser.GuiApi, vehicles: Sequence[str]) -> None:
        with gui.add_folder("Fleet", order=ORDER_STATUS):
            self._status = gui.add_markdown(fleet_markdown(vehicles, None))

    def set_status(self, markdown: str) -> None:
        if self._status.content != markdown:
            self._status.content = markdown


class FleetDashboard(Dashboard):
    """A fleet's viser dashboard (see the module doc). Nothing happens until :meth:`start`."""

    PANEL_WIDTH_PX = 600
    """Wider than one vehicle's: the status table's row fits on one line."""

    def __init__(
        self,
        config: DashboardConfig,
        vehicles: Sequence[str],
        submit: FleetSubmit,
        *,
        min_separation_m: float | None = None,
    ) -> None:
        self._vehicles = check_vehicle_names(vehicles)
        self._fleet_submit = submit
        self._min_separation_m = min_separation_m
        super().__init__(config, self._refuse_single, [], [])
        self._trails = {name: Trail(self._trail.points) for name in self._vehicles}
        self._latest_fleet: dict[str, LiveSnapshot] | None = None
        self._pending_missions: dict[str, MissionView] | None = None
        self._fleet_scene: FleetSceneView | None = None
        self._fleet_status: _FleetStatusPanel | None = None
        # The push thread's own:
        self._pushed_fleet: dict[str, LiveSnapshot] | None = None
        self._shown_missions: dict[str, MissionView] | None = None
        self._pushed_per_vehicle: dict[str, LiveSnapshot] = {}

    @property
    def vehicles(self) -> tuple[str, ...]:
        """The vehicles shown, formation order."""
        return self._vehicles

    @staticmethod
    def _refuse_single(cmd: OperatorCommand) -> None:
        raise RuntimeError(f"a fleet's command needs its vehicle ({cmd.kind})")

    # --- the fleet's side ------------------------------------------------------------------

    def update_fleet(self, snapshots: Mapping[str, LiveSnapshot]) -> None:
        """Hand over every vehicle's newest snapshot. Never blocks (a reference is stored)."""
        self._latest_fleet = dict(snapshots)

    def show_missions(self, views: Mapping[str, MissionView]) -> None:
        """Hand over every vehicle's trial (static part); drawn by the push thread."""
        self._pending_missions = dict(views)

    def update(self, snapshot: LiveSnapshot) -> None:
        """A fleet's dashboard takes :meth:`update_fleet` (every vehicle at once)."""
        raise TypeError("a fleet's dashboard takes update_fleet({vehicle: snapshot})")

    def show_mission(self, view: MissionView) -> None:
        """A fleet's dashboard takes :meth:`show_missions` (every vehicle at once)."""
        raise TypeError("a fleet's dashboard takes show_missions({vehicle: view})")

    # --- viser -----------------------------------------------------------------------------

    def _build_views(self, server: viser.ViserServer) -> None:
        self._fleet_scene = FleetSceneView(server, self._vehicles, self._trail.points)
        self._fleet_status = _FleetStatusPanel(server.gui, self._vehicles)

    def _new_controls(self, client: viser.ClientHandle) -> ClientControls:
        holder: list[ClientControls] = []

        def request(client_id: int, kind: str, arg: str) -> bool:
            vehicle = holder[0].vehicle_choice if holder else ALL_VEHICLES
            return self.handle_request(client_id, kind, arg, vehicle=vehicle)

        controls = ClientControls(
            client,
            [],
            [],
            on_take=self._take_control,
            on_release=self._release_control,
            on_request=request,
            is_operator=self._is_operator,
            vehicles=self._vehicles,
            buttons=FLEET_BUTTON_LABELS,
        )
        holder.append(controls)
        return controls

    def _push_frame(self) -> bool:
        assert self._server is not None
        assert self._fleet_scene is not None and self._fleet_status is not None
        missions = self._pending_missions
        fleet = self._latest_fleet
        if missions is self._shown_missions and (fleet is None or fleet is self._pushed_fleet):
            return False
        if missions is not None and missions is not self._shown_missions:
            for trail in self._trails.values():
                trail.clear()
            self._fleet_scene.set_missions(missions)
            self._shown_missions = missions
        if fleet is not None and fleet is not self._pushed_fleet:
            with self._server.atomic():
                for name in self._vehicles:
                    s = fleet.get(name)
                    if s is None or s is self._pushed_per_vehicle.get(name):
                        continue
                    trail = self._trails[name]
                    if s.p_world_m is not None:
                        trail.add(s.p_world_m)
                    self._fleet_scene.push(name, s, trail.polyline())
                    self._pushed_per_vehicle[name] = s
                self._fleet_status.set_status(
                    fleet_markdown(self._vehicles, fleet, self._min_separation_m)
                )
            self._pushed_fleet = fleet
            self._frames_pushed += 1
        return True

    # --- requests (viser's threads) --------------------------------------------------------

    def handle_request(
        self, client_id: int, kind: str, arg: str = "", vehicle: str = ALL_VEHICLES
    ) -> bool:
        """A button press for ``vehicle`` (a name, or ALL_VEHICLES: the formation): submitted
        to the fleet if ``client_id`` holds control and ``vehicle`` names one of the fleet's,
        else refused here in one line. Returns True if it was submitted."""
        target: str | None = None if vehicle == ALL_VEHICLES else vehicle
        refusal = ""
        if target is not None and target not in self._vehicles:
            refusal = (
                f"no vehicle {vehicle!r} here (allowed: {', '.join(self._vehicles)} or "
                f"{ALL_VEHICLES!r})"
            )

        def submit(cmd: OperatorCommand) -> None:
            self._fleet_submit(target, cmd)

        return self._request(
            client_id, kind, arg, submit, refusal, f" to {vehicle}" if not refusal else ""
        )
