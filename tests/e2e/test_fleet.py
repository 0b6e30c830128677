"""A formation from one station: ``groundstation fly`` on a formation mission against
``groundstation mock --formation`` (three PX4 look-alikes on their instance ports, three rigid
bodies on one zenoh session), real UDP MAVLink, real zenoh on loopback, one real MCAP.

- The formation circle with Tube-MPC: every vehicle completes its trial and lands, each within
  the single-vehicle flights' tolerances against the fast sim flying that vehicle's own mission
  (``test_flights.TOL``); the log holds every vehicle's namespaced channels and the separation.
- One vehicle's mocap drops for good mid-trial (its mock's control port): it is handed to PX4
  land and lands; the others follow the formation's rule: ``land`` (the file's), and ``hold``
  (a copy of the file) where they hover for ``hold_timeout_s`` and then land.

The formation circle is flown as in the repository (radius, speed, lap, offsets) without the
paper's sigma, as every e2e flight: the mock does not know the mission.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

import pytest
from test_flights import COM_OF_LOSS_T_S, TOL

from groundstation.analysis.trial import analyze_log
from groundstation.config.calibration_dir import load_calibration
from groundstation.config.mission_loader import load_mission
from groundstation.core.formation import vehicle_mission
from groundstation.sim.fast_sim import SimSetup, run_sim

if TYPE_CHECKING:
    from conftest import Flight, Lab

pytestmark = [pytest.mark.e2e, pytest.mark.timeout(240)]

REPO = Path(__file__).resolve().parents[2]
NAMES = ("quad1", "quad2", "quad3")


def formation_file(directory: Path, **changes: str) -> Path:
    """missions/formation_circle.toml without the paper's sigma, with ``changes`` to the
    [formation] table (key = TOML value text)."""
    text = (REPO / "missions" / "formation_circle.toml").read_text()
    assert "paper_sigma = true" in text
    text = text.replace("paper_sigma = true", "paper_sigma = false")
    for key, value in changes.items():
        lines = [ln for ln in text.splitlines() if ln.split("=")[0].strip() == key]
        assert len(lines) == 1, key
        text = text.replace(lines[0], f"{key} = {value}")
    path = directory / "formation_circle.toml"
    path.write_text(text)
    mission = load_mission(path)
    assert mission.formation is not None and mission.formation.names == NAMES
    return path


def fly_formation(lab: Lab, mission: Path) -> Flight:
    lab.start_mock("--formation", str(mission))
    return lab.fly(mission, "tube-mpc")


def vehicle_events(flight: Flight, name: str) -> list[tuple[float, str, str]]:
    from conftest import events

    return events(flight.log(), f"/{name}")


def sim_metrics_of(mission_path: Path, name: str, cal_dir: Path, out: Path) -> dict:
    """The fast sim flying vehicle ``name``'s own mission of the formation, seed 0."""
    mission = load_mission(mission_path)
    assert mission.formation is not None
    cal = load_calibration(str(cal_dir))
    own = vehicle_mission(mission, mission.formation.vehicle(name))
    setup = SimSetup(
        mission=own,
        controller="tube-mpc",
        seed=0,
        params=cal.params,
        controllers=cal.controllers,
    )
    run_sim(setup, out)
    return analyze_log(out).as_json()


def test_three_vehicles_fly_the_formation_circle_each_like_the_fast_sim(
    new_lab: Callable[..., Lab],
) -> None:
    from concurrent.futures import ThreadPoolExecutor

    from conftest import REALTIME, max_setpoint_gap_in_offboard

    lab = new_lab("fleet", vehicles=3)
    mission = formation_file(lab.work)
    flight = fly_formation(lab, mission)
    with ThreadPoolExecutor(max_workers=1) as pool:

        def sims() -> dict[str, dict]:
            return {
                n: sim_metrics_of(mission, n, lab.cal_dir, lab.work / f"sim-{n}.mcap")
                for n in NAMES
            }

        # Under SCHED_FIFO the flight's processes preempt the sims: they run during it.
        sim_all = pool.submit(sims) if REALTIME else None
        code = flight.wait(150.0)
        sim_by_name = sims() if sim_all is None else sim_all.result()
    assert code == 0, f"exit {code}\n" + flight.proc.stderr()[-4000:]
    log = flight.log()
    assert log.complete
    summary = flight.summary()
    # Every vehicle's channels under its name, the fleet's own beside them.
    for name in NAMES:
        for channel in (
            "/estimate",
            "/reference",
            "/control/setpoint",
            "/control/diagnostics",
            "/events",
            f"/mocap/{name}/pose",
            "/vehicle/telemetry",
            "/tf",
        ):
            assert log.topic(f"/{name}{channel}"), f"/{name}{channel} missing"
        tf = log.topic(f"/{name}/tf")[0]["transforms"][0]
        assert (tf["parent_frame_id"], tf["child_frame_id"]) == ("world", f"{name}/{name}")
    unprefixed = {"/estimate", "/control/setpoint", "/vehicle/telemetry", "/tf"} & set(log.topics)
    assert not unprefixed, unprefixed
    separation = log.topic("/formation/separation")
    assert separation and min(m["min_m"] for m in separation) > 0.8
    assert "formation" in log.metadata
    kinds = [m["kind"] for m in log.topic("/events")]
    assert "formation_failsafe" not in kinds and "separation_breach" not in kinds
    # The trials started together: within one control period (+ a scheduling margin).
    starts = [next(t for t, k, _ in vehicle_events(flight, n) if k == "trial_start") for n in NAMES]
    assert max(starts) - min(starts) < 2.0 / 30.0, starts

    for i, name in enumerate(NAMES):
        what = f"{name} with tube-mpc"
        faults = [m for _, k, m in vehicle_events(flight, name) if k == "fsm" and "fault" in m]
        assert not faults, (what, faults)
        live = analyze_log(flight.log_path, vehicle=name).as_json()
        sim = sim_by_name[name]
        print(f"\n{what}:\n  live {live}\n  sim  {sim}\n  timing {summary['vehicles'][name]}")
        duration = load_mission(mission).duration_s
        assert live["window_s"][1] >= duration - 0.2, f"{what}: the trial was not flown to its end"
        assert live["samples"] >= int(0.95 * duration * 30.0), what
        assert live["rmse_m"] <= TOL["rmse_rel"] * sim["rmse_m"] + TOL["rmse_abs_m"], (
            what,
            live,
            sim,
        )
        assert live["max_error_m"] <= TOL["max_rel"] * sim["max_error_m"] + TOL["max_abs_m"], (
            what,
            live,
            sim,
        )
        status = lab.status(i)
        assert not status["armed"] and status["on_ground"], (what, status["mode"])
        assert max_setpoint_gap_in_offboard(log, f"/{name}", i + 1) < COM_OF_LOSS_T_S, what
        assert summary["vehicles"][name]["tick_errors"] == 0, what


