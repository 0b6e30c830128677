"""``groundstation fly MISSION``: preflight, arm, take off, fly the trial, land, write the log.

A formation mission (a ``[formation]`` table) flies every vehicle of it from this one process
(:class:`~groundstation.live.fleet.FleetService`): vehicle i on the ``--vehicle`` URL's port + i,
one log with each vehicle's channels under ``/<name>``; the exit code is the fleet's.

Exit codes: 0 trial flown and landed; 2 the flight ended early (failsafe, abort) with the vehicle
landed and disarmed; 3 could not arm; 4 stop requested but the landing was not confirmed in time;
5 link to PX4 lost; 6 flown and landed but the log could not be written to its end (disk full;
it reads up to the failure); 130 / 143 stopped by SIGINT / SIGTERM after landing.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import logging
from collections.abc import Callable
from pathlib import Path
from typing import Any

from groundstation.cli.calibration_options import add_airframe_option
from groundstation.config.calibration_dir import load_calibration, resolve_calibration_dir
from groundstation.config.mission_loader import load_mission
from groundstation.config.mocap_config import load_mocap_config
from groundstation.core.live_view import LiveSnapshot
from groundstation.edges.foxglove_live import FOXGLOVE_PORT, LOOPBACK, LiveViewConfig
from groundstation.edges.mavlink.link_config import Px4LinkConfig
from groundstation.edges.mavlink.signing import SigningKey, load_signing_key
from groundstation.edges.realtime import bound_gil_wait, enable_realtime, freeze_heap
from groundstation.errors import CalibrationError, UsageError
from groundstation.live.service import LiveService
from groundstation.live.settings import LIVE_CONTROLLERS, TICK_SOURCES, LiveSettings, TickSource
from groundstation.live.stats import timing_summary

_log = logging.getLogger(__name__)


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``fly`` command."""
    p = sub.add_parser(
        "fly",
        help="fly a mission against PX4 or the mock vehicle (real sockets, wall clock)",
        description="Fly MISSION: mocap over zenoh in, PX4 offboard over MAVLink UDP out. "
        "Preflight checks, arm, take off to the trial's start point, fly the trial, land, "
        "disarm. SIGINT/SIGTERM lands (or hands to PX4's land) and closes the log; a second "
        "signal asks PX4 to land and exits at once.",
    )
    p.add_argument("mission", help="mission file (TOML)")
    p.add_argument(
        "--controller",
        default="tube-mpc",
        help=f"one of {', '.join(LIVE_CONTROLLERS)} (default tube-mpc)",
    )
    p.add_argument(
        "--vehicle",
        default="udpin://0.0.0.0:14540",
        help="MAVLink link URL (default udpin://0.0.0.0:14540, PX4's offboard port); a "
        "formation's vehicle i uses its port + i (PX4 SITL's instance ports)",
    )
    p.add_argument(
        "--calibration",
        default=None,
        help="calibration directory (vehicle.toml, controllers.toml, mocap.toml)",
    )
    p.add_argument(
        "--log", default=None, help="MCAP log (default logs/fly-<mission>-<controller>-<time>.mcap)"
    )
    p.add_argument("--no-dashboard", action="store_true", help="fly without the web dashboard")
    p.add_argument(
        "--dashboard-port",
        type=int,
        default=8080,
        help="dashboard port on 127.0.0.1 (default 8080)",
    )
    p.add_argument(
        "--operator",
        action="store_true",
        help="wait for the operator's clicks instead of flying automatically",
    )
    p.add_argument(
        "--tick-source",
        default="mocap",
        choices=TICK_SOURCES,
        help="what starts a control tick: the pose nearest its deadline (mocap, default: least "
        "latency) or the deadline itself (clock)",
    )
    p.add_argument(
        "--realtime",
        type=int,
        nargs="?",
        const=10,
        default=None,
        metavar="PRIO",
        help="run under SCHED_FIFO at PRIO (default 10; needs root or CAP_SYS_NICE): on a busy "
        "host a normal-priority process can wait for a CPU long enough to stale the mocap",
    )
    p.add_argument(
        "--tag-setpoints",
        action="store_true",
        help="bench: carry the mocap sequence number of the pose each attitude setpoint was "
        "computed from in SET_ATTITUDE_TARGET.time_boot_ms (PX4 ignores the field)",
    )
    p.add_argument(
        "--arm-timeout",
        type=float,
        default=LiveSettings.auto_arm_timeout_s,
        metavar="S",
        help="without --operator: give up (exit 3) if not armed this long after start-up "
        f"(default {LiveSettings.auto_arm_timeout_s:g} s: EKF2 on external vision alone takes "
        "28-40 s after PX4 boots before it fuses vision, so a cold boot fits)",
    )
    p.add_argument(
        "--signing-key",
        default=None,
        metavar="FILE",
        help="MAVLink 2 signing with the 32-byte key in FILE (raw, or 64 hex digits; mode 600): "
        "everything sent is signed, unsigned or wrongly signed vehicle messages are dropped "
        "(PX4's allow-list excepted)",
    )
    p.add_argument(
        "--foxglove",
        type=int,
        nargs="?",
        const=FOXGLOVE_PORT,
        default=None,
        metavar="PORT",
        help="serve the log's channels live to Foxglove over WebSocket on PORT (default "
        f"{FOXGLOVE_PORT}); open ws://127.0.0.1:PORT in Foxglove",
    )
    p.add_argument(
        "--foxglove-host",
        default=None,
        metavar="ADDR",
        help=f"address the --foxglove server binds (default {LOOPBACK}; another address lets "
        "anyone on that network watch the flight)",
    )
    p.add_argument("--json", action="store_true", help="print timing figures as JSON at the end")
    # Test-only (docs/faults.md, the fault matrix): from S s into the trial every controller
    # step reports a solver failure, so the live fallback path runs. Hidden from --help.
    p.add_argument("--test-solver-failure-after", type=float, default=None, help=argparse.SUPPRESS)
    p.set_defaults(func=run)
    add_airframe_option(p)


