"""A report's figures, drawn from one representative run per controller and source: 3D and
top-down trajectory vs reference, per-axis error vs time with the tube bounds (Tube-MPC: the
band (nominal - reference) ± tube half-width), attitude and thrust setpoints with their limits,
solver time and QP iterations, mocap rate and latency with the control-step latency, and the
disturbance where a log carries one.

matplotlib is used through its object API on the Agg canvas, chosen inside the drawing
function, so importing this module touches no backend.
"""

from __future__ import annotations

import io
import json
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from groundstation.analysis.arrays import LogArrays
from groundstation.analysis.report_tables import CONTROLLER_ORDER, SOURCE_ORDER, order_by
from groundstation.analysis.segment import TrialSegment, position_topic
from groundstation.core.missions import Mission

_MAX_PLOT_POINTS = 2500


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
class FigureRun:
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


def render_figures(mission: Mission, runs: Sequence[FigureRun]) -> list[Figure]:
    """The figures of one mission (matplotlib's Agg canvas, set here, not at import)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure as MplFigure

    sources = order_by([r.source for r in runs], SOURCE_ORDER)
    ctrls = order_by([r.controller for r in runs], CONTROLLER_ORDER)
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
