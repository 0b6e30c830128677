"""``groundstation mock``: the mock vehicle alone (PX4 look-alike on MAVLink UDP + mocap on zenoh).

Examples::

    groundstation mock                                  # 14580 -> 127.0.0.1:14540, mocap on
    groundstation mock --ports 14581:14541 --control-port 14591
    groundstation mock --fault wind=0.2,0,0 --fault mocap-dropout@3 --duration 20
    groundstation mock --skip-preflight                 # arm without origin and vision (tests)
    groundstation mock --ekf2-fusion-delay 3 --land-trigger-time 0.5   # shortened (CI, demo)
    groundstation mock --param EKF2_EVP_NOISE=0.01      # any PX4 parameter the mock holds
    groundstation mock --vehicles 3 --spacing 1,0,0     # quad1..quad3 on instance ports 0..2
    groundstation mock --formation missions/formation_circle.toml   # the formation's vehicles

PX4 v1.15's time constants are the defaults: EKF2 fuses no vision until 30 s after boot (PX4 SIH
with vision only: 28-40 s) and arms once vision has been fused for 2 s more; the land detector
takes LNDMC_TRIG_TIME (1 s) to say landed and PX4 disarms COM_DISARM_LAND (2 s) later.

Several vehicles (``--vehicles N`` or ``--formation FILE``) follow PX4 SITL's instance convention
(groundstation/mock/fleet.py): vehicle i (0-based) binds BIND+i, sends to TARGET+i, has MAVLink
system id i+1, its control channel on CONTROL+i and rigid body quad{i+1} (or the formation's
name); all bodies are published on one zenoh session.

SIGINT/SIGTERM stop it cleanly (sockets and the zenoh session closed).
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import logging
import math
import signal
import sys
from dataclasses import replace
from pathlib import Path
from typing import Any

from groundstation.cli.calibration_options import add_airframe_option
from groundstation.config.calibration_dir import load_calibration
from groundstation.config.mission_loader import load_mission
from groundstation.config.mocap_config import MocapConfig, load_mocap_config
from groundstation.core.formation import start_points_m
from groundstation.core.rotations import Vec3
from groundstation.edges.mavlink.px4_vehicle_side import VehicleLinkConfig
from groundstation.edges.mavlink.signing import load_signing_key
from groundstation.edges.mavlink.wire import ParamType
from groundstation.edges.realtime import DEFAULT_PRIORITY, enable_realtime, freeze_heap
from groundstation.errors import UsageError
from groundstation.mock.fleet import (
    DEFAULT_SPACING_M,
    MockFleet,
    default_names,
    fleet_configs,
    spaced_starts,
)
from groundstation.mock.px4 import MockPx4Config
from groundstation.mock.px4_config import DEFAULT_PARAMS
from groundstation.mock.service import (
    ATTITUDE_LOOPS,
    FAULT_NAMES,
    MockConfig,
    MockFaults,
    MockMocapConfig,
    apply_fault_changes,
    parse_fault_spec,
)


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg,unused-ignore]
    """Add the ``mock`` command."""
    p = sub.add_parser(
        "mock",
        help="run the mock vehicle: a PX4 look-alike on MAVLink UDP and the mocap on zenoh",
        description="Run the mock vehicle on the wall clock: PX4-like HEARTBEAT, modes, "
        "COMMAND_ACKs, arming checks (global origin + fused vision), offboard, failsafes, "
        "parameters and telemetry on MAVLink UDP (PX4 SITL's ports), and 120 Hz mocap poses "
        "over zenoh, with faults by option or at run time on the control port. "
        "With --vehicles N (or --formation) vehicle i (0-based) follows PX4 SITL's instance "
        "convention: MAVLink BIND+i -> TARGET+i (14580+i -> 14540+i by default), system id i+1, "
        "control port CONTROL+i (14590+i), rigid body quad{i+1}; every body on one zenoh "
        "session; at most 10 vehicles with the default ports.",
    )
    p.add_argument(
        "--vehicles",
        type=int,
        default=1,
        metavar="N",
        help="run N vehicles (default 1), vehicle i on instance ports BIND+i/TARGET+i/CONTROL+i, "
        "system id i+1, rigid body quad{i+1}, at --start + i * --spacing",
    )
    p.add_argument(
        "--spacing",
        default=None,
        metavar="DX,DY,DZ",
        help="offset between consecutive vehicles' start positions, world ENU, m (default "
        f"{','.join(f'{c:g}' for c in DEFAULT_SPACING_M)})",
    )
    p.add_argument(
        "--formation",
        default=None,
        metavar="FILE",
        help="a formation mission: its vehicles (count and names, in its order), each on the "
        "floor below where its trial starts (replaces --vehicles, --start, --spacing)",
    )
    p.add_argument(
        "--fault-vehicle",
        default=None,
        metavar="NAME",
        help="the --fault options apply to this vehicle only (default: to every vehicle)",
    )
    p.add_argument(
        "--ports",
        default="14580:14540",
        metavar="BIND:TARGET",
        help="local MAVLink port and the port it sends to (default 14580:14540, PX4 SITL's "
        "offboard-API link; 14550 stays free for a GCS); with several vehicles the base ports "
        "of instance 0",
    )
    p.add_argument(
        "--target-host", default="127.0.0.1", help="host it sends to (default 127.0.0.1)"
    )
    p.add_argument(
        "--control-port",
        type=int,
        default=14590,
        help="JSON-over-UDP control channel on 127.0.0.1 (default 14590; -1 = none); with "
        "several vehicles vehicle i's is this + i",
    )
    p.add_argument(
        "--calibration",
        default=None,
        help="calibration directory (default ./calibration or embedded defaults)",
    )
    p.add_argument(
        "--mocap-config",
        default=None,
        help="mocap calibration (default <calibration>/mocap.toml)",
    )
    p.add_argument("--no-mocap", action="store_true", help="do not publish mocap poses")
    p.add_argument(
        "--attitude",
        default="px4",
        help=f"vehicle attitude loop: {', '.join(ATTITUDE_LOOPS)} (default px4)",
    )
    p.add_argument(
        "--fault",
        action="append",
        default=[],
        metavar="NAME[=VALUE][@SECONDS]",
        help=f"a fault from the start, repeatable: {', '.join(FAULT_NAMES)} "
        "(e.g. packet-loss=0.2, delay=0.05, wind=0.2,0,0, fan, mocap-dropout@3)",
    )
    p.add_argument(
        "--skip-preflight",
        action="store_true",
        help="arm without a global origin and fused vision (test mode; real PX4 refuses)",
    )
    p.add_argument(
        "--ekf2-fusion-delay",
        type=float,
        default=MockPx4Config.ekf2_fusion_delay_s,
        metavar="S",
        help="EKF2 fuses no vision until S seconds after boot (default "
        f"{MockPx4Config.ekf2_fusion_delay_s:g}: PX4 v1.15.2 SIH with vision only took 28-40 s; "
        "tests and the demo shorten it)",
    )
    p.add_argument(
        "--ev-alignment",
        type=float,
        default=MockPx4Config.ev_alignment_s,
        metavar="S",
        help="after fusion starts, arming waits until vision has been fused S seconds without "
        f"a gap (EKF2's pre-flight checks; default {MockPx4Config.ev_alignment_s:g})",
    )
    p.add_argument(
        "--land-trigger-time",
        type=float,
        default=None,
        metavar="S",
        help="LNDMC_TRIG_TIME: the land detector's three stages take S in all (PX4 default 1)",
    )
    p.add_argument(
        "--disarm-land",
        type=float,
        default=None,
        metavar="S",
        help="COM_DISARM_LAND: PX4 disarms S after landing (PX4 default 2; <= 0: never)",
    )
    p.add_argument(
        "--param",
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="set a PX4 parameter at boot, repeatable (e.g. EKF2_EVP_NOISE=0.01, "
        "COM_OF_LOSS_T=0.5)",
    )
    p.add_argument(
        "--no-foreign-messages",
        action="store_true",
        help="do not send the messages outside the common dialect PX4 streams (ids 8, 380, "
        "411, about once a second)",
    )
    p.add_argument(
        "--origin-z-jump",
        type=float,
        default=0.0,
        metavar="M",
        help="PX4's local z (up) jumps by M when the global origin is set (default 0)",
    )
    p.add_argument(
        "--start",
        default="0,0,0",
        metavar="X,Y,Z",
        help="initial position, world ENU, m (default 0,0,0 on the ground)",
    )
    p.add_argument("--seed", type=int, default=0, help="noise and loss seed (default 0)")
    p.add_argument("--duration", type=float, default=None, help="stop after this many seconds")
    p.add_argument(
        "--status-interval",
        type=float,
        default=0.0,
        metavar="S",
        help="print a status line every S seconds (default: only at exit)",
    )
    p.add_argument(
        "--realtime",
        type=int,
        nargs="?",
        const=DEFAULT_PRIORITY,
        default=None,
        metavar="PRIO",
        help=f"run under SCHED_FIFO at PRIO (default {DEFAULT_PRIORITY}; needs root or "
        "CAP_SYS_NICE) once set up: the mock is the vehicle and the mocap, which a busy host "
        "(a browser on the dashboard) must not delay",
    )
    p.add_argument(
        "--signing-key",
        default=None,
        metavar="FILE",
        help="MAVLink 2 signing as PX4 with this key provisioned (32 raw bytes or 64 hex digits, "
        "mode 600): everything sent is signed; unsigned or wrongly signed messages are dropped "
        "and counted, except PX4's allow-list (HEARTBEAT, RADIO_STATUS, ADSB_VEHICLE, COLLISION)",
    )
    p.add_argument("--json", action="store_true", help="print the final status as JSON")
    p.set_defaults(func=run)
    add_airframe_option(p)


def _ports(text: str) -> tuple[int, int]:
    bind, sep, target = text.partition(":")
    try:
        b, t = int(bind), int(target)
    except ValueError:
        raise UsageError(f"--ports {text!r}: must be BIND:TARGET, e.g. 14580:14540") from None
    if not sep or not (0 <= b <= 65535 and 1 <= t <= 65535):
        raise UsageError(f"--ports {text!r}: must be BIND:TARGET with ports in 0..65535")
    return b, t


def _vec3(flag: str, text: str, form: str) -> tuple[float, float, float]:
    try:
        x, y, z = (float(c) for c in text.split(","))
    except ValueError:
        raise UsageError(f"{flag} {text!r}: must be three numbers {form}") from None
    if not all(math.isfinite(c) for c in (x, y, z)):
        raise UsageError(f"{flag} {text!r}: must be finite")
    return (x, y, z)


def _start(text: str) -> tuple[float, float, float]:
    x, y, z = _vec3("--start", text, "X,Y,Z")
    if z < 0.0:
        raise UsageError(f"--start {text!r}: z must be >= 0 (the ground is z = 0)")
    return (x, y, z)


def _params(args: argparse.Namespace) -> tuple[tuple[str, float | int], ...]:
    known = {d.name: d for d in DEFAULT_PARAMS}
    out: list[tuple[str, float | int]] = []
    for text in args.param:
        name, sep, value = text.partition("=")
        name = name.strip().upper()
        if not sep or name not in known:
            raise UsageError(
                f"--param {text!r}: must be NAME=VALUE with a parameter the mock holds "
                f"({', '.join(sorted(known))})"
            )
        try:
            number = float(value)
        except ValueError:
            raise UsageError(f"--param {text!r}: {value!r} is not a number") from None
        if not math.isfinite(number):
            raise UsageError(f"--param {text!r}: must be finite")
        is_int = known[name].param_type is ParamType.INT32
        if is_int and number != int(number):
            raise UsageError(f"--param {text!r}: {name} is an integer parameter")
        out.append((name, int(number) if is_int else number))
    for flag, name, value in (
        ("--land-trigger-time", "LNDMC_TRIG_TIME", args.land_trigger_time),
        ("--disarm-land", "COM_DISARM_LAND", args.disarm_land),
    ):
        if value is None:
            continue
        if not math.isfinite(value) or (name == "LNDMC_TRIG_TIME" and not 0.1 <= value <= 10.0):
            raise UsageError(f"{flag} {value}: must be finite (LNDMC_TRIG_TIME in 0.1..10 s)")
        out.append((name, float(value)))
    return tuple(out)


def build_config(args: argparse.Namespace) -> tuple[MockConfig, list[tuple[dict[str, Any], float]]]:
    """The mock's configuration and its timed faults from the command line."""
    bind, target = _ports(args.ports)
    if args.attitude not in ATTITUDE_LOOPS:
        raise UsageError(
            f"--attitude {args.attitude!r}: unknown attitude loop "
            f"(allowed: {', '.join(ATTITUDE_LOOPS)})"
        )
    cal = load_calibration(args.calibration)
    mocap_config: MocapConfig | None = None
    if not args.no_mocap:
        path = Path(args.mocap_config) if args.mocap_config else None
        if path is None and cal.directory is not None and (cal.directory / "mocap.toml").exists():
            path = cal.directory / "mocap.toml"
        if path is None:
            raise UsageError(
                "no mocap calibration: give --mocap-config FILE, a --calibration directory "
                "with mocap.toml, or --no-mocap"
            )
        mocap_config = load_mocap_config(path)
    faults = MockFaults()
    timed: list[tuple[dict[str, Any], float]] = []
    for spec in args.fault:
        changes, duration = parse_fault_spec(spec)
        if duration is None:
            faults = apply_fault_changes(faults, changes)
        else:
            timed.append((changes, duration))
    for flag, value in (
        ("--ekf2-fusion-delay", args.ekf2_fusion_delay),
        ("--ev-alignment", args.ev_alignment),
    ):
        if not (math.isfinite(value) and 0.0 <= value <= 600.0):
            raise UsageError(f"{flag} {value}: must be in 0..600 s")
    px4 = MockPx4Config(
        require_global_origin=not args.skip_preflight,
        require_vision=not args.skip_preflight,
        origin_z_jump_m=args.origin_z_jump,
        ekf2_fusion_delay_s=args.ekf2_fusion_delay,
        ev_alignment_s=args.ev_alignment,
        foreign_messages=not args.no_foreign_messages,
        param_overrides=_params(args),
        seed=args.seed,
    )
    config = MockConfig(
        link=VehicleLinkConfig(
            bind_port=bind,
            target_host=args.target_host,
            target_port=target,
            signing_key=None if args.signing_key is None else load_signing_key(args.signing_key),
        ),
        px4=px4,
        params=cal.params,
        controllers=cal.controllers,
        attitude=args.attitude,
        mocap=MockMocapConfig(enabled=not args.no_mocap),
        mocap_config=mocap_config,
        initial_p_world_m=_start(args.start),
        faults=faults,
        control_port=None if args.control_port < 0 else args.control_port,
        seed=args.seed,
    )
    return config, timed


