"""The robustness campaign's summary, Markdown report and PNG plots (from its rows).

Statistics per (airframe, trial, controller) over the mismatch draws (the nominal run is shown
beside them, never counted in them). A failed run (diverged, or an error raised) has no RMSE to
speak of: it enters the percentiles as +inf, so a controller that fails in more than 5 % of the
draws has an infinite p95, and the failures are counted in their own columns.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from groundstation.sim.mismatch import FACTORS

SUMMARY_KEYS = (
    "airframe",
    "trial",
    "controller",
    "draws",
    "nominal_rmse_m",
    "rmse_median_m",
    "rmse_p95_m",
    "max_error_m",
    "constraint_violation_runs",
    "tube_exit_pct_median",
    "fallback_runs",
    "diverged_runs",
    "crashed_runs",
    "geofence_runs",
    "error_runs",
    "wall_time_mean_s",
    "cpu_time_mean_s",
)
"""Fields of a summary record (``--json``)."""


def _failed(r: dict[str, Any]) -> bool:
    return bool(r["diverged"]) or bool(r["error"])


def _rmse(r: dict[str, Any]) -> float:
    return math.inf if _failed(r) else float(r["rmse_m"])


def _groups(rows: list[dict[str, Any]]) -> dict[tuple[str, str, str], list[dict[str, Any]]]:
    out: dict[tuple[str, str, str], list[dict[str, Any]]] = {}
    for r in rows:
        out.setdefault((r["airframe"], r["trial"], r["controller"]), []).append(r)
    return out


def summarize(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """One record per (airframe, trial, controller), in order of appearance."""
    out = []
    for (airframe, trial, ctrl), group in _groups(rows).items():
        draws = [r for r in group if r["draw"] != "nominal"]
        nominal = [r for r in group if r["draw"] == "nominal"]
        rmse = np.array([_rmse(r) for r in draws]) if draws else np.array([math.nan])
        viol = [r["constraint_violation_ticks"] for r in draws]
        tube = [r["tube_exit_pct"] for r in draws if r["tube_exit_pct"] is not None]
        out.append(
            {
                "airframe": airframe,
                "trial": trial,
                "controller": ctrl,
                "draws": len(draws),
                "nominal_rmse_m": _rmse(nominal[0]) if nominal else None,
                "rmse_median_m": float(np.percentile(rmse, 50, method="inverted_cdf")),
                "rmse_p95_m": float(np.percentile(rmse, 95, method="inverted_cdf")),
                "max_error_m": max((float(r["max_error_m"]) for r in draws), default=None),
                "constraint_violation_runs": None
                if any(v is None for v in viol) or not viol
                else sum(1 for v in viol if v),
                "tube_exit_pct_median": float(np.median(tube)) if tube else None,
                "fallback_runs": sum(1 for r in draws if r["fallbacks"]),
                "diverged_runs": sum(1 for r in draws if r["diverged"]),
                "crashed_runs": sum(1 for r in draws if r["crashed"]),
                "geofence_runs": sum(1 for r in draws if r["geofence_ticks"]),
                "error_runs": sum(1 for r in draws if r["error"]),
                "wall_time_mean_s": float(np.mean([r["wall_time_s"] for r in group])),
                "cpu_time_mean_s": float(np.mean([r["cpu_time_s"] for r in group])),
            }
        )
    return out


def _fmt(v: float | int | None, digits: int = 4) -> str:
    if v is None:
        return "n/a"
    if isinstance(v, int):
        return str(v)
    return "inf" if math.isinf(v) else f"{v:.{digits}f}"


def _spearman(x: list[float], y: list[float]) -> float | None:
    """Rank correlation (ties broken by order; enough to say which factor matters)."""
    if len(x) < 3 or len(set(x)) < 2:
        return None
    rx = np.argsort(np.argsort(x)).astype(float)
    ry = np.argsort(np.argsort(y)).astype(float)
    c = np.corrcoef(rx, ry)[0, 1]
    return None if not math.isfinite(float(c)) else float(c)


def factor_correlations(rows: list[dict[str, Any]]) -> dict[tuple[str, str, str], dict[str, float]]:
    """(airframe, trial, controller) -> factor -> Spearman correlation of RMSE with it."""
    out: dict[tuple[str, str, str], dict[str, float]] = {}
    for key, group in _groups(rows).items():
        draws = [r for r in group if r["draw"] != "nominal"]
        y = [min(_rmse(r), 1e9) for r in draws]
        per: dict[str, float] = {}
        for f in FACTORS:
            rho = _spearman([float(r[f"mm_{f}"]) for r in draws], y)
            if rho is not None:
                per[f] = rho
        out[key] = per
    return out


def notes(summary: list[dict[str, Any]], rows: list[dict[str, Any]]) -> list[str]:
    """Statements computed from the results: where Tube-MPC's promise (best under mismatch) is
    not met and which factor drives each controller's error; failures."""
    out: list[str] = []
    by = {(s["airframe"], s["trial"], s["controller"]): s for s in summary}
    corr = factor_correlations(rows)
    for (airframe, trial, ctrl), s in by.items():
        if ctrl != "tube-mpc":
            continue
        best_med = min(
            (x for x in summary if x["airframe"] == airframe and x["trial"] == trial),
            key=lambda x: x["rmse_median_m"],
        )
        best_p95 = min(
            (x for x in summary if x["airframe"] == airframe and x["trial"] == trial),
            key=lambda x: x["rmse_p95_m"],
        )
        for other in ("tube-mpc+offset-free", "mpc+offset-free", "mpc", "pid"):
            o = by.get((airframe, trial, other))
            if o is None:
                continue
            if s["rmse_p95_m"] > o["rmse_p95_m"]:
                out.append(
                    f"{airframe}/{trial}: goal NOT met: Tube-MPC's RMSE p95 "
                    f"{_fmt(s['rmse_p95_m'])} m is worse than {other}'s {_fmt(o['rmse_p95_m'])} m "
                    f"(median {_fmt(s['rmse_median_m'])} vs {_fmt(o['rmse_median_m'])} m)."
                )
        out.append(
            f"{airframe}/{trial}: lowest median RMSE {best_med['controller']} "
            f"({_fmt(best_med['rmse_median_m'])} m), lowest p95 {best_p95['controller']} "
            f"({_fmt(best_p95['rmse_p95_m'])} m); Tube-MPC's error left the tube's box on a median "
            f"{_fmt(s['tube_exit_pct_median'], 0)} % of the ticks."
        )
    for key, per in corr.items():
        if not per or key[2] not in ("tube-mpc", "mpc+offset-free", "pid", "lqr"):
            continue
        f, rho = max(per.items(), key=lambda kv: abs(kv[1]))
        if abs(rho) >= 0.5:
            out.append(
                f"{key[0]}/{key[1]}/{key[2]}: RMSE follows {f} most (rank correlation {rho:+.2f})."
            )
    failed = [s for s in summary if s["diverged_runs"] or s["error_runs"] or s["crashed_runs"]]
    for s in failed:
        out.append(
            f"{s['airframe']}/{s['trial']}/{s['controller']}: {s['diverged_runs']} diverged, "
            f"{s['crashed_runs']} crashed, {s['error_runs']} raised, of {s['draws']} draws."
        )
    return out


