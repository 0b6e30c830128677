"""The fault matrix (docs/faults.md): every fault flown against ``groundstation mock`` by
``groundstation fly``, each with its documented response and the same pass criteria.

Pass, for every row (:func:`check_pass`): the vehicle ends landed and disarmed, or holding (armed,
in a PX4 hold mode, still); its true vertical speed at touchdown is below 1 m/s; its true position
is never more than 0.3 m outside the mission's geofence; the log reads (``read_log``: complete or
incomplete, never damaged) up to the fault. The true state is the mock's, polled on its control
channel at 10 Hz by a :class:`TruthRecorder` (the log cannot see what the ground station is
blind to: a lost link, a drifting mocap).

Rows that share a shape fly at once, each in its own lab (mock, ports, calibration copy), at most
three flights at a time: the machine has two cores.
"""

from __future__ import annotations

import contextlib
import math
import os
import resource
import signal
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import pytest

from groundstation.config.mission_loader import load_mission
from groundstation.core.flight_fsm import FsmConfig
from groundstation.edges.mcap_log import LogData, read_log

if TYPE_CHECKING:
    from conftest import Flight, Lab

pytestmark = [pytest.mark.e2e, pytest.mark.timeout(180)]

EXIT_OK = 0
EXIT_ENDED_EARLY = 2
EXIT_LOG_FAILED = 6
FENCE_ALLOWANCE_M = 0.3
"""How far outside the geofence the vehicle may ever be, m."""
TOUCHDOWN_SPEED_MAX_MPS = 1.0
"""Fastest allowed vertical speed at touchdown, m/s."""
LOW_Z_M = 0.25
"""Below this height a descending vehicle is touching down, m."""
MOCAP_HOLD_S = FsmConfig().mocap_hold_s
HOLD_MODES = ("AUTO.LOITER", "POSCTL", "ALTCTL")


# ------------------------------------------------------------------------------ truth


@dataclass
class TruthRecorder:
    """Polls the mock's status (its true state) every ``period_s`` in a thread."""

    lab: Lab
    period_s: float = 0.1
    samples: list[dict[str, Any]] = field(default_factory=list)
    _stop: threading.Event = field(default_factory=threading.Event)
    _thread: threading.Thread | None = None

    def start(self) -> TruthRecorder:
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()
        return self

    def _run(self) -> None:
        while not self._stop.is_set():
            # An answer lost or late: the next poll is 0.1 s away.
            with contextlib.suppress(TimeoutError, ConnectionError, AssertionError):
                self.samples.append(self.lab.status())
            self._stop.wait(self.period_s)

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)

    def touchdown_speed_mps(self) -> float:
        """The fastest true descent seen below ``LOW_Z_M`` (0 if never near the ground), m/s."""
        return max(
            [-s["v_world_mps"][2] for s in self.samples if s["p_world_m"][2] < LOW_Z_M] or [0.0]
        )

    def max_outside_fence_m(self, fence_min: Any, fence_max: Any) -> float:
        """The farthest the true position ever was outside the geofence, m."""
        worst = 0.0
        for s in self.samples:
            p = s["p_world_m"]
            out = [max(fence_min[k] - p[k], p[k] - fence_max[k], 0.0) for k in range(3)]
            worst = max(worst, math.sqrt(sum(o * o for o in out)))
        return worst

    def max_height_m(self) -> float:
        return max([s["p_world_m"][2] for s in self.samples] or [0.0])


@pytest.fixture
def truth() -> Iterator[Callable[[Lab], TruthRecorder]]:
    made: list[TruthRecorder] = []

    def make(lab: Lab) -> TruthRecorder:
        r = TruthRecorder(lab).start()
        made.append(r)
        return r

    yield make
    for r in made:
        r.stop()


def holding(status: dict[str, Any]) -> bool:
    """Armed, in a hold mode, and still."""
    speed = math.sqrt(sum(c * c for c in status["v_world_mps"]))
    return bool(status["armed"]) and status["mode"] in HOLD_MODES and speed < 0.2


