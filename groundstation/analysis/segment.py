"""A log -> its trials, from the ``/events`` channel, and the metrics of each trial.

Events (``foxglove.Log`` layout, ``kind`` field) mark take-off, trial start and end, aborts and
landing; the kinds recognised are the sets below (the fast sim writes ``sim_start``,
``trial_start``, ``trial_end``). Rules, in log time:

- ``trial_start`` opens a trial; ``trial_end`` closes it as *complete*;
- an abort kind, a landing, or a new ``trial_start`` while a trial is open closes it as
  *aborted* (a repeated trial in one log is simply the next ``trial_start``);
- a trial still open when the log ends is *truncated* if the file has no footer (a crash),
  else *aborted*, unless the reference shows it reached its end (then *complete*);
- a log with no ``trial_start`` at all (events missing) is cut on the ``/reference`` channel
  instead: a trial is a run of samples whose ``mission_t_s`` never decreases, from mission
  time 0 to the mission's duration.

Missions in force (:func:`mission_spans`): the metadata's mission and controller hold from the
start; each ``selection`` event (the live service's ground selector: its message is a summary
line, then the ``mission`` and ``controller`` metadata records as JSON) replaces both from its
``t_s`` on. Each trial is judged on the span it starts in: that mission's duration and rate cut
it, and its metrics use that mission's reference and name that controller. A selection while
a trial is open ends it (the live service only accepts one on the ground, so a real log never
does this). A log without selection events has one span: its metadata's mission and controller.

Metrics use the same definitions and the same code path as ``analyze`` (the window is the
reference samples with mission time in [0, duration] inside the trial): for a log holding one
trial they are exactly the numbers of ``groundstation analyze --json``, and for a log with
selections the last trial's are (:func:`analyzed_trial`).
"""

from __future__ import annotations

import bisect
import json
import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from groundstation.analysis.arrays import LogArrays
from groundstation.analysis.trial import LogMetrics, mission_of
from groundstation.config.mission_loader import parse_mission
from groundstation.core.metrics import StepMetrics, TrackingMetrics, step_response, tracking_errors
from groundstation.core.missions import Mission, Reference
from groundstation.core.params import VehicleParams
from groundstation.errors import LogError, MissionError

TAKEOFF_KINDS = frozenset({"takeoff", "takeoff_start", "take_off"})
"""Event kinds that mark a take-off."""
TRIAL_START_KINDS = frozenset({"trial_start"})
"""Event kinds that start a trial (mission time 0)."""
TRIAL_END_KINDS = frozenset({"trial_end"})
"""Event kinds that end a trial normally."""
ABORT_KINDS = frozenset({"trial_abort", "abort", "failsafe", "fault"})
"""Event kinds that end an open trial early."""
LANDING_KINDS = frozenset({"landing", "land", "landing_start", "landed"})
"""Event kinds that mark a landing."""
SELECTION_KINDS = frozenset({"selection"})
"""Event kinds that change the mission and controller from their time on (live service)."""

STATUSES = ("complete", "aborted", "truncated")

_EPS_S = 1e-9


@dataclass(frozen=True)
class Event:
    """One ``/events`` message."""

    t_s: float
    """Driver time, s."""
    kind: str
    """Event kind."""
    message: str
    """Human-readable text."""


@dataclass(frozen=True)
class TrialSegment:
    """One trial inside a log."""

    index: int
    """Order of the trial in its log, from 0."""
    start_t_s: float
    """Driver time the trial starts (mission time 0), s."""
    end_t_s: float
    """Driver time the trial's window ends, s."""
    status: str
    """"complete", "aborted" or "truncated" (the log ends inside the trial)."""
    source: str
    """"events" or "reference" (no trial_start event: cut on mission time)."""
    reason: str
    """Why it ends where it ends, for the report."""
    takeoff_t_s: float | None = None
    """Last take-off event before the trial, s."""
    landing_t_s: float | None = None
    """First landing event after the trial started, s."""
    mission: Mission | None = None
    """The mission in force at the trial's start (None from :func:`segment_trials`, which is
    given a duration, not a mission)."""
    controller: str | None = None
    """The controller in force at the trial's start (None as ``mission``)."""


