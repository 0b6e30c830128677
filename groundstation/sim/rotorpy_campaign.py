"""``campaign --simulator rotorpy``: every controller on every trial inside RotorPy, with
RotorPy's own SE3Control beside them, written as the fast-sim campaign writes its results
(``sim/campaign.py``: metrics.csv, report.md, per-run MCAP logs and plots).

RotorPy runs are deterministic (true pose, no noise, no simulated disturbance: nominal), so each
(trial, controller) is flown once; rows are labelled ``rotorpy:<controller>`` and
``rotorpy:se3``. Metrics come from the logs through ``analysis.trial.analyze_log``, the code
behind every other campaign row.
"""

from __future__ import annotations

import statistics
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from groundstation.analysis.trial import analyze_log
from groundstation.config.calibration_dir import Calibration, load_calibration
from groundstation.config.mission_loader import load_mission
from groundstation.core.missions import Mission
from groundstation.sim.pool import run_in_processes
from groundstation.sim.rotorpy_sim import (
    CRAZYFLIE_AIRFRAME,
    SE3_CONTROLLER,
    RotorPySetup,
    require_rotorpy,
    run_rotorpy,
)

ROW_PREFIX = "rotorpy:"
"""Label prefix of RotorPy rows (``rotorpy:tube-mpc``; RotorPy's SE3Control is ``rotorpy:se3``)."""

HAND_CIRCLE_RMSE_M: dict[str, float] = {
    "tube-mpc": 0.0037,
    "pid": 0.0043,
    "lqr": 0.0055,
    "mpc": 0.0072,
    SE3_CONTROLLER: 0.0135,
}
"""Issue 14's figures, tried by hand before this adapter existed: nominal circle RMSE in RotorPy
(true pose at 120 Hz, control at 30 Hz)."""


def row_label(controller: str) -> str:
    """``rotorpy:<controller>``; RotorPy's SE3Control is ``rotorpy:se3``."""
    return ROW_PREFIX + ("se3" if controller == SE3_CONTROLLER else controller)


@dataclass(frozen=True)
class RotorPyRun:
    """One RotorPy run of a campaign."""

    mission: Mission
    """The mission (read once in the parent: a file edited mid-campaign changes no run)."""
    controller: str
    """One of ``rotorpy_sim.ROTORPY_CONTROLLERS``."""
    calibration: Calibration
    """The calibration (controllers.toml, disturbance.toml; the vehicle is RotorPy's), read
    once in the parent."""
    log_path: str
    """Where the run's log goes."""


def rotorpy_runs(
    missions_dir: Path,
    trials: list[str],
    controllers: list[str],
    calibration: str | None,
    out: Path,
) -> list[RotorPyRun]:
    """Every (trial, controller) with SE3Control added last, logs under ``out/runs``; fails in
    one line before any worker starts if rotorpy is missing or a file is bad."""
    require_rotorpy()
    cal = load_calibration(calibration)
    runs = out / "runs"
    runs.mkdir(parents=True, exist_ok=True)
    names = [c for c in controllers if c != SE3_CONTROLLER] + [SE3_CONTROLLER]
    specs = []
    for trial in trials:
        mission = load_mission(missions_dir / f"{trial}.toml")
        for c in names:
            log = runs / f"{trial}-{row_label(c).replace(':', '-')}.mcap"
            specs.append(RotorPyRun(mission, c, cal, str(log)))
    return specs


def _run_one(spec: RotorPyRun) -> dict[str, Any]:
    """Worker: fly one run in RotorPy and analyze its log."""
    mission = spec.mission
    res = run_rotorpy(RotorPySetup(mission, spec.controller, spec.calibration), Path(spec.log_path))
    m = analyze_log(spec.log_path).as_json()
    m.update(
        {
            "trial": mission.name,
            "controller": row_label(spec.controller),
            "variant": "",
            "airframe": CRAZYFLIE_AIRFRAME,
            "seed": 0,
            "fallbacks": res.fallbacks,
            "wall_time_s": res.wall_time_s,
            "realtime_factor": res.sim_time_s / res.wall_time_s if res.wall_time_s > 0 else None,
            "max_rotor_speed_fraction": res.max_rotor_speed_fraction,
            "left_geofence": res.left_geofence,
        }
    )
    return m


def run_rotorpy_campaign(
    specs: list[RotorPyRun], jobs: int, progress: Callable[[int, int], None] | None = None
) -> list[dict[str, Any]]:
    """Run every spec on ``jobs`` processes; results in the order of ``specs``."""
    return run_in_processes(_run_one, specs, jobs, progress)


