"""Tube-MPC started on the ground, below the floor of its tightened set X_bar.

A vehicle at rest on the floor (z = 0) sits a tube half-width below X_bar; its first nominal
state is clipped onto X_bar's floor. Mocap noise gives the estimate a small vertical velocity:
a downward one used to stay in the clipped nominal, which then left X_bar at its first step
whatever the input, so every QP was infeasible and the live state machine, after
``max_solver_fallbacks`` of them, handed a take-off to PX4 land.
"""

from __future__ import annotations

import numpy as np
import pytest

from groundstation.core.controllers.mpc_config import TubeMpcConfig
from groundstation.core.controllers.tube_mpc import build_tube_mpc
from groundstation.core.params import PAPER_VEHICLE
from groundstation.core.signals import Estimate, Preview
from groundstation.core.tube import PAPER_DISTURBANCE

TS = 1.0 / 30.0
NP = 10
FENCE = (np.array([-1.5, -1.5, 0.0]), np.array([1.5, 1.5, 2.0]))
QUAT = np.array([1.0, 0.0, 0.0, 0.0])


def preview(t: float, z_m: float) -> Preview:
    ts = np.asarray(t + TS * np.arange(NP + 1), dtype=np.float64)
    p = np.tile([0.0, 0.0, z_m], (NP + 1, 1))
    zero = np.zeros((NP + 1, 3))
    return Preview(ts, p, zero, zero.copy(), np.zeros(NP + 1))


@pytest.mark.parametrize("ancillary", ["proportional", "integral"])
@pytest.mark.parametrize("vz_mps", [-0.15, -0.05, 0.0, 0.05])
@pytest.mark.parametrize("target_z_m", [0.0, 1.0])
def test_a_start_on_the_floor_with_a_noisy_vertical_velocity_plans_from_the_first_tick(
    ancillary: str, vz_mps: float, target_z_m: float
) -> None:
    ctl = build_tube_mpc(
        TubeMpcConfig(ancillary=ancillary), PAPER_VEHICLE, TS, PAPER_DISTURBANCE, FENCE
    )
    assert ctl.design.axes[2].X_bar.lower[0] > 0.05, "X_bar's floor is above the ground"
    for k in range(15):
        # On the ground: the vehicle does not move yet, the noise stays.
        est = Estimate(k * TS, np.zeros(3), np.array([0.0, 0.0, vz_mps]), QUAT)
        out = ctl.step(k * TS, est, preview(k * TS, target_z_m))
        assert out.diagnostics.status == "ok", (k, out.diagnostics.status)
    # The nominal plan starts on X_bar's floor, not moving down out of it.
    nominal = out.diagnostics.nominal_p_world_m
    assert nominal is not None
    assert np.min(nominal[:, 2]) >= ctl.design.axes[2].X_bar.lower[0] - 1e-6
