"""``groundstation tube [--json] [--calibration DIR]``: the offline tube of the Tube-MPC.

Prints, per world axis, the ancillary gain K, the disturbance set W used, the tube S (bounds per
error component, centre, generators, vertices), epsilon, the tightened state and input
constraints, the computation time, and a comparison with the paper's S = [-0.527, 0.527].
With the integral ancillary law the gain is K_aug = [K_x, K_z] and S lives in (p, v, z): its
bounds include z, and the vertices printed are S's extreme points along a fixed set of
directions (a 3-D zonotope of m generators has O(m^2) vertices), plus the vertices of its
projection onto (p, v), the set the state constraints see.
"""

from __future__ import annotations

import argparse
import itertools
import json
import time
from typing import Any

import numpy as np

from groundstation.cli.calibration_options import add_airframe_option
from groundstation.config.calibration_dir import resolve_calibration_dir, vehicle_file
from groundstation.config.calibration_loader import load_vehicle
from groundstation.config.controller_config import load_disturbance, load_tube_mpc_config
from groundstation.config.fields import load_table
from groundstation.core.controllers.mpc import drag_per_s_of
from groundstation.core.controllers.mpc_config import TubeMpcConfig
from groundstation.core.params import PAPER_VEHICLE, VehicleParams
from groundstation.core.sets import Zonotope, mrpi_outer
from groundstation.core.tube import (
    PAPER_DISTURBANCE,
    AxisTube,
    DisturbanceSet,
    augmented_error_model,
    design_tube,
)
from groundstation.errors import ControllerConfigError

PAPER_S_M = 0.527
"""The paper's tube, "S = [-0.527, 0.527] for the error states"."""
DEFAULT_RATE_HZ = 30.0
"""The paper's position-control rate (real flights: "control algorithms run at 30Hz")."""
MAX_PRINTED_VERTICES = 16
DIRECTIONS_3D = np.array(
    [d for d in itertools.product((-1.0, 0.0, 1.0), repeat=3) if any(d)], dtype=np.float64
)
"""The 26 directions (cube faces, edges, corners) along which S's extreme points are printed."""


def register(subparsers: Any) -> None:
    """Add the ``tube`` subcommand."""
    p = subparsers.add_parser(
        "tube", help="offline tube of the Tube-MPC: K, S, tightened constraints, W, epsilon"
    )
    p.add_argument("--json", action="store_true", help="print the numbers as JSON")
    p.add_argument(
        "--calibration",
        default=None,
        help="folder with vehicle.toml, controllers.toml, disturbance.toml "
        "(default: ./calibration if it exists, else the embedded defaults)",
    )
    p.add_argument(
        "--rate-hz",
        type=float,
        default=DEFAULT_RATE_HZ,
        help=f"position-control rate the tube is designed for (default {DEFAULT_RATE_HZ:g})",
    )
    p.set_defaults(func=run)
    add_airframe_option(p)


def _inputs(
    calibration: str | None,
) -> tuple[TubeMpcConfig, DisturbanceSet, VehicleParams, list[str]]:
    notes = []
    d = resolve_calibration_dir(calibration)
    if d is None:
        notes.append("calibration: none found, embedded defaults (the paper's values)")
        return TubeMpcConfig(), PAPER_DISTURBANCE, PAPER_VEHICLE, notes
    ctl_path = d / "controllers.toml"
    tube_table = (
        load_table(ctl_path, ControllerConfigError).optional_table("tube_mpc")
        if ctl_path.is_file()
        else None
    )
    if tube_table is not None:
        config = load_tube_mpc_config(tube_table)
        notes.append(f"controller config: {ctl_path} [tube_mpc]")
    else:
        config = TubeMpcConfig()
        notes.append(f"controller config: no [tube_mpc] in {ctl_path}, the paper's values")
    dist_path = d / "disturbance.toml"
    if dist_path.is_file():
        disturbance = load_disturbance(dist_path)
        notes.append(f"disturbance: {dist_path} ({disturbance.note})")
    else:
        disturbance = PAPER_DISTURBANCE
        notes.append(f"disturbance: no {dist_path}, the paper's bound [-0.5, 0.6] m/s^2")
    vehicle_path = vehicle_file(calibration, d)
    if vehicle_path.is_file():
        vehicle = load_vehicle(vehicle_path)[0]
        notes.append(f"vehicle: {vehicle_path}")
    else:
        vehicle = PAPER_VEHICLE
        notes.append(f"vehicle: no {vehicle_path}, the paper's table")
    notes[-1] += f" (m = {vehicle.mass_kg} kg, K_D = {list(vehicle.drag_translational_nspm)} N s/m)"
    return config, disturbance, vehicle, notes


