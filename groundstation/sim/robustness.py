"""Robustness campaign: every controller on N true vehicles that are not the design model.

Each draw (``sim/mismatch.py``) is one true vehicle and mocap; every controller, on every trial
and airframe, flies the same draws with the same seed (the same disturbance and noise draws),
while all of them are designed on the nominal calibration. One extra run per (airframe, trial,
controller) flies the nominal vehicle (draw ``nominal``) for the degradation's baseline.

Runs take their metrics in process (:class:`RunMetrics`, a fast-sim ``tick_hook``), with no log:
the error is the *true* position minus the reference at every control tick of the trial window
(mission time in [0, duration]), so mocap noise, itself a drawn factor, is not counted as
tracking error (the ``campaign``'s figures use the measured position, as the lab can). Failures
are counted, never hidden: solver fallbacks, divergence (non-finite state, or an error above
:data:`DIVERGED_M`, which ends the run), a crash (back on the ground after flying), geofence
exits, and errors raised while building or flying.

The mission and calibration files are read once, in the parent, before any worker starts: the
runs carry the parsed objects, so every run flies the same configuration even if a file is
edited while the campaign runs.
"""

from __future__ import annotations

import csv
import dataclasses
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from groundstation.core.controllers.suite import ControllersConfig
from groundstation.core.missions import Mission, TakeoffTrial
from groundstation.core.params import VehicleParams
from groundstation.core.pipeline import TickResult
from groundstation.core.vehicle import RigidBodyState
from groundstation.errors import GroundstationError
from groundstation.sim.campaign import TUBE_CONTROLLERS, VARIANTS, variant_config, variant_label
from groundstation.sim.fast_sim import SimSetup, run_sim
from groundstation.sim.mismatch import FACTORS, Mismatch, draw_mismatches
from groundstation.sim.pool import run_in_processes

DIVERGED_M = 2.0
"""A run whose 3D error exceeds this (m) has diverged; it is stopped there and counted."""

CRASH_HEIGHT_M = 0.02
"""Below this height (m), after having flown above :data:`AIRBORNE_HEIGHT_M`, is a crash."""

AIRBORNE_HEIGHT_M = 0.2
"""Height (m) above which the vehicle counts as flying."""

DEFAULT_ROWS = (
    "tube-mpc",
    "tube-mpc-dob",
    "tube-mpc-adaptive",
    "mpc",
    "tube-mpc+offset-free",
    "mpc+offset-free",
    "lqr",
    "pid",
    "px4",
)
"""The rows a robustness campaign flies unless told otherwise."""

NOMINAL_DRAW = -1
"""Draw index of the nominal vehicle's run (reported as ``nominal``)."""


def split_row(label: str, allowed: tuple[str, ...]) -> tuple[str, str]:
    """'tube-mpc+offset-free' -> ('tube-mpc', 'offset-free'); ValueError naming what is allowed."""
    ctrl, _, variant = label.partition("+")
    if ctrl not in allowed:
        raise ValueError(f"{label!r}: unknown controller {ctrl!r} (allowed: {', '.join(allowed)})")
    if variant and (ctrl not in TUBE_CONTROLLERS or variant not in VARIANTS):
        raise ValueError(
            f"{label!r}: unknown variant {variant!r} (variants of {', '.join(TUBE_CONTROLLERS)}: "
            f"{', '.join(VARIANTS)})"
        )
    return ctrl, variant


@dataclass(frozen=True)
class RobustRun:
    """One run of a robustness campaign."""

    mission: Mission
    """The mission (its duration possibly overridden)."""
    controller: str
    """Controller name."""
    variant: str
    """Variant of MPC/Tube-MPC ("" = the calibration's form)."""
    params: VehicleParams
    """The airframe's calibration (the design; the true vehicle unless ``mismatch``)."""
    controllers: ControllersConfig
    """The calibration's controller configurations (``variant`` is applied on top)."""
    airframe: str
    """Airframe name (for the tables)."""
    attitude: str
    """Vehicle attitude loop."""
    draw: int
    """Draw index (:data:`NOMINAL_DRAW` for the nominal vehicle)."""
    seed: int
    """Disturbance and mocap-noise seed (the same for every controller of a draw)."""
    mismatch: Mismatch | None
    """The true vehicle (None: the design model)."""


