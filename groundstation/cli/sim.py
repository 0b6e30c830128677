"""``groundstation sim MISSION --controller NAME --seed N --log PATH``: one fast-sim run.

The fast sim flies one vehicle: a formation mission is flown as one of its vehicles' own missions
(``--vehicle NAME``, default the first: the shared reference shifted by that vehicle's offset).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from groundstation.analysis.trial import analyze_log
from groundstation.cli.calibration_options import add_airframe_option
from groundstation.config.calibration_dir import load_calibration
from groundstation.config.mission_loader import load_mission
from groundstation.core.controllers.registry import SIM_CONTROLLERS
from groundstation.core.formation import vehicle_mission
from groundstation.core.missions import Mission
from groundstation.errors import UsageError
from groundstation.sim.fast_sim import ATTITUDE_LOOPS, SimSetup, run_sim


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``sim`` command."""
    p = sub.add_parser(
        "sim",
        help="fly a mission in the fast closed-loop simulator (virtual time, no sockets)",
        description="Fly MISSION in the fast simulator: simulated 120 Hz mocap with noise and "
        "latency -> estimator -> controller -> attitude mapping -> simulated PX4-like vehicle. "
        "Writes an MCAP log and prints the trial metrics.",
    )
    p.add_argument("mission", help="mission file (TOML), e.g. missions/circle.toml")
    p.add_argument(
        "--controller",
        default="tube-mpc",
        help=f"one of {', '.join(SIM_CONTROLLERS)} (default tube-mpc)",
    )
    p.add_argument(
        "--seed", type=int, default=0, help="seed of disturbance and mocap noise (default 0)"
    )
    p.add_argument(
        "--log",
        default=None,
        help="MCAP log to write (default logs/<mission>-<controller>-s<seed>.mcap)",
    )
    p.add_argument(
        "--attitude",
        default="px4",
        help=f"vehicle attitude loop: {', '.join(ATTITUDE_LOOPS)} (default px4)",
    )
    p.add_argument(
        "--calibration",
        default=None,
        help="calibration directory (default ./calibration or embedded defaults)",
    )
    p.add_argument(
        "--vehicle",
        default=None,
        metavar="NAME",
        help="formation mission: fly this vehicle's own mission (default the first vehicle; "
        "the fast sim flies one vehicle)",
    )
    p.add_argument("--json", action="store_true", help="print the metrics as JSON")
    p.set_defaults(func=run)
    add_airframe_option(p)


def run(args: argparse.Namespace) -> int:
    """Run one simulation and print its metrics."""
    mission = _one_vehicle(load_mission(args.mission), getattr(args, "vehicle", None))
    cal = load_calibration(args.calibration)
    if args.controller not in SIM_CONTROLLERS:
        raise UsageError(
            f"--controller {args.controller!r}: unknown controller (allowed: {', '.join(SIM_CONTROLLERS)})"
        )
    if args.attitude not in ATTITUDE_LOOPS:
        raise UsageError(
            f"--attitude {args.attitude!r}: unknown attitude loop (allowed: {', '.join(ATTITUDE_LOOPS)})"
        )
    log = (
        Path(args.log)
        if args.log
        else Path("logs") / f"{mission.name.replace('/', '-')}-{args.controller}-s{args.seed}.mcap"
    )
    setup = SimSetup(
        mission=mission,
        controller=args.controller,
        seed=args.seed,
        params=cal.params,
        controllers=cal.controllers,
        attitude=args.attitude,
    )
    result = run_sim(setup, log)
    metrics = analyze_log(log).as_json()
    metrics["realtime_factor"] = result.realtime_factor
    if args.json:
        print(json.dumps(metrics, indent=2))
    else:
        print(
            f"{mission.name} with {args.controller} (seed {args.seed}): {result.sim_time_s:.1f} s simulated "
            f"in {result.wall_time_s:.2f} s ({result.realtime_factor:.0f}x real time)"
        )
        print_metrics(metrics)
        print(f"log: {log}")
    sys.stdout.flush()
    return 0


def _one_vehicle(mission: Mission, vehicle: str | None) -> Mission:
    """The single-vehicle mission to fly: ``mission`` itself, or a formation's vehicle's own."""
    f = mission.formation
    if f is None:
        if vehicle is not None:
            raise UsageError(
                f"--vehicle {vehicle!r}: {mission.source} is a single-vehicle mission "
                "(no [formation]); --vehicle picks one of a formation's vehicles"
            )
        return mission
    name = f.vehicles[0].name if vehicle is None else vehicle
    if name not in f.names:
        raise UsageError(
            f"--vehicle {name!r}: no such vehicle in {mission.source} "
            f"(vehicles: {', '.join(f.names)})"
        )
    if vehicle is None:
        print(
            f"{mission.source}: a formation of {len(f.vehicles)} ({', '.join(f.names)}); the fast "
            f"sim flies one vehicle: {name}'s own mission (--vehicle NAME for another)",
            file=sys.stderr,
        )
    return vehicle_mission(mission, f.vehicle(name))


def _fmt(v: object, unit: str) -> str:
    return "n/a" if v is None else f"{v:.4g} {unit}"


def print_metrics(m: dict[str, Any]) -> None:
    """Human-readable metrics."""
    print(
        f"  RMSE       {_fmt(m['rmse_m'], 'm')}   (x {_fmt(m['rmse_axis_m']['x'], 'm')}, "
        f"y {_fmt(m['rmse_axis_m']['y'], 'm')}, z {_fmt(m['rmse_axis_m']['z'], 'm')})"
    )
    print(f"  max error  {_fmt(m['max_error_m'], 'm')}")
    if m.get("steps"):
        print(
            f"  rise time  {_fmt(m['rise_time_s'], 's')}   overshoot {_fmt(m['overshoot_pct'], '%')}   "
            f"settling {_fmt(m['settling_time_s'], 's')}   (first step; 10-90 %, 2 % band)"
        )
