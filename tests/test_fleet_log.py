"""Fleet logs: one MCAP for N vehicles, each vehicle's channels under /<name>. A synthetic fleet
log is written with the project's LogWriter from three short sim runs (each vehicle's own
mission of a formation), then read back per vehicle: the same figures as each run's own log."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from groundstation.analysis.arrays import load_log, log_vehicles
from groundstation.analysis.foxglove import check_mcap, export_foxglove
from groundstation.analysis.replay import counterfactual
from groundstation.analysis.report import write_report
from groundstation.analysis.segment import mission_of_log, segment_log
from groundstation.analysis.trial import analyze_each, analyze_log, analyze_vehicles
from groundstation.cli.main import main as cli_main
from groundstation.config.mission_loader import parse_mission
from groundstation.core.controllers.suite import ControllersConfig
from groundstation.core.formation import vehicle_mission
from groundstation.core.missions import Mission, TakeoffTrial
from groundstation.core.params import PAPER_VEHICLE
from groundstation.edges.fleet_log import vehicle_view, vehicles, vehicles_of
from groundstation.edges.mcap_log import LogWriter, read_log
from groundstation.errors import LogError
from groundstation.sim.fast_sim import SimSetup, run_sim

FORMATION_TAKEOFF = """
[mission]
name = "fleet_takeoff"
kind = "takeoff"
duration_s = 3.0
[geofence]
min_m = [-3.0, -3.0, 0.0]
max_m = [3.0, 3.0, 2.5]
[takeoff]
start_m = [0.0, 0.0]
height_m = 1.0
[formation]
min_separation_m = 0.8
on_failsafe = "land"
[[formation.vehicle]]
name = "quad1"
offset_m = [-1.0, 0.0, 0.0]
[[formation.vehicle]]
name = "quad2"
offset_m = [0.0, 0.0, 0.25]
[[formation.vehicle]]
name = "quad3"
offset_m = [1.0, 0.5, -0.25]
"""
NAMES = ("quad1", "quad2", "quad3")


def _write_fleet_log(
    path: Path, mission: Mission, runs: dict[str, Path], *, formation_record: bool = True
) -> None:
    """What a fleet flight writes: every vehicle's channels under /<name>, fleet-level /events
    and /formation/separation, one vehicle's metadata with the shared mission, + formation."""
    first = read_log(next(iter(runs.values())))
    meta = {k: dict(v) for k, v in first.metadata.items()}
    meta["run"]["driver"] = "live"
    meta["mission"] = {**meta["mission"], "name": mission.name}
    assert mission.formation is not None
    if formation_record:
        listed = [
            {"name": v.name, "index": v.index, "offset_m": list(v.offset_m)}
            for v in mission.formation.vehicles
        ]
        meta["formation"] = {
            "vehicles": json.dumps(listed),
            "on_failsafe": "land",
            "min_separation_m": "0.8",
        }
    rows = []
    for name, run in runs.items():
        rows += [(t, f"/{name}{topic}", m) for t, topic, m in read_log(run).merged()]
    separation = {"t_s": 1.0, "min_m": 1.0, "a": "quad1", "b": "quad2"}
    rows.append((1.0, "/formation/separation", separation))
    rows.sort(key=lambda r: r[0])
    with LogWriter(path, meta) as w:
        w.event(0.0, "formation", "all vehicles armed")
        for t, topic, m in rows:
            w.write(topic, t, m)


@pytest.fixture(scope="module")
def fleet(tmp_path_factory: pytest.TempPathFactory) -> tuple[Mission, Path, dict[str, Path]]:
    d = tmp_path_factory.mktemp("fleet")
    mission = parse_mission(FORMATION_TAKEOFF, "fleet_takeoff.toml")
    assert mission.formation is not None
    runs = {}
    for v in mission.formation.vehicles:
        runs[v.name] = d / f"{v.name}.mcap"
        setup = SimSetup(
            vehicle_mission(mission, v), "lqr", v.index, PAPER_VEHICLE, ControllersConfig()
        )
        run_sim(setup, runs[v.name])
    path = d / "fleet.mcap"
    _write_fleet_log(path, mission, runs)
    return mission, path, runs


