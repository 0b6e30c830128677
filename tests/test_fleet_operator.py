"""The fleet's operator (groundstation/live/fleet_operator.py) on a fake clock: the commands and
events it gives for the vehicles' statuses, tick by tick."""

from __future__ import annotations

import argparse
import json
from dataclasses import replace
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from groundstation.cli.fly import settings_from_args
from groundstation.core.flight_fsm import FlightState, FsmState, Px4Request
from groundstation.core.formation import FormationRule, closest_pair
from groundstation.core.live_view import CommandKind, OperatorCommand
from groundstation.core.mocap_gate import MocapSample
from groundstation.errors import UsageError
from groundstation.live.fleet import (
    FleetService,
    fleet_metadata,
    instance_url,
    vehicle_settings,
)
from groundstation.live.fleet_operator import (
    FleetConfig,
    FleetOperator,
    FleetPhase,
    FleetStep,
    VehicleStatus,
    fleet_exit_code,
)
from groundstation.live.settings import ExitCode, LiveSettings
from groundstation.live.tick import Px4State

REPO = Path(__file__).resolve().parents[1]
NAMES = ("quad1", "quad2", "quad3")
SPOTS = {"quad1": (-1.0, 0.0, 1.0), "quad2": (0.0, 0.0, 1.0), "quad3": (1.0, 0.0, 1.0)}
S = FlightState
K = CommandKind


def config(**kw: object) -> FleetConfig:
    base = FleetConfig(
        rule=FormationRule.LAND, hold_timeout_s=5.0, min_separation_m=0.8, arm_timeout_s=30.0
    )
    return replace(base, **kw)  # type: ignore[arg-type]


def fleet(states: dict[str, S] | S, **kw: object) -> list[VehicleStatus]:
    """Every vehicle in ``states`` (one state for all, or by name) with ``kw`` fields."""
    by = states if isinstance(states, dict) else dict.fromkeys(NAMES, states)
    return [
        VehicleStatus(name=n, state=by[n], p_world_m=SPOTS[n], **kw)  # type: ignore[arg-type]
        for n in NAMES
    ]


def with_(vs: list[VehicleStatus], name: str, **kw: object) -> list[VehicleStatus]:
    return [replace(v, **kw) if v.name == name else v for v in vs]  # type: ignore[arg-type]


def flying(op: FleetOperator) -> FleetOperator:
    """Drive ``op`` to the trial phase (every vehicle's trial started at t = 3)."""
    op.step(0.0, fleet(S.IDLE, preflight_ok=True))
    op.step(1.0, fleet(S.ARMED, armed=True))
    op.step(2.0, fleet(S.TAKEOFF, armed=True, flew=True, ready_for_trial=True))
    assert op.phase == FleetPhase.TRIAL
    return op


def trial(**kw: object) -> list[VehicleStatus]:
    return fleet(S.TRIAL, armed=True, flew=True, **kw)


def test_arms_only_once_every_vehicle_passes_its_checks() -> None:
    op = FleetOperator(config(), NAMES)
    vs = with_(fleet(S.IDLE, preflight_ok=True), "quad2", preflight_ok=False)
    assert op.step(0.0, vs).commands == ()
    step = op.step(0.5, fleet(S.IDLE, preflight_ok=True))
    assert step.commands == tuple((n, K.ARM) for n in NAMES)


def test_a_vehicle_refused_its_arm_is_asked_again_after_resend_while_the_others_wait() -> None:
    op = FleetOperator(config(resend_s=1.0), NAMES)
    op.step(0.0, fleet(S.IDLE, preflight_ok=True))
    vs = with_(fleet(S.ARMED, armed=True), "quad3", state=S.IDLE, armed=False, preflight_ok=True)
    assert op.step(0.5, vs).commands == ()
    assert op.step(1.1, vs).commands == (("quad3", K.ARM),)


@pytest.mark.parametrize(
    ("states", "takeoff"),
    [
        ({"quad1": S.ARMED, "quad2": S.ARMED, "quad3": S.PREFLIGHT}, False),
        (dict.fromkeys(NAMES, S.ARMED), True),
    ],
)
def test_takes_off_every_vehicle_once_all_are_armed(states: dict[str, S], takeoff: bool) -> None:
    op = FleetOperator(config(), NAMES)
    op.step(0.0, fleet(S.IDLE, preflight_ok=True))
    cmds = op.step(0.5, fleet(states, armed=True)).commands
    assert cmds == (tuple((n, K.TAKEOFF) for n in NAMES) if takeoff else ())


