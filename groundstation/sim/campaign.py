"""Campaigns: controllers x trials x seeds in the fast sim, in parallel, with the paper-style report.

Every run gets the same seeds (so the same disturbance draws and mocap noise) whatever the
controller; runs are independent processes' work, so the campaign uses every core. Besides the
calibration's own configuration (the unlabelled rows), MPC and Tube-MPC can run in named
variants (``VARIANTS``: the paper's form, the model input reference, the integral ancillary law,
the offset-free form), reported as rows ``<controller>+<variant>``; the paper-form rows are
added by default whenever the calibration is not in the paper's form. The ``px4`` rows are PX4's
own position control as the fast sim flies it (``sim/px4_onboard.py``). Output:
``runs/*.mcap`` (one log per run), ``metrics.csv`` (one row per run), ``report.md`` (a table per
trial: controller x metric, mean +/- std over seeds, the paper's figures beside ours) and PNG
plots (trajectory vs reference; per-axis error with the tube bounds; inputs with their limits).
"""

from __future__ import annotations

import csv
import dataclasses
import math
import os
import statistics
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from groundstation.analysis.trial import analyze_read
from groundstation.config.calibration_dir import load_calibration
from groundstation.config.mission_loader import load_mission
from groundstation.core.controllers.registry import PX4_CONTROLLER
from groundstation.core.controllers.suite import ControllersConfig
from groundstation.core.params import DEFAULT_AIRFRAME
from groundstation.edges.mcap_log import LogData, read_log
from groundstation.sim.fast_sim import SimSetup, run_sim
from groundstation.sim.pool import run_in_processes

TRIALS = ("takeoff", "point_to_point", "circle", "fan")

PAPER_FIGURES: dict[tuple[str, str], dict[str, float]] = {
    ("circle", "tube-mpc"): {"rmse_m": 0.072},
    ("circle", "mpc"): {"rmse_m": 0.141},
    ("point_to_point", "tube-mpc"): {
        "rise_time_s": 2.77,
        "overshoot_pct": 2.5,
        "settling_time_s": 2.1,
    },
    ("fan", "tube-mpc"): {"rmse_m": 0.0659},
}
"""The paper's simulation figures (its fan figure is 'position error under disturbance')."""

PAPER_CIRCLE_TUBE_RMSE_M = 0.072
"""The paper's circle RMSE of Tube-MPC (simulation and real flight)."""

TUBE_CONTROLLERS = ("mpc", "tube-mpc")
"""The controllers whose configuration the variants change (the cost is shared)."""

VARIANTS: dict[str, str] = {
    "paper": "the paper's form: cost on ||u||_R, proportional ancillary K, no disturbance estimate",
    "model-input": "cost on ||u - u_ref||_R (u_ref = a_d + (K_i/m) v_d keeps the model on the "
    "reference), proportional ancillary K",
    "integral": "cost on ||u - u_ref||_R, integral ancillary law u = u_bar - K_x e - K_z z "
    "(Tube-MPC; its MPC row is the same cost without a tube, as MPC has no ancillary law)",
    "offset-free": "cost on ||u - u_ref||_R plus a constant input-disturbance estimate "
    "(Pannocchia and Rawlings 2003), proportional ancillary K, the tube rebuilt for sigma minus "
    "its estimate",
}
"""Named configurations of MPC and Tube-MPC a campaign can add beside the calibration's; each
sets all three switches (input reference, ancillary law, disturbance estimate), so a variant
means the same whatever the calibration's defaults are."""

METRICS = ("rmse_m", "max_error_m", "rise_time_s", "overshoot_pct", "settling_time_s")


@dataclass(frozen=True)
class RunSpec:
    """One run of a campaign."""

    mission_path: str
    """Mission file."""
    controller: str
    """Controller name."""
    seed: int
    """Seed."""
    attitude: str
    """Vehicle attitude loop."""
    calibration: str | None
    """The ``--calibration`` argument: a directory, or an airframe file (config/calibration_dir)."""
    log_path: str
    """Where the run's log goes."""
    variant: str = ""
    """A name of ``VARIANTS`` for MPC/Tube-MPC, or "" for the calibration's configuration."""


OFFSET_FREE_SUFFIX = "+offset-free"
"""Label of the offset-free variant of a controller in results and reports."""


def variant_label(controller: str, variant: str) -> str:
    """Row label of a controller in a variant ("tube-mpc+integral"; the bare name for "")."""
    return f"{controller}+{variant}" if variant else controller