@dataclass(frozen=True)
class MissionSpan:
    """A mission and controller in force over part of a log."""

    start_t_s: float
    """Driver time from which they are in force, s (-inf for the metadata's: from the start)."""
    mission: Mission
    """The mission flown (and judged) from then on."""
    controller: str
    """The controller's name."""
    origin: str
    """"metadata" or "selection"."""


@dataclass(frozen=True)
class _Limits:
    """What cutting a trial needs of the mission in force: when, how long, how fast."""

    start_t_s: float
    duration_s: float
    period_s: float

    @property
    def end_mt(self) -> float:
        # A trial "reaches its end" within 1.5 control periods of its duration.
        return self.duration_s - 1.5 * self.period_s


def events_of(log: LogArrays) -> list[Event]:
    """The ``/events`` messages, ordered by time (stable)."""
    out = [
        Event(
            t_s=float(m.get("t_s", 0.0)),
            kind=str(m.get("kind", "")),
            message=str(m.get("message", "")),
        )
        for m in log.raw.topic("/events")
    ]
    out.sort(key=lambda e: e.t_s)
    return out


def _reached_end(
    ref_t_s: np.ndarray, ref_mission_t_s: np.ndarray, t0: float, t1: float, end_mt: float
) -> bool:
    sel = (ref_t_s >= t0 - _EPS_S) & (ref_t_s <= t1 + _EPS_S)
    return bool(np.any(sel)) and float(np.max(ref_mission_t_s[sel])) >= end_mt


def _limits_at(limits: Sequence[_Limits], t_s: float) -> _Limits:
    """The limits in force at driver time ``t_s`` (``limits`` sorted, the first from -inf)."""
    k = bisect.bisect_right([lim.start_t_s for lim in limits], t_s + _EPS_S) - 1
    return limits[max(k, 0)]


def segment_trials(
    events: Sequence[Event],
    ref_t_s: np.ndarray,
    ref_mission_t_s: np.ndarray,
    duration_s: float,
    period_s: float,
    log_complete: bool,
    log_end_t_s: float | None,
) -> list[TrialSegment]:
    """Cut a log flown on one mission into trials (see the module docstring for the rules).

    ``ref_*`` are the ``/reference`` samples (driver time, mission time), ``period_s`` the
    control period (the tolerance on "reached the trial's end").
    """
    limits = [_Limits(-math.inf, duration_s, period_s)]
    return _segment(events, ref_t_s, ref_mission_t_s, limits, log_complete, log_end_t_s)


def segment_spans(
    events: Sequence[Event],
    ref_t_s: np.ndarray,
    ref_mission_t_s: np.ndarray,
    spans: Sequence[MissionSpan],
    log_complete: bool,
    log_end_t_s: float | None,
) -> list[TrialSegment]:
    """:func:`segment_trials` over the mission ``spans`` of a log (:func:`mission_spans`): each
    trial is cut on the duration and rate of the span it starts in, and carries that span's
    mission and controller."""
    limits = [_Limits(s.start_t_s, s.mission.duration_s, 1.0 / s.mission.rate_hz) for s in spans]
    segs = _segment(events, ref_t_s, ref_mission_t_s, limits, log_complete, log_end_t_s)
    out = []
    for seg in segs:
        span = span_at(spans, seg.start_t_s)
        out.append(replace(seg, mission=span.mission, controller=span.controller))
    return out


