"""``groundstation analyze LOG... [--json] [--report DIR]``: trial metrics from MCAP logs, and the
paper-style report (Markdown, self-contained HTML, PNG figures, JSON) of many logs.

One record per log. A log whose mission or controller was changed on the ground between trials
(``selection`` events of the live service) is measured on its last trial, against the mission
and with the controller in force then; the report (``--report``) has one record per trial.

A fleet log (one MCAP for N vehicles, each vehicle's channels under ``/<name>``) is measured
vehicle by vehicle, one record each (with a ``vehicle`` key), in instance order; ``--vehicle
NAME`` measures that one vehicle of every LOG.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

from groundstation.analysis.trial import LogMetrics, analyze_each
from groundstation.cli.sim import print_metrics


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``analyze`` command."""
    p = sub.add_parser(
        "analyze",
        help="metrics (RMSE, max error, rise/overshoot/settling) of MCAP logs",
        description="Compute the trial metrics of each LOG (fast sim, mock or real flight). "
        "RMSE and max error over the tracking window; rise time (10-90 %%), overshoot and "
        "settling time (2 %% band) for step-like trials, null where they do not apply. A log "
        "whose mission or controller was changed between trials (dashboard selection) is "
        "measured on its LAST trial, against the mission and controller in force then; "
        "--report gives every trial.",
    )
    p.add_argument("logs", nargs="+", metavar="LOG", help="MCAP log(s)")
    p.add_argument(
        "--json",
        action="store_true",
        help="print a JSON list, one record per log (its last trial if it has selections)",
    )
    p.add_argument(
        "--report",
        metavar="DIR",
        default=None,
        help="also write DIR/report.md, DIR/report.html (self-contained), DIR/report.json and "
        "DIR/figures/*.png: trials segmented from the events, grouped by mission, controller "
        "and source, mean +/- std over repeats",
    )
    p.add_argument("--no-figures", action="store_true", help="with --report: tables only (faster)")
    p.add_argument(
        "--vehicle",
        metavar="NAME",
        default=None,
        help="measure this vehicle of each fleet LOG (default: every vehicle of a fleet log, one "
        "record each; an unknown NAME is an error naming the log's vehicles)",
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Analyze every log; the first bad log stops with its one-line error."""
    if getattr(args, "report", None):
        return _report(args)
    vehicle = getattr(args, "vehicle", None)
    measured = [lm for p in args.logs for lm in analyze_each(p, vehicle)]
    results = [lm.as_json() for lm in measured]
    if args.json:
        print(json.dumps(results, indent=2))
        return 0
    for lm, r in zip(measured, results, strict=True):
        log = r["log"] if lm.vehicle is None else f"{r['log']} [{lm.vehicle}]"
        print(f"{log}: {r['mission']} with {r['controller']} (seed {r['seed']}){_status(lm)}")
        if lm.damage is not None:
            print(f"  DAMAGED, figures from what could be read: {lm.damage.describe()}")
        if lm.scope:
            print(f"  measured: {lm.scope}")
        print_metrics(r)
    return 0


def _status(lm: LogMetrics) -> str:
    if lm.damage is not None:
        return "  [DAMAGED]"
    if lm.complete:
        return ""
    end = "no message" if lm.end_t_s is None else f"t = {lm.end_t_s:.2f} s"
    return f"  [log ends at {end}: truncated]"


def _report(args: argparse.Namespace) -> int:
    """``--report DIR``: the report; with ``--json`` also the records, from the same reading."""
    from groundstation.analysis.report import write_report

    t0 = time.perf_counter()
    rep = write_report(args.logs, args.report, figures=not args.no_figures)
    if args.json:
        # One record per log, exactly as without --report (per-trial records: report.json).
        print(json.dumps([lg.analyze_record() for lg in rep.logs], indent=2))
    out = sys.stderr if args.json else sys.stdout
    for note in rep.notes:
        print(f"note: {note}", file=out)
    print(
        f"report: {rep.markdown}, {rep.html}, {rep.json} ({len(rep.trials)} trials, "
        f"{len(rep.figures)} figures, {time.perf_counter() - t0:.1f} s)",
        file=out,
    )
    return 0
