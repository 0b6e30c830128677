"""``groundstation campaign --simulator rotorpy``: the campaign's trials and controllers flown
inside RotorPy on its Crazyflie, RotorPy's SE3Control beside them (``sim/rotorpy_campaign.py``)."""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from groundstation.api import CONTROLLER_NAMES
from groundstation.cli.names import comma_names
from groundstation.cli.progress import run_progress
from groundstation.errors import UsageError
from groundstation.sim.campaign import TRIALS, write_csv, write_report
from groundstation.sim.campaign_plots import plot_run
from groundstation.sim.rotorpy_campaign import (
    rotorpy_header,
    rotorpy_notes,
    rotorpy_runs,
    run_rotorpy_campaign,
)


def _names(value: str, allowed: tuple[str, ...], flag: str) -> list[str]:
    # This command's error line quotes the whole list, whichever name in it is wrong.
    try:
        return comma_names(value, flag, allowed)
    except UsageError:
        raise UsageError(
            f"{flag} {value!r}: unknown or empty (allowed: {', '.join(allowed)})"
        ) from None


def run(args: argparse.Namespace, jobs: int) -> int:
    """Fly the RotorPy campaign and write metrics.csv, report.md, runs/ and plots/."""
    if getattr(args, "airframe", None) not in (None, "default"):
        raise UsageError(
            f"--airframe {args.airframe}: RotorPy flies its own Crazyflie (the controllers are "
            "designed on the calibration derived from it); drop --airframe"
        )
    controllers = _names(args.controllers, CONTROLLER_NAMES, "--controllers")
    trials = _names(args.trials, TRIALS, "--trials")
    out = Path(args.out)
    specs = rotorpy_runs(Path(args.missions), trials, controllers, args.calibration, out)
    t0 = time.perf_counter()
    with run_progress(len(specs), "campaign (rotorpy)", args.json) as progress:
        results = run_rotorpy_campaign(specs, jobs, progress)
    wall = time.perf_counter() - t0
    write_csv(results, out / "metrics.csv")
    plots: dict[str, list[str]] = {}
    for spec, r in zip(specs, results, strict=True):
        log = Path(spec.log_path)
        png = plot_run(log, out / "plots" / f"{log.stem}.png")
        plots.setdefault(r["trial"], []).append(str(png.relative_to(out)))
    report = write_report(
        results,
        out,
        rotorpy_header(len(specs), jobs, wall),
        rotorpy_notes(results, specs[0].calibration if specs else None),
        plots,
    )
    if args.json:
        print(json.dumps({"simulator": "rotorpy", "wall_time_s": wall, "runs": results}, indent=2))
    else:
        print(f"{len(specs)} RotorPy runs in {wall:.1f} s on {jobs} workers; report: {report}")
    return 0
