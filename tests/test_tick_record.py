"""The one tick record: every per-tick channel from one record, their layouts against the
log schemas and Foxglove's definitions, the controllers' extra diagnostics, the views'
decimation and the reference scene on entering a trial; a real file round trip; the fast sim
logging through it."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from groundstation.analysis import foxglove as fx
from groundstation.config.mission_loader import parse_mission
from groundstation.core.controllers.base import ControlDiagnostics, ControlOutput
from groundstation.core.controllers.registry import make_controller
from groundstation.core.controllers.suite import ControllersConfig
from groundstation.core.estimator import PoseEstimator
from groundstation.core.missions import Mission, Reference
from groundstation.core.params import PAPER_VEHICLE
from groundstation.core.pipeline import ControlPipeline
from groundstation.core.signals import AttitudeSetpoint, Estimate, PoseSample, Preview
from groundstation.core.tick_record import (
    VIEWS_RATE_HZ,
    Decimator,
    TickLog,
    TickRecord,
    reference_message,
    setpoint_message,
)
from groundstation.core.vehicle import RigidBodyState
from groundstation.edges.mcap_log import (
    LOG_FORMAT_VERSION,
    SCHEMAS,
    LogWriter,
    read_log,
    schema_for_topic,
)
from groundstation.sim.fast_sim import SimSetup, run_sim

MISSIONS = Path(__file__).resolve().parents[1] / "missions"
PER_TICK = (
    "/estimate",
    "/reference",
    "/control/setpoint",
    "/control/diagnostics",
    "/control/nominal",
    "/control/tube",
)
VIEWS = ("/tf", "/scene", "/control/error")
TUBE_EXTRA = {"tube_box_excess": 0.01, "d_hat_x": 0.1, "d_hat_y": -0.2, "d_hat_z": 0.3, "z_x": 0.5}


@pytest.fixture(scope="module")
def mission() -> Mission:
    return parse_mission((MISSIONS / "circle.toml").read_text(), "circle")


def _record(
    t_s: float,
    mission_t_s: float,
    *,
    tube: bool = True,
    extra: dict[str, float] | None = None,
    **kw: Any,
) -> TickRecord:
    """A synthetic Tube-MPC-like tick at ``t_s``: nominal plan of 11 steps, tube, extras."""
    p = np.array([0.1, -0.2, 1.0]) + 0.01 * t_s
    nominal = p + np.outer(np.arange(11), [0.02, 0.0, 0.0])
    d = ControlDiagnostics(
        status="ok",
        cost=1.5,
        iterations=7,
        solve_time_s=2e-4,
        fallback_count=0,
        nominal_p_world_m=nominal if tube else None,
        nominal_v_world_mps=np.zeros((11, 3)) if tube else None,
        tube_halfwidth_m=np.array([0.05, 0.06, 0.04]) if tube else None,
        extra=dict(TUBE_EXTRA if extra is None else extra),
    )
    return TickRecord(
        t_s=t_s,
        mission_t_s=mission_t_s,
        estimate=Estimate(
            t_s=t_s,
            p_world_m=p,
            v_world_mps=np.array([0.3, 0.0, 0.0]),
            q_world_body=np.array([1.0, 0.0, 0.0, 0.0]),
        ),
        preview=Preview(  # two rows: only row 0 is logged
            t_s=np.array([mission_t_s, mission_t_s + 0.1]),
            p_world_m=np.array([[0.0, 0.0, 1.0], [0.1, 0.0, 1.0]]),
            v_world_mps=np.zeros((2, 3)),
            a_world_mps2=np.zeros((2, 3)),
            yaw_rad=np.array([0.25, 0.3]),
        ),
        output=ControlOutput(a_world_mps2=np.array([0.1, 0.2, -0.3]), diagnostics=d),
        setpoint=AttitudeSetpoint(
            t_s=t_s, q_world_body=np.array([0.999, 0.01, 0.02, 0.03]), thrust_n=9.0
        ),
        thrust_normalized=0.45,
        step_latency_s=1e-3,
        controller="tube-mpc",
        **kw,
    )


def _ticks(
    tick_log: TickLog, n: int, mission_t0_s: float = 0.0, **kw: Any
) -> list[list[tuple[str, float, dict[str, Any]]]]:
    """The messages of ``n`` consecutive 30 Hz ticks, one list per tick."""
    return [
        list(tick_log.messages(_record(k / 30.0, mission_t0_s + k / 30.0, **kw))) for k in range(n)
    ]


def _flat(ticks: list[list[tuple[str, float, dict[str, Any]]]]) -> Iterator[tuple[str, float, Any]]:
    for tick in ticks:
        yield from tick


def test_one_record_gives_every_per_tick_channel_then_the_views(mission: Mission) -> None:
    every = round(mission.rate_hz / VIEWS_RATE_HZ)
    assert every == 3  # circle: 30 Hz ticks, 10 Hz views
    ticks = _ticks(TickLog(mission, "quad1"), 6)
    topics = [[topic for topic, _, _ in tick] for tick in ticks]
    assert topics[0] == ["/scene/reference", *PER_TICK]  # first trial tick
    assert topics[1] == list(PER_TICK)
    assert topics[2] == [*PER_TICK, *VIEWS]
    assert topics[5] == [*PER_TICK, *VIEWS]
    for k, tick in enumerate(ticks):
        for _, t_s, m in tick:
            assert t_s == k / 30.0 and m["t_s"] == t_s


def test_every_message_fits_its_schema(mission: Mission) -> None:
    seen = set()
    for topic, _, m in _flat(_ticks(TickLog(mission, "quad1"), 3)):
        seen.add(topic)
        name = schema_for_topic(topic)
        declared = set(SCHEMAS[name]["properties"])
        assert declared <= set(m), (topic, declared - set(m))
        if name in fx.WELL_KNOWN:
            assert fx.validate(name, m, complete=True) == [], topic
    assert seen == {"/scene/reference", *PER_TICK, *VIEWS}


def test_values_come_from_the_record(mission: Mission) -> None:
    rec = _record(1.0, 0.5, phase="trial")
    msgs = {topic: m for topic, _, m in TickLog(mission, "quad1").messages(rec)}
    assert msgs["/estimate"]["p_world_m"] == rec.estimate.p_world_m.tolist()
    assert msgs["/reference"]["mission_t_s"] == 0.5
    assert msgs["/reference"]["p_world_m"] == [0.0, 0.0, 1.0]
    assert msgs["/reference"]["yaw_rad"] == 0.25
    assert msgs["/reference"]["phase"] == "trial"
    sp = msgs["/control/setpoint"]
    assert sp["a_world_mps2"] == [0.1, 0.2, -0.3]
    assert sp["q_world_body"] == [0.999, 0.01, 0.02, 0.03]
    assert (sp["thrust_n"], sp["thrust_normalized"], sp["phase"]) == (9.0, 0.45, "trial")
    nominal = rec.output.diagnostics.nominal_p_world_m
    assert nominal is not None
    assert list(msgs["/control/tube"]["center_world_m"]) == nominal[0].tolist()


def test_phase_is_left_out_when_the_driver_has_none(mission: Mission) -> None:
    msgs = {topic: m for topic, _, m in TickLog(mission, "q").messages(_record(0.0, 0.0))}
    assert "phase" not in msgs["/reference"] and "phase" not in msgs["/control/setpoint"]


def test_diagnostics_carry_the_extras_then_the_drivers_fields(mission: Mission) -> None:
    live = {"tick_trigger": "mocap", "pose_seq": 42, "tube_violation": False}
    rec = _record(0.0, 0.0, driver_diagnostics=live)
    d = next(m for topic, _, m in TickLog(mission, "q").messages(rec) if topic.endswith("cs"))
    base = ["t_s", "controller", "status", "cost", "iterations", "solve_time_s"]
    base += ["fallback_count", "step_latency_s"]
    assert list(d) == base + list(TUBE_EXTRA) + list(live)
    assert {k: d[k] for k in TUBE_EXTRA} == TUBE_EXTRA
    assert d["controller"] == "tube-mpc" and d["step_latency_s"] == 1e-3
    assert d["pose_seq"] == 42 and d["tick_trigger"] == "mocap"


def test_without_a_nominal_plan_no_nominal_or_scene(mission: Mission) -> None:
    topics = [topic for topic, _, _ in _flat(_ticks(TickLog(mission, "q"), 3, tube=False))]
    assert "/control/nominal" not in topics and "/control/tube" not in topics
    assert "/scene" not in topics and topics.count("/tf") == 1 and "/control/error" in topics


def test_a_tube_without_nominal_is_centred_on_the_estimate(mission: Mission) -> None:
    base = _record(0.0, 0.0)
    d = ControlDiagnostics(status="ok", tube_halfwidth_m=np.array([0.1, 0.1, 0.1]))
    rec = TickRecord(
        **{**base.__dict__, "output": ControlOutput(base.output.a_world_mps2, d)},
    )
    msgs = {topic: m for topic, _, m in TickLog(mission, "q").messages(rec)}
    assert list(msgs["/control/tube"]["center_world_m"]) == base.estimate.p_world_m.tolist()
    assert "/control/nominal" not in msgs


def test_views_show_the_body_the_tube_and_the_error(mission: Mission) -> None:
    rec = _record(0.2, 0.1)
    log = TickLog(mission, "quad7", views_rate_hz=mission.rate_hz)  # every tick
    msgs = {topic: m for topic, _, m in log.messages(rec)}
    tf = msgs["/tf"]["transforms"][0]
    assert tf["child_frame_id"] == "quad7" and tf["parent_frame_id"] == "world"
    p = rec.estimate.p_world_m
    assert [tf["translation"][k] for k in "xyz"] == pytest.approx(p.tolist(), abs=1e-12)
    cube = msgs["/scene"]["entities"][0]["cubes"][0]
    assert [cube["size"][k] for k in "xyz"] == pytest.approx([0.1, 0.12, 0.08], abs=1e-12)
    err = msgs["/control/error"]
    assert err["e_world_m"] == pytest.approx((p - rec.preview.p_world_m[0]).tolist(), abs=1e-12)
    assert err["mission_t_s"] == 0.1


def test_reference_scene_on_entering_each_trial(mission: Mission) -> None:
    log = TickLog(mission, "q")
    mission_t = [-0.5, -0.1, 0.0, 0.1, -1.0, -1.0, 0.0, 0.2]
    topics = [
        [t for t, _, _ in log.messages(_record(0.1 * k, mt))] for k, mt in enumerate(mission_t)
    ]
    with_scene = [k for k, tick in enumerate(topics) if "/scene/reference" in tick]
    assert with_scene == [2, 6]
    assert all(tick[0] == "/scene/reference" for tick in topics if "/scene/reference" in tick)


def test_true_state_only_when_the_record_has_it(mission: Mission) -> None:
    s = RigidBodyState(0.0, (0.0, 0.0, 1.0), (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0), (0, 0, 0), 9.0)
    without = [t for t, _, _ in TickLog(mission, "q").messages(_record(0.0, 0.0))]
    assert "/vehicle/true_state" not in without
    msgs = list(TickLog(mission, "q").messages(_record(0.0, 0.0, true_state=s)))
    topics = [t for t, _, _ in msgs]
    assert topics.index("/vehicle/true_state") == topics.index("/control/tube") + 1
    assert dict((t, m) for t, _, m in msgs)["/vehicle/true_state"]["thrust_n"] == 9.0


@pytest.mark.parametrize(("every", "calls", "due"), [(1, 3, [1, 2, 3]), (3, 7, [3, 6])])
def test_decimator_passes_every_nth_call(every: int, calls: int, due: list[int]) -> None:
    d = Decimator(every)
    assert [k for k in range(1, calls + 1) if d.due()] == due


def test_decimator_from_rates() -> None:
    assert Decimator.for_rates(30.0, 10.0).every == 3
    assert Decimator.for_rates(50.0, 10.0).every == 5
    assert Decimator.for_rates(25.0, 10.0).every == 2  # round(2.5) -> 2
    assert Decimator.for_rates(5.0, 10.0).every == 1
    with pytest.raises(ValueError, match="must be"):
        Decimator(0)
    with pytest.raises(ValueError, match="must be"):
        Decimator.for_rates(0.0, 10.0)


def test_setpoint_and_reference_messages_for_ticks_without_the_pipeline() -> None:
    sp = setpoint_message(1.0, [0.0, 0.0, 0.0], (1.0, 0.0, 0.0, 0.0), 4.0, 0.2, "ground")
    assert sp == {
        "t_s": 1.0,
        "a_world_mps2": [0.0, 0.0, 0.0],
        "q_world_body": (1.0, 0.0, 0.0, 0.0),
        "thrust_n": 4.0,
        "thrust_normalized": 0.2,
        "phase": "ground",
    }
    ref = reference_message(
        2.0, -1.0, np.array([1.0, 2.0, 3.0]), np.zeros(3), [0, 0, 0], 0.5, "takeoff"
    )
    assert ref["p_world_m"] == [1.0, 2.0, 3.0] and ref["mission_t_s"] == -1.0
    assert set(SCHEMAS["groundstation.Reference"]["properties"]) <= set(ref)


def test_from_tick_takes_the_pipelines_result(mission: Mission) -> None:
    cfg = ControllersConfig()
    ctrl = make_controller("lqr", cfg, PAPER_VEHICLE, mission)
    pipe = ControlPipeline(Reference(mission), ctrl, PoseEstimator(cfg.estimator), PAPER_VEHICLE)
    for k in range(3):
        pipe.on_pose(PoseSample(k / 120.0, np.array([1.0, 0.0, 1.0]), np.array([1.0, 0, 0, 0])))
    res = pipe.tick(0.05, 0.25)
    assert res is not None
    rec = TickRecord.from_tick(
        0.05, res, mission_t_s=0.25, thrust_normalized=0.4, step_latency_s=None, controller="lqr"
    )
    assert rec.preview is res.preview
    assert rec.setpoint is res.setpoint and rec.output is res.output
    msgs = {t: m for t, _, m in TickLog(mission, "q").messages(rec)}
    assert msgs["/control/diagnostics"]["step_latency_s"] is None
    assert "/control/nominal" not in msgs  # LQR has no plan


def test_round_trip_through_a_log_file(mission: Mission, tmp_path: Path) -> None:
    path = tmp_path / "ticks.mcap"
    written = list(_flat(_ticks(TickLog(mission, "quad1"), 6)))
    with LogWriter(path, {"run": {"log_format_version": LOG_FORMAT_VERSION}}) as w:
        for topic, t_s, m in written:
            w.write(topic, t_s, m)
    back = read_log(path)
    for topic in {"/scene/reference", *PER_TICK, *VIEWS}:
        sent = [m for t, _, m in written if t == topic]
        assert len(back.topic(topic)) == len(sent), topic
    expected = _record(4 / 30.0, 4 / 30.0).output.diagnostics.nominal_p_world_m
    assert expected is not None
    # JSON carries floats exactly (shortest round-trip repr).
    assert back.topic("/control/nominal")[4]["p_world_m"] == expected.tolist()
    assert back.topic("/control/diagnostics")[0]["d_hat_y"] == -0.2
    assert fx.check_mcap(path).problems == ()


def test_fast_sim_logs_every_channel_with_the_extras(tmp_path: Path) -> None:
    text = (MISSIONS / "fan.toml").read_text().replace("duration_s = 30.0", "duration_s = 1.0")
    log = tmp_path / "fan-tube.mcap"
    run_sim(
        SimSetup(
            parse_mission(text, "fan (1 s)"), "tube-mpc", 2, PAPER_VEHICLE, ControllersConfig()
        ),
        log,
    )
    data = read_log(log)
    expected = {"/scene/reference", *PER_TICK, *VIEWS, "/vehicle/true_state", "/events"}
    assert expected <= set(data.messages)
    assert len(data.topic("/scene/reference")) == 1
    ticks = len(data.topic("/estimate"))
    assert len(data.topic("/tf")) == ticks // 3
    d = data.topic("/control/diagnostics")[-1]
    assert "tube_box_excess" in d and d["controller"] == "tube-mpc"