def test_not_every_vehicle_armed_in_time_gives_up() -> None:
    op = FleetOperator(config(arm_timeout_s=10.0), NAMES)
    op.step(0.0, fleet(S.IDLE, preflight_ok=True))
    vs = with_(fleet(S.ARMED, armed=True), "quad2", state=S.IDLE, preflight_ok=False)
    assert not op.step(9.0, vs).give_up
    step = op.step(10.5, vs)
    assert step.give_up and op.phase == FleetPhase.GAVE_UP
    (event,) = step.events
    assert event.kind == "formation_gave_up" and "quad2 (idle)" in event.message
    assert fleet_exit_code({}, NAMES, op.out, gave_up=True) == ExitCode.NOT_ARMED


def test_every_trial_starts_on_the_same_step_once_all_are_ready() -> None:
    op = FleetOperator(config(), NAMES)
    op.step(0.0, fleet(S.IDLE, preflight_ok=True))
    op.step(1.0, fleet(S.ARMED, armed=True))
    vs = fleet(S.TAKEOFF, armed=True, flew=True, ready_for_trial=True)
    assert op.step(2.0, with_(vs, "quad1", ready_for_trial=False)).commands == ()
    assert op.step(2.1, vs).commands == tuple((n, K.START_TRIAL) for n in NAMES)
    assert op.phase == FleetPhase.TRIAL


@pytest.mark.parametrize(
    ("state", "fields", "why"),
    [
        (S.PX4_LAND, {}, "px4_land"),
        (S.ABORT, {}, "abort"),
        (S.LANDING, {}, "landing early"),
        (S.LANDED, {"armed": False}, "landed early"),
        (S.TRIAL, {"ended": True}, "its run ended"),
    ],
)
def test_a_vehicle_that_leaves_the_formation_lands_the_others(
    state: S, fields: dict[str, object], why: str
) -> None:
    op = flying(FleetOperator(config(rule=FormationRule.LAND), NAMES))
    step = op.step(5.0, with_(trial(), "quad2", state=state, **fields))
    assert step.commands == (("quad1", K.LAND), ("quad3", K.LAND))
    (event,) = step.events
    assert event.kind == "formation_failsafe" and f"quad2 left the formation ({why})" in (
        event.message
    )
    assert op.out == ["quad2"]


def test_a_completed_trial_landing_is_not_a_departure() -> None:
    op = flying(FleetOperator(config(), NAMES))
    vs = fleet(S.LANDING, armed=True, flew=True, trial_completed=True)
    step = op.step(20.0, with_(vs, "quad3", state=S.LANDED, armed=False))
    assert step.commands == () and step.events == () and op.out == []
    codes = dict.fromkeys(NAMES, int(ExitCode.OK))
    assert fleet_exit_code(codes, NAMES, op.out, gave_up=False) == ExitCode.OK


def test_a_mocap_hold_the_vehicle_rides_out_is_not_a_departure() -> None:
    op = flying(FleetOperator(config(), NAMES))
    assert op.step(2.1, trial()).commands == ()  # every trial started
    assert op.step(5.0, with_(trial(), "quad1", state=S.HOLD)).commands == ()
    assert op.step(5.3, trial()).commands == () and op.phase == FleetPhase.TRIAL


def test_hold_rule_holds_the_others_then_lands_them_after_the_timeout() -> None:
    op = flying(FleetOperator(config(rule=FormationRule.HOLD, hold_timeout_s=5.0), NAMES))
    vs = with_(trial(), "quad1", state=S.PX4_LAND)
    assert op.step(5.0, vs).commands == (("quad2", K.HOLD), ("quad3", K.HOLD))
    loiter = with_(fleet(S.LOITER, armed=True, flew=True), "quad1", state=S.PX4_LAND)
    assert op.step(7.0, loiter).commands == ()
    assert op.step(9.9, loiter).commands == ()
    step = op.step(10.0, loiter)
    assert step.commands == (("quad2", K.LAND), ("quad3", K.LAND))
    assert "held 5 s" in step.events[0].message