def check_pass(
    lab: Lab,
    flight: Flight | None,
    rec: TruthRecorder,
    mission: Path,
    *,
    may_hold: bool = False,
    landed_within_s: float = 40.0,
) -> LogData | None:
    """The pass criteria of every row; returns the log (None without a flight)."""
    if may_hold:
        end = lab.wait_until(
            "the vehicle to be landed or holding",
            lambda: (lambda s: s if holding(s) or (not s["armed"] and s["on_ground"]) else None)(
                lab.status()
            ),
            landed_within_s,
            0.2,
        )
    else:
        end = lab.wait_landed_disarmed(landed_within_s)
    time.sleep(0.3)  # one more poll of the final state
    rec.stop()
    assert rec.max_height_m() > 0.5, "the vehicle never flew"
    speed = rec.touchdown_speed_mps()
    assert speed < TOUCHDOWN_SPEED_MAX_MPS, f"touchdown at {speed:.2f} m/s"
    fence = load_mission(mission).geofence
    out = rec.max_outside_fence_m(fence.min_m, fence.max_m)
    assert out <= FENCE_ALLOWANCE_M, f"{out:.2f} m outside the geofence"
    if not end["armed"]:
        assert end["on_ground"]
    if flight is None:
        return None
    log = read_log(flight.log_path)
    assert log.damage is None, log.damage
    assert log.topic("/vehicle/telemetry"), "no telemetry in the log"
    assert log.topic("/events"), "no events in the log"
    return log


def events(log: LogData) -> list[tuple[float, str, str]]:
    return [(e["t_s"], e["kind"], e["message"]) for e in log.topic("/events")]


def has_event(log: LogData, kind: str, contains: str) -> bool:
    return any(k == kind and contains in m for _, k, m in events(log))


def fault_events(log: LogData) -> list[str]:
    return [m for _, k, m in events(log) if k == "fsm" and m.startswith("fault")]


def hover_mission(directory: Path, name: str, hover_m: tuple[float, float, float]) -> Path:
    """A hover (the fan trial without a fan) at ``hover_m`` for 12 s, in the lab's fence."""
    path = directory / f"{name}.toml"
    path.write_text(
        f'[mission]\nname = "{name}"\nkind = "fan"\nrate_hz = 30.0\nyaw_deg = 0.0\n'
        "duration_s = 12.0\n\n[geofence]\nmin_m = [-1.8, -1.8, 0.0]\nmax_m = [1.8, 1.8, 2.0]\n\n"
        "[disturbance]\npaper_sigma = false\n\n"
        f"[fan]\nhover_m = [{hover_m[0]!r}, {hover_m[1]!r}, {hover_m[2]!r}]\n"
    )
    load_mission(path)
    return path


@dataclass
class Row:
    """One lab flying one row."""

    lab: Lab
    flight: Flight
    rec: TruthRecorder
    mission: Path


def start_rows(
    new_lab: Callable[[str], Lab],
    truth: Callable[[Lab], TruthRecorder],
    names: list[str],
    mission_for: Callable[[Lab, str], Path] | None = None,
    fly_args: Callable[[str], tuple[str, ...]] = lambda _name: (),
    before_fly: Callable[[Lab, str], None] = lambda _lab, _name: None,
) -> dict[str, Row]:
    """A lab per name with its mock; once every mock is up, in each the truth recorder and
    ``fly`` (lqr) on the hover: the trials start together (a mock's start-up before each fly
    staggered them by 10-23 s on a busy host, and a row's 12 s trial could end before the last
    began)."""
    labs = {}
    for name in names:
        labs[name] = lab = new_lab(name)
        lab.start_mock()
    rows = {}
    for name, lab in labs.items():
        mission = mission_for(lab, name) if mission_for else lab.mission("hover")
        rec = truth(lab)
        before_fly(lab, name)
        rows[name] = Row(lab, lab.fly(mission, "lqr", *fly_args(name)), rec, mission)
    return rows


def wait_trials(rows: dict[str, Row], after_s: float = 1.0) -> None:
    for row in rows.values():
        row.flight.wait_for(r"trial_start: ", 80.0)
    time.sleep(after_s)


# ------------------------------------------------------------------------------ mocap


