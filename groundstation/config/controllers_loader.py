"""calibration/controllers.toml -> ControllersConfig: one table per controller, the estimator and
the vehicle-side attitude loops. Every table is optional; a missing one takes the defaults (the
paper's values where the paper gives them), a present one is validated key by key.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

from groundstation.config.attitude_config import load_cfo_mcc_config
from groundstation.config.controller_config import load_mpc_config, load_tube_mpc_config
from groundstation.config.fields import Table, parse_table, read_text
from groundstation.config.observer_config import (
    load_tube_mpc_adaptive_config,
    load_tube_mpc_dob_config,
)
from groundstation.core import limits as lim
from groundstation.core.attitude.px4_like import Px4AttitudeConfig
from groundstation.core.controllers.lqr import LqrConfig
from groundstation.core.controllers.pid import PidConfig
from groundstation.core.controllers.suite import ControllersConfig
from groundstation.core.estimator import EstimatorConfig
from groundstation.errors import ControllerConfigError


def _vec3(
    t: Table, key: str, default: tuple[float, float, float], bound: lim.Bound = lim.GAIN
) -> tuple[float, float, float]:
    return t.vec3(key, list(default), bound=bound)


def _pid(t: Table) -> PidConfig:
    d = PidConfig()
    c = PidConfig(
        pos_p=_vec3(t, "pos_p", d.pos_p),
        vel_p=_vec3(t, "vel_p", d.vel_p),
        vel_i=_vec3(t, "vel_i", d.vel_i),
        vel_d=_vec3(t, "vel_d", d.vel_d),
        max_speed_mps=t.number(
            "max_speed_mps", d.max_speed_mps, positive=True, bound=lim.SPEED_LIMIT_MPS
        ),
        max_accel_mps2=t.number(
            "max_accel_mps2", d.max_accel_mps2, positive=True, bound=lim.ACCEL_LIMIT_MPS2
        ),
    )
    t.done()
    _validate(t, c.validate)
    return c


def _lqr(t: Table) -> LqrConfig:
    d = LqrConfig()
    q = t.vector("q_diag", 2, list(d.q_diag))
    c = LqrConfig(
        q_diag=(q[0], q[1]),
        r=t.number("r", d.r),
        max_accel_mps2=t.number("max_accel_mps2", d.max_accel_mps2),
    )
    t.done()
    _validate(t, c.validate)
    # Signs first (the config's own messages), then the documented bounds.
    if not all(lim.WEIGHT.contains(v) for v in c.q_diag):
        raise t.error("q_diag", list(c.q_diag), f"every weight {lim.WEIGHT.allowed}")
    if not lim.POSITIVE_WEIGHT.contains(c.r):
        raise t.error("r", c.r, lim.POSITIVE_WEIGHT.allowed)
    if not lim.ACCEL_LIMIT_MPS2.contains(c.max_accel_mps2):
        raise t.error("max_accel_mps2", c.max_accel_mps2, lim.ACCEL_LIMIT_MPS2.allowed)
    return c


def _estimator(t: Table) -> EstimatorConfig:
    d = EstimatorConfig()
    c = EstimatorConfig(
        position_std_m=t.number("position_std_m", d.position_std_m, positive=True, bound=lim.STD_M),
        accel_psd=t.number("accel_psd", d.accel_psd, positive=True, bound=lim.ACCEL_PSD),
        initial_velocity_std_mps=t.number(
            "initial_velocity_std_mps", d.initial_velocity_std_mps, positive=True, bound=lim.STD_MPS
        ),
    )
    t.done()
    return c


def _px4_attitude(t: Table) -> Px4AttitudeConfig:
    d = Px4AttitudeConfig()
    rate_hz = t.number("rate_hz", d.rate_hz, min_value=250.0)
    if not lim.divides_physics_rate(rate_hz):
        raise t.error(
            "rate_hz",
            rate_hz,
            f"must divide the sim physics rate {lim.SIM_PHYSICS_HZ:g} Hz "
            f"(allowed: {lim.physics_rate_divisors(250.0)})",
        )
    c = Px4AttitudeConfig(
        rate_hz=rate_hz,
        angle_p=_vec3(t, "angle_p", d.angle_p),
        rate_p=_vec3(t, "rate_p", d.rate_p),
        rate_i=_vec3(t, "rate_i", d.rate_i),
        rate_d=_vec3(t, "rate_d", d.rate_d),
        integrator_limit=_vec3(t, "integrator_limit", d.integrator_limit),
        max_rate_radps=_vec3(t, "max_rate_radps", d.max_rate_radps, lim.RATE_LIMIT_RADPS),
        max_torque_nm=(
            t.vec3("max_torque_nm", bound=lim.TORQUE_NM) if t.has("max_torque_nm") else None
        ),
    )
    t.done()
    _validate(t, c.validate)
    return c


def _validate(t: Table, check: object) -> None:
    """Run a config's own validation, prefixing the file name to its message."""
    try:
        check()  # type: ignore[operator]
    except ControllerConfigError as exc:
        raise ControllerConfigError(f"{t.source}: {exc}") from None