def test_a_command_the_vehicle_has_not_acted_on_is_queued_again_every_resend() -> None:
    op = flying(FleetOperator(config(resend_s=1.0), NAMES))
    vs = with_(trial(), "quad1", state=S.PX4_LAND)
    op.step(5.0, vs)
    vs = with_(with_(vs, "quad2", state=S.LANDING), "quad3", state=S.HOLD)  # quad3: mocap hold
    assert op.step(5.5, vs).commands == ()
    assert op.step(6.0, vs).commands == (("quad3", K.LAND),)
    vs = with_(vs, "quad3", state=S.LANDING)
    assert op.step(7.5, vs).commands == ()


def test_a_separation_breach_in_the_air_applies_the_rule_to_every_vehicle() -> None:
    op = flying(FleetOperator(config(rule=FormationRule.LAND, min_separation_m=0.8), NAMES))
    vs = with_(trial(), "quad2", p_world_m=(-0.5, 0.0, 1.0))
    step = op.step(5.0, vs)
    assert step.commands == tuple((n, K.LAND) for n in NAMES)
    (event,) = step.events
    assert event.kind == "separation_breach" and "quad1-quad2 0.50 m < 0.8 m" in event.message
    # Once per flight: the breach goes on, nothing new.
    assert op.step(5.1, vs).events == ()


def test_vehicles_close_on_the_ground_are_no_breach() -> None:
    op = FleetOperator(config(min_separation_m=0.8), NAMES)
    vs = with_(fleet(S.ARMED, armed=True), "quad2", p_world_m=(-0.9, 0.0, 0.0))
    op.step(0.0, fleet(S.IDLE, preflight_ok=True))
    step = op.step(1.0, vs)
    assert all(k == K.TAKEOFF for _, k in step.commands)
    assert [e.kind for e in step.events] == ["formation"]


def test_operator_mode_waits_for_a_formation_command_and_arm_only_arms() -> None:
    op = FleetOperator(config(auto=False), NAMES)
    assert op.step(0.0, fleet(S.IDLE, preflight_ok=True)).commands == ()
    assert op.formation_command(K.ARM) is None
    assert op.step(0.5, fleet(S.IDLE, preflight_ok=True)).commands == tuple(
        (n, K.ARM) for n in NAMES
    )
    step = op.step(1.0, fleet(S.ARMED, armed=True))
    assert step.commands == () and op.phase == FleetPhase.WAITING
    op.formation_command(K.TAKEOFF)
    assert op.step(1.5, fleet(S.ARMED, armed=True)).commands == tuple((n, K.TAKEOFF) for n in NAMES)
    # Ready, but the operator has not said start: they hover.
    ready = fleet(S.TAKEOFF, armed=True, flew=True, ready_for_trial=True)
    assert op.step(3.0, ready).commands == ()
    op.formation_command(K.START_TRIAL)
    assert op.step(3.5, ready).commands == tuple((n, K.START_TRIAL) for n in NAMES)


def test_operator_start_trial_on_the_ground_is_the_whole_sequence() -> None:
    op = FleetOperator(config(auto=False), NAMES)
    op.formation_command(K.START_TRIAL)
    assert op.step(0.0, fleet(S.IDLE, preflight_ok=True)).commands == tuple(
        (n, K.ARM) for n in NAMES
    )
    assert op.step(1.0, fleet(S.ARMED, armed=True)).commands == tuple((n, K.TAKEOFF) for n in NAMES)
    ready = fleet(S.TAKEOFF, armed=True, flew=True, ready_for_trial=True)
    assert op.step(2.0, ready).commands == tuple((n, K.START_TRIAL) for n in NAMES)


@pytest.mark.parametrize("kind", [K.LAND, K.ABORT, K.HOLD])
def test_a_formation_land_abort_or_hold_goes_to_every_vehicle_and_is_no_failsafe(
    kind: CommandKind,
) -> None:
    op = FleetOperator(config(auto=False), NAMES)
    op.formation_command(K.START_TRIAL)
    flying(op)
    op.formation_command(kind)
    assert op.step(5.0, trial()).commands == tuple((n, kind) for n in NAMES)
    step = op.step(5.5, fleet(S.LANDING, armed=True, flew=True))
    assert not [e for e in step.events if e.kind == "formation_failsafe"]


def test_a_formation_selection_is_refused() -> None:
    op = FleetOperator(config(auto=False), NAMES)
    refusal = op.formation_command(K.SELECT_MISSION)
    assert refusal is not None and "refused" in refusal.message
    assert op.step(0.0, fleet(S.IDLE)).commands == ()