def _same(a: dict, b: dict) -> None:
    """Records of the same samples through the same code: equal to float rounding."""
    assert a.keys() == b.keys()
    for k in a:
        if isinstance(a[k], float):
            assert a[k] == pytest.approx(b[k], rel=1e-12, abs=1e-15), k
        elif isinstance(a[k], dict | list) and k != "damage":
            assert json.dumps(a[k]) == json.dumps(b[k]) or np.allclose(
                np.array(_flat(a[k])), np.array(_flat(b[k])), rtol=1e-12
            ), k
        else:
            assert a[k] == b[k], k


def _flat(v: object) -> list[float]:
    if isinstance(v, dict):
        return [x for e in v.values() for x in _flat(e)]
    if isinstance(v, list):
        return [x for e in v for x in _flat(e)]
    return [float(v)] if isinstance(v, int | float) else []


def test_the_vehicles_of_a_fleet_log_in_instance_order(fleet) -> None:
    _, path, runs = fleet
    assert log_vehicles(path) == NAMES
    assert vehicles(read_log(path)) == NAMES
    assert log_vehicles(runs["quad1"]) == ()  # a single-vehicle log has none


def test_vehicles_are_found_from_the_channels_without_the_formation_record(
    fleet, tmp_path: Path
) -> None:
    mission, _, runs = fleet
    path = tmp_path / "no_record.mcap"
    _write_fleet_log(
        path, mission, {"quad3": runs["quad3"], "quad1": runs["quad1"]}, formation_record=False
    )
    assert "formation" not in read_log(path).metadata
    assert log_vehicles(path) == ("quad3", "quad1")  # the order their channels appear
    # a channel that only looks like a vehicle's is not one
    assert vehicles_of(
        {}, ["/control/setpoint", "/a/b/control/setpoint", "/q/control/setpoint"]
    ) == ("q",)


def test_each_vehicle_reads_as_its_own_single_vehicle_log(fleet) -> None:
    _, path, runs = fleet
    for name in NAMES:
        own = analyze_log(runs[name]).as_json()
        view = analyze_log(path, vehicle=name).as_json()
        assert view.pop("vehicle") == name and "vehicle" not in own
        assert view.pop("log") == str(path) and own.pop("log") == str(runs[name])
        assert view.pop("driver") == "live" and own.pop("driver") == "sim"
        assert view.pop("seed") == "0"  # the fleet's run record (each sim run had its own seed)
        own.pop("seed")
        _same(view, own)
        assert view["mission"] == f"fleet_takeoff/{name}"
        assert view["samples"] > 50 and view["complete"]
    # every vehicle at once: the same records
    each = analyze_vehicles(path)
    assert list(each) == list(NAMES)
    for name, lm in each.items():
        assert lm.as_json() == analyze_log(path, vehicle=name).as_json()
    assert [lm.vehicle for lm in analyze_each(path)] == list(NAMES)
    assert [lm.vehicle for lm in analyze_each(path, "quad2")] == ["quad2"]
    assert [lm.vehicle for lm in analyze_each(runs["quad1"])] == [None]


def test_a_vehicle_is_judged_on_its_own_shifted_mission(fleet) -> None:
    mission, path, _ = fleet
    assert mission.formation is not None
    for v in mission.formation.vehicles:
        arrays = load_log(path, vehicle=v.name)
        own = mission_of_log(arrays)
        assert own.trial == vehicle_mission(mission, v).trial and own.formation is None
        tr = own.trial
        assert isinstance(tr, TakeoffTrial)
        # the take-off step is 1.0 m + the vehicle's z offset
        step = analyze_log(path, vehicle=v.name).as_json()["steps"][0]
        assert step["size_m"] == pytest.approx(1.0 + v.offset_m[2], abs=1e-9)
        # the reference flown is the shared one shifted by the offset
        ref = arrays["/reference"]["p_world_m"]
        assert np.allclose(ref[-1], [v.offset_m[0], v.offset_m[1], 1.0 + v.offset_m[2]], atol=1e-9)