def variant_config(controllers: ControllersConfig, variant: str) -> ControllersConfig:
    """MPC and Tube-MPC reconfigured as ``variant`` (see ``VARIANTS``); the other controllers,
    the horizons, weights, limits and solver settings stay as calibrated. Raises
    ControllerConfigError if the calibration cannot take the variant, ValueError for an unknown
    name."""
    if variant == "":
        return controllers
    if variant not in VARIANTS:
        raise ValueError(f"unknown variant {variant!r} (allowed: {', '.join(VARIANTS)})")
    ref = "zero" if variant == "paper" else "model"
    dist = "input" if variant == "offset-free" else "none"
    ancillary = "integral" if variant == "integral" else "proportional"
    mpc = dataclasses.replace(controllers.mpc, input_reference=ref, disturbance_model=dist)
    tube = dataclasses.replace(
        controllers.tube_mpc,
        mpc=dataclasses.replace(
            controllers.tube_mpc.mpc, input_reference=ref, disturbance_model=dist
        ),
        ancillary=ancillary,
    )
    return dataclasses.replace(controllers, mpc=mpc, tube_mpc=tube)


def offset_free(controllers: ControllersConfig) -> ControllersConfig:
    """MPC and Tube-MPC with the documented offset-free options: the input the model needs to
    follow the reference in the cost (``input_reference = "model"``) and a constant input
    disturbance estimate (``disturbance_model = "input"``, Pannocchia and Rawlings 2003). Not
    the paper's form: reported as a separate variant, never in its place."""
    return variant_config(controllers, "offset-free")


def config_form(controllers: ControllersConfig) -> str:
    """What form MPC/Tube-MPC are in, in words (for the report)."""
    tube = controllers.tube_mpc
    parts = [
        "cost on ||u||_R" if tube.mpc.input_reference == "zero" else "cost on ||u - u_ref||_R",
        f"{tube.ancillary} ancillary law",
        "no disturbance estimate"
        if tube.mpc.disturbance_model == "none"
        else "input-disturbance estimate",
    ]
    if controllers.mpc.input_reference != tube.mpc.input_reference:
        parts.append(f"MPC cost input_reference = {controllers.mpc.input_reference!r}")
    return ", ".join(parts)


def _switches(controllers: ControllersConfig) -> tuple[str, str, str, str, str]:
    tube, mpc = controllers.tube_mpc, controllers.mpc
    return (
        mpc.input_reference,
        mpc.disturbance_model,
        tube.mpc.input_reference,
        tube.mpc.disturbance_model,
        tube.ancillary,
    )


def variant_of(controllers: ControllersConfig) -> str | None:
    """The name of ``VARIANTS`` whose switches the configuration has, or None."""
    for name in VARIANTS:
        if _switches(variant_config(controllers, name)) == _switches(controllers):
            return name
    return None


def is_paper_form(controllers: ControllersConfig) -> bool:
    """True if MPC and Tube-MPC are in the paper's form (cost on ||u||, proportional K, no
    disturbance estimate)."""
    return variant_of(controllers) == "paper"


def default_variants(controllers: ControllersConfig) -> list[str]:
    """Variants a campaign adds unless told otherwise: the paper's form when the calibration is
    not in it, so every report shows the paper-form rows; and the offset-free form, the fair
    comparison for a Tube-MPC with integral action (MPC given a disturbance estimate too)."""
    return ["offset-free"] if is_paper_form(controllers) else ["paper", "offset-free"]


def _run_one(spec: RunSpec) -> dict[str, Any]:
    """Worker: fly one run and analyze its log (in a child process)."""
    mission = load_mission(spec.mission_path)
    cal = load_calibration(spec.calibration)
    setup = SimSetup(
        mission=mission,
        controller=spec.controller,
        seed=spec.seed,
        params=cal.params,
        controllers=variant_config(cal.controllers, spec.variant),
        attitude=spec.attitude,
    )
    res = run_sim(setup, Path(spec.log_path))
    log = read_log(spec.log_path)
    m = analyze_read(log).as_json()
    m["trial"] = mission.name
    m["controller"] = variant_label(spec.controller, spec.variant)
    m["variant"] = spec.variant
    m["airframe"] = cal.params.airframe
    m["fallbacks"] = res.fallback_count
    if spec.controller.startswith("tube-mpc"):  # with -dob and -adaptive
        m.update(_tube_counts(log))
    m["wall_time_s"] = res.wall_time_s
    m["realtime_factor"] = res.realtime_factor
    return m