@pytest.mark.parametrize(
    ("codes", "out", "expected"),
    [
        ({"quad1": 0, "quad2": 0, "quad3": 0}, [], 0),
        ({"quad1": 2, "quad2": 5, "quad3": 2}, ["quad2"], 5),
        ({"quad1": 2, "quad2": 2, "quad3": 4}, [], 2),
        ({"quad1": 0, "quad2": 0, "quad3": 4}, [], 4),
        ({"quad1": 130, "quad2": 130, "quad3": 130}, [], 130),
        ({"quad1": 0, "quad2": 0}, [], ExitCode.ENDED_EARLY),  # quad3 never reported
    ],
)
def test_fleet_exit_code(codes: dict[str, int], out: list[str], expected: int) -> None:
    assert fleet_exit_code(codes, NAMES, out, gave_up=False) == expected


def test_closest_pair() -> None:
    assert closest_pair(SPOTS) == ("quad1", "quad2", pytest.approx(1.0))
    assert closest_pair({"quad1": (0.0, 0.0, 0.0)}) is None


# ---- the fleet's per-vehicle settings (live/fleet.py, no sockets) ------------------------------


def _formation_settings(tmp_path: Path, url: str = "udpin://127.0.0.1:15540") -> LiveSettings:
    args = argparse.Namespace(
        mission=str(REPO / "missions" / "formation_circle.toml"),
        controller="lqr",
        calibration=None,
        log=str(tmp_path / "fleet.mcap"),
        vehicle=url,
        operator=False,
        foxglove=None,
        foxglove_host=None,
        signing_key=None,
    )
    return settings_from_args(args)


def test_vehicle_i_flies_its_own_mission_on_the_instance_port_with_system_id_i_plus_1(
    tmp_path: Path,
) -> None:
    s = _formation_settings(tmp_path)
    assert s.mission.formation is not None
    for v in s.mission.formation.vehicles:
        vs = vehicle_settings(s, v)
        assert vs.link.url == f"udpin://127.0.0.1:{15540 + v.index}"
        assert vs.link.vehicle_system_id == v.index + 1
        assert vs.mocap.bodies == (v.name,)
        assert vs.mission.name == f"formation_circle/{v.name}" and vs.mission.formation is None
        assert vs.fsm.start_on_command
        assert vs.fsm.loiter_timeout_s > s.mission.formation.hold_timeout_s
    meta = fleet_metadata(s, s.mission.formation)
    vehicles = json.loads(meta["formation"]["vehicles"])
    assert [v["name"] for v in vehicles] == list(NAMES)
    assert meta["mission"]["name"] == "formation_circle"


@pytest.mark.parametrize(
    ("url", "index", "expected"),
    [
        ("udpin://0.0.0.0:14540", 2, "udpin://0.0.0.0:14542"),
        ("udpout://10.0.0.5:14540", 1, "udpout://10.0.0.5:14541"),
        ("udpin://0.0.0.0:0", 1, "a formation needs a base port"),
        ("udpin://0.0.0.0:65535", 1, "past 65535"),
    ],
)
def test_instance_url(url: str, index: int, expected: str) -> None:
    if "://" in expected:
        assert instance_url(url, index) == expected
    else:
        with pytest.raises(UsageError, match=expected):
            instance_url(url, index)


def test_fly_refuses_a_one_vehicle_test_hook_for_a_formation_in_one_line(tmp_path: Path) -> None:
    from groundstation.cli.main import main

    argv = [
        "fly",
        str(REPO / "missions" / "formation_circle.toml"),
        "--no-dashboard",
        "--log",
        str(tmp_path / "x.mcap"),
        "--test-solver-failure-after",
        "1",
    ]
    assert main(argv) == 2
    assert not (tmp_path / "x.mcap").exists()


class _FakeService:
    """What FleetService reads of and sends to a vehicle's LiveService."""

    def __init__(self, state: S) -> None:
        self.tick = SimpleNamespace(
            state=state,
            ready_for_trial=False,
            flew=False,
            trial_completed=False,
            controller_failing=False,
        )
        self.px4 = SimpleNamespace(armed=False)
        self.preflight_ok = True
        self.last_pose: MocapSample | None = None
        self.s = SimpleNamespace(mocap_stale_s=0.1)
        self.commands: list[CommandKind] = []
        self.stops: list[int | None] = []
        self.results: list[str] = []

    def command(self, cmd: OperatorCommand) -> None:
        self.commands.append(cmd.kind)

    def show_result(self, text: str) -> None:
        self.results.append(text)

    def request_stop(self, signum: int | None = None) -> None:
        self.stops.append(signum)


