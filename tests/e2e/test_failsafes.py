"""Failsafes end to end: ``groundstation fly`` and ``groundstation mock`` as subprocesses.

- mocap dropout mid-flight: a short one is held through (level, hover thrust) and the trial
  resumes; one longer than ``mocap_hold_s`` hands the vehicle to PX4 land;
- the service killed (SIGKILL) mid-flight: the mock's offboard-loss failsafe (COM_OF_LOSS_T)
  lands it, and the log the dead process leaves is readable;
- the mock, like PX4, refuses OFFBOARD while armed without a setpoint stream (pymavlink);
- SIGINT / SIGTERM (and a second signal) mid-flight: PX4 lands the vehicle and the log is closed.
"""

from __future__ import annotations

import math
import signal
import time
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import pytest
from pymavlink import mavutil

from groundstation.analysis.trial import analyze_log
from groundstation.config.calibration_dir import load_calibration
from groundstation.core.flight_fsm import FsmConfig
from groundstation.edges.mcap_log import read_log

if TYPE_CHECKING:
    from conftest import Flight, Lab

pytestmark = [pytest.mark.e2e, pytest.mark.timeout(150)]

COM_OF_LOSS_T_S = 1.0
EXIT_ENDED_EARLY = 2
MOCAP_HOLD_S = FsmConfig().mocap_hold_s
AUTO_LAND = (4, 6)
"""PX4 AUTO.LAND: (main mode, sub mode)."""


def kinds(flight: Flight) -> list[str]:
    return [k for _, k, _ in flight.events()]


def first(flight: Flight, kind: str, contains: str = "", after: float = -math.inf) -> float:
    for t, k, m in flight.events():
        if k == kind and contains in m and t >= after:
            return t
    raise AssertionError(f"no {kind!r} event containing {contains!r} after {after}")


def px4_modes_seen(flight: Flight) -> set[tuple[int, int]]:
    out = set()
    for m in flight.log().topic("/vehicle/telemetry"):
        if m["direction"] == "in" and m["name"] == "HEARTBEAT" and m["fields"]["_sysid"] == 1:
            cm = int(m["fields"]["custom_mode"])
            out.add(((cm >> 16) & 0xFF, (cm >> 24) & 0xFF))
    return out


def test_a_mocap_dropout_is_held_through_and_a_long_one_hands_to_px4_land(lab: Lab) -> None:
    lab.start_mock()
    flight = lab.fly(lab.mission("hover"), "lqr")
    flight.wait_for(r"trial_start: ", 60.0)
    time.sleep(1.0)
    lab.faults({"mocap-dropout": True}, for_s=0.25)
    flight.wait_for(r"mocap back: resuming", 5.0)
    time.sleep(1.5)
    lab.faults({"mocap-dropout": True}, for_s=6.0)
    code = flight.wait(60.0)
    assert code == EXIT_ENDED_EARLY, flight.proc.stderr()[-3000:]
    lab.wait_landed_disarmed(30.0)

    log = flight.log()
    assert log.complete
    t_short = first(flight, "fsm", "fault: mocap stale")
    t_back = first(flight, "fsm", "mocap back: resuming", after=t_short)
    assert t_back - t_short < MOCAP_HOLD_S
    # The hold paused nothing: the mission clock ran on through it (trial time = wall time).
    t_trial = first(flight, "trial_start")
    resumed = next(
        r for r in log.topic("/reference") if r["t_s"] > t_back and r.get("phase") == "trial"
    )
    assert resumed["mission_t_s"] == pytest.approx(resumed["t_s"] - t_trial, abs=0.005)
    t_long = first(flight, "fsm", "fault: mocap stale", after=t_back)
    t_land = first(flight, "fsm", "fault: mocap lost: PX4 land", after=t_long)
    # The hold lasts mocap_hold_s, give or take a control period.
    assert MOCAP_HOLD_S - 0.04 <= t_land - t_long <= MOCAP_HOLD_S + 0.1
    assert first(flight, "command", "px4_land: ACCEPTED", after=t_land) - t_land < 0.5
    assert AUTO_LAND in px4_modes_seen(flight)
    # While holding: level attitude at hover thrust, at the control rate.
    hover = load_calibration(str(lab.cal_dir)).params.hover_throttle
    held = [
        s
        for s in log.topic("/control/setpoint")
        if s.get("phase") == "hold" and t_long <= s["t_s"] <= t_land
    ]
    assert len(held) >= int(MOCAP_HOLD_S * 30) - 2
    for s in held:
        assert s["thrust_normalized"] == pytest.approx(hover)
        w, x, y, _z = s["q_world_body"]
        assert math.hypot(x, y) < 1e-9 and abs(w) > 0.0
    # PX4 never went without setpoints until it had switched to AUTO.LAND.
    assert flight.max_setpoint_gap_in_offboard() < COM_OF_LOSS_T_S
    assert "flight_ended_early" in kinds(flight)


