"""The dashboard's GUI panel: the shared status and plots, and each client's own controls.

Status and plots are server-wide (every browser sees the same, one message per change). The
controls are per client (``client.gui``): only the operator's are enabled, so each browser gets
its own buttons, disabled or not.

The mission and controller selectors show the selection the service has. A pick is a request:
the selector keeps it while the service answers (it builds the new controller first), takes the
service's selection once it changes, and goes back to it when the service refuses the pick
(the reason shows under Status) or does not answer within ``SELECTION_PENDING_S``.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Mapping, Sequence
from typing import Literal

import numpy as np
import viser
import viser.uplot

from groundstation.edges.dashboard.history import PLOT_SERIES, PlotHistory
from groundstation.edges.dashboard.status import control_markdown, status_markdown

ORDER_CONTROLS = 1.0
ORDER_STATUS = 2.0
ORDER_PLOTS = 3.0

BUTTON_LABELS = {
    "arm": "Arm",
    "takeoff": "Take off",
    "start_trial": "Start trial",
    "land": "Land",
    "abort": "Abort",
}
"""Flight-command buttons, by OperatorCommand kind."""
ALL_VEHICLES = "all vehicles"
"""The fleet's vehicle selector's choice for the whole formation (commands go to the fleet)."""
CONFIRMED_KINDS = ("arm", "abort")
"""Kinds that ask for a second, explicit confirmation before they are sent."""
SELECTION_PENDING_S = 5.0
"""How long a selector keeps the operator's pick without an answer from the service, s."""

_BUTTON_COLOURS: dict[str, Literal["red", "orange"]] = {"abort": "red", "land": "orange"}
_AXIS_COLOURS = {"x": "#d62728", "y": "#2ca02c", "z": "#1f77b4"}
_BOUND_COLOUR = "#7f7f7f"
_PLOT_HEIGHT_PX = 120


class StatusPanel:
    """Shared status text and live plots."""

    def __init__(self, gui: viser.GuiApi, window_s: float) -> None:
        with gui.add_folder("Status", order=ORDER_STATUS):
            self._status = gui.add_markdown(status_markdown(None))
        empty = np.zeros(0)
        # A fixed x-range (the window, s before now): uPlot kept an x-range computed from the
        # first (empty) data otherwise.
        x_scale: dict[str, viser.uplot.Scale] = {"x": {"time": False, "range": (-window_s, 0.0)}}
        self._error_plots: list[viser.GuiUplotHandle] = []
        self._bound_shown = [False, False, False]
        with gui.add_folder(f"Plots (last {window_s:g} s)", order=ORDER_PLOTS):
            for axis in "xyz":
                self._error_plots.append(
                    gui.add_uplot(
                        (empty, empty, empty, empty),
                        _error_series(axis, bound_shown=False),
                        title=f"position error {axis} vs tube bound",
                        scales=x_scale,
                        height=_PLOT_HEIGHT_PX,
                    )
                )
            self._thrust = gui.add_uplot(
                (empty, empty),
                ({"label": "t (s)"}, {"label": "thrust (N)", "stroke": "#9467bd", "width": 1.5}),
                title="commanded thrust",
                scales=x_scale,
                height=_PLOT_HEIGHT_PX,
            )
            self._solve = gui.add_uplot(
                (empty, empty),
                ({"label": "t (s)"}, {"label": "solve (ms)", "stroke": "#8c564b", "width": 1.5}),
                title="solve time",
                scales=x_scale,
                height=_PLOT_HEIGHT_PX,
            )

    def set_status(self, markdown: str) -> None:
        """Replace the status text (viser sends nothing if it did not change)."""
        if self._status.content != markdown:
            self._status.content = markdown

    def set_plots(self, history: PlotHistory) -> None:
        """Send the plots' last window.

        uPlot takes a NaN as a value (only JS null is a gap) and a NaN anywhere turns its
        y-range into NaN, blanking the chart: rows without a value are left out. While a tube
        is known in the window the error plots keep the rows that have one (error against its
        bound); otherwise they show the error alone, the bound hidden.
        """
        t, cols = history.window()
        col = {name: cols[:, i] for i, name in enumerate(PLOT_SERIES)}
        for i, (axis, plot) in enumerate(zip("xyz", self._error_plots, strict=True)):
            err, bound = col[f"err_{axis}_m"], col[f"tube_{axis}_m"]
            keep = np.isfinite(err) & np.isfinite(bound)
            has_bound = bool(keep.any())
            if not has_bound:
                keep = np.isfinite(err)
                bound = np.zeros_like(err)
            if has_bound != self._bound_shown[i]:
                plot.series = _error_series(axis, has_bound)
                self._bound_shown[i] = has_bound
            plot.data = (t[keep], err[keep], bound[keep], -bound[keep])
        for plot, name in ((self._thrust, "thrust_n"), (self._solve, "solve_ms")):
            keep = np.isfinite(col[name])
            plot.data = (t[keep], col[name][keep])


