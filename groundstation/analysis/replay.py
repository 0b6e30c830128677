"""Replay: a log played on the wall clock into live views, and the open-loop counterfactual.

:class:`Player` plays a log's messages at ``speed`` x real time (pause, seek, speed changes at
any moment) into *sinks* (``sink(topic, log_t_s, message)``, every message in order) and
*views* (objects with ``update(LiveSnapshot)`` and ``show_mission(MissionView)``: the live
service's view contract, so the viser dashboard is one). Snapshots go out at ``snapshot_hz`` of
wall time (>= 10 Hz, as the live service's). The clock and the sleep are arguments, so tests
run on virtual time.

:func:`counterfactual` re-runs a controller (``registry.make_controller``, or for ``px4`` PX4's
cascade fed with the reference at the tick as the live service's position target) on the
logged estimates and references, tick by tick in log order, and logs what it would have commanded to
a new MCAP through the tick record every driver logs (``core/tick_record.py``): the logged
``/estimate`` and ``/reference``, the recomputed ``/control/setpoint``, ``/control/diagnostics``
(and ``/control/nominal``, ``/control/tube`` where the controller has them) and the Foxglove
views (``/tf`` from the logged estimate, ``/scene``, ``/scene/reference``, ``/control/error``);
``/events`` copied, ``run.driver = "replay"``. It is open loop: the vehicle did not fly these
commands, so the log has no mocap channel (``analyze`` refuses it rather than report the
original flight's errors under the new controller's name).

Mission of a log with ``selection`` events (the mission or controller changed on the ground
between trials; the metadata names only the first): both the player's scene and the
counterfactual use the mission in force at the log's first trial
(``segment.first_trial_span``), the metadata's when there is no selection. A counterfactual of
such a log re-runs every tick against that one mission: replay one trial's log, or read ticks
of later trials with that in mind.
"""

from __future__ import annotations

import asyncio
import bisect
import json
import math
import time
from collections import deque
from collections.abc import Awaitable, Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from groundstation.analysis.arrays import LogArrays
from groundstation.analysis.segment import first_trial_span, mission_of_log, params_of_log
from groundstation.config.controllers_loader import parse_controllers
from groundstation.core.attitude_mapping import map_acceleration
from groundstation.core.controllers.base import ControlOutput, PositionController
from groundstation.core.controllers.px4_position import Px4OnEstimate
from groundstation.core.controllers.registry import PX4_CONTROLLER, make_controller
from groundstation.core.controllers.suite import ControllersConfig
from groundstation.core.flight_states import AIRBORNE, FlightState
from groundstation.core.live_view import LiveSnapshot, MissionView
from groundstation.core.missions import Mission, Reference
from groundstation.core.params import VehicleParams
from groundstation.core.signals import AttitudeSetpoint, Estimate, FloatArray, Preview
from groundstation.core.tick_record import TickLog, TickRecord
from groundstation.edges.fleet_log import select_vehicle
from groundstation.edges.mcap_log import LogData, LogWriter, read_log
from groundstation.edges.run_metadata import jsonable
from groundstation.errors import LogError

MessageSink = Callable[[str, float, dict[str, Any]], None]
"""Receives every message played: (topic, log time s, decoded message)."""

EVENT_STATES = {
    "sim_start": "armed",
    "armed": "armed",
    "arm": "armed",
    "takeoff": "takeoff",
    "takeoff_start": "takeoff",
    "trial_start": "trial",
    "trial_end": "landing",
    "trial_abort": "abort",
    "abort": "abort",
    "failsafe": "abort",
    "landing": "landing",
    "landing_start": "landing",
    "landed": "landed",
}
"""Event kind -> flight state shown in replayed snapshots (sim logs; live logs name the state
in their ``state:<name>`` events)."""

ARMED_STATES = frozenset(
    str(s) for s in (FlightState.ARMED, *AIRBORNE, FlightState.HOLD, FlightState.PX4_LAND)
)
"""States in which the replayed vehicle is shown armed."""


FLIGHT_STATE_NAMES = frozenset(str(s) for s in FlightState)