def _extreme_vertices(v: np.ndarray, n: int) -> np.ndarray:
    """The vertices of S extreme along n evenly spaced directions (counter-clockwise)."""
    ang = np.linspace(0.0, 2.0 * np.pi, n, endpoint=False)
    d = np.column_stack([np.cos(ang), np.sin(ang)])
    return v[np.unique(np.argmax(v @ d.T, axis=0))]


def _support_points(s: Zonotope, directions: np.ndarray) -> np.ndarray:
    """The point of S maximizing each direction, ``c + G sign(G' d)`` (a vertex of S when no
    generator is orthogonal to d)."""
    return s.center + (np.sign(directions @ s.generators) @ s.generators.T)


def _axis_report(ax: AxisTube) -> dict[str, Any]:
    s = ax.S
    sb = ax.S_box
    ib = ax.mrpi.inner.interval_hull()
    pv_verts = ax.S_pv.vertices_2d()
    fb = ax.feedback_bounds_mps2
    w_end = [ax.W.center - ax.W.generators[:, 0], ax.W.center + ax.W.generators[:, 0]]
    k = ax.K.reshape(-1)
    integral = ax.error_dim == 3
    extra: dict[str, Any] = {}
    if integral:
        extra = {
            "K_x": k[:2].tolist(),
            "K_z": float(k[2]),
            "integral_weight": ax.integral_weight,
            "A_aug": augmented_error_model(ax.model)[0].tolist(),
            "B_aug": augmented_error_model(ax.model)[1].reshape(-1).tolist(),
            "S_integrator_ms": [float(sb.lower[2]), float(sb.upper[2])],
            "inner_integrator_ms": [float(ib.lower[2]), float(ib.upper[2])],
            "S_pv_vertices": int(pv_verts.shape[0]),
            "S_pv_vertices_sample": _extreme_vertices(pv_verts, MAX_PRINTED_VERTICES).tolist(),
        }
    return {
        "axis": ax.axis,
        "ancillary": ax.ancillary,
        "error_state": ["p - p_bar [m]", "v - v_bar [m/s]"] + (["z [m s]"] if integral else []),
        "drag_per_s": ax.model.drag_per_s,
        "A_d": ax.model.A.tolist(),
        "B_d": ax.model.B.reshape(-1).tolist(),
        "K": k.tolist(),
        "K_proportional": ax.K_proportional.reshape(-1).tolist(),
        "closed_loop_eigenvalues_abs": np.abs(np.linalg.eigvals(ax.A_K)).tolist(),
        "sigma_bounds_mps2": list(ax.sigma_bounds_mps2),
        "W_endpoints": [w.tolist() for w in w_end],
        "S_position_m": [float(sb.lower[0]), float(sb.upper[0])],
        "S_velocity_mps": [float(sb.lower[1]), float(sb.upper[1])],
        "S_center": s.center.tolist(),
        "S_generators": s.n_generators,
        "S_vertices": None if integral else int(pv_verts.shape[0]),
        "S_vertices_sample": (
            _support_points(s, DIRECTIONS_3D).tolist()
            if integral
            else _extreme_vertices(pv_verts, MAX_PRINTED_VERTICES).tolist()
        ),
        **extra,
        "inner_position_m": [float(ib.lower[0]), float(ib.upper[0])],
        "inner_velocity_mps": [float(ib.lower[1]), float(ib.upper[1])],
        "epsilon": ax.mrpi.epsilon,
        "epsilon_requested": ax.mrpi.epsilon_requested,
        "mrpi_terms": ax.mrpi.terms,
        "mrpi_alpha": ax.mrpi.alpha,
        "feedback_range_mps2": [fb[0], fb[1]],
        "X_position_m": [float(ax.X.lower[0]), float(ax.X.upper[0])],
        "X_velocity_mps": [float(ax.X.lower[1]), float(ax.X.upper[1])],
        "X_bar_position_m": [float(ax.X_bar.lower[0]), float(ax.X_bar.upper[0])],
        "X_bar_velocity_mps": [float(ax.X_bar.lower[1]), float(ax.X_bar.upper[1])],
        "U_mps2": [float(ax.U.lower[0]), float(ax.U.upper[0])],
        "U_bar_mps2": [float(ax.U_bar.lower[0]), float(ax.U_bar.upper[0])],
    }