def settings_from_args(args: argparse.Namespace) -> LiveSettings:
    """Load and validate everything ``fly`` needs."""
    import time

    mission = load_mission(args.mission)
    if args.controller not in LIVE_CONTROLLERS:
        raise UsageError(
            f"--controller {args.controller!r}: unknown (allowed: {', '.join(LIVE_CONTROLLERS)})"
        )
    cal = load_calibration(args.calibration)
    cal_dir = resolve_calibration_dir(args.calibration)
    mocap_path = (cal_dir or Path("calibration")) / "mocap.toml"
    if not mocap_path.exists():
        raise CalibrationError(f"{mocap_path}: missing: fly needs the mocap stream and lab origin")
    mocap = load_mocap_config(mocap_path)
    log = (
        Path(args.log)
        if args.log
        else Path("logs")
        / f"fly-{mission.name}-{args.controller}-{time.strftime('%Y%m%d-%H%M%S')}.mcap"
    )
    return LiveSettings(
        mission=mission,
        controller=args.controller,
        calibration=cal,
        mocap=mocap,
        link=Px4LinkConfig(url=args.vehicle, signing_key=_signing_key(args)),
        log_path=log,
        foxglove=_foxglove(args),
        auto=not args.operator,
        tick_source=TickSource(getattr(args, "tick_source", "mocap")),
        tag_setpoints=bool(getattr(args, "tag_setpoints", False)),
        auto_arm_timeout_s=float(getattr(args, "arm_timeout", LiveSettings.auto_arm_timeout_s)),
    )


def _foxglove(args: argparse.Namespace) -> LiveViewConfig | None:
    port, host = getattr(args, "foxglove", None), getattr(args, "foxglove_host", None)
    if port is None:
        if host is not None:
            raise UsageError("--foxglove-host needs --foxglove")
        return None
    return LiveViewConfig(port=port, host=host or LOOPBACK)


def _signing_key(args: argparse.Namespace) -> SigningKey | None:
    path = getattr(args, "signing_key", None)
    return None if path is None else load_signing_key(path)


def _signing_hint(service: LiveService, code: int) -> str | None:
    """One line when the vehicle's messages failed the signature check on a failed flight."""
    rejected = service.signing_rejected
    if code == 0 or not rejected:
        return None
    return (
        f"MAVLink signing: {rejected} vehicle messages were dropped as unsigned or signed with "
        "another key: does the vehicle hold the key of --signing-key?"
    )