def _named_state(kind: str, state: str) -> str:
    """The flight state a live log's ``state:<name>`` event names (else ``state``)."""
    name = kind.removeprefix("state:")
    return name if kind.startswith("state:") and name in FLIGHT_STATE_NAMES else state


class LiveView(Protocol):
    """What the live service feeds (the dashboard implements it)."""

    def update(self, snapshot: LiveSnapshot) -> None:
        """Take the newest snapshot (cheap; called on the player's thread)."""
        ...

    def show_mission(self, view: MissionView) -> None:
        """Take the mission's static geometry."""
        ...


def mission_view(mission: Mission, samples: int = 300) -> MissionView:
    """The static part of a mission for a view (reference path sampled in time)."""
    ref = Reference(mission).preview(0.0, mission.duration_s / (samples - 1), samples - 1).p_world_m
    fan = mission.disturbance.fan
    return MissionView(
        name=mission.name,
        reference_path_world_m=tuple((float(p[0]), float(p[1]), float(p[2])) for p in ref),
        geofence_min_m=mission.geofence.min_m,
        geofence_max_m=mission.geofence.max_m,
        fan_position_world_m=fan.position_world_m if fan is not None else None,
        fan_direction_world=fan.direction_world if fan is not None else None,
    )


def _vec3(v: Sequence[float] | FloatArray) -> tuple[float, float, float]:
    return (float(v[0]), float(v[1]), float(v[2]))


class SnapshotState:
    """Folds played messages into the :class:`LiveSnapshot` a live view expects."""

    def __init__(self, mission_name: str, controller: str) -> None:
        self.mission_name = mission_name
        self.controller = controller
        self.reset()

    def reset(self) -> None:
        """Back to before the first message."""
        self.flight_state = "idle"
        self._states_named = False  # a live log names each state in a ``state:<name>`` event
        self.p: tuple[float, float, float] | None = None
        self.q: tuple[float, float, float, float] | None = None
        self.ref: tuple[float, float, float] | None = None
        self.nominal: tuple[tuple[float, float, float], ...] = ()
        self.halfwidth: tuple[float, float, float] | None = None
        self.violation = False
        self.violations = 0
        self.thrust: float | None = None
        self.solve: float | None = None
        self.arrivals: deque[float] = deque()
        self.last_event = ""

    def feed(self, topic: str, t_s: float, m: dict[str, Any]) -> None:
        """One message at log time ``t_s``."""
        if topic.startswith("/mocap/") and topic.endswith("/pose"):
            pos, ori = m["pose"]["position"], m["pose"]["orientation"]
            self.p = (float(pos["x"]), float(pos["y"]), float(pos["z"]))
            self.q = (float(ori["w"]), float(ori["x"]), float(ori["y"]), float(ori["z"]))
            self.arrivals.append(t_s)
            while self.arrivals and self.arrivals[0] <= t_s - 1.0:
                self.arrivals.popleft()
        elif topic == "/reference":
            self.ref = _vec3(m["p_world_m"])
        elif topic == "/control/setpoint":
            self.thrust = float(m["thrust_n"])
        elif topic == "/control/diagnostics":
            st = m.get("solve_time_s")
            self.solve = None if st is None else float(st)
        elif topic == "/control/nominal":
            self.nominal = tuple(_vec3(p) for p in m.get("p_world_m", []))
        elif topic == "/control/tube":
            h, c = _vec3(m["halfwidth_m"]), _vec3(m["center_world_m"])
            self.halfwidth = h
            self.violation = self.p is not None and any(
                abs(self.p[i] - c[i]) > h[i] for i in range(3)
            )
            self.violations += int(self.violation)
        elif topic == "/events":
            kind = str(m.get("kind", ""))
            if kind.startswith("state:"):
                self._states_named = True
            if self._states_named:
                self.flight_state = _named_state(kind, self.flight_state)
            else:
                self.flight_state = EVENT_STATES.get(kind, self.flight_state)
            self.last_event = kind

    def snapshot(self, t_s: float) -> LiveSnapshot:
        """The state at log time ``t_s``."""
        err = (
            tuple(self.p[i] - self.ref[i] for i in range(3))
            if self.p is not None and self.ref is not None
            else None
        )
        window = [a for a in self.arrivals if a > t_s - 1.0]
        return LiveSnapshot(
            t_s=t_s,
            flight_state=self.flight_state,
            mission_name=self.mission_name,
            controller=self.controller,
            p_world_m=self.p,
            q_world_body=self.q,
            reference_p_world_m=self.ref,
            nominal_p_world_m=self.nominal,
            tube_halfwidth_m=self.halfwidth,
            tube_violation=self.violation,
            tube_violations=self.violations,
            position_error_m=(err[0], err[1], err[2]) if err is not None else None,
            thrust_n=self.thrust,
            solve_time_s=self.solve,
            link_up=False,
            link_rate_hz=0.0,
            mocap_rate_hz=float(len(window)),
            ev_rate_hz=0.0,
            px4_mode="REPLAY",
            armed=self.flight_state in ARMED_STATES,
            battery_pct=None,
            operator_client_id=-1,
            last_command_result="",
        )


