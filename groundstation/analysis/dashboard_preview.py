"""Dashboard preview: a fast-sim MCAP log played into the dashboard on the wall clock, with a fake
flight state machine answering the buttons. Lets the dashboard be developed and tested without
the live service (which replaces both parts: its own snapshots and its own ``submit``).

- :class:`LogTrack` turns a log (``groundstation sim ... --log``) into per-control-tick arrays.
  Logs without ``/control/nominal`` and ``/control/tube`` (LQR, PID) get a synthetic nominal plan
  (the mission's reference preview over the horizon) and a constant tube half-width, flagged in
  ``LogTrack.synthetic_tube``.
- :class:`FakeFlight` is a thread-safe ``submit`` that records every command and walks
  idle -> armed -> takeoff -> trial -> landing -> landed (abort from anywhere), refusing what
  does not fit the state with a reason, as the real state machine does.
- :class:`PreviewFeeder` runs a thread that builds a :class:`LiveSnapshot` from both at
  ``feed_hz`` and hands it to a sink (``Dashboard.update``).

Run: ``python -m groundstation.analysis.dashboard_preview LOG.mcap [--port 8080]``.
"""

from __future__ import annotations

import argparse
import math
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from groundstation.analysis.trial import own_mission
from groundstation.config.mission_loader import parse_mission
from groundstation.core.live_view import (
    COMMAND_KINDS,
    LiveSnapshot,
    OperatorCommand,
    Vec3,
    mission_view,
)
from groundstation.core.missions import Mission, Reference
from groundstation.edges.dashboard import Dashboard, DashboardConfig
from groundstation.edges.fleet_log import select_vehicle
from groundstation.edges.mcap_log import LogData, read_log
from groundstation.errors import GroundstationError, LogError

FloatArray = np.ndarray

SYNTH_HALFWIDTH_M: Vec3 = (0.12, 0.12, 0.12)
"""Tube half-width used when a log has no /control/tube (about a Tube-MPC tube here), m."""
PREVIEW_CONTROLLERS = ("tube-mpc", "mpc", "lqr", "pid")
"""Controller names offered by the preview's selector."""
SYNTH_HORIZON = 20
"""Nominal points synthesized per tick when a log has no /control/nominal."""


def _vec(v: Sequence[float] | FloatArray) -> Vec3:
    return (float(v[0]), float(v[1]), float(v[2]))


def _pose_topic(log: LogData) -> str:
    for topic in log.messages:
        if topic.startswith("/mocap/") and topic.endswith("/pose"):
            return topic
    raise LogError(f"{log.path}: no /mocap/<body>/pose channel: cannot preview it")


def _num(v: Any) -> float:
    return math.nan if v is None else float(v)


