"""Controller step latency (estimate -> setpoint) on realistic inputs, per controller."""

from __future__ import annotations

import time
from dataclasses import replace
from typing import Any

import numpy as np

from groundstation.config.calibration_dir import Calibration
from groundstation.core.attitude_mapping import map_acceleration
from groundstation.core.controllers.registry import CONTROLLERS, make_controller
from groundstation.core.missions import Mission, Reference
from groundstation.core.signals import Estimate

FAST_RATE_HZ = 120.0
"""The mocap rate: the MPCs are also timed at it (horizon in time, Np = 40, moves blocked)."""
FAST_RATE_CONTROLLERS = ("tube-mpc", "mpc")
"""Controllers timed again at :data:`FAST_RATE_HZ` (rows ``<name>@120Hz``)."""


def bench_controller_steps(
    mission: Mission,
    cal: Calibration,
    steps: int,
    seed: int = 0,
    fast_rate_hz: float | None = FAST_RATE_HZ,
) -> dict[str, Any]:
    """p50/p99/max of one step + attitude mapping over ``steps`` ticks along the mission's
    reference, with the estimate perturbed around it (errors of a few cm, as in flight).

    Every controller at the mission's rate; with ``fast_rate_hz``, the MPCs of
    :data:`FAST_RATE_CONTROLLERS` again at that rate (rows ``<name>@<rate>Hz``, with Np and the
    QP size of that rate).
    """
    runs = [(name, name, mission) for name in CONTROLLERS]
    if fast_rate_hz is not None and fast_rate_hz != mission.rate_hz:
        fast = replace(mission, rate_hz=float(fast_rate_hz))
        runs += [(f"{n}@{fast_rate_hz:g}Hz", n, fast) for n in FAST_RATE_CONTROLLERS]
    out: dict[str, Any] = {"mission": mission.name, "steps": steps}
    for label, name, mis in runs:
        out[label] = _bench_one(name, mis, cal, steps, seed)
    return out


def _bench_one(
    name: str, mission: Mission, cal: Calibration, steps: int, seed: int
) -> dict[str, Any]:
    """One controller's step figures at the mission's rate."""
    rng = np.random.default_rng(seed)
    ref = Reference(mission)
    ctrl = make_controller(name, cal.controllers, cal.params, mission)
    period = ctrl.period_s
    lat: list[float] = []
    iters: list[int] = []
    fallbacks = 0
    q = np.array([1.0, 0.0, 0.0, 0.0])
    for k in range(steps):
        t = (k % int(mission.duration_s / period)) * period
        pv = ref.preview(t, period, ctrl.horizon_steps)
        est = Estimate(
            t_s=t,
            p_world_m=pv.p_world_m[0] + rng.normal(0.0, 0.03, 3),
            v_world_mps=pv.v_world_mps[0] + rng.normal(0.0, 0.05, 3),
            q_world_body=q,
        )
        t0 = time.perf_counter()
        o = ctrl.step(t, est, pv)
        map_acceleration(t, o.a_world_mps2, float(pv.yaw_rad[0]), cal.params)
        lat.append(time.perf_counter() - t0)
        d = o.diagnostics
        if d.iterations is not None:
            iters.append(d.iterations)
        if d.status.startswith("fallback"):
            fallbacks += 1
    a = np.asarray(lat)
    return {
        "rate_hz": mission.rate_hz,
        "horizon_steps": ctrl.horizon_steps,
        "step_p50_s": float(np.percentile(a, 50)),
        "step_p99_s": float(np.percentile(a, 99)),
        "step_max_s": float(a.max()),
        "qp_iterations_median": float(np.median(iters)) if iters else None,
        "qp_iterations_max": int(max(iters)) if iters else None,
        "fallbacks": fallbacks,
    }