def _segment(
    events: Sequence[Event],
    ref_t_s: np.ndarray,
    ref_mission_t_s: np.ndarray,
    limits: Sequence[_Limits],
    log_complete: bool,
    log_end_t_s: float | None,
) -> list[TrialSegment]:
    ref_t = np.asarray(ref_t_s, dtype=float)
    ref_mt = np.asarray(ref_mission_t_s, dtype=float)
    if not any(e.kind in TRIAL_START_KINDS for e in events):
        return _from_reference(ref_t, ref_mt, limits, log_complete)
    log_end = log_end_t_s if log_end_t_s is not None else (float(ref_t[-1]) if ref_t.size else 0.0)
    segs: list[TrialSegment] = []
    takeoff: float | None = None
    open_start: float | None = None
    open_takeoff: float | None = None

    def close(t1: float, status: str, reason: str, landing: float | None = None) -> None:
        nonlocal open_start
        assert open_start is not None
        segs.append(
            TrialSegment(
                index=len(segs),
                start_t_s=open_start,
                end_t_s=t1,
                status=status,
                source="events",
                reason=reason,
                takeoff_t_s=open_takeoff,
                landing_t_s=landing,
            )
        )
        open_start = None

    def reached_end(t1: float) -> bool:
        assert open_start is not None
        return _reached_end(ref_t, ref_mt, open_start, t1, _limits_at(limits, open_start).end_mt)

    for e in events:
        if e.kind in TAKEOFF_KINDS:
            takeoff = e.t_s
        elif e.kind in TRIAL_START_KINDS:
            if open_start is not None:
                close(e.t_s, "aborted", f"restarted at t = {e.t_s:.2f} s before a trial_end event")
            open_start, open_takeoff = e.t_s, takeoff
        elif e.kind in TRIAL_END_KINDS:
            if open_start is not None:
                close(e.t_s, "complete", "trial_end event")
        elif e.kind in ABORT_KINDS:
            if open_start is not None:
                text = f": {e.message}" if e.message else ""
                close(e.t_s, "aborted", f"{e.kind} event at t = {e.t_s:.2f} s{text}")
        elif e.kind in SELECTION_KINDS:
            # The mission changed under an open trial: judge what was flown of the old one.
            if open_start is not None:
                if reached_end(e.t_s):
                    close(
                        e.t_s,
                        "complete",
                        "no trial_end event; the reference reaches the trial's end",
                    )
                else:
                    close(e.t_s, "aborted", f"selection at t = {e.t_s:.2f} s before trial_end")
        elif e.kind in LANDING_KINDS:
            if open_start is not None:
                close(e.t_s, "aborted", f"landing at t = {e.t_s:.2f} s before trial_end", e.t_s)
            elif segs and segs[-1].landing_t_s is None:
                segs[-1] = replace(segs[-1], landing_t_s=e.t_s)
    if open_start is not None:
        if reached_end(log_end):
            close(log_end, "complete", "no trial_end event; the reference reaches the trial's end")
        elif not log_complete:
            close(log_end, "truncated", f"the log ends at t = {log_end:.2f} s (truncated file)")
        else:
            close(
                log_end, "aborted", f"no trial_end event before the log ends at t = {log_end:.2f} s"
            )
    return segs


def _from_reference(
    ref_t: np.ndarray, ref_mt: np.ndarray, limits: Sequence[_Limits], log_complete: bool
) -> list[TrialSegment]:
    if ref_t.size == 0:
        return []
    cuts = np.flatnonzero(np.diff(ref_mt) < 0.0) + 1
    if len(limits) > 1:
        # A run never spans a change of mission.
        bounds = np.searchsorted(ref_t, [lim.start_t_s for lim in limits[1:]], side="left")
        cuts = np.union1d(cuts, bounds[(bounds > 0) & (bounds < ref_t.size)])
    runs = np.split(np.arange(ref_t.size), cuts)
    segs: list[TrialSegment] = []
    for k, idx in enumerate(runs):
        lim = _limits_at(limits, float(ref_t[idx[0]]))
        mt = ref_mt[idx]
        inside = idx[(mt >= 0.0) & (mt <= lim.duration_s + _EPS_S)]
        if inside.size == 0:
            continue
        last_run = k == len(runs) - 1
        t0, t1 = float(ref_t[inside[0]]), float(ref_t[inside[-1]])
        if float(ref_mt[inside[-1]]) >= lim.end_mt:
            status, reason = "complete", "no trial events; the reference reaches the trial's end"
        elif last_run and not log_complete:
            status, reason = (
                "truncated",
                f"no trial events; the log ends at t = {t1:.2f} s (truncated file)",
            )
        else:
            status, reason = (
                "aborted",
                "no trial events; the reference stops before the trial's end",
            )
        segs.append(
            TrialSegment(
                index=len(segs),
                start_t_s=t0,
                end_t_s=t1,
                status=status,
                source="reference",
                reason=reason,
            )
        )
    return segs


def mission_spans(
    log_path: str | Path,
    mission: Mission,
    controller: str,
    events: Sequence[Event],
    missions: dict[str, Mission] | None = None,
) -> list[MissionSpan]:
    """The missions and controllers in force over a log, in time order.

    ``mission`` and ``controller`` are the metadata's (in force from the start); each
    ``selection`` event of ``events`` (sorted by time) replaces both from its ``t_s`` on.
    ``missions`` caches parsed missions by their TOML text (validating one samples its whole
    reference; a controller-only selection repeats the mission). A selection whose payload
    cannot be read raises LogError, one line: the log, the event's time, what is wrong.
    """
    spans = [MissionSpan(-math.inf, mission, controller, "metadata")]
    for e in events:
        if e.kind in SELECTION_KINDS:
            m, name = _selection(log_path, e, missions)
            spans.append(MissionSpan(e.t_s, m, name, "selection"))
    return spans