def _fleet_with_fakes(tmp_path: Path) -> tuple[FleetService, dict[str, _FakeService]]:
    fleet = FleetService(_formation_settings(tmp_path))
    fakes = {n: _FakeService(S.IDLE) for n in NAMES}
    fleet.services = fakes  # type: ignore[assignment]
    return fleet, fakes


def test_the_fleet_queues_its_operators_commands_into_each_vehicle(tmp_path: Path) -> None:
    fleet, fakes = _fleet_with_fakes(tmp_path)
    fleet.monitor_once(0.0)
    assert all(f.commands == [K.ARM] for f in fakes.values())
    for f in fakes.values():
        f.tick.state, f.px4.armed = S.ARMED, True
    fleet.monitor_once(0.5)
    assert all(f.commands == [K.ARM, K.TAKEOFF] for f in fakes.values())
    # A formation command from a view (the loop's side of submit) goes through the operator.
    fleet._command(None, OperatorCommand(K.LAND))
    fleet.monitor_once(0.6)
    assert all(f.commands[-1] == K.LAND for f in fakes.values())
    fleet._command("quad2", OperatorCommand(K.ABORT))
    assert fakes["quad2"].commands[-1] == K.ABORT and fakes["quad1"].commands[-1] == K.LAND


def test_a_refused_views_command_shows_on_the_vehicles_it_was_for(tmp_path: Path) -> None:
    """A command the fleet refuses never reaches a state machine, so nothing there would show
    it: the refusal is the vehicle's newest command result (the dashboard's row shows it)."""
    fleet, fakes = _fleet_with_fakes(tmp_path)
    fleet._command("quad2", OperatorCommand(K.SELECT_MISSION, arg="circle"))
    assert fakes["quad2"].commands == [] and fakes["quad1"].results == []
    assert fakes["quad2"].results and "refused" in fakes["quad2"].results[-1]
    fleet._command(None, OperatorCommand(K.SELECT_CONTROLLER, arg="lqr"))
    assert all(f.results and "refused" in f.results[-1] for f in fakes.values())


def test_a_signal_stops_every_vehicle_and_a_second_one_again(tmp_path: Path) -> None:
    fleet, fakes = _fleet_with_fakes(tmp_path)
    fleet.request_stop(2)
    fleet.request_stop(2)
    assert all(f.stops == [2, 2] for f in fakes.values())


def test_a_stale_pose_is_no_position_to_keep_apart(tmp_path: Path) -> None:
    fleet, fakes = _fleet_with_fakes(tmp_path)
    fakes["quad1"].last_pose = MocapSample(
        "quad1", None, 0.0, 10.0, 0.0, np.array([1.0, 2.0, 3.0]), np.array([1.0, 0.0, 0.0, 0.0])
    )
    assert fleet.status("quad1", 10.05).p_world_m == (1.0, 2.0, 3.0)
    assert fleet.status("quad1", 10.2).p_world_m is None


# ---- the faults of one vehicle of a flying formation (docs/faults.md, the fleet rows) ----------


def _taking_off(op: FleetOperator) -> FleetOperator:
    op.step(0.0, fleet(S.IDLE, preflight_ok=True))
    op.step(1.0, fleet(S.ARMED, armed=True))
    assert op.phase == FleetPhase.TAKEOFF
    return op


@pytest.mark.parametrize("phase", ["arming", "takeoff", "trial", "rule"])
def test_after_a_stop_the_operator_commands_nothing_logs_no_departure_takes_no_command(
    phase: str,
) -> None:
    op = FleetOperator(config(resend_s=1.0), NAMES)
    if phase == "arming":
        op.step(0.0, fleet(S.IDLE, preflight_ok=True))  # ARM to every vehicle, not yet acted on
    elif phase == "takeoff":
        _taking_off(op)
    else:
        flying(op)
        if phase == "rule":
            op.step(4.0, with_(trial(), "quad1", state=S.PX4_LAND))
    op.stop()
    # Every vehicle's service has the stop: in the air they hand to PX4 land, on the ground idle.
    for t, vs in [(5.0, fleet(S.PX4_LAND, armed=True, flew=True)), (9.0, fleet(S.IDLE))]:
        step = op.step(t, vs)
        assert step == FleetStep(), (t, step)
    assert op.out == ([] if phase != "rule" else ["quad1"])
    refusal = op.formation_command(K.START_TRIAL)
    assert refusal is not None and "stopping" in refusal.message