def _hypotheses(ax: AxisTube, period_s: float) -> list[dict[str, Any]]:
    """The tube for other readings of how the paper's sigma enters the discrete error model."""
    lo, hi = ax.sigma_bounds_mps2
    cases = [
        ("ours: w = B_d sigma (ZOH, sigma an acceleration)", ax.W),
        (
            "sigma added to both discrete states each step (w in [lo, hi]^2)",
            Zonotope.from_box([lo, lo], [hi, hi]),
        ),
        (
            "sigma Ts added to both discrete states (w in Ts [lo, hi]^2)",
            Zonotope.from_box([lo * period_s] * 2, [hi * period_s] * 2),
        ),
        (
            "sigma added to the discrete velocity each step (w = (0, sigma))",
            Zonotope.from_segment([0.0, 1.0], lo, hi),
        ),
    ]
    embed = np.eye(ax.error_dim, 2)  # the integrator state sees no disturbance
    out = []
    for label, w in cases:
        if w.dim != ax.error_dim:
            w = w.linear_map(embed)
        scale = float(np.max(w.interval_radius())) or 1.0
        m = mrpi_outer(ax.A_K, w, 1e-4 * scale)
        b = m.outer.interval_hull()
        out.append(
            {
                "case": label,
                "position_m": [float(b.lower[0]), float(b.upper[0])],
                "velocity_mps": [float(b.lower[1]), float(b.upper[1])],
            }
        )
    return out


def run(args: argparse.Namespace) -> int:
    """Compute and print the tube; returns the exit code."""
    config, disturbance, vehicle, notes = _inputs(args.calibration)
    if not (np.isfinite(args.rate_hz) and args.rate_hz > 0.0):
        raise ControllerConfigError(f"--rate-hz = {args.rate_hz!r}: must be a number > 0")
    period_s = 1.0 / float(args.rate_hz)
    t0 = time.perf_counter()
    design = design_tube(config, drag_per_s_of(vehicle), period_s, disturbance)
    elapsed_s = time.perf_counter() - t0
    axes = [_axis_report(ax) for ax in design.axes]
    hyp = _hypotheses(design.axes[0], period_s)
    report = {
        "inputs": notes,
        "period_s": period_s,
        "initial_nominal": config.initial_nominal,
        "disturbance_model": config.mpc.disturbance_model,
        "ancillary": config.ancillary,
        "integral_weight": config.integral_weight if config.ancillary == "integral" else None,
        "computation_time_s": elapsed_s,
        "axes": axes,
        "paper_S_m": [-PAPER_S_M, PAPER_S_M],
        "paper_comparison_axis_x": hyp,
        "explanation": _explanation(axes[0], hyp),
    }
    if args.json:
        print(json.dumps(report, indent=2))
    else:
        _print_text(report)
    return 0


