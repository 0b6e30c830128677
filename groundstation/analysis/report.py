"""Paper-style report of many logs: Markdown + self-contained HTML + PNG figures + JSON.

``write_report(logs, out_dir)`` reads each log once, cuts it into trials (``segment.py``),
computes each trial's metrics with the ``analyze`` definitions (a log holding one trial gives
exactly its ``analyze --json`` record; a log holding several gives one record per trial), and
groups trials by mission, then by controller and source (the run metadata's ``driver``: sim,
mock, live), so logs of one mission from different sources sit side by side. Each trial is
judged against the mission and named by the controller in force at its start: a live log's
``selection`` events change both between trials (its metadata names only the first).

Per mission: one table, controller x source rows, metric columns, "mean ± std (n)" over the
complete trials (sample standard deviation, ddof = 1; aborted and truncated trials are listed
but left out of the means); then figures drawn from one representative run (lowest seed) per
controller and source: 3D and top-down trajectory vs reference, per-axis error vs time with the
tube bounds (Tube-MPC: the band (nominal - reference) ± tube half-width), attitude and thrust
setpoints with their limits, solver time and QP iterations, mocap rate and latency with the
control-step latency, and the disturbance where a log carries one.

Outputs in ``out_dir``: ``report.md`` (figures as ``figures/*.png``), ``report.html`` (figures
embedded as base64, no external file), ``report.json`` (every trial's record and the table
numbers, unrounded). matplotlib is used through its object API on the Agg canvas, chosen inside
the drawing function, so importing this module touches no backend.
"""

from __future__ import annotations

import base64
import html
import io
import json
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from groundstation.analysis.arrays import LogArrays, load_log, read_records
from groundstation.analysis.segment import (
    MissionSpan,
    TrialSegment,
    analyzed_trial,
    mission_of_log,
    position_topic,
    segment_log,
    spans_of_log,
    trial_metrics,
)
from groundstation.core.missions import Mission
from groundstation.errors import LogError

CONTROLLER_ORDER = ("tube-mpc", "mpc", "lqr", "pid", "px4")
SOURCE_ORDER = ("sim", "mock", "live")

METRIC_COLUMNS: tuple[tuple[str, str, str], ...] = (
    ("rmse_m", "RMSE", "m"),
    ("rmse_axis_m.x", "RMSE x", "m"),
    ("rmse_axis_m.y", "RMSE y", "m"),
    ("rmse_axis_m.z", "RMSE z", "m"),
    ("max_error_m", "max error", "m"),
    ("rise_time_s", "rise time", "s"),
    ("overshoot_pct", "overshoot", "%"),
    ("settling_time_s", "settling", "s"),
)
"""(key in the analyze record, column title, unit); step figures only for step-like trials."""
STEP_KEYS = ("rise_time_s", "overshoot_pct", "settling_time_s")
_MAX_PLOT_POINTS = 2500


@dataclass(frozen=True)
class TrialResult:
    """One trial of one log and its metrics."""

    log: Path
    """The log."""
    segment: TrialSegment
    """Where the trial sits in the log."""
    trials_in_log: int
    """How many trials the log holds."""
    record: dict[str, Any]
    """Its ``analyze --json`` record (the whole log's when the log holds one trial and no
    selection)."""
    mission_def: Mission
    """The mission it was flown and is judged against (the one in force at its start)."""

    @property
    def mission(self) -> str:
        """Mission name."""
        return str(self.record["mission"])

    @property
    def controller(self) -> str:
        """Controller name."""
        return str(self.record["controller"])

    @property
    def source(self) -> str:
        """The run metadata's driver (sim, mock, live, ...)."""
        return str(self.record["driver"]) or "unknown"

    def value(self, key: str) -> float | None:
        """A metric by dotted key (None where it does not apply)."""
        v: Any = self.record
        for part in key.split("."):
            v = v.get(part) if isinstance(v, dict) else None
        return None if v is None else float(v)


@dataclass
class LoadedLog:
    """A log with its mission, trials and results."""

    arrays: LogArrays
    """The data."""
    mission: Mission
    """Its metadata's mission (the first in force; each trial has its own: ``mission_def``)."""
    trials: list[TrialResult]
    """Its trials."""
    spans: tuple[MissionSpan, ...]
    """The missions and controllers in force over it (one span: no selection)."""

    @property
    def selections(self) -> int:
        """How many times the mission or controller was changed in the log."""
        return len(self.spans) - 1

    def analyze_record(self) -> dict[str, Any]:
        """Its ``analyze --json`` record (the same rule, :func:`analyzed_trial`, and numbers)."""
        mission, segment = analyzed_trial(self.spans, [t.segment for t in self.trials])
        if segment is not None:
            return next(t.record for t in self.trials if t.segment is segment)
        if len(self.trials) == 1:
            return self.trials[0].record
        return trial_metrics(self.arrays, mission, None).as_json()


