"""The automatic operator and the run's end, on a fake clock (the one-click start, which shares
its take-off sequence, is in tests/test_one_click.py)."""

from __future__ import annotations

from pathlib import Path

import pytest

from groundstation.config.calibration_dir import load_calibration
from groundstation.config.mission_loader import load_mission
from groundstation.config.mocap_config import load_mocap_config
from groundstation.core.flight_fsm import FlightState, Px4Request
from groundstation.edges.mavlink.link_config import Px4LinkConfig
from groundstation.live.ending import StopRequest, run_end
from groundstation.live.operator import AutoOperator
from groundstation.live.preflight import PreflightCondition, PreflightRefusal
from groundstation.live.requests import Px4Requests
from groundstation.live.settings import ExitCode, LiveSettings

REPO = Path(__file__).resolve().parents[1]


NO_MOCAP = PreflightRefusal(PreflightCondition.MOCAP_FRESH, "no fresh mocap")
NO_LINK = PreflightRefusal(PreflightCondition.LINK, "no PX4 heartbeat")


def far(d_m: float) -> PreflightRefusal:
    return PreflightRefusal(
        PreflightCondition.VISION_FUSED, f"PX4 local position {d_m:.2f} m from mocap"
    )


def test_auto_arms_once_preflight_passes_then_takes_off_once_armed() -> None:
    auto = AutoOperator(arm_timeout_s=30.0)
    s1 = auto.step(0.0, FlightState.IDLE, NO_MOCAP, "")
    assert s1.command is None and s1.event is not None and s1.event.kind == "preflight_wait"
    # The same reason is said once.
    assert auto.step(0.1, FlightState.IDLE, NO_MOCAP, "").event is None
    s2 = auto.step(0.2, FlightState.IDLE, None, "")
    assert s2.command is not None and s2.command.kind == "arm"
    assert auto.step(0.3, FlightState.PREFLIGHT, None, "").command is None
    s3 = auto.step(2.0, FlightState.ARMED, None, "arm: accepted")
    assert s3.command is not None and s3.command.kind == "takeoff"
    assert auto.step(2.1, FlightState.ARMED, None, "").command is None  # once


def test_auto_says_one_line_per_changed_condition_never_one_per_tick() -> None:
    """EKF2 aligning for 35 s at 30 Hz: the distance in the text changes every tick, the
    condition does not. Lines: one per change of condition, with the time waited."""
    auto = AutoOperator(arm_timeout_s=90.0)
    lines = []
    t = 0.0
    while t < 40.0:
        if t < 2.0:
            why: PreflightRefusal | None = NO_MOCAP
        elif t < 35.0:
            why = far(180.0 * (35.0 - t) / 35.0 + 0.3)
        else:
            why = None
        step = auto.step(t, FlightState.IDLE, why, "")
        if step.event is not None:
            lines.append(step.event.message)
        if step.command is not None:
            break
        t += 1.0 / 30.0
    assert len(lines) == 2, lines
    assert lines[0].startswith("waiting to arm: no fresh mocap (0.0 s so far)")
    assert (
        lines[1].startswith("waiting to arm: PX4 local position") and "(2.0 s so far)" in lines[1]
    )
    assert t == pytest.approx(35.0, abs=0.05)


def test_auto_retries_a_refused_arm_and_gives_up_after_its_timeout() -> None:
    auto = AutoOperator(arm_timeout_s=5.0)
    assert auto.step(0.0, FlightState.IDLE, None, "").command is not None
    again = auto.step(1.0, FlightState.IDLE, None, "arm: refused: PX4 did not arm in time")
    assert again.command is not None and again.command.kind == "arm"
    out = auto.step(5.1, FlightState.IDLE, NO_LINK, "")
    assert out.give_up and out.event is not None
    assert out.event.message == "could not arm within 5 s (fly --arm-timeout): no PX4 heartbeat"
    assert "\n" not in out.event.message