@dataclass(frozen=True)
class LogTrack:
    """A log resampled at its control ticks (row i = tick i), world ENU, SI units."""

    mission: Mission
    """The mission recorded in the log's metadata."""
    controller: str
    """Controller name from the log's metadata."""
    t_s: FloatArray
    """Tick times, log clock, s, (N,)."""
    mission_t_s: FloatArray
    """Mission time of each tick (0 = trial start), s, (N,)."""
    p_world_m: FloatArray
    """Newest mocap position at each tick, (N, 3)."""
    q_world_body: FloatArray
    """Newest mocap attitude at each tick (w, x, y, z), (N, 4)."""
    reference_p_world_m: FloatArray
    """Reference position, (N, 3)."""
    thrust_n: FloatArray
    """Commanded thrust, N, (N,)."""
    solve_time_s: FloatArray
    """Solver time, s (NaN where the controller has none), (N,)."""
    nominal_p_world_m: FloatArray
    """Nominal predicted positions, (N, H, 3)."""
    tube_halfwidth_m: FloatArray
    """Tube half-width per axis, (N, 3)."""
    synthetic_tube: bool
    """True if nominal and tube were synthesized (log without /control/nominal or /control/tube)."""
    mocap_rate_hz: float
    """Mean mocap rate of the log, Hz."""

    @property
    def duration_s(self) -> float:
        """Log time from the first to the last tick, s."""
        return float(self.t_s[-1] - self.t_s[0]) if self.t_s.shape[0] else 0.0

    def index_at(self, elapsed_s: float) -> int:
        """The tick ``elapsed_s`` after the first one (clamped to the log)."""
        i = int(np.searchsorted(self.t_s, self.t_s[0] + elapsed_s, side="right")) - 1
        return min(max(i, 0), self.t_s.shape[0] - 1)

    @classmethod
    def from_log(
        cls, log: LogData, synth_halfwidth_m: Vec3 = SYNTH_HALFWIDTH_M, horizon: int = SYNTH_HORIZON
    ) -> LogTrack:
        """Resample ``log``; LogError if it lacks poses, references or mission metadata."""
        mission_meta = log.metadata.get("mission", {})
        if "text" not in mission_meta:
            raise LogError(f"{log.path}: no mission text in the metadata: cannot preview it")
        mission = own_mission(
            parse_mission(mission_meta["text"], mission_meta.get("source", str(log.path))),
            mission_meta.get("name", ""),
        )
        controller = log.metadata.get("controller", {}).get("name", "")
        refs = log.topic("/reference")
        if not refs:
            raise LogError(f"{log.path}: no /reference messages: cannot preview it")
        t = np.array([r["t_s"] for r in refs], dtype=np.float64)
        mission_t = np.array([r["mission_t_s"] for r in refs], dtype=np.float64)
        ref_p = np.array([r["p_world_m"] for r in refs], dtype=np.float64)

        poses = log.topic(_pose_topic(log))
        pose_t = np.array([m["t_s"] for m in poses], dtype=np.float64)
        pose_p = np.array(
            [[m["pose"]["position"][k] for k in "xyz"] for m in poses], dtype=np.float64
        )
        pose_q = np.array(
            [[m["pose"]["orientation"][k] for k in "wxyz"] for m in poses], dtype=np.float64
        )
        pi = np.clip(np.searchsorted(pose_t, t, side="right") - 1, 0, len(poses) - 1)
        span_s = float(pose_t[-1] - pose_t[0]) if len(poses) > 1 else 0.0
        mocap_rate_hz = (len(poses) - 1) / span_s if span_s > 0 else 0.0

        thrust = _sampled(log.topic("/control/setpoint"), t, lambda m: _num(m.get("thrust_n")))
        solve = _sampled(
            log.topic("/control/diagnostics"), t, lambda m: _num(m.get("solve_time_s"))
        )

        nominal_msgs = log.topic("/control/nominal")
        tube_msgs = log.topic("/control/tube")
        synthetic = not nominal_msgs or not tube_msgs
        if synthetic:
            period_s = 1.0 / mission.rate_hz
            reference = Reference(mission)
            nominal = np.stack(
                [reference.preview(float(mt), period_s, horizon).p_world_m for mt in mission_t]
            )
            halfwidth = np.tile(np.asarray(synth_halfwidth_m, dtype=np.float64), (t.shape[0], 1))
        else:
            nt = np.array([m["t_s"] for m in nominal_msgs], dtype=np.float64)
            ni = np.clip(np.searchsorted(nt, t, side="right") - 1, 0, len(nominal_msgs) - 1)
            n_len = min(len(m["p_world_m"]) for m in nominal_msgs)
            plans = np.array([m["p_world_m"][:n_len] for m in nominal_msgs], dtype=np.float64)
            nominal = plans[ni]
            tt = np.array([m["t_s"] for m in tube_msgs], dtype=np.float64)
            ti = np.clip(np.searchsorted(tt, t, side="right") - 1, 0, len(tube_msgs) - 1)
            halfwidth = np.array([m["halfwidth_m"] for m in tube_msgs], dtype=np.float64)[ti]
        return cls(
            mission=mission,
            controller=controller,
            t_s=t,
            mission_t_s=mission_t,
            p_world_m=pose_p[pi],
            q_world_body=pose_q[pi],
            reference_p_world_m=ref_p,
            thrust_n=thrust,
            solve_time_s=solve,
            nominal_p_world_m=nominal,
            tube_halfwidth_m=halfwidth,
            synthetic_tube=synthetic,
            mocap_rate_hz=mocap_rate_hz,
        )


def _sampled(
    msgs: list[dict[str, Any]], t: FloatArray, value: Callable[[dict[str, Any]], float]
) -> FloatArray:
    """A per-message value sampled at times t (last message at or before each t; NaN if none)."""
    if not msgs:
        return np.full(t.shape[0], math.nan)
    mt = np.array([m["t_s"] for m in msgs], dtype=np.float64)
    v = np.array([value(m) for m in msgs], dtype=np.float64)
    i = np.searchsorted(mt, t, side="right") - 1
    out = v[np.clip(i, 0, len(msgs) - 1)]
    out[i < 0] = math.nan
    return out


PX4_MODE = {
    "idle": "AUTO.LOITER",
    "armed": "AUTO.LOITER",
    "takeoff": "OFFBOARD",
    "trial": "OFFBOARD",
    "landing": "AUTO.LAND",
    "abort": "AUTO.LAND",
    "landed": "AUTO.LAND",
}
"""The PX4 mode the fake vehicle reports in each flight state."""