def _from_table(t: Table, text: str, merged: Mapping[str, Table]) -> ControllersConfig:
    """``merged``: tables replaced by an airframe's (see :func:`load_controllers`)."""
    d = ControllersConfig()
    pid, lqr, est, att, cfo, mpc, tube = (
        merged[n] if n in merged else t.optional_table(n)
        for n in ("pid", "lqr", "estimator", "px4_attitude", "cfo_mcc", "mpc", "tube_mpc")
    )
    cfg = ControllersConfig(
        pid=_pid(pid) if pid else d.pid,
        lqr=_lqr(lqr) if lqr else d.lqr,
        estimator=_estimator(est) if est else d.estimator,
        px4_attitude=_px4_attitude(att) if att else d.px4_attitude,
        cfo_mcc=load_cfo_mcc_config(cfo) if cfo else d.cfo_mcc,
        mpc=load_mpc_config(mpc) if mpc else d.mpc,
        tube_mpc=load_tube_mpc_config(tube) if tube else d.tube_mpc,
        tube_mpc_dob=load_tube_mpc_dob_config(dob)
        if (dob := t.optional_table("tube_mpc_dob"))
        else d.tube_mpc_dob,
        tube_mpc_adaptive=load_tube_mpc_adaptive_config(ad)
        if (ad := t.optional_table("tube_mpc_adaptive"))
        else d.tube_mpc_adaptive,
        text=text,
    )
    t.done()
    return cfg


def load_controllers(
    path: str | Path,
    airframe_tables: Mapping[str, Mapping[str, Any]] | None = None,
    airframe_source: str = "",
) -> ControllersConfig:
    """Read and validate calibration/controllers.toml.

    ``airframe_tables`` are the airframe file's own ``[px4_attitude]`` / ``[cfo_mcc]`` tables
    (``config/calibration_loader.Airframe.loop_tables``, from ``airframe_source``): their keys
    replace this file's, then the merged tables are validated as one (errors name both files).
    """
    text = read_text(path, ControllerConfigError)
    return parse_controllers(text, str(path), airframe_tables, airframe_source)


def parse_controllers(
    text: str,
    source: str,
    airframe_tables: Mapping[str, Mapping[str, Any]] | None = None,
    airframe_source: str = "",
) -> ControllersConfig:
    """Validate controllers TOML text (``airframe_tables`` as for :func:`load_controllers`)."""
    t = parse_table(text, source, ControllerConfigError)
    merged: dict[str, Table] = {}
    for name, overrides in (airframe_tables or {}).items():
        base = t.raw(name) if t.has(name) else {}
        data = {**(base if isinstance(base, dict) else {}), **overrides}
        merged[name] = Table(
            data, f"{source} with {airframe_source}", f"{name}.", ControllerConfigError
        )
    return _from_table(t, text, merged)