def test_mocap_dropouts_50ms_ride_through_300ms_hold_and_resume_permanent_lands(
    new_lab: Callable[[str], Lab], truth: Callable[[Lab], TruthRecorder]
) -> None:
    """50 ms: below mocap_stale_s (0.1 s), nothing happens. 300 ms: a hold (level, hover thrust)
    and the trial resumes. Permanent: the hold lasts mocap_hold_s, then PX4 land."""
    durations = {"dropout_50ms": 0.05, "dropout_300ms": 0.3, "dropout_permanent": None}
    rows = start_rows(new_lab, truth, list(durations))
    wait_trials(rows)
    for name, dur in durations.items():
        rows[name].lab.faults({"mocap-dropout": True}, for_s=dur)
    codes = {name: row.flight.wait(80.0) for name, row in rows.items()}
    logs = {name: check_pass(r.lab, r.flight, r.rec, r.mission) for name, r in rows.items()}

    short = logs["dropout_50ms"]
    assert codes["dropout_50ms"] == EXIT_OK and short is not None
    assert short.complete and not fault_events(short), fault_events(short)
    mid = logs["dropout_300ms"]
    assert codes["dropout_300ms"] == EXIT_OK and mid is not None and mid.complete
    assert has_event(mid, "fsm", "fault: mocap stale") and has_event(mid, "fsm", "mocap back")
    assert not has_event(mid, "fsm", "PX4 land")
    lost = logs["dropout_permanent"]
    assert codes["dropout_permanent"] == EXIT_ENDED_EARLY and lost is not None and lost.complete
    assert has_event(lost, "fsm", "fault: mocap lost: PX4 land")


def test_bad_mocap_content_frozen_stamp_outlier_and_nan(
    new_lab: Callable[[str], Lab], truth: Callable[[Lab], TruthRecorder]
) -> None:
    """Frozen stamp (the same pose, stamp and seq again and again): the gate rejects each as a
    duplicate, mocap goes stale: hold, then PX4 land. An outlier jump (0.5 m for 50 ms, about 6
    poses): rejected as jumps, counted, the trial flies on. NaN poses for 0.3 s: rejected as
    non-finite, counted; a hold and the trial resumes."""
    rows = start_rows(new_lab, truth, ["frozen_stamp", "outlier", "nan"])
    wait_trials(rows)
    rows["frozen_stamp"].lab.faults({"mocap-freeze-stamp": True})
    rows["outlier"].lab.faults({"mocap-jump": [0.5, 0.0, 0.0]}, for_s=0.05)
    rows["nan"].lab.faults({"mocap-nan": True}, for_s=0.3)
    codes = {name: row.flight.wait(80.0) for name, row in rows.items()}
    logs = {name: check_pass(r.lab, r.flight, r.rec, r.mission) for name, r in rows.items()}

    frozen = logs["frozen_stamp"]
    assert codes["frozen_stamp"] == EXIT_ENDED_EARLY and frozen is not None and frozen.complete
    assert has_event(frozen, "fsm", "fault: mocap lost: PX4 land")
    assert gate_count(frozen, "duplicate") > 10
    outlier = logs["outlier"]
    assert codes["outlier"] == EXIT_OK and outlier is not None and outlier.complete
    assert gate_count(outlier, "jump") >= 1
    assert has_event(outlier, "bad_input", "jump")
    nan = logs["nan"]
    assert codes["nan"] == EXIT_OK and nan is not None and nan.complete
    assert gate_count(nan, "non_finite") >= 10
    assert has_event(nan, "fsm", "mocap back")


def gate_count(log: LogData, counter: str) -> int:
    """The newest MOCAP_GATE value of ``counter``."""
    gates = [m["fields"] for m in log.topic("/vehicle/telemetry") if m.get("name") == "MOCAP_GATE"]
    return int(gates[-1][counter]) if gates else 0


def test_a_slow_mocap_drift_is_flown_as_truth_and_lands_offset_by_its_bias(
    new_lab: Callable[[str], Lab], truth: Callable[[Lab], TruthRecorder]
) -> None:
    """5 cm/s in x for 6 s (0.3 m): consistent poses pass every gate test, PX4's EKF2 fuses the
    same poses, so nothing can tell it from motion: the vehicle holds the *mocap* on the
    reference, its true position off by the bias, and lands there. Documented as undetected;
    the pass criteria bound it."""
    rows = start_rows(new_lab, truth, ["drift"])
    wait_trials(rows, after_s=0.5)
    row = rows["drift"]
    row.lab.faults({"mocap-drift": [0.05, 0.0, 0.0]}, for_s=6.0)
    code = row.flight.wait(80.0)
    log = check_pass(row.lab, row.flight, row.rec, row.mission)
    assert code == EXIT_OK and log is not None and log.complete
    assert not fault_events(log)
    final = row.lab.status()["p_world_m"]
    # The hover is at x = 0: the vehicle ends where the mocap said x = 0, i.e. 0.3 m short.
    assert final[0] == pytest.approx(-0.3, abs=0.1), final