def _tube_counts(log: LogData) -> dict[str, float]:
    """Share of ticks whose error left the tube's bounding box (the disturbance left W, or the
    model is wrong) and the integrator holds (anti-windup) of a Tube-MPC run, from its log."""
    diag = log.topic("/control/diagnostics")
    if not diag:
        return {}
    outside = sum(1 for d in diag if d.get("tube_box_excess", 0.0) > 0.0)
    return {
        "tube_outside_pct": 100.0 * outside / len(diag),
        "integrator_holds": float(diag[-1].get("integrator_holds", 0.0)),
    }


def run_campaign(
    specs: list[RunSpec], jobs: int, progress: Callable[[int, int], None] | None = None
) -> list[dict[str, Any]]:
    """Run every spec on ``jobs`` processes; results in the order of ``specs``."""
    return run_in_processes(_run_one, specs, jobs, progress)


def default_jobs() -> int:
    """One worker per available core."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:
        return max(1, os.cpu_count() or 1)


def write_csv(results: list[dict[str, Any]], path: Path) -> None:
    """One row per run."""
    cols = [
        "trial",
        "controller",
        "airframe",
        "seed",
        "log",
        *METRICS,
        "rmse_x_m",
        "rmse_y_m",
        "rmse_z_m",
        "fallbacks",
        "tube_outside_pct",
        "integrator_holds",
        "wall_time_s",
    ]
    with open(path, "w", newline="", encoding="utf-8") as f:
        w = csv.DictWriter(f, fieldnames=cols)
        w.writeheader()
        for r in results:
            row = {k: r.get(k) for k in cols}
            for axis in "xyz":
                row[f"rmse_{axis}_m"] = r["rmse_axis_m"][axis]
            w.writerow(row)


def _mean_std(values: list[float | None]) -> str:
    xs = [v for v in values if v is not None and math.isfinite(v)]
    if not xs:
        return "n/a"
    missing = len(values) - len(xs)
    mean = statistics.fmean(xs)
    std = statistics.stdev(xs) if len(xs) > 1 else 0.0
    tail = f" ({missing} n/a)" if missing else ""
    return f"{mean:.4g} ± {std:.2g}{tail}"


def summarize(results: list[dict[str, Any]]) -> dict[str, dict[str, dict[str, list[float | None]]]]:
    """trial -> controller -> metric -> values over seeds."""
    out: dict[str, dict[str, dict[str, list[float | None]]]] = {}
    for r in results:
        per = out.setdefault(r["trial"], {}).setdefault(r["controller"], {m: [] for m in METRICS})
        for m in METRICS:
            per[m].append(r.get(m))
    return out


def write_report(
    results: list[dict[str, Any]],
    out: Path,
    header: str,
    notes: list[str],
    plots: dict[str, list[str]],
) -> Path:
    """The Markdown report; returns its path."""
    table = summarize(results)
    airframes = sorted({str(r.get("airframe", DEFAULT_AIRFRAME)) for r in results})
    lines = [f"# Campaign report\n\nAirframe: {', '.join(airframes)}. {header}\n"]
    for trial in [t for t in TRIALS if t in table] + [t for t in table if t not in TRIALS]:
        lines.append(f"\n## {trial}\n")
        lines.append("| controller | " + " | ".join(METRICS) + " |")
        lines.append("|---|" + "---|" * len(METRICS))
        for ctrl, per in table[trial].items():
            lines.append(f"| {ctrl} | " + " | ".join(_mean_std(per[m]) for m in METRICS) + " |")
            paper = PAPER_FIGURES.get((trial, ctrl))
            if paper:
                lines.append(
                    f"| {ctrl} (paper) | "
                    + " | ".join(f"{paper[m]:g}" if m in paper else "" for m in METRICS)
                    + " |"
                )
        for p in plots.get(trial, []):
            lines.append(f"\n![{trial}]({p})")
    if notes:
        lines.append("\n## Where we differ from the paper, and why\n")
        lines.extend(f"- {n}" for n in notes)
    path = out / "report.md"
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path


def _means(results: list[dict[str, Any]]) -> Callable[[str, str, str], float | None]:
    table = summarize(results)

    def mean(trial: str, ctrl: str, metric: str) -> float | None:
        vals = [v for v in table.get(trial, {}).get(ctrl, {}).get(metric, []) if v is not None]
        return statistics.fmean(vals) if vals else None

    return mean


def _suffixes(results: list[dict[str, Any]]) -> list[str]:
    """Variant suffixes ("", "+paper", ...) of the Tube-MPC rows, in order of appearance."""
    out: list[str] = []
    for r in results:
        c = str(r["controller"])
        if c == "tube-mpc" or c.startswith("tube-mpc+"):
            suffix = c[len("tube-mpc") :]
            if suffix not in out:
                out.append(suffix)
    return out


def comparison_notes(results: list[dict[str, Any]]) -> list[str]:
    """Honest statements about the paper's claims, computed from the results: per variant,
    Tube-MPC vs MPC on the circle and fan trials and the circle RMSE vs the paper's 0.072 m;
    then every figure more than 25 % away from the paper's."""
    mean = _means(results)
    notes: list[str] = []
    for suffix in _suffixes(results):
        for trial in ("circle", "fan"):
            t, m = mean(trial, "tube-mpc" + suffix, "rmse_m"), mean(trial, "mpc" + suffix, "rmse_m")
            if t is not None and m is not None:
                verdict = "lower" if t < m else "NOT lower"
                notes.append(
                    f"{trial}: Tube-MPC{suffix} RMSE {t:.4f} m is {verdict} than MPC{suffix}'s "
                    f"{m:.4f} m (paper: Tube-MPC better)."
                )
        t = mean("circle", "tube-mpc" + suffix, "rmse_m")
        if t is not None:
            meets = "meets" if t <= PAPER_CIRCLE_TUBE_RMSE_M else "does NOT meet"
            notes.append(
                f"circle: Tube-MPC{suffix} RMSE {t:.4f} m {meets} the paper's "
                f"{PAPER_CIRCLE_TUBE_RMSE_M} m."
            )
    for key, fig in PAPER_FIGURES.items():
        trial, ctrl = key
        for suffix in ("", "+paper"):
            for metric, paper_v in fig.items():
                ours = mean(trial, ctrl + suffix, metric)
                if ours is None:
                    continue
                rel = (ours - paper_v) / paper_v
                if abs(rel) > 0.25:
                    notes.append(
                        f"{trial}/{ctrl}{suffix}/{metric}: ours {ours:.4g} vs paper {paper_v:g} "
                        f"({100 * rel:+.0f} %)."
                    )
    return notes


