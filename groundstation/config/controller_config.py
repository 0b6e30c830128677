"""Loading the [mpc] and [tube_mpc] tables of calibration/controllers.toml and the disturbance
bound of calibration/disturbance.toml into typed, validated objects.

Usage (the lead's loader owns the file; these read one table each)::

    t = load_table("calibration/controllers.toml", ControllerConfigError)
    mpc = load_mpc_config(t.table("mpc"))
    tube = load_tube_mpc_config(t.table("tube_mpc"))
    w = load_disturbance("calibration/disturbance.toml")

Horizons, weights and limits are required keys (no silent physical defaults); solver settings,
the cost variants and the tube's numerical settings default to the values of
``core/controllers/mpc_config.py``. Every error is one line naming file, field, value, allowed.
"""

from __future__ import annotations

from pathlib import Path

from groundstation.config.fields import REQUIRED, Table, load_table, parse_table
from groundstation.core import limits as lim
from groundstation.core.controllers.mpc_config import (
    ANCILLARY_LAWS,
    DISTURBANCE_MODELS,
    INITIAL_NOMINAL_MODES,
    INPUT_REFERENCES,
    TERMINAL_COSTS,
    Matrix2,
    MpcConfig,
    OsqpSettings,
    TubeMpcConfig,
)
from groundstation.core.tube import DisturbanceSet
from groundstation.errors import CalibrationError


def _prefix(table: Table) -> str:
    return f"{table.source}: {table.field_name('')}"


def _matrix2(table: Table, key: str) -> Matrix2:
    a, b, c, d = table.vector(key, 4, bound=lim.WEIGHT)
    return ((a, b), (c, d))


def _int(table: Table, key: str, default: object, bounds: tuple[int, int]) -> int:
    return table.integer(key, default, min_value=bounds[0], max_value=bounds[1])


def _osqp(table: Table | None) -> OsqpSettings:
    d = OsqpSettings()
    if table is None:
        return d
    s = OsqpSettings(
        eps_abs=table.number("eps_abs", d.eps_abs, positive=True, bound=lim.SOLVER_EPS),
        eps_rel=table.number("eps_rel", d.eps_rel, positive=True, bound=lim.SOLVER_EPS),
        max_iter=_int(table, "max_iter", d.max_iter, lim.SOLVER_MAX_ITER),
        polishing=table.boolean("polishing", d.polishing),
        refine_active_set=table.boolean("refine_active_set", d.refine_active_set),
        warm_starting=table.boolean("warm_starting", d.warm_starting),
        rho=table.number("rho", d.rho, positive=True, bound=lim.SOLVER_RHO),
        adaptive_rho=table.boolean("adaptive_rho", d.adaptive_rho),
        time_limit_s=table.number(
            "time_limit_s", d.time_limit_s, nonnegative=True, bound=lim.SOLVER_TIME_S
        ),
    )
    table.done()
    return s


def _mpc_from(table: Table) -> MpcConfig:
    d = MpcConfig()
    return MpcConfig(
        horizon_np=_int(table, "horizon_np", REQUIRED, lim.HORIZON_STEPS),
        control_horizon_nc=_int(table, "control_horizon_nc", REQUIRED, lim.HORIZON_STEPS),
        # the rate the step counts are stated at (a mission's control rate range)
        design_rate_hz=table.number(
            "design_rate_hz", d.design_rate_hz, min_value=1.0, max_value=500.0
        ),
        q=_matrix2(table, "q"),
        r=table.number("r", positive=True, bound=lim.POSITIVE_WEIGHT),
        u_max_mps2=table.number("u_max_mps2", positive=True, bound=lim.ACCEL_LIMIT_MPS2),
        v_max_mps=table.number("v_max_mps", positive=True, bound=lim.SPEED_LIMIT_MPS),
        terminal_cost=table.string("terminal_cost", d.terminal_cost, choices=TERMINAL_COSTS),
        input_reference=table.string(
            "input_reference", d.input_reference, choices=INPUT_REFERENCES
        ),
        disturbance_model=table.string(
            "disturbance_model", d.disturbance_model, choices=DISTURBANCE_MODELS
        ),
        disturbance_filter_gain=table.number(
            "disturbance_filter_gain",
            d.disturbance_filter_gain,
            positive=True,
            max_value=1.0,
            bound=lim.FILTER_GAIN,
        ),
        osqp=_osqp(table.optional_table("osqp")),
        source=_prefix(table),
    )


def load_mpc_config(table: Table) -> MpcConfig:
    """The [mpc] table -> MpcConfig (unknown keys are errors)."""
    cfg = _mpc_from(table)
    table.done()
    return cfg


def load_tube_mpc_config(table: Table) -> TubeMpcConfig:
    """The [tube_mpc] table (the [mpc] keys plus the tube's) -> TubeMpcConfig."""
    mpc = _mpc_from(table)
    d = TubeMpcConfig()
    cfg = TubeMpcConfig(
        mpc=mpc,
        initial_nominal=table.string(
            "initial_nominal", d.initial_nominal, choices=INITIAL_NOMINAL_MODES
        ),
        ancillary_q=_matrix2(table, "ancillary_q") if table.has("ancillary_q") else None,
        ancillary_r=(
            table.number("ancillary_r", positive=True, bound=lim.POSITIVE_WEIGHT)
            if table.has("ancillary_r")
            else None
        ),
        ancillary=table.string("ancillary", d.ancillary, choices=ANCILLARY_LAWS),
        ancillary_integral_weight=(
            table.number("ancillary_integral_weight", positive=True, bound=lim.POSITIVE_WEIGHT)
            if table.has("ancillary_integral_weight")
            else None
        ),
        mrpi_epsilon=table.number(
            "mrpi_epsilon", d.mrpi_epsilon, positive=True, bound=lim.MRPI_EPSILON
        ),
        mrpi_max_terms=_int(table, "mrpi_max_terms", d.mrpi_max_terms, lim.MRPI_MAX_TERMS),
        source=_prefix(table),
    )
    table.done()
    return cfg


def load_disturbance(path: str | Path) -> DisturbanceSet:
    """calibration/disturbance.toml -> DisturbanceSet (the bound of sigma per axis, m/s^2)."""
    return _disturbance_from(load_table(path, CalibrationError), str(path))


def parse_disturbance(text: str, source: str) -> DisturbanceSet:
    """Validate disturbance TOML text (``source`` names it in errors)."""
    return _disturbance_from(parse_table(text, source, CalibrationError), source)


def _disturbance_from(root: Table, path: str) -> DisturbanceSet:
    t = root.table("sigma")
    lower = t.vec3("lower_mps2", bound=lim.SIGMA_BOUND_MPS2)
    upper = t.vec3("upper_mps2", bound=lim.SIGMA_BOUND_MPS2)
    for i, axis in enumerate("xyz"):
        if lower[i] > upper[i]:
            raise t.error(
                "lower_mps2",
                list(lower),
                f"the set W is empty on {axis} ({lower[i]} > upper {upper[i]}); "
                "allowed: lower <= upper per axis",
            )
    note = t.string("note")
    t.done()
    root.done()
    return DisturbanceSet(
        sigma_lower_mps2=lower, sigma_upper_mps2=upper, note=note, origin=str(path)
    )