# ------------------------------------------------------------------------------ link


def test_link_loss_each_way_and_latency(
    new_lab: Callable[[str], Lab], truth: Callable[[Lab], TruthRecorder]
) -> None:
    """Ground -> vehicle lost for 3 s: PX4 hears no setpoints, its offboard-loss failsafe
    (COM_OF_LOSS_T 1 s, COM_OBL_RC_ACT land) lands; the ground station, which still hears PX4,
    sees it leave OFFBOARD and stops commanding. Vehicle -> ground lost for 4 s: the ground
    station's link times out (nothing from PX4 for link_timeout_s = 3 s), it aborts (stops
    streaming), PX4's failsafe lands. 50 ms extra
    latency each way for the whole flight: flown normally."""
    names = ["to_vehicle", "to_ground", "latency_50ms"]
    rows = start_rows(
        new_lab,
        truth,
        names,
        before_fly=lambda lab, name: (
            lab.faults({"delay": 0.05}) if name == "latency_50ms" else None
        ),
    )
    # Each cut 1 s into its own flight's trial: the three labs arm and take off at their own
    # pace, and a cut that waited for the slowest could fall after a short trial had ended.
    cuts = {"to_vehicle": ("link-loss-to-vehicle", 3.0), "to_ground": ("link-loss-to-ground", 4.0)}
    started: dict[str, float] = {}
    deadline = time.monotonic() + 80.0
    while cuts and time.monotonic() < deadline:
        now = time.monotonic()
        for name in list(cuts):
            if name not in started and rows[name].flight.trial_started():
                started[name] = now
            if name in started and now - started[name] >= 1.0:
                fault, for_s = cuts.pop(name)
                rows[name].lab.faults({fault: True}, for_s=for_s)
        time.sleep(0.02)
    assert not cuts, f"no trial start in 80 s for {sorted(cuts)}"
    codes = {name: row.flight.wait(90.0) for name, row in rows.items()}
    logs = {name: check_pass(r.lab, r.flight, r.rec, r.mission) for name, r in rows.items()}
    landed_events = {
        name: [text for _, text in r.lab.status()["events"]] for name, r in rows.items()
    }

    up = logs["to_vehicle"]
    assert codes["to_vehicle"] == EXIT_ENDED_EARLY and up is not None and up.complete
    assert has_event(up, "fsm", "PX4 left OFFBOARD")
    assert any("Failsafe: no offboard" in t for t in landed_events["to_vehicle"])
    down = logs["to_ground"]
    assert codes["to_ground"] == EXIT_ENDED_EARLY and down is not None and down.complete
    assert has_event(down, "fsm", "fault: link lost")
    assert any("Failsafe: no offboard" in t for t in landed_events["to_ground"])
    slow = logs["latency_50ms"]
    assert codes["latency_50ms"] == EXIT_OK and slow is not None and slow.complete
    assert not fault_events(slow)


@pytest.mark.parametrize("loss", [0.1, 0.3])
def test_packet_loss_is_flown_through(
    new_lab: Callable[[str], Lab], truth: Callable[[Lab], TruthRecorder], loss: float
) -> None:
    """10 % and 30 % of datagrams lost each way for the whole flight: commands are retried,
    setpoints at 30 Hz keep PX4 fed (30 % loss: a 1 s gap has probability 0.3^30); the trial is
    flown and lands."""
    rows = start_rows(
        new_lab,
        truth,
        [f"loss_{loss:g}"],
        before_fly=lambda lab, _n: lab.faults({"packet-loss": loss}),
    )
    row = next(iter(rows.values()))
    code = row.flight.wait(120.0)
    log = check_pass(row.lab, row.flight, row.rec, row.mission)
    assert code == EXIT_OK, row.flight.proc.stderr()[-2000:]
    assert log is not None and log.complete
    assert row.lab.status()["link"]["dropped_in"] > 0


# ------------------------------------------------------------------------------ controller, fence