def _error_series(axis: str, bound_shown: bool) -> tuple[viser.uplot.Series, ...]:
    return (
        {"label": "t (s)"},
        {"label": f"e_{axis} (m)", "stroke": _AXIS_COLOURS[axis], "width": 1.5},
        {"label": "+S", "stroke": _BOUND_COLOUR, "dash": (4.0, 4.0), "show": bound_shown},
        {"label": "-S", "stroke": _BOUND_COLOUR, "dash": (4.0, 4.0), "show": bound_shown},
    )


class ClientControls:
    """One client's control widgets: take/release control, selectors, flight buttons.

    Callbacks receive the client id of the click; the dashboard decides whether to honour it.
    With ``vehicles`` (a fleet) a vehicle selector (one vehicle or ALL_VEHICLES) replaces the
    mission and controller selectors; the buttons act on :attr:`vehicle_choice`.
    """

    def __init__(
        self,
        client: viser.ClientHandle,
        missions: Sequence[str],
        controllers: Sequence[str],
        on_take: Callable[[int], None],
        on_release: Callable[[int], None],
        on_request: Callable[[int, str, str], bool],
        is_operator: Callable[[int], bool],
        vehicles: Sequence[str] = (),
        buttons: Mapping[str, str] = BUTTON_LABELS,
    ) -> None:
        self.client = client
        self._is_operator = is_operator
        self.client_id = client.client_id
        self._on_request = on_request
        gui = client.gui
        with gui.add_folder("Control", order=ORDER_CONTROLS):
            self._who = gui.add_markdown(control_markdown(-1, self.client_id))
            self._take = gui.add_button("Take control", color="blue")
            self._release = gui.add_button("Release control", visible=False)
            fleet = bool(vehicles)
            self._vehicle: viser.GuiDropdownHandle[str] | None = None
            if fleet:
                self._vehicle = gui.add_dropdown(
                    "Vehicle", [ALL_VEHICLES, *vehicles], initial_value=ALL_VEHICLES, disabled=True
                )
            self._mission = gui.add_dropdown(
                "Mission", list(missions) or ["-"], disabled=True, visible=not fleet
            )
            self._controller = gui.add_dropdown(
                "Controller", list(controllers) or ["-"], disabled=True, visible=not fleet
            )
            self._labels = dict(buttons)
            self._buttons: dict[str, viser.GuiButtonHandle] = {}
            for kind, label in self._labels.items():
                color = _BUTTON_COLOURS.get(kind)
                self._buttons[kind] = gui.add_button(label, color=color, disabled=True)
            self._result = gui.add_markdown("Your last request: -")
        self._has_missions = bool(missions)
        self._has_controllers = bool(controllers)
        self._dropdowns = {"select_mission": self._mission, "select_controller": self._controller}
        self._select_lock = threading.Lock()
        """Guards the three below (the pick's callback and the push thread's sync both use them)."""
        self._pending: dict[str, tuple[str, float, str]] = {}
        """Selector kind -> (the pick, when, the service's last result then)."""
        self._service: dict[str, str | None] = dict.fromkeys(self._dropdowns)
        """Selector kind -> the service's selection as last synced."""
        self._result_seen = ""

        self._take.on_click(lambda ev: on_take(self._event_client(ev)))
        self._release.on_click(lambda ev: on_release(self._event_client(ev)))
        for kind, button in self._buttons.items():
            button.on_click(self._make_click(kind))
        self._mission.on_update(self._make_select("select_mission", self._mission))
        self._controller.on_update(self._make_select("select_controller", self._controller))

    @property
    def vehicle_choice(self) -> str:
        """The vehicle selector's choice (a vehicle name or ALL_VEHICLES; '' without one)."""
        return "" if self._vehicle is None else self._vehicle.value

    def _event_client(self, ev: viser.GuiEvent) -> int:
        # A client's own widgets only get that client's events; -1 marks a server-side write.
        return -1 if ev.client_id is None else ev.client_id

    def _make_click(self, kind: str) -> Callable[[viser.GuiEvent], None]:
        def clicked(ev: viser.GuiEvent) -> None:
            client_id = self._event_client(ev)
            if kind in CONFIRMED_KINDS and self._is_operator(client_id):
                self._confirm(kind)
            else:
                # Not confirmed first: sent now, or refused with the reason if not the operator.
                self._on_request(client_id, kind, "")

        return clicked

    def _make_select(
        self, kind: str, dropdown: viser.GuiDropdownHandle[str]
    ) -> Callable[[viser.GuiEvent], None]:
        def selected(ev: viser.GuiEvent) -> None:
            if ev.client_id is None:
                return  # our own sync_selection() write, not a request
            value = dropdown.value
            with self._select_lock:
                self._pending[kind] = (value, time.monotonic(), self._result_seen)
            if not self._on_request(ev.client_id, kind, value):
                # Refused before it reached the service: back to the service's selection.
                with self._select_lock:
                    self._pending.pop(kind, None)
                    service = self._service[kind]
                self._show(dropdown, service)

        return selected

    def _confirm(self, kind: str) -> None:
        """Ask for confirmation in a modal; only the modal's confirm button sends the request."""
        label = self._labels[kind]
        gui = self.client.gui
        with gui.add_modal(f"{label}?") as modal:
            gui.add_markdown(_confirm_text(kind, self.vehicle_choice))
            confirm = gui.add_button(f"Confirm {label.lower()}", color="red")
            cancel = gui.add_button("Cancel")

        def confirmed(ev: viser.GuiEvent) -> None:
            if not modal.closed:
                modal.close()
            self._on_request(self._event_client(ev), kind, "")

        def cancelled(_: viser.GuiEvent) -> None:
            if not modal.closed:
                modal.close()
            self.show_result(f"{kind}: cancelled")

        confirm.on_click(confirmed)
        cancel.on_click(cancelled)

    def refresh(self, holder_client_id: int) -> None:
        """Enable the controls only if this client holds control."""
        mine = holder_client_id == self.client_id
        self._who.content = control_markdown(holder_client_id, self.client_id)
        self._take.disabled = holder_client_id >= 0
        self._take.visible = not mine
        self._release.visible = mine
        for button in self._buttons.values():
            button.disabled = not mine
        if self._vehicle is not None:
            self._vehicle.disabled = not mine
        self._mission.disabled = not (mine and self._has_missions)
        self._controller.disabled = not (mine and self._has_controllers)

    def show_result(self, text: str) -> None:
        """This client's last request and what became of it locally."""
        self._result.content = f"Your last request: {text}"

    def sync_selection(
        self, mission: str | None, controller: str | None, last_result: str = ""
    ) -> None:
        """Show the service's current selection (no request is sent for it), except in a
        selector whose pick the service has not answered yet (see the module docstring).

        ``last_result`` is the service's ``last_command_result``: a new refusal of a pick's
        kind answers it.
        """
        now = time.monotonic()
        shown: list[tuple[viser.GuiDropdownHandle[str], str | None]] = []
        with self._select_lock:
            for kind, value in (("select_mission", mission), ("select_controller", controller)):
                self._service[kind] = value
                pending = self._pending.get(kind)
                if pending is not None:
                    pick, t0, result_then = pending
                    refused = last_result != result_then and last_result.startswith(
                        f"{kind}: refused"
                    )
                    if not (value == pick or refused or now - t0 > SELECTION_PENDING_S):
                        if last_result != result_then:
                            # Moved on since the pick ("" or "building"): any refusal from
                            # now on answers it, even one worded as the one shown before.
                            self._pending[kind] = (pick, t0, "")
                        continue
                    del self._pending[kind]
                shown.append((self._dropdowns[kind], value))
            self._result_seen = last_result
        for dropdown, value in shown:
            self._show(dropdown, value)

    @staticmethod
    def _show(dropdown: viser.GuiDropdownHandle[str], value: str | None) -> None:
        if value is not None and value in dropdown.options and dropdown.value != value:
            # mypy reads viser's asymmetric `value` property as read-only; it is assignable.
            dropdown.value = value  # type: ignore[misc]


def _confirm_text(kind: str, vehicle: str) -> str:
    """What a confirmed command will do, to whom ('' = the single vehicle)."""
    if not vehicle:
        return "The vehicle's motors will spin." if kind == "arm" else "The vehicle will land now."
    who = "Every vehicle" if vehicle == ALL_VEHICLES else vehicle
    return f"{who}: the motors will spin." if kind == "arm" else f"{who}: lands now."
