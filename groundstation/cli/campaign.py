"""``groundstation campaign``: controllers x trials x seeds in the fast sim, with the report."""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from groundstation.cli.calibration_options import add_airframe_option
from groundstation.cli.names import comma_names
from groundstation.cli.progress import run_progress
from groundstation.config.calibration_dir import Calibration, load_calibration
from groundstation.config.mission_loader import load_mission
from groundstation.core.axis_model import discretize_axis
from groundstation.core.controllers.mpc import drag_per_s_of
from groundstation.core.controllers.registry import SIM_CONTROLLERS
from groundstation.core.lqr_design import dlqr
from groundstation.errors import UsageError
from groundstation.sim.campaign import (
    TRIALS,
    TUBE_CONTROLLERS,
    VARIANTS,
    comparison_notes,
    config_form,
    default_jobs,
    default_variants,
    explanation_notes,
    load_calibration_for,
    run_campaign,
    specs_for,
    variant_label,
    write_csv,
    write_report,
)
from groundstation.sim.campaign_plots import plot_run
from groundstation.sim.fast_sim import ATTITUDE_LOOPS


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``campaign`` command."""
    p = sub.add_parser(
        "campaign",
        help="every controller on every trial over seeds, in the fast sim, with a report",
        description="Run controllers x trials x seeds in the fast simulator (same seeds and "
        "disturbances for every controller), in parallel, and write each run's MCAP, a CSV of "
        "all metrics, a Markdown report with the paper's figures beside ours, and PNG plots.",
    )
    p.add_argument(
        "--controllers",
        default=",".join(SIM_CONTROLLERS),
        help=f"comma list (default {','.join(SIM_CONTROLLERS)})",
    )
    p.add_argument(
        "--trials", default=",".join(TRIALS), help=f"comma list (default {','.join(TRIALS)})"
    )
    p.add_argument(
        "--seeds", type=int, default=3, help="seeds per controller and trial (default 3)"
    )
    p.add_argument(
        "--attitude", default="px4", help=f"vehicle attitude loop: {', '.join(ATTITUDE_LOOPS)}"
    )
    p.add_argument(
        "--missions", default="missions", help="directory of <trial>.toml files (default missions)"
    )
    p.add_argument("--calibration", default=None, help="calibration directory")
    p.add_argument(
        "--offset-free",
        action="store_true",
        help="also run MPC and Tube-MPC in their offset-free form (input reference + disturbance "
        "estimate; not the paper's form), reported as separate rows (= --variants ...,offset-free)",
    )
    p.add_argument(
        "--variants",
        default="auto",
        help="comma list of MPC/Tube-MPC variants run beside the calibration's form, reported as "
        f"'<controller>+<variant>' rows: {', '.join(VARIANTS)}; 'none' for no variant; default "
        "'auto' = 'paper' (unless the calibration is already in the paper's form) and "
        "'offset-free'",
    )
    p.add_argument("--jobs", type=int, default=0, help="worker processes (default: one per core)")
    p.add_argument(
        "--simulator",
        choices=("fast", "rotorpy"),
        default="fast",
        help="fast: our fast sim (default); rotorpy: RotorPy's Crazyflie (dev dependency), "
        "RotorPy's SE3Control beside ours, one nominal run per trial and controller (--seeds, "
        "--attitude and --variants do not apply)",
    )
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--json", action="store_true", help="print all metrics as JSON")
    p.set_defaults(func=run)
    add_airframe_option(p)


def run(args: argparse.Namespace) -> int:
    """Run the campaign and write the report."""
    if args.simulator == "rotorpy":
        from groundstation.cli import rotorpy_campaign

        return rotorpy_campaign.run(args, args.jobs or default_jobs())
    controllers = comma_names(args.controllers, "--controllers", SIM_CONTROLLERS)
    trials = comma_names(args.trials, "--trials", TRIALS)
    if args.seeds < 1:
        raise UsageError(f"--seeds {args.seeds}: must be >= 1")
    if args.attitude not in ATTITUDE_LOOPS:
        raise UsageError(
            f"--attitude {args.attitude!r}: unknown (allowed: {', '.join(ATTITUDE_LOOPS)})"
        )
    cal = load_calibration(args.calibration)
    if args.variants == "auto":
        variants = default_variants(cal.controllers)
    elif args.variants == "none":
        variants = []
    else:
        variants = comma_names(args.variants, "--variants", tuple(VARIANTS))
    if args.offset_free and "offset-free" not in variants:
        variants.append("offset-free")
    load_calibration_for(args.calibration, tuple(variants))
    out = Path(args.out)
    specs = specs_for(
        Path(args.missions),
        trials,
        controllers,
        args.seeds,
        args.attitude,
        args.calibration,
        out,
        variants=tuple(variants),
    )
    jobs = args.jobs or default_jobs()
    t0 = time.perf_counter()
    with run_progress(len(specs), "campaign", args.json) as progress:
        results = run_campaign(specs, jobs, progress)
    wall = time.perf_counter() - t0
    write_csv(results, out / "metrics.csv")
    plots: dict[str, list[str]] = {}
    for trial in trials:
        for ctrl in controllers:
            for variant in ["", *(variants if ctrl in TUBE_CONTROLLERS else [])]:
                tag = variant_label(ctrl, variant)
                log = out / "runs" / f"{trial}-{tag}-s0.mcap"
                png = plot_run(log, out / "plots" / f"{trial}-{tag}.png")
                plots.setdefault(trial, []).append(str(png.relative_to(out)))
    n_variants = sum(1 for c in controllers if c in TUBE_CONTROLLERS) * len(variants)
    header = (
        f"{len(specs)} runs ({len(controllers)} controllers"
        + (f" + {n_variants} variant rows" if n_variants else "")
        + f" x {len(trials)} trials x {args.seeds} seeds), "
        f"attitude loop {args.attitude}, {jobs} workers, {wall:.1f} s wall. Mean ± std over seeds; "
        "'(paper)' rows are the paper's simulation figures. MPC and Tube-MPC rows without a "
        f"suffix: {config_form(cal.controllers)}."
    )
    notes = comparison_notes(results) + explanation_notes(
        results, cal.controllers, _position_gain(cal, trials, Path(args.missions))
    )
    report = write_report(results, out, header, notes, plots)
    if args.json:
        print(json.dumps({"wall_time_s": wall, "runs": results}, indent=2))
    else:
        print(f"{len(specs)} runs in {wall:.1f} s on {jobs} workers; report: {report}")
    return 0


def _position_gain(cal: Calibration, trials: list[str], missions: Path) -> float | None:
    """K_p of the proportional ancillary LQR on x at the first trial's control rate (1/s^2), for
    the report's offset estimate sigma / K_p."""
    tube = cal.controllers.tube_mpc
    rate_hz = load_mission(missions / f"{trials[0]}.toml").rate_hz
    model = discretize_axis(drag_per_s_of(cal.params)[0], 1.0 / rate_hz)
    k, _ = dlqr(model.A, model.B, tube.ancillary_q_matrix, tube.ancillary_r_matrix)
    return float(k[0, 0])