@dataclass(frozen=True)
class Stat:
    """Mean and sample standard deviation of one metric over the complete trials of a row."""

    mean: float | None
    """Mean (None if no trial has the figure)."""
    std: float | None
    """Sample standard deviation, ddof = 1 (None for fewer than two values)."""
    n: int
    """Number of values."""
    of: int
    """Number of complete trials in the row."""


@dataclass(frozen=True)
class Row:
    """One controller x source row of a mission's table."""

    controller: str
    """Controller."""
    source: str
    """Source (driver)."""
    stats: dict[str, Stat]
    """Per metric key."""
    complete: int
    """Complete trials."""
    excluded: int
    """Aborted or truncated trials (listed, not averaged)."""


@dataclass(frozen=True)
class Report:
    """What :func:`write_report` wrote."""

    markdown: Path
    """report.md."""
    html: Path
    """report.html."""
    json: Path
    """report.json."""
    figures: tuple[Path, ...]
    """PNG files."""
    trials: tuple[TrialResult, ...]
    """Every trial."""
    tables: dict[str, list[Row]]
    """Rows per mission."""
    notes: tuple[str, ...]
    """Lines about truncated or aborted trials."""
    logs: tuple[LoadedLog, ...]
    """The logs read, in the order given."""


def load_trials(path: str | Path, missions: dict[str, Mission] | None = None) -> LoadedLog:
    """Read one log and compute its trials' metrics (LogError on a bad log).

    ``missions`` caches parsed missions by their text across logs (a campaign's logs share a
    few missions, and validating one samples its whole reference).
    """
    arrays = load_log(path)
    text = arrays.metadata.get("mission", {}).get("text")
    cached = missions.get(text) if missions is not None and text is not None else None
    mission = cached if cached is not None else mission_of_log(arrays)
    if missions is not None and text is not None:
        missions[text] = mission
    spans = tuple(spans_of_log(arrays, mission, missions))
    segments = segment_log(arrays, spans=spans)
    if not segments:
        raise LogError(
            f"{arrays.path}: no trial in the log (no trial_start event and no reference)"
        )
    # One trial and one mission: exactly what `analyze` computes for the log; else one window
    # each (with selections, the reference around a trial may be another mission's).
    whole = len(segments) == 1 and len(spans) == 1
    results: list[TrialResult] = []
    for seg in segments:
        m = seg.mission if seg.mission is not None else mission
        lm = trial_metrics(arrays, m, None if whole else seg)
        results.append(TrialResult(arrays.path, seg, len(segments), lm.as_json(), m))
    return LoadedLog(arrays=arrays, mission=mission, trials=results, spans=spans)


def _order(values: Sequence[str], preferred: Sequence[str]) -> list[str]:
    rank = {v: i for i, v in enumerate(preferred)}
    return sorted(set(values), key=lambda v: (rank.get(v, len(rank)), v))


def _stat(values: list[float], of: int) -> Stat:
    if not values:
        return Stat(None, None, 0, of)
    a = np.array(values, dtype=float)
    return Stat(
        mean=float(np.mean(a)),
        std=float(np.std(a, ddof=1)) if a.size > 1 else None,
        n=int(a.size),
        of=of,
    )


def summarize(trials: Sequence[TrialResult]) -> dict[str, list[Row]]:
    """Rows per mission: controller x source, mean ± std over complete trials."""
    out: dict[str, list[Row]] = {}
    for mission in sorted({t.mission for t in trials}):
        mt = [t for t in trials if t.mission == mission]
        rows: list[Row] = []
        for ctrl in _order([t.controller for t in mt], CONTROLLER_ORDER):
            for src in _order([t.source for t in mt if t.controller == ctrl], SOURCE_ORDER):
                group = [t for t in mt if t.controller == ctrl and t.source == src]
                done = [t for t in group if t.segment.status == "complete"]
                stats = {}
                for key, _, _ in METRIC_COLUMNS:
                    vals = [v for t in done if (v := t.value(key)) is not None]
                    stats[key] = _stat(vals, len(done))
                rows.append(Row(ctrl, src, stats, len(done), len(group) - len(done)))
        out[mission] = rows
    return out