WHY_NOTES = [
    "Why Tube-MPC need not win here: its tube is sized for the additive disturbance set W of "
    "disturbance.toml on the nominal model. A mass or thrust-curve error is a state- and "
    "input-dependent disturbance: a 30 % heavier vehicle fed the nominal hover thrust falls "
    "short by 0.3 g / 1.3 = 2.3 m/s^2 on z, far outside W, so the tube's guarantee does not "
    "hold, and the tube-exit column says how often the error left it. What rejects such a bias is integral action or a "
    "disturbance estimate (PID's integrator, Tube-MPC's integral ancillary law, the offset-free "
    "rows), not the tube.",
    "Nothing was tuned for this campaign: every controller keeps the calibration's gains and "
    "the campaign's variants; the draws, seeds and ranges are in the CSV.",
    "Constraint violations are n/a where the trial defines no state constraint (no keep-out "
    "wall: the MPCs' position constraint is then the geofence, whose exits are the geofence "
    "column).",
]
"""Statements that hold for every run of the campaign."""


def write_report(
    rows: list[dict[str, Any]],
    summary: list[dict[str, Any]],
    out: Path,
    header: str,
    plots: dict[tuple[str, str], list[str]],
) -> Path:
    """``report.md``; returns its path."""
    lines = [f"# Robustness under model mismatch\n\n{header}\n"]
    cols = (
        "controller | nominal RMSE | RMSE median | RMSE p95 | max error | constraint viol. runs | "
        "tube exits (median % ticks) | fallback runs | diverged | crashed | geofence runs | raised "
        "| wall s/run | CPU s/run"
    )
    keys = sorted({(s["airframe"], s["trial"]) for s in summary}, key=lambda k: (k[0], k[1]))
    for airframe, trial in keys:
        lines.append(f"\n## {airframe} / {trial}\n")
        lines.append(f"| {cols} |")
        lines.append("|---" * (cols.count("|") + 1) + "|")
        for s in summary:
            if (s["airframe"], s["trial"]) != (airframe, trial):
                continue
            cells = [
                s["controller"],
                _fmt(s["nominal_rmse_m"]),
                _fmt(s["rmse_median_m"]),
                _fmt(s["rmse_p95_m"]),
                _fmt(s["max_error_m"], 3),
                _fmt(s["constraint_violation_runs"]),
                _fmt(s["tube_exit_pct_median"], 0),
                _fmt(s["fallback_runs"]),
                _fmt(s["diverged_runs"]),
                _fmt(s["crashed_runs"]),
                _fmt(s["geofence_runs"]),
                _fmt(s["error_runs"]),
                _fmt(s["wall_time_mean_s"], 2),
                _fmt(s["cpu_time_mean_s"], 2),
            ]
            lines.append("| " + " | ".join(cells) + " |")
        for p in plots.get((airframe, trial), []):
            lines.append(f"\n![{airframe} {trial}]({p})")
    lines.append("\n## What the figures say, and why\n")
    lines.extend(f"- {n}" for n in notes(summary, rows) + WHY_NOTES)
    path = out / "report.md"
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path


