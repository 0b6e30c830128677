"""Formation missions: the [formation] table, its refusals, each vehicle's shifted mission, the
start points, the separation check at load and in flight."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from groundstation.cli.main import main as cli_main
from groundstation.config.mission_loader import load_mission, parse_mission
from groundstation.config.mocap_config import parse_mocap_config
from groundstation.core.formation import (
    MAX_VEHICLES,
    Formation,
    FormationRule,
    FormationVehicle,
    separation_breaches,
    start_points_m,
    valid_vehicle_name,
    vehicle_mission,
)
from groundstation.core.missions import (
    CircleTrial,
    FanTrial,
    PointToPointTrial,
    Reference,
    TakeoffTrial,
)
from groundstation.errors import MissionError

REPO = Path(__file__).resolve().parents[1]
FORMATION = REPO / "missions" / "formation_circle.toml"

BASE = """
[mission]
name = "f"
kind = "circle"
[geofence]
min_m = [-3.0, -3.0, 0.0]
max_m = [3.0, 3.0, 2.5]
[circle]
center_m = [0.0, 0.0]
radius_m = 0.5
height_m = 1.0
speed_mps = 0.5
laps = 1.0
"""

VEHICLES_3 = """
[[formation.vehicle]]
name = "quad1"
offset_m = [-1.2, 0.0, 0.0]
[[formation.vehicle]]
name = "quad2"
offset_m = [0.0, 0.0, 0.0]
[[formation.vehicle]]
name = "quad3"
offset_m = [1.2, 0.0, 0.0]
"""


def _formation(
    table: str = 'min_separation_m = 0.8\non_failsafe = "land"\n', vehicles: str = VEHICLES_3
) -> str:
    return BASE + "[formation]\n" + table + vehicles


def _vehicles(*specs: tuple[str, tuple[float, float, float]]) -> str:
    return "".join(
        f'[[formation.vehicle]]\nname = "{n}"\noffset_m = [{o[0]}, {o[1]}, {o[2]}]\n'
        for n, o in specs
    )


def _refused(text: str) -> str:
    with pytest.raises(MissionError) as info:
        parse_mission(text, "f.toml")
    msg = str(info.value)
    assert "\n" not in msg and msg.startswith("f.toml: ")
    return msg


def test_the_formation_circle_loads_with_three_vehicles_in_instance_order() -> None:
    m = load_mission(FORMATION)
    f = m.formation
    assert f is not None
    assert f.names == ("quad1", "quad2", "quad3")
    assert [v.index for v in f.vehicles] == [0, 1, 2]
    assert [v.offset_m for v in f.vehicles] == [(-1.2, 0.0, 0.0), (0.0, 0.0, 0.0), (1.2, 0.0, 0.0)]
    assert f.min_separation_m == 0.8 and f.on_failsafe is FormationRule.LAND
    assert f.hold_timeout_s == 10.0
    assert isinstance(m.trial, CircleTrial) and m.trial.radius_m == 0.5 and m.trial.laps == 1.0
    # short enough for CI to fly: start 1 s + 2 ramps of 3 s + one lap at 0.5 m/s + 2 s
    assert m.duration_s == pytest.approx(1.0 + 6.0 + 2 * math.pi * 0.5 / 0.5 + 2.0)


def test_a_single_vehicle_mission_has_no_formation() -> None:
    assert load_mission(REPO / "missions" / "circle.toml").formation is None
    assert parse_mission(BASE, "f.toml").formation is None


def test_hold_rule_and_its_timeout_are_read() -> None:
    m = parse_mission(
        _formation('min_separation_m = 0.5\non_failsafe = "hold"\nhold_timeout_s = 4.5\n'), "f"
    )
    assert m.formation is not None
    assert m.formation.on_failsafe is FormationRule.HOLD and m.formation.hold_timeout_s == 4.5


@pytest.mark.parametrize(
    ("table", "vehicles", "needle"),
    [
        ('on_failsafe = "land"\n', VEHICLES_3, "formation.min_separation_m is missing"),
        ("min_separation_m = 0.8\n", VEHICLES_3, "formation.on_failsafe is missing"),
        (
            'min_separation_m = 0.8\non_failsafe = "crash"\n',
            VEHICLES_3,
            "formation.on_failsafe = 'crash': must be one of land, hold",
        ),
        ('min_separation_m = 0.0\non_failsafe = "land"\n', VEHICLES_3, "min_separation_m = 0.0"),
        ('min_separation_m = -1\non_failsafe = "land"\n', VEHICLES_3, "min_separation_m = -1"),
        (
            'min_separation_m = 0.8\non_failsafe = "hold"\nhold_timeout_s = 0\n',
            VEHICLES_3,
            "formation.hold_timeout_s = 0",
        ),
        (
            'min_separation_m = 0.8\non_failsafe = "land"\nspacing = 1\n',
            VEHICLES_3,
            "formation.spacing = 1: unknown key",
        ),
        (
            'min_separation_m = 0.8\non_failsafe = "land"\n',
            "",
            "formation.vehicle is missing: required",
        ),
        (
            'min_separation_m = 0.8\non_failsafe = "land"\n',
            _vehicles(("quad1", (0, 0, 0))),
            "formation.vehicle = '1 [[formation.vehicle]]': a formation has 2 to 10 vehicles",
        ),
        (
            'min_separation_m = 0.8\non_failsafe = "land"\n',
            _vehicles(("quad1", (0, 0, 0)), ("quad1", (1, 0, 0))),
            "formation.vehicle[1].name = 'quad1': already names formation.vehicle[0]",
        ),
        (
            'min_separation_m = 0.8\non_failsafe = "land"\n',
            _vehicles(("quad/1", (0, 0, 0)), ("quad2", (1, 0, 0))),
            "formation.vehicle[0].name = 'quad/1': must be 1 to 32 letters",
        ),
        (
            'min_separation_m = 0.8\non_failsafe = "land"\n',
            _vehicles(("quad1", (0, 0, 0)), ("mocap", (1, 0, 0))),
            "formation.vehicle[1].name = 'mocap': must be 1 to 32 letters, digits, '_', '-' or "
            "'.', starting with a letter, and not one of control, estimate",
        ),
        (
            'min_separation_m = 0.8\non_failsafe = "land"\n',
            _vehicles(("quad1", (0, 0, 0)), ("quad2", (1, 0, math.inf))),
            "formation.vehicle[1].offset_m = [1, 0, inf]: must be finite",
        ),
        (
            'min_separation_m = 0.8\non_failsafe = "land"\n',
            _vehicles(("quad1", (0, 0, 0)), ("quad2", (500.0, 0, 0))),
            "formation.vehicle[1].offset_m = [500.0, 0, 0]: every component must be in [-100, 100]",
        ),
        (
            'min_separation_m = 0.8\non_failsafe = "land"\n',
            '[[formation.vehicle]]\nname = "quad1"\n[[formation.vehicle]]\nname = "q2"\n'
            "offset_m = [1, 0, 0]\n",
            "formation.vehicle[0].offset_m is missing",
        ),
        (
            'min_separation_m = 0.8\non_failsafe = "land"\n',
            _vehicles(("quad1", (0, 0, 0)), ("quad2", (1, 0, 0))).replace(
                'name = "quad2"', 'name = "quad2"\nbody = "x"'
            ),
            "formation.vehicle[1].body = 'x': unknown key",
        ),
    ],
)
def test_each_bad_formation_is_refused_in_one_line_naming_the_key(
    table: str, vehicles: str, needle: str
) -> None:
    assert needle in _refused(_formation(table, vehicles))


def test_more_than_ten_vehicles_is_refused_naming_the_port_limit() -> None:
    specs = [(f"q{i}", (float(i), 0.0, 0.0)) for i in range(MAX_VEHICLES + 1)]
    msg = _refused(
        BASE.replace("[-3.0, -3.0, 0.0]", "[-3.0, -3.0, 0.0]").replace(
            "max_m = [3.0, 3.0, 2.5]", "max_m = [12.0, 3.0, 2.5]"
        )
        + '[formation]\nmin_separation_m = 0.8\non_failsafe = "land"\n'
        + _vehicles(*specs)
    )
    assert "formation.vehicle = '11 [[formation.vehicle]]'" in msg and "14580 + i" in msg
    ten = BASE.replace("max_m = [3.0, 3.0, 2.5]", "max_m = [12.0, 3.0, 2.5]")
    m = parse_mission(
        ten
        + '[formation]\nmin_separation_m = 0.8\non_failsafe = "land"\n'
        + _vehicles(*specs[:10]),
        "ten",
    )
    assert m.formation is not None and len(m.formation.vehicles) == MAX_VEHICLES


def test_names_accepted_are_mocap_rigid_body_names() -> None:
    names = ["quad1", "Q", "cf_2", "drone-3.a", "a" * 32]
    text = (REPO / "calibration" / "mocap.toml").read_text(encoding="utf-8")
    assert 'bodies = ["quad1"]' in text
    for n in names:
        assert valid_vehicle_name(n)
        cfg = parse_mocap_config(text.replace('bodies = ["quad1"]', f'bodies = ["{n}"]'), "m")
        assert cfg.key_for(n) == f"mocap/{n}/pose"
    bad_names = ["", "1quad", "quad 1", " quad1", "quad/1", "quad*", "q$", "a" * 33, "q#1"]
    for bad in [*bad_names, "mocap", "control", "formation", "events"]:
        assert not valid_vehicle_name(bad)


def test_a_pair_closer_than_the_minimum_is_refused_naming_pair_distance_and_minimum() -> None:
    close = _vehicles(("quad1", (0, 0, 0)), ("quad2", (0.3, 0.4, 0)), ("quad3", (2, 0, 0)))
    msg = _refused(_formation(vehicles=close))
    assert "formation.min_separation_m = 0.8" in msg
    assert "'quad1' and 'quad2' are 0.5 m apart in flight" in msg
    assert "every pair must be >= 0.8 m apart" in msg
    # the same pair at exactly the minimum passes
    ok = _vehicles(("quad1", (0, 0, 0)), ("quad2", (0.48, 0.64, 0)), ("quad3", (2, 0, 0)))
    assert parse_mission(_formation(vehicles=ok), "f").formation is not None


def test_vehicles_stacked_vertically_are_refused_as_too_close_on_the_floor() -> None:
    # 1 m apart in flight, but both stand on the floor below their start points: 0.1 m apart
    stacked = _vehicles(("low", (0, 0, -0.5)), ("high", (0.1, 0, 0.5)))
    msg = _refused(_formation(vehicles=stacked))
    assert "'low' and 'high' are 0.1 m apart on the floor" in msg
    assert "horizontally" in msg


def test_an_offset_that_leaves_the_room_is_refused_naming_the_vehicle() -> None:
    far = _vehicles(("quad1", (0, 0, 0)), ("quad2", (2.6, 0, 0)))
    msg = _refused(_formation(vehicles=far))
    assert "geofence = [-3.0, -3.0, 0.0]..[3.0, 3.0, 2.5]: the reference leaves it" in msg
    assert "for formation.vehicle[1] 'quad2' (offset_m = [2.6, 0.0, 0.0])" in msg
    low = _vehicles(("quad1", (0, 0, 0)), ("quad2", (2.0, 0, -1.0)))
    assert "formation.vehicle[1] 'quad2'" in _refused(_formation(vehicles=low))


def test_an_offset_across_a_wall_is_refused_naming_the_vehicle() -> None:
    walled = _formation(vehicles=_vehicles(("a", (0, 0, 0)), ("b", (0, 1.5, 0))))
    walled += '[[wall]]\naxis = "y"\nmax_m = 1.5\n'
    msg = _refused(walled)
    assert "wall[0] (y <= 1.5 m): the reference crosses it" in msg and "'b'" in msg


def test_the_shared_reference_need_not_be_inside_the_fence() -> None:
    # a virtual leader at the origin, both vehicles east of it, the fence around them only
    text = _formation(vehicles=_vehicles(("a", (1.7, 0, 0)), ("b", (2.5, 0, 0)))).replace(
        "min_m = [-3.0, -3.0, 0.0]", "min_m = [1.0, -3.0, 0.0]"
    )
    m = parse_mission(text, "f")
    assert m.formation is not None
    assert not m.geofence.contains(Reference(m).start_position())
    # without the formation the same reference is refused
    assert "the reference leaves it" in _refused(text[: text.index("[formation]")])


def _mission_of(kind_table: str, kind: str) -> str:
    return (
        f'[mission]\nname = "m"\nkind = "{kind}"\n'
        "[geofence]\nmin_m = [-5.0, -5.0, 0.0]\nmax_m = [5.0, 5.0, 4.0]\n"
        + kind_table
        + '[formation]\nmin_separation_m = 0.5\non_failsafe = "hold"\n'
        + _vehicles(("a", (0.0, 0.0, 0.0)), ("b", (1.0, -2.0, 0.5)))
    )


TRIALS = {
    "takeoff": "[takeoff]\nstart_m = [0.5, 0.25]\nheight_m = 1.0\n",
    "point_to_point": "[point_to_point]\n"
    "[[point_to_point.waypoints]]\nposition_m = [0.0, 0.0, 1.0]\nhold_s = 2.0\n"
    "[[point_to_point.waypoints]]\nposition_m = [1.0, 1.0, 1.5]\nhold_s = 3.0\n",
    "circle": "[circle]\ncenter_m = [0.5, 0.0]\nradius_m = 1.0\nheight_m = 1.2\n"
    "speed_mps = 0.5\nlaps = 1.0\n",
    "fan": "[fan]\nhover_m = [0.0, 0.5, 1.0]\n",
}


@pytest.mark.parametrize("kind", list(TRIALS))
def test_vehicle_mission_shifts_every_reference_sample_by_the_offset(kind: str) -> None:
    m = parse_mission(_mission_of(TRIALS[kind], kind), "m")
    assert m.formation is not None
    b = m.formation.vehicle("b")
    vm = vehicle_mission(m, b)
    assert vm.name == "m/b" and vm.formation is None
    assert vm.geofence == m.geofence and vm.walls == m.walls and vm.kind == m.kind
    assert vm.duration_s == m.duration_s and vm.rate_hz == m.rate_hz and vm.yaw_rad == m.yaw_rad
    assert vm.disturbance == m.disturbance
    assert type(vm.trial) is type(m.trial)
    shared, own = Reference(m), Reference(vm)
    ts = np.linspace(0.0, m.duration_s, 57)
    for t in ts:
        s, o = shared.sample(float(t)), own.sample(float(t))
        np.testing.assert_allclose(o.p_world_m - s.p_world_m, b.offset_m, atol=1e-12)
        np.testing.assert_allclose(o.v_world_mps, s.v_world_mps, atol=1e-12)
        np.testing.assert_allclose(o.a_world_mps2, s.a_world_mps2, atol=1e-12)
    assert own.step_times_s() == shared.step_times_s()
    # vehicle "a" has a zero offset: its mission is the shared one, renamed
    va = vehicle_mission(m, m.formation.vehicle("a"))
    assert va.trial == m.trial and va.name == "m/a"


def test_shifted_trials_hold_the_offset_in_their_own_fields() -> None:
    off = (1.0, -2.0, 0.5)
    v = FormationVehicle("b", 1, off)
    for kind, text in TRIALS.items():
        m = parse_mission(_mission_of(text, kind), "m")
        tr = vehicle_mission(m, v).trial
        if isinstance(tr, TakeoffTrial):
            assert tr.start_m == (1.5, -1.75) and tr.height_m == 1.5
        elif isinstance(tr, PointToPointTrial):
            assert [w.p_world_m for w in tr.waypoints] == [(1.0, -2.0, 1.5), (2.0, -1.0, 2.0)]
            assert [w.hold_s for w in tr.waypoints] == [2.0, 3.0]
        elif isinstance(tr, CircleTrial):
            assert tr.center_m == (1.5, -2.0) and tr.height_m == pytest.approx(1.7)
            assert tr.radius_m == 1.0 and tr.speed_mps == 0.5
        else:
            assert isinstance(tr, FanTrial) and tr.hover_m == (1.0, -1.5, 1.5)


def test_start_points_are_each_vehicles_own_trial_start() -> None:
    m = load_mission(FORMATION)
    pts = start_points_m(m)
    assert list(pts) == ["quad1", "quad2", "quad3"]
    # the circle starts at angle 0: centre + (r, 0) at the height
    np.testing.assert_allclose(pts["quad1"], [-0.7, 0.0, 1.0], atol=1e-12)
    np.testing.assert_allclose(pts["quad2"], [0.5, 0.0, 1.0], atol=1e-12)
    np.testing.assert_allclose(pts["quad3"], [1.7, 0.0, 1.0], atol=1e-12)
    takeoff = parse_mission(_mission_of(TRIALS["takeoff"], "takeoff"), "t")
    tp = start_points_m(takeoff)
    np.testing.assert_allclose(tp["a"], [0.5, 0.25, 0.0], atol=1e-12)  # on the floor
    np.testing.assert_allclose(tp["b"], [1.5, -1.75, 0.0], atol=1e-12)
    with pytest.raises(ValueError, match="has no \\[formation\\]"):
        start_points_m(load_mission(REPO / "missions" / "circle.toml"))


def test_separation_breaches_lists_close_pairs_in_name_order() -> None:
    p = {
        "quad3": np.array([0.9, 0.0, 1.0]),
        "quad1": np.array([0.0, 0.0, 1.0]),
        "quad2": np.array([0.3, 0.4, 1.0]),
    }
    out = separation_breaches(p, 0.8)
    assert [(a, b) for a, b, _ in out] == [("quad1", "quad2"), ("quad2", "quad3")]
    assert out[0][2] == pytest.approx(0.5, abs=1e-12)
    assert out[1][2] == pytest.approx(math.hypot(0.6, 0.4), abs=1e-12)
    assert separation_breaches(p, 0.5) == []
    assert separation_breaches({"a": np.zeros(3)}, 1.0) == []
    # exactly at the minimum is not a breach
    assert separation_breaches({"a": (0.0, 0.0, 0.0), "b": (0.0, 0.0, 0.5)}, 0.5) == []


def test_formation_lookup_by_name_names_the_vehicles() -> None:
    f = Formation(
        vehicles=(FormationVehicle("a", 0, (0.0, 0.0, 0.0)), FormationVehicle("b", 1, (1, 0, 0))),
        min_separation_m=0.5,
        on_failsafe=FormationRule.LAND,
        hold_timeout_s=10.0,
    )
    assert f.vehicle("b").index == 1
    with pytest.raises(KeyError, match="vehicles: a, b"):
        f.vehicle("c")


def test_sim_flies_one_vehicle_of_a_formation(
    tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    text = FORMATION.read_text(encoding="utf-8").replace("laps = 1.0", "laps = 0.1")
    short = tmp_path / "formation_short.toml"
    short.write_text(text, encoding="utf-8")
    log = tmp_path / "q3.mcap"
    argv = ["sim", str(short), "--vehicle", "quad3", "--controller", "lqr", "--log", str(log)]
    assert cli_main([*argv, "--json"]) == 0
    out = capsys.readouterr().out
    assert '"mission": "formation_circle/quad3"' in out
    from groundstation.analysis.arrays import load_log

    ref = load_log(log)["/reference"]["p_world_m"]
    # quad3's circle: centre (1.2, 0), radius 0.5
    assert np.all(np.abs(np.hypot(ref[:, 0] - 1.2, ref[:, 1]) - 0.5) < 1e-9)
    first = tmp_path / "q1.mcap"
    assert cli_main(["sim", str(short), "--controller", "lqr", "--log", str(first), "--json"]) == 0
    captured = capsys.readouterr()
    assert '"mission": "formation_circle/quad1"' in captured.out
    assert "the fast sim flies one vehicle: quad1's own mission" in captured.err
    assert cli_main(["sim", str(short), "--vehicle", "quad9", "--log", str(log)]) == 2
    err = capsys.readouterr().err
    assert "--vehicle 'quad9': no such vehicle" in err and "quad1, quad2, quad3" in err
    assert len(err.strip().splitlines()) == 1
    circle = REPO / "missions" / "circle.toml"
    assert cli_main(["sim", str(circle), "--vehicle", "quad1", "--log", str(log)]) == 2
    assert "single-vehicle mission" in capsys.readouterr().err


def test_a_single_vehicle_flight_refuses_to_select_a_formation_mission() -> None:
    from groundstation.live.selection import build_selection

    # refused from the file alone, before the current flight's settings are looked at
    with pytest.raises(MissionError, match="a formation mission \\(3 vehicles\\)") as info:
        build_selection(None, str(FORMATION), "lqr")  # type: ignore[arg-type]
    assert "\n" not in str(info.value)