def _explanation(ax_x: dict[str, Any], hyp: list[dict[str, Any]]) -> str:
    ours = ax_x["S_position_m"]
    closest = min(
        hyp, key=lambda h: abs(max(abs(h["position_m"][0]), abs(h["position_m"][1])) - PAPER_S_M)
    )
    ratio = PAPER_S_M / max(abs(ours[0]), abs(ours[1]))
    c_lo, c_hi = closest["position_m"]
    symmetric = abs(c_lo + c_hi) <= 1e-3 * (c_hi - c_lo)
    return (
        f"Our S bounds the position error to [{ours[0]:.3f}, {ours[1]:.3f}] m, {ratio:.1f} times "
        f"tighter than the paper's [-{PAPER_S_M}, {PAPER_S_M}]. We read sigma as an acceleration "
        "(m/s^2) held over the control period, so it reaches the discrete state through B_d "
        f"(= {ax_x['B_d'][0]:.3g} m and {ax_x['B_d'][1]:.3g} m/s per m/s^2). The paper gives no "
        "unit for sigma, no control period for its design and no K, so its S cannot be rebuilt "
        "exactly; of the readings tried here the closest is "
        f"'{closest['case']}' (position {closest['position_m'][0]:.3f} .. "
        f"{closest['position_m'][1]:.3f} m), close to the paper's magnitude but not equal to it"
        f"{'' if symmetric else ' and not symmetric'}, so it is a guess, not a reconstruction. "
        + _centre_note(ax_x)
    )


def _centre_note(ax_x: dict[str, Any]) -> str:
    """Why S is (or is not) centred on zero, from its centre and W's mid-point."""
    mid = 0.5 * sum(ax_x["sigma_bounds_mps2"])
    c = ax_x["S_center"]
    if len(c) == 3:
        return (
            f"W is not centred (the mid-point of sigma's range is {mid:+.3g} m/s^2); with the "
            "integral ancillary law the steady error of that mid-point is zero in position and "
            f"velocity (S's centre is ({c[0]:+.2g}, {c[1]:+.2g}) there) and sits in the "
            f"integrator instead, z_c = {c[2]:+.4g} m s (K_z z_c = {ax_x['K_z'] * c[2]:+.3g} "
            "m/s^2 cancels it): the position bounds are symmetric."
        )
    return (
        "Our S is asymmetric because W is not centred (the mid-point of sigma's range is "
        f"{mid:+.3g} m/s^2): its centre is the steady error of that mid-point under the "
        "ancillary law."
    )


def _fmt_pair(p: list[float], unit: str) -> str:
    return f"[{p[0]:+.4f}, {p[1]:+.4f}] {unit}"