def test_two_vehicles_leaving_at_once_are_one_departure_and_the_rule_is_for_the_rest() -> None:
    op = flying(FleetOperator(config(rule=FormationRule.LAND), NAMES))
    vs = with_(with_(trial(), "quad1", state=S.PX4_LAND), "quad2", state=S.ABORT)
    step = op.step(5.0, vs)
    assert step.commands == (("quad3", K.LAND),)
    (event,) = step.events
    assert event.kind == "formation_failsafe"
    assert "quad1 left the formation (px4_land)" in event.message
    assert "quad2 left the formation (abort)" in event.message
    assert op.out == ["quad1", "quad2"]


@pytest.mark.parametrize(
    ("rule", "states", "expected"),
    [
        # quad2 has not acted on its take-off yet (on the ground, armed): nothing to hold, land
        # (disarm) it now, not after a refused hold and a resend.
        (
            FormationRule.HOLD,
            {"quad1": S.PX4_LAND, "quad2": S.ARMED, "quad3": S.TAKEOFF},
            (("quad2", K.LAND), ("quad3", K.HOLD)),
        ),
        (
            FormationRule.LAND,
            {"quad1": S.PX4_LAND, "quad2": S.ARMED, "quad3": S.TAKEOFF},
            (("quad2", K.LAND), ("quad3", K.LAND)),
        ),
        # A mocap hold takes the formation's hold (it resumes into loiter).
        (
            FormationRule.HOLD,
            {"quad1": S.ABORT, "quad2": S.HOLD, "quad3": S.TAKEOFF},
            (("quad2", K.HOLD), ("quad3", K.HOLD)),
        ),
    ],
)
def test_the_rule_lands_what_does_not_fly_and_holds_what_does(
    rule: FormationRule, states: dict[str, S], expected: tuple[tuple[str, CommandKind], ...]
) -> None:
    op = _taking_off(FleetOperator(config(rule=rule, hold_timeout_s=5.0), NAMES))
    vs = [replace(v, armed=True, flew=v.state != S.ARMED) for v in fleet(states)]
    assert op.step(2.0, vs).commands == expected
    if rule == FormationRule.HOLD:
        held = tuple(n for n, k in expected if k == K.HOLD)
        loiter = [replace(v, state=S.LOITER) if v.name in held else v for v in vs]
        loiter = (
            with_(loiter, "quad2", state=S.IDLE, armed=False) if "quad2" not in held else loiter
        )
        landed = op.step(7.0, loiter).commands
        assert landed == tuple((n, K.LAND) for n in held)


@pytest.mark.parametrize("rule", [FormationRule.LAND, FormationRule.HOLD])
def test_a_vehicle_that_did_not_start_with_the_others_is_landed_and_the_rule_applies(
    rule: FormationRule,
) -> None:
    op = flying(FleetOperator(config(rule=rule, resend_s=1.0), NAMES))  # started at t = 2
    late = with_(trial(), "quad2", state=S.TAKEOFF, ready_for_trial=False)
    assert op.step(2.5, late).commands == ()  # it takes the command at its next tick
    step = op.step(3.0, late)
    other = K.HOLD if rule == FormationRule.HOLD else K.LAND
    assert step.commands == (("quad1", other), ("quad3", other), ("quad2", K.LAND))
    (event,) = step.events
    assert "quad2 left the formation (did not start its trial with the others)" in event.message
    assert op.out == ["quad2"]


def test_a_vehicle_held_on_its_own_has_left_its_trial_and_the_others_follow_the_rule() -> None:
    op = flying(FleetOperator(config(rule=FormationRule.LAND), NAMES))
    step = op.step(5.0, with_(trial(), "quad3", state=S.LOITER))
    assert step.commands == (("quad1", K.LAND), ("quad2", K.LAND))
    assert "quad3 left the formation (holding position, out of its trial)" in step.events[0].message


