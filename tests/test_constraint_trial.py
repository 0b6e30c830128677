"""The constraint-active trial: a keep-out wall 3 cm beyond the circle's edge.

The tube's promise, tested as it is stated: on the design model (the per-axis discrete model
the tube was built on) with every sigma in W, the true state never leaves X = the geofence cut
by the wall, for >= 1e4 control steps of the wall mission's reference, because the error never
leaves S. The same sigma sequences flown by the MPC baseline (hard constraints on the measured
state, no tube) cross the wall. In the fast sim (nonlinear vehicle: attitude loop, thrust lag,
mocap latency), 5 seeds of a short wall mission with the paper's sigma: Tube-MPC has zero
violations; the same seeds for MPC are measured too.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from groundstation.config.calibration_dir import load_calibration
from groundstation.config.mission_loader import load_mission, parse_mission
from groundstation.core.constraint_metrics import count_violations, effective_sigma
from groundstation.core.controllers.registry import make_controller
from groundstation.core.controllers.tube_mpc import TubeMpcController
from groundstation.core.missions import Reference
from groundstation.core.signals import Estimate
from groundstation.errors import MissionError
from groundstation.sim.constraint_campaign import (
    ConstraintRunSpec,
    case_mission,
    injected_in_w,
    run_one,
)

REPO = Path(__file__).resolve().parent.parent
WALL_MISSION = REPO / "missions" / "wall_circle.toml"
CALIBRATION = str(REPO / "calibration")
QUAT = np.array([1.0, 0.0, 0.0, 0.0])


def _estimate(t: float, x: np.ndarray) -> Estimate:
    return Estimate(t, x[:, 0].copy(), x[:, 1].copy(), QUAT)


def _sigma_sequence(rng: np.random.Generator, kind: int, steps: int, lo, hi) -> np.ndarray:
    """(steps, 3) sigma in W: uniform, random extremes, a square wave, or the upper bound held
    (the push onto the wall)."""
    if kind == 0:
        return rng.uniform(lo, hi, size=(steps, 3))
    if kind == 1:
        return np.where(rng.random((steps, 3)) < 0.5, lo, hi)
    if kind == 2:
        k = np.arange(steps)[:, None]
        return np.where((k // rng.integers(5, 60)) % 2 == 0, hi, lo) * np.ones((1, 3))
    return np.tile(hi, (steps, 1))


def _fly_design_model(ctl, mission, sigma: np.ndarray) -> dict[str, np.ndarray]:
    """The wall mission's reference on the per-axis design model x+ = A x + B (u + sigma)."""
    ref = Reference(mission)
    ts = 1.0 / mission.rate_hz
    axes = _models(ctl)
    a = np.array([m[0] for m in axes])
    b = np.array([m[1] for m in axes])
    ctl.reset()
    p0 = ref.start_position()
    x = np.column_stack([p0, np.zeros(3)])
    xs, excess, status, nominal = [x.copy()], [], [], []
    for k in range(sigma.shape[0]):
        t = k * ts
        out = ctl.step(t, _estimate(t, x), ref.preview(t, ts, ctl.horizon_steps))
        status.append(out.diagnostics.status)
        excess.append(out.diagnostics.extra.get("tube_box_excess", 0.0))
        if out.diagnostics.nominal_p_world_m is not None:
            nominal.append(out.diagnostics.nominal_p_world_m[0])
        x = np.einsum("aij,aj->ai", a, x) + b * (out.a_world_mps2 + sigma[k])[:, None]
        xs.append(x.copy())
    return {
        "x": np.array(xs),
        "excess": np.array(excess),
        "status": np.array(status),
        "nominal": np.array(nominal),
    }


def _models(ctl) -> list[tuple[np.ndarray, np.ndarray]]:
    if isinstance(ctl, TubeMpcController):
        return [(ax.model.A, ax.model.B.reshape(2)) for ax in ctl.design.axes]
    return [(m.A, m.B.reshape(2)) for m in ctl.models]


MPC_SEEDS = (1, 3)
"""Seeds (sigma kinds: random extremes, upper bound held) the MPC also flies in the design-model
test: enough to show the trial is constraint-active, at a fifth of the MPC's full cost."""


@pytest.fixture(scope="module")
def setting():
    cal = load_calibration(CALIBRATION)
    mission = load_mission(WALL_MISSION)
    return cal, mission


def test_wall_mission_is_constraint_active_and_bounds_are_the_fence_cut_by_the_wall(setting):
    cal, mission = setting
    lo, hi = mission.state_bounds_m()
    assert hi[1] == pytest.approx(1.03) and hi[0] == pytest.approx(mission.geofence.max_m[0])
    np.testing.assert_allclose(lo, mission.geofence.min_m)
    # the reference grazes the wall: within 3 cm of it, never beyond
    ref = Reference(mission)
    t = np.arange(0.0, mission.duration_s, 0.01)
    y = np.array([ref.sample(float(ti)).p_world_m[1] for ti in t[::10]])
    assert 1.0 - 1e-4 <= y.max() <= 1.03
    # the tube's tightened set is then ~S short of the wall: the nominal cannot follow
    tube = make_controller("tube-mpc", cal.controllers, cal.params, mission)
    assert isinstance(tube, TubeMpcController)
    ax = tube.design.axes[1]
    assert ax.X.upper[0] == pytest.approx(1.03)
    assert ax.X_bar.upper[0] == pytest.approx(1.03 - ax.S_box.upper[0], abs=1e-9)
    assert ax.X_bar.upper[0] < y.max()