def test_killing_the_service_mid_flight_lets_px4s_offboard_loss_failsafe_land(lab: Lab) -> None:
    lab.start_mock()
    flight = lab.fly(lab.mission("hover"), "lqr")
    flight.wait_for(r"trial_start: ", 60.0)
    time.sleep(1.0)
    before = lab.status()
    assert before["armed"] and before["mode"] == "OFFBOARD" and not before["on_ground"]
    flight.proc.popen.send_signal(signal.SIGKILL)
    assert flight.wait(5.0) == -signal.SIGKILL
    t_kill = before["t_s"]

    def failsafe() -> dict[str, Any] | None:
        s = lab.status()
        return s if s["failsafe"] == "offboard_loss" else None

    during = lab.wait_until("the offboard-loss failsafe", failsafe, 5.0)
    assert during["mode"] == "AUTO.LAND"
    t_fs = next(t for t, text in during["events"] if "Failsafe: no offboard" in text)
    # COM_OF_LOSS_T after the last setpoint (which left at most a tick before the status read).
    assert COM_OF_LOSS_T_S - 0.1 <= t_fs - t_kill <= COM_OF_LOSS_T_S + 0.5
    after = lab.wait_landed_disarmed(30.0)
    assert after["failsafe"] in (None, "offboard_loss")

    # The killed process leaves a log that reads up to its last flush (<= 0.5 s before).
    log = read_log(flight.log_path)
    assert not log.complete
    assert log.end_t_s is not None
    trial = [r for r in log.topic("/reference") if r["mission_t_s"] >= 0.0]
    assert trial and trial[-1]["mission_t_s"] > 0.4
    assert analyze_log(flight.log_path).window_s[1] > 0.4


def _ack(conn: Any, command: int, timeout_s: float = 3.0) -> int:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        msg = conn.recv_match(type="COMMAND_ACK", blocking=True, timeout=0.2)
        if msg is not None and msg.command == command:
            return int(msg.result)
    raise AssertionError(f"no COMMAND_ACK for command {command} in {timeout_s} s")


def _mode(conn: Any, timeout_s: float = 3.0) -> tuple[int, bool]:
    """(main mode, armed) from the next vehicle HEARTBEAT."""
    msg = conn.recv_match(type="HEARTBEAT", blocking=True, timeout=timeout_s)
    assert msg is not None, "no HEARTBEAT"
    return (int(msg.custom_mode) >> 16) & 0xFF, bool(msg.base_mode & 128)


def _command(conn: Any, command: int, *params: float) -> int:
    p = [*params, *([0.0] * (7 - len(params)))]
    conn.mav.command_long_send(1, 1, command, 0, *p)
    return _ack(conn, command)


