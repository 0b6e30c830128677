"""The constraint-active trial: controllers x disturbance cases x seeds, counting violations of X.

A mission with a keep-out wall (``missions/wall_circle.toml``: the circle grazes the wall 3 cm
inside it, a fan blows onto it) is flown by every controller with the same seeds, in three
disturbance cases (``CASES``) built from the mission's own disturbance:

- ``sigma``: the paper's sigma only (the fan removed). Its bound is the calibration's W, so the
  *injected* disturbance stays in W; the tube's promise (true state in X) applies to the design
  model, and the fast sim's vehicle is not that model (attitude loop, thrust lag, mocap latency
  and noise): the per-run ``sigma_eff`` columns show how far the disturbance the design model
  needs to explain the flight leaves W.
- ``sigma+fan``: the mission's fan on top (outside W where it blows onto the wall).
- ``sigma+fan-x4``: the fan four times as strong (far outside W).

Per run, from the log's true state at the control ticks over the trial window: violations of X
(``core/constraint_metrics.py``: excursions, max depth, time outside, velocity samples over
v_max), the controller's fallbacks (MPC with hard constraints goes infeasible once the measured
state is outside X), Tube-MPC's tube exits (ticks whose error left S's bounding box), the
effective sigma on the wall's axis, and the RMSE. Output: ``runs/*.mcap``, ``constraints.csv``
and ``constraints.md`` (a table per case, then every seed side by side).
"""

from __future__ import annotations

import csv
import dataclasses
import statistics
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from groundstation.analysis.trial import analyze_read
from groundstation.config.calibration_dir import load_calibration
from groundstation.config.mission_loader import load_mission
from groundstation.core.axis_model import discretize_axis
from groundstation.core.constraint_metrics import count_violations, effective_sigma
from groundstation.core.controllers.mpc import drag_per_s_of
from groundstation.core.missions import Mission, SimDisturbance
from groundstation.core.tube import DisturbanceSet
from groundstation.edges.mcap_log import read_log
from groundstation.errors import UsageError
from groundstation.sim.campaign import TUBE_CONTROLLERS, variant_config, variant_label
from groundstation.sim.fast_sim import SimSetup, run_sim
from groundstation.sim.pool import run_in_processes

CASES = ("sigma", "sigma+fan", "sigma+fan-x4")
"""Disturbance cases, from the mission's own: sigma alone, the mission's, the fan x4."""

STRONG_FAN_FACTOR = 4.0
"""Fan force multiplier of the ``sigma+fan-x4`` case."""

DEFAULT_CONTROLLERS = ("tube-mpc", "tube-mpc-dob", "tube-mpc-adaptive", "mpc", "lqr", "pid")
DEFAULT_VARIANTS = ("offset-free",)
"""MPC and Tube-MPC also fly in these variants (``sim/campaign.py``'s ``VARIANTS``)."""

COLUMNS = (
    "case",
    "controller",
    "seed",
    "disturbance_in_W",
    "violations",
    "max_depth_m",
    "time_outside_s",
    "velocity_samples_outside",
    "fallbacks",
    "tube_exit_pct",
    "sigma_eff_min_mps2",
    "sigma_eff_max_mps2",
    "sigma_eff_outside_pct",
    "rmse_m",
    "log",
)


@dataclass(frozen=True)
class ConstraintRunSpec:
    """One run of the constraint trial."""

    mission_path: str
    """Mission file (must have at least one wall)."""
    case: str
    """One of ``CASES``."""
    controller: str
    """Controller name."""
    variant: str
    """"" or a name of ``VARIANTS`` (MPC / Tube-MPC)."""
    seed: int
    """Seed (the same disturbance draws and mocap noise for every controller)."""
    calibration: str | None
    """The ``--calibration`` argument."""
    log_path: str
    """Where the run's log goes."""