def _selection(
    log_path: str | Path, e: Event, missions: dict[str, Mission] | None
) -> tuple[Mission, str]:
    where = f"{log_path}: selection event at t = {e.t_s:.3f} s"
    # The summary line is free text; the records are the last line (compact JSON has no
    # newline of its own).
    _, newline, payload = e.message.rpartition("\n")
    if not newline:
        raise LogError(f"{where}: no records line after the summary (mission and controller JSON)")
    try:
        records = json.loads(payload)
    except ValueError as exc:
        raise LogError(f"{where}: records are not JSON ({exc})") from None
    if not isinstance(records, dict):
        raise LogError(f"{where}: records are not a JSON object with 'mission' and 'controller'")
    mission_rec, ctrl_rec = records.get("mission"), records.get("controller")
    if not isinstance(mission_rec, dict) or not isinstance(mission_rec.get("text"), str):
        raise LogError(f"{where}: no mission.text record (the selected mission file's text)")
    if not isinstance(ctrl_rec, dict) or not isinstance(ctrl_rec.get("name"), str):
        raise LogError(f"{where}: no controller.name record (the selected controller)")
    if not ctrl_rec["name"]:
        raise LogError(f"{where}: controller.name is empty")
    text: str = mission_rec["text"]
    mission = missions.get(text) if missions is not None else None
    if mission is None:
        try:
            mission = parse_mission(text, f"{where} (mission record)")
        except MissionError as exc:
            raise LogError(" ".join(str(exc).splitlines())) from None
        if missions is not None:
            missions[text] = mission
    return mission, str(ctrl_rec["name"])


def span_at(spans: Sequence[MissionSpan], t_s: float) -> MissionSpan:
    """The span in force at driver time ``t_s`` (a selection at ``t_s`` already is)."""
    k = bisect.bisect_right([s.start_t_s for s in spans], t_s + _EPS_S) - 1
    return spans[max(k, 0)]


def mission_of_log(log: LogArrays) -> Mission:
    """The mission recorded in a log's metadata (LogError if absent or invalid)."""
    return mission_of(log.path, log.metadata)


def spans_of_log(
    log: LogArrays, mission: Mission | None = None, missions: dict[str, Mission] | None = None
) -> list[MissionSpan]:
    """:func:`mission_spans` of a log (``mission`` replaces its metadata's)."""
    m = mission if mission is not None else mission_of_log(log)
    controller = log.metadata.get("controller", {}).get("name", "")
    return mission_spans(log.path, m, controller, events_of(log), missions)


def params_of_log(log: LogArrays) -> VehicleParams:
    """The vehicle parameters a log was flown with (its ``calibration.vehicle`` metadata)."""
    text = log.metadata.get("calibration", {}).get("vehicle")
    if text is None:
        raise LogError(f"{log.path}: no calibration.vehicle metadata (the vehicle's parameters)")
    try:
        d = json.loads(text)
        kwargs: dict[str, Any] = {k: tuple(v) if isinstance(v, list) else v for k, v in d.items()}
        return VehicleParams(**kwargs)
    except (ValueError, TypeError) as exc:
        raise LogError(f"{log.path}: calibration.vehicle metadata unreadable ({exc})") from None


def segment_log(
    log: LogArrays,
    mission: Mission | None = None,
    spans: Sequence[MissionSpan] | None = None,
) -> list[TrialSegment]:
    """The trials of a log, each with the mission and controller in force at its start.

    ``mission`` replaces the metadata's; ``spans`` (from :func:`spans_of_log`) saves reading
    them again.
    """
    if spans is None:
        spans = spans_of_log(log, mission)
    if "/reference" in log:
        ref = log["/reference"]
        ref_t, ref_mt = ref["t_s"], ref["mission_t_s"]
    else:
        ref_t = ref_mt = np.zeros(0)
    return segment_spans(events_of(log), ref_t, ref_mt, spans, log.complete, log.end_t_s)