@pytest.mark.parametrize(
    ("auto", "kind", "refused"),
    [
        (True, K.ARM, True),
        (True, K.TAKEOFF, True),
        (True, K.START_TRIAL, True),
        (True, K.SELECT_CONTROLLER, True),
        (True, K.SELECT_MISSION, True),
        (True, K.LAND, False),
        (True, K.ABORT, False),
        (True, K.STOP, False),
        (True, K.HOLD, False),
        (False, K.ARM, False),  # operator mode, waiting: one vehicle is the operator's to fly
        (False, K.SELECT_CONTROLLER, False),
        (False, K.SELECT_MISSION, True),
    ],
)
def test_a_views_command_for_one_vehicle_during_the_sequence(
    auto: bool, kind: CommandKind, refused: bool
) -> None:
    op = FleetOperator(config(auto=auto), NAMES)
    refusal = op.vehicle_command_refusal("quad2", kind)
    assert (refusal is not None) == refused
    if refusal is not None:
        assert refusal.kind == "refused" and refusal.message.startswith(f"quad2: {kind}: refused")


def test_operator_mode_waits_again_once_every_vehicle_is_down_after_a_flight() -> None:
    op = FleetOperator(config(auto=False), NAMES)
    op.formation_command(K.START_TRIAL)
    flying(op)
    assert op.vehicle_command_refusal("quad1", K.ARM) is not None
    op.step(20.0, fleet(S.LANDED, flew=True, trial_completed=True))
    assert op.phase == FleetPhase.WAITING
    assert op.vehicle_command_refusal("quad1", K.ARM) is None


def test_after_giving_up_arming_nothing_is_asked_again() -> None:
    op = FleetOperator(config(arm_timeout_s=10.0, resend_s=1.0), NAMES)
    op.step(0.0, fleet(S.IDLE, preflight_ok=True))
    vs = with_(fleet(S.ARMED, armed=True), "quad2", state=S.IDLE, preflight_ok=False)
    assert op.step(10.5, vs).give_up
    assert op.step(12.0, vs).commands == ()


def test_a_separation_breach_between_a_landing_and_a_flying_vehicle_is_a_breach() -> None:
    op = flying(FleetOperator(config(rule=FormationRule.HOLD, min_separation_m=0.8), NAMES))
    vs = with_(trial(), "quad1", state=S.LANDING, trial_completed=True, p_world_m=(-0.4, 0, 0.8))
    step = op.step(5.0, vs)
    assert [e.kind for e in step.events] == ["separation_breach"]
    # The one landing after its trial lands on; the others hold.
    assert step.commands == (("quad2", K.HOLD), ("quad3", K.HOLD))


def test_a_monitor_failure_is_never_a_clean_exit() -> None:
    ok = dict.fromkeys(NAMES, int(ExitCode.OK))
    assert fleet_exit_code(ok, NAMES, [], gave_up=False) == ExitCode.OK
    assert fleet_exit_code(ok, NAMES, [], gave_up=False, monitor_failed=True) == (
        ExitCode.ENDED_EARLY
    )
    codes = {**ok, "quad2": 130}
    assert fleet_exit_code(codes, NAMES, [], gave_up=False, monitor_failed=True) == 130


def test_a_hold_longer_than_the_state_machines_loiter_timeout_is_the_fleets_to_end(
    tmp_path: Path,
) -> None:
    s = _formation_settings(tmp_path)
    f = s.mission.formation
    assert f is not None
    long_hold = replace(s, mission=replace(s.mission, formation=replace(f, hold_timeout_s=90.0)))
    for v in f.vehicles:
        assert vehicle_settings(long_hold, v).fsm.loiter_timeout_s > 90.0
        assert s.fsm.loiter_timeout_s < 90.0


def test_a_stop_ends_the_fleets_sequence_before_the_next_monitor_step(tmp_path: Path) -> None:
    fleet, fakes = _fleet_with_fakes(tmp_path)
    fleet.request_stop(2)
    fleet.monitor_once(0.0)  # the vehicles still idle: without the stop, ARM to every vehicle
    assert all(f.commands == [] and f.stops == [2] for f in fakes.values())