@dataclass(frozen=True)
class FlightStatus:
    """What :class:`FakeFlight` says at one instant."""

    state: str
    """Flight state (LiveSnapshot.flight_state)."""
    state_since_s: float
    """Clock time the state was entered, s."""
    armed: bool
    """Motors armed."""
    mission_name: str
    """Selected mission."""
    controller: str
    """Selected controller."""
    mission_source: str
    """Selected mission's file ('' if not known)."""
    last_result: str
    """"<kind>: accepted" / "<kind>: refused: <reason>" ('' before the first command)."""
    hover_ready: bool
    """In takeoff and at the trial's start point (start_trial accepted)."""


class FakeFlight:
    """A stand-in for the flight state machine: thread-safe ``submit`` plus timed transitions.

    ``clock`` is the time source (monotonic by default; tests may pass their own).
    """

    def __init__(
        self,
        missions: Sequence[str],
        controllers: Sequence[str],
        mission_name: str,
        controller: str,
        *,
        takeoff_s: float = 2.0,
        landing_s: float = 2.5,
        clock: Callable[[], float] = time.monotonic,
        mission_source: str = "",
    ) -> None:
        self._missions = list(missions)
        self._controllers = list(controllers)
        self._clock = clock
        self.takeoff_s = takeoff_s
        self.landing_s = landing_s
        self._lock = threading.Lock()
        self._commands: list[OperatorCommand] = []
        self._state = "idle"
        self._since = clock()
        self._armed = False
        self._mission = mission_name
        self._mission_source = mission_source
        self._controller = controller
        self._last = ""
        self._trial_duration_s = math.inf

    def set_trial_duration(self, duration_s: float) -> None:
        """How long a trial runs before the vehicle lands by itself, s."""
        with self._lock:
            self._trial_duration_s = duration_s

    @property
    def commands(self) -> list[OperatorCommand]:
        """Every command received, in order (a copy)."""
        with self._lock:
            return list(self._commands)

    def submit(self, cmd: OperatorCommand) -> None:
        """Thread-safe: record ``cmd`` and answer it (accepted or refused with a reason)."""
        with self._lock:
            self._commands.append(cmd)
            self._advance_locked()
            reason = self._apply_locked(cmd)
            self._last = (
                f"{cmd.kind}: accepted" if reason is None else f"{cmd.kind}: refused: {reason}"
            )

    def status(self) -> FlightStatus:
        """The state now (timed transitions applied)."""
        with self._lock:
            self._advance_locked()
            return FlightStatus(
                state=self._state,
                state_since_s=self._since,
                armed=self._armed,
                mission_name=self._mission,
                controller=self._controller,
                mission_source=self._mission_source,
                last_result=self._last,
                hover_ready=self._state == "takeoff"
                and self._clock() - self._since >= self.takeoff_s,
            )

    def _enter(self, state: str) -> None:
        self._state = state
        self._since = self._clock()

    def _advance_locked(self) -> None:
        elapsed = self._clock() - self._since
        if self._state == "trial" and elapsed >= self._trial_duration_s:
            self._enter("landing")
        elif self._state in ("landing", "abort") and elapsed >= self.landing_s:
            self._enter("landed")
            self._armed = False

    def _apply_locked(self, cmd: OperatorCommand) -> str | None:
        """Apply a command; the refusal reason, or None if accepted."""
        s = self._state
        on_ground = s in ("idle", "landed")
        if cmd.kind not in COMMAND_KINDS:
            return f"unknown command (allowed: {', '.join(COMMAND_KINDS)})"
        if cmd.kind == "arm":
            if not on_ground:
                return f"already {s}"
            self._armed = True
            self._enter("armed")
        elif cmd.kind == "takeoff":
            if s != "armed":
                return (
                    f"arm first (state {s})"
                    if on_ground
                    else f"not armed on the ground (state {s})"
                )
            self._enter("takeoff")
        elif cmd.kind == "start_trial":
            if s != "takeoff":
                return f"take off first (state {s})"
            if self._clock() - self._since < self.takeoff_s:
                return "takeoff not finished"
            self._enter("trial")
        elif cmd.kind == "land":
            # Always available and idempotent: on the ground or already landing it changes nothing.
            if s == "armed":
                self._armed = False
                self._enter("idle")
            elif s in ("takeoff", "trial"):
                self._enter("landing")
        elif cmd.kind == "abort":
            if s == "armed":
                self._armed = False
                self._enter("idle")
            elif s in ("takeoff", "trial", "landing"):
                self._enter("abort")
        elif cmd.kind == "select_mission":
            if not on_ground:
                return f"cannot change the mission while {s}"
            if cmd.arg not in self._missions:
                return f"unknown mission {cmd.arg!r}"
            self._mission = Path(cmd.arg).stem
            self._mission_source = cmd.arg
        elif cmd.kind == "select_controller":
            if not on_ground:
                return f"cannot change the controller while {s}"
            if cmd.arg not in self._controllers:
                return f"unknown controller {cmd.arg!r}"
            self._controller = cmd.arg
        return None