def test_a_vehicle_view_has_its_own_channels_unprefixed(fleet) -> None:
    _, path, runs = fleet
    whole = load_log(path)
    assert "/formation/separation" in whole and "/quad2/estimate" in whole
    assert whole.vehicles == NAMES and whole.vehicle is None
    q2, own = load_log(path, vehicle="quad2"), load_log(runs["quad2"])
    assert q2.vehicle == "quad2" and q2.vehicles == ()
    assert list(q2) == list(own)  # same channels, same order, none of the fleet's
    assert "/formation/separation" not in q2
    np.testing.assert_array_equal(q2["/estimate"]["p_world_m"], own["/estimate"]["p_world_m"])
    assert q2.pose_topics() == own.pose_topics()
    # the vehicle's events, not the fleet's
    kinds = [m["kind"] for m in q2.raw.topic("/events")]
    assert "formation" not in kinds and kinds == [m["kind"] for m in own.raw.topic("/events")]
    assert len(segment_log(q2)) == 1
    # the file's state, the vehicle's last message
    assert q2.complete == whole.complete and q2.complete
    assert q2.end_t_s == own.end_t_s


def test_a_vehicle_s_own_metadata_records_replace_the_shared_ones(fleet, tmp_path: Path) -> None:
    _, path, _ = fleet
    raw = read_log(path)
    meta = {k: dict(v) for k, v in raw.metadata.items()}
    meta["quad2/controller"] = {**meta["controller"], "name": "pid"}
    with_own = tmp_path / "own.mcap"
    with LogWriter(with_own, meta) as w:
        for t, topic, m in raw.merged():
            w.write(topic, t, m)
    view = vehicle_view(read_log(with_own), "quad2")
    assert view.metadata["controller"]["name"] == "pid"
    assert vehicle_view(read_log(with_own), "quad1").metadata["controller"]["name"] == "lqr"
    assert analyze_log(with_own, vehicle="quad2").controller == "pid"


def test_unknown_vehicles_and_a_fleet_log_without_one_are_one_line_errors(fleet) -> None:
    _, path, runs = fleet
    with pytest.raises(LogError) as info:
        analyze_log(path, vehicle="quad9")
    msg = str(info.value)
    assert "no vehicle 'quad9' in this log (vehicles: quad1, quad2, quad3)" in msg
    assert "\n" not in msg
    with pytest.raises(LogError, match=r"a fleet log of 3 vehicles \(quad1, quad2, quad3\)"):
        analyze_log(path)
    with pytest.raises(LogError, match="a single-vehicle log: no vehicles"):
        analyze_log(runs["quad1"], vehicle="quad1")
    with pytest.raises(LogError, match="no vehicle 'x'"):
        load_log(path, vehicle="x")
    with pytest.raises(LogError, match="a single-vehicle log"):
        analyze_vehicles(runs["quad1"])


