"""The viser dashboard: a live view of the flight and the operator's buttons.

Threads (the control loop must never wait for the dashboard):

- the service's loop thread calls :meth:`Dashboard.update` (>= 10 Hz) and
  :meth:`Dashboard.show_mission`; both only store a reference (no lock, no I/O), so their cost is
  that of an attribute write;
- the dashboard's push thread wakes at ``update_hz``, takes the newest snapshot (older ones are
  dropped: coalescing) and writes it into viser's scene and GUI;
- viser's own threads serve the browsers and run the button callbacks, which only check who
  holds control and call ``submit(OperatorCommand)``, the service's thread-safe entry (it posts
  into the service's asyncio loop). Nothing here calls a controller.

One operator: the first client to press "Take control" with the operator token (its page
opened with the URL printed at start, ``?token=...``; see
:mod:`~groundstation.edges.dashboard.token`) holds it until it releases it or disconnects; every
other client watches, with its buttons disabled, and a request from it is refused here, before
``submit``. A page without the token can watch only, on loopback too.

Binding: 127.0.0.1:8080 by default. viser would bind 0.0.0.0 and silently take the next free
port; here a busy port is a :class:`DashboardError` with one line, and a non-loopback host needs
``allow_remote`` and prints a warning (the traffic is plain HTTP: the token can be read on the
way). viser's share-URL button and tunnel are off.
"""

from __future__ import annotations

import contextlib
import errno
import io
import ipaddress
import math
import os
import socket
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import viser

from groundstation.core.live_view import (
    COMMAND_KINDS,
    SELECT_KINDS,
    LiveSnapshot,
    MissionView,
    OperatorCommand,
    command_kind,
)
from groundstation.edges.dashboard.history import PlotHistory, Ring, Trail
from groundstation.edges.dashboard.panel import ClientControls, StatusPanel
from groundstation.edges.dashboard.scene import SceneView
from groundstation.edges.dashboard.status import status_markdown
from groundstation.edges.dashboard.token import TOKEN_PARAM, PageToken, new_token, token_matches
from groundstation.errors import GroundstationError, UsageError


class DashboardError(GroundstationError, OSError):
    """The dashboard cannot start (its port is taken, its host cannot be bound)."""


@dataclass(frozen=True)
class DashboardConfig:
    """Where the dashboard listens and how often it refreshes."""

    host: str = "127.0.0.1"
    """Interface to bind; anything but loopback needs ``allow_remote``."""
    port: int = 8080
    """TCP port (HTTP and websocket); 0 = any free port (tests). A busy port is an error."""
    allow_remote: bool = False
    """Allow a non-loopback ``host`` (a warning is printed: anyone who reaches it can watch;
    control needs the operator token, sent in clear over HTTP)."""
    update_hz: float = 15.0
    """Scene and status refresh rate, Hz (snapshots arriving faster are coalesced)."""
    plot_hz: float = 5.0
    """Plot refresh rate, Hz (each refresh resends the window)."""
    plot_window_s: float = 20.0
    """Time span of the live plots, s."""
    trail_s: float = 6.0
    """Length of the vehicle's fading trail, s."""

    def __post_init__(self) -> None:
        if not 0 <= self.port <= 65535:
            raise UsageError(f"dashboard port {self.port}: allowed 0..65535")
        for name, value, lo, hi in (
            ("update_hz", self.update_hz, 1.0, 60.0),
            ("plot_hz", self.plot_hz, 0.2, 30.0),
            ("plot_window_s", self.plot_window_s, 1.0, 600.0),
            ("trail_s", self.trail_s, 0.2, 120.0),
        ):
            if not (math.isfinite(value) and lo <= value <= hi):
                raise UsageError(f"dashboard {name} = {value!r}: allowed {lo:g}..{hi:g}")
        if not is_loopback(self.host) and not self.allow_remote:
            raise UsageError(
                f"dashboard host {self.host!r}: not a loopback address; binding another interface "
                "needs allow_remote (the explicit remote flag)"
            )