class Player:
    """Plays a log on the wall clock (see the module docstring)."""

    def __init__(
        self,
        raw: LogData,
        *,
        views: Sequence[LiveView] = (),
        sinks: Sequence[MessageSink] = (),
        speed: float = 1.0,
        snapshot_hz: float = 20.0,
        clock: Callable[[], float] = time.monotonic,
        sleep: Callable[[float], Awaitable[None]] = asyncio.sleep,
        max_sleep_s: float = 0.05,
    ) -> None:
        self._check_speed(speed)
        if not snapshot_hz >= 10.0:
            raise ValueError(f"snapshot_hz = {snapshot_hz!r}: live views need >= 10 Hz")
        self._rows = raw.merged()
        if not self._rows:
            raise LogError(f"{raw.path}: no message to play")
        self._times = [r[0] for r in self._rows]
        self._views = list(views)
        self._sinks = list(sinks)
        self._speed = speed
        self._snapshot_dt = 1.0 / snapshot_hz
        self._clock = clock
        self._sleep = sleep
        self._max_sleep = max_sleep_s
        self.mission, name, controller = _playback_mission(raw)
        self.state = SnapshotState(name, controller)
        self._index = 0
        self._position = self._times[0]
        self._paused = False
        self._stopped = False
        self._anchor_wall = clock()
        self._anchor_log = self._position
        self.snapshots_sent = 0
        self.messages_sent = 0

    @staticmethod
    def _check_speed(speed: float) -> None:
        if not (math.isfinite(speed) and 0.01 <= speed <= 1000.0):
            raise ValueError(f"speed = {speed!r}: allowed 0.01..1000 x real time")

    @property
    def start_t_s(self) -> float:
        """Log time of the first message, s."""
        return self._times[0]

    @property
    def end_t_s(self) -> float:
        """Log time of the last message, s."""
        return self._times[-1]

    @property
    def position_t_s(self) -> float:
        """Log time played up to, s."""
        return self._position

    @property
    def paused(self) -> bool:
        """True while paused."""
        return self._paused

    @property
    def speed(self) -> float:
        """Log seconds per wall second."""
        return self._speed

    @property
    def finished(self) -> bool:
        """True once every message is played."""
        return self._index >= len(self._rows)

    def _reanchor(self) -> None:
        self._anchor_wall = self._clock()
        self._anchor_log = self._position

    def pause(self) -> None:
        """Stop the clock (views keep the last snapshot)."""
        self._paused = True

    def resume(self) -> None:
        """Start the clock again from where it stopped."""
        if self._paused:
            self._paused = False
            self._reanchor()

    def toggle_pause(self) -> None:
        """Pause or resume."""
        if self._paused:
            self.resume()
        else:
            self.pause()

    def set_speed(self, speed: float) -> None:
        """Change the speed factor (from the current position on)."""
        self._check_speed(speed)
        self._position = self._target()
        self._speed = speed
        self._reanchor()

    def stop(self) -> None:
        """End :meth:`run` at its next wake-up."""
        self._stopped = True

    def seek(self, t_s: float) -> None:
        """Jump to log time ``t_s`` (clamped); views get the state as it was then."""
        t = min(max(t_s, self.start_t_s), self.end_t_s)
        self._index = bisect.bisect_right(self._times, t)
        self._position = t
        self.state.reset()
        for lt, topic, m in self._rows[: self._index]:
            self.state.feed(topic, lt, m)
        self._reanchor()
        self._emit_snapshot()

    def _target(self) -> float:
        if self._paused:
            return self._position
        return min(
            self.end_t_s, self._anchor_log + self._speed * (self._clock() - self._anchor_wall)
        )

    def advance_to(self, t_s: float) -> int:
        """Deliver every message with log time <= ``t_s``; returns how many."""
        n = 0
        rows = self._rows
        while self._index < len(rows) and rows[self._index][0] <= t_s:
            lt, topic, m = rows[self._index]
            self.state.feed(topic, lt, m)
            for sink in self._sinks:
                sink(topic, lt, m)
            self._index += 1
            n += 1
        self._position = max(self._position, min(t_s, self.end_t_s))
        self.messages_sent += n
        return n

    def _emit_snapshot(self) -> None:
        snap = self.state.snapshot(self._position)
        for v in self._views:
            v.update(snap)
        self.snapshots_sent += 1

    async def run(self) -> None:
        """Play until the end of the log or :meth:`stop`."""
        if self.mission is not None:
            mv = mission_view(self.mission)
            for v in self._views:
                v.show_mission(mv)
        self._reanchor()
        next_snap = self._clock()
        while not self._stopped:
            self.advance_to(self._target())
            now = self._clock()
            if now >= next_snap or self.finished:
                self._emit_snapshot()
                next_snap = now + self._snapshot_dt
            if self.finished:
                return
            wait = next_snap - now
            if not self._paused:
                wait = min(wait, (self._times[self._index] - self._target()) / self._speed)
            await self._sleep(min(max(wait, 0.0), self._max_sleep))


