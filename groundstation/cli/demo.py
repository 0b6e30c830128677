"""``groundstation demo``: the mock vehicle, the live service and the dashboard, ready to fly.

Starts ``groundstation mock`` (a PX4 look-alike on MAVLink UDP with a simulated quadrotor and a
mock mocap on zenoh) as a child process, then the live service in operator mode with the viser
dashboard on http://127.0.0.1:8080. One click on "Start trial" arms, takes off, flies the circle
trial with Tube-MPC and lands. On the ground the Mission and Controller selectors change what
the next click flies (the missions next to --mission; the service refuses a change in flight).
Ctrl-C lands (if flying), stops the mock and closes the log: the mock runs in a process
group of its own, so the terminal's SIGINT reaches the demo alone (the dashboard's process
ignores it), and it exits with the demo even if the demo is killed (a parent-death signal).
``--fast-sim`` instead flies the circle in the fast simulator and prints its metrics.
"""

from __future__ import annotations

import argparse
import asyncio
import logging
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

from groundstation.cli import sim as cmd_sim
from groundstation.cli.calibration_options import add_airframe_option
from groundstation.config.calibration_dir import load_calibration, resolve_calibration_dir
from groundstation.config.mission_loader import load_mission
from groundstation.config.mocap_config import load_mocap_config
from groundstation.core.controllers.registry import CONTROLLERS
from groundstation.core.live_view import LiveSnapshot, MissionView
from groundstation.edges.dashboard.process import DashboardProcess
from groundstation.edges.dashboard.server import DashboardConfig
from groundstation.edges.mavlink.link_config import Px4LinkConfig
from groundstation.edges.mavlink.signing import load_signing_key
from groundstation.edges.parent_watch import ParentDeathSignal
from groundstation.edges.realtime import (
    DEFAULT_PRIORITY,
    bound_gil_wait,
    enable_realtime,
    freeze_heap,
    realtime_permitted,
    to_normal_priority,
)
from groundstation.errors import CalibrationError, UsageError
from groundstation.live.operator import OneClickStart
from groundstation.live.service import LiveService
from groundstation.live.settings import LIVE_CONTROLLERS, LiveSettings