def analyzed_trial(
    spans: Sequence[MissionSpan], segments: Sequence[TrialSegment]
) -> tuple[Mission, TrialSegment | None]:
    """What ``groundstation analyze`` measures in a log, and against which mission.

    Without selections (one span): the whole trial window (segment None) against the
    metadata's mission, as ever. With selections: the last trial flown, against the mission in
    force at its start (the metadata names only the first, which that trial may not have
    flown); a log with selections but no trial falls back to the whole window of the last
    mission, so the usual "no trial" errors name it.
    """
    if len(spans) == 1 or not segments:
        return spans[-1].mission, None
    last = segments[-1]
    return span_at(spans, last.start_t_s).mission, last


def first_trial_span(log: LogArrays) -> MissionSpan:
    """The mission and controller in force at a log's first trial (replay's choice): the
    metadata's for a log without selections, or with no trial to find."""
    spans = spans_of_log(log)
    if len(spans) == 1:
        return spans[0]
    segs = segment_log(log, spans=spans)
    return span_at(spans, segs[0].start_t_s) if segs else spans[0]


def position_topic(log: LogArrays) -> str:
    """The mocap channel the flight is measured by (the first ``/mocap/<body>/pose``)."""
    topics = log.pose_topics()
    if not topics:
        raise LogError(
            f"{log.path}: no /mocap/<body>/pose channel: nothing to measure the flight by"
        )
    return topics[0]


def trial_metrics(
    log: LogArrays, mission: Mission, segment: TrialSegment | None = None
) -> LogMetrics:
    """The ``analyze`` metrics of one trial (``segment=None``: the whole log's trial window).

    ``mission`` is what the trial is judged against (``segment.mission`` for a segment of
    :func:`segment_log`); the controller named is the segment's, else the metadata's.
    """
    if "/reference" not in log:
        raise LogError(f"{log.path}: no /reference messages: the log holds no trial")
    ref = log["/reference"]
    t_ref, mt, p_ref = ref["t_s"], ref["mission_t_s"], ref["p_world_m"]
    sel = (mt >= 0.0) & (mt <= mission.duration_s + 1e-9)
    if segment is not None:
        sel &= (t_ref >= segment.start_t_s - _EPS_S) & (t_ref <= segment.end_t_s + _EPS_S)
    if not np.any(sel):
        raise LogError(f"{log.path}: the log ends before the trial starts")
    poses = log[position_topic(log)]
    t_pose, pos = poses["t_s"], poses["p_world_m"]
    # Reference instants outside the measured span cannot be judged (as analyze does).
    sel &= (t_ref >= t_pose[0]) & (t_ref <= t_pose[-1])
    if not np.any(sel):
        raise LogError(
            f"{log.path}: no mocap pose brackets any reference of the trial "
            f"(poses {t_pose[0]:.3f}..{t_pose[-1]:.3f} s): nothing to measure"
        )
    p_meas = np.column_stack([np.interp(t_ref[sel], t_pose, pos[:, i]) for i in range(3)])
    track = tracking_errors(p_meas, p_ref[sel])
    steps: list[StepMetrics] = []
    if mission.step_like:
        reference = Reference(mission)
        times = reference.step_times_s()
        mt_sel = mt[sel]
        for i, t0 in enumerate(times):
            t_end = times[i + 1] if i + 1 < len(times) else mission.duration_s
            if t0 > mt_sel[-1]:
                break
            p0 = reference.sample(t0 - 1e-6).p_world_m
            p1 = reference.sample(t0).p_world_m
            steps.append(step_response(mt_sel, p_meas, p0, p1, t0, t_end + 1e-9))
    run = log.metadata.get("run", {})
    return LogMetrics(
        path=log.path,
        mission=mission.name,
        kind=mission.kind,
        controller=(
            segment.controller
            if segment is not None and segment.controller is not None
            else log.metadata.get("controller", {}).get("name", "")
        ),
        seed=run.get("seed", ""),
        driver=run.get("driver", ""),
        complete=log.complete,
        end_t_s=log.end_t_s,
        damage=log.damage,
        vehicle=log.vehicle,
        window_s=(float(mt[sel][0]), float(mt[sel][-1])),
        metrics=TrackingMetrics(
            rmse_m=track.rmse_m,
            rmse_axis_m=track.rmse_axis_m,
            max_error_m=track.max_error_m,
            samples=track.samples,
            steps=tuple(steps),
        ),
    )