def write_plots(rows: list[dict[str, Any]], out: Path) -> dict[tuple[str, str], list[str]]:
    """Per (airframe, trial): the RMSE distribution per controller and RMSE vs each factor;
    returns the PNG paths relative to ``out``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    plots: dict[tuple[str, str], list[str]] = {}
    by_case: dict[tuple[str, str], dict[str, list[dict[str, Any]]]] = {}
    for r in rows:
        if r["draw"] != "nominal":
            case = by_case.setdefault((r["airframe"], r["trial"]), {})
            case.setdefault(r["controller"], []).append(r)
    (out / "plots").mkdir(parents=True, exist_ok=True)
    for (airframe, trial), per in by_case.items():
        names = list(per)
        data = [[r["rmse_m"] for r in per[c] if not _failed(r)] or [math.nan] for c in names]
        fig, ax = plt.subplots(figsize=(1.3 * len(names) + 2.5, 4.2))
        ax.boxplot(data, whis=(5, 95), showfliers=True)
        ax.set_xticks(range(1, len(names) + 1), names, rotation=25, ha="right", fontsize=8)
        ax.set_yscale("log")
        ax.set_ylabel("RMSE [m] (log)")
        ax.set_title(f"{airframe} / {trial}: RMSE over the draws (whiskers p5-p95)")
        fig.tight_layout()
        dist = out / "plots" / f"{airframe}-{trial}-rmse.png"
        fig.savefig(dist, dpi=90)
        plt.close(fig)
        fig, axes = plt.subplots(2, 4, figsize=(16, 7), sharey=True)
        for ax, f in zip(axes.flat, FACTORS, strict=True):
            for c in names:
                ok = [r for r in per[c] if not _failed(r)]
                ax.scatter([r[f"mm_{f}"] for r in ok], [r["rmse_m"] for r in ok], s=8, label=c)
            ax.set_xlabel(f)
            ax.set_yscale("log")
        axes[0, 0].set_ylabel("RMSE [m] (log)")
        axes[1, 0].set_ylabel("RMSE [m] (log)")
        axes[0, 0].legend(fontsize=7, loc="best")
        fig.suptitle(f"{airframe} / {trial}: RMSE vs each mismatch factor")
        fig.tight_layout()
        vs = out / "plots" / f"{airframe}-{trial}-factors.png"
        fig.savefig(vs, dpi=80)
        plt.close(fig)
        plots[(airframe, trial)] = [str(dist.relative_to(out)), str(vs.relative_to(out))]
    return plots