class _Diverged(Exception):
    """Raised from the tick hook to stop a diverged run."""


class RunMetrics:
    """Accumulates one run's figures from the fast sim's ticks (a ``tick_hook``)."""

    def __init__(self, mission: Mission) -> None:
        self._duration_s = mission.duration_s
        self._fence = mission.geofence
        walls = getattr(mission, "walls", ())
        # Walls are the trial's state constraints; without them no constraint is defined.
        self._bounds = mission.state_bounds_m() if walls else None
        self._flying = not isinstance(mission.trial, TakeoffTrial)
        self.sum_sq = np.zeros(3)
        self.samples = 0
        self.max_error_m = 0.0
        self.tube_ticks = 0
        self.tube_exits = 0
        self.fallback_ticks = 0
        self.fallback_count = 0
        self.geofence_ticks = 0
        self.violation_ticks = 0
        self.violation_depth_m = 0.0
        self.crashed = False
        self.diverged = False

    def __call__(self, mission_t_s: float, res: TickResult, state: RigidBodyState) -> None:
        """One control tick."""
        p = state.p_world_m
        if not all(math.isfinite(c) for c in p):
            self.diverged = True
            raise _Diverged
        if p[2] > AIRBORNE_HEIGHT_M:
            self._flying = True
        elif self._flying and p[2] < CRASH_HEIGHT_M:
            self.crashed = True
        if not self._fence.contains(p):
            self.geofence_ticks += 1
        diag = res.output.diagnostics
        self.fallback_count = diag.fallback_count
        if diag.status.startswith("fallback"):
            self.fallback_ticks += 1
        if not 0.0 <= mission_t_s <= self._duration_s:
            return
        r = res.preview.now.p_world_m
        e0, e1, e2 = p[0] - float(r[0]), p[1] - float(r[1]), p[2] - float(r[2])
        self.sum_sq += (e0 * e0, e1 * e1, e2 * e2)
        self.samples += 1
        err = math.sqrt(e0 * e0 + e1 * e1 + e2 * e2)
        self.max_error_m = max(self.max_error_m, err)
        excess = diag.extra.get("tube_box_excess")
        if excess is not None:
            self.tube_ticks += 1
            self.tube_exits += excess > 0.0
        if self._bounds is not None:
            lo, hi = self._bounds
            depth = max(0.0, *(lo[i] - p[i] for i in range(3)), *(p[i] - hi[i] for i in range(3)))
            if depth > 0.0:
                self.violation_ticks += 1
                self.violation_depth_m = max(self.violation_depth_m, depth)
        if err > DIVERGED_M:
            self.diverged = True
            raise _Diverged

    def row(self) -> dict[str, Any]:
        """The run's CSV columns."""
        n = max(self.samples, 1)
        axis = np.sqrt(self.sum_sq / n)
        rmse = math.sqrt(float(np.sum(self.sum_sq)) / n) if self.samples else math.nan
        return {
            "rmse_m": rmse,
            "rmse_x_m": float(axis[0]),
            "rmse_y_m": float(axis[1]),
            "rmse_z_m": float(axis[2]),
            "max_error_m": self.max_error_m,
            "samples": self.samples,
            "constraint_violation_ticks": None if self._bounds is None else self.violation_ticks,
            "constraint_violation_depth_m": None
            if self._bounds is None
            else self.violation_depth_m,
            "tube_exit_pct": 100.0 * self.tube_exits / self.tube_ticks if self.tube_ticks else None,
            "fallback_ticks": self.fallback_ticks,
            "fallbacks": self.fallback_count,
            "geofence_ticks": self.geofence_ticks,
            "crashed": int(self.crashed),
            "diverged": int(self.diverged),
        }


def setup_of(run: RobustRun) -> tuple[SimSetup, str]:
    """The fast-sim setup of ``run`` and its row label."""
    setup = SimSetup(
        mission=run.mission,
        controller=run.controller,
        seed=run.seed,
        params=run.params,
        controllers=variant_config(run.controllers, run.variant),
        attitude=run.attitude,
        mismatch=run.mismatch,
    )
    return setup, variant_label(run.controller, run.variant)


