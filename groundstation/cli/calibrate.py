"""``groundstation calibrate hover|disturbance|mocap LOG``: calibration values from a flight log.

- ``hover``: PX4's hover throttle (``[vehicle] hover_throttle`` of vehicle.toml) from the hover
  segments, and the thrust curve when the log spans enough throttle (printed: the vehicle model
  is linear in the throttle, so the curve is for information);
- ``disturbance``: the disturbance set W (``[sigma]`` of disturbance.toml) from the residuals of
  the per-axis model, with the stated quantile and margin; the tube is recomputed with the new
  W and the file is refused if the tube no longer fits the constraints;
- ``mocap``: the yaw offset between the mocap frame and PX4's frame (``[frame] yaw_offset_deg``
  of mocap.toml) from PX4's attitude telemetry vs the mocap attitude.

Each shows the change as a diff against the current file and writes only on confirmation at the
terminal or with ``--write``. The ``[source]`` table of the file records the log, the date and
the method (the previous method is kept in it for the values that did not change).
"""

from __future__ import annotations

import argparse
import difflib
import importlib
import json
import math
import re
import sys
import tempfile
import tomllib
from collections.abc import Callable
from datetime import date
from pathlib import Path
from typing import Any

from groundstation.analysis.arrays import LogArrays
from groundstation.analysis.calibrate import (
    INPUTS,
    estimate_disturbance,
    estimate_hover,
    estimate_yaw_offset,
    params_from_log,
)
from groundstation.config.calibration_loader import load_vehicle
from groundstation.edges.fleet_log import vehicle_view, vehicles
from groundstation.edges.mcap_log import read_log
from groundstation.errors import CalibrationError, ConfigError, UsageError


def register(subparsers: Any) -> None:
    """Add the ``calibrate`` command and its three sub-commands."""
    p = subparsers.add_parser(
        "calibrate",
        help="hover throttle, disturbance set W, mocap yaw offset from a flight log",
        description="Estimate a calibration value from LOG, show the change against the "
        "calibration file and write it on confirmation (or with --write).",
    )
    sub = p.add_subparsers(dest="calibrate_what", metavar="WHAT", required=True)

    def common(sp: argparse.ArgumentParser) -> None:
        sp.add_argument("log", metavar="LOG", help="MCAP log of the flight")
        sp.add_argument(
            "--calibration", default=None, help="calibration directory (default ./calibration)"
        )
        sp.add_argument("--write", action="store_true", help="write without asking")
        sp.add_argument(
            "--vehicle",
            default=None,
            metavar="NAME",
            help="a fleet log (a formation flight): the vehicle to calibrate from",
        )
        sp.set_defaults(func=run)

    common(sub.add_parser("hover", help="hover throttle (and thrust curve) -> vehicle.toml"))
    d = sub.add_parser("disturbance", help="disturbance set W -> disturbance.toml, tube recomputed")
    common(d)
    d.add_argument(
        "--quantile",
        type=float,
        default=0.995,
        help="bounds are the (1-p) and p quantiles of the residual (default 0.995)",
    )
    d.add_argument(
        "--margin",
        type=float,
        default=0.1,
        help="margin added on each side, a fraction of the quantile range (default 0.1)",
    )
    d.add_argument(
        "--input",
        choices=INPUTS,
        default="commanded",
        help="u in the residual: the commanded acceleration (default; what the Tube-MPC model "
        "sees) or the one the measured attitude and thrust produce",
    )
    common(sub.add_parser("mocap", help="mocap-to-PX4 yaw offset -> mocap.toml"))


def _calibration_dir(arg: str | None) -> Path:
    d = Path(arg) if arg is not None else Path("calibration")
    if not d.is_dir():
        raise UsageError(
            f"--calibration {d}: not a directory (the calibration files to update live there)"
        )
    return d


def _toml_string(s: str) -> str:
    return json.dumps(s, ensure_ascii=False)


def _toml_number(v: float) -> str:
    return repr(round(float(v), 6))


def _toml_vec(v: tuple[float, ...]) -> str:
    return "[" + ", ".join(_toml_number(c) for c in v) + "]"


