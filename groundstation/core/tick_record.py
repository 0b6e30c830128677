"""The one tick record every driver logs: one control tick -> the messages of every per-tick
channel, the same from the fast sim, the live service and replay.

A driver builds a :class:`TickRecord` from what its tick produced and hands it to its
:class:`TickLog` (one per log and mission; it keeps the views' decimation and the trial-start
state), which yields ``(topic, t_s, message)`` for the log writer::

    tick_log = TickLog(mission, body="quad1")            # once, when the log opens
    ...
    res = pipeline.tick(now, mission_t)                  # core/pipeline.TickResult
    rec = TickRecord.from_tick(
        now, res,
        mission_t_s=mission_t,                           # -1.0 outside a trial (live)
        thrust_normalized=params.thrust_n_to_normalized(res.setpoint.thrust_n),
        step_latency_s=latency,                          # None if unknown
        controller=controller.name,
        phase="trial",                                   # live only; None leaves it out
        driver_diagnostics={"tick_trigger": "mocap"},    # live scheduling fields, if any
    )
    for topic, t_s, msg in tick_log.messages(rec):
        log.write(topic, t_s, msg)                       # edges/mcap_log.LogWriter

Channels, in the order they are yielded:

- ``/scene/reference`` on the first record of a trial (``mission_t_s`` turns >= 0): the
  whole reference path and the geofence;
- every record: ``/estimate``, ``/reference`` (preview row 0), ``/control/setpoint``,
  ``/control/diagnostics`` (the controller's status, cost, iterations, solve time, fallbacks,
  step latency, then its extra scalars ``ControlDiagnostics.extra`` such as the tube excess,
  the disturbance estimate or the integrator state, then the driver's own fields);
  ``/control/nominal`` and ``/control/tube`` when the controller has them;
  ``/vehicle/true_state`` when the record carries the truth (sim only);
- every n-th record, n = round(mission rate / :data:`VIEWS_RATE_HZ`) (:class:`Decimator`):
  the Foxglove views ``/tf`` (world -> body, from the estimate), ``/scene`` (tube box and
  nominal path, when the controller has a nominal plan) and ``/control/error``.

Ticks that do not run the pipeline (live: ground idle, hold, touchdown, position targets) log
the same layouts through :func:`setpoint_message` and :func:`reference_message`::

    log.write("/control/setpoint", now,
              setpoint_message(now, (0.0, 0.0, 0.0), q, thrust_n, thrust_normalized, phase))
    r = reference.sample(ref_t)
    log.write("/reference", now, reference_message(
        now, mission_t, r.p_world_m, r.v_world_mps, r.a_world_mps2, r.yaw_rad, phase))

Every ``t_s`` is the driver's clock; ``mission_t_s`` the time since the trial started. Arrays
are world ENU, quaternions (w, x, y, z) body FLU -> world.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any

import numpy as np
import numpy.typing as npt

from groundstation.core.controllers.base import ControlOutput
from groundstation.core.foxglove_views import (
    control_scene,
    frame_transforms,
    reference_scene,
    tracking_error,
)
from groundstation.core.missions import Mission
from groundstation.core.pipeline import TickResult
from groundstation.core.signals import AttitudeSetpoint, Estimate, Preview
from groundstation.core.vehicle import RigidBodyState

VIEWS_RATE_HZ = 10.0
"""Rate of the Foxglove views (/tf, /scene, /control/error) in every driver's log, Hz: enough
to watch, a third of the logging cost of a 30 Hz tick."""

DriverValue = float | int | str | bool | None
"""A value a driver adds to ``/control/diagnostics`` (JSON scalar)."""

Message = dict[str, Any]
"""A JSON-able log message."""

_NO_FIELDS: Mapping[str, DriverValue] = MappingProxyType({})


@dataclass(frozen=True)
class TickRecord:
    """What one control tick produced, as every driver logs it."""

    t_s: float
    """Tick instant on the driver's clock, s (every message's ``t_s`` and log time)."""
    mission_t_s: float
    """Time since the trial started, s (negative before it; the live service logs -1 outside
    a trial)."""
    estimate: Estimate
    """The estimate the controller saw, predicted to the tick (world ENU)."""
    preview: Preview
    """The reference over the controller's horizon; row 0, the tick's, is logged on
    /reference and gives /control/error."""
    output: ControlOutput
    """The controller's desired acceleration (world ENU, m/s^2) and diagnostics."""
    setpoint: AttitudeSetpoint
    """Attitude (body FLU -> world ENU, (w, x, y, z)) and collective thrust, N."""
    thrust_normalized: float
    """The thrust as the vehicle receives it (PX4's normalized thrust, 0..1)."""
    step_latency_s: float | None
    """Time from estimate to setpoint (sim, replay) or pose arrival to setpoint sent (live), s;
    None if unknown."""
    controller: str
    """Position controller name ("tube-mpc", "lqr", ...)."""
    phase: str | None = None
    """Flight phase the tick served ("trial", "takeoff", ...; live), added to /reference and
    /control/setpoint; None leaves the field out."""
    driver_diagnostics: Mapping[str, DriverValue] = field(default_factory=lambda: _NO_FIELDS)
    """Driver fields appended to /control/diagnostics (live: tick trigger, deadlines, pose
    sequence and arrival)."""
    true_state: RigidBodyState | None = None
    """The vehicle's true state at the tick (fast sim only), logged on /vehicle/true_state."""

    @classmethod
    def from_tick(
        cls,
        t_s: float,
        tick: TickResult,
        *,
        mission_t_s: float,
        thrust_normalized: float,
        step_latency_s: float | None,
        controller: str,
        phase: str | None = None,
        driver_diagnostics: Mapping[str, DriverValue] = _NO_FIELDS,
        true_state: RigidBodyState | None = None,
    ) -> TickRecord:
        """The record of a pipeline tick (``core/pipeline.ControlPipeline.tick``) at ``t_s``."""
        return cls(
            t_s=t_s,
            mission_t_s=mission_t_s,
            estimate=tick.estimate,
            preview=tick.preview,
            output=tick.output,
            setpoint=tick.setpoint,
            thrust_normalized=thrust_normalized,
            step_latency_s=step_latency_s,
            controller=controller,
            phase=phase,
            driver_diagnostics=driver_diagnostics,
            true_state=true_state,
        )