# ---------------------------------------------------------------- counterfactual


@dataclass(frozen=True)
class CounterfactualResult:
    """Summary of a counterfactual run."""

    out_path: Path
    """The new log."""
    controller: str
    """Controller re-run."""
    original_controller: str
    """Controller that flew."""
    ticks: int
    """Control ticks re-run."""
    accel_diff_rms_mps2: float
    """RMS over ticks of |u_counterfactual - u_logged| (commanded acceleration), m/s^2."""
    accel_diff_max_mps2: float
    """Largest |u_counterfactual - u_logged|, m/s^2."""
    fallbacks: int
    """Steps whose status was not "ok"."""


def _playback_mission(raw: LogData) -> tuple[Mission | None, str, str]:
    """The mission (None if unreadable), its name and the controller's for playback: those in
    force at the first trial. Playback shows a log whatever its mission metadata holds, so an
    unreadable selection falls back to the metadata, and an unreadable mission to its name."""
    arrays = LogArrays(raw)
    try:
        span = first_trial_span(arrays)
        return span.mission, span.mission.name, span.controller
    except LogError:
        pass
    name = raw.metadata.get("mission", {}).get("name", "")
    controller = raw.metadata.get("controller", {}).get("name", "")
    try:
        return mission_of_log(arrays), name, controller
    except LogError:
        return None, name, controller


def params_of(raw: LogData) -> VehicleParams:
    """The vehicle parameters recorded in a log's calibration metadata."""
    return params_of_log(LogArrays(raw))


def controllers_of(raw: LogData) -> ControllersConfig:
    """The controller configuration file recorded in a log (defaults if none was)."""
    text = raw.metadata.get("controller", {}).get("file_text", "")
    if not text:
        return ControllersConfig()
    return parse_controllers(text, f"{raw.path} (controller.file_text metadata)")


def _tick(t_s: float) -> int:
    return round(float(t_s) * 1e6)