def run(args: argparse.Namespace) -> int:
    """Fly; returns 0 after a landed flight (see the module docstring for the others)."""
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(message)s")
    settings = settings_from_args(args)
    if settings.mission.formation is not None:
        return _run_fleet(args, settings)
    if settings.foxglove is not None and not settings.foxglove.loopback_only:
        _log.warning(
            "--foxglove-host %s: anyone who can reach this address can watch the flight live",
            settings.foxglove.host,
        )
    dashboard = None
    views: list[Callable[[LiveSnapshot], None]] = []
    if not args.no_dashboard:
        from groundstation.edges.dashboard.process import DashboardProcess
        from groundstation.edges.dashboard.server import DashboardConfig

        # The service is built after the dashboard, whose clicks must reach it: late binding.
        holder: list[LiveService] = []
        # The selectors offer the missions next to the given one and every live controller;
        # the service accepts a change only on the ground, disarmed.
        missions = sorted(str(m) for m in Path(args.mission).parent.glob("*.toml"))
        if str(args.mission) not in missions:
            missions.insert(0, str(args.mission))
        dashboard = DashboardProcess(
            DashboardConfig(port=args.dashboard_port),
            lambda cmd: holder[0].submit(cmd) if holder else None,
            missions,
            list(LIVE_CONTROLLERS),
        )
        dashboard.start()
        views.append(dashboard.update)
    service = LiveService(
        settings,
        views=views,
        mission_view=dashboard.show_mission if dashboard is not None else None,
    )
    after_s = getattr(args, "test_solver_failure_after", None)
    if after_s is not None:
        _inject_solver_failure(service, float(after_s))
    if dashboard is not None:
        holder.append(service)
        print(f"dashboard at {dashboard.url}", flush=True)
    if args.realtime is not None:
        # After the set-up (a tube design is CPU work that must not run at RT priority, where
        # it would starve the other RT processes), before the loop and zenoh's threads.
        n = enable_realtime(args.realtime)
        _log.info("SCHED_FIFO priority %d on %d threads", args.realtime, n)
    print(
        f"flying {settings.mission.name} with {settings.controller}; log: {settings.log_path}",
        flush=True,
    )
    try:
        bound_gil_wait()  # zenoh's threads share this process's GIL with the loop
        freeze_heap()
        code = asyncio.run(service.run())
    finally:
        if dashboard is not None:
            dashboard.stop()
    hint = _signing_hint(service, code)
    if hint is not None:
        print(hint, flush=True)
    summary = timing_summary(service.stats)
    if args.json:
        print(json.dumps({"exit_code": code, "log": str(settings.log_path), **summary}, indent=2))
    else:
        print(f"done (exit {code}); log: {settings.log_path}")
    return code


FLEET_REFUSED = ("test_solver_failure_after",)
"""Options a formation flight refuses (one vehicle's test hooks)."""


def _run_fleet(args: argparse.Namespace, settings: LiveSettings) -> int:
    """Fly every vehicle of a formation mission; the fleet's exit code."""
    from groundstation.live.fleet import FleetService

    for name in FLEET_REFUSED:
        if getattr(args, name, None) is not None:
            flag = "--" + name.replace("_", "-")
            raise UsageError(f"{flag}: not for a formation mission (fly one vehicle's mission)")
    fleet = FleetService(settings)
    dashboard = None
    if not args.no_dashboard:
        from groundstation.edges.dashboard.fleet import FleetPump
        from groundstation.edges.dashboard.process import FleetDashboardProcess
        from groundstation.edges.dashboard.server import DashboardConfig

        dashboard = FleetDashboardProcess(
            DashboardConfig(port=args.dashboard_port),
            fleet,
            min_separation_m=fleet.formation.min_separation_m,
        )
        dashboard.start()
        fleet.pumps.append(FleetPump(fleet, dashboard))
        print(f"dashboard at {dashboard.url}", flush=True)
    if args.realtime is not None:
        n = enable_realtime(args.realtime)
        _log.info("SCHED_FIFO priority %d on %d threads", args.realtime, n)
    names = ", ".join(fleet.vehicles)
    print(
        f"flying formation {settings.mission.name} ({names}) with {settings.controller}; "
        f"log: {settings.log_path}",
        flush=True,
    )
    try:
        bound_gil_wait()
        freeze_heap()
        code = asyncio.run(fleet.run())
    finally:
        if dashboard is not None:
            dashboard.stop()
    per_vehicle = {name: timing_summary(svc.stats) for name, svc in fleet.services.items()}
    if args.json:
        out = {"exit_code": code, "log": str(settings.log_path), "vehicles": per_vehicle}
        print(json.dumps(out, indent=2))
    else:
        for name, svc in fleet.services.items():
            print(f"{name}: exit {svc.exit_code}", flush=True)
        print(f"done (exit {code}); log: {settings.log_path}")
    return code


def _inject_solver_failure(service: LiveService, after_s: float) -> None:
    """Test-only: from ``after_s`` into the trial the controller's every step reports a solver
    failure and returns the safe output (:func:`safe_output`: zero acceleration, hover), as a QP
    that stops solving would."""
    from groundstation.core.controllers.mpc import safe_output

    pipeline = service.pipeline
    if pipeline is None:
        raise UsageError("--test-solver-failure-after needs a position controller (not px4)")
    controller, tick = pipeline.controller, service.tick
    real_step = controller.step
    failures = 0

    def step(t_s: float, estimate: Any, preview: Any) -> Any:
        nonlocal failures
        t0 = tick.trial_t0_s
        if t0 is not None and t_s - t0 >= after_s:
            failures += 1
            return safe_output(failures, "injected-solver-failure")
        return real_step(t_s, estimate, preview)

    setattr(controller, "step", step)  # noqa: B010 (an instance attribute on purpose)
