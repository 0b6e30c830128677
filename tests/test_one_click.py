"""The demo's one-click "Start trial": arm, then take off once armed, and never a take-off the
operator did not ask for."""

from __future__ import annotations

from types import SimpleNamespace
from typing import Any

from groundstation.core.live_view import OperatorCommand
from groundstation.live.operator import OneClickStart


def snap(state: str, result: str = "") -> Any:
    return SimpleNamespace(flight_state=state, last_command_result=result)


class Rig:
    def __init__(self) -> None:
        self.sent: list[str] = []
        self.t = 0.0
        self.click = OneClickStart(lambda c: self.sent.append(c.kind), clock=lambda: self.t)

    def press(self, kind: str = "start_trial") -> None:
        self.click.submit(OperatorCommand(kind, client_id=1))


def test_a_second_click_survives_the_first_clicks_refusal_still_shown() -> None:
    r = Rig()
    r.click.update(snap("idle"))
    r.press()
    r.click.update(snap("idle", "arm: refused: preflight: mocap rate not measured yet"))
    r.press()  # the operator clicks again; the panel still shows the first refusal
    r.click.update(snap("idle", "arm: refused: preflight: mocap rate not measured yet"))
    r.click.update(snap("preflight", "arm: refused: preflight: mocap rate not measured yet"))
    r.click.update(snap("armed", "arm: accepted"))
    assert r.sent == ["arm", "arm", "takeoff"]


def test_a_refused_arm_drops_the_takeoff() -> None:
    r = Rig()
    r.click.update(snap("idle", "land: accepted"))
    r.press()
    r.click.update(snap("idle", "arm: refused: PX4 not ready"))
    r.click.update(snap("armed", "arm: accepted"))  # armed later by other means
    assert r.sent == ["arm"]


def test_arming_landing_or_aborting_by_hand_drops_the_takeoff() -> None:
    for manual in ("arm", "land", "abort"):
        r = Rig()
        r.click.update(snap("idle"))
        r.press()
        r.press(manual)
        r.click.update(snap("armed", "arm: accepted"))
        assert r.sent == ["arm", manual], manual


def test_a_click_whose_arm_never_got_going_expires() -> None:
    r = Rig()
    r.click.update(snap("idle"))
    r.press()
    r.t = OneClickStart.PENDING_TAKEOFF_S + 1.0
    r.click.update(snap("idle"))
    r.click.update(snap("armed", "arm: accepted"))
    assert r.sent == ["arm"]


def test_a_slow_preflight_keeps_the_takeoff() -> None:
    r = Rig()
    r.click.update(snap("idle"))
    r.press()
    r.click.update(snap("preflight"))
    r.t = OneClickStart.PENDING_TAKEOFF_S + 5.0
    r.click.update(snap("preflight"))
    r.click.update(snap("armed", "arm: accepted"))
    assert r.sent == ["arm", "takeoff"]
