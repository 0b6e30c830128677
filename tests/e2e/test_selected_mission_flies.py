"""The dashboard's selectors against the mock vehicle: pick another mission and controller on the
ground, then one click (the demo's "Start trial") flies them.

The mock is ``groundstation mock`` (a subprocess, real zenoh and UDP, the wall clock). The live
service runs in this process, on its own thread and loop, because the test plays the dashboard:
it sends the commands the dashboard's callbacks send (through ``OneClickStart``, as the demo
wires it) and reads the snapshots the dashboard would draw. Under SCHED_FIFO when permitted, as
``fly --realtime`` and the rest of this rig (see conftest).
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import os
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from types import ModuleType
from typing import TYPE_CHECKING

import numpy as np
import pytest

from groundstation.analysis.arrays import load_log
from groundstation.analysis.segment import trial_metrics
from groundstation.config.calibration_dir import load_calibration
from groundstation.config.mission_loader import load_mission, parse_mission
from groundstation.config.mocap_config import load_mocap_config
from groundstation.core.live_view import LiveSnapshot, MissionView, OperatorCommand
from groundstation.core.missions import Reference
from groundstation.edges.mavlink.link_config import Px4LinkConfig
from groundstation.edges.mcap_log import read_log
from groundstation.live.operator import OneClickStart
from groundstation.live.service import LiveService
from groundstation.live.settings import LiveSettings

if TYPE_CHECKING:
    from conftest import Lab

pytestmark = [pytest.mark.e2e, pytest.mark.timeout(150)]

COM_OF_LOSS_T_S = 1.0
"""The mock's offboard-loss timeout."""


def rig_of(lab: Lab) -> ModuleType:
    """The e2e rig's module (tests/e2e/conftest.py) by way of its fixture's object: imported by
    name, ``conftest`` could be another directory's."""
    return sys.modules[type(lab).__module__]


def _all_threads(policy: int, priority: int) -> None:
    for tid in os.listdir("/proc/self/task"):
        with contextlib.suppress(ProcessLookupError):
            os.sched_setscheduler(int(tid), policy, os.sched_param(priority))


@contextlib.contextmanager
def realtime(lab: Lab) -> Iterator[None]:
    """This process under SCHED_FIFO while the flight runs (when the rig uses it). The service's
    build thread puts itself back to normal scheduling (the tube design is not RT work)."""
    rig = rig_of(lab)
    if not rig.REALTIME:
        yield
        return
    _all_threads(os.SCHED_FIFO, rig.RT_PRIORITY)
    try:
        yield
    finally:
        _all_threads(os.SCHED_OTHER, 0)


class Operator:
    """Plays the dashboard: sends what its callbacks send, sees what it would draw."""

    def __init__(self, submit: Callable[[OperatorCommand], None]) -> None:
        self.one_click = OneClickStart(submit)
        self.snapshots: list[LiveSnapshot] = []
        self.views: list[MissionView] = []

    def update(self, snap: LiveSnapshot) -> None:
        self.one_click.update(snap)
        self.snapshots.append(snap)

    def send(self, kind: str, arg: str = "") -> None:
        self.one_click.submit(OperatorCommand(kind, arg, client_id=1))

    @property
    def now(self) -> LiveSnapshot:
        return self.snapshots[-1]

    def wait(self, what: str, ok: object, timeout_s: float) -> LiveSnapshot:
        assert callable(ok)
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.snapshots and ok(self.now):
                return self.now
            time.sleep(0.02)
        last = self.now if self.snapshots else None
        raise AssertionError(
            f"timed out after {timeout_s:.0f} s waiting for {what}; state "
            f"{last.flight_state if last else '?'}, last result "
            f"{last.last_command_result if last else '?'!r}"
        )


def test_a_selected_mission_and_controller_are_what_one_click_flies(lab: Lab) -> None:
    lab.start_mock()
    first = lab.mission("circle", rate_hz=20.0)
    chosen = lab.mission("takeoff", rate_hz=30.0)
    log_path = lab.work / "live-select.mcap"
    settings = LiveSettings(
        mission=load_mission(first),
        controller="lqr",
        calibration=load_calibration(str(lab.cal_dir)),
        mocap=load_mocap_config(lab.cal_dir / "mocap.toml"),
        link=Px4LinkConfig(url=f"udpin://127.0.0.1:{lab.gs_port}"),
        log_path=log_path,
        auto=False,
    )
    # The service is built after the operator, whose clicks must reach it: late binding.
    holder: list[LiveService] = []
    op = Operator(lambda cmd: holder[0].submit(cmd))
    service = LiveService(settings, views=[op.update], mission_view=op.views.append)
    holder.append(service)
    exit_code: list[int] = []
    thread = threading.Thread(
        target=lambda: exit_code.append(asyncio.run(service.run())), daemon=True
    )
    thread.start()
    failed: AssertionError | None = None
    try:
        with realtime(lab):
            fly(op, chosen)
    except AssertionError as exc:
        failed = exc
    finally:
        if thread.is_alive() and service._loop is not None:
            service._loop.call_soon_threadsafe(service.request_stop)
        thread.join(timeout=60.0)
    assert not thread.is_alive(), "the service did not stop"
    if failed is not None:
        tail = [f"{e['kind']}: {e['message']}" for e in read_log(log_path).topic("/events")]
        raise AssertionError(f"{failed}\nthe service's events:\n" + "\n".join(tail[-40:]))
    assert exit_code == [0]
    check_log(log_path, chosen, lab)