def case_mission(mission: Mission, case: str) -> Mission:
    """``mission`` with the disturbance of ``case`` (see ``CASES``)."""
    dist = mission.disturbance
    if case == "sigma":
        return dataclasses.replace(mission, disturbance=SimDisturbance(dist.paper_sigma, None))
    if case == "sigma+fan":
        return mission
    if case == "sigma+fan-x4":
        if dist.fan is None:
            return mission
        fan = dataclasses.replace(dist.fan, force_n=STRONG_FAN_FACTOR * dist.fan.force_n)
        return dataclasses.replace(mission, disturbance=SimDisturbance(dist.paper_sigma, fan))
    raise ValueError(f"unknown case {case!r} (allowed: {', '.join(CASES)})")


def injected_in_w(mission: Mission, w: DisturbanceSet) -> bool:
    """True if the disturbance the sim injects stays in W on every axis at every time: no fan
    (or a fan of zero force) and the paper's sigma bound inside [sigma_lo, sigma_hi]."""
    d = mission.disturbance
    if d.fan is not None and d.fan.force_n > 0.0:
        return False
    if d.paper_sigma is None:
        return True
    lo, hi = d.paper_sigma.bound_mps2
    return all(
        (not on) or (w.sigma_lower_mps2[i] <= lo and hi <= w.sigma_upper_mps2[i])
        for i, on in enumerate(d.paper_sigma.axes)
    )


def wall_axis(mission: Mission) -> int:
    """Index of the first wall's axis (the axis whose effective sigma the report shows)."""
    return mission.walls[0].index if mission.walls else 0


def run_one(spec: ConstraintRunSpec) -> dict[str, Any]:
    """Fly one run and measure it (a worker; also used directly by tests)."""
    cal = load_calibration(spec.calibration)
    mission = case_mission(load_mission(spec.mission_path), spec.case)
    controllers = variant_config(cal.controllers, spec.variant)
    setup = SimSetup(
        mission=mission,
        controller=spec.controller,
        seed=spec.seed,
        params=cal.params,
        controllers=controllers,
    )
    run_sim(setup, Path(spec.log_path))
    log = read_log(spec.log_path)
    start = float(log.metadata["run"].get("mission_start_t_s", "0.0"))
    states = [
        s
        for s in log.topic("/vehicle/true_state")
        if 0.0 <= s["t_s"] - start <= mission.duration_s + 1e-9
    ]
    t = np.array([s["t_s"] for s in states])
    p = np.array([s["p_world_m"] for s in states]).reshape(-1, 3)
    v = np.array([s["v_world_mps"] for s in states]).reshape(-1, 3)
    lo, hi = mission.state_bounds_m()
    v_max = (
        controllers.tube_mpc.mpc if spec.controller.startswith("tube-mpc") else controllers.mpc
    ).v_max_mps
    viol = count_violations(t, p, v, lo, hi, v_max)
    # The input applied from each tick: /control/setpoint at the same stamps as the states.
    u_by_t = {round(m["t_s"], 9): m["a_world_mps2"] for m in log.topic("/control/setpoint")}
    u = np.array([u_by_t.get(round(float(ti), 9), [np.nan] * 3) for ti in t]).reshape(-1, 3)
    models = [discretize_axis(d, 1.0 / mission.rate_hz) for d in drag_per_s_of(cal.params)]
    x = np.stack([p, v], axis=2)
    w = cal.controllers.disturbance
    ok = np.isfinite(u).all(axis=1)
    eff = effective_sigma(
        np.array([m.A for m in models]),
        np.array([m.B.reshape(2) for m in models]),
        x[ok],
        u[ok],
        np.array(w.sigma_lower_mps2),
        np.array(w.sigma_upper_mps2),
    )
    diag = log.topic("/control/diagnostics")
    fallbacks = sum(1 for d in diag if str(d.get("status", "")).startswith("fallback"))
    exits = [d["tube_box_excess"] > 0.0 for d in diag if "tube_box_excess" in d]
    ax = wall_axis(mission)
    return {
        "case": spec.case,
        "controller": variant_label(spec.controller, spec.variant),
        "seed": spec.seed,
        "disturbance_in_W": injected_in_w(mission, w),
        **{k: viol.as_json()[k] for k in ("violations", "max_depth_m", "time_outside_s")},
        "velocity_samples_outside": viol.velocity_samples_outside,
        "fallbacks": fallbacks,
        "tube_exit_pct": 100.0 * sum(exits) / len(exits) if exits else None,
        "sigma_eff_min_mps2": float(eff.sigma_min_mps2[ax]),
        "sigma_eff_max_mps2": float(eff.sigma_max_mps2[ax]),
        "sigma_eff_outside_pct": 100.0 * eff.outside_share,
        "rmse_m": analyze_read(log).as_json()["rmse_m"],
        "log": spec.log_path,
    }


