"""Reading the attitude-loop configs from ``calibration/controllers.toml`` (one table each).

``[cfo_mcc]``::

    a_h_radps = 30.0            # HOD bandwidth, rad/s
    a_c_radps = 60.0            # CFO bandwidth, rad/s
    k_p_per_s2 = 225.0          # law angle gain, 1/s^2
    k_d_per_s = 30.0            # law rate gain, 1/s
    rate_hz = 250.0             # attitude-loop rate, Hz
    torque_limit_nm = [0.1, 0.1, 0.03]   # optional: |torque| per body axis x, y, z, N m
                                # (default: the airframe's vehicle max_torque_nm)
    hod_form = "binomial"       # optional: "binomial" (default) or "paper" (marginally stable)
"""

from __future__ import annotations

from groundstation.config.fields import Table
from groundstation.core import limits as lim
from groundstation.core.attitude.cfo_mcc import HOD_FORMS, CfoMccConfig
from groundstation.errors import ControllerConfigError

CFO_MCC_MIN_RATE_HZ = 100.0
"""Slowest CFO-MCC loop rate allowed, Hz (the observers are discretized at 1 / rate_hz)."""


def load_cfo_mcc_config(table: Table) -> CfoMccConfig:
    """The ``[cfo_mcc]`` table (already selected, e.g. ``root.table("cfo_mcc")``) -> config.

    Every field but ``hod_form`` and ``torque_limit_nm`` is required; unknown keys are errors. Cross-field checks (the
    sampled loop's stability at ``rate_hz``) come from :class:`CfoMccConfig` and are re-raised
    with the file name, still one line.
    """
    a_h = table.number("a_h_radps", positive=True, bound=lim.BANDWIDTH_RADPS)
    a_c = table.number("a_c_radps", positive=True, bound=lim.BANDWIDTH_RADPS)
    k_p = table.number("k_p_per_s2", positive=True, bound=lim.POSITIVE_WEIGHT)
    k_d = table.number("k_d_per_s", positive=True, bound=lim.POSITIVE_WEIGHT)
    rate = table.number("rate_hz", positive=True)
    if not lim.divides_physics_rate(rate) or rate < CFO_MCC_MIN_RATE_HZ:
        raise table.error(
            "rate_hz",
            rate,
            f"must divide the sim physics rate {lim.SIM_PHYSICS_HZ:g} Hz and be >= "
            f"{CFO_MCC_MIN_RATE_HZ:g} Hz (allowed: {lim.physics_rate_divisors(CFO_MCC_MIN_RATE_HZ)})",
        )
    limit = table.vec3("torque_limit_nm") if table.has("torque_limit_nm") else None
    if limit is not None and not all(c > 0.0 for c in limit):
        raise table.error("torque_limit_nm", list(limit), "every component must be > 0 (N m)")
    if limit is not None and not all(lim.TORQUE_NM.contains(c) for c in limit):
        raise table.error(
            "torque_limit_nm", list(limit), f"every component {lim.TORQUE_NM.allowed}"
        )
    form = table.string("hod_form", "binomial", choices=HOD_FORMS)
    table.done()
    try:
        return CfoMccConfig(
            a_h_radps=a_h,
            a_c_radps=a_c,
            k_p_per_s2=k_p,
            k_d_per_s=k_d,
            rate_hz=rate,
            torque_limit_nm=limit,
            hod_form=form,
        )
    except ControllerConfigError as exc:
        raise ControllerConfigError(f"{table.source}: {exc}") from None
