"""``groundstation constraints``: the constraint-active trial (a keep-out wall), every controller
on the same seeds in three disturbance cases, with the violation table."""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from groundstation.cli.names import comma_names
from groundstation.cli.progress import run_progress
from groundstation.config.calibration_dir import load_calibration
from groundstation.errors import UsageError
from groundstation.sim.campaign import VARIANTS, config_form, default_jobs, variant_config
from groundstation.sim.constraint_campaign import (
    CASES,
    DEFAULT_CONTROLLERS,
    DEFAULT_VARIANTS,
    STRONG_FAN_FACTOR,
    constraint_specs,
    run_constraint_trial,
    write_csv,
    write_report,
)

ALLOWED_CONTROLLERS = (
    "tube-mpc",
    "tube-mpc-dob",
    "tube-mpc-adaptive",
    "mpc",
    "lqr",
    "pid",
    "px4",
)


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``constraints`` command."""
    p = sub.add_parser(
        "constraints",
        help="the constraint-active trial: violations of a keep-out wall per controller and seed",
        description="Fly a mission with a keep-out wall ([[wall]]; default "
        "missions/wall_circle.toml) with every controller on the same seeds, in the disturbance "
        f"cases {', '.join(CASES)} (sigma alone = inside W; the mission's fan; the fan x"
        f"{STRONG_FAN_FACTOR:g}), and count violations of the state constraint X (the geofence "
        "cut by the wall, |v| <= v_max): excursions, max depth, time outside, fallbacks, tube "
        "exits. Writes runs/*.mcap, constraints.csv and constraints.md.",
    )
    p.add_argument(
        "--mission", default="missions/wall_circle.toml", help="mission file with a [[wall]]"
    )
    p.add_argument(
        "--controllers",
        default=",".join(DEFAULT_CONTROLLERS),
        help=f"comma list of {', '.join(ALLOWED_CONTROLLERS)} (default "
        f"{','.join(DEFAULT_CONTROLLERS)})",
    )
    p.add_argument(
        "--variants",
        default=",".join(DEFAULT_VARIANTS),
        help=f"MPC/Tube-MPC variants flown beside the calibration's form ({', '.join(VARIANTS)}; "
        f"'none' for none; default {','.join(DEFAULT_VARIANTS)})",
    )
    p.add_argument(
        "--cases", default=",".join(CASES), help=f"comma list (default {','.join(CASES)})"
    )
    p.add_argument("--seeds", type=int, default=5, help="seeds per controller and case (default 5)")
    p.add_argument("--calibration", default=None, help="calibration directory")
    p.add_argument("--jobs", type=int, default=0, help="worker processes (default: one per core)")
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--json", action="store_true", help="print every run's figures as JSON")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run the trial and write the table."""
    controllers = comma_names(args.controllers, "--controllers", ALLOWED_CONTROLLERS)
    variants = (
        []
        if args.variants == "none"
        else comma_names(args.variants, "--variants", tuple(VARIANTS), empty_ok=True)
    )
    cases = comma_names(args.cases, "--cases", CASES)
    if args.seeds < 1:
        raise UsageError(f"--seeds {args.seeds}: must be >= 1")
    if args.jobs < 0:
        raise UsageError(f"--jobs {args.jobs}: must be >= 0 (0 = one per core)")
    cal = load_calibration(args.calibration)
    for v in variants:
        variant_config(cal.controllers, v)
    out = Path(args.out)
    specs = constraint_specs(
        Path(args.mission), controllers, variants, cases, args.seeds, args.calibration, out
    )
    jobs = args.jobs or default_jobs()
    t0 = time.perf_counter()
    with run_progress(len(specs), "constraints", args.json) as progress:
        results = run_constraint_trial(specs, jobs, progress)
    wall = time.perf_counter() - t0
    write_csv(results, out / "constraints.csv")
    header = (
        f"Mission {args.mission}, {len(specs)} runs ({args.seeds} seeds, the same for every "
        f"controller), {jobs} workers, {wall:.1f} s wall. MPC and Tube-MPC rows without a "
        f"suffix: {config_form(cal.controllers)}. W from {cal.controllers.disturbance.origin}: "
        f"sigma in {list(cal.controllers.disturbance.sigma_lower_mps2)}.."
        f"{list(cal.controllers.disturbance.sigma_upper_mps2)} m/s^2."
    )
    report = write_report(results, out, header)
    if args.json:
        print(json.dumps({"wall_time_s": wall, "runs": results}, indent=2))
    else:
        print(f"{len(specs)} runs in {wall:.1f} s on {jobs} workers; report: {report}")
    return 0