class PreviewFeeder:
    """Builds LiveSnapshots from a :class:`LogTrack` and a :class:`FakeFlight` at ``feed_hz``.

    The trial part of the log plays on the wall clock (times ``speed``) from Start trial on;
    before it the vehicle sits at the start point on the ground, rises during takeoff, and
    sinks back during landing.
    """

    def __init__(
        self,
        track: LogTrack,
        flight: FakeFlight,
        sink: Callable[[LiveSnapshot], None],
        *,
        feed_hz: float = 30.0,
        speed: float = 1.0,
        clock: Callable[[], float] = time.monotonic,
        operator: Callable[[], int] = lambda: -1,
    ) -> None:
        self.track = track
        self.flight = flight
        self._sink = sink
        self._period_s = 1.0 / feed_hz
        self._speed = speed
        self._clock = clock
        self._operator = operator
        self._start_p = track.p_world_m[0].copy()
        self._ground_p = np.array([self._start_p[0], self._start_p[1], 0.0])
        self._landing_from = self._ground_p.copy()
        self._landing_since = math.nan
        self._t0 = clock()
        self._violations = 0
        self._trial_since = math.nan
        self._last_p = self._ground_p.copy()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.snapshots = 0
        flight.set_trial_duration(track.duration_s / speed)

    def start(self) -> None:
        """Start the feeding thread."""
        self._thread = threading.Thread(target=self._run, name="dashboard-preview", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        """Stop the feeding thread (idempotent)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)

    def _run(self) -> None:
        next_t = self._clock()
        while not self._stop.is_set():
            self._sink(self.snapshot())
            self.snapshots += 1
            next_t += self._period_s
            delay = next_t - self._clock()
            if delay < 0:
                next_t = self._clock()
                delay = 0.0
            self._stop.wait(delay)

    def snapshot(self) -> LiveSnapshot:
        """The snapshot now."""
        st = self.flight.status()
        now = self._clock()
        tr = self.track
        p: FloatArray = self._ground_p
        q: Sequence[float] = (1.0, 0.0, 0.0, 0.0)
        ref: Vec3 | None = None
        nominal: tuple[Vec3, ...] = ()
        halfwidth: Vec3 | None = None
        error: Vec3 | None = None
        thrust: float | None = None
        solve: float | None = None
        violation = False
        hover_thrust_n = (
            float(np.nanmedian(tr.thrust_n)) if np.isfinite(tr.thrust_n).any() else None
        )
        if st.state in ("landing", "abort"):
            if self._landing_since != st.state_since_s:
                # A new descent starts where the vehicle is now.
                self._landing_from = self._last_p.copy()
                self._landing_since = st.state_since_s
            frac = min(1.0, (now - st.state_since_s) / self.flight.landing_s)
            p = self._landing_from.copy()
            p[2] *= 1.0 - frac
            thrust = hover_thrust_n
        elif st.state == "landed":
            p = self._last_p.copy()
            p[2] = 0.0
        elif st.state == "takeoff":
            frac = min(1.0, (now - st.state_since_s) / self.flight.takeoff_s)
            p = self._ground_p + frac * (self._start_p - self._ground_p)
            ref = _vec(self._start_p)
            thrust = hover_thrust_n
            error = _vec(p - self._start_p)
        elif st.state == "trial":
            i = tr.index_at((now - st.state_since_s) * self._speed)
            p = tr.p_world_m[i]
            q = tr.q_world_body[i]
            ref = _vec(tr.reference_p_world_m[i])
            nominal = tuple(_vec(row) for row in tr.nominal_p_world_m[i])
            halfwidth = _vec(tr.tube_halfwidth_m[i])
            error = _vec(p - tr.reference_p_world_m[i])
            thrust = None if math.isnan(tr.thrust_n[i]) else float(tr.thrust_n[i])
            solve = None if math.isnan(tr.solve_time_s[i]) else float(tr.solve_time_s[i])
            center = tr.nominal_p_world_m[i][0]
            violation = bool(np.any(np.abs(p - center) > tr.tube_halfwidth_m[i]))
        self._last_p = np.asarray(p, dtype=np.float64).copy()
        return LiveSnapshot(
            t_s=now,
            flight_state=st.state,
            mission_name=st.mission_name,
            controller=st.controller,
            p_world_m=_vec(p),
            q_world_body=(float(q[0]), float(q[1]), float(q[2]), float(q[3])),
            reference_p_world_m=ref,
            nominal_p_world_m=nominal,
            tube_halfwidth_m=halfwidth,
            tube_violation=violation,
            tube_violations=self._count_violations(st, violation),
            position_error_m=error,
            thrust_n=thrust,
            solve_time_s=solve,
            link_up=True,
            link_rate_hz=50.0,
            mocap_rate_hz=tr.mocap_rate_hz,
            ev_rate_hz=tr.mission.rate_hz,
            px4_mode=PX4_MODE.get(st.state, ""),
            armed=st.armed,
            battery_pct=max(0.0, 95.0 - 0.05 * (now - self._t0)),
            operator_client_id=self._operator(),
            last_command_result=st.last_result,
            mission_source=st.mission_source,
        )

    def _count_violations(self, st: FlightStatus, violation: bool) -> int:
        """Ticks outside the tube since the current trial started."""
        if st.state == "trial" and st.state_since_s != self._trial_since:
            self._violations = 0
            self._trial_since = st.state_since_s
        if violation:
            self._violations += 1
        return self._violations


class PreviewRig:
    """A dashboard, a fake flight behind its ``submit`` and a feeder from a log, wired up.

    :meth:`start` binds the dashboard and shows the mission; the feeder starts with
    :meth:`start_feeding` (tests drive ``dashboard.update`` by hand until then).
    """

    def __init__(
        self,
        track: LogTrack,
        config: DashboardConfig,
        missions: Sequence[str],
        controllers: Sequence[str],
        *,
        takeoff_s: float = 2.0,
        landing_s: float = 2.5,
        speed: float = 1.0,
    ) -> None:
        self.track = track
        self.flight = FakeFlight(
            missions,
            controllers,
            track.mission.name,
            track.controller,
            takeoff_s=takeoff_s,
            landing_s=landing_s,
        )
        self.dashboard = Dashboard(config, self.flight.submit, missions, controllers)
        self.feeder = PreviewFeeder(
            track,
            self.flight,
            self.dashboard.update,
            speed=speed,
            operator=lambda: self.dashboard.operator_client_id,
        )

    @property
    def url(self) -> str:
        """The dashboard's address."""
        return self.dashboard.url

    def start(self) -> None:
        """Start the dashboard (DashboardError if its port is taken) and show the mission."""
        self.dashboard.start()
        self.dashboard.show_mission(mission_view(self.track.mission))

    def start_feeding(self) -> None:
        """Start playing snapshots into the dashboard."""
        self.feeder.start()

    def stop(self) -> None:
        """Stop the feeder and the dashboard (idempotent)."""
        self.feeder.stop()
        self.dashboard.stop()


def main(argv: Sequence[str] | None = None) -> int:
    """Serve the dashboard on a log until Ctrl-C."""
    ap = argparse.ArgumentParser(
        prog="python -m groundstation.analysis.dashboard_preview",
        description="Play a fast-sim MCAP log into the dashboard with a fake flight state machine.",
    )
    ap.add_argument("log", help="MCAP log from `groundstation sim MISSION --log PATH`")
    ap.add_argument("--host", default="127.0.0.1")
    ap.add_argument("--port", type=int, default=8080)
    ap.add_argument("--allow-remote", action="store_true", help="allow a non-loopback --host")
    ap.add_argument("--speed", type=float, default=1.0, help="playback speed factor")
    ap.add_argument("--vehicle", default=None, help="a fleet log's vehicle to play")
    args = ap.parse_args(argv)
    try:
        track = LogTrack.from_log(select_vehicle(read_log(args.log), args.vehicle))
        missions = sorted(str(p) for p in Path("missions").glob("*.toml")) or [track.mission.source]
        config = DashboardConfig(host=args.host, port=args.port, allow_remote=args.allow_remote)
        rig = PreviewRig(track, config, missions, PREVIEW_CONTROLLERS, speed=args.speed)
        rig.start()
    except GroundstationError as exc:
        print(f"dashboard_preview: error: {exc}", file=sys.stderr)
        return 2
    rig.start_feeding()
    try:
        while True:
            time.sleep(1.0)
    except KeyboardInterrupt:
        pass
    finally:
        rig.stop()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
