"""``groundstation bench [--json]``: speed figures (medians and p99 over many samples).

Sections (``--only``): ``sim`` (fast-sim real-time factor on a 60 s circle with LQR), ``controllers``
(step latency estimate -> setpoint per controller over >= 2000 steps, QP iterations), ``tube``
(offline tube computation time), ``campaign`` (4 controllers x 4 trials x 3 seeds wall time),
``log`` (reading a 60 s circle log: ``load_log``, every field, ``analyze_log``; median and p99),
``e2e`` (mocap sample -> SET_ATTITUDE_TARGET through the full stack against the mock; jitter;
highest sustained rate), ``dashboard`` (control-tick jitter and latency with a headless browser
on the dashboard vs none, alternating flights), ``fuzz`` (generated bad inputs per surface:
missions, calibration, mocap packets, MAVLink to the ground station and to the mock vehicle;
counts of ok, refused, tracebacks, hangs, silently wrong;
exit 1 if any of the last three), ``soak`` (load: mocap at 1 kHz with CPU hogs, missed ticks
and latency; soak: a long flight, memory slopes and socket queues), ``vehicles`` (N = 1, 2, 4,
6, 8, 10 vehicles hovering in formation against ``mock --formation``, one fleet ``fly``: step
p50/p99 over all vehicles' ticks, missed ticks, the largest N with p99 <= 5 ms and none missed),
``router`` (pose publish -> setpoint through ``groundstation router`` across network namespaces
vs peer to peer on loopback, alternating flights; needs root and ``ip``).
The machine is shared: figures are medians over repeats.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from groundstation.cli.calibration_options import add_airframe_option
from groundstation.cli.names import comma_names
from groundstation.config.calibration_dir import load_calibration
from groundstation.config.mission_loader import load_mission
from groundstation.errors import UsageError
from groundstation.sim.fast_sim import SimSetup, run_sim

SECTIONS = (
    "sim", "controllers", "tube", "campaign", "log", "e2e", "dashboard", "fuzz", "soak", "vehicles",
    "router",
)  # fmt: skip


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``bench`` command."""
    p = sub.add_parser(
        "bench",
        help="latency and throughput figures",
        description=__doc__.split("\n\n")[1] if __doc__ else None,
    )
    p.add_argument(
        "--only",
        default="sim,controllers,tube,campaign",
        help=f"comma list of sections: {', '.join(SECTIONS)} (default: all but e2e and dashboard, "
        "which fly real-time flights against the mock: minutes each)",
    )
    p.add_argument("--repeats", type=int, default=5, help="runs per fast-sim figure (default 5)")
    p.add_argument(
        "--steps", type=int, default=2000, help="controller steps per controller (default 2000)"
    )
    p.add_argument(
        "--pairs",
        type=int,
        default=3,
        help="dashboard: flights without and with a browser, each (default 3)",
    )
    p.add_argument(
        "--ticks",
        type=int,
        default=900,
        help="e2e and dashboard: trial ticks a flight (default 900)",
    )
    p.add_argument(
        "--inputs", type=int, default=100_000, help="fuzz: inputs per surface (default 100000)"
    )
    p.add_argument(
        "--fuzz-seed",
        type=int,
        default=0,
        help="fuzz: the generators' seed (default 0; the same seed gives the same inputs)",
    )
    p.add_argument(
        "--fuzz-surfaces",
        default=None,
        metavar="S,S,...",
        help="fuzz: comma list of the surfaces fuzzed (default every one: missions, "
        "calibration, mocap, mavlink_ground, mavlink_mock, logs)",
    )
    p.add_argument(
        "--load-s",
        type=float,
        default=60.0,
        help="soak: load flight length, s (0 = skip; default 60)",
    )
    p.add_argument(
        "--soak-s",
        type=float,
        default=1800.0,
        help="soak: soak flight length, s (0 = skip; default 1800)",
    )
    p.add_argument(
        "--hogs", type=int, default=2, help="soak: CPU hogs during the load flight (default 2)"
    )
    p.add_argument(
        "--vehicle-counts",
        default="1,2,4,6,8,10",
        metavar="N,N,...",
        help="vehicles: the fleet sizes flown, each 1..10 (default 1,2,4,6,8,10)",
    )
    p.add_argument(
        "--vehicle-repeats",
        type=int,
        default=1,
        metavar="R",
        help="vehicles: flights per fleet size, in R rounds (medians; default 1: about 6 min)",
    )
    p.add_argument(
        "--router-s", type=float, default=70.0, help="router: trial length a flight, s (default 70)"
    )
    p.add_argument(
        "--router-repeats", type=int, default=3, help="router: flights of each kind (default 3)"
    )
    p.add_argument("--calibration", default=None, help="calibration directory")
    p.add_argument("--json", action="store_true", help="print the figures as JSON")
    p.set_defaults(func=run)
    add_airframe_option(p)