def set_values(text: str, table: str, values: dict[str, str]) -> str:
    """``text`` with ``key = <literal>`` set in ``[table]``; trailing comments of numbers kept.

    A missing key is added at the end of the table, a missing table at the end of the file.
    """
    lines = text.splitlines()
    header = re.compile(r"^\s*\[\s*" + re.escape(table) + r"\s*\]\s*(#.*)?$")
    start = next((i for i, ln in enumerate(lines) if header.match(ln)), None)
    if start is None:
        lines += ["", f"[{table}]"] + [f"{k} = {v}" for k, v in values.items()]
        return "\n".join(lines) + "\n"
    end = next(
        (i for i in range(start + 1, len(lines)) if re.match(r"^\s*\[", lines[i])), len(lines)
    )
    todo = dict(values)
    for i in range(start + 1, end):
        m = re.match(r"^(\s*)([A-Za-z0-9_]+)(\s*=\s*)(.*)$", lines[i])
        if m is None or m.group(2) not in todo:
            continue
        key, rest = m.group(2), m.group(4)
        line = f"{m.group(1)}{key}{m.group(3)}{todo.pop(key)}"
        if not rest.lstrip().startswith(('"', "'")) and "#" in rest:
            # Keep the comment, in its column where the new value leaves room.
            column = lines[i].index("#", len(lines[i]) - len(rest))
            line += " " * max(1, column - len(line)) + "#" + rest.partition("#")[2]
        lines[i] = line
    insert_at = end
    while insert_at > start + 1 and not lines[insert_at - 1].strip():
        insert_at -= 1
    for k, v in todo.items():
        lines.insert(insert_at, f"{k} = {v}")
        insert_at += 1
    return "\n".join(lines) + "\n"


def _source_values(text: str, log: str, method: str, changed: str) -> dict[str, str]:
    """The new [source]: this method for ``changed``; the previous one for the rest."""
    try:
        old = tomllib.loads(text).get("source", {})
    except tomllib.TOMLDecodeError:
        old = {}
    prev = str(old.get("method", "")).strip()
    full = f"{changed}: {method} (log {log})"
    if prev:
        full += f"; other values: {prev}"
    return {
        "method": _toml_string(full),
        "date": _toml_string(date.today().isoformat()),
        "log": _toml_string(log),
    }


def _validated(path: Path, text: str, check: Callable[[Path], object]) -> None:
    """Run the file's own loader on the proposed text (a bad proposal is never written)."""
    with tempfile.TemporaryDirectory() as tmp:
        p = Path(tmp) / path.name
        p.write_text(text, encoding="utf-8")
        try:
            check(p)
        except ConfigError as exc:
            raise CalibrationError(
                f"{path}: the proposed values do not load ({str(exc).replace(str(p), path.name)}): not written"
            ) from None


def _confirm_and_write(path: Path, old: str, new: str, write: bool) -> bool:
    diff = list(
        difflib.unified_diff(
            old.splitlines(),
            new.splitlines(),
            f"{path} (current)",
            f"{path} (proposed)",
            lineterm="",
        )
    )
    if not diff:
        print(f"{path}: no change")
        return False
    print("\n".join(diff))
    if not write:
        if not sys.stdin.isatty():
            print(f"{path}: not written (no terminal to confirm on): run again with --write")
            return False
        answer = input(f"write {path}? [y/N] ").strip().lower()
        if answer not in ("y", "yes"):
            print(f"{path}: not written")
            return False
    path.write_text(new, encoding="utf-8")
    print(f"{path}: written")
    return True


def run(args: argparse.Namespace) -> int:
    """Estimate, show the change, write on confirmation."""
    what = args.calibrate_what
    if what == "hover":
        return _hover(args)
    if what == "disturbance":
        return _disturbance(args)
    if what == "mocap":
        return _mocap(args)
    raise UsageError(f"calibrate {what!r}: allowed hover, disturbance, mocap")


def _load(args: argparse.Namespace) -> LogArrays:
    """The log's arrays (the file read once): a fleet log's --vehicle (required there: each
    vehicle differs)."""
    raw = read_log(args.log)
    names = vehicles(raw)
    if names and args.vehicle is None:
        raise UsageError(
            f"{args.log}: a fleet log: give --vehicle NAME (vehicles: {', '.join(names)})"
        )
    return LogArrays(raw if args.vehicle is None else vehicle_view(raw, args.vehicle))