def test_a_monitor_that_raises_stops_every_vehicle_and_the_exit_is_not_clean(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import asyncio

    fleet, fakes = _fleet_with_fakes(tmp_path)

    def broken(now_s: float, vehicles: object) -> FleetStep:
        raise ValueError("a bug in the operator")

    monkeypatch.setattr(fleet.operator, "step", broken)
    asyncio.run(asyncio.wait_for(fleet._monitor(), timeout=2.0))  # returns: it does not go on
    assert all(f.stops == [None] for f in fakes.values())
    assert fleet._monitor_failed and fleet.operator.phase == FleetPhase.STOPPED


def test_a_views_sequence_command_for_one_vehicle_is_refused_a_land_goes_through(
    tmp_path: Path,
) -> None:
    fleet, fakes = _fleet_with_fakes(tmp_path)
    assert fleet.operator.phase == FleetPhase.ARMING  # auto: the sequence runs
    fleet._command("quad2", OperatorCommand(K.TAKEOFF))
    assert fakes["quad2"].commands == []
    fleet._command("quad2", OperatorCommand(K.LAND))
    assert fakes["quad2"].commands == [K.LAND]


def test_a_start_missed_in_a_mocap_hold_is_queued_again_soon_while_the_vehicle_is_ready() -> None:
    op = flying(FleetOperator(config(resend_s=1.0, start_retry_s=0.1), NAMES))  # start at t = 2
    started = with_(trial(), "quad2", state=S.HOLD)
    assert op.step(2.05, started).commands == ()  # in the hold: commands wait
    back = with_(trial(), "quad2", state=S.TAKEOFF, ready_for_trial=True)
    assert op.step(2.3, back).commands == (("quad2", K.START_TRIAL),)
    assert op.step(2.35, back).commands == ()
    assert op.step(2.45, with_(back, "quad2", state=S.TRIAL)).commands == ()
    assert op.out == []


def test_a_vehicle_whose_tick_keeps_failing_in_the_air_has_left_the_formation(
    tmp_path: Path,
) -> None:
    fleet, fakes = _fleet_with_fakes(tmp_path)
    fakes["quad1"].tick.state = S.TRIAL
    assert not fleet.status("quad1", 0.0).tick_failing
    fakes["quad1"].tick.controller_failing = True
    assert fleet.status("quad1", 0.0).tick_failing
    op = flying(FleetOperator(config(rule=FormationRule.HOLD), NAMES))
    step = op.step(5.0, with_(trial(), "quad1", tick_failing=True))
    assert step.commands == (("quad2", K.HOLD), ("quad3", K.HOLD))
    assert "quad1 left the formation (its control tick keeps failing)" in step.events[0].message


def test_the_fleet_sees_a_vehicle_failing_on_the_tick_it_hands_to_px4_land(
    tmp_path: Path,
) -> None:
    # quad1's real control tick, raising every tick in its trial (fake clock, no sockets): the
    # tick that asks PX4 to land is the first the fleet sees as failing, and the departure.
    fleet = FleetService(_formation_settings(tmp_path))
    tick = fleet.services["quad1"].tick
    tick.fsm.memory = FsmState(state=S.TRIAL)
    op = flying(FleetOperator(config(rule=FormationRule.HOLD), NAMES))
    air = Px4State(link_up=True, armed=True, offboard=True, mode="OFFBOARD")
    period_s = 1.0 / 30.0
    seen: list[tuple[int, bool, bool]] = []  # (tick, handed over on it, the fleet sees failing)
    departures: list[int] = []
    for k in range(2 * tick.s.fsm.max_solver_fallbacks):
        t_s = 5.0 + k * period_s
        r = tick.after_error(t_s, None, air)
        status = fleet.status("quad1", t_s)
        seen.append((k, r.request == Px4Request.PX4_LAND, status.tick_failing))
        step = op.step(t_s, [status if v.name == "quad1" else v for v in trial()])
        if any("quad1 left the formation" in e.message for e in step.events):
            departures.append(k)
    first_handover = next(k for k, handed, _ in seen if handed)
    first_failing = next(k for k, _, failing in seen if failing)
    assert first_handover == tick.s.fsm.max_solver_fallbacks - 1  # the 15th failure in a row
    assert first_failing == first_handover
    assert all(failing for k, _, failing in seen if k >= first_handover)
    assert departures == [first_handover]


def test_a_vehicles_run_that_raises_stops_every_vehicle_then_is_raised(tmp_path: Path) -> None:
    import asyncio

    fleet, fakes = _fleet_with_fakes(tmp_path)

    async def crash() -> int:
        raise RuntimeError("a bug in quad2's service")

    async def until_stopped(fake: _FakeService) -> int:
        while not fake.stops:
            await asyncio.sleep(0.001)
        return 130

    async def fly() -> None:
        fleet._tasks = {
            n: asyncio.create_task(crash() if n == "quad2" else until_stopped(fakes[n]))
            for n in NAMES
        }
        await fleet._until_done()

    with pytest.raises(RuntimeError, match="quad2"):
        asyncio.run(asyncio.wait_for(fly(), timeout=2.0))
    assert all(f.stops == [None] for f in fakes.values())
    assert fleet.operator.phase == FleetPhase.STOPPED