def run_one(run: RobustRun) -> dict[str, Any]:
    """Worker: fly one run, metrics only (in a child process)."""
    setup, label = setup_of(run)
    metrics = RunMetrics(setup.mission)
    row: dict[str, Any] = {
        "airframe": run.airframe,
        "trial": setup.mission.name,
        "controller": label,
        "draw": "nominal" if run.draw == NOMINAL_DRAW else run.draw,
        "seed": run.seed,
        **(run.mismatch or Mismatch()).as_row(),
        "error": "",
    }
    if run.mismatch is None:
        # The nominal vehicle's absolute values, so its row can be read like the draws.
        row["mm_thrust_lag_s"] = setup.params.thrust_time_constant_s
        row["mm_mocap_latency_s"] = setup.mocap.latency_s
        row["mm_mocap_noise_m"] = setup.mocap.position_noise_std_m
    t0, c0 = time.perf_counter(), time.process_time()
    try:
        run_sim(setup, None, tick_hook=metrics)
    except _Diverged:
        pass
    except (GroundstationError, ArithmeticError, ValueError, np.linalg.LinAlgError) as exc:
        # A plant or controller that cannot be built or flown is a failure of the run, not of
        # the campaign: recorded with its message.
        row["error"] = f"{type(exc).__name__}: {exc}"
    row.update(metrics.row())
    row["wall_time_s"] = time.perf_counter() - t0
    row["cpu_time_s"] = time.process_time() - c0
    return row


def runs_for(
    missions: list[Mission],
    rows: list[str],
    airframes: list[tuple[str, VehicleParams, ControllersConfig]],
    draws: int,
    base_seed: int,
    attitude: str,
    duration_s: float | None,
    allowed: tuple[str, ...],
    nominal: bool = True,
) -> list[RobustRun]:
    """Every (airframe, trial, row, draw) run; the draws and seeds are the same for every row,
    trial and airframe (``airframes``: (name, calibrated params, controllers)); ``duration_s``
    overrides every mission's length (the reference holds its end past the trial's own)."""
    mismatches = draw_mismatches(draws, base_seed)
    parsed = [split_row(r, allowed) for r in rows]
    draw_list: list[tuple[int, Mismatch | None]] = [(NOMINAL_DRAW, None)] if nominal else []
    draw_list += list(enumerate(mismatches))
    out = []
    for name, params, controllers in airframes:
        for mission in missions:
            if duration_s is not None:
                mission = dataclasses.replace(mission, duration_s=duration_s)
            for ctrl, variant in parsed:
                for i, m in draw_list:
                    seed = base_seed + max(i, 0)
                    out.append(
                        RobustRun(
                            mission, ctrl, variant, params, controllers, name, attitude, i,
                            seed, m,
                        )
                    )  # fmt: skip
    return out


def run_all(
    runs: list[RobustRun], jobs: int, progress: Callable[[int, int], None] | None = None
) -> list[dict[str, Any]]:
    """Every run on ``jobs`` processes; rows in the order of ``runs``."""
    return run_in_processes(run_one, runs, jobs, progress)


CSV_COLUMNS = (
    "airframe",
    "trial",
    "controller",
    "draw",
    "seed",
    *(f"mm_{f}" for f in FACTORS),
    "rmse_m",
    "rmse_x_m",
    "rmse_y_m",
    "rmse_z_m",
    "max_error_m",
    "samples",
    "constraint_violation_ticks",
    "constraint_violation_depth_m",
    "tube_exit_pct",
    "fallback_ticks",
    "fallbacks",
    "geofence_ticks",
    "crashed",
    "diverged",
    "error",
    "wall_time_s",
    "cpu_time_s",
)
"""One row per run (the draw's factors as ``mm_<factor>``; empty cells are n/a)."""


def write_csv(rows: list[dict[str, Any]], path: Path) -> None:
    """The campaign's CSV."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", newline="", encoding="utf-8") as f:
        w = csv.DictWriter(f, fieldnames=list(CSV_COLUMNS))
        w.writeheader()
        for r in rows:
            w.writerow({k: r.get(k) for k in CSV_COLUMNS})