MAX_VEHICLES_ASKED = 100
"""--vehicles beyond this is a typo, whatever the ports allow."""


def _fleet_layout(args: argparse.Namespace) -> tuple[tuple[str, ...], tuple[Vec3, ...]] | None:
    """(names, start positions) of the vehicles, or None for the single vehicle of today."""
    if args.formation is not None:
        for flag, given in (
            ("--vehicles", args.vehicles != 1),
            ("--spacing", args.spacing is not None),
            ("--start", args.start != "0,0,0"),
        ):
            if given:
                raise UsageError(
                    f"{flag} with --formation: the formation file gives the vehicles and "
                    "where they start"
                )
        return _formation_layout(Path(args.formation))
    if not 1 <= args.vehicles <= MAX_VEHICLES_ASKED:
        raise UsageError(f"--vehicles {args.vehicles}: must be in 1..{MAX_VEHICLES_ASKED}")
    spacing = (
        DEFAULT_SPACING_M
        if args.spacing is None
        else _vec3("--spacing", args.spacing, "DX,DY,DZ (m, e.g. 1.0,0,0)")
    )
    if args.vehicles == 1:
        return None
    names = default_names(args.vehicles)
    return names, spaced_starts(_start(args.start), spacing, args.vehicles)


def _formation_layout(path: Path) -> tuple[tuple[str, ...], tuple[Vec3, ...]]:
    """The formation's vehicles in file order, each on the floor (z = 0) below its trial's
    start point."""
    mission = load_mission(path)  # a bad file is a MissionError: one line, exit 2
    if mission.formation is None:
        raise UsageError(f"--formation {path}: the mission has no [formation] table")
    starts = start_points_m(mission)
    names = tuple(v.name for v in mission.formation.vehicles)
    return names, tuple((float(starts[n][0]), float(starts[n][1]), 0.0) for n in names)