def counterfactual(
    src: str | Path,
    controller: str,
    out: str | Path,
    *,
    controllers: ControllersConfig | None = None,
    params: VehicleParams | None = None,
    vehicle: str | None = None,
) -> CounterfactualResult:
    """Re-run ``controller`` open loop on the logged estimates and references; log to ``out``
    (``vehicle``: that vehicle of a fleet log, written as a single-vehicle log)."""
    raw = select_vehicle(read_log(src), vehicle)
    mission = first_trial_span(LogArrays(raw)).mission
    prm = params if params is not None else params_of(raw)
    cfg = controllers if controllers is not None else controllers_of(raw)
    reference = Reference(mission)
    stepper = (
        _Px4Stepper(prm, reference, 1.0 / mission.rate_hz)
        if controller == PX4_CONTROLLER
        else _ControllerStepper(make_controller(controller, cfg, prm, mission), prm, reference)
    )
    # A tick's messages share its time; keys in microseconds absorb float noise.
    estimates = {_tick(m["t_s"]): m for m in raw.topic("/estimate")}
    logged = {_tick(m["t_s"]): m for m in raw.topic("/control/setpoint")}
    refs = raw.topic("/reference")
    if not refs or not estimates:
        raise LogError(f"{raw.path}: no /estimate and /reference ticks to re-run a controller on")
    run = dict(raw.metadata.get("run", {}))
    original = raw.metadata.get("controller", {}).get("name", "")
    run.update(
        {
            "driver": "replay",
            "replay_of": str(raw.path),
            "replay_kind": "open-loop counterfactual on logged estimates and references",
            "original_controller": original,
        }
    )
    meta = dict(raw.metadata)
    meta["run"] = run
    meta["controller"] = {
        "name": controller,
        "config": json.dumps(jsonable(stepper.config(cfg))),
        "file_text": cfg.text,
    }
    diffs: list[float] = []
    fallbacks = 0
    ticks = 0
    events = {float(m["t_s"]): m for m in raw.topic("/events")}
    pending_events = sorted(events.items())
    out_path = Path(out)
    tick_log = TickLog(mission, _body_of(raw))
    with LogWriter(out_path, meta) as w:
        for r in refs:
            t = float(r["t_s"])
            while pending_events and pending_events[0][0] <= t:
                et, em = pending_events.pop(0)
                w.write("/events", et, em)
            e = estimates.get(_tick(t))
            if e is None:
                continue
            est = Estimate(
                t_s=t,
                p_world_m=np.array(e["p_world_m"], dtype=float),
                v_world_mps=np.array(e["v_world_mps"], dtype=float),
                q_world_body=np.array(e["q_world_body"], dtype=float),
            )
            mission_t = float(r["mission_t_s"])
            w0 = time.perf_counter()
            res, sp = stepper.step(t, est, mission_t)
            lat = time.perf_counter() - w0
            ticks += 1
            fallbacks += int(stepper.is_fallback(res))
            old = logged.get(_tick(t))
            if old is not None:
                diffs.append(
                    float(np.linalg.norm(res.a_world_mps2 - np.array(old["a_world_mps2"])))
                )
            rec = TickRecord(
                t_s=t,
                mission_t_s=mission_t,
                estimate=est,
                preview=_logged_reference(r),
                output=res,
                setpoint=sp,
                thrust_normalized=prm.thrust_n_to_normalized(sp.thrust_n),
                step_latency_s=lat,
                controller=stepper.name,
                phase=r.get("phase"),
            )
            for topic, t_s, msg in tick_log.messages(rec):
                w.write(topic, t_s, msg)
        for et, em in pending_events:
            w.write("/events", et, em)
    a = np.array(diffs) if diffs else np.zeros(1)
    return CounterfactualResult(
        out_path=out_path,
        controller=controller,
        original_controller=original,
        ticks=ticks,
        accel_diff_rms_mps2=float(np.sqrt(np.mean(a * a))),
        accel_diff_max_mps2=float(np.max(a)),
        fallbacks=fallbacks,
    )


