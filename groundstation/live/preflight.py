"""Arming checks (pure): what must hold before the state machine may arm, and PX4 parameters
that make offboard in a mocap lab unsafe."""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum

import numpy as np
import numpy.typing as npt

PX4_PARAMS = (
    "EKF2_EV_CTRL",
    "EKF2_HGT_REF",
    "EKF2_EV_NOISE_MD",
    "EKF2_EVP_NOISE",
    "EKF2_EVV_NOISE",
    "EKF2_EV_DELAY",
    "COM_OBL_RC_ACT",
    "COM_OF_LOSS_T",
)
"""The PX4 parameters read back before arming (the README's "Flying a real PX4" says why each)."""


class PreflightCondition(StrEnum):
    """What arming waits for: the identity of a refusal, whatever numbers its text carries."""

    LINK = "link"
    ARMED_ELSEWHERE = "armed_elsewhere"
    MOCAP_FRESH = "mocap_fresh"
    MOCAP_RATE_MEASURED = "mocap_rate_measured"
    MOCAP_RATE = "mocap_rate"
    ORIGIN = "origin"
    PARAMS_READ = "params_read"
    PARAMS_SAFE = "params_safe"
    LOCAL_POSITION = "local_position"
    VISION_FUSED = "vision_fused"
    BATTERY = "battery"


@dataclass(frozen=True)
class PreflightRefusal:
    """Why arming must wait."""

    condition: PreflightCondition
    """Which check fails (compare these, not texts)."""
    text: str
    """What to tell the operator (may carry a measured value)."""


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
    armed_elsewhere: bool = False
    """PX4 is armed while this run has not armed it (a restarted ground station finds its
    predecessor's flight, now PX4's to land; or another GCS armed it)."""
    param_refusal: str = ""
    """Why a PX4 parameter makes flight unsafe ('' if none does; see :func:`px4_param_findings`)."""


def preflight_check(c: PreflightConfig, f: PreflightFacts, now_s: float) -> PreflightRefusal | None:
    """The first check that fails at ``now_s`` (None if every check passes)."""
    C = PreflightCondition
    if not f.link_up:
        return PreflightRefusal(C.LINK, "no PX4 heartbeat")
    if f.armed_elsewhere:
        return PreflightRefusal(
            C.ARMED_ELSEWHERE,
            "PX4 is armed, not by this run (a previous run's flight?): waiting for PX4 to land "
            "and disarm",
        )
    if not f.mocap_fresh:
        return PreflightRefusal(C.MOCAP_FRESH, "no fresh mocap")
    if not f.mocap_window_full:
        return PreflightRefusal(
            C.MOCAP_RATE_MEASURED,
            "mocap rate not measured yet (stream younger than its rate window)",
        )
    if not f.mocap_rate_ok:
        return PreflightRefusal(
            C.MOCAP_RATE,
            f"mocap rate {f.mocap_rate_hz:.0f} Hz below {f.mocap_min_rate_hz:.0f} Hz",
        )
    if not f.origin_sent:
        return PreflightRefusal(C.ORIGIN, "global origin not set yet")
    if not f.params_done:
        return PreflightRefusal(C.PARAMS_READ, "PX4 parameters not read yet")
    if f.param_refusal:
        return PreflightRefusal(C.PARAMS_SAFE, f"unsafe PX4 parameter: {f.param_refusal}")
    if (
        f.local_position_t_s is None
        or f.local_position_xy_m is None
        or now_s - f.local_position_t_s > c.local_position_max_age_s
        or f.mocap_xy_m is None
    ):
        return PreflightRefusal(
            C.LOCAL_POSITION, "PX4 reports no local position (external vision not fused)"
        )
    d = float(np.linalg.norm(f.local_position_xy_m - f.mocap_xy_m))
    if d > c.ev_agreement_m:
        return PreflightRefusal(
            C.VISION_FUSED, f"PX4 local position {d:.2f} m from mocap (vision not fused yet)"
        )
    bat = f.battery_fraction
    if bat is not None and bat >= 0 and 100 * bat < c.min_battery_pct:
        return PreflightRefusal(
            C.BATTERY, f"battery {100 * bat:.0f} % below {c.min_battery_pct:.0f} %"
        )
    return None


def preflight_refusal(c: PreflightConfig, f: PreflightFacts, now_s: float) -> str:
    """Why arming must wait ('' if every check passes)."""
    r = preflight_check(c, f, now_s)
    return "" if r is None else r.text


@dataclass(frozen=True)
class ParamFindings:
    """What the PX4 parameters read back mean for a flight."""

    refusals: tuple[str, ...]
    """Values that make flight unsafe: arming is refused with these reasons."""
    warnings: tuple[str, ...]
    """Values that work but degrade the flight (reported, not refused)."""


