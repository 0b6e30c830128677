"""The arming checks, table-driven (pure: facts in, the reason out)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from groundstation.live.preflight import (
    PX4_PARAMS,
    ParamFindings,
    PreflightCondition,
    PreflightConfig,
    PreflightFacts,
    preflight_check,
    preflight_refusal,
    px4_param_findings,
)

CFG = PreflightConfig()
NOW = 10.0

READY = PreflightFacts(
    link_up=True,
    mocap_fresh=True,
    mocap_window_full=True,
    mocap_rate_ok=True,
    mocap_rate_hz=120.0,
    mocap_min_rate_hz=100.0,
    origin_sent=True,
    params_done=True,
    local_position_t_s=NOW - 0.1,
    local_position_xy_m=np.array([0.1, 0.0]),
    mocap_xy_m=np.array([0.0, 0.0]),
    battery_fraction=0.8,
)


@pytest.mark.parametrize(
    ("change", "reason"),
    [
        ({}, ""),
        ({"link_up": False}, "no PX4 heartbeat"),
        ({"mocap_fresh": False}, "no fresh mocap"),
        ({"mocap_window_full": False}, "mocap rate not measured yet"),
        ({"mocap_rate_ok": False, "mocap_rate_hz": 61.0}, "mocap rate 61 Hz below 100 Hz"),
        ({"origin_sent": False}, "global origin not set yet"),
        ({"params_done": False}, "PX4 parameters not read yet"),
        ({"local_position_t_s": None}, "PX4 reports no local position"),
        ({"local_position_t_s": NOW - 0.51}, "PX4 reports no local position"),
        ({"local_position_t_s": NOW - 0.49}, ""),
        ({"mocap_xy_m": None}, "PX4 reports no local position"),
        ({"local_position_xy_m": np.array([0.3, 0.0])}, "PX4 local position 0.30 m from mocap"),
        ({"local_position_xy_m": np.array([0.24, 0.0])}, ""),
        ({"battery_fraction": 0.19}, "battery 19 % below 20 %"),
        ({"battery_fraction": 0.2}, ""),
        ({"battery_fraction": -1.0}, ""),  # unknown
        ({"battery_fraction": None}, ""),
        # The first failing check is the one reported.
        ({"link_up": False, "mocap_fresh": False}, "no PX4 heartbeat"),
    ],
)
def test_each_check_names_what_is_missing(change: dict[str, object], reason: str) -> None:
    got = preflight_refusal(CFG, replace(READY, **change), NOW)  # type: ignore[arg-type]
    if reason:
        assert got.startswith(reason), got
    else:
        assert got == ""


def test_the_thresholds_come_from_the_config() -> None:
    far = replace(READY, local_position_xy_m=np.array([0.4, 0.0]), battery_fraction=0.3)
    assert preflight_refusal(CFG, far, NOW).startswith("PX4 local position")
    loose = PreflightConfig(ev_agreement_m=0.5, min_battery_pct=40.0)
    assert preflight_refusal(loose, far, NOW) == "battery 30 % below 40 %"
    old = replace(READY, local_position_t_s=NOW - 0.8)
    assert preflight_refusal(PreflightConfig(local_position_max_age_s=1.0), old, NOW) == ""


LAB = {
    "EKF2_EV_CTRL": 15.0,
    "EKF2_HGT_REF": 3.0,
    "EKF2_EV_NOISE_MD": 0.0,
    "EKF2_EVP_NOISE": 0.01,
    "EKF2_EVV_NOISE": 0.05,
    "EKF2_EV_DELAY": 10.0,
    "COM_OBL_RC_ACT": 4.0,
    "COM_OF_LOSS_T": 0.5,
}
"""What a mocap lab sets: no finding."""


def test_every_parameter_a_lab_must_set_is_read() -> None:
    assert set(PX4_PARAMS) == set(LAB)
    assert px4_param_findings(LAB) == ParamFindings((), ())


@pytest.mark.parametrize(
    ("change", "refused", "warned"),
    [
        ({"EKF2_EV_CTRL": 14.0}, "EKF2_EV_CTRL = 14: vision horizontal position", ""),
        ({"EKF2_EV_CTRL": 7.0}, "EKF2_EV_CTRL = 7: vision yaw not fused", ""),
        ({"EKF2_EV_CTRL": 13.0}, "", "EKF2_EV_CTRL = 13: vision height"),
        ({"EKF2_EV_CTRL": 11.0}, "", "EKF2_EV_CTRL = 11: vision velocity"),
        ({"EKF2_HGT_REF": 1.0}, "", "EKF2_HGT_REF = 1"),
        ({"EKF2_EV_NOISE_MD": 1.0}, "", "EKF2_EV_NOISE_MD = 1"),
        ({"EKF2_EVP_NOISE": 0.1}, "", "EKF2_EVP_NOISE = 0.1 m"),
        ({"EKF2_EVP_NOISE": 0.05}, "", ""),
        ({"EKF2_EVV_NOISE": 0.3}, "", "EKF2_EVV_NOISE = 0.3"),
        ({"EKF2_EV_DELAY": 80.0}, "", "EKF2_EV_DELAY = 80 ms"),
        ({"COM_OBL_RC_ACT": 3.0}, "COM_OBL_RC_ACT = 3: on offboard loss Return climbs", ""),
        ({"COM_OBL_RC_ACT": 6.0}, "COM_OBL_RC_ACT = 6: on offboard loss Terminate", ""),
        ({"COM_OBL_RC_ACT": 7.0}, "COM_OBL_RC_ACT = 7: on offboard loss Disarm", ""),
        ({"COM_OBL_RC_ACT": 5.0}, "", "COM_OBL_RC_ACT = 5: offboard-loss action is not Land"),
        ({"COM_OF_LOSS_T": 1.0}, "", ""),
        ({"COM_OF_LOSS_T": 2.0}, "COM_OF_LOSS_T = 2 s", ""),
    ],
)
def test_unsafe_parameters_refuse_and_degrading_ones_warn(
    change: dict[str, float], refused: str, warned: str
) -> None:
    f = px4_param_findings(LAB | change)
    if refused:
        assert len(f.refusals) == 1 and f.refusals[0].startswith(refused), f.refusals
    else:
        assert f.refusals == ()
    if warned:
        assert len(f.warnings) == 1 and f.warnings[0].startswith(warned), f.warnings
    else:
        assert f.warnings == ()


def test_an_unsafe_parameter_refuses_arming_with_its_reason() -> None:
    reason = px4_param_findings(LAB | {"COM_OBL_RC_ACT": 7.0}).refusals[0]
    r = preflight_check(CFG, replace(READY, param_refusal=reason), NOW)
    assert r is not None and r.condition == PreflightCondition.PARAMS_SAFE
    assert r.text == f"unsafe PX4 parameter: {reason}"
    # A parameter not read is not judged (its read failure is reported on its own).
    assert px4_param_findings({}) == ParamFindings((), ())


def test_a_refusal_names_its_condition_whatever_number_its_text_carries() -> None:
    a = preflight_check(CFG, replace(READY, local_position_xy_m=np.array([180.0, 0.0])), NOW)
    b = preflight_check(CFG, replace(READY, local_position_xy_m=np.array([0.31, 0.0])), NOW)
    assert a is not None and b is not None
    assert a.text != b.text and a.condition == b.condition == PreflightCondition.VISION_FUSED
    assert preflight_check(CFG, READY, NOW) is None