def test_solver_failure_and_geofence_breaches_hand_to_px4_land(
    new_lab: Callable[[str], Lab], truth: Callable[[Lab], TruthRecorder]
) -> None:
    """Solver failure injected 2 s into the trial (``fly --test-solver-failure-after``): every
    step takes the safe fallback; after max_solver_fallbacks in a row, PX4 land. Reference-driven
    breach: :func:`test_a_reference_leaving_the_geofence_is_refused_before_arming`.
    Disturbance-driven: a 0.8 N gust in x for 1 s pushes the hover at x = 1.5 m
    through it."""

    def mission_for(lab: Lab, name: str) -> Path:
        if name == "fence_disturbance":
            return hover_mission(lab.work, "near_edge", (1.5, 0.0, 1.0))
        return lab.mission("hover")

    rows = start_rows(
        new_lab,
        truth,
        ["solver", "fence_disturbance"],
        mission_for=mission_for,
        fly_args=lambda name: ("--test-solver-failure-after", "2") if name == "solver" else (),
    )
    wait_trials(rows)
    rows["fence_disturbance"].lab.faults({"wind": [0.8, 0.0, 0.0]}, for_s=1.0)
    codes = {name: row.flight.wait(90.0) for name, row in rows.items()}
    logs = {name: check_pass(r.lab, r.flight, r.rec, r.mission) for name, r in rows.items()}

    solver = logs["solver"]
    assert codes["solver"] == EXIT_ENDED_EARLY and solver is not None and solver.complete
    assert has_event(solver, "fsm", "fault: controller failing: PX4 land")
    fallbacks = [
        d for d in solver.topic("/control/diagnostics") if "injected" in str(d.get("status"))
    ]
    assert len(fallbacks) >= FsmConfig().max_solver_fallbacks
    fence = logs["fence_disturbance"]
    assert codes["fence_disturbance"] == EXIT_ENDED_EARLY and fence is not None and fence.complete
    assert has_event(fence, "fsm", "fault: geofence breach: PX4 land")


def test_a_reference_leaving_the_geofence_is_refused_before_arming(lab: Lab) -> None:
    """Reference-driven breach: a waypoint 0.2 m outside the fence. The mission loader checks
    the reference's exact extent against the fence, so ``fly`` exits 2 with one line and never
    arms. (A reference *on* the fence, x = 1.8 m after a 2.3 m step, was flown inside it by the
    LQR in every run: no breach to answer.)"""
    lab.start_mock()
    path = lab.work / "outside.toml"
    path.write_text(
        lab.mission("point_to_point")
        .read_text()
        .replace("position_m = [0.5, 0.0, 1.0]", "position_m = [2.0, 0.0, 1.0]")
    )
    flight = lab.fly(path, "lqr")
    assert flight.wait(30.0) == EXIT_ENDED_EARLY
    err = flight.proc.stderr()
    assert "geofence" in err and "Traceback" not in err, err
    status = lab.status()
    assert not status["armed"] and status["on_ground"]
    assert not flight.log_path.exists()


# ------------------------------------------------------------------------------ PX4 takes it


def test_low_battery_and_a_pilot_taking_the_mode_leave_the_vehicle_to_px4(
    new_lab: Callable[[str], Lab], truth: Callable[[Lab], TruthRecorder]
) -> None:
    """Low battery: the charge drops to 6 % (below BAT_CRIT_THR 7 %) with COM_LOW_BAT_ACT = 2:
    PX4's battery failsafe lands, whatever OFFBOARD says; the ground station sees PX4 leave
    OFFBOARD and stops commanding. A pilot switches to POSCTL (as with the RC mode switch): PX4
    holds; the ground station stops commanding and leaves the vehicle to the pilot (no request
    while it stays armed); the pilot lands it (AUTO.LAND) and the flight ends with the disarm."""
    rows = start_rows(
        new_lab,
        truth,
        ["battery", "rc_mode"],
        before_fly=lambda lab, name: (
            lab.control({"cmd": "param", "name": "COM_LOW_BAT_ACT", "value": 2})
            if name == "battery"
            else None
        ),
    )
    wait_trials(rows)
    assert rows["battery"].lab.control({"cmd": "battery", "remaining": 0.06})["ok"]
    pilot = rows["rc_mode"].lab
    reply = pilot.control({"cmd": "rc_mode", "mode": "POSCTL"})
    assert reply["ok"] and reply["mode"] == "POSCTL", reply
    time.sleep(3.0 * FsmConfig().handover_retry_s)  # long enough for the old retries to show
    held = pilot.status()
    assert held["armed"] and held["mode"] == "POSCTL" and not held["on_ground"], held
    reply = pilot.control({"cmd": "rc_mode", "mode": "AUTO.LAND"})
    assert reply["ok"] and reply["mode"] == "AUTO.LAND", reply
    codes = {name: row.flight.wait(90.0) for name, row in rows.items()}
    logs = {name: check_pass(r.lab, r.flight, r.rec, r.mission) for name, r in rows.items()}

    bat = logs["battery"]
    assert codes["battery"] == EXIT_ENDED_EARLY and bat is not None and bat.complete
    assert has_event(bat, "fsm", "PX4 left OFFBOARD")
    texts = [t for _, t in rows["battery"].lab.status()["events"]]
    assert any("Critical battery level: landing" in t for t in texts), texts
    rc = logs["rc_mode"]
    assert codes["rc_mode"] == EXIT_ENDED_EARLY and rc is not None and rc.complete
    assert has_event(rc, "fsm", "PX4 left OFFBOARD: stopped streaming")
    assert has_event(rc, "fsm", "a pilot flies the vehicle")
    assert not has_event(rc, "command", "px4_land"), "asked PX4 to land over the pilot"


