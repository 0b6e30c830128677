"""The touchdown loop and the on-ground detector on a fake clock."""

from __future__ import annotations

import pytest

from groundstation.core.params import GRAVITY_MPS2
from groundstation.live.touchdown import TouchdownConfig, TouchdownLaw, on_ground

CFG = TouchdownConfig()
HOVER = 0.5
IDLE = 0.05


@pytest.mark.parametrize(
    ("z_m", "vz_mps", "expected"),
    [
        (0.079, 0.0, True),
        (0.08, 0.0, False),
        (0.0, 0.149, True),
        (0.0, -0.149, True),
        (0.0, 0.15, False),
        (0.0, -0.2, False),
        (1.0, 0.0, False),
    ],
)
def test_on_ground_is_low_and_slow(z_m: float, vz_mps: float, expected: bool) -> None:
    assert on_ground(CFG, z_m, vz_mps) is expected


def test_above_the_touchdown_height_the_position_controller_flies() -> None:
    law = TouchdownLaw(CFG)
    assert law.thrust(0.0, 0.15, -0.3, HOVER, IDLE) is None
    assert law.started_s is None


@pytest.mark.parametrize(
    ("vz_mps", "expected"),
    [
        (-0.25, HOVER),  # at the descent rate: hover thrust
        (-0.35, HOVER * (1.0 + 2.0 * 0.1 / GRAVITY_MPS2)),  # too fast: more thrust
        (-0.15, HOVER * (1.0 - 2.0 * 0.1 / GRAVITY_MPS2)),
        (-10.0, HOVER * 1.3),  # clipped at +0.3 g
        (10.0, HOVER * 0.7),  # clipped at -0.3 g
    ],
)
def test_the_descent_holds_its_rate_on_thrust(vz_mps: float, expected: float) -> None:
    law = TouchdownLaw(CFG)
    got = law.thrust(1.0, 0.10, vz_mps, HOVER, IDLE)
    assert got == pytest.approx(expected, rel=1e-12)
    assert law.started_s == 1.0


def test_thrust_stays_within_idle_and_full() -> None:
    law = TouchdownLaw(TouchdownConfig(max_accel_g=5.0))
    assert law.thrust(0.0, 0.1, -10.0, 0.9, IDLE) == 1.0
    law = TouchdownLaw(TouchdownConfig(max_accel_g=5.0))
    assert law.thrust(0.0, 0.1, 10.0, 0.1, IDLE) == IDLE


def test_ground_contact_spools_the_last_thrust_down_to_idle() -> None:
    law = TouchdownLaw(CFG)
    last = law.thrust(0.0, 0.10, -0.35, HOVER, IDLE)
    assert last is not None
    assert law.thrust(1.0, 0.02, -0.2, HOVER, IDLE) == pytest.approx(last, rel=1e-12)
    assert law.contact_s == 1.0
    half = law.thrust(1.0 + CFG.spool_down_s / 2, 0.0, 0.0, HOVER, IDLE)
    assert half == pytest.approx(max(IDLE, last / 2), rel=1e-12)
    assert law.thrust(1.0 + CFG.spool_down_s, 0.0, 0.0, HOVER, IDLE) == IDLE
    assert law.thrust(5.0, 0.2, 0.0, HOVER, IDLE) == IDLE  # a bounce does not throttle up


def test_reset_starts_the_next_landing_afresh() -> None:
    law = TouchdownLaw(CFG)
    law.thrust(0.0, 0.01, 0.0, HOVER, IDLE)
    law.reset()
    assert law.started_s is None and law.contact_s is None
    assert law.thrust(1.0, 0.5, 0.0, HOVER, IDLE) is None