class _ControllerStepper:
    """One of the ground station's controllers, then the attitude mapping, on a logged tick."""

    def __init__(
        self, ctrl: PositionController, params: VehicleParams, reference: Reference
    ) -> None:
        self._ctrl = ctrl
        self._params = params
        self._reference = reference
        self._steps = max(ctrl.horizon_steps, 0)
        self.name = ctrl.name

    def config(self, cfg: ControllersConfig) -> object:
        """The controller's configuration (log metadata)."""
        return getattr(cfg, self.name.replace("-", "_"), None)

    def step(
        self, t_s: float, est: Estimate, mission_t_s: float
    ) -> tuple[ControlOutput, AttitudeSetpoint]:
        """The controller's output and setpoint at ``t_s``."""
        preview = self._reference.preview(mission_t_s, self._ctrl.period_s, self._steps)
        res = self._ctrl.step(t_s, est, preview)
        sp = map_acceleration(t_s, res.a_world_mps2, float(preview.yaw_rad[0]), self._params)
        return res, sp

    def is_fallback(self, res: ControlOutput) -> bool:
        """The step is not the controller's nominal answer."""
        return res.diagnostics.status != "ok"


class _Px4Stepper:
    """PX4's cascade (the ``px4`` baseline) on a logged tick: the reference at the tick as the
    position target the live service sends, flown on the logged estimate (the ground station's,
    not EKF2's) at the log's tick rate, integrators carried from tick to tick."""

    name = PX4_CONTROLLER

    def __init__(self, params: VehicleParams, reference: Reference, period_s: float) -> None:
        self._px4 = Px4OnEstimate(params, reference, period_s)

    def config(self, cfg: ControllersConfig) -> object:
        """PX4's gains (log metadata)."""
        return self._px4.gains

    def step(
        self, t_s: float, est: Estimate, mission_t_s: float
    ) -> tuple[ControlOutput, AttitudeSetpoint]:
        """PX4's acceleration setpoint and attitude/thrust at ``t_s``."""
        res = self._px4.tick(t_s, est, mission_t_s)
        return res.output, res.setpoint

    def is_fallback(self, res: ControlOutput) -> bool:
        """PX4's cascade has no fallback."""
        return False


def _logged_reference(r: dict[str, Any]) -> Preview:
    """The reference a logged tick flew (its /reference message) as a one-row preview: the
    counterfactual log's /reference and /control/error are the flight's."""
    return Preview(
        t_s=np.array([float(r["mission_t_s"])]),
        p_world_m=np.array([r["p_world_m"]], dtype=float),
        v_world_mps=np.array([r["v_world_mps"]], dtype=float),
        a_world_mps2=np.array([r["a_world_mps2"]], dtype=float),
        yaw_rad=np.array([float(r["yaw_rad"])]),
    )


def _body_of(raw: LogData) -> str:
    """The rigid body a log's mocap poses (or, failing those, its /tf) name; "body" if none."""
    for topic in raw.topics:
        if topic.startswith("/mocap/") and topic.endswith("/pose"):
            return topic[len("/mocap/") : -len("/pose")]
    for m in raw.topic("/tf"):
        return str(m["transforms"][0]["child_frame_id"])
    return "body"


def plot_counterfactual(
    original: str | Path, replayed: str | Path, png: str | Path, vehicle: str | None = None
) -> Path:
    """Overlay the commanded acceleration per axis: as flown (``vehicle``: by that vehicle of a
    fleet log) vs as the re-run controller would."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    a = LogArrays(select_vehicle(read_log(original), vehicle))
    b = LogArrays(read_log(replayed))
    fig = Figure(figsize=(8.0, 6.5))
    FigureCanvasAgg(fig)
    axes = fig.subplots(3, 1, sharex=True)
    for log, style, label in (
        (a, "-", f"flown: {a.metadata.get('controller', {}).get('name', '')}"),
        (b, "--", f"counterfactual: {b.metadata.get('controller', {}).get('name', '')}"),
    ):
        sp = log["/control/setpoint"]
        for i, axis in enumerate("xyz"):
            axes[i].plot(sp["t_s"], sp["a_world_mps2"][:, i], style, lw=0.9, label=label)
            axes[i].set_ylabel(f"u_{axis} [m/s^2]")
            axes[i].grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    axes[2].set_xlabel("t [s] (driver clock)")
    fig.suptitle("commanded acceleration (open loop: same estimates and references)")
    out = Path(png)
    fig.savefig(out, format="png", dpi=90)
    return out
