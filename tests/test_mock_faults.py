"""The fault matrix's mock pieces on a fake clock: PX4's battery failsafe (COM_LOW_BAT_ACT and
the BAT_*_THR levels) and the new fault names."""

from __future__ import annotations

import pytest

from groundstation.edges.mavlink import px4_modes as modes
from groundstation.errors import UsageError
from groundstation.mock.faults import MockFaults, apply_fault_changes, parse_fault_spec
from tests.test_mock_px4 import fly_up, make_bench


@pytest.mark.parametrize(
    ("action", "remaining", "mode"),
    [
        (0, 0.06, "OFFBOARD"),  # PX4's default: warn only
        (2, 0.10, "OFFBOARD"),  # low (below BAT_LOW_THR 0.15): warn only
        (2, 0.06, "AUTO.LAND"),  # critical (below BAT_CRIT_THR 0.07): land
        (3, 0.06, "AUTO.RTL"),  # critical with 3: return
        (3, 0.04, "AUTO.LAND"),  # emergency (below BAT_EMERGEN_THR 0.05) with 3: land
    ],
)
def test_the_battery_failsafe_takes_the_vehicle_from_offboard(
    action: int, remaining: float, mode: str
) -> None:
    b = make_bench()
    b.px4.set_param("COM_LOW_BAT_ACT", action)
    fly_up(b)
    assert b.px4.mode.name == "OFFBOARD"
    b.px4.set_battery_remaining(remaining)
    b.run(0.1)
    assert b.px4.mode.name == mode
    assert any("battery level" in text for _, text in b.px4.events)


def test_a_battery_already_critical_at_arming_only_warns() -> None:
    b = make_bench()
    b.px4.set_param("COM_LOW_BAT_ACT", 2)
    b.px4.set_battery_remaining(0.06)
    fly_up(b)
    b.run(0.5)
    assert b.px4.mode == modes.OFFBOARD


def test_the_new_fault_names_parse() -> None:
    f = apply_fault_changes(
        MockFaults(),
        {
            "mocap-freeze-stamp": True,
            "mocap-jump": "0.5,0,0",
            "mocap-drift": [0.05, 0.0, 0.0],
            "link-loss-to-vehicle": "on",
            "link-loss-to-ground": 1,
        },
    )
    assert f.mocap_freeze_stamp and f.link_down_in and f.link_down_out
    assert f.mocap_offset_m == (0.5, 0.0, 0.0) and f.mocap_drift_mps == (0.05, 0.0, 0.0)
    assert parse_fault_spec("mocap-drift=0.05,0,0@6") == ({"mocap-drift": "0.05,0,0"}, 6.0)
    with pytest.raises(UsageError):
        apply_fault_changes(MockFaults(), {"mocap-drift": [float("nan"), 0.0, 0.0]})