def fly(op: Operator, chosen: Path) -> None:
    op.wait("the link and mocap", lambda s: s.link_up and s.mocap_rate_hz > 50.0, 30.0)
    assert op.now.mission_name == "circle" and op.now.controller == "lqr"
    assert op.views[-1].name == "circle"

    op.send("select_mission", str(chosen))
    op.wait("the mission", lambda s: s.last_command_result.startswith("select_mission: acc"), 10.0)
    op.send("select_controller", "tube-mpc")
    op.wait(
        "the controller", lambda s: s.last_command_result.startswith("select_controller: acc"), 10.0
    )
    snap = op.now
    assert (snap.mission_name, snap.mission_source, snap.controller) == (
        "takeoff",
        str(chosen),
        "tube-mpc",
    )
    assert op.views[-1].name == "takeoff"
    assert op.views[-1].reference_path_world_m[0] == (0.0, 0.0, 0.0)

    # One click, as in the demo: Start trial arms, then takes off once armed. Preflight waits
    # for PX4 (the mock) to fuse vision: click again while it refuses, as an operator would.
    deadline = time.monotonic() + 60.0
    while op.now.flight_state in ("idle", "landed"):
        assert time.monotonic() < deadline, f"never armed: {op.now.last_command_result}"
        op.send("start_trial")
        with contextlib.suppress(AssertionError):
            op.wait("arming", lambda s: s.flight_state not in ("idle", "landed"), 3.0)
    op.wait("the trial", lambda s: s.flight_state == "trial", 40.0)
    op.wait("the tube", lambda s: s.tube_halfwidth_m is not None, 5.0)

    # In the air the selectors are refused, with the reason, and nothing changes.
    op.send("select_controller", "lqr")
    refused = op.wait(
        "the refusal", lambda s: s.last_command_result.startswith("select_controller: ref"), 5.0
    )
    assert "trial running" in refused.last_command_result
    assert op.now.controller == "tube-mpc"

    op.wait("the landing", lambda s: s.flight_state == "landed" and not s.armed, 60.0)


def check_log(log_path: Path, chosen: Path, lab: Lab) -> None:
    log = read_log(log_path)
    assert log.complete
    ev = [(e["kind"], e["message"]) for e in log.topic("/events")]
    faults = [m for k, m in ev if k == "fsm" and m.startswith("fault")]
    assert not faults, faults

    # The selection, with the mission's text and the controller's config.
    selections = [m for k, m in ev if k == "selection"]
    assert len(selections) == 2
    records = json.loads(selections[-1].split("\n", 1)[1])
    assert records["mission"]["name"] == "takeoff"
    assert records["mission"]["text"] == chosen.read_text()
    assert records["controller"]["name"] == "tube-mpc"
    mission = parse_mission(records["mission"]["text"], str(chosen))

    # The trial flown is the selected one, with the selected controller at its rate.
    assert ("trial_start", "trial takeoff starts") in ev
    assert any(k == "refused" and "trial running" in m for k, m in ev)
    trial = [r for r in log.topic("/reference") if r["phase"] == "trial"]
    mt = np.array([r["mission_t_s"] for r in trial])
    p = np.array([r["p_world_m"] for r in trial])
    assert mt.max() >= mission.duration_s - 0.2, "the trial was not flown to its end"
    ref = Reference(mission)
    expected = np.array([ref.sample(float(t)).p_world_m for t in mt])
    assert np.allclose(p, expected, atol=1e-6)
    t0, t1 = trial[0]["t_s"], trial[-1]["t_s"]
    diag = [d for d in log.topic("/control/diagnostics") if t0 <= d["t_s"] <= t1]
    assert {d["controller"] for d in diag} == {"tube-mpc"}
    period = float(np.median(np.diff([d["t_s"] for d in diag])))
    assert period == pytest.approx(1.0 / 30.0, rel=0.05)
    tubes = [m for m in log.topic("/control/tube") if t0 <= m["t_s"] <= t1]
    assert len(tubes) >= 0.9 * len(diag)

    # Measured against the selected mission (the log's metadata still names the first one).
    metrics = trial_metrics(load_log(log_path), mission, None).as_json()
    assert metrics["mission"] == "takeoff"
    assert len(metrics["steps"]) == 1
    rise = metrics["steps"][0]["rise_time_s"]
    assert rise is not None and 0.5 < rise < 4.0, metrics
    poses = log.topic("/mocap/quad1/pose")
    assert max(m["pose"]["position"]["z"] for m in poses) > 0.9
    assert rig_of(lab).max_setpoint_gap_in_offboard(log) < COM_OF_LOSS_T_S
    status = lab.status()
    assert not status["armed"] and status["on_ground"]