def _print_text(r: dict[str, Any]) -> None:
    print("Tube-MPC offline tube")
    for n in r["inputs"]:
        print(f"  {n}")
    print(
        f"  control period Ts = {r['period_s']:.6g} s, initial nominal: {r['initial_nominal']}, "
        f"disturbance model: {r['disturbance_model']}"
        + (" (W is the range of sigma - d_hat)" if r["disturbance_model"] == "input" else "")
    )
    if r["ancillary"] == "integral":
        print(
            "  ancillary law: integral, u = u_bar - K_x (x - x_bar) - K_z z, "
            "z+ = z + Ts (p - p_bar); error state e = (p - p_bar, v - v_bar, z), "
            f"integrator weight q_z = {r['integral_weight']:g} 1/(m^2 s^2)"
        )
    else:
        print("  ancillary law: proportional (the paper's), u = u_bar - K (x - x_bar)")
    print(f"  computation time: {r['computation_time_s'] * 1e3:.1f} ms (3 axes)")
    for a in r["axes"]:
        print(f"\naxis {a['axis']} (drag K/m = {a['drag_per_s']:.4g} 1/s)")
        print(f"  A_d = {np.array(a['A_d']).round(6).tolist()}  B_d = {np.round(a['B_d'], 6)}")
        k = a["K"]
        eig = ", ".join(f"{e:.4f}" for e in a["closed_loop_eigenvalues_abs"])
        if len(k) == 3:
            print(
                f"  A_aug = {np.array(a['A_aug']).round(6).tolist()}  "
                f"B_aug = {np.round(a['B_aug'], 6)}"
            )
            print(
                f"  K_aug = [{k[0]:.4f}, {k[1]:.4f}, {k[2]:.4f}]  (K_x = [{k[0]:.4f}, {k[1]:.4f}], "
                f"K_z = {k[2]:.4f}); |eig(A_aug - B_aug K_aug)| = {eig}"
            )
        else:
            print(
                f"  K = [{k[0]:.4f}, {k[1]:.4f}]  (u = u_bar - K (x - x_bar)); "
                f"|eig(A - B K)| = {eig}"
            )
        w0, w1 = a["W_endpoints"]
        print(
            f"  W = {'(B_d, 0)' if len(w0) == 3 else 'B_d'} "
            f"{_fmt_pair(a['sigma_bounds_mps2'], 'm/s^2')}: segment from "
            "("
            + ", ".join(f"{c:+.3e}" for c in w0)
            + ") to ("
            + ", ".join(f"{c:+.3e}" for c in w1)
            + ")"
        )
        integral = len(k) == 3
        print(
            f"  S: position error {_fmt_pair(a['S_position_m'], 'm')}, "
            f"velocity error {_fmt_pair(a['S_velocity_mps'], 'm/s')}"
            + (f", integrator {_fmt_pair(a['S_integrator_ms'], 'm s')}" if integral else "")
        )
        centre = ", ".join(f"{c:+.4e}" for c in a["S_center"])
        if integral:
            print(
                f"     centre ({centre}), {a['S_generators']} generators in (p, v, z); its "
                f"extreme points along {len(DIRECTIONS_3D)} directions (cube faces, edges, "
                "corners):"
            )
        else:
            print(
                f"     centre ({centre}), {a['S_generators']} generators, {a['S_vertices']} "
                f"vertices; the extreme ones along {MAX_PRINTED_VERTICES} directions:"
            )
        for v in a["S_vertices_sample"]:
            print("       (" + ", ".join(f"{c:+.5f}" for c in v) + ")")
        if integral:
            print(
                f"     projection onto (p, v): {a['S_pv_vertices']} vertices; the extreme ones "
                f"along {MAX_PRINTED_VERTICES} directions:"
            )
            for v in a["S_pv_vertices_sample"]:
                print(f"       ({v[0]:+.5f}, {v[1]:+.5f})")
        print(
            f"     epsilon = {a['epsilon']:.3e} (asked {a['epsilon_requested']:.1e}, inf-norm), "
            f"s = {a['mrpi_terms']} terms, alpha = {a['mrpi_alpha']:.3e}; inner estimate: "
            f"position {_fmt_pair(a['inner_position_m'], 'm')}"
        )
        print(
            f"  X: position {_fmt_pair(a['X_position_m'], 'm')}, velocity "
            f"{_fmt_pair(a['X_velocity_mps'], 'm/s')}"
        )
        print(
            f"  X_bar = X - {'proj_(p,v) S' if integral else 'S'}: position {_fmt_pair(a['X_bar_position_m'], 'm')}, velocity "
            f"{_fmt_pair(a['X_bar_velocity_mps'], 'm/s')}"
        )
        print(
            f"  U = {_fmt_pair(a['U_mps2'], 'm/s^2')}; -K S spans "
            f"{_fmt_pair(a['feedback_range_mps2'], 'm/s^2')}; "
            f"U_bar = U - (-K S) = {_fmt_pair(a['U_bar_mps2'], 'm/s^2')}"
        )
    print(f"\npaper: S = [-{PAPER_S_M}, {PAPER_S_M}]; the tube on x under other readings of sigma:")
    for h in r["paper_comparison_axis_x"]:
        print(
            f"  {h['case']}: position {_fmt_pair(h['position_m'], 'm')}, velocity "
            f"{_fmt_pair(h['velocity_mps'], 'm/s')}"
        )
    print(f"\n{r['explanation']}")