def _hover(args: argparse.Namespace) -> int:
    d = _calibration_dir(args.calibration)
    path = d / "vehicle.toml"
    if not path.is_file():
        raise CalibrationError(f"{path}: missing; calibrate hover updates an existing vehicle.toml")
    current, _ = load_vehicle(path)
    log = _load(args)
    # Mass and drag of the current file (what the estimate is written into).
    est = estimate_hover(log, params=current)
    print(
        f"hover throttle: {est.hover_throttle:.4f} (spread {est.spread:.4f}, {est.samples} ticks, "
        f"{est.hover_time_s:.1f} s of hover); current {current.hover_throttle:.4f}; "
        f"flown with {params_from_log(log).hover_throttle:.4f}"
    )
    if est.thrust_curve is not None:
        c = est.thrust_curve
        print(
            f"thrust curve: T = {c.c1_n:.4f} u + {c.c2_n:.4f} u^2 N (rms residual {c.rms_residual_n:.4f} N, "
            f"throttle {c.throttle_span[0]:.3f}-{c.throttle_span[1]:.3f}; the model uses the linear "
            "T = (u / u_hover) m g: for information)"
        )
    else:
        print(est.curve_note)
    old = path.read_text(encoding="utf-8")
    new = set_values(old, "vehicle", {"hover_throttle": _toml_number(est.hover_throttle)})
    new = set_values(
        new, "source", _source_values(old, str(args.log), est.method, "hover_throttle")
    )
    _validated(path, new, load_vehicle)
    _confirm_and_write(path, old, new, args.write)
    return 0


def _optional(module: str) -> Any:
    try:
        return importlib.import_module(module)
    except ModuleNotFoundError as exc:
        if exc.name != module:
            raise
        return None


def _disturbance(args: argparse.Namespace) -> int:
    d = _calibration_dir(args.calibration)
    path = d / "disturbance.toml"
    log = _load(args)
    try:
        est = estimate_disturbance(
            log, quantile=args.quantile, margin_fraction=args.margin, input_kind=args.input
        )
    except ValueError as exc:
        if isinstance(exc, ConfigError):
            raise
        raise UsageError(f"calibrate disturbance: {exc}") from None
    for i, axis in enumerate("xyz"):
        print(
            f"sigma_{axis}: W = [{est.lower_mps2[i]:+.4f}, {est.upper_mps2[i]:+.4f}] m/s^2 "
            f"(residual range [{est.residual_min_mps2[i]:+.4f}, {est.residual_max_mps2[i]:+.4f}])"
        )
    print(est.method)
    old = path.read_text(encoding="utf-8") if path.is_file() else ""
    cfg_mod = _optional("groundstation.config.controller_config")
    loader = getattr(cfg_mod, "load_disturbance", None) if cfg_mod is not None else None
    new = _disturbance_text(str(args.log), est, loader)
    if loader is not None:
        _validated(path, new, loader)
    tube_lines = _tube_change(d, path, old, new, log, loader)
    for line in tube_lines:
        print(line)
    _confirm_and_write(path, old, new, args.write)
    return 0


def _disturbance_text(log: str, est: Any, loader: Any) -> str:
    note = f"from log {log} on {date.today().isoformat()}: {est.method}"
    head = [
        "# Bound of the position-loop disturbance sigma_D per world axis (ENU x, y, z), m/s^2.",
        "#",
        "# sigma_D enters the translational model as an acceleration: V' = R F / m + G - (K_D / m) V + sigma_D.",
        "# The tube-MPC's one-step disturbance set per axis is W = B_d [lower, upper].",
        "#",
        f"# Estimated by `groundstation calibrate disturbance` on {date.today().isoformat()} from {log}:",
        f"# {est.method}.",
        "",
        "[sigma]",
        f"lower_mps2 = {_toml_vec(est.lower_mps2)}",
        f"upper_mps2 = {_toml_vec(est.upper_mps2)}",
        f"note = {_toml_string(note)}",
    ]
    source = _source_values("", log, est.method, "sigma")
    with_source = (
        "\n".join(head + ["", "[source]"] + [f"{k} = {v}" for k, v in source.items()]) + "\n"
    )
    if loader is None:
        return with_source
    # The loader defines the format: keep [source] only if it accepts one (else the provenance
    # is in the note and the comments).
    with tempfile.TemporaryDirectory() as tmp:
        p = Path(tmp) / "disturbance.toml"
        p.write_text(with_source, encoding="utf-8")
        try:
            loader(p)
        except ConfigError as exc:
            if "source" in str(exc):
                return "\n".join(head) + "\n"
    return with_source