def build_fleet(
    args: argparse.Namespace,
) -> tuple[tuple[MockConfig, ...], tuple[tuple[dict[str, Any], float], ...], int | None]:
    """The vehicles' configurations, the timed faults, and the index of the only vehicle the
    faults apply to (None: every vehicle)."""
    base, timed = build_config(args)
    layout = _fleet_layout(args)
    if layout is None:
        configs: tuple[MockConfig, ...] = (base,)
        names: tuple[str, ...] = (base.body,)
    else:
        names, starts = layout
        configs = fleet_configs(base, names, starts)
    target: int | None = None
    if args.fault_vehicle is not None:
        if args.fault_vehicle not in names:
            raise UsageError(
                f"--fault-vehicle {args.fault_vehicle!r}: no such vehicle "
                f"(allowed: {', '.join(names)})"
            )
        target = names.index(args.fault_vehicle)
        configs = tuple(
            c if i == target else replace(c, faults=MockFaults()) for i, c in enumerate(configs)
        )
    return configs, tuple(timed), target


def _signing_text(key_id: str | None) -> str:
    return "off" if key_id is None else f"on (key id {key_id})"


def _status_line(status: dict[str, Any]) -> str:
    p = status["p_world_m"]
    link = status["link"]
    timing = status["physics_timing"]
    return (
        f"t={status['t_s']:7.1f}s {status['mode']:<12} armed={int(status['armed'])} "
        f"ev={int(status['ev_fused'])} p=({p[0]:+.2f},{p[1]:+.2f},{p[2]:+.2f}) "
        f"rx={link['messages_in']} tx={link['messages_out']} mocap={status['mocap_published']} "
        f"jitter_p99={timing['jitter_p99_ms']:.2f}ms"
    )


