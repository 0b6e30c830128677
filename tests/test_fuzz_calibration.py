"""Calibration files fuzzed: every mutant of calibration/*.toml is either a valid typed object
(finite, within the documented bounds, vehicle-side loops on the physics grid) or refused with
ONE line naming the file, in bounded time. The vehicle at the corners of its bounds flies a
finite hover in the simulator (the bounds are what keep the vehicle state finite).
"""

from __future__ import annotations

import random
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from groundstation.bench.fuzz import (
    CALIBRATION_FILES,
    CALIBRATION_LOADERS,
    classify_load,
    fuzz_calibration,
)
from groundstation.bench.fuzz_checks import check_vehicle
from groundstation.bench.fuzz_mutants import mutate_toml
from groundstation.config.calibration_loader import parse_vehicle
from groundstation.config.controllers_loader import parse_controllers
from groundstation.core import limits as lim
from groundstation.core.attitude.px4_like import Px4AttitudeConfig, Px4LikeAttitude
from groundstation.core.params import PAPER_VEHICLE, VehicleParams
from groundstation.core.vehicle import SimulatedVehicle, VehicleCommand
from groundstation.errors import CalibrationError, ControllerConfigError

REPO = Path(__file__).resolve().parent.parent
TEXTS = {
    n: (REPO / "calibration" / f"{n}.toml").read_text(encoding="utf-8") for n in CALIBRATION_FILES
}
VEHICLE = TEXTS["vehicle"]
CONTROLLERS = TEXTS["controllers"]


@settings(max_examples=400)
@given(st.sampled_from(CALIBRATION_FILES), st.randoms(use_true_random=False))
def test_mutants_of_the_repository_calibration(name: str, rnd: random.Random) -> None:
    load, check = CALIBRATION_LOADERS[name]
    outcome, detail = classify_load(load, check, mutate_toml(TEXTS[name], rnd), f"{name}.toml")
    assert outcome in ("ok", "refused"), detail
    if outcome == "refused":
        assert len(detail.splitlines()) == 1 and detail.startswith(f"{name}.toml: "), detail


@settings(max_examples=300)
@given(
    st.sampled_from(
        [
            "mass_kg = 0.318",
            "inertia_kgm2 = [4.5243e-3, 6.933e-3, 8.825e-3]",
            "drag_rotational_nmsprad = [0.0, 0.0, 0.0]",
            "drag_translational_nspm = [0.602, 0.602, 0.0]",
            "thrust_time_constant_s = 0.0",
            "max_thrust_n = 5.5",
            "min_thrust_n = 0.3",
        ]
    ),
    st.one_of(st.floats(), st.integers(min_value=-(10**320), max_value=10**320)),
)
def test_any_number_in_any_vehicle_field(line: str, x: float) -> None:
    key, value = line.split(" = ")
    # repr gives TOML's own nan, inf and -inf; huge ints stay exact integers.
    new = f"[{x!r}, 1e-2, 1e-2]" if value.startswith("[") else repr(x)
    text = VEHICLE.replace(line, f"{key} = {new}")
    outcome, detail = classify_load(
        lambda t, s: parse_vehicle(t, s)[0], check_vehicle, text, "vehicle.toml"
    )
    assert outcome in ("ok", "refused"), detail


@pytest.mark.parametrize(
    ("old", "new", "says"),
    [
        (
            "inertia_kgm2 = [4.5243e-3, 6.933e-3, 8.825e-3]",
            "inertia_kgm2 = [1e-300, 6.933e-3, 8.825e-3]",
            "vehicle.inertia_kgm2",
        ),
        (
            "drag_rotational_nmsprad = [0.0, 0.0, 0.0]",
            "drag_rotational_nmsprad = [9e18, 0.0, 0.0]",
            "[0, 1] N m s/rad",
        ),
        ("thrust_time_constant_s = 0.0", "thrust_time_constant_s = 1e-300", "0 or in [0.002, 1] s"),
        ("mass_kg = 0.318", "mass_kg = " + "[" * 80_000 + "]" * 80_000, "nested too deeply"),
        ("mass_kg = 0.318", f"mass_kg = {10**400}", "within float range"),
    ],
)
def test_the_issue_cases_are_refused_on_one_line(old: str, new: str, says: str) -> None:
    assert old in VEHICLE
    with pytest.raises(CalibrationError) as info:
        parse_vehicle(VEHICLE.replace(old, new), "vehicle.toml")
    msg = str(info.value)
    assert len(msg.splitlines()) == 1 and msg.startswith("vehicle.toml: ") and says in msg, msg


def test_a_decay_faster_than_the_physics_step_resolves_is_refused() -> None:
    text = VEHICLE.replace(
        "inertia_kgm2 = [4.5243e-3, 6.933e-3, 8.825e-3]",
        "inertia_kgm2 = [1e-4, 6.933e-3, 8.825e-3]",
    ).replace(
        "drag_rotational_nmsprad = [0.0, 0.0, 0.0]", "drag_rotational_nmsprad = [0.9, 0.0, 0.0]"
    )
    with pytest.raises(CalibrationError, match="drag / inertia must be <= 1000 1/s"):
        parse_vehicle(text, "vehicle.toml")