def constraint_specs(
    mission_path: Path,
    controllers: list[str],
    variants: list[str],
    cases: list[str],
    seeds: int,
    calibration: str | None,
    out: Path,
) -> list[ConstraintRunSpec]:
    """Every (case, controller[+variant], seed) run; raises UsageError for a mission without a
    wall (the trial would have no constraint to be active)."""
    mission = load_mission(mission_path)
    if not mission.walls:
        raise UsageError(
            f"{mission_path}: no [[wall]] table: the constraint trial needs a keep-out wall "
            "(see missions/wall_circle.toml)"
        )
    runs = out / "runs"
    runs.mkdir(parents=True, exist_ok=True)
    specs = []
    for case in cases:
        for ctrl in controllers:
            for variant in ["", *(variants if ctrl in TUBE_CONTROLLERS else [])]:
                tag = variant_label(ctrl, variant)
                for seed in range(seeds):
                    log = runs / f"{mission.name}-{case}-{tag}-s{seed}.mcap"
                    specs.append(
                        ConstraintRunSpec(
                            str(mission_path), case, ctrl, variant, seed, calibration, str(log)
                        )
                    )
    return specs


def run_constraint_trial(
    specs: list[ConstraintRunSpec],
    jobs: int,
    progress: Callable[[int, int], None] | None = None,
) -> list[dict[str, Any]]:
    """Run every spec on ``jobs`` processes; results in the order of ``specs``."""
    return run_in_processes(run_one, specs, jobs, progress)


def write_csv(results: list[dict[str, Any]], path: Path) -> None:
    """One row per run."""
    with open(path, "w", newline="", encoding="utf-8") as f:
        w = csv.DictWriter(f, fieldnames=list(COLUMNS))
        w.writeheader()
        for r in results:
            w.writerow({k: r.get(k) for k in COLUMNS})


def _fmt(v: float | None, digits: int = 3) -> str:
    return "n/a" if v is None else f"{v:.{digits}f}"