def bench_sim_speed(repeats: int, calibration: str | None, log_dir: Path | None) -> dict[str, Any]:
    """Fast-sim speed on a 60 s circle (LQR, paper disturbance), with and without the log."""
    mission = dataclasses.replace(load_mission(Path("missions/circle.toml")), duration_s=60.0)
    cal = load_calibration(calibration)
    setup = SimSetup(
        mission=mission, controller="lqr", seed=0, params=cal.params, controllers=cal.controllers
    )
    out: dict[str, Any] = {"mission": "circle (60 s)", "controller": "lqr", "repeats": repeats}
    for label, with_log in (("with_log", True), ("no_log", False)):
        factors = []
        for i in range(repeats):
            path = (log_dir / f"bench-{i}.mcap") if (with_log and log_dir is not None) else None
            factors.append(run_sim(setup, path).realtime_factor)
        out[label] = {
            "realtime_factor_median": statistics.median(factors),
            "realtime_factor_min": min(factors),
            "realtime_factor_max": max(factors),
        }
    return out


def bench_tube(calibration: str | None, repeats: int) -> dict[str, Any]:
    """Time of the offline tube design (mRPI outer approximation and tightening), median."""
    from groundstation.core.controllers.registry import drag_per_s
    from groundstation.core.tube import design_tube

    cal = load_calibration(calibration)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        design_tube(
            cal.controllers.tube_mpc,
            drag_per_s(cal.params),
            1.0 / 30.0,
            cal.controllers.disturbance,
        )
        times.append(time.perf_counter() - t0)
    return {
        "tube_design_median_s": statistics.median(times),
        "tube_design_max_s": max(times),
        "repeats": repeats,
    }


def bench_campaign(calibration: str | None) -> dict[str, Any]:
    """Wall time of the 4 x 4 x 3 campaign on all cores."""
    from groundstation.core.controllers.registry import CONTROLLERS
    from groundstation.sim.campaign import TRIALS, campaign_wall_clock, default_jobs, specs_for

    with tempfile.TemporaryDirectory() as tmp:
        specs = specs_for(
            Path("missions"), list(TRIALS), list(CONTROLLERS), 3, "px4", calibration, Path(tmp)
        )
        _, wall = campaign_wall_clock(specs, default_jobs())
    return {"runs": len(specs), "jobs": default_jobs(), "wall_time_s": wall}