def test_missions_without_walls_keep_the_geofence_as_the_constraint() -> None:
    m = load_mission(REPO / "missions" / "circle.toml")
    assert m.walls == ()
    lo, hi = m.state_bounds_m()
    assert lo.tolist() == list(m.geofence.min_m) and hi.tolist() == list(m.geofence.max_m)


def test_tube_never_violates_on_the_design_model_with_sigma_in_w(setting) -> None:
    """>= 1e4 steps (10 runs of the whole wall mission, 1024 ticks each) of sigma in W: the
    true state stays in X (wall, fence, |v| <= v_max), the error in S, every QP solved, and the
    nominal is pressed onto X_bar's bound (the constraint is active). MPC on two of the same
    sigma sequences (random extremes; the upper bound held) crosses the wall."""
    cal, mission = setting
    tube = make_controller("tube-mpc", cal.controllers, cal.params, mission)
    mpc = make_controller("mpc", cal.controllers, cal.params, mission)
    assert isinstance(tube, TubeMpcController)
    w = cal.controllers.disturbance
    lo_s, hi_s = np.array(w.sigma_lower_mps2), np.array(w.sigma_upper_mps2)
    lo, hi = mission.state_bounds_m()
    v_max = cal.controllers.tube_mpc.mpc.v_max_mps
    steps = round(mission.duration_s * mission.rate_hz)
    total, mpc_violations, pressed = 0, 0, 0
    for seed in range(10):
        rng = np.random.default_rng(seed)
        sigma = _sigma_sequence(rng, seed % 4, steps, lo_s, hi_s)
        run = _fly_design_model(tube, mission, sigma)
        x = run["x"]
        total += steps
        assert np.all(run["status"] == "ok"), seed
        assert np.all(run["excess"] <= 1e-12), seed
        assert np.all(x[:, :, 0] <= hi + 1e-9) and np.all(x[:, :, 0] >= lo - 1e-9), seed
        assert np.all(np.abs(x[:, :, 1]) <= v_max + 1e-9), seed
        pressed += int(np.max(run["nominal"][:, 1]) >= tube.design.axes[1].X_bar.upper[0] - 1e-6)
        if seed not in MPC_SEEDS:
            continue
        t = np.arange(x.shape[0]) / mission.rate_hz
        m_run = _fly_design_model(mpc, mission, sigma)
        mpc_violations += count_violations(
            t, m_run["x"][:, :, 0], m_run["x"][:, :, 1], lo, hi, v_max
        ).violations
    assert total >= 10_000
    assert pressed == 10
    assert mpc_violations > 0


def test_count_violations_counts_excursions_depth_and_time() -> None:
    t = np.arange(10) * 0.1
    p = np.zeros((10, 3))
    p[2:4, 1] = [1.05, 1.10]  # one excursion of 2 samples, 0.07 m deep at most
    p[7, 0] = -2.0  # a second one, 0.2 m beyond the lower bound on x
    v = np.zeros((10, 3))
    v[9, 2] = 2.5  # a third: over the velocity bound only
    r = count_violations(t, p, v, np.array([-1.8, -1.8, 0.0]), np.array([1.8, 1.03, 2.0]), 2.0)
    assert r.violations == 3 and r.samples_outside == 4
    assert r.max_depth_m == pytest.approx(0.2)
    assert r.time_outside_s == pytest.approx(0.4)
    assert r.position_samples_outside == 3 and r.velocity_samples_outside == 1
    assert r.max_speed_excess_mps == pytest.approx(0.5)
    clean = count_violations(t, np.zeros((10, 3)), np.zeros((10, 3)), -np.ones(3), np.ones(3), 2.0)
    assert clean.violations == 0 and clean.max_depth_m == 0.0 and clean.time_outside_s == 0.0


def test_effective_sigma_recovers_the_disturbance_of_the_design_model(setting) -> None:
    cal, mission = setting
    tube = make_controller("tube-mpc", cal.controllers, cal.params, mission)
    models = _models(tube)
    a = np.array([m[0] for m in models])
    b = np.array([m[1] for m in models])
    rng = np.random.default_rng(3)
    sigma = rng.uniform(-0.5, 0.6, size=(200, 3))
    u = rng.uniform(-1.0, 1.0, size=(201, 3))
    x = np.zeros((201, 3, 2))
    for k in range(200):
        x[k + 1] = np.einsum("aij,aj->ai", a, x[k]) + b * (u[k] + sigma[k])[:, None]
    eff = effective_sigma(a, b, x, u, np.full(3, -0.5), np.full(3, 0.6))
    np.testing.assert_allclose(eff.sigma_min_mps2, sigma.min(axis=0), atol=1e-9)
    np.testing.assert_allclose(eff.sigma_max_mps2, sigma.max(axis=0), atol=1e-9)
    assert eff.outside_share == 0.0 and np.all(eff.max_residual < 1e-12)