DEMO_MOCK_ALIGNMENT = ("--ekf2-fusion-delay", "5", "--ev-alignment", "1")
"""The demo's mock arms about 6 s after it starts (real PX4 with vision only: 30-40 s)."""
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)
"""How a demo is meant to end: after one of these the service has landed (or was on the ground)
and closed the log, so the demo exits 0 rather than the service's 128 + signal."""


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``demo`` command."""
    p = sub.add_parser(
        "demo",
        help="mock vehicle + live service + dashboard on the embedded defaults, ready to fly",
        description=(__doc__.split("\n\n")[1] if __doc__ else "")
        + " The mock's EKF2 fuses vision 5 s after it starts and arming is accepted about 1 s "
        "later (real PX4 with vision only takes 30-40 s; `groundstation mock` defaults to 30 s): "
        "a take-off clicked earlier waits for it.",
    )
    p.add_argument(
        "--mission",
        default="missions/circle.toml",
        help="mission file (default missions/circle.toml)",
    )
    p.add_argument(
        "--controller",
        default="tube-mpc",
        help=f"position controller: {', '.join(CONTROLLERS)} (default tube-mpc)",
    )
    p.add_argument(
        "--port", type=int, default=8080, help="dashboard port on 127.0.0.1 (default 8080)"
    )
    p.add_argument(
        "--calibration", default=None, help="calibration directory (default ./calibration)"
    )
    p.add_argument(
        "--mavlink-port",
        type=int,
        default=14540,
        help="ground-station MAVLink port (default 14540)",
    )
    p.add_argument(
        "--mock-port",
        type=int,
        default=14580,
        help="the mock vehicle's MAVLink port (default 14580)",
    )
    p.add_argument(
        "--mock-control-port",
        type=int,
        default=14590,
        help="the mock's control channel port (default 14590)",
    )
    p.add_argument("--log", default=None, help="MCAP log (default logs/demo-<time>.mcap)")
    p.add_argument(
        "--signing-key",
        default=None,
        metavar="FILE",
        help="MAVLink 2 signing with the 32-byte key in FILE (raw, or 64 hex digits; mode 600), "
        "the same key for the mock and the service, as `groundstation mock` and "
        "`groundstation fly` take it",
    )
    rt = p.add_mutually_exclusive_group()
    rt.add_argument(
        "--realtime",
        type=int,
        default=None,
        metavar="PRIO",
        help="SCHED_FIFO priority of the service and the mock (default: "
        f"{DEFAULT_PRIORITY} when the OS permits it, else normal scheduling): the browser on "
        "this machine renders the scene in software and must not delay the flight",
    )
    rt.add_argument(
        "--no-realtime",
        action="store_true",
        help="normal scheduling even where SCHED_FIFO is permitted",
    )
    p.add_argument(
        "--fast-sim",
        action="store_true",
        help="fly the mission in the fast simulator instead and print metrics",
    )
    p.set_defaults(func=run)
    add_airframe_option(p)


def _realtime_priority(args: argparse.Namespace) -> int | None:
    """The SCHED_FIFO priority to fly at, or None for normal scheduling."""
    if args.no_realtime:
        return None
    if args.realtime is not None:
        # Checked before anything starts, so that a refusal leaves nothing running.
        if not 1 <= args.realtime <= 99:
            raise UsageError(
                f"--realtime {args.realtime}: the SCHED_FIFO priority must be in 1..99"
            )
        if not realtime_permitted():
            raise UsageError(
                f"--realtime {args.realtime}: not permitted (SCHED_FIFO needs root, CAP_SYS_NICE "
                "or an rtprio limit); --no-realtime flies at normal scheduling"
            )
        return int(args.realtime)
    return DEFAULT_PRIORITY if realtime_permitted() else None


def run(args: argparse.Namespace) -> int:
    """Run the demo until Ctrl-C (or, with --fast-sim, one simulated flight)."""
    if args.fast_sim:
        ns = argparse.Namespace(
            mission=args.mission,
            controller=args.controller,
            seed=0,
            log=None,
            attitude="px4",
            calibration=args.calibration,
            json=False,
        )
        return cmd_sim.run(ns)
    if args.controller not in CONTROLLERS:
        raise UsageError(
            f"--controller {args.controller!r}: unknown (allowed: {', '.join(CONTROLLERS)})"
        )
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(message)s")
    mission = load_mission(args.mission)
    cal = load_calibration(args.calibration)
    cal_dir = resolve_calibration_dir(args.calibration) or Path("calibration")
    mocap_path = cal_dir / "mocap.toml"
    if not mocap_path.exists():
        raise CalibrationError(f"{mocap_path}: missing: the demo needs the mocap stream settings")
    log = (
        Path(args.log) if args.log else Path("logs") / f"demo-{time.strftime('%Y%m%d-%H%M%S')}.mcap"
    )
    # Loaded (and a bad file refused) before anything starts.
    signing_key = None if args.signing_key is None else load_signing_key(args.signing_key)
    settings = LiveSettings(
        mission=mission,
        controller=args.controller,
        calibration=cal,
        mocap=load_mocap_config(mocap_path),
        link=Px4LinkConfig(url=f"udpin://127.0.0.1:{args.mavlink_port}", signing_key=signing_key),
        log_path=log,
        auto=False,
    )
    mock_cmd = [
        sys.executable,
        "-m",
        "groundstation",
        "mock",
        "--ports",
        f"{args.mock_port}:{args.mavlink_port}",
        "--control-port",
        str(args.mock_control_port),
        "--calibration",
        cal.argument or str(cal_dir),
        # PX4's EKF2 alignment after boot (30 s) shortened to 5 s + 1 s for the demo.
        *DEMO_MOCK_ALIGNMENT,
        *(() if args.signing_key is None else ("--signing-key", str(args.signing_key))),
    ]
    missions = sorted(str(p) for p in Path(args.mission).parent.glob("*.toml")) or [args.mission]
    # The service is built before the dashboard, which its views feed: late binding.
    views: list[Callable[[LiveSnapshot], None]] = []
    scenes: list[Callable[[MissionView], None]] = []

    def fan_out(snap: LiveSnapshot) -> None:
        for view in views:
            view(snap)

    def show_mission(view: MissionView) -> None:
        for scene in scenes:
            scene(view)

    priority = _realtime_priority(args)
    service = LiveService(settings, views=[fan_out], mission_view=show_mission)
    one_click = OneClickStart(service.submit)
    dashboard = DashboardProcess(
        DashboardConfig(port=args.port), one_click.submit, missions, list(LIVE_CONTROLLERS)
    )
    dashboard.start()
    # The service shows its mission when it starts and again after every accepted selection.
    scenes.append(dashboard.show_mission)
    views.extend([one_click.update, dashboard.update])
    if priority is not None:
        mock_cmd += ["--realtime", str(priority)]
    # Out of the terminal's process group: Ctrl-C must leave the mock flying until the service
    # has landed it through PX4. It gets SIGTERM if the demo dies. It raises its own priority
    # after its set-up (numba compiling its physics).
    mock = subprocess.Popen(
        mock_cmd,
        stdin=subprocess.DEVNULL,
        process_group=0,
        preexec_fn=ParentDeathSignal(signal.SIGTERM, then=to_normal_priority),
    )
    if priority is not None:
        # After the set-up (the tube design), before the loop and zenoh's threads; permitted
        # (checked above).
        enable_realtime(priority)
    print(
        "demo: "
        + (
            f"service and mock under SCHED_FIFO {priority}"
            if priority is not None
            else "normal scheduling (a busy machine can delay the flight: see --realtime)"
        ),
        flush=True,
    )
    print(
        f"demo: dashboard at {dashboard.url} — press 'Take control', then 'Start trial'. Ctrl-C to stop.",
        flush=True,
    )
    try:
        bound_gil_wait()  # zenoh's threads share this process's GIL with the loop
        freeze_heap()
        code = asyncio.run(service.run())
        return 0 if code in (128 + int(sig) for sig in STOP_SIGNALS) else code
    finally:
        dashboard.stop()
        mock.terminate()
        try:
            mock.wait(timeout=10)
        except subprocess.TimeoutExpired:
            mock.kill()
        print(f"demo: log {log}", flush=True)