class Decimator:
    """Passes every ``every``-th call of :meth:`due`: the 1st..(every-1)-th are skipped."""

    def __init__(self, every: int) -> None:
        if every < 1:
            raise ValueError(f"every = {every!r}: must be >= 1")
        self.every = every
        self._count = 0

    @classmethod
    def for_rates(cls, in_rate_hz: float, out_rate_hz: float) -> Decimator:
        """From ``in_rate_hz`` calls to ~``out_rate_hz`` (every = round(in / out), at least 1)."""
        if not (in_rate_hz > 0.0 and out_rate_hz > 0.0):
            raise ValueError(f"rates {in_rate_hz!r} -> {out_rate_hz!r} Hz: must be > 0")
        return cls(max(1, round(in_rate_hz / out_rate_hz)))

    def due(self) -> bool:
        """Count one call; True on every ``every``-th."""
        self._count += 1
        return self._count % self.every == 0


def estimate_message(t_s: float, e: Estimate) -> Message:
    """``/estimate``."""
    # Small arrays as lists: orjson writes a list faster than it reads a numpy array (same text).
    return {
        "t_s": t_s,
        "p_world_m": e.p_world_m.tolist(),
        "v_world_mps": e.v_world_mps.tolist(),
        "q_world_body": e.q_world_body.tolist(),
    }


def reference_message(
    t_s: float,
    mission_t_s: float,
    p_world_m: Sequence[float] | npt.NDArray[np.float64],
    v_world_mps: Sequence[float] | npt.NDArray[np.float64],
    a_world_mps2: Sequence[float] | npt.NDArray[np.float64],
    yaw_rad: float,
    phase: str | None = None,
) -> Message:
    """``/reference``: the reference a tick at ``t_s`` served (world ENU; yaw about world z)."""
    m: Message = {
        "t_s": t_s,
        "mission_t_s": mission_t_s,
        "p_world_m": _list(p_world_m),
        "v_world_mps": _list(v_world_mps),
        "a_world_mps2": _list(a_world_mps2),
        "yaw_rad": float(yaw_rad),
    }
    if phase is not None:
        m["phase"] = phase
    return m


def setpoint_message(
    t_s: float,
    a_world_mps2: Sequence[float] | npt.NDArray[np.float64],
    q_world_body: Sequence[float] | npt.NDArray[np.float64],
    thrust_n: float,
    thrust_normalized: float,
    phase: str | None = None,
) -> Message:
    """``/control/setpoint``: desired acceleration (zero when no controller ran), attitude and
    thrust in N and normalized."""
    m: Message = {
        "t_s": t_s,
        "a_world_mps2": _list(a_world_mps2),
        "q_world_body": _list(q_world_body),
        "thrust_n": thrust_n,
        "thrust_normalized": thrust_normalized,
    }
    if phase is not None:
        m["phase"] = phase
    return m