def explanation_notes(
    results: list[dict[str, Any]], controllers: ControllersConfig, k_p_per_s2: float | None
) -> list[str]:
    """Why the figures differ from the paper's and between the forms, with the numbers taken
    from ``results`` (rows that were not run are left out of the reasoning, never guessed).

    ``controllers`` is the calibration's configuration (the unlabelled rows); ``k_p_per_s2``
    the position gain of the proportional ancillary law on x (for the offset sigma / K_p)."""
    mean = _means(results)
    base = variant_of(controllers)
    w = controllers.disturbance
    sigma_max = max(abs(w.sigma_lower_mps2[0]), abs(w.sigma_upper_mps2[0]))
    present = set(_suffixes(results))

    def label(ctrl: str, form: str) -> str | None:
        """The row holding ``ctrl`` in ``form`` (a variant name), if the campaign ran it."""
        if f"+{form}" in present:
            return f"{ctrl}+{form}"
        if base == form and "" in present:
            return ctrl
        return None

    def rmse(trial: str, ctrl: str, form: str) -> float | None:
        row = label(ctrl, form)
        return mean(trial, row, "rmse_m") if row is not None else None

    notes = [
        "Unlabelled mpc and tube-mpc rows use the calibration's configuration: "
        f"{config_form(controllers)}; "
        + (
            "that is the paper's form."
            if base == "paper"
            else "that is NOT the paper's form (the '+paper' rows are)."
        )
        + " Variant rows: "
        + "; ".join(f"'+{k}' = {v}" for k, v in VARIANTS.items() if f"+{k}" in present)
        + ("." if any(f"+{k}" in present for k in VARIANTS) else "none.")
    ]
    if base != "paper" and "" in present and "+paper" in present:
        moves = []
        for trial in ("circle", "fan"):
            t0, t1 = mean(trial, "tube-mpc+paper", "rmse_m"), mean(trial, "tube-mpc", "rmse_m")
            if t0 is not None and t1 is not None:
                moves.append(f"{trial} {t0:.4f} -> {t1:.4f} m")
        if moves:
            notes.append(
                "From the paper's form to the calibration's, Tube-MPC goes "
                + ", ".join(moves)
                + " (RMSE). Which change does what is shown by running the intermediate forms "
                "too (--variants paper,model-input,integral)."
            )
    paper_c, model_c = (
        rmse("circle", "tube-mpc", "paper"),
        rmse("circle", "tube-mpc", "model-input"),
    )
    if paper_c is not None and model_c is not None:
        notes.append(
            f"Cost on ||u||_R (the paper's): on the circle it costs Tube-MPC {paper_c - model_c:+.3f} "
            f"m of RMSE ({paper_c:.3f} m, vs {model_c:.3f} m with the cost on u - u_ref). "
            "Penalizing the whole acceleration makes the optimum trade tracking for smaller "
            "inputs, so the plan lags a moving reference even without any disturbance."
        )
    integ_c, integ_f = rmse("circle", "tube-mpc", "integral"), rmse("fan", "tube-mpc", "integral")
    model_f = rmse("fan", "tube-mpc", "model-input")
    bias = (
        "The paper's sigma = 0.5 sin(0.1 t) + U(0, 0.1) has a 63 s period: over a 20-35 s trial "
        f"it is a slowly varying bias of up to {sigma_max:.2g} m/s^2 on every axis, which a "
        "proportional law leaves as an offset of about sigma / K_p"
        + (
            f" (K_p = {k_p_per_s2:.2f} 1/s^2 on x: up to {sigma_max / k_p_per_s2:.3f} m)"
            if k_p_per_s2
            else ""
        )
        + "."
    )
    if model_c is not None and integ_c is not None:
        bias += (
            f" Integral action in the ancillary law removes it: circle {model_c:.3f} -> "
            f"{integ_c:.3f} m"
            + (f", fan {model_f:.3f} -> {integ_f:.3f} m" if model_f is not None and integ_f else "")
            + " (Tube-MPC, cost on u - u_ref, proportional -> integral)."
        )
    notes.append(bias)
    lqr_f = mean("fan", "lqr", "rmse_m")
    for form in ("paper", "model-input"):
        t_f, m_f = rmse("fan", "tube-mpc", form), rmse("fan", "mpc", form)
        if t_f is not None and lqr_f is not None and abs(t_f - lqr_f) <= 0.01 * lqr_f:
            notes.append(
                f"Tube-MPC vs MPC, proportional ancillary law ('{form}' form): on the fan trial "
                f"Tube-MPC's RMSE equals LQR's ({t_f:.4f} vs {lqr_f:.4f} m): once the nominal "
                "plan sits on a still reference, u = u_bar - K (x - x_bar) is the LQR law of "
                "the same Q and R. Its lead over MPC there"
                + (f" ({m_f:.4f} m)" if m_f is not None else "")
                + " is that stiffer feedback about the plan, not the tube."
            )
            break
    m_integ_c = rmse("circle", "mpc", "integral")
    if integ_c is not None and m_integ_c is not None:
        of_t, of_m = rmse("circle", "tube-mpc", "offset-free"), rmse("circle", "mpc", "offset-free")
        notes.append(
            "Tube-MPC vs MPC, integral ancillary law: the MPC baseline is the same cost, horizon "
            "and solver without a tube, so it has no ancillary law and no integral action; "
            f"that, not the tube, is most of the gap on the circle ({integ_c:.4f} vs "
            f"{m_integ_c:.4f} m)."
            + (
                f" With a disturbance estimate instead (offset-free rows) MPC reaches {of_m:.4f} m "
                f"and Tube-MPC {of_t:.4f} m."
                if of_t is not None and of_m is not None
                else ""
            )
        )
    best = [
        (f"{trial} {ctrl}", v)
        for trial, paper_v in (("circle", PAPER_CIRCLE_TUBE_RMSE_M), ("fan", 0.0659))
        for ctrl in ["tube-mpc" + x for x in sorted(present)]
        if (v := mean(trial, ctrl, "rmse_m")) is not None and v < 0.5 * paper_v
    ]
    if best:
        notes.append(
            "Rows far below the paper's figures ("
            + ", ".join(f"{k} {v:.4f} m" for k, v in best)
            + ") are not evidence of a better controller than the paper's: the fast sim's "
            "vehicle is close to the design model (the paper's rigid body and linear drag, a thrust "
            "lag, a PX4-like attitude loop, sub-millimetre mocap noise; no battery sag, rotor or "
            "airframe aerodynamics), while the paper's figures "
            "come from its own simulator and real flights, whose details it does not give."
        )
    fan_out = [
        (str(r["controller"]), float(r["tube_outside_pct"]))
        for r in results
        if r["trial"] == "fan" and "tube_outside_pct" in r
    ]
    if fan_out:
        per: dict[str, list[float]] = {}
        for ctrl, v in fan_out:
            per.setdefault(ctrl, []).append(v)
        shares = ", ".join(f"{c} {statistics.fmean(v):.0f} %" for c, v in per.items())
        holds = sum(float(r.get("integrator_holds", 0.0)) for r in results)
        notes.append(
            "The fan's force (with gusts) comes on top of sigma and is outside W, so the tube's guarantee does not cover the fan trial: the error left S's "
            f"bounding box on a share of the fan ticks ({shares}). Integrator holds (anti-windup:"
            f" an input saturated and that axis stopped integrating) over the whole campaign: "
            f"{holds:.0f}."
        )
    if any(str(r["controller"]) == PX4_CONTROLLER for r in results):
        px4_c = mean("circle", PX4_CONTROLLER, "rmse_m")
        notes.append(
            "px4 rows: PX4 v1.15's own position control (its MPC_* defaults, MPC_THR_HOVER the "
            "airframe's hover throttle, not tuned for either airframe) at 50 Hz on an EKF2-like "
            "estimate of the forwarded mocap (EKF2_EVP_NOISE 0.01 m), fed every tick with the "
            "reference's position, velocity and acceleration as the live service sends them. "
            "Its cascade has no drag model: on a moving reference the drag is left to the "
            "velocity loop's slow integral (MPC_XY_VEL_I_ACC 0.4), so it trails"
            + (f" (circle {px4_c:.3f} m)" if px4_c is not None else "")
            + "."
        )
    notes.extend(WHY_NOTES)
    return notes


