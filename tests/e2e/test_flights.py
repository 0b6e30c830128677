"""Every mission kind flown by ``groundstation fly`` against ``groundstation mock``, compared with
the fast sim flying the same mission file with the same controller.

What is compared: the trial metrics of ``groundstation analyze`` (``analyze_log(...).as_json()``,
the code behind ``analyze --json``) of the live log against those of the fast sim's log, seed 0.
Both fly the same mission text without the paper's sigma (the mock does not know the mission; it
applies only its own faults), and the fan trial has the same fan on both sides (the mock's is set
through its control channel when ``fly`` logs the trial start, polled at 20 Hz, so it starts
within ~0.1 s of the sim's; its gusts are a different random draw).

Why they differ at all, and the tolerances (``TOL``): the live trial starts where take-off left
the vehicle (within ``arrive_tolerance_m`` = 0.10 m of the start point, after holding there 1 s)
while the sim starts exactly on it; the live loop has real latency and jitter, the mock steps its
physics at 250 Hz on the wall clock, and mocap noise and fan gusts are other random draws.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

import pytest

from groundstation.analysis.trial import analyze_log
from groundstation.config.calibration_dir import load_calibration
from groundstation.config.mission_loader import load_mission
from groundstation.core.controllers.registry import CONTROLLERS
from groundstation.sim.fast_sim import SimSetup, run_sim

if TYPE_CHECKING:
    from conftest import Flight, Lab

pytestmark = [pytest.mark.e2e, pytest.mark.timeout(150)]

LIVE_CONTROLLERS = [c for c in ("lqr", "tube-mpc") if c in CONTROLLERS]
"""LQR, and the tube MPC as soon as the registry builds it."""

COM_OF_LOSS_T_S = 1.0
"""The mock's (and the lab's) offboard-loss timeout."""

TOL = {
    "rmse_rel": 1.5,
    "rmse_abs_m": 0.02,
    "max_rel": 1.5,
    "max_abs_m": 0.05,
    "overshoot_pp": 5.0,
    "rise_rel": 0.25,
    "rise_abs_s": 0.15,
    "settling_rel": 0.3,
    "settling_abs_s": 0.5,
}
"""live <= rel * sim + abs for RMSE and max error; overshoot at most 5 percentage points above
the sim's; rise and settling time within abs + rel * sim of the sim's. Measured margins (LQR and
tube MPC, SCHED_FIFO, a loaded 2-core host): RMSE live/sim 0.93-1.40, rise within 0.13 s,
settling within 0.7 s."""


def sim_metrics(mission: Path, controller: str, cal_dir: Path, log: Path) -> dict[str, Any]:
    cal = load_calibration(str(cal_dir))
    setup = SimSetup(
        mission=load_mission(mission),
        controller=controller,
        seed=0,
        params=cal.params,
        controllers=cal.controllers,
    )
    run_sim(setup, log)
    return analyze_log(log).as_json()


def assert_close(name: str, live: float | None, sim: float | None, rel: float, abs_: float) -> None:
    assert live is not None and sim is not None, f"{name}: live {live}, sim {sim}"
    assert abs(live - sim) <= abs_ + rel * abs(sim), (
        f"{name}: live {live:.4g} vs sim {sim:.4g} (allowed {abs_:g} + {rel:.0%})"
    )


@pytest.mark.parametrize("kind", ["takeoff", "point_to_point", "circle", "fan"])
def test_every_controller_flies_the_mission_like_the_fast_sim(
    new_lab: Callable[[str], Lab], kind: str
) -> None:
    """Each controller flies in its own lab (mock, ports, calibration copy), all at once: they
    share nothing but the CPUs, and the suite stays within its time budget."""
    flights = {}
    for controller in LIVE_CONTROLLERS:
        lab = new_lab(controller)
        lab.start_mock()
        flights[controller] = (lab, lab.fly(lab.mission(kind), controller))
    if kind == "fan":
        # The fan goes on when each trial starts (polled at 20 Hz: within ~0.05 s of it).
        pending = dict(flights)

        def fans_on() -> bool:
            for name, (lab, flight) in list(pending.items()):
                if flight.trial_started():
                    lab.fan_on()
                    del pending[name]
            return not pending

        next(iter(flights.values()))[0].wait_until("every trial to start", fans_on, 80.0)
    for controller, (_lab, flight) in flights.items():
        code = flight.wait(110.0)
        assert code == 0, f"{controller}: exit {code}\n" + flight.proc.stderr()[-3000:]
    for controller, (lab, flight) in flights.items():
        check_against_sim(lab, flight, kind, controller)


def check_against_sim(lab: Lab, flight: Flight, kind: str, controller: str) -> None:
    mission = lab.work / f"{kind}.toml"
    log = flight.log()
    assert log.complete, controller
    live = analyze_log(flight.log_path).as_json()
    sim = sim_metrics(mission, controller, lab.cal_dir, lab.work / f"sim-{kind}.mcap")
    summary = flight.summary()
    print(f"\n{kind}/{controller}:\n  live {live}\n  sim  {sim}\n  timing {summary}")
    what = f"{kind} with {controller}"

    # A clean flight first: a mocap hold or skipped ticks mean the host starved the processes
    # (another SCHED_FIFO load?), which no metric tolerance should paper over.
    faults = [m for _, k, m in flight.events() if k == "fsm" and m.startswith("fault")]
    stalls = [m for _, k, m in flight.events() if k == "missed_ticks"]
    assert not faults, f"{what}: {faults}; stalls: {stalls}"

    duration = load_mission(mission).duration_s
    assert live["driver"] == "live" and live["mission"] == kind
    assert live["window_s"][1] >= duration - 0.2, f"{what}: the trial was not flown to its end"
    assert live["samples"] >= int(0.95 * duration * 30.0), what
    # Tracking: live no worse than the sim by more than the stated tolerance.
    assert live["rmse_m"] <= TOL["rmse_rel"] * sim["rmse_m"] + TOL["rmse_abs_m"], (what, live, sim)
    assert live["max_error_m"] <= TOL["max_rel"] * sim["max_error_m"] + TOL["max_abs_m"], (
        what,
        live,
        sim,
    )
    if kind in ("takeoff", "point_to_point"):
        assert len(live["steps"]) == len(sim["steps"]), what
        for i, (ls, ss) in enumerate(zip(live["steps"], sim["steps"], strict=True)):
            assert_close(
                f"{what}: step {i} rise",
                ls["rise_time_s"],
                ss["rise_time_s"],
                TOL["rise_rel"],
                TOL["rise_abs_s"],
            )
            assert ls["overshoot_pct"] <= ss["overshoot_pct"] + TOL["overshoot_pp"], (what, ls, ss)
            if ss["settling_time_s"] is not None:
                assert_close(
                    f"{what}: step {i} settling",
                    ls["settling_time_s"],
                    ss["settling_time_s"],
                    TOL["settling_rel"],
                    TOL["settling_abs_s"],
                )

    # The whole flight: landed and disarmed, no offboard starvation, no tick errors.
    status = lab.status()
    assert not status["armed"] and status["on_ground"], (what, status["mode"])
    assert flight.max_setpoint_gap_in_offboard() < COM_OF_LOSS_T_S, what
    assert summary["tick_errors"] == 0, what


def test_the_end_to_end_bench_pairs_each_setpoint_with_the_pose_that_caused_it() -> None:
    """A short ``bench_end_to_end`` run: every trial setpoint is paired with its pose's publish
    time (the tagged seq), and the figures are plausible (latency positive and far below a
    control period; the stages add up to it)."""
    from groundstation.bench.e2e import REPO_CALIBRATION, bench_end_to_end

    r = bench_end_to_end(
        calibration=REPO_CALIBRATION, ticks=90, rates_hz=(30.0,), tick_sources=("mocap",)
    )
    run = r["runs"][0]
    assert run["exit_code"] == 0, run["failsafe_events"]
    assert run["trial_ticks"] >= 90
    assert run["paired_setpoints"] >= run["trial_ticks"] - 1
    assert 0.0 < run["latency_p50_ms"] < 10.0
    assert run["pose_triggered_fraction"] > 0.5
    stages = sum(v for v in run["stages_p50_ms"].values() if v is not None)
    assert stages == pytest.approx(run["latency_p50_ms"], rel=0.5)
    assert r["highest_rate_without_missed_ticks_hz"] in (None, 30.0)


@pytest.mark.parametrize("kind", ["point_to_point", "circle"])
def test_the_sih_airframe_flies_like_the_fast_sim(new_lab: Callable[[str], Lab], kind: str) -> None:
    """PX4 SIH's quadrotor (``--airframe sih``: 1 kg, 2 N m of roll torque, 50 ms motor lag) on
    the mock and in the fast sim, with the same tolerances as the paper's airframe."""
    flights = {}
    for controller in LIVE_CONTROLLERS:
        lab = new_lab(f"sih-{controller}")
        lab.cal_dir = lab.cal_dir / "airframes" / "sih.toml"  # what --airframe sih resolves to
        lab.start_mock()
        flights[controller] = (lab, lab.fly(lab.mission(kind), controller))
    for controller, (_lab, flight) in flights.items():
        code = flight.wait(110.0)
        assert code == 0, f"sih/{controller}: exit {code}\n" + flight.proc.stderr()[-3000:]
        vehicle = json.loads(flight.log().metadata["calibration"]["vehicle"])
        assert vehicle["airframe"] == "sih" and vehicle["mass_kg"] == 1.0, vehicle
    for controller, (lab, flight) in flights.items():
        check_against_sim(lab, flight, kind, controller)