SHORT = WALL_MISSION.read_text(encoding="utf-8").replace("laps = 2.0", "laps = 0.3")


@pytest.fixture(scope="module")
def short_mission(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("wall") / "wall_short.toml"
    path.write_text(SHORT, encoding="utf-8")
    return path


def test_fast_sim_tube_mpc_never_violates_with_sigma_in_w(short_mission, tmp_path) -> None:
    """5 seeds of the short wall mission (passes the wall once), the paper's sigma only: the
    injected disturbance stays in W, Tube-MPC keeps the true state in X and its error in S's
    box. MPC flies the same seeds (its figures are the campaign's; not asserted here)."""
    mission = case_mission(load_mission(short_mission), "sigma")
    cal = load_calibration(CALIBRATION)
    assert injected_in_w(mission, cal.controllers.disturbance)
    for seed in range(5):
        spec = ConstraintRunSpec(
            str(short_mission),
            "sigma",
            "tube-mpc",
            "",
            seed,
            CALIBRATION,
            str(tmp_path / f"tube-{seed}.mcap"),
        )
        r = run_one(spec)
        assert r["disturbance_in_W"] is True
        assert r["violations"] == 0 and r["max_depth_m"] == 0.0, (seed, r)
        assert r["fallbacks"] == 0 and r["tube_exit_pct"] == 0.0, (seed, r)


@pytest.mark.parametrize(
    ("wall", "needle"),
    [
        ('axis = "w"\nmax_m = 1.03', "wall[0].axis"),
        ('axis = "y"', "give exactly one"),
        ('axis = "y"\nmax_m = 1.03\nmin_m = -1.0', "give exactly one"),
        ('axis = "y"\nmax_m = 1.9', "strictly inside the geofence"),
        ('axis = "y"\nmax_m = 0.9', "the reference crosses it"),
        ('axis = "y"\nmax_m = 1.03\nside = "up"', "unknown key"),
    ],
)
def test_bad_walls_are_one_line_errors(wall: str, needle: str) -> None:
    text = SHORT.replace('axis = "y"\nmax_m = 1.03', wall, 1)
    with pytest.raises(MissionError) as exc:
        parse_mission(text, "wall.toml")
    msg = str(exc.value)
    assert needle in msg and "\n" not in msg and msg.startswith("wall.toml: ")


def _row(case: str, ctrl: str, seed: int, violations: int, depth: float) -> dict:
    return {
        "case": case,
        "controller": ctrl,
        "seed": seed,
        "disturbance_in_W": case == "sigma",
        "violations": violations,
        "max_depth_m": depth,
        "time_outside_s": 0.1 * violations,
        "velocity_samples_outside": 0,
        "fallbacks": 2 * violations,
        "tube_exit_pct": 0.0 if ctrl == "tube-mpc" else None,
        "sigma_eff_min_mps2": -0.5,
        "sigma_eff_max_mps2": 1.0,
        "sigma_eff_outside_pct": 10.0,
        "rmse_m": 0.02,
        "log": "x.mcap",
    }


def test_report_shows_every_seed_for_every_controller(tmp_path) -> None:
    from groundstation.sim.constraint_campaign import write_csv, write_report

    rows = [
        _row("sigma", "tube-mpc", 0, 0, 0.0),
        _row("sigma", "tube-mpc", 1, 0, 0.0),
        _row("sigma", "mpc", 0, 1, 0.0123),
        _row("sigma", "mpc", 1, 0, 0.0),
    ]
    text = write_report(rows, tmp_path, "header").read_text(encoding="utf-8")
    assert "## sigma (injected disturbance in W: yes)" in text
    assert "| mpc | 2 | 1 | 1 | 0.0123 |" in text
    assert "| 0 | 0 / 0.0 / 0 | 1 / 12.3 / 2 |" in text
    assert "| 1 | 0 / 0.0 / 0 | 0 / 0.0 / 0 |" in text
    assert "sigma: tube-mpc violated X in 0 of 2 runs." in text
    assert "sigma: mpc violated X in 1 of 2 runs (seeds [0], deepest 0.0123 m)." in text
    write_csv(rows, tmp_path / "c.csv")
    assert (tmp_path / "c.csv").read_text(encoding="utf-8").count("\n") == 5


def test_constraints_command_refuses_a_mission_without_a_wall(capsys) -> None:
    from groundstation.cli.main import main

    code = main(["constraints", "--mission", str(REPO / "missions" / "circle.toml"), "--out", "."])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "no [[wall]] table" in err[0]