# ------------------------------------------------------------------------------ ground station


def _limit_file_size(limit_bytes: int) -> Callable[[], None]:
    def preexec() -> None:
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit_bytes, limit_bytes))
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # a write past it fails with EFBIG

    return preexec


def test_the_ground_station_killed_or_restarted_mid_flight(
    new_lab: Callable[[str], Lab], truth: Callable[[Lab], TruthRecorder]
) -> None:
    """SIGKILL: PX4's offboard-loss failsafe lands; the dead process's log reads up to its last
    flush (incomplete, not damaged). Restarted (killed, a new ``fly`` started at once): PX4 lands
    the first flight by its failsafe; the new run finds PX4 armed, not by itself, and does not
    arm (preflight: "PX4 is armed, not by this run") until PX4 has landed and disarmed; then it
    flies its own mission from the ground."""
    rows = start_rows(new_lab, truth, ["sigkill", "restart"])
    wait_trials(rows)
    for row in rows.values():
        row.flight.proc.popen.send_signal(signal.SIGKILL)
    restart = rows["restart"]
    second = restart.lab.fly(restart.lab.mission("takeoff"), "lqr")
    for row in rows.values():
        assert row.flight.wait(5.0) == -signal.SIGKILL
    kill = rows["sigkill"]
    log = check_pass(kill.lab, kill.flight, kill.rec, kill.mission)
    assert log is not None and not log.complete and log.end_t_s is not None
    texts = [t for _, t in kill.lab.status()["events"]]
    assert any("Failsafe: no offboard" in t for t in texts)

    assert second.wait(120.0) == EXIT_OK, second.proc.stderr()[-3000:]
    check_pass(restart.lab, second, restart.rec, restart.mission)
    new_log = second.log()
    assert new_log.complete
    assert has_event(new_log, "preflight_wait", "PX4 is armed, not by this run")
    first = read_log(restart.flight.log_path)
    assert first.damage is None and not first.complete


def test_disk_full_while_logging(lab: Lab, truth: Callable[[Lab], TruthRecorder]) -> None:
    """The log's file reaches RLIMIT_FSIZE mid-flight (writes fail with EFBIG, as on a full
    disk): the flight goes on without its log, lands, fly exits 6 (log failed), and the log
    reads up to the fault (incomplete, not damaged). The failure is no tick error: the tick's
    setpoint was sent before its messages met the full disk, and no hover setpoint follows."""
    lab.start_mock()
    rec = truth(lab)
    mission = lab.mission("hover")
    flight = lab.fly(mission, "lqr", preexec_fn=_limit_file_size(1_500_000))
    code = flight.wait(120.0)
    check_pass(lab, None, rec, mission)
    stderr = flight.proc.stderr()
    assert code == EXIT_LOG_FAILED, stderr[-3000:]
    size = os.path.getsize(flight.log_path)
    assert size <= 1_500_000
    log = read_log(flight.log_path)
    assert log.damage is None, log.damage
    assert log.topic("/vehicle/telemetry")
    assert stderr.count("logging stopped") == 1, stderr[-3000:]
    assert "control tick failed" not in stderr and "tick_error" not in stderr, stderr[-3000:]