def fmt(v: float | None) -> str:
    """A number as the report prints it (4 significant digits; "n/a" for None)."""
    return "n/a" if v is None else f"{v:.4g}"


def fmt_stat(s: Stat) -> str:
    """ "mean ± std" with the count where some trials lack the figure."""
    if s.mean is None:
        return "n/a"
    text = fmt(s.mean) if s.std is None else f"{fmt(s.mean)} ± {fmt(s.std)}"
    return text if s.n == s.of else f"{text} (n={s.n})"


def _columns(kind_step_like: bool) -> list[tuple[str, str, str]]:
    return [c for c in METRIC_COLUMNS if kind_step_like or c[0] not in STEP_KEYS]


def _notes(trials: Sequence[TrialResult], logs: Sequence[LoadedLog]) -> list[str]:
    notes: list[str] = []
    for lg in logs:
        a = lg.arrays
        if not a.complete:
            end = "no message" if a.end_t_s is None else f"t = {a.end_t_s:.3f} s"
            notes.append(
                f"{a.path}: the log ends at {end} without its closing summary (cut short, e.g. by a crash); "
                "its last trial is judged up to there."
            )
        if lg.selections:
            flown = ", ".join(
                f"{t.segment.index + 1}: {t.mission} with {t.controller}" for t in lg.trials
            )
            notes.append(
                f"{a.path}: the mission or controller was changed {lg.selections} time"
                f"{'s' if lg.selections > 1 else ''} on the ground; each trial is judged against "
                f"the mission in force at its start (trial {flown})."
            )
    for t in trials:
        if t.segment.status != "complete":
            w = t.record["window_s"]
            notes.append(
                f"{t.log} trial {t.segment.index + 1}: {t.segment.status} ({t.segment.reason}); "
                f"metrics cover mission time [{w[0]:.2f}, {w[1]:.2f}] s and are left out of the means."
            )
    return notes


# ---------------------------------------------------------------- figures


@dataclass(frozen=True)
class Figure:
    """One rendered figure."""

    name: str
    """File stem."""
    title: str
    """Caption."""
    png: bytes
    """PNG bytes."""


def _thin(n: int) -> slice:
    return slice(None, None, max(1, math.ceil(n / _MAX_PLOT_POINTS)))


@dataclass
class _Run:
    """The arrays of one representative trial, cut to its window."""

    label: str
    controller: str
    source: str
    arrays: LogArrays
    segment: TrialSegment
    multi: bool
    mission: Mission

    def window(self, t: npt.NDArray[np.float64]) -> npt.NDArray[np.bool_]:
        if not self.multi:
            return np.ones(t.shape, dtype=bool)
        return (t >= self.segment.start_t_s - 1e-9) & (t <= self.segment.end_t_s + 1e-9)

    def ref(
        self,
    ) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64], npt.NDArray[np.float64]]:
        r = self.arrays["/reference"]
        mt = r["mission_t_s"]
        sel = self.window(r["t_s"]) & (mt >= 0.0) & (mt <= self.mission.duration_s + 1e-9)
        return r["t_s"][sel], mt[sel], r["p_world_m"][sel]

    def pose(self) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
        p = self.arrays[position_topic(self.arrays)]
        t_ref, _, _ = self.ref()
        t = p["t_s"]
        sel = (t >= t_ref[0]) & (t <= t_ref[-1]) if t_ref.size else self.window(t)
        return t[sel], p["p_world_m"][sel]

    def mission_time(self, t: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
        t_ref, mt, _ = self.ref()
        return np.interp(t, t_ref, mt, left=np.nan, right=np.nan) if t_ref.size else t

    def channel(self, topic: str) -> Any:
        return self.arrays.get(topic)


def _euler_deg(
    q: npt.NDArray[np.float64],
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    w, x, y, z = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    roll = np.arctan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2.0 * (w * y - z * x), -1.0, 1.0))
    return np.degrees(roll), np.degrees(pitch)


def _vehicle_limits(arrays: LogArrays) -> dict[str, float]:
    try:
        v = json.loads(arrays.metadata.get("calibration", {}).get("vehicle", "{}"))
    except ValueError:
        return {}
    return {k: float(v[k]) for k in ("max_tilt_rad", "min_thrust_n", "max_thrust_n") if k in v}