def settings(auto: bool = True) -> LiveSettings:
    return LiveSettings(
        mission=load_mission(REPO / "missions" / "takeoff.toml"),
        controller="lqr",
        calibration=load_calibration(str(REPO / "calibration")),
        mocap=load_mocap_config(REPO / "calibration" / "mocap.toml"),
        link=Px4LinkConfig(),
        log_path=Path("unused.mcap"),
        auto=auto,
    )


S = settings()
KW = {"flew": True, "trial_completed": True, "ended_by": "", "abort_t_s": None}


@pytest.mark.parametrize(
    ("state", "armed", "link_up", "stop", "kw", "code"),
    [
        (FlightState.LANDED, False, True, None, KW, ExitCode.OK),
        (FlightState.LANDED, True, True, None, KW, None),  # still armed
        (FlightState.LANDED, False, True, None, KW | {"trial_completed": False}, 2),
        (FlightState.IDLE, False, True, None, KW | {"flew": False}, None),
        (FlightState.TRIAL, True, True, StopRequest(0.0, 2), KW, None),
        (FlightState.LANDED, False, True, StopRequest(0.0, 2), KW, 130),
        (FlightState.LANDED, False, True, StopRequest(0.0, None), KW, ExitCode.OK),
        (FlightState.TRIAL, True, True, StopRequest(-31.0, 15), KW, ExitCode.SHUTDOWN_TIMEOUT),
        (FlightState.ABORT, True, False, None, KW | {"abort_t_s": -11.0}, ExitCode.LINK_LOST),
        (FlightState.ABORT, True, False, None, KW | {"abort_t_s": -9.0}, None),
    ],
)
def test_the_run_ends_with_its_exit_code(
    state: FlightState,
    armed: bool,
    link_up: bool,
    stop: StopRequest | None,
    kw: dict[str, object],
    code: int | None,
) -> None:
    end = run_end(S, 0.0, state, armed=armed, link_up=link_up, stop=stop, **kw)  # type: ignore[arg-type]
    assert (end.code if end is not None else None) == code


def test_operator_mode_runs_until_stopped() -> None:
    s = settings(auto=False)
    assert run_end(s, 0.0, FlightState.LANDED, armed=False, link_up=True, stop=None, **KW) is None  # type: ignore[arg-type]


def test_an_unknown_px4_request_raises() -> None:
    reqs = Px4Requests(
        link=None,  # type: ignore[arg-type]
        clock=lambda: 0.0,
        arm_deadline_s=1.0,
        on_event=lambda e: None,
    )
    with pytest.raises(ValueError):
        reqs.issue("land_now")  # type: ignore[arg-type]
    assert Px4Request("px4_land") is Px4Request.PX4_LAND


def test_the_readme_timeout_table_is_the_state_machines() -> None:
    from groundstation.core.flight_fsm import FsmConfig
    from groundstation.live.timeouts import timeout_table

    text = (REPO / "README.md").read_text()
    table = text.split("<!-- timeout-table -->\n")[1].split("\n<!-- /timeout-table -->")[0]
    assert table == timeout_table(FsmConfig(), LiveSettings.auto_arm_timeout_s)


def test_one_click_hold_drops_the_takeoff_and_a_ready_start_goes_through() -> None:
    from types import SimpleNamespace

    from groundstation.core.live_view import CommandKind, OperatorCommand
    from groundstation.live.operator import OneClickStart

    sent: list[str] = []
    click = OneClickStart(lambda c: sent.append(c.kind), clock=lambda: 0.0)

    def update(state: str) -> None:
        click.update(SimpleNamespace(flight_state=state, last_command_result=""))  # type: ignore[arg-type]

    update("idle")
    click.submit(OperatorCommand(CommandKind.START_TRIAL))
    click.submit(OperatorCommand(CommandKind.HOLD))
    update("armed")
    assert sent == ["arm", "hold"]
    # Ready at the start (start_on_command): "Start trial" in the air is the command itself.
    sent.clear()
    update("takeoff")
    click.submit(OperatorCommand(CommandKind.START_TRIAL))
    assert sent == ["start_trial"]
