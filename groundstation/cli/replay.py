"""``groundstation replay LOG``: play a log on the wall clock into the live views, or re-run a
controller on it (open-loop counterfactual).

Playback feeds the same views the live service feeds: the terminal status line always, the
viser dashboard with ``--dashboard``. At a terminal: space pauses/resumes, ``,``/``.`` seek
5 s back/forward, ``-``/``+`` halve/double the speed, ``q`` quits.

``--controller NAME`` re-runs NAME on the logged estimates and references and writes what it
would have commanded to a new log (``--out``), with ``--plot PNG`` the overlay of commanded
accelerations (flown vs counterfactual).
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import math
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from groundstation.analysis.replay import Player, counterfactual, plot_counterfactual
from groundstation.cli.calibration_options import add_airframe_option
from groundstation.core.controllers.registry import SIM_CONTROLLERS
from groundstation.core.live_view import LiveSnapshot, MissionView
from groundstation.edges.fleet_log import select_vehicle
from groundstation.edges.mcap_log import read_log
from groundstation.errors import UsageError

SEEK_STEP_S = 5.0


def register(subparsers: Any) -> None:
    """Add the ``replay`` command."""
    p = subparsers.add_parser(
        "replay",
        help="play a log on the wall clock into the live views, or re-run a controller on it",
        description="Play LOG at --speed x real time into the terminal status line (and the "
        "dashboard with --dashboard). With --controller NAME: re-run NAME on the logged "
        "estimates and references and log what it would have commanded (open loop).",
    )
    p.add_argument("log", metavar="LOG", help="MCAP log")
    p.add_argument("--speed", type=float, default=1.0, help="speed factor (default 1.0)")
    p.add_argument("--start", type=float, default=None, help="start at log time T (s)")
    p.add_argument("--dashboard", action="store_true", help="also show it on the viser dashboard")
    p.add_argument("--port", type=int, default=8080, help="dashboard port (default 8080)")
    p.add_argument("--quiet", action="store_true", help="no terminal status line")
    p.add_argument(
        "--vehicle", metavar="NAME", default=None, help="a fleet log's vehicle to play or re-run"
    )
    p.add_argument(
        "--controller",
        default=None,
        help=f"re-run this controller open loop ({', '.join(SIM_CONTROLLERS)})",
    )
    p.add_argument("--out", default=None, help="counterfactual log (default LOG-cf-NAME.mcap)")
    p.add_argument(
        "--calibration",
        default=None,
        help="with --controller: use this calibration directory instead of the log's metadata",
    )
    p.add_argument("--plot", default=None, help="with --controller: overlay PNG of the commands")
    p.set_defaults(func=run)
    add_airframe_option(p)


class ConsoleView:
    """A live view on the terminal: one status line, refreshed at most ``rate_hz``."""

    def __init__(self, rate_hz: float = 4.0, stream: Any = None) -> None:
        self._dt = 1.0 / rate_hz
        self._last = -math.inf
        self._stream = stream if stream is not None else sys.stdout
        self.player: Player | None = None

    def show_mission(self, view: MissionView) -> None:
        """Print the mission once."""
        print(
            f"mission {view.name}: {len(view.reference_path_world_m)} reference points",
            file=self._stream,
        )

    def update(self, s: LiveSnapshot) -> None:
        """Print the status line (rate-limited on the wall clock)."""
        now = time.monotonic()
        if now - self._last < self._dt:
            return
        self._last = now
        err = (
            f"|e| {math.sqrt(sum(c * c for c in s.position_error_m)):.3f} m"
            if s.position_error_m is not None
            else "|e| n/a"
        )
        extra = ""
        if self.player is not None:
            extra = f" x{self.player.speed:g}{' PAUSED' if self.player.paused else ''}"
        line = (
            f"\rt {s.t_s:8.2f} s  {s.flight_state:<8} {err}  mocap {s.mocap_rate_hz:5.1f} Hz  "
            f"tube viol {s.tube_violations}{extra}   "
        )
        self._stream.write(line)
        self._stream.flush()


@contextlib.contextmanager
def _keys(player: Player) -> Iterator[None]:
    """Single-key control at a terminal (no-op elsewhere)."""
    if not sys.stdin.isatty():
        yield
        return
    import termios
    import tty

    fd = sys.stdin.fileno()
    saved = termios.tcgetattr(fd)
    loop = asyncio.get_running_loop()

    def on_key() -> None:
        ch = sys.stdin.read(1)
        if ch == " ":
            player.toggle_pause()
        elif ch == ".":
            player.seek(player.position_t_s + SEEK_STEP_S)
        elif ch == ",":
            player.seek(player.position_t_s - SEEK_STEP_S)
        elif ch == "+":
            player.set_speed(min(1000.0, player.speed * 2.0))
        elif ch == "-":
            player.set_speed(max(0.01, player.speed / 2.0))
        elif ch in ("q", "\x03"):
            player.stop()

    try:
        tty.setcbreak(fd)
        loop.add_reader(fd, on_key)
        yield
    finally:
        loop.remove_reader(fd)
        termios.tcsetattr(fd, termios.TCSADRAIN, saved)


def _counterfactual(args: argparse.Namespace) -> int:
    if args.controller not in SIM_CONTROLLERS:
        raise UsageError(
            f"--controller {args.controller!r}: unknown controller (allowed: {', '.join(SIM_CONTROLLERS)})"
        )
    src = Path(args.log)
    own = "" if args.vehicle is None else f"-{args.vehicle}"
    out = (
        Path(args.out) if args.out else src.with_name(f"{src.stem}{own}-cf-{args.controller}.mcap")
    )
    controllers = params = None
    if args.calibration is not None:
        from groundstation.config.calibration_dir import load_calibration

        cal = load_calibration(args.calibration)
        controllers, params = cal.controllers, cal.params
    res = counterfactual(
        src, args.controller, out, controllers=controllers, params=params, vehicle=args.vehicle
    )
    print(
        f"{src}: re-ran {res.controller} (flown: {res.original_controller or 'unknown'}) on "
        f"{res.ticks} ticks, open loop; |u_cf - u_flown| rms {res.accel_diff_rms_mps2:.4f} m/s^2, "
        f"max {res.accel_diff_max_mps2:.4f} m/s^2; {res.fallbacks} fallback steps"
    )
    print(f"counterfactual log: {res.out_path}")
    if args.plot:
        print(f"overlay: {plot_counterfactual(src, res.out_path, args.plot, args.vehicle)}")
    return 0


async def _play(player: Player) -> None:
    with _keys(player):
        await player.run()


def run(args: argparse.Namespace) -> int:
    """Play, or re-run a controller."""
    if args.controller is not None:
        return _counterfactual(args)
    raw = select_vehicle(read_log(args.log), args.vehicle)
    views: list[Any] = []
    console = None
    if not args.quiet:
        console = ConsoleView()
        views.append(console)
    dash = None
    if args.dashboard:
        from groundstation.edges.dashboard.server import Dashboard, DashboardConfig

        # Replay takes no operator command: the buttons' requests are dropped.
        dash = Dashboard(DashboardConfig(port=args.port), lambda _cmd: None, [], [])
        views.append(dash)
    try:
        player = Player(raw, views=views, speed=args.speed)
    except ValueError as exc:
        raise UsageError(f"replay: {exc}") from None
    if console is not None:
        console.player = player
    if args.start is not None:
        player.seek(args.start)
    try:
        if dash is not None:
            dash.start()
            print(f"dashboard: {dash.url}")
        asyncio.run(_play(player))
    finally:
        if dash is not None:
            dash.stop()
    if console is not None:
        print()
    print(
        f"played {player.messages_sent} messages up to t = {player.position_t_s:.2f} s "
        f"({player.snapshots_sent} snapshots)"
    )
    return 0
