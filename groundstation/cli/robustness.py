"""``groundstation robustness``: every controller on N mismatched true vehicles, in the fast sim.

A command of its own rather than a ``campaign`` flag: its runs write no logs (metrics only, so
a thousand runs fit in minutes), its axes are draws x airframes rather than seeds, and its
report is distributions (median, p95) rather than the paper's mean +- std tables.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from groundstation.cli.names import comma_names
from groundstation.cli.progress import run_progress
from groundstation.config.calibration_dir import calibration_argument, load_calibration
from groundstation.config.mission_loader import load_mission
from groundstation.core.controllers.registry import SIM_CONTROLLERS
from groundstation.errors import UsageError
from groundstation.sim.campaign import TRIALS, config_form, default_jobs, load_calibration_for
from groundstation.sim.fast_sim import ATTITUDE_LOOPS
from groundstation.sim.mismatch import MismatchRanges
from groundstation.sim.robustness import DEFAULT_ROWS, run_all, runs_for, split_row, write_csv
from groundstation.sim.robustness_report import summarize, write_plots, write_report


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``robustness`` command."""
    p = sub.add_parser(
        "robustness",
        help="every controller on N true vehicles that differ from the model (Monte Carlo)",
        description="Draw N true vehicles (mass, thrust curve, drag, thrust lag, mocap latency "
        "and noise, attitude-loop bandwidth, fan strength) and fly every controller, designed "
        "on the nominal calibration, on the same draws and seeds, on every trial and airframe, "
        "in the fast sim without logs; write a CSV (one row per run, the draws in it), a "
        "Markdown report (RMSE median and p95, max error, tube exits, failures) and PNG plots. "
        f"Ranges: {MismatchRanges().describe()}.",
    )
    p.add_argument(
        "--draws",
        "--mismatch",
        dest="draws",
        type=int,
        required=True,
        metavar="N",
        help="true vehicles drawn per trial and airframe (each flown by every controller)",
    )
    p.add_argument(
        "--controllers",
        default=",".join(DEFAULT_ROWS),
        help="comma list of rows: a controller, or mpc/tube-mpc+<variant> "
        f"(default {','.join(DEFAULT_ROWS)})",
    )
    p.add_argument(
        "--trials", default=",".join(TRIALS), help=f"comma list (default {','.join(TRIALS)})"
    )
    p.add_argument(
        "--airframes",
        default="default,sih",
        help="comma list of airframes ('default' = vehicle.toml, or airframes/NAME.toml; "
        "default default,sih)",
    )
    p.add_argument(
        "--duration",
        type=float,
        default=None,
        metavar="S",
        help="trial length override, s (the reference holds its end past the trial's own)",
    )
    p.add_argument("--seed", type=int, default=0, help="base seed of the draws (default 0)")
    p.add_argument(
        "--attitude", default="px4", help=f"vehicle attitude loop: {', '.join(ATTITUDE_LOOPS)}"
    )
    p.add_argument(
        "--missions", default="missions", help="directory of <trial>.toml files (default missions)"
    )
    p.add_argument("--calibration", default=None, help="calibration directory")
    p.add_argument("--jobs", type=int, default=0, help="worker processes (default: one per core)")
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run the robustness campaign and write CSV, report and plots."""
    if args.draws < 1:
        raise UsageError(f"--draws {args.draws}: must be >= 1")
    if args.duration is not None and not args.duration > 0.0:
        raise UsageError(f"--duration {args.duration}: must be > 0 s")
    if args.jobs < 0:
        raise UsageError(f"--jobs {args.jobs}: must be >= 0 (0 = one per core)")
    if args.attitude not in ATTITUDE_LOOPS:
        raise UsageError(
            f"--attitude {args.attitude!r}: unknown (allowed: {', '.join(ATTITUDE_LOOPS)})"
        )
    rows = comma_names(args.controllers, "--controllers", None, describe=", ".join(SIM_CONTROLLERS))
    for r in rows:
        try:
            split_row(r, SIM_CONTROLLERS)
        except ValueError as exc:
            raise UsageError(f"--controllers {exc}") from None
    trials = comma_names(args.trials, "--trials", TRIALS)
    # Every file is read here, once, before any worker starts (a bad one fails in one line).
    airframes = []
    for name in comma_names(
        args.airframes, "--airframes", None, describe="default, or a file of airframes/"
    ):
        cal_arg = calibration_argument(args.calibration, name)
        load_calibration_for(cal_arg, ("offset-free",))
        cal = load_calibration(cal_arg)
        airframes.append((name, cal.params, cal.controllers))
    missions = [load_mission(Path(args.missions) / f"{t}.toml") for t in trials]
    runs = runs_for(
        missions,
        rows,
        airframes,
        args.draws,
        args.seed,
        args.attitude,
        args.duration,
        SIM_CONTROLLERS,
    )
    out = Path(args.out)
    jobs = args.jobs or default_jobs()
    t0 = time.perf_counter()
    with run_progress(len(runs), "robustness", args.json) as progress:
        results = run_all(runs, jobs, progress)
    wall = time.perf_counter() - t0
    csv_path = out / "robustness.csv"
    write_csv(results, csv_path)
    summary = summarize(results)
    plots = write_plots(results, out)
    header = (
        f"{len(runs)} runs ({len(rows)} controllers x {len(trials)} trials x "
        f"{len(airframes)} airframes x ({args.draws} draws + the nominal vehicle)), base seed "
        f"{args.seed}, attitude loop {args.attitude}, {jobs} workers, {wall:.1f} s wall. "
        f"Draws: {MismatchRanges().describe()}. Every controller is designed on the nominal "
        "calibration; RMSE is of the true position against the reference at the control ticks "
        "of the trial window; statistics are over the draws (a failed run counts as inf), the "
        "nominal column is the undisturbed model's run with the same seed. MPC and Tube-MPC "
        f"rows without a suffix: {config_form(airframes[0][2])}; "
        "'+offset-free': input reference and a constant input-disturbance estimate. 'wall s/run' "
        "is a run's wall time in its worker (the machine's load included), 'CPU s/run' its "
        "process CPU time (controller design included)."
    )
    report = write_report(results, summary, out, header, plots)
    if args.json:
        print(
            json.dumps(
                {
                    "wall_time_s": wall,
                    "runs": len(results),
                    "jobs": jobs,
                    "csv": str(csv_path),
                    "report": str(report),
                    "summary": summary,
                },
                indent=2,
            )
        )
    else:
        print(f"{len(results)} runs in {wall:.1f} s on {jobs} workers; report: {report}")
    return 0