def _render_figures(mission: Mission, runs: Sequence[_Run]) -> list[Figure]:
    """The figures of one mission (matplotlib's Agg canvas, set here, not at import)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure as MplFigure

    sources = _order([r.source for r in runs], SOURCE_ORDER)
    ctrls = _order([r.controller for r in runs], CONTROLLER_ORDER)
    colors = {c: f"C{i}" for i, c in enumerate(ctrls)}
    out: list[Figure] = []

    def save(fig: MplFigure, name: str, title: str) -> None:
        FigureCanvasAgg(fig)
        buf = io.BytesIO()
        fig.savefig(buf, format="png", dpi=85)
        out.append(Figure(f"{mission.name}_{name}", title, buf.getvalue()))

    width = 4.6 * len(sources) + 0.8

    def grid(rows: int, height: float, sharex: bool = True) -> tuple[MplFigure, Any]:
        # A fixed layout: constrained/tight layout would double the drawing time.
        fig = MplFigure(figsize=(width, height))
        axes = fig.subplots(rows, len(sources), squeeze=False, sharex=sharex)
        fig.subplots_adjust(
            left=0.8 / width,
            right=1.0 - 0.15 / width,
            bottom=0.5 / height,
            top=1.0 - 0.35 / height,
            wspace=0.25,
            hspace=0.12 if sharex else 0.3,
        )
        return fig, axes

    by_src = {s: [r for r in runs if r.source == s] for s in sources}

    # 3D trajectory.
    fig = MplFigure(figsize=(width, 4.4))
    fig.subplots_adjust(left=0.02, right=0.98, bottom=0.04, top=0.92, wspace=0.05)
    for j, s in enumerate(sources):
        ax = fig.add_subplot(1, len(sources), j + 1, projection="3d")
        drew_ref = False
        for r in by_src[s]:
            _, p = r.pose()
            k = _thin(len(p))
            ax.plot(
                p[k, 0], p[k, 1], p[k, 2], color=colors[r.controller], lw=1.0, label=r.controller
            )
            if not drew_ref:
                _, _, pr = r.ref()
                ax.plot(
                    pr[:, 0],
                    pr[:, 1],
                    pr[:, 2],
                    "k--",
                    marker="x",
                    markevery=[0],
                    lw=0.9,
                    label="reference (x: start)",
                    zorder=5,
                )
                drew_ref = True
        ax.set_title(f"{s}")
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        ax.set_zlabel("z [m]")
        ax.legend(fontsize=7, loc="upper left")
    save(fig, "trajectory_3d", f"{mission.name}: 3D trajectory vs reference (world ENU)")

    # Top-down.
    fig, axes = grid(1, 4.2, sharex=False)
    for j, s in enumerate(sources):
        ax = axes[0, j]
        for i, r in enumerate(by_src[s]):
            _, p = r.pose()
            k = _thin(len(p))
            ax.plot(p[k, 0], p[k, 1], color=colors[r.controller], lw=1.0, label=r.controller)
            if i == 0:
                _, _, pr = r.ref()
                ax.plot(
                    pr[:, 0],
                    pr[:, 1],
                    "k--",
                    marker="x",
                    markevery=[0],
                    lw=0.9,
                    label="reference (x: start)",
                    zorder=5,
                )
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_title(s)
        ax.set_xlabel("x (east) [m]")
        ax.set_ylabel("y (north) [m]")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    save(fig, "trajectory_top", f"{mission.name}: top-down trajectory vs reference")

    # Per-axis error with tube bounds.
    fig, axes = grid(3, 7.0)
    for j, s in enumerate(sources):
        for r in by_src[s]:
            t_ref, mt, pr = r.ref()
            tp, p = r.pose()
            if t_ref.size == 0 or tp.size < 2:
                continue
            pm = np.column_stack([np.interp(t_ref, tp, p[:, i]) for i in range(3)])
            e = pm - pr
            tube = r.channel("/control/tube")
            for i in range(3):
                ax = axes[i, j]
                ax.plot(mt, e[:, i], color=colors[r.controller], lw=0.9, label=r.controller)
                if tube is not None and len(tube) > 1:
                    tt = tube["t_s"]
                    c = np.interp(t_ref, tt, tube["center_world_m"][:, i]) - pr[:, i]
                    h = np.interp(t_ref, tt, tube["halfwidth_m"][:, i])
                    ax.fill_between(
                        mt,
                        c - h,
                        c + h,
                        color=colors[r.controller],
                        alpha=0.15,
                        lw=0,
                        label=f"{r.controller} tube",
                    )
        for i, axis in enumerate("xyz"):
            ax = axes[i, j]
            ax.axhline(0.0, color="k", lw=0.5)
            ax.set_ylabel(f"e_{axis} [m]")
            ax.grid(alpha=0.3)
        axes[0, j].set_title(s)
        axes[0, j].legend(fontsize=7)
        axes[2, j].set_xlabel("mission time [s]")
    save(fig, "error", f"{mission.name}: position error p - p_ref per axis, with the tube bounds")

    # Setpoints with limits.
    fig, axes = grid(3, 7.0)
    for j, s in enumerate(sources):
        lim: dict[str, float] = {}
        for r in by_src[s]:
            sp = r.channel("/control/setpoint")
            if sp is None or len(sp) == 0:
                continue
            lim = lim or _vehicle_limits(r.arrays)
            t = sp["t_s"]
            sel = r.window(t)
            mt = r.mission_time(t[sel])
            roll, pitch = _euler_deg(sp["q_world_body"][sel])
            axes[0, j].plot(mt, roll, color=colors[r.controller], lw=0.9, label=r.controller)
            axes[1, j].plot(mt, pitch, color=colors[r.controller], lw=0.9)
            axes[2, j].plot(mt, sp["thrust_n"][sel], color=colors[r.controller], lw=0.9)
        if "max_tilt_rad" in lim:
            for i in (0, 1):
                for sign in (-1, 1):
                    axes[i, j].axhline(
                        sign * math.degrees(lim["max_tilt_rad"]), color="r", ls=":", lw=0.9
                    )
        for key in ("min_thrust_n", "max_thrust_n"):
            if key in lim:
                axes[2, j].axhline(lim[key], color="r", ls=":", lw=0.9)
        axes[0, j].set_ylabel("roll sp [deg]")
        axes[1, j].set_ylabel("pitch sp [deg]")
        axes[2, j].set_ylabel("thrust sp [N]")
        axes[2, j].set_xlabel("mission time [s]")
        axes[0, j].set_title(f"{s} (limits dotted)")
        if axes[0, j].get_legend_handles_labels()[0]:
            # A log without setpoints (e.g. hand-made) draws no line to label.
            axes[0, j].legend(fontsize=7)
        for i in range(3):
            axes[i, j].grid(alpha=0.3)
    save(
        fig,
        "setpoints",
        f"{mission.name}: attitude and thrust setpoints with the tilt and thrust limits",
    )

    # Solver.
    fig, axes = grid(2, 5.0)
    for j, s in enumerate(sources):
        any_solver = False
        for r in by_src[s]:
            d = r.channel("/control/diagnostics")
            if d is None or "solve_time_s" not in d:
                continue
            t = d["t_s"]
            sel = r.window(t)
            st = np.asarray(d["solve_time_s"][sel], dtype=float)
            if np.all(np.isnan(st)):
                continue
            any_solver = True
            mt = r.mission_time(t[sel])
            axes[0, j].plot(mt, 1e3 * st, color=colors[r.controller], lw=0.8, label=r.controller)
            if "iterations" in d:
                axes[1, j].plot(
                    mt,
                    np.asarray(d["iterations"][sel], dtype=float),
                    color=colors[r.controller],
                    lw=0.8,
                )
        if not any_solver:
            axes[0, j].text(
                0.5,
                0.5,
                "no solver in these runs\n(controllers without a QP)",
                ha="center",
                va="center",
                transform=axes[0, j].transAxes,
            )
        else:
            axes[0, j].legend(fontsize=7)
        axes[0, j].set_ylabel("solve time [ms]")
        axes[1, j].set_ylabel("QP iterations")
        axes[1, j].set_xlabel("mission time [s]")
        axes[0, j].set_title(s)
        for i in range(2):
            axes[i, j].grid(alpha=0.3)
    save(fig, "solver", f"{mission.name}: solver time and QP iterations per control step")

    # Mocap rate and latency, control-step latency.
    fig, axes = grid(3, 7.0)
    for j, s in enumerate(sources):
        for r in by_src[s]:
            pose_ch = r.arrays[position_topic(r.arrays)]
            arrival = pose_ch.fields.get("arrival_t_s", pose_ch.log_t_s)
            sel = r.window(arrival)
            arr = arrival[sel]
            if arr.size > 1:
                # Whole 1 s bins only: a partial last bin would read as a rate drop.
                edges = np.arange(arr[0], arr[-1] + 1e-9, 1.0)
                if edges.size > 1:
                    counts, _ = np.histogram(arr, bins=edges)
                    centers = 0.5 * (edges[:-1] + edges[1:])
                    axes[0, j].step(
                        r.mission_time(centers),
                        counts,
                        where="mid",
                        color=colors[r.controller],
                        lw=0.9,
                        label=r.controller,
                    )
                lat = 1e3 * (arr - pose_ch["t_s"][sel])
                k = _thin(len(lat))
                axes[1, j].plot(
                    r.mission_time(arr[k]), lat[k], ".", ms=1.5, color=colors[r.controller]
                )
            d = r.channel("/control/diagnostics")
            if d is not None and "step_latency_s" in d:
                t = d["t_s"]
                sd = r.window(t)
                axes[2, j].plot(
                    r.mission_time(t[sd]),
                    1e3 * np.asarray(d["step_latency_s"][sd], dtype=float),
                    color=colors[r.controller],
                    lw=0.7,
                )
        top = axes[1, j].dataLim.y1 if axes[1, j].has_data() else 1.0
        axes[1, j].set_ylim(0.0, max(1.0, 1.25 * top))
        axes[1, j].ticklabel_format(axis="y", useOffset=False)
        axes[0, j].set_ylim(bottom=0.0)
        axes[0, j].set_ylabel("mocap rate [Hz]")
        axes[1, j].set_ylabel("mocap latency [ms]")
        axes[2, j].set_ylabel("control step [ms]")
        axes[2, j].set_xlabel("mission time [s]")
        axes[0, j].set_title(s)
        axes[0, j].legend(fontsize=7)
        for i in range(3):
            axes[i, j].grid(alpha=0.3)
    save(
        fig,
        "mocap",
        f"{mission.name}: mocap rate (1 s bins) and latency (arrival - stamp); control-step latency",
    )

    # Disturbance, where logged.
    dist_runs = [
        r
        for r in runs
        if (ts := r.channel("/vehicle/true_state")) is not None
        and "disturbance_accel_world_mps2" in ts
    ]
    if dist_runs:
        fig, axes = grid(3, 6.0)
        for r in dist_runs:
            j = sources.index(r.source)
            ts = r.arrays["/vehicle/true_state"]
            t = ts["t_s"]
            sel = r.window(t)
            d = ts["disturbance_accel_world_mps2"][sel]
            for i in range(3):
                axes[i, j].plot(
                    r.mission_time(t[sel]),
                    d[:, i],
                    color=colors[r.controller],
                    lw=0.8,
                    label=r.controller,
                )
        for j in range(len(sources)):
            for i, axis in enumerate("xyz"):
                axes[i, j].set_ylabel(f"sigma_{axis} [m/s^2]")
                axes[i, j].grid(alpha=0.3)
            axes[2, j].set_xlabel("mission time [s]")
        save(fig, "disturbance", f"{mission.name}: disturbance acceleration (as logged)")
    return out


# ---------------------------------------------------------------- documents


def _md_table(head: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(head) + " |", "|" + "|".join("---" for _ in head) + "|"]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines)


def _html_table(head: list[str], rows: list[list[str]]) -> str:
    th = "".join(f"<th>{html.escape(h)}</th>" for h in head)
    body = "".join(
        "<tr>" + "".join(f"<td>{html.escape(c)}</td>" for c in r) + "</tr>" for r in rows
    )
    return f"<table><thead><tr>{th}</tr></thead><tbody>{body}</tbody></table>"


def _summary_rows(
    rows: list[Row], cols: list[tuple[str, str, str]]
) -> tuple[list[str], list[list[str]]]:
    head = ["controller", "source", "trials"] + [f"{title} [{unit}]" for _, title, unit in cols]
    body = []
    for r in rows:
        n = f"{r.complete}" + (f" (+{r.excluded} excluded)" if r.excluded else "")
        body.append([r.controller, r.source, n] + [fmt_stat(r.stats[k]) for k, _, _ in cols])
    return head, body


def _trial_rows(
    trials: Sequence[TrialResult], cols: list[tuple[str, str, str]]
) -> tuple[list[str], list[list[str]]]:
    head = ["log", "trial", "controller", "source", "seed", "status", "window [s]"] + [
        f"{title} [{unit}]" for _, title, unit in cols
    ]
    body = []
    for t in trials:
        w = t.record["window_s"]
        body.append(
            [
                Path(str(t.record["log"])).name,
                f"{t.segment.index + 1}/{t.trials_in_log}",
                t.controller,
                t.source,
                str(t.record["seed"]),
                t.segment.status,
                f"{w[0]:.2f}-{w[1]:.2f}",
            ]
            + [fmt(t.value(k)) for k, _, _ in cols]
        )
    return head, body


_CSS = (
    "body{font-family:sans-serif;max-width:1400px;margin:2em auto;padding:0 1em;color:#222}"
    "table{border-collapse:collapse;margin:1em 0;font-size:13px}"
    "th,td{border:1px solid #bbb;padding:3px 7px;text-align:right}"
    "th{background:#eee}td:first-child,td:nth-child(2){text-align:left}"
    "img{max-width:100%;border:1px solid #ddd;margin:.5em 0}.note{color:#a33}"
    "figure{margin:1em 0}figcaption{font-size:13px;color:#555}"
)


def write_report(
    logs: Sequence[str | Path],
    out_dir: str | Path,
    *,
    figures: bool = True,
    progress: Callable[[str], None] | None = None,
) -> Report:
    """Write report.md, report.html, report.json and figures/*.png for ``logs`` into ``out_dir``."""
    loaded: list[LoadedLog] = []
    cache: dict[str, Mission] = {}
    skipped: list[str] = []
    for p in logs:
        if progress is not None:
            progress(str(p))
        try:
            loaded.append(load_trials(p, cache))
        except LogError as exc:
            # A log cut short before its trial is a crash to mention, not bad input.
            cut = _truncated_end(p)
            if cut is None:
                raise
            skipped.append(f"{exc}; the log ends at {cut} without its closing summary: left out.")
    if not loaded:
        raise LogError(skipped[0] if skipped else "no log to report on")
    trials = [t for lg in loaded for t in lg.trials]
    tables = summarize(trials)
    notes = skipped + _notes(trials, loaded)
    for name in sorted({t.mission_def.name for t in trials}):
        variants = {t.mission_def.text for t in trials if t.mission_def.name == name}
        if len(variants) > 1:
            durations = sorted(
                {t.mission_def.duration_s for t in trials if t.mission_def.name == name}
            )
            notes.append(
                f"mission {name!r} comes in {len(variants)} different definitions (durations "
                f"{', '.join(f'{d:g}' for d in durations)} s): grouped by name, each trial judged "
                "on its own."
            )
    out = Path(out_dir)
    fig_dir = out / "figures"
    fig_dir.mkdir(parents=True, exist_ok=True)

    rendered: dict[str, list[Figure]] = {}
    missions = {t.mission_def.name: t.mission_def for t in trials}
    if figures:
        for name, mission in missions.items():
            runs: list[_Run] = []
            seen: set[tuple[str, str]] = set()
            ranked = sorted(
                (t for t in trials if t.mission_def.name == name),
                key=lambda t: (
                    t.segment.status != "complete",
                    _seed_key(t),
                    str(t.log),
                    t.segment.index,
                ),
            )
            by_path = {lg.arrays.path: lg for lg in loaded}
            for t in ranked:
                key = (t.controller, t.source)
                if key in seen:
                    continue
                seen.add(key)
                lg = by_path[t.log]
                runs.append(
                    _Run(
                        f"{t.controller} ({t.source})",
                        t.controller,
                        t.source,
                        lg.arrays,
                        t.segment,
                        t.trials_in_log > 1 or lg.selections > 0,
                        t.mission_def,
                    )
                )
            rendered[name] = _render_figures(mission, runs)
    fig_paths: list[Path] = []
    for figs in rendered.values():
        for f in figs:
            path = fig_dir / f"{f.name}.png"
            path.write_bytes(f.png)
            fig_paths.append(path)

    stamp = datetime.now(UTC).strftime("%Y-%m-%d %H:%M UTC")
    md: list[str] = [
        "# Flight report",
        "",
        f"{len(trials)} trials from {len(loaded)} logs; generated {stamp} by `groundstation analyze --report`.",
        "",
        "Metrics (as `groundstation analyze`): error e = p_mocap - p_ref at each reference sample of the "
        "trial window (mission time 0 to the trial's duration); RMSE and max of |e|; for step-like trials "
        "rise time (10-90 %), overshoot and settling time (2 % band) of the first step. Tables give "
        "mean ± sample std (ddof = 1) over the complete trials of each controller and source; "
        "(n=k) where only k trials have the figure.",
        "",
    ]
    hp: list[str] = [
        f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>Flight report</title><style>{_CSS}</style></head><body>",
        "<h1>Flight report</h1>",
        f"<p>{len(trials)} trials from {len(loaded)} logs; generated {html.escape(stamp)} by <code>groundstation analyze --report</code>.</p>",
        "<p>" + html.escape(md[4].replace("`", "")) + "</p>",
    ]
    if notes:
        md += ["## Notes", ""] + [f"- {n}" for n in notes] + [""]
        hp += (
            ["<h2>Notes</h2><ul>"]
            + [f"<li class='note'>{html.escape(n)}</li>" for n in notes]
            + ["</ul>"]
        )
    for name in sorted(tables):
        mission = missions[name]
        cols = _columns(mission.step_like)
        sources = sorted({r.source for r in tables[name]})
        md += [f"## Mission `{name}` ({mission.kind}, {mission.duration_s:g} s)", ""]
        hp += [
            f"<h2>Mission <code>{html.escape(name)}</code> ({html.escape(mission.kind)}, {mission.duration_s:g} s)</h2>"
        ]
        if len(sources) > 1:
            line = f"Sources side by side: {', '.join(_order(sources, SOURCE_ORDER))}."
            md += [line, ""]
            hp += [f"<p>{html.escape(line)}</p>"]
        head, body = _summary_rows(tables[name], cols)
        md += [_md_table(head, body), ""]
        hp += [_html_table(head, body)]
        for f in rendered.get(name, []):
            md += [f"![{f.title}](figures/{f.name}.png)", "", f"*{f.title}*", ""]
            b64 = base64.b64encode(f.png).decode("ascii")
            hp += [
                f"<figure><img alt='{html.escape(f.title)}' src='data:image/png;base64,{b64}'>"
                f"<figcaption>{html.escape(f.title)}</figcaption></figure>"
            ]
    md += ["## Every trial", ""]
    hp += ["<h2>Every trial</h2>"]
    for name in sorted(tables):
        cols = _columns(missions[name].step_like)
        head, body = _trial_rows([t for t in trials if t.mission == name], cols)
        md += [f"### `{name}`", "", _md_table(head, body), ""]
        hp += [f"<h3>{html.escape(name)}</h3>", _html_table(head, body)]
    hp += ["</body></html>"]

    md_path, html_path, json_path = out / "report.md", out / "report.html", out / "report.json"
    md_path.write_text("\n".join(md) + "\n", encoding="utf-8")
    html_path.write_text("\n".join(hp) + "\n", encoding="utf-8")
    json_path.write_text(
        json.dumps(
            {
                "trials": [
                    {
                        **t.record,
                        "trial": t.segment.index,
                        "trials_in_log": t.trials_in_log,
                        "status": t.segment.status,
                        "segment_source": t.segment.source,
                        "segment_reason": t.segment.reason,
                        "start_t_s": t.segment.start_t_s,
                        "end_t_s_trial": t.segment.end_t_s,
                    }
                    for t in trials
                ],
                "tables": {
                    name: [
                        {
                            "controller": r.controller,
                            "source": r.source,
                            "complete": r.complete,
                            "excluded": r.excluded,
                            "stats": {
                                k: {"mean": s.mean, "std": s.std, "n": s.n}
                                for k, s in r.stats.items()
                            },
                        }
                        for r in rows
                    ]
                    for name, rows in tables.items()
                },
                "notes": notes,
            },
            indent=1,
        ),
        encoding="utf-8",
    )
    return Report(
        markdown=md_path,
        html=html_path,
        json=json_path,
        figures=tuple(fig_paths),
        trials=tuple(trials),
        tables=tables,
        notes=tuple(notes),
        logs=tuple(loaded),
    )


def _truncated_end(path: str | Path) -> str | None:
    """Where a readable but truncated log ends ("t = 1.234 s"), or None if it is not one."""
    try:
        raw = read_records(path)
    except LogError:
        return None
    if raw.complete:
        return None
    return "no message" if raw.end_t_s is None else f"t = {raw.end_t_s:.3f} s"


def _seed_key(t: TrialResult) -> tuple[int, str]:
    s = str(t.record["seed"])
    return (int(s), s) if s.lstrip("-").isdigit() else (1 << 30, s)