WHY_NOTES = [
    "The disturbance is exactly the paper's sigma, on x, y and z, in every row (the fan trial "
    "adds the fan); no gain was tuned toward a published number: Q = diag(3, 1), R = 0.1, "
    "Np = 10, Nc = 5 are the paper's, the integral form's weight follows the rule q_z = Q_pp "
    "(s^-2) fixed before any campaign, and the forms are reported side by side.",
]
"""Statements that hold for every configuration (the computed ones come first)."""


def specs_for(
    missions_dir: Path,
    trials: list[str],
    controllers: list[str],
    seeds: int,
    attitude: str,
    calibration: str | None,
    out: Path,
    with_offset_free: bool = False,
    variants: tuple[str, ...] = (),
) -> list[RunSpec]:
    """Every (trial, controller, seed) run, with identical seeds across controllers; MPC and
    Tube-MPC also run in each of ``variants`` (``with_offset_free`` adds "offset-free")."""
    names = list(variants) + (["offset-free"] if with_offset_free else [])
    names = [v for i, v in enumerate(names) if v not in names[:i]]
    for v in names:
        if v not in VARIANTS:
            raise ValueError(f"unknown variant {v!r} (allowed: {', '.join(VARIANTS)})")
    runs = out / "runs"
    runs.mkdir(parents=True, exist_ok=True)
    specs = []
    for trial in trials:
        path = missions_dir / f"{trial}.toml"
        load_mission(path)  # fail before starting any worker if a file is bad
        for ctrl in controllers:
            for variant in ["", *(names if ctrl in TUBE_CONTROLLERS else [])]:
                tag = variant_label(ctrl, variant)
                for seed in range(seeds):
                    specs.append(
                        RunSpec(
                            str(path),
                            ctrl,
                            seed,
                            attitude,
                            calibration,
                            str(runs / f"{trial}-{tag}-s{seed}.mcap"),
                            variant,
                        )
                    )
    return specs


def campaign_wall_clock(specs: list[RunSpec], jobs: int) -> tuple[list[dict[str, Any]], float]:
    """Run and time (for bench)."""
    t0 = time.perf_counter()
    res = run_campaign(specs, jobs)
    return res, time.perf_counter() - t0


def load_calibration_for(calibration: str | None, variants: tuple[str, ...] = ()) -> None:
    """Validate the calibration directory, and that it can take each variant, before forking
    workers (a bad file or an impossible variant fails here, in one line)."""
    cal = load_calibration(calibration)
    for v in variants:
        variant_config(cal.controllers, v)
