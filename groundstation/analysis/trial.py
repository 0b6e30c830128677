"""Logs -> trial metrics (the same code for logs from the fast sim, the mock and real flights)."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from groundstation.analysis.arrays import LogArrays
from groundstation.config.mission_loader import parse_mission
from groundstation.core.formation import vehicle_mission
from groundstation.core.metrics import StepMetrics, TrackingMetrics
from groundstation.core.missions import Mission
from groundstation.edges.fleet_log import each_vehicle, select_vehicle
from groundstation.edges.mcap_log import read_log
from groundstation.edges.mcap_read import LogDamage, LogData
from groundstation.errors import LogError, MissionError


@dataclass(frozen=True)
class LogMetrics:
    """A log's metrics and where they come from."""

    path: Path
    """The log."""
    mission: str
    """Mission name."""
    kind: str
    """Mission kind."""
    controller: str
    """Controller name."""
    seed: str
    """Seed ('' for real flights)."""
    driver: str
    """"sim", "live", ..."""
    complete: bool
    """True if the log was closed and nothing in it is damaged."""
    end_t_s: float | None
    """Driver time of the last message, s."""
    damage: LogDamage | None
    """What in the log is damaged and what was lost (None: nothing), so figures from a damaged
    log say so."""
    window_s: tuple[float, float]
    """Mission-time window the metrics cover, s."""
    metrics: TrackingMetrics
    """The figures."""
    scope: str = ""
    """What part of the log is measured when it is not the whole trial window ('' otherwise),
    for the text output; not in the JSON record."""
    vehicle: str | None = None
    """The fleet log's vehicle measured (None: a single-vehicle log); in the JSON record only
    when set."""

    def as_json(self) -> dict[str, Any]:
        """The ``analyze --json`` record (keys fixed by the docs)."""
        m = self.metrics
        first = m.first_step

        def step(s: StepMetrics) -> dict[str, Any]:
            return {
                "t0_s": s.t0_s,
                "size_m": s.size_m,
                "rise_time_s": s.rise_time_s,
                "overshoot_pct": s.overshoot_pct,
                "settling_time_s": s.settling_time_s,
            }

        record: dict[str, Any] = {"log": str(self.path)}
        if self.vehicle is not None:
            record["vehicle"] = self.vehicle
        return record | {
            "mission": self.mission,
            "kind": self.kind,
            "controller": self.controller,
            "seed": self.seed,
            "driver": self.driver,
            "complete": self.complete,
            "damage": None if self.damage is None else self.damage.as_json(),
            "end_t_s": self.end_t_s,
            "window_s": list(self.window_s),
            "samples": m.samples,
            "rmse_m": m.rmse_m,
            "rmse_axis_m": dict(zip("xyz", m.rmse_axis_m, strict=True)),
            "max_error_m": m.max_error_m,
            "rise_time_s": first.rise_time_s if first else None,
            "overshoot_pct": first.overshoot_pct if first else None,
            "settling_time_s": first.settling_time_s if first else None,
            "steps": [step(s) for s in m.steps],
        }


def mission_of(path: Path, metadata: Mapping[str, Mapping[str, str]]) -> Mission:
    """The mission recorded in a log's metadata."""
    meta = metadata.get("mission")
    if meta is None or "text" not in meta:
        raise LogError(f"{path}: no mission metadata: cannot tell which trial it holds")
    try:
        mission = parse_mission(meta["text"], f"{path} (mission metadata)")
    except MissionError as exc:
        raise LogError(str(exc)) from None
    return own_mission(mission, meta.get("name", ""))


def own_mission(mission: Mission, recorded_name: str) -> Mission:
    """The mission a log's vehicle flew: ``mission`` parsed from the metadata's text, or, where
    that is a formation's and the record names ``"<mission>/<vehicle>"`` (a vehicle's view of a
    fleet log, a sim run of one vehicle), that vehicle's own shifted mission."""
    if mission.formation is not None:
        for v in mission.formation.vehicles:
            if recorded_name == f"{mission.name}/{v.name}":
                return vehicle_mission(mission, v)
    return mission


def analyze_log(path: str | Path, vehicle: str | None = None) -> LogMetrics:
    """Metrics of one log (read whole, truncated logs included); see :func:`analyze_arrays`.

    ``vehicle``: one vehicle of a fleet log (LogError naming the log's vehicles if it has no such
    vehicle); None: a single-vehicle log (a fleet log then raises LogError naming its vehicles:
    :func:`analyze_vehicles` measures them all).
    """
    return analyze_read(read_log(path), vehicle)


def analyze_read(raw: LogData, vehicle: str | None = None) -> LogMetrics:
    """:func:`analyze_log` of a log already read (a caller that reads it for more than metrics
    reads it once)."""
    return analyze_arrays(LogArrays(select_vehicle(raw, vehicle)))


def analyze_vehicles(path: str | Path) -> dict[str, LogMetrics]:
    """Every vehicle of a fleet log, by name in instance order (the file read once), each
    exactly as ``analyze_log(path, vehicle=name)``; LogError for a single-vehicle log."""
    views = each_vehicle(read_log(path))
    if views[0].vehicle is None:
        raise LogError(
            f"{views[0].path}: a single-vehicle log, no vehicles: analyze_log(path) measures it"
        )
    return {str(v.vehicle): analyze_arrays(LogArrays(v)) for v in views}


def analyze_each(path: str | Path, vehicle: str | None = None) -> list[LogMetrics]:
    """What ``analyze LOG [--vehicle NAME]`` measures: a single-vehicle log's metrics, a fleet
    log's ``vehicle``'s, or every vehicle's of a fleet log (``vehicle`` None; instance order)."""
    return [analyze_arrays(LogArrays(v)) for v in each_vehicle(read_log(path), vehicle)]


def analyze_arrays(log: LogArrays) -> LogMetrics:
    """Metrics of a log read (a single-vehicle log or a fleet log's vehicle view).

    A log without selection events: the whole trial window against the metadata's mission. A
    log with selections (the mission or controller changed on the ground between trials): the
    last trial flown, against the mission and with the controller in force at its start (the
    report, ``--report``, has every trial). One implementation with the report's per-trial
    metrics (analysis/segment.py), so the report's numbers and ``analyze --json`` cannot drift
    apart.
    """
    from groundstation.analysis.segment import (
        analyzed_trial,
        segment_log,
        spans_of_log,
        trial_metrics,
    )

    spans = spans_of_log(log)
    if len(spans) == 1:
        return trial_metrics(log, spans[0].mission, None)
    segments = segment_log(log, spans=spans)
    mission, segment = analyzed_trial(spans, segments)
    lm = trial_metrics(log, mission, segment)
    if segment is None:
        return lm
    changes = len(spans) - 1
    return replace(
        lm,
        scope=f"trial {segment.index + 1} of {len(segments)} (the last; {changes} selection"
        f"{'s' if changes > 1 else ''} changed the mission or controller; --report has every trial)",
    )