def _start_line(fleet: MockFleet, configs: tuple[MockConfig, ...]) -> list[str]:
    mocap = configs[0].mocap_config
    if len(configs) == 1:
        v, c = fleet.vehicles[0], configs[0]
        return [
            f"groundstation mock: MAVLink {v.link.local_address[1]} -> "
            f"{c.link.target_host}:{c.link.target_port}, control port "
            f"{v.control_port}, mocap {'on' if mocap else 'off'}, "
            f"signing {_signing_text(v.link.signing_key_id)}"
        ]
    lines = [
        f"groundstation mock: {len(configs)} vehicles, mocap "
        f"{'on one zenoh session' if mocap else 'off'}, "
        f"signing {_signing_text(fleet.vehicles[0].link.signing_key_id)}"
    ]
    for name, v, c in zip(fleet.names, fleet.vehicles, configs, strict=True):
        key = mocap.key_for(name) if mocap is not None else "off"
        lines.append(
            f"  {name}: system id {c.px4.system_id}, MAVLink {v.link.local_address[1]} -> "
            f"{c.link.target_host}:{c.link.target_port}, control port {v.control_port}, "
            f"mocap {key}"
        )
    return lines


def _status_lines(fleet: MockFleet) -> list[str]:
    if len(fleet.vehicles) == 1:
        return [_status_line(fleet.vehicles[0].status())]
    width = max(len(n) for n in fleet.names)
    return [f"{name:<{width}} {_status_line(status)}" for name, status in fleet.status().items()]