EVP_NOISE_MAX_M = 0.05
"""Above this EKF2_EVP_NOISE, PX4's estimate (and its position control) wanders by about that
much: EKF2 never weights vision better than the parameter (src/modules/ekf2/EKF/aid_sources/
external_vision/ev_pos_control.cpp: variance = max(message, EKF2_EVP_NOISE^2)); on PX4 SIH at the
default 0.1 m PX4's own position control hovered with a 0.13-0.35 m spread."""


def px4_param_findings(params: dict[str, float]) -> ParamFindings:
    """Refusals and warnings for the PX4 parameters read (absent names are not judged).

    Values are from PX4 v1.15 (src/modules/ekf2/params_*.yaml, src/modules/commander/
    commander_params.c): EKF2_EV_CTRL bits 0 horizontal position, 1 vertical position,
    2 velocity, 3 yaw; EKF2_HGT_REF 3 = vision; COM_OBL_RC_ACT 0 Position, 1 Altitude, 2 Manual,
    3 Return, 4 Land, 5 Hold, 6 Terminate, 7 Disarm.
    """
    refuse: list[str] = []
    warn: list[str] = []
    p = params
    if "EKF2_EV_CTRL" in p:
        ev = int(p["EKF2_EV_CTRL"])
        if not ev & 1:
            refuse.append(
                f"EKF2_EV_CTRL = {ev}: vision horizontal position not fused (bit 0): without GPS "
                "PX4 has no position, and its failsafe land flies blind"
            )
        if not ev & 8:
            refuse.append(
                f"EKF2_EV_CTRL = {ev}: vision yaw not fused (bit 3): PX4's heading comes from "
                "the magnetometer, so attitude setpoints in the mocap's heading tilt the wrong way"
            )
        if not ev & 2:
            warn.append(f"EKF2_EV_CTRL = {ev}: vision height not fused (bit 1)")
        if not ev & 4:
            warn.append(f"EKF2_EV_CTRL = {ev}: vision velocity not fused (bit 2)")
    if "EKF2_HGT_REF" in p and int(p["EKF2_HGT_REF"]) != 3:
        warn.append(
            f"EKF2_HGT_REF = {p['EKF2_HGT_REF']:g}: height reference is not vision (3): PX4's "
            "height drifts with the barometer"
        )
    if "EKF2_EV_NOISE_MD" in p and int(p["EKF2_EV_NOISE_MD"]) != 0:
        warn.append(
            f"EKF2_EV_NOISE_MD = {p['EKF2_EV_NOISE_MD']:g}: EKF2 ignores the covariance sent "
            "with the vision data and uses EKF2_EVP_NOISE / EKF2_EVV_NOISE"
        )
    if "EKF2_EVP_NOISE" in p and p["EKF2_EVP_NOISE"] > EVP_NOISE_MAX_M:
        warn.append(
            f"EKF2_EVP_NOISE = {p['EKF2_EVP_NOISE']:g} m: EKF2 weights mocap no better than that "
            f"(want <= {EVP_NOISE_MAX_M:g} m): PX4's estimate and its position control wander"
        )
    if "EKF2_EVV_NOISE" in p and p["EKF2_EVV_NOISE"] > 0.1:
        warn.append(
            f"EKF2_EVV_NOISE = {p['EKF2_EVV_NOISE']:g} m/s: EKF2 weights the vision velocity "
            "no better than that (want <= 0.1 m/s)"
        )
    if "EKF2_EV_DELAY" in p and p["EKF2_EV_DELAY"] > 50.0:
        warn.append(
            f"EKF2_EV_DELAY = {p['EKF2_EV_DELAY']:g} ms: larger than a mocap link's delay "
            "(PX4 places each sample that far in the past)"
        )
    if "COM_OBL_RC_ACT" in p:
        act = int(p["COM_OBL_RC_ACT"])
        unsafe = {
            3: "Return climbs to RTL_RETURN_ALT (60 m by default) into the lab's ceiling",
            6: "Terminate cuts the motors in the air",
            7: "Disarm cuts the motors in the air",
        }
        if act in unsafe:
            refuse.append(f"COM_OBL_RC_ACT = {act}: on offboard loss {unsafe[act]}")
        elif act != 4:
            warn.append(f"COM_OBL_RC_ACT = {act}: offboard-loss action is not Land (4)")
    if "COM_OF_LOSS_T" in p and p["COM_OF_LOSS_T"] > 1.0:
        refuse.append(
            f"COM_OF_LOSS_T = {p['COM_OF_LOSS_T']:g} s: PX4 flies the last attitude setpoint "
            "that long after the ground station goes silent (a 0.3 g setpoint covers 1.5 m "
            "in 1 s, 6 m in 2 s; want <= 1 s)"
        )
    return ParamFindings(tuple(refuse), tuple(warn))


def check_px4_params(params: dict[str, float]) -> list[str]:
    """Every finding (refusals first) as one list of texts."""
    f = px4_param_findings(params)
    return [*f.refusals, *f.warnings]