def _list(v: Sequence[float] | npt.NDArray[np.float64]) -> Any:
    return v.tolist() if isinstance(v, np.ndarray) else v


def diagnostics_message(rec: TickRecord) -> Message:
    """``/control/diagnostics``: the controller's report, its extra scalars, the driver's fields."""
    d = rec.output.diagnostics
    m: Message = {
        "t_s": rec.t_s,
        "controller": rec.controller,
        "status": d.status,
        "cost": d.cost,
        "iterations": d.iterations,
        "solve_time_s": d.solve_time_s,
        "fallback_count": d.fallback_count,
        "step_latency_s": rec.step_latency_s,
    }
    if d.extra:
        m.update({k: float(v) for k, v in d.extra.items()})
    if rec.driver_diagnostics:
        m.update(rec.driver_diagnostics)
    return m


def true_state_message(t_s: float, s: RigidBodyState) -> Message:
    """``/vehicle/true_state`` (tuples go out as JSON arrays, as lists would)."""
    return {
        "t_s": t_s,
        "p_world_m": s.p_world_m,
        "v_world_mps": s.v_world_mps,
        "q_world_body": s.q_world_body,
        "w_body_radps": s.w_body_radps,
        "thrust_n": s.thrust_n,
    }


class TickLog:
    """Turns tick records into log messages for one log and mission (see the module docstring).

    Holds the only state the channels need: the views' :class:`Decimator` and whether the
    previous record was inside a trial (``/scene/reference`` goes out on entering one).
    """

    def __init__(
        self,
        mission: Mission,
        body: str,
        views_rate_hz: float = VIEWS_RATE_HZ,
        frame_prefix: str = "",
    ) -> None:
        self.mission = mission
        """The mission whose reference path ``/scene/reference`` shows."""
        self.body = body
        """Rigid-body name, the child frame of ``/tf`` (after ``frame_prefix``)."""
        self.frame_prefix = frame_prefix
        """Prefix of the frame ids of ``/tf`` other than the shared world frame ("quad2/" in a
        fleet log, so each vehicle's frames are its own; "" for one vehicle)."""
        self._child_frame = frame_prefix + body
        self._views = Decimator.for_rates(mission.rate_hz, views_rate_hz)
        self._in_trial = False

    def messages(self, rec: TickRecord) -> Iterator[tuple[str, float, Message]]:
        """Every message of ``rec``, ``(topic, log time s, message)``, in the order above."""
        t = rec.t_s
        in_trial = rec.mission_t_s >= 0.0
        if in_trial and not self._in_trial:
            yield "/scene/reference", t, reference_scene(t, self.mission)
        self._in_trial = in_trial
        e, d, ref = rec.estimate, rec.output.diagnostics, rec.preview
        yield "/estimate", t, estimate_message(t, e)
        yield (
            "/reference",
            t,
            reference_message(
                t,
                rec.mission_t_s,
                ref.p_world_m[0],
                ref.v_world_mps[0],
                ref.a_world_mps2[0],
                ref.yaw_rad[0],
                rec.phase,
            ),
        )
        sp = rec.setpoint
        yield (
            "/control/setpoint",
            t,
            setpoint_message(
                t,
                rec.output.a_world_mps2,
                sp.q_world_body,
                sp.thrust_n,
                rec.thrust_normalized,
                rec.phase,
            ),
        )
        yield "/control/diagnostics", t, diagnostics_message(rec)
        nominal = d.nominal_p_world_m
        if nominal is not None:
            v = d.nominal_v_world_mps
            yield (
                "/control/nominal",
                t,
                {"t_s": t, "p_world_m": nominal, "v_world_mps": v if v is not None else []},
            )
        if d.tube_halfwidth_m is not None:
            center = nominal[0] if nominal is not None else e.p_world_m
            yield (
                "/control/tube",
                t,
                {"t_s": t, "halfwidth_m": d.tube_halfwidth_m, "center_world_m": center},
            )
        if rec.true_state is not None:
            yield "/vehicle/true_state", t, true_state_message(t, rec.true_state)
        if not self._views.due():
            return
        yield (
            "/tf",
            t,
            frame_transforms(t, e.p_world_m, e.q_world_body, self._child_frame),
        )
        if nominal is not None:
            yield (
                "/scene",
                t,
                control_scene(
                    t,
                    nominal_p_world_m=nominal,
                    tube_center_world_m=nominal[0],
                    tube_halfwidth_m=d.tube_halfwidth_m,
                ),
            )
        yield (
            "/control/error",
            t,
            tracking_error(t, rec.mission_t_s, e.p_world_m, ref.p_world_m[0]),
        )