def _ports_text(first: int | None, count: int) -> str:
    if first is None or count == 1 or first == 0:
        return str(first)
    return f"{first}..{first + count - 1}"


async def _main(
    configs: tuple[MockConfig, ...],
    timed: tuple[tuple[dict[str, Any], float], ...],
    fault_target: int | None,
    args: Any,
) -> tuple[list[str], dict[str, Any]]:
    loop = asyncio.get_running_loop()
    stop = asyncio.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        with contextlib.suppress(NotImplementedError, RuntimeError):
            loop.add_signal_handler(sig, stop.set)
    fleet = MockFleet(configs)
    base = configs[0]
    try:
        await fleet.start()
    except OSError as exc:
        n = len(configs)
        raise UsageError(
            f"cannot bind MAVLink port{'s' if n > 1 else ''} "
            f"{_ports_text(base.link.bind_port, n)} or control port{'s' if n > 1 else ''} "
            f"{_ports_text(base.control_port, n)}: {exc.strerror or exc}"
        ) from None
    try:
        if args.realtime is not None:
            # After start(): numba compiling the physics must not run at RT priority.
            enable_realtime(args.realtime)
        freeze_heap()  # a full collection of the set-up's heap would stall the physics
        for i, vehicle in enumerate(fleet.vehicles):
            if fault_target is None or fault_target == i:
                for changes, duration in timed:
                    vehicle.apply_faults(changes, duration)
        for line in _start_line(fleet, configs):
            print(line, file=sys.stderr)
        deadline = None if args.duration is None else loop.time() + args.duration
        interval = args.status_interval if args.status_interval > 0 else None
        while not stop.is_set():
            timeout = interval
            if deadline is not None:
                remaining = deadline - loop.time()
                if remaining <= 0:
                    break
                timeout = remaining if timeout is None else min(timeout, remaining)
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(stop.wait(), timeout=timeout)
            if interval is not None and not stop.is_set():
                for line in _status_lines(fleet):
                    print(line, file=sys.stderr)
        final = _status_lines(fleet)
        status = fleet.vehicles[0].status() if len(configs) == 1 else {"vehicles": fleet.status()}
        return final, status
    finally:
        await fleet.stop()


def run(args: argparse.Namespace) -> int:
    """Run the mock until interrupted (or ``--duration``); print the final status."""
    configs, timed, fault_target = build_fleet(args)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    final, status = asyncio.run(_main(configs, timed, fault_target, args))
    if args.json:
        print(json.dumps(status, default=str))
    else:
        print("\n".join(final))
    return 0
