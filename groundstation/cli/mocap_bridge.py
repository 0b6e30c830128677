"""``groundstation mocap bridge``: a real mocap system's rigid bodies -> zenoh (our gs1 or ROS 2).

Examples::

    groundstation mocap bridge --system vicon --host 192.168.1.5
    groundstation mocap bridge --system optitrack --host 192.168.1.7 --option interface_ip=192.168.1.10
    groundstation mocap bridge --system qualisys --host qtm.lab --format ros2
    groundstation mocap bridge --system mock --option "rigid_bodies=quad1(0,0,0,1,0,0,0)"

Through libmotioncapture's bindings (``motioncapture``, as Crazyswarm2); the key, payload and
zenoh session come from mocap.toml (``[stream]``, ``[zenoh]``: the bridge connects where the
mock's publisher would, i.e. to the ground station's listen endpoints or to the shared router).
Poses go out in the mocap frame; the ground station's ``[frame]`` (``up_axis`` "y"/"z", yaw
and origin offsets) takes them to world, or ``--frame world`` applies it here.

Every ``--status-interval`` seconds a line with the frame rate, the bridge's latency (frame ->
published) and the missing / invalid / dropped-frame counters; ``--json`` prints the totals at
exit. SIGINT/SIGTERM stop it.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading
import time
from dataclasses import replace
from pathlib import Path
from typing import Any, cast

from groundstation.config.calibration_dir import load_calibration
from groundstation.config.mocap_config import MocapConfig, is_endpoint, load_mocap_config
from groundstation.edges.mocap_bridge import (
    BRIDGE_FRAMES,
    SYSTEMS,
    BridgeFrame,
    MocapBridge,
    MocapSystem,
    connect_source,
    probe_server,
    source_config,
)
from groundstation.edges.mocap_codec import PAYLOAD_FORMATS, PayloadFormat
from groundstation.edges.mocap_zenoh import MocapPublisher
from groundstation.errors import UsageError


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg,unused-ignore]
    """Add the ``mocap`` command group (``mocap bridge``)."""
    p = sub.add_parser(
        "mocap",
        help="motion-capture tools: bridge a real system (Vicon, OptiTrack, Qualisys, VRPN) to zenoh",
        description="Motion-capture tools.",
    )
    group = p.add_subparsers(dest="mocap_command", metavar="SUBCOMMAND")
    b = group.add_parser(
        "bridge",
        help="publish a mocap system's rigid bodies to zenoh",
        description="Publish a motion-capture system's rigid bodies to zenoh, in our gs1 "
        "format or as ROS 2 geometry_msgs/PoseStamped, through libmotioncapture (the "
        "motioncapture package): Vicon DataStream, OptiTrack NatNet, Qualisys RT, VRPN, or "
        "its mock of static bodies. Keys, payload and the zenoh session come from mocap.toml; "
        "poses stay in the mocap frame unless --frame world.",
    )
    b.add_argument(
        "--system", required=True, choices=SYSTEMS, help="the mocap system (libmotioncapture type)"
    )
    b.add_argument("--host", default=None, help="the system's host or address (not for mock)")
    b.add_argument(
        "--option",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="a libmotioncapture setting, repeatable: optitrack interface_ip, port_command, "
        "enable_clock_sync; qualisys port; mock rigid_bodies='name(x,y,z,qw,qx,qy,qz);...' "
        "and frequency (default: the mocap.toml bodies level at the origin, expected_rate_hz)",
    )
    b.add_argument(
        "--body",
        action="append",
        default=None,
        metavar="NAME",
        help="rigid body to publish, repeatable (default: mocap.toml's [stream] bodies)",
    )
    b.add_argument("--all-bodies", action="store_true", help="publish every body the system tracks")
    b.add_argument(
        "--calibration", default=None, help="calibration directory (default ./calibration)"
    )
    b.add_argument(
        "--mocap-config", default=None, help="mocap calibration (default <calibration>/mocap.toml)"
    )
    b.add_argument(
        "--format",
        choices=PAYLOAD_FORMATS,
        default=None,
        help="payload: gs1 (ours) or ros2 (PoseStamped, CDR) (default: mocap.toml's)",
    )
    b.add_argument(
        "--frame",
        choices=BRIDGE_FRAMES,
        default="mocap",
        help="mocap: as the system reports (the ground station converts, default); world: "
        "converted here with mocap.toml's [frame] (then give the reader an identity [frame])",
    )
    b.add_argument(
        "--connect",
        action="append",
        default=None,
        metavar="ENDPOINT",
        help="zenoh endpoint to connect to, repeatable (default: mocap.toml's, as the mock's "
        "publisher: the ground station's listen endpoints or the router)",
    )
    b.add_argument(
        "--status-interval",
        type=float,
        default=5.0,
        metavar="S",
        help="print rate, latency and counters every S seconds (default 5; 0: never)",
    )
    b.add_argument(
        "--connect-timeout",
        type=float,
        default=10.0,
        metavar="S",
        help="Vicon and OptiTrack: give up if the server has not answered within S seconds "
        "(default 10)",
    )
    b.add_argument("--duration", type=float, default=None, help="stop after this many seconds")
    b.add_argument("--json", action="store_true", help="print the totals as JSON at exit")
    b.set_defaults(func=run)
    p.set_defaults(func=lambda _args: _no_subcommand(p))


def _no_subcommand(p: argparse.ArgumentParser) -> int:
    p.print_help(sys.stderr)
    return 2


def _options(texts: list[str]) -> dict[str, str]:
    out: dict[str, str] = {}
    for text in texts:
        key, sep, value = text.partition("=")
        if not sep or not key.strip():
            raise UsageError(f"--option {text!r}: must be KEY=VALUE, e.g. interface_ip=10.0.0.2")
        out[key.strip()] = value
    return out


def _mocap_config(args: argparse.Namespace) -> MocapConfig:
    if args.mocap_config:
        return load_mocap_config(Path(args.mocap_config))
    cal = load_calibration(args.calibration)
    if cal.directory is None or not (cal.directory / "mocap.toml").exists():
        raise UsageError("no mocap calibration: give --mocap-config FILE or a --calibration "
                         "directory with mocap.toml")  # fmt: skip
    return load_mocap_config(cal.directory / "mocap.toml")


def run(args: argparse.Namespace) -> int:
    """Bridge until SIGINT/SIGTERM (or ``--duration``)."""
    system = cast(MocapSystem, args.system)
    if system != "mock" and not args.host:
        raise UsageError(f"--system {system} needs --host (the system's address)")
    if args.all_bodies and args.body:
        raise UsageError("--body and --all-bodies exclude each other")
    for flag, value in (
        ("--status-interval", args.status_interval),
        ("--duration", args.duration),
        ("--connect-timeout", args.connect_timeout),
    ):
        if value is not None and not (0.0 <= value < 1e7):
            raise UsageError(f"{flag} {value}: must be a number of seconds >= 0")
    options = _options(args.option)
    config = _mocap_config(args)
    if args.format is not None:
        config = replace(config, payload_format=cast(PayloadFormat, args.format))
    settings = config.zenoh.counterpart()
    if args.connect:
        for e in args.connect:
            if not is_endpoint(e):
                raise UsageError(f"--connect {e!r}: not a zenoh endpoint (e.g. tcp/10.0.0.1:7447)")
        settings = replace(settings, connect=tuple(args.connect))
    bodies = None if args.all_bodies else tuple(args.body or config.bodies)
    cfg = source_config(
        system,
        args.host,
        options,
        bodies=bodies or config.bodies,
        rate_hz=config.gate.expected_rate_hz,
    )
    where = f"{system}{' at ' + args.host if args.host else ''}"
    print(f"groundstation mocap bridge: connecting to {where}", file=sys.stderr, flush=True)
    probe_server(system, cfg, args.connect_timeout)
    source = connect_source(system, cfg)
    publisher = MocapPublisher(config, settings=settings)
    publisher.start()
    bridge = MocapBridge(
        source, publisher, config, bodies=bodies, frame=cast(BridgeFrame, args.frame)
    )
    what = "every body" if bodies is None else ", ".join(bodies)
    print(
        f"groundstation mocap bridge: {where} -> "
        f"zenoh {', '.join(settings.connect) or '(scouting)'} as {config.payload_format} "
        f"({args.frame} frame): {what}",
        file=sys.stderr,
        flush=True,
    )
    failure: list[BaseException] = []

    def work() -> None:
        try:
            bridge.run()
        except Exception as exc:  # reported by the main thread, which owns the exit
            failure.append(exc)

    stop = threading.Event()
    previous = {
        sig: signal.signal(sig, lambda _s, _f: stop.set())
        for sig in (signal.SIGINT, signal.SIGTERM)
    }
    # A daemon: a system that stops sending frames blocks waitForNextFrame, never the exit.
    worker = threading.Thread(target=work, name="mocap-bridge", daemon=True)
    worker.start()
    try:
        _wait(stop, worker, bridge, args)
    finally:
        bridge.stop()
        worker.join(1.0)
        publisher.close()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    if failure:
        raise UsageError(f"mocap bridge: the {system} source failed: {failure[0]}")
    totals = bridge.totals()
    if args.json:
        print(json.dumps({"system": system, **totals}))
    else:
        print(f"groundstation mocap bridge: stopped; {_counters(totals)}")
    return 0


def _wait(
    stop: threading.Event, worker: threading.Thread, bridge: MocapBridge, args: argparse.Namespace
) -> None:
    t0 = time.monotonic()
    deadline = None if args.duration is None else t0 + args.duration
    interval = args.status_interval if args.status_interval > 0 else None
    next_status = None if interval is None else t0 + interval
    while not stop.is_set() and worker.is_alive():
        now = time.monotonic()
        if deadline is not None and now >= deadline:
            return
        if next_status is not None and now >= next_status:
            next_status += interval or 0.0
            w = bridge.window()
            rate = "-" if w.rate_hz is None else f"{w.rate_hz:.1f}"
            lat = (
                "-"
                if w.latency_p50_ms is None
                else f"{w.latency_p50_ms:.2f}/{w.latency_p99_ms:.2f}"
            )
            print(
                f"groundstation mocap bridge: t={now - t0:.1f}s rate {rate} Hz, latency "
                f"p50/p99 {lat} ms; {_counters(bridge.totals())}",
                file=sys.stderr,
                flush=True,
            )
        stop.wait(0.1)


def _counters(totals: dict[str, Any]) -> str:
    def fmt(d: dict[str, int]) -> str:
        return ",".join(f"{k}={v}" for k, v in sorted(d.items())) or "0"

    return (
        f"frames {totals['frames']}, published {fmt(totals['published'])}, missing "
        f"{fmt(totals['missing'])}, invalid {fmt(totals['invalid'])}, dropped frames "
        f"{totals['dropped_frames']}"
    )