def rotorpy_header(n_runs: int, jobs: int, wall_s: float) -> str:
    """The report's opening paragraph: what was flown and how."""
    return (
        f"Simulator: RotorPy (rotorpy {_version()}), its Crazyflie (Multirotor, cmd_ctatt: "
        "collective thrust and attitude into RotorPy's attitude PD, 240 Hz steps). "
        f"{n_runs} runs (one per trial and controller: deterministic), {jobs} workers, "
        f"{wall_s:.1f} s wall. True pose at 120 Hz into our estimator, control at the mission's "
        "rate (30 Hz); our controllers designed on the calibration derived from RotorPy's "
        "crazyflie_params (airframe rotorpy-crazyflie); 'rotorpy:se3' is RotorPy's own "
        "SE3Control on the same estimate, reference and rate. Nominal: the missions' simulated "
        "sigma and fan are not applied (the fan trial is a hover)."
    )


INTEGRAL_START_ROWS = ("tube-mpc", "tube-mpc-adaptive")
"""Controllers whose integral ancillary law starts by cancelling the centre of W."""


def rotorpy_notes(
    results: list[dict[str, Any]], calibration: Calibration | None = None
) -> list[str]:
    """Each controller's RMSE against SE3Control per trial, and the circle against the issue's
    figures tried by hand (where they differ, the note says by how much); with the campaign's
    ``calibration``, what the integral Tube-MPC rows' start costs in these nominal runs."""
    rmse: dict[tuple[str, str], float] = {}
    for r in results:
        if r.get("rmse_m") is not None:
            rmse[(r["trial"], r["controller"])] = float(r["rmse_m"])
    notes = []
    for trial in dict.fromkeys(r["trial"] for r in results):
        se3 = rmse.get((trial, row_label(SE3_CONTROLLER)))
        if se3 is None or se3 <= 0.0:
            continue
        ours = sorted(
            (v, c) for (t, c), v in rmse.items() if t == trial and c != row_label(SE3_CONTROLLER)
        )
        parts = ", ".join(
            f"{c[len(ROW_PREFIX) :]} {1e3 * v:.1f} mm ({v / se3:.2f}x)" for v, c in ours
        )
        notes.append(f"RotorPy {trial}: RMSE vs SE3Control {1e3 * se3:.1f} mm: {parts}.")
    hand = []
    for c, h in HAND_CIRCLE_RMSE_M.items():
        v = rmse.get(("circle", row_label(c)))
        if v is not None:
            hand.append(f"{row_label(c)} {1e3 * v:.1f} mm (by hand {1e3 * h:.1f})")
    if hand:
        notes.append("RotorPy circle against issue 14's hand-wired trial: " + ", ".join(hand) + ".")
    start = _integral_start_note(results, calibration)
    if start:
        notes.append(start)
    walls = [float(r["wall_time_s"]) for r in results if r.get("wall_time_s")]
    if walls:
        notes.append(
            f"RotorPy run wall time: median {statistics.median(walls):.1f} s, max "
            f"{max(walls):.1f} s per run (RotorPy's solve_ivp step dominates)."
        )
    return notes


def _integral_start_note(results: list[dict[str, Any]], calibration: Calibration | None) -> str:
    """Why the integral Tube-MPC rows drift from a hover in RotorPy ("" if none flew)."""
    if calibration is None or calibration.controllers.tube_mpc.ancillary != "integral":
        return ""
    flown = {r["controller"] for r in results}
    rows = [row_label(c) for c in INTEGRAL_START_ROWS if row_label(c) in flown]
    if not rows:
        return ""
    w = calibration.controllers.disturbance
    centre = ", ".join(
        f"{(lo + hi) / 2:g}" for lo, hi in zip(w.sigma_lower_mps2, w.sigma_upper_mps2, strict=True)
    )
    return (
        f"{', '.join(rows)}: the integral ancillary law starts by cancelling the centre of W "
        f"(({centre}) m/s^2 on x, y, z), a disturbance RotorPy's nominal vehicle does not have: "
        "from a perfect hover that start alone drifts the vehicle by the integral loop's "
        "transient (about 9 mm, peaking 1 s after the first tick, with the paper's W), part of "
        "these rows' max error and RMSE on every trial (core/controllers/tube_mpc.py)."
    )


def _version() -> str:
    """The installed rotorpy distribution's version (the package has no ``__version__``)."""
    from importlib.metadata import version

    require_rotorpy()
    return version("rotorpy")