def test_the_mock_refuses_offboard_while_armed_without_a_setpoint_stream(lab: Lab) -> None:
    m = mavutil.mavlink
    lab.start_mock("--skip-preflight")
    conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{lab.gs_port}", source_system=255)
    try:
        assert conn.wait_heartbeat(timeout=10) is not None
        offboard = (m.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 6)
        posctl = (m.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 3)
        # Disarmed: PX4 takes OFFBOARD even without setpoints (and leaves it again).
        assert _command(conn, m.MAV_CMD_DO_SET_MODE, *offboard) == m.MAV_RESULT_ACCEPTED
        assert _command(conn, m.MAV_CMD_DO_SET_MODE, *posctl) == m.MAV_RESULT_ACCEPTED
        assert _command(conn, m.MAV_CMD_COMPONENT_ARM_DISARM, 1.0) == m.MAV_RESULT_ACCEPTED
        # Armed, no stream: refused, and the vehicle stays in POSCTL.
        result = _command(conn, m.MAV_CMD_DO_SET_MODE, *offboard)
        assert result == m.MAV_RESULT_TEMPORARILY_REJECTED
        conn.recv_match(type="HEARTBEAT", blocking=True, timeout=2)  # one already in flight
        assert _mode(conn) == (3, True)
        # After > 1 s of setpoints with thrust it is accepted.
        t_end = time.monotonic() + 1.3
        while time.monotonic() < t_end:
            conn.mav.set_attitude_target_send(0, 1, 1, 7, [1.0, 0.0, 0.0, 0.0], 0, 0, 0, 0.05)
            time.sleep(0.05)
        assert _command(conn, m.MAV_CMD_DO_SET_MODE, *offboard) == m.MAV_RESULT_ACCEPTED
        status = lab.status()
        assert status["mode"] == "OFFBOARD" and status["armed"]
        # Then the stream stops: COM_OF_LOSS_T later PX4's failsafe takes over.
        lab.wait_until(
            "the offboard-loss failsafe", lambda: lab.status()["failsafe"] == "offboard_loss", 4.0
        )
        assert lab.status()["mode"] == "AUTO.LAND"
    finally:
        conn.close()


def test_sigint_and_sigterm_mid_flight_land_and_close_the_log(
    new_lab: Callable[[str], Lab],
) -> None:
    """Three flights at once: SIGINT, SIGTERM, and SIGINT twice (the second stops at once)."""
    cases = {"sigint": [signal.SIGINT], "sigterm": [signal.SIGTERM], "twice": [signal.SIGINT] * 2}
    labs = {name: new_lab(name) for name in cases}
    for lab in labs.values():
        lab.start_mock()
    # Every mock up before any fly: the trials start together, not a mock's start-up apart (on a
    # busy host that stagger reached the 12 s trial, which then ended before its signal).
    runs = {name: (lab, lab.fly(lab.mission("hover"), "lqr")) for name, lab in labs.items()}
    for _lab, flight in runs.values():
        flight.wait_for(r"trial_start: ", 60.0)
    time.sleep(0.5)
    for name, sigs in cases.items():
        for sig in sigs:
            runs[name][1].proc.popen.send_signal(sig)
            time.sleep(0.1)
    for name, sigs in cases.items():
        lab, flight = runs[name]
        code = flight.wait(45.0)
        assert code == 128 + sigs[0], (name, code, flight.proc.stderr()[-2000:])
        log = flight.log()
        assert log.complete, name
        ks = kinds(flight)
        assert "stop_requested" in ks and "service_stop" in ks, name
        landed = lab.wait_landed_disarmed(30.0)
        # Handed over on purpose: PX4 never had to find out by itself (offboard loss).
        first(flight, "command", "px4_land: ACCEPTED")
        assert not any("Failsafe: no offboard" in text for _, text in landed["events"]), name
        assert flight.max_setpoint_gap_in_offboard() < COM_OF_LOSS_T_S, name
        if name == "twice":
            # Gone at once: the log ends before PX4's HEARTBEAT can report AUTO.LAND.
            assert "stop_forced" in ks
        else:
            first(flight, "fsm", "stop: handing over to PX4 land")
            assert AUTO_LAND in px4_modes_seen(flight), name
            assert "state:landed" in ks, name
