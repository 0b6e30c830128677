"""Our controllers inside RotorPy (groundstation/sim/rotorpy_sim.py): every controller flies
every mission, shortened, on RotorPy's Crazyflie; the calibration derived from RotorPy's
parameters is the vehicle RotorPy flies; frames agree."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from groundstation.config.mission_loader import load_mission
from groundstation.core.missions import (
    CircleTrial,
    FanTrial,
    Mission,
    PointToPointTrial,
    Waypoint,
)
from groundstation.core.params import GRAVITY_MPS2
from groundstation.sim.rotorpy_sim import (
    ROTORPY_CONTROLLERS,
    SE3_CONTROLLER,
    RotorPySetup,
    crazyflie_params,
    hover_rotor_speed_radps,
    rotorpy_crazyflie,
    run_rotorpy,
)

REPO = Path(__file__).resolve().parents[1]
MISSIONS = REPO / "missions"
CALIBRATION = str(REPO / "calibration")
OURS = tuple(c for c in ROTORPY_CONTROLLERS if c != SE3_CONTROLLER)


def _short(name: str) -> tuple[Mission, float]:
    """The mission file, shortened to a couple of seconds (CI), and the trial time to fly."""
    m = load_mission(MISSIONS / f"{name}.toml")
    tr = m.trial
    if isinstance(tr, PointToPointTrial):
        # One 1 m step at 0.3 s, flown until 0.2 s before the step back.
        holds = (0.3, 2.4, 0.5)
        wps = tuple(Waypoint(w.p_world_m, h) for w, h in zip(tr.waypoints, holds, strict=True))
        m = dataclasses.replace(m, trial=dataclasses.replace(tr, waypoints=wps))
        return m, 2.5
    if isinstance(tr, CircleTrial):
        m = dataclasses.replace(m, trial=dataclasses.replace(tr, start_s=0.2, ramp_s=1.0))
        return m, 2.0
    return m, (2.5 if m.kind == "takeoff" else 1.0)


CASES = [(mission, c) for mission in ("takeoff", "point_to_point", "circle", "fan") for c in OURS]
CASES.append(("circle", SE3_CONTROLLER))


@pytest.mark.parametrize(("mission", "controller"), CASES)
def test_every_controller_flies_every_mission_in_rotorpy(mission: str, controller: str) -> None:
    m, duration = _short(mission)
    r = run_rotorpy(RotorPySetup(m, controller, CALIBRATION, preroll_s=0.3, duration_s=duration))
    p = r.params
    assert not r.left_geofence
    assert r.fallbacks == 0
    assert r.ticks >= round((0.3 + duration) * m.rate_hz)
    assert r.tracking.samples >= round(duration * m.rate_hz)
    # Commanded thrust within the calibration's limits (ours) and below full throttle (all).
    lo, hi = r.thrust_range_n
    if controller != SE3_CONTROLLER:
        assert p.min_thrust_n - 1e-9 <= lo and hi <= p.max_thrust_n + 1e-9
    assert lo > 0.0 and hi <= p.full_throttle_thrust_n
    assert r.max_rotor_speed_fraction <= 1.0
    assert r.max_tilt_rad < p.max_tilt_rad + 0.1
    if mission in ("circle", "fan"):
        # Smooth references from a start on the reference: millimetres to a few centimetres.
        assert r.tracking.rmse_m < 0.05
        assert r.tracking.max_error_m < 0.1
    else:
        # A 1 m step: never further than the step, and past 90 % of it (the 10-90 % rise
        # done) 2.2 s after it, with 1.1 s the least u_max = 3.5 m/s^2 allows.
        assert r.tracking.max_error_m < 1.05
        assert r.final_error_m < 0.1


def test_the_derived_calibration_is_rotorpys_crazyflie() -> None:
    quad = rotorpy_crazyflie()
    p = crazyflie_params(quad)
    assert p.mass_kg == quad["mass"]
    assert p.inertia_kgm2 == (quad["Ixx"], quad["Iyy"], quad["Izz"])
    w_hover = hover_rotor_speed_radps(quad)
    assert 4 * quad["k_eta"] * w_hover**2 == pytest.approx(p.hover_thrust_n, rel=1e-12)
    full = 4 * quad["k_eta"] * quad["rotor_speed_max"] ** 2
    assert p.full_throttle_thrust_n == pytest.approx(full, rel=1e-12)
    assert p.thrust_time_constant_s == quad["tau_m"]
    assert p.drag_translational_nspm[0] == pytest.approx(4 * w_hover * quad["k_d"], rel=1e-12)
    assert p.max_thrust_n < p.full_throttle_thrust_n and p.min_thrust_n < p.hover_thrust_n


def test_rotorpy_frames_are_ours() -> None:
    """A level hover at heading psi: RotorPy's scalar-last quaternion is ours reordered, and
    its body z (thrust) is world z up, against gravity along -z."""
    from rotorpy.vehicles.multirotor import Multirotor
    from scipy.spatial.transform import Rotation

    quad = rotorpy_crazyflie()
    psi = 0.7
    q_xyzw = np.array([0.0, 0.0, math.sin(psi / 2), math.cos(psi / 2)])
    v = Multirotor(quad, control_abstraction="cmd_ctatt", aero=False)
    state = {
        "x": np.array([0.0, 0.0, 1.0]),
        "v": np.zeros(3),
        "q": q_xyzw,
        "w": np.zeros(3),
        "wind": np.zeros(3),
        "rotor_speeds": np.full(4, hover_rotor_speed_radps(quad)),
    }
    thrust = 1.2 * quad["mass"] * GRAVITY_MPS2
    for _ in range(24):
        state = v.step(state, {"cmd_thrust": thrust, "cmd_q": q_xyzw}, 1 / 240)
    assert state["v"][2] > 0.0 and abs(state["v"][0]) < 1e-6 and abs(state["v"][1]) < 1e-6
    r = Rotation.from_quat(state["q"]).as_matrix()
    assert math.atan2(r[1, 0], r[0, 0]) == pytest.approx(psi, abs=1e-6)


def test_without_rotorpy_one_clear_error(monkeypatch: pytest.MonkeyPatch) -> None:
    import sys

    from groundstation.errors import UsageError
    from groundstation.sim.rotorpy_sim import require_rotorpy

    monkeypatch.setitem(sys.modules, "rotorpy", None)  # import rotorpy -> ImportError
    with pytest.raises(UsageError, match=r"needs the rotorpy package .*pip install"):
        require_rotorpy()


def test_campaign_notes_compare_every_row_with_se3() -> None:
    from groundstation.sim.rotorpy_campaign import rotorpy_notes, row_label

    results = [
        {"trial": "circle", "controller": row_label(c), "rmse_m": v, "wall_time_s": 1.0}
        for c, v in (("tube-mpc", 0.004), ("lqr", 0.006), (SE3_CONTROLLER, 0.012))
    ]
    notes = rotorpy_notes(results)
    assert row_label(SE3_CONTROLLER) == "rotorpy:se3"
    assert notes[0] == (
        "RotorPy circle: RMSE vs SE3Control 12.0 mm: tube-mpc 4.0 mm (0.33x), lqr 6.0 mm (0.50x)."
    )
    assert "rotorpy:tube-mpc 4.0 mm (by hand 3.7)" in notes[1]


def test_the_tube_mpc_hover_transient_in_rotorpy_is_the_design_models() -> None:
    """Tube-MPC's integral law starts by cancelling the centre of W (0.05 m/s^2 per axis for
    the paper's W); RotorPy's nominal vehicle has no disturbance, so a perfect hover drifts
    (9.3 mm at 1.0 s after the first tick; 0 for every controller without that start). The same controller on
    its own design model with sigma = 0 drifts 8.1 mm at 1.1 s: RotorPy's peak within 30 % of
    the model's (its attitude and motor lags add ~15 %), while MPC, without the integrator's
    start, holds the hover to 0.1 mm."""
    from groundstation.core.controllers.tube_mpc import build_tube_mpc
    from groundstation.core.signals import Estimate, Preview
    from groundstation.sim.rotorpy_sim import crazyflie_calibration

    m = load_mission(MISSIONS / "fan.toml")  # a hover at the trial's start
    preroll_s, duration_s = 0.5, 1.0
    flown = {
        c: run_rotorpy(RotorPySetup(m, c, CALIBRATION, preroll_s=preroll_s, duration_s=duration_s))
        for c in ("tube-mpc", "mpc")
    }
    assert flown["mpc"].tracking.max_error_m < 1e-4

    cal = crazyflie_calibration(CALIBRATION, rotorpy_crazyflie())
    ts = 1.0 / m.rate_hz
    fence = (np.array(m.geofence.min_m), np.array(m.geofence.max_m))
    ctl = build_tube_mpc(
        cal.controllers.tube_mpc, cal.params, ts, cal.controllers.disturbance, fence
    )
    a = np.array([ax.model.A for ax in ctl.design.axes])
    b = np.array([ax.model.B.reshape(2) for ax in ctl.design.axes])
    assert isinstance(m.trial, FanTrial)
    hover = np.array(m.trial.hover_m)
    n = ctl.horizon_steps + 1
    x = np.column_stack([hover, np.zeros(3)])
    model_peak = 0.0
    for k in range(round((preroll_s + duration_s) * m.rate_hz) + 1):
        t = k * ts
        if t >= preroll_s - 1e-9:  # the trial window RotorPy's figure is taken over
            model_peak = max(model_peak, float(np.linalg.norm(x[:, 0] - hover)))
        est = Estimate(t, x[:, 0].copy(), x[:, 1].copy(), np.array([1.0, 0.0, 0.0, 0.0]))
        z = np.zeros((n, 3))
        pre = Preview(t + ts * np.arange(n), np.tile(hover, (n, 1)), z, z.copy(), np.zeros(n))
        u = ctl.step(t, est, pre).a_world_mps2  # sigma = 0: RotorPy's nominal vehicle
        x = np.einsum("aij,aj->ai", a, x) + b * u[:, None]
    rotorpy_peak = flown["tube-mpc"].tracking.max_error_m
    assert model_peak > 5e-3
    assert 0.7 * model_peak <= rotorpy_peak <= 1.3 * model_peak


def test_campaign_notes_say_what_the_integral_start_costs() -> None:
    """With the calibration, the integral Tube-MPC rows get a note on their start (the centre of
    the calibration's W, here the paper's: 0.05 m/s^2); rows without that law get none."""
    from groundstation.config.calibration_dir import load_calibration
    from groundstation.sim.rotorpy_campaign import rotorpy_notes, row_label

    cal = load_calibration(CALIBRATION)
    rows = [
        {"trial": "fan", "controller": row_label(c), "rmse_m": 0.007, "wall_time_s": 1.0}
        for c in ("tube-mpc", "lqr", SE3_CONTROLLER)
    ]
    start = [n for n in rotorpy_notes(rows, cal) if "centre of W" in n]
    assert len(start) == 1 and start[0].startswith("rotorpy:tube-mpc: ")
    assert "((0.05, 0.05, 0.05) m/s^2 on x, y, z)" in start[0]
    assert not [n for n in rotorpy_notes(rows) if "centre of W" in n]
    others = [r for r in rows if r["controller"] != row_label("tube-mpc")]
    assert not [n for n in rotorpy_notes(others, cal) if "centre of W" in n]