def test_analyze_command_on_a_fleet_log(fleet, capsys: pytest.CaptureFixture[str]) -> None:
    _, path, runs = fleet
    assert cli_main(["analyze", str(path), "--json"]) == 0
    records = json.loads(capsys.readouterr().out)
    assert [r["vehicle"] for r in records] == list(NAMES)
    assert cli_main(["analyze", str(path), str(runs["quad1"]), "--json"]) == 0
    records = json.loads(capsys.readouterr().out)
    assert [r.get("vehicle") for r in records] == [*NAMES, None]
    assert cli_main(["analyze", str(path), "--vehicle", "quad3"]) == 0
    out = capsys.readouterr().out
    assert f"{path} [quad3]: fleet_takeoff/quad3 with lqr" in out and "quad1" not in out
    assert cli_main(["analyze", str(path), "--vehicle", "nope"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert "no vehicle 'nope' in this log (vehicles: quad1, quad2, quad3)" in err


def test_the_report_has_every_vehicle_s_trial(fleet, tmp_path: Path) -> None:
    _, path, runs = fleet
    rep = write_report([path, runs["quad1"]], tmp_path / "report", figures=False)
    missions = sorted({t.mission_def.name for t in rep.trials})
    assert missions == [f"fleet_takeoff/{n}" for n in NAMES]
    assert len(rep.trials) == 4  # three vehicles of the fleet log, one sim log
    by_vehicle = {lg.arrays.vehicle: lg for lg in rep.logs}
    assert set(by_vehicle) == {*NAMES, None}
    for name in NAMES:
        rec = by_vehicle[name].analyze_record()
        assert rec == analyze_log(path, vehicle=name).as_json()


def test_a_vehicle_of_a_fleet_log_is_re_run_as_its_own_log(fleet, tmp_path: Path) -> None:
    _, path, runs = fleet
    via_fleet = counterfactual(path, "pid", tmp_path / "cf-fleet.mcap", vehicle="quad3")
    via_own = counterfactual(runs["quad3"], "pid", tmp_path / "cf-own.mcap")
    assert via_fleet.ticks == via_own.ticks > 50
    assert via_fleet.accel_diff_rms_mps2 == pytest.approx(via_own.accel_diff_rms_mps2, rel=1e-9)
    # the re-run is a single-vehicle log of quad3's own mission
    assert log_vehicles(via_fleet.out_path) == ()
    own = mission_of_log(load_log(via_fleet.out_path))
    assert own.name == "fleet_takeoff/quad3" and own.formation is None
    with pytest.raises(LogError, match="a fleet log of 3 vehicles"):
        counterfactual(path, "pid", tmp_path / "cf.mcap")
    assert cli_main(["replay", str(path), "--quiet"]) == 2


def test_a_fleet_log_exports_for_foxglove_vehicle_by_vehicle(fleet, tmp_path: Path) -> None:
    _, path, runs = fleet
    out = export_foxglove(path, tmp_path / "fox.mcap")
    check = check_mcap(out)
    assert check.problems == ()
    fox, src = read_log(out), read_log(path)
    assert "/tf" not in fox.topics and "/scene/reference" not in fox.topics
    assert fox.topic("/formation/separation") == src.topic("/formation/separation")
    for name in NAMES:
        poses = [t for t in src.topics if t.startswith(f"/{name}/mocap/")]
        assert len(poses) == 1
        body = poses[0][len(f"/{name}/mocap/") : -len("/pose")]
        tf = fox.topic(f"/{name}/tf")
        assert len(tf) == len(src.topic(poses[0]))  # one per pose
        assert {m["transforms"][0]["child_frame_id"] for m in tf} == {f"{name}/{body}"}
        assert fox.topic(f"/{name}/scene/reference") and fox.topic(f"/{name}/control/error")
    # a vehicle's export is its own sim run's export, channel for channel
    single = read_log(export_foxglove(runs["quad2"], tmp_path / "fox2.mcap"))
    q2 = vehicle_view(fox, "quad2")
    for topic in ("/control/error", "/scene/reference"):
        assert q2.topic(topic) == single.topic(topic), topic


def test_the_dashboard_preview_plays_one_vehicle_of_a_fleet_log(fleet) -> None:
    from groundstation.analysis.dashboard_preview import LogTrack

    mission, path, _ = fleet
    assert mission.formation is not None
    track = LogTrack.from_log(vehicle_view(read_log(path), "quad3"))
    assert track.mission.trial == vehicle_mission(mission, mission.formation.vehicle("quad3")).trial
