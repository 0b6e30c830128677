"""Arming checks (pure): what must hold before the state machine may arm, and PX4 parameters
that make offboard in a mocap lab unsafe."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

PX4_PARAMS = ("COM_OF_LOSS_T", "COM_OBL_RC_ACT", "EKF2_EV_CTRL", "EKF2_HGT_REF", "EKF2_EV_DELAY")
"""The PX4 parameters read back before arming."""


@dataclass(frozen=True)
class PreflightConfig:
    """Thresholds of the arming checks."""

    ev_agreement_m: float = 0.25
    """PX4's local position must agree with mocap (horizontally) this well to count as fused, m."""
    local_position_max_age_s: float = 0.5
    """PX4's newest LOCAL_POSITION_NED must be younger than this, s."""
    min_battery_pct: float = 20.0
    """Arming is refused below this battery level, %."""


@dataclass(frozen=True)
class PreflightFacts:
    """What the service knows at one instant that arming depends on."""

    link_up: bool
    """PX4 heartbeat fresh."""
    mocap_fresh: bool
    """A pose newer than the staleness limit."""
    mocap_window_full: bool
    """The mocap rate has been measured over a full window."""
    mocap_rate_ok: bool
    """The measured mocap rate is at least ``mocap_min_rate_hz``."""
    mocap_rate_hz: float
    """The measured mocap rate, Hz."""
    mocap_min_rate_hz: float
    """The lowest acceptable mocap rate, Hz."""
    origin_sent: bool
    """PX4 acknowledged the global origin."""
    params_done: bool
    """The PX4 parameters have been read back."""
    local_position_t_s: float | None
    """Service-clock time of PX4's newest LOCAL_POSITION_NED (None: none yet), s."""
    local_position_xy_m: npt.NDArray[np.float64] | None
    """Its horizontal position, world ENU, m."""
    mocap_xy_m: npt.NDArray[np.float64] | None
    """The newest pose's horizontal position, world ENU, m."""
    battery_fraction: float | None
    """Battery remaining in [0, 1] (None or negative: unknown)."""


def preflight_refusal(c: PreflightConfig, f: PreflightFacts, now_s: float) -> str:
    """Why arming must wait ('' if every check passes)."""
    if not f.link_up:
        return "no PX4 heartbeat"
    if not f.mocap_fresh:
        return "no fresh mocap"
    if not f.mocap_window_full:
        return "mocap rate not measured yet (stream younger than its rate window)"
    if not f.mocap_rate_ok:
        return f"mocap rate {f.mocap_rate_hz:.0f} Hz below {f.mocap_min_rate_hz:.0f} Hz"
    if not f.origin_sent:
        return "global origin not set yet"
    if not f.params_done:
        return "PX4 parameters not read yet"
    if (
        f.local_position_t_s is None
        or f.local_position_xy_m is None
        or now_s - f.local_position_t_s > c.local_position_max_age_s
        or f.mocap_xy_m is None
    ):
        return "PX4 reports no local position (external vision not fused)"
    d = float(np.linalg.norm(f.local_position_xy_m - f.mocap_xy_m))
    if d > c.ev_agreement_m:
        return f"PX4 local position {d:.2f} m from mocap (vision not fused yet)"
    bat = f.battery_fraction
    if bat is not None and bat >= 0 and 100 * bat < c.min_battery_pct:
        return f"battery {100 * bat:.0f} % below {c.min_battery_pct:.0f} %"
    return ""


def check_px4_params(params: dict[str, float]) -> list[str]:
    """Warnings for PX4 parameters that make offboard in a mocap lab unsafe or not work."""
    w = []
    if "COM_OF_LOSS_T" in params and params["COM_OF_LOSS_T"] > 1.0:
        w.append(
            f"COM_OF_LOSS_T = {params['COM_OF_LOSS_T']:g} s: offboard loss is detected late (want <= 1 s)"
        )
    if "COM_OBL_RC_ACT" in params and int(params["COM_OBL_RC_ACT"]) not in (4, 7):
        w.append(
            f"COM_OBL_RC_ACT = {params['COM_OBL_RC_ACT']:g}: offboard-loss action is not Land (4)"
        )
    if "EKF2_EV_CTRL" in params and (int(params["EKF2_EV_CTRL"]) & 3) != 3:
        w.append(
            f"EKF2_EV_CTRL = {params['EKF2_EV_CTRL']:g}: EKF2 does not fuse vision position (want bits 0 and 1)"
        )
    if "EKF2_HGT_REF" in params and int(params["EKF2_HGT_REF"]) != 3:
        w.append(f"EKF2_HGT_REF = {params['EKF2_HGT_REF']:g}: height reference is not vision (3)")
    if "EKF2_EV_DELAY" in params and params["EKF2_EV_DELAY"] > 50.0:
        w.append(
            f"EKF2_EV_DELAY = {params['EKF2_EV_DELAY']:g} ms: larger than a mocap link's delay"
        )
    return w