def run(args: argparse.Namespace) -> int:
    """Run the chosen benchmarks and print the figures."""
    sections = [s.strip() for s in args.only.split(",") if s.strip()]
    for s in sections:
        if s not in SECTIONS:
            raise UsageError(f"--only {s!r}: unknown section (allowed: {', '.join(SECTIONS)})")
    if "fuzz" in sections:
        from groundstation.bench.fuzz import FUZZERS

        fuzz_surfaces = tuple(
            comma_names(args.fuzz_surfaces, "--fuzz-surfaces", tuple(FUZZERS))
            if args.fuzz_surfaces is not None
            else FUZZERS
        )
    figures: dict[str, Any] = {}
    if "sim" in sections:
        with tempfile.TemporaryDirectory() as tmp:
            figures["fast_sim"] = bench_sim_speed(args.repeats, args.calibration, Path(tmp))
    if "controllers" in sections:
        from groundstation.bench.controllers import bench_controller_steps

        cal = load_calibration(args.calibration)
        figures["controllers"] = bench_controller_steps(
            load_mission(Path("missions/circle.toml")), cal, args.steps
        )
    if "tube" in sections:
        figures["tube"] = bench_tube(args.calibration, args.repeats)
    if "campaign" in sections:
        figures["campaign"] = bench_campaign(args.calibration)
    if "e2e" in sections:
        from groundstation.bench.e2e import bench_end_to_end

        figures["e2e"] = bench_end_to_end(
            calibration=args.calibration, ticks=args.ticks, progress=_progress
        )
    if "log" in sections:
        from groundstation.bench.log_read import bench_log_read

        figures["log_read"] = bench_log_read(20 * args.repeats, args.calibration)
    if "dashboard" in sections:
        from groundstation.bench.e2e import bench_dashboard_cost

        figures["dashboard"] = bench_dashboard_cost(
            calibration=args.calibration, pairs=args.pairs, ticks=args.ticks, progress=_progress
        )
    if "fuzz" in sections:
        from groundstation.bench.fuzz import bench_fuzz

        figures["fuzz"] = bench_fuzz(
            args.inputs, args.fuzz_seed, progress=_progress, surfaces=fuzz_surfaces
        )
    if "soak" in sections:
        from groundstation.bench.soak import bench_load_and_soak

        figures["soak"] = bench_load_and_soak(
            load_s=args.load_s,
            soak_s=args.soak_s,
            hogs=args.hogs,
            calibration=args.calibration,
            progress=_progress,
        )
    if "vehicles" in sections:
        from groundstation.bench.fleet import bench_vehicle_count, parse_counts

        counts = parse_counts(args.vehicle_counts)
        if not 1 <= args.vehicle_repeats <= 20:
            raise UsageError(f"--vehicle-repeats {args.vehicle_repeats}: must be in 1..20")
        with tempfile.TemporaryDirectory() as tmp:
            figures["vehicles"] = bench_vehicle_count(
                counts=counts,
                repeats=args.vehicle_repeats,
                calibration=args.calibration,
                work=Path(tmp),
                progress=_progress,
            )
    if "router" in sections:
        from groundstation.bench.router_latency import bench_router_latency

        with tempfile.TemporaryDirectory() as tmp:
            figures["router"] = bench_router_latency(
                trial_s=args.router_s, repeats=args.router_repeats, calibration=args.calibration,
                work=Path(tmp), progress=_progress,
            )  # fmt: skip
    failed = 1 if figures.get("fuzz", {}).get("failures") else 0
    if args.json:
        print(json.dumps(figures, indent=2))
        return failed
    _print(figures)
    return failed


def _print(f: dict[str, Any]) -> None:
    if "fast_sim" in f:
        s = f["fast_sim"]
        w, n = s["with_log"], s["no_log"]
        print(f"fast sim, 60 s circle, LQR, {s['repeats']} runs:")
        print(
            f"  with MCAP log: {w['realtime_factor_median']:.0f}x real time (median; min {w['realtime_factor_min']:.0f}x)"
        )
        print(
            f"  without log:   {n['realtime_factor_median']:.0f}x real time (median; min {n['realtime_factor_min']:.0f}x)"
        )
    if "controllers" in f:
        c = f["controllers"]
        print(
            f"controller step (estimate -> setpoint incl. attitude mapping), {c['steps']} steps on {c['mission']}:"
        )
        for name, v in c.items():
            if isinstance(v, dict):
                it = (
                    ""
                    if v["qp_iterations_median"] is None
                    else f", QP iterations median {v['qp_iterations_median']:.0f} max {v['qp_iterations_max']}"
                )
                print(
                    f"  {name:9s} p50 {1e3 * v['step_p50_s']:.3f} ms  p99 {1e3 * v['step_p99_s']:.3f} ms  max {1e3 * v['step_max_s']:.2f} ms{it}, fallbacks {v['fallbacks']}"
                )
    if "tube" in f:
        print(f"tube design: {1e3 * f['tube']['tube_design_median_s']:.1f} ms median")
    if "campaign" in f:
        c = f["campaign"]
        print(f"campaign {c['runs']} runs on {c['jobs']} workers: {c['wall_time_s']:.1f} s wall")
    if "log_read" in f:
        from groundstation.bench.log_read import format_log_read

        print(format_log_read(f["log_read"]))
    if "e2e" in f:
        from groundstation.bench.e2e import format_end_to_end

        print(format_end_to_end(f["e2e"]))
    if "dashboard" in f:
        from groundstation.bench.e2e import format_dashboard_cost

        print(format_dashboard_cost(f["dashboard"]))
    if "fuzz" in f:
        from groundstation.bench.fuzz import format_fuzz

        print(format_fuzz(f["fuzz"]))
    if "soak" in f:
        from groundstation.bench.soak import format_load_and_soak

        print(format_load_and_soak(f["soak"]))
    if "vehicles" in f:
        from groundstation.bench.fleet import format_vehicle_count

        print(format_vehicle_count(f["vehicles"]))
    if "router" in f:
        from groundstation.bench.router_latency import format_router_latency

        print(format_router_latency(f["router"]))


def _progress(message: str) -> None:
    print(message, file=sys.stderr, flush=True)