def test_one_vehicles_mocap_lost_for_good_lands_it_and_the_others_follow_the_rule(
    new_lab: Callable[..., Lab],
) -> None:
    """Both rules at once, each in its own lab (mock, ports, calibration), as the single-vehicle
    flights fly their controllers: the suite stays within its time budget."""
    hold_s = 3.0
    flights: dict[str, tuple[Lab, Flight]] = {}
    for rule in ("land", "hold"):
        lab = new_lab(f"fleet-{rule}", vehicles=3)
        changes = {"on_failsafe": f'"{rule}"', "hold_timeout_s": repr(hold_s)}
        flights[rule] = (lab, fly_formation(lab, formation_file(lab.work, **changes)))
    pending = dict(flights)

    def drop_when_flying() -> bool:
        # quad2's mocap goes for good 2 s into its trial (polled at 20 Hz).
        for rule, (lab, flight) in list(pending.items()):
            if _trial_time_s(flight, "quad2") >= 2.0:
                lab.faults({"mocap-dropout": True}, vehicle=1)
                del pending[rule]
        return not pending

    next(iter(flights.values()))[0].wait_until("both trials 2 s in", drop_when_flying, 100.0)
    for rule, (_lab, flight) in flights.items():
        code = flight.wait(90.0)
        assert code == 2, f"{rule}: exit {code}\n" + flight.proc.stderr()[-4000:]
    for rule, (lab, flight) in flights.items():
        check_one_lost(lab, flight, rule, hold_s)


def _trial_time_s(flight: Flight, name: str) -> float:
    """How long ago ``fly`` logged ``name``'s trial start (-1 before it), s."""
    import re

    m = re.search(rf"^(\S+ \S+) INFO {name}: trial_start: ", flight.proc.stderr(), re.M)
    if m is None:
        return -1.0
    from datetime import datetime

    t = datetime.strptime(m.group(1), "%Y-%m-%d %H:%M:%S,%f")
    return time.time() - t.timestamp()


def check_one_lost(lab: Lab, flight: Flight, rule: str, hold_s: float) -> None:
    log = flight.log()
    assert log.complete, rule
    # quad2: mocap lost -> hold -> PX4 land, landed and disarmed.
    quad2 = [m for _, k, m in vehicle_events(flight, "quad2") if k == "fsm"]
    assert any("mocap stale" in m for m in quad2), (rule, quad2)
    assert any("mocap lost: PX4 land" in m for m in quad2), (rule, quad2)
    for i in range(3):
        status = lab.wait_landed_disarmed(30.0, vehicle=i)
        assert not status["armed"] and status["on_ground"], (rule, NAMES[i], status)
    failsafe = [(t, m) for t, k, m in _fleet_events(flight) if k == "formation_failsafe"]
    assert len(failsafe) == 1, (rule, failsafe)
    assert "quad2 left the formation (px4_land)" in failsafe[0][1], (rule, failsafe)
    t_fail = failsafe[0][0]
    for name in ("quad1", "quad3"):
        states = _without_mocap_blips(
            [(t, k) for t, k, _ in vehicle_events(flight, name) if k.startswith("state:")]
        )
        after = [k for t, k in states if t >= t_fail]
        if rule == "land":
            assert after[:2] == ["state:landing", "state:landed"], (name, after)
        else:
            assert after[:3] == ["state:loiter", "state:landing", "state:landed"], (name, after)
            t_loiter = next(t for t, k in states if t >= t_fail and k == "state:loiter")
            t_land = next(t for t, k in states if t > t_loiter and k == "state:landing")
            assert hold_s - 0.2 <= t_land - t_loiter <= hold_s + 1.0, (name, t_land - t_loiter)


def _without_mocap_blips(states: list[tuple[float, str]]) -> list[tuple[float, str]]:
    """The state changes without mocap holds the vehicle rode out (``x -> hold -> x``: a loaded
    host can stale the mocap of every vehicle for a tick or two; not what this test is about)."""
    out: list[tuple[float, str]] = []
    for t, k in states:
        if out and out[-1][1] == "state:hold" and len(out) >= 2 and out[-2][1] == k:
            out.pop()
            continue
        out.append((t, k))
    return out


def _fleet_events(flight: Flight) -> list[tuple[float, str, str]]:
    from conftest import events

    return events(flight.log())