def is_loopback(host: str) -> bool:
    """True for 'localhost' and loopback IP literals (127.0.0.0/8, ::1)."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def check_port_free(host: str, port: int) -> None:
    """Raise :class:`DashboardError` if ``host:port`` cannot be bound for listening.

    Binds with SO_REUSEADDR, as asyncio's server does, so a port in TIME_WAIT counts as free
    and one with a listener as busy.
    """
    if port == 0:
        return
    try:
        infos = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM, flags=socket.AI_PASSIVE)
    except socket.gaierror as exc:
        raise DashboardError(
            f"dashboard host {host!r}: cannot resolve it ({exc.strerror})"
        ) from None
    for family, kind, proto, _, addr in infos:
        with socket.socket(family, kind, proto) as s:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            try:
                s.bind(addr)
            except OSError as exc:
                if exc.errno == errno.EADDRINUSE:
                    raise DashboardError(
                        f"dashboard port {port} on {host} is already in use (another dashboard "
                        "or program?): stop it or choose another port"
                    ) from None
                raise DashboardError(
                    f"dashboard {host}:{port}: cannot bind ({exc.strerror or exc})"
                ) from None


@dataclass(frozen=True)
class CostStats:
    """Durations of recent calls, s."""

    count: int
    """Calls measured (the newest ones, up to the buffer's size)."""
    median_s: float
    """Median, s."""
    p99_s: float
    """99th percentile, s."""
    max_s: float
    """Maximum, s."""


def _stats(ring: Ring) -> CostStats:
    d = ring.rows()[:, 0]
    if d.shape[0] == 0:
        return CostStats(0, math.nan, math.nan, math.nan)
    return CostStats(
        int(d.shape[0]), float(np.median(d)), float(np.percentile(d, 99)), float(d.max())
    )


def _refuse_share_url(*_args: object, **_kwargs: object) -> None:
    """Stands in for viser's share-URL request: no tunnel is ever opened."""
    return None


class Dashboard:
    """The viser dashboard. Nothing happens until :meth:`start`; :meth:`stop` on every exit path.

    ``submit`` must be thread-safe (it is called on viser's threads); ``missions`` are mission
    file paths (the argument of ``select_mission``), ``controllers`` controller names.
    """

    PANEL_WIDTH_PX = 440
    """Width of the side panel, px."""

    def __init__(
        self,
        config: DashboardConfig,
        submit: Callable[[OperatorCommand], None],
        missions: Sequence[str],
        controllers: Sequence[str],
    ) -> None:
        self.config = config
        self._submit = submit
        self._missions = list(missions)
        self._controllers = list(controllers)
        self._server: viser.ViserServer | None = None
        self._scene: SceneView | None = None
        self._status: StatusPanel | None = None
        # Written by the service's thread, read by the push thread: single references, so a
        # plain attribute (atomic under the GIL) needs no lock and never blocks the writer.
        self._latest: LiveSnapshot | None = None
        self._pending_mission: MissionView | None = None
        self._lock = threading.Lock()
        """Guards _holder, _controls, _gone."""
        self._refresh_lock = threading.RLock()
        """Serializes writes to the clients' control widgets, so the last writer shows the truth."""
        self._holder = -1
        self._controls: dict[int, ClientControls] = {}
        self._gone: set[int] = set()
        self._token = new_token()
        self._page_tokens: dict[int, PageToken] = {}
        self._token_verdicts: dict[int, bool] = {}
        """Client -> whether its page has the operator token (read at its first take)."""
        self._refusals = 0
        self._stop_event = threading.Event()
        self._thread: threading.Thread | None = None
        self._frames_pushed = 0
        self._push_cost = Ring(2048, 1)
        self._push_errors = 0
        self._stopped = False
        self._trail = Trail(max(2, round(config.trail_s * config.update_hz)))
        self._history = PlotHistory(config.plot_window_s, config.update_hz)
        # The push thread's own (only it reads or writes them):
        self._plot_every = max(1, round(config.update_hz / config.plot_hz))
        self._frame = 0
        self._pushed_snapshot: LiveSnapshot | None = None
        self._shown_mission: MissionView | None = None
        self._shown_selection: tuple[str, str, str, str] | None = None

    # --- life ---------------------------------------------------------------------------

    @property
    def url(self) -> str:
        """The address to open (after :meth:`start`), with the operator token."""
        if self._server is None:
            raise RuntimeError("dashboard not started")
        return f"http://{self._url_host()}:{self._server.get_port()}/?{TOKEN_PARAM}={self._token}"

    def _url_host(self) -> str:
        host = self.config.host
        return f"[{host}]" if ":" in host else host

    def start(self) -> None:
        """Bind, build the scene and panel, start the push thread, print the URL once."""
        if self._server is not None:
            raise RuntimeError("dashboard already started")
        cfg = self.config
        if not is_loopback(cfg.host):
            print(
                f"warning: dashboard listens on {cfg.host}:{cfg.port}: anyone who can reach this "
                "interface can watch; taking control needs the operator token in the printed URL, "
                "which crosses the network in clear (plain HTTP)",
                file=sys.stderr,
            )
        check_port_free(cfg.host, cfg.port)
        # viser prints its own banner (and would print 'localhost' for 0.0.0.0); we print one line.
        with contextlib.redirect_stdout(io.StringIO()):
            server = viser.ViserServer(host=cfg.host, port=cfg.port, verbose=False)
        if cfg.port != 0 and server.get_port() != cfg.port:
            # Lost a race for the port after the check: viser moved on to another one silently.
            bound = server.get_port()
            self._quiet_stop(server)
            raise DashboardError(
                f"dashboard port {cfg.port} on {cfg.host} is already in use (viser fell back to "
                f"{bound}): stop the other program or choose another port"
            )
        try:
            self._build(server)
        except Exception:
            # A half-built dashboard must not keep the port: stop, then let the error through.
            self._quiet_stop(server)
            raise
        self._thread = threading.Thread(target=self._run, name="dashboard-push", daemon=True)
        self._thread.start()
        print(f"dashboard: {self.url}", flush=True)

    def _build(self, server: viser.ViserServer) -> None:
        """Theme, camera, scene, shared panel and client hooks of a fresh server."""
        setattr(server, "request_share_url", _refuse_share_url)  # noqa: B010 - no tunnel, ever
        self._server = server
        server.gui.configure_theme(
            show_share_button=False, show_logo=False, control_width="large", dark_mode=False
        )
        server.gui.set_panel_label("groundstation")
        server.gui.main_panel.dock_right()
        server.gui.main_panel.set_width(self.PANEL_WIDTH_PX)
        server.initial_camera.position = (2.5, -2.9, 2.1)
        server.initial_camera.look_at = (0.0, 0.0, 0.7)
        server.initial_camera.up = (0.0, 0.0, 1.0)
        self._build_views(server)
        server.on_client_connect(self._on_connect)
        server.on_client_disconnect(self._on_disconnect)

    def _build_views(self, server: viser.ViserServer) -> None:
        """The scene and the shared panel (a fleet's dashboard builds its own)."""
        self._scene = SceneView(server, self._trail.points)
        self._status = StatusPanel(server.gui, self.config.plot_window_s)

    def stop(self) -> None:
        """Stop the push thread and the server (idempotent)."""
        if self._stopped:
            return
        self._stopped = True
        self._stop_event.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        if self._server is not None:
            self._quiet_stop(self._server)

    @staticmethod
    def _quiet_stop(server: viser.ViserServer) -> None:
        with contextlib.redirect_stdout(io.StringIO()):
            server.stop()

    def __enter__(self) -> Dashboard:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # --- the service's side (its loop thread) ----------------------------------------------

    def update(self, snapshot: LiveSnapshot) -> None:
        """Hand over the newest snapshot. Never blocks: the push thread sends it at update_hz."""
        self._latest = snapshot

    def show_mission(self, view: MissionView) -> None:
        """Hand over the static part of a (new) trial; drawn by the push thread."""
        self._pending_mission = view

    # --- figures -------------------------------------------------------------------------

    @property
    def operator_client_id(self) -> int:
        """Client holding control (-1 if nobody): for LiveSnapshot.operator_client_id."""
        return self._holder

    @property
    def frames_pushed(self) -> int:
        """Snapshots written to viser so far."""
        return self._frames_pushed

    @property
    def refusals(self) -> int:
        """Requests refused here because the client did not hold control."""
        return self._refusals

    @property
    def push_errors(self) -> int:
        """Pushes that failed (reported on stderr; the push thread carries on)."""
        return self._push_errors

    def push_cost(self) -> CostStats:
        """Wall time of the recent pushes (push thread)."""
        return _stats(self._push_cost)

    def client_ids(self) -> list[int]:
        """Clients with controls built."""
        with self._lock:
            return sorted(self._controls)

    # --- push thread ---------------------------------------------------------------------

    def _run(self) -> None:
        period_s = 1.0 / self.config.update_hz
        next_t = time.monotonic()
        while True:
            next_t += period_s
            delay = next_t - time.monotonic()
            if delay < 0.0:
                # Behind (a slow push, a busy machine): skip the missed frames, never burst.
                next_t = time.monotonic()
                delay = 0.0
            if self._stop_event.wait(delay):
                return
            t0 = time.perf_counter()
            try:
                if not self._push_frame():
                    continue
            except (RuntimeError, ValueError) as exc:
                self._push_errors += 1
                if self._push_errors <= 3:
                    print(f"dashboard: push failed ({type(exc).__name__}: {exc})", file=sys.stderr)
            self._push_cost.append([time.perf_counter() - t0])

    def _push_frame(self) -> bool:
        """Write what is new since the last frame into viser (push thread); False if nothing was."""
        mission = self._pending_mission
        snapshot = self._latest
        if mission is self._shown_mission and (
            snapshot is None or snapshot is self._pushed_snapshot
        ):
            return False
        if mission is not None and mission is not self._shown_mission:
            self._apply_mission(mission)
            self._shown_mission = mission
        if snapshot is not None and snapshot is not self._pushed_snapshot:
            self._frame += 1
            slow_frame = self._frame % self._plot_every == 0
            self._push(snapshot, plot=slow_frame)
            self._pushed_snapshot = snapshot
            selection = (
                snapshot.mission_source,
                snapshot.mission_name,
                snapshot.controller,
                snapshot.last_command_result,
            )
            # Also at the slow rate: a refused selection goes back to the service's.
            if selection != self._shown_selection or slow_frame:
                self._sync_selection(snapshot)
                self._shown_selection = selection
        return True

    def _apply_mission(self, view: MissionView) -> None:
        assert self._scene is not None
        self._trail.clear()
        self._history.clear()
        self._scene.set_mission(view)

    def _push(self, s: LiveSnapshot, *, plot: bool) -> None:
        assert self._server is not None and self._scene is not None and self._status is not None
        self._history.add(s)
        if s.p_world_m is not None:
            self._trail.add(s.p_world_m)
        with self._server.atomic():
            self._scene.push(s, self._trail.polyline())
            self._status.set_status(status_markdown(s))
        if plot:
            self._status.set_plots(self._history)
        self._frames_pushed += 1

    def _mission_option(self, s: LiveSnapshot) -> str | None:
        """The mission option (a path) of the service's mission: the same file if the snapshot
        names it, else the option whose file stem is the mission's name."""
        if s.mission_source:
            source = os.path.abspath(s.mission_source)
            for m in self._missions:
                if os.path.abspath(m) == source:
                    return m
            return None
        for m in self._missions:
            if m == s.mission_name or Path(m).stem == s.mission_name:
                return m
        return None

    def _sync_selection(self, s: LiveSnapshot) -> None:
        mission = self._mission_option(s)
        with self._refresh_lock:
            for c in self._controls_snapshot():
                c.sync_selection(mission, s.controller, s.last_command_result)

    # --- clients and control (viser's threads) -------------------------------------------

    def _controls_snapshot(self) -> list[ClientControls]:
        with self._lock:
            return list(self._controls.values())

    def _refresh_all(self) -> None:
        with self._refresh_lock:
            holder = self._holder
            for c in self._controls_snapshot():
                c.refresh(holder)

    def _on_connect(self, client: viser.ClientHandle) -> None:
        page_token = PageToken(client)
        page_token.ask()
        controls = self._new_controls(client)
        with self._lock:
            if client.client_id in self._gone:
                # Disconnected while its widgets were being built (both run on viser's pool).
                self._gone.discard(client.client_id)
                return
            self._controls[client.client_id] = controls
            self._page_tokens[client.client_id] = page_token
        with self._refresh_lock:
            controls.refresh(self._holder)
            s = self._latest
            if s is not None:
                controls.sync_selection(
                    self._mission_option(s), s.controller, s.last_command_result
                )

    def _new_controls(self, client: viser.ClientHandle) -> ClientControls:
        """One client's control widgets (a fleet's dashboard adds its vehicle selector)."""
        return ClientControls(
            client,
            self._missions,
            self._controllers,
            on_take=self._take_control,
            on_release=self._release_control,
            on_request=self.handle_request,
            is_operator=self._is_operator,
        )

    def _is_operator(self, client_id: int) -> bool:
        return client_id >= 0 and client_id == self._holder

    def _on_disconnect(self, client: viser.ClientHandle) -> None:
        with self._lock:
            known = self._controls.pop(client.client_id, None)
            self._page_tokens.pop(client.client_id, None)
            self._token_verdicts.pop(client.client_id, None)
            if known is None:
                self._gone.add(client.client_id)
            released = self._holder == client.client_id
            if released:
                self._holder = -1
        if released:
            self._refresh_all()

    def _has_token(self, client_id: int) -> bool:
        """Whether ``client_id``'s page was opened with the operator token (asked once)."""
        with self._lock:
            verdict = self._token_verdicts.get(client_id)
            page_token = self._page_tokens.get(client_id)
        if verdict is not None:
            return verdict
        verdict = page_token is not None and token_matches(page_token.read(), self._token)
        with self._lock:
            if client_id in self._page_tokens:
                self._token_verdicts[client_id] = verdict
        return verdict

    def _take_control(self, client_id: int) -> None:
        with self._lock:
            controls = self._controls.get(client_id)
        if controls is None:
            return
        if not self._has_token(client_id):
            with self._lock:
                self._refusals += 1
            controls.show_result(
                "take control: refused: this page was not opened with the operator token "
                f"(the URL printed at start, ending ?{TOKEN_PARAM}=...): it can watch only"
            )
            return
        with self._lock:
            controls = self._controls.get(client_id)
            holder = self._holder
            taken = controls is not None and holder < 0
            if taken:
                self._holder = client_id
        if controls is None:
            return
        if taken:
            self._refresh_all()
            controls.show_result("take control: accepted")
        else:
            controls.show_result(f"take control: refused: client {holder} holds control")

    def _release_control(self, client_id: int) -> None:
        with self._lock:
            released = self._holder == client_id
            if released:
                self._holder = -1
            controls = self._controls.get(client_id)
        if released:
            self._refresh_all()
        if controls is not None:
            controls.show_result("release control: " + ("accepted" if released else "not held"))

    def handle_request(self, client_id: int, kind: str, arg: str = "") -> bool:
        """Entry point of every button press and selection: submit it if ``client_id`` holds
        control (and a selection names one of the options offered), else refuse it here.
        Returns True if it was submitted."""
        return self._request(client_id, kind, arg, self._submit)

    def _request(
        self,
        client_id: int,
        kind: str,
        arg: str,
        submit: Callable[[OperatorCommand], None],
        target_refusal: str = "",
        target: str = "",
    ) -> bool:
        """Check a request and hand it to ``submit``; ``target_refusal`` (a fleet's unknown
        vehicle) refuses it like the dashboard's own checks, ``target`` names where it went."""
        with self._lock:
            holder = self._holder
            controls = self._controls.get(client_id)
        reason = ""
        command = command_kind(kind)
        if command is None:
            reason = f"unknown command (allowed: {', '.join(COMMAND_KINDS)})"
        elif holder < 0:
            reason = "nobody holds control: press Take control first"
        elif holder != client_id:
            reason = f"client {holder} holds control"
        elif kind == "select_mission" and arg not in self._missions:
            # The selectors offer only these; anything else did not come from them.
            reason = f"mission {arg!r} is not offered here"
        elif kind == "select_controller" and arg not in self._controllers:
            reason = f"controller {arg!r} is not offered here"
        elif target_refusal:
            reason = target_refusal
        if reason or command is None:
            with self._lock:
                self._refusals += 1
            if controls is not None:
                controls.show_result(f"{kind}: refused: {reason}")
                if kind in SELECT_KINDS:
                    s = self._latest
                    if s is not None:
                        with self._refresh_lock:
                            controls.sync_selection(
                                self._mission_option(s), s.controller, s.last_command_result
                            )
            return False
        try:
            submit(OperatorCommand(kind=command, arg=arg, client_id=client_id))
        except RuntimeError as exc:
            # The service's loop is closed (shutting down): say so instead of pretending.
            if controls is not None:
                controls.show_result(f"{kind}: not sent: the service is not running ({exc})")
            return False
        if controls is not None:
            controls.show_result(f"{kind}: sent{target} (the result shows under Status)")
        return True