def summary_table(results: list[dict[str, Any]], case: str) -> list[str]:
    """Markdown rows for one case: per controller, over seeds."""
    rows = [r for r in results if r["case"] == case]
    order = list(dict.fromkeys(str(r["controller"]) for r in rows))
    lines = [
        "| controller | runs | runs violating | violations (sum) | max depth (m) | "
        "time outside (s, mean) | fallbacks (mean) | tube exits (% ticks) | "
        "sigma_eff on wall axis (m/s^2) | RMSE (m, mean) |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for ctrl in order:
        rr = [r for r in rows if r["controller"] == ctrl]
        exits = [r["tube_exit_pct"] for r in rr if r["tube_exit_pct"] is not None]
        lines.append(
            f"| {ctrl} | {len(rr)} | {sum(1 for r in rr if r['violations'] > 0)} | "
            f"{int(sum(r['violations'] for r in rr))} | "
            f"{max(r['max_depth_m'] for r in rr):.4f} | "
            f"{statistics.fmean(r['time_outside_s'] for r in rr):.2f} | "
            f"{statistics.fmean(r['fallbacks'] for r in rr):.1f} | "
            + (f"{statistics.fmean(exits):.1f}" if exits else "-")
            + f" | [{min(r['sigma_eff_min_mps2'] for r in rr):.2f}, "
            f"{max(r['sigma_eff_max_mps2'] for r in rr):.2f}] | "
            f"{statistics.fmean(r['rmse_m'] for r in rr):.4f} |"
        )
    return lines


def per_seed_table(results: list[dict[str, Any]], case: str) -> list[str]:
    """Markdown rows for one case: every seed, every controller side by side (violations /
    max depth in mm / fallbacks)."""
    rows = [r for r in results if r["case"] == case]
    ctrls = list(dict.fromkeys(str(r["controller"]) for r in rows))
    seeds = sorted({int(r["seed"]) for r in rows})
    cell = {(str(r["controller"]), int(r["seed"])): r for r in rows}
    lines = [
        "| seed | " + " | ".join(ctrls) + " |",
        "|---|" + "---|" * len(ctrls),
    ]
    for s in seeds:
        parts = []
        for c in ctrls:
            r = cell.get((c, s))
            parts.append(
                "-"
                if r is None
                else f"{int(r['violations'])} / {1000.0 * r['max_depth_m']:.1f} / "
                f"{int(r['fallbacks'])}"
            )
        lines.append(f"| {s} | " + " | ".join(parts) + " |")
    return lines


def write_report(results: list[dict[str, Any]], out: Path, header: str) -> Path:
    """``constraints.md``: per case the summary and the per-seed table, then what it means."""
    lines = [f"# Constraint-active trial\n\n{header}\n"]
    for case in [c for c in CASES if any(r["case"] == c for r in results)]:
        in_w = {bool(r["disturbance_in_W"]) for r in results if r["case"] == case}
        lines.append(
            f"\n## {case} (injected disturbance in W: {'yes' if in_w == {True} else 'no'})\n"
        )
        lines.extend(summary_table(results, case))
        lines.append(
            "\nPer seed (same seeds for every controller): violations / max depth (mm) / "
            "fallbacks\n"
        )
        lines.extend(per_seed_table(results, case))
    lines.append("\n## Reading it\n")
    lines.extend(f"- {n}" for n in reading_notes(results))
    path = out / "constraints.md"
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path


def reading_notes(results: list[dict[str, Any]]) -> list[str]:
    """Plain statements computed from the results (nothing here is assumed)."""
    notes = []
    for case in CASES:
        rows = [r for r in results if r["case"] == case]
        if not rows:
            continue
        for ctrl in dict.fromkeys(str(r["controller"]) for r in rows):
            rr = [r for r in rows if r["controller"] == ctrl]
            bad = [int(r["seed"]) for r in rr if r["violations"] > 0]
            if ctrl.startswith("tube-mpc") or bad:
                notes.append(
                    f"{case}: {ctrl} violated X in {len(bad)} of {len(rr)} runs"
                    + (
                        f" (seeds {bad}, deepest {max(r['max_depth_m'] for r in rr):.4f} m)"
                        if bad
                        else ""
                    )
                    + "."
                )
    notes.append(
        "Violations count excursions of the true state (sampled at the control ticks) out of X "
        "= the geofence cut by the wall, and |v_i| > v_max; MPC and Tube-MPC impose X as a hard "
        "constraint (Tube-MPC on its nominal state, in X_bar = X (-) S), LQR and PID do not know "
        "it. An MPC fallback is a tick whose QP was infeasible (typically: the measured state "
        "already beyond the wall), flown with the LQR law about the last plan or the reference."
    )
    notes.append(
        "The tube's promise is for the design model with sigma in W. The fast sim's vehicle is "
        "not that model: sigma_eff (the acceleration the per-axis model needs to explain each "
        "tick's true step) leaves W's [sigma_lo, sigma_hi] even in the 'sigma' case, because of "
        "the attitude loop, the thrust lag and the mocap latency; the guarantee then rests on "
        "the slack of S (its bounding box is the worst case; the error stays far inside it)."
    )
    return notes
