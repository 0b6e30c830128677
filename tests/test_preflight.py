"""The arming checks, table-driven (pure: facts in, the reason out)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from groundstation.live.preflight import (
    PreflightConfig,
    PreflightFacts,
    check_px4_params,
    preflight_refusal,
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


def test_unsafe_px4_parameters_are_named() -> None:
    good = {
        "COM_OF_LOSS_T": 0.5,
        "COM_OBL_RC_ACT": 4.0,
        "EKF2_EV_CTRL": 15.0,
        "EKF2_HGT_REF": 3.0,
        "EKF2_EV_DELAY": 10.0,
    }
    assert check_px4_params(good) == []
    bad = {"COM_OF_LOSS_T": 2.0, "COM_OBL_RC_ACT": 1.0, "EKF2_EV_CTRL": 1.0}
    bad |= {"EKF2_HGT_REF": 1.0, "EKF2_EV_DELAY": 80.0}
    warnings = check_px4_params(bad)
    assert [w.split(" ")[0] for w in warnings] == list(bad)
