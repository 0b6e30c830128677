"""The [tube_mpc_dob] and [tube_mpc_adaptive] tables of calibration/controllers.toml.

Both controllers take the nominal problem (horizons, weights, limits, solver, tube numerics)
from [tube_mpc]; these tables hold only what is their own. Every key has the default of its
dataclass; unknown keys and bad values are one-line errors naming file, field, value, allowed.
"""

from __future__ import annotations

from groundstation.config.fields import Table, show
from groundstation.core import limits as lim
from groundstation.core.adaptive_tube import AdaptiveTubeConfig
from groundstation.core.controllers.tube_mpc_dob import TubeMpcDobConfig


def _prefix(table: Table) -> str:
    return f"{table.source}: {table.field_name('')}"


def load_tube_mpc_dob_config(table: Table) -> TubeMpcDobConfig:
    """[tube_mpc_dob] -> TubeMpcDobConfig."""
    d = TubeMpcDobConfig()
    cfg = TubeMpcDobConfig(
        observer_bandwidth_radps=table.number(
            "observer_bandwidth_radps", d.observer_bandwidth_radps, positive=True
        ),
        rate_bound_mps3=table.number("rate_bound_mps3", d.rate_bound_mps3, nonnegative=True),
        jump_width_mps2=table.number("jump_width_mps2", d.jump_width_mps2, nonnegative=True),
        source=_prefix(table),
    )
    table.done()
    return cfg


def load_tube_mpc_adaptive_config(table: Table) -> AdaptiveTubeConfig:
    """[tube_mpc_adaptive] -> AdaptiveTubeConfig.

    The residual mean's span is a time (``residual_average_s``), so it means the same at every
    control rate; a file still giving it in steps is refused with what to write instead.
    """
    d = AdaptiveTubeConfig()
    if table.has("residual_average_steps"):
        n = table.raw("residual_average_steps")
        hint = f"{n / 30.0:.4g}" if isinstance(n, int) and not isinstance(n, bool) else "n / 30"
        raise table.fail(
            f"{table.field_name('residual_average_steps')} = {show(n)}: a span in steps, "
            f"replaced by a time: write residual_average_s = {hint} instead (n steps at 30 Hz; "
            f"n / f at rate_hz f), {lim.RESIDUAL_AVERAGE_S.allowed}"
        )
    cfg = AdaptiveTubeConfig(
        window_s=table.number("window_s", d.window_s, positive=True),
        margin_fraction=table.number("margin_fraction", d.margin_fraction, nonnegative=True),
        margin_mps2=table.number("margin_mps2", d.margin_mps2, nonnegative=True),
        recompute_every_s=table.number("recompute_every_s", d.recompute_every_s, positive=True),
        residual_average_s=table.number(
            "residual_average_s", d.residual_average_s, bound=lim.RESIDUAL_AVERAGE_S
        ),
        source=_prefix(table),
    )
    table.done()
    return cfg