def _tube_change(d: Path, path: Path, old: str, new: str, log: Any, loader: Any) -> list[str]:
    """Recompute the tube with the current and the proposed W (if the tube module exists)."""
    tube_mod = _optional("groundstation.core.tube")
    cfg_mod = _optional("groundstation.config.controller_config")
    if tube_mod is None or cfg_mod is None or loader is None:
        return ["tube: groundstation.core.tube not available: not recomputed"]
    from groundstation.config.fields import load_table
    from groundstation.core.controllers.mpc_config import TubeMpcConfig
    from groundstation.core.controllers.registry import drag_per_s
    from groundstation.errors import ControllerConfigError

    ctl = d / "controllers.toml"
    table = (
        load_table(ctl, ControllerConfigError).optional_table("tube_mpc") if ctl.is_file() else None
    )
    config = cfg_mod.load_tube_mpc_config(table) if table is not None else TubeMpcConfig()
    vehicle = d / "vehicle.toml"
    params = load_vehicle(vehicle)[0] if vehicle.is_file() else params_from_log(log)
    rate = float(log.metadata.get("mission", {}).get("rate_hz", "30.0"))
    lines = []
    for label, text in (("current", old), ("proposed", new)):
        if not text:
            continue
        with tempfile.TemporaryDirectory() as tmp:
            p = Path(tmp) / "disturbance.toml"
            p.write_text(text, encoding="utf-8")
            try:
                w = loader(p)
                design = tube_mod.design_tube(config, drag_per_s(params), 1.0 / rate, w)
            except ConfigError as exc:
                if label == "proposed":
                    raise CalibrationError(
                        f"{path}: with the proposed W the tube does not fit: "
                        f"{str(exc).replace(str(p), path.name)}: not written"
                    ) from None
                lines.append(f"tube ({label} W): {exc}")
                continue
        h = design.tube_halfwidth_m
        lines.append(
            f"tube ({label} W) at {rate:g} Hz: position half-width x {h[0]:.4f}, y {h[1]:.4f}, "
            f"z {h[2]:.4f} m"
        )
    return lines


def _wrap_deg(a: float) -> float:
    w = math.fmod(a + 180.0, 360.0)
    return (w + 360.0 if w < 0 else w) - 180.0


def _mocap(args: argparse.Namespace) -> int:
    d = _calibration_dir(args.calibration)
    path = d / "mocap.toml"
    if not path.is_file():
        raise CalibrationError(f"{path}: missing; calibrate mocap updates an existing mocap.toml")
    old = path.read_text(encoding="utf-8")
    try:
        current = float(tomllib.loads(old)["frame"]["yaw_offset_deg"])
    except (tomllib.TOMLDecodeError, KeyError, TypeError, ValueError):
        raise CalibrationError(f"{path}: frame.yaw_offset_deg is missing or not a number") from None
    log = _load(args)
    est = estimate_yaw_offset(log)
    print(
        f"PX4 frame = mocap world turned by {est.offset_deg:+.3f} deg about up (spread "
        f"{est.spread_deg:.3f} deg, residual tilt {est.residual_tilt_deg:.3f} deg, {est.samples} samples)"
    )
    if est.residual_tilt_deg > 5.0:
        print(
            "warning: the frames differ by more than a yaw (check [frame] up_axis): the yaw alone "
            "will not align them"
        )
    new_offset = _wrap_deg(current + est.offset_deg)
    print(f"yaw_offset_deg: {current:.3f} -> {new_offset:.3f} (mocap axes onto PX4's ENU)")
    new = set_values(old, "frame", {"yaw_offset_deg": _toml_number(new_offset)})
    new = set_values(
        new, "source", _source_values(old, str(args.log), est.method, "yaw_offset_deg")
    )
    mocap_cfg = _optional("groundstation.config.mocap_config")
    if mocap_cfg is not None:
        # [zenoh.tls] paths are relative to the real directory, not the temporary copy's.
        _validated(path, new, lambda p: mocap_cfg.load_mocap_config(p, base_dir=path.parent))
    _confirm_and_write(path, old, new, args.write)
    return 0