@pytest.mark.parametrize(
    ("table", "rate", "ok"),
    [
        ("cfo_mcc", 500, False),
        ("cfo_mcc", 5e-324, False),  # found by the bench: 1200 / rate overflowed in round()
        ("cfo_mcc", 600, True),
        ("px4_attitude", 350, False),
        ("px4_attitude", 400, True),
    ],
)
def test_attitude_rates_must_divide_the_physics_rate_at_load(
    table: str, rate: float, ok: bool
) -> None:
    head = f"[{table}]"
    start = CONTROLLERS.index(head)
    i = CONTROLLERS.index("rate_hz = 300.0", start)
    text = (
        CONTROLLERS[:i] + f"rate_hz = {float(rate)!r}" + CONTROLLERS[i + len("rate_hz = 300.0") :]
    )
    if ok:
        cfg = parse_controllers(text, "controllers.toml")
        assert getattr(cfg, table).rate_hz == rate
        return
    with pytest.raises(ControllerConfigError) as info:
        parse_controllers(text, "controllers.toml")
    msg = str(info.value)
    assert f"{table}.rate_hz = {float(rate)!r}: must divide the sim physics rate 1200 Hz" in msg
    assert "1200, 600, 400, 300" in msg and len(msg.splitlines()) == 1


CORNERS = [
    # lightest, least inertia, fastest allowed rotational and translational decay
    VehicleParams(
        mass_kg=lim.MASS_KG.lo,
        inertia_kgm2=(lim.INERTIA_KGM2.lo,) * 3,
        drag_translational_nspm=(lim.DRAG_TRANSLATIONAL_NSPM.hi,) * 3,
        drag_rotational_nmsprad=(lim.INERTIA_KGM2.lo * lim.MAX_DECAY_RATE_PER_S,) * 3,
        hover_throttle=0.95,
        thrust_time_constant_s=lim.LAG_S.lo,
        torque_time_constant_s=lim.LAG_S.lo,
        max_tilt_rad=float(np.radians(80.0)),
        min_thrust_n=0.0,
        max_thrust_n=lim.MASS_KG.lo * 9.81 / 0.95,
    ),
    # heaviest, most inertia, strongest drag, slowest lags
    VehicleParams(
        mass_kg=lim.MASS_KG.hi,
        inertia_kgm2=(lim.INERTIA_KGM2.hi,) * 3,
        drag_translational_nspm=(lim.DRAG_TRANSLATIONAL_NSPM.hi,) * 3,
        drag_rotational_nmsprad=(lim.DRAG_ROTATIONAL_NMSPRAD.hi,) * 3,
        hover_throttle=0.05,
        thrust_time_constant_s=lim.LAG_S.hi,
        torque_time_constant_s=lim.LAG_S.hi,
        max_tilt_rad=float(np.radians(1.0)),
        min_thrust_n=0.0,
        max_thrust_n=lim.MASS_KG.hi * 9.81 / 0.05,
    ),
]


@pytest.mark.parametrize("params", CORNERS, ids=["light", "heavy"])
def test_a_vehicle_at_the_corners_of_its_bounds_stays_finite(params: VehicleParams) -> None:
    assert check_vehicle(params) is None
    att = Px4LikeAttitude(Px4AttitudeConfig(), params)
    v = SimulatedVehicle(params, att)
    tilted = (np.cos(0.2), np.sin(0.2), 0.0, 0.0)
    for k in range(1, 601):  # 0.5 s, full thrust and a tilted setpoint
        v.advance_to(k / 1200.0, VehicleCommand(q_world_body_sp=tilted, thrust_normalized=1.0))
    s = v.state
    flat = [*s.p_world_m, *s.v_world_mps, *s.q_world_body, *s.w_body_radps, s.thrust_n]
    assert all(np.isfinite(flat)), flat


def test_the_repository_vehicle_passes_the_check() -> None:
    assert check_vehicle(parse_vehicle(VEHICLE, "v")[0]) is None
    assert check_vehicle(PAPER_VEHICLE) is None


def test_a_bench_batch_has_no_failure() -> None:
    c = fuzz_calibration(400, seed=5)
    assert c.inputs == 400 and c.failures == 0, c.examples
    assert c.ok > 0 and c.refused > 0


def test_a_bad_controllers_file_through_the_cli_is_one_line_and_exit_2(tmp_path: Path) -> None:
    cal = tmp_path / "cal"
    cal.mkdir()
    i = CONTROLLERS.index("rate_hz = 300.0", CONTROLLERS.index("[cfo_mcc]"))
    (cal / "controllers.toml").write_text(
        CONTROLLERS[:i] + "rate_hz = 500.0" + CONTROLLERS[i + 15 :], encoding="utf-8"
    )
    t0 = time.perf_counter()
    res = subprocess.run(
        [
            sys.executable,
            "-m",
            "groundstation",
            "sim",
            "missions/takeoff.toml",
            "--attitude",
            "cfo-mcc",
            "--calibration",
            str(cal),
            "--log",
            str(tmp_path / "x.mcap"),
        ],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert time.perf_counter() - t0 < 60
    assert res.returncode == 2 and "Traceback" not in res.stderr, res.stderr
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and "cfo_mcc.rate_hz = 500.0" in lines[0], res.stderr
    assert not (tmp_path / "x.mcap").exists()
