"""A report's trials and tables: each log's trials with their ``analyze`` records, and per
mission a controller x source table of "mean ± std (n)" over the complete trials (sample
standard deviation, ddof = 1; aborted and truncated trials, and every trial of a damaged log,
are listed but left out of the means), with the notes that say why.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from groundstation.analysis.arrays import LogArrays, load_log
from groundstation.analysis.segment import (
    MissionSpan,
    TrialSegment,
    analyzed_trial,
    mission_of_log,
    segment_log,
    spans_of_log,
    trial_metrics,
)
from groundstation.core.missions import Mission
from groundstation.edges.fleet_log import each_vehicle
from groundstation.edges.mcap_log import read_log
from groundstation.errors import LogError

CONTROLLER_ORDER = ("tube-mpc", "mpc", "lqr", "pid", "px4")
SOURCE_ORDER = ("sim", "mock", "live")

METRIC_COLUMNS: tuple[tuple[str, str, str], ...] = (
    ("rmse_m", "RMSE", "m"),
    ("rmse_axis_m.x", "RMSE x", "m"),
    ("rmse_axis_m.y", "RMSE y", "m"),
    ("rmse_axis_m.z", "RMSE z", "m"),
    ("max_error_m", "max error", "m"),
    ("rise_time_s", "rise time", "s"),
    ("overshoot_pct", "overshoot", "%"),
    ("settling_time_s", "settling", "s"),
)
"""(key in the analyze record, column title, unit); step figures only for step-like trials."""
STEP_KEYS = ("rise_time_s", "overshoot_pct", "settling_time_s")


@dataclass(frozen=True)
class TrialResult:
    """One trial of one log and its metrics."""

    log: Path
    """The log."""
    segment: TrialSegment
    """Where the trial sits in the log."""
    trials_in_log: int
    """How many trials the log holds."""
    record: dict[str, Any]
    """Its ``analyze --json`` record (the whole log's when the log holds one trial and no
    selection)."""
    mission_def: Mission
    """The mission it was flown and is judged against (the one in force at its start)."""
    vehicle: str | None = None
    """The fleet log's vehicle that flew it (None: a single-vehicle log)."""

    @property
    def where(self) -> str:
        """The log, and the vehicle of a fleet log, for messages."""
        return str(self.log) if self.vehicle is None else f"{self.log} [{self.vehicle}]"

    @property
    def mission(self) -> str:
        """Mission name."""
        return str(self.record["mission"])

    @property
    def controller(self) -> str:
        """Controller name."""
        return str(self.record["controller"])

    @property
    def source(self) -> str:
        """The run metadata's driver (sim, mock, live, ...)."""
        return str(self.record["driver"]) or "unknown"

    @property
    def damaged(self) -> bool:
        """True if its log is damaged (its figures come from what could be read)."""
        return self.record.get("damage") is not None

    @property
    def averaged(self) -> bool:
        """True if it counts in its table's means: complete, from an undamaged log."""
        return self.segment.status == "complete" and not self.damaged

    def value(self, key: str) -> float | None:
        """A metric by dotted key (None where it does not apply)."""
        v: Any = self.record
        for part in key.split("."):
            v = v.get(part) if isinstance(v, dict) else None
        return None if v is None else float(v)


@dataclass
class LoadedLog:
    """A log with its mission, trials and results."""

    arrays: LogArrays
    """The data."""
    mission: Mission
    """Its metadata's mission (the first in force; each trial has its own: ``mission_def``)."""
    trials: list[TrialResult]
    """Its trials."""
    spans: tuple[MissionSpan, ...]
    """The missions and controllers in force over it (one span: no selection)."""

    @property
    def selections(self) -> int:
        """How many times the mission or controller was changed in the log."""
        return len(self.spans) - 1

    def analyze_record(self) -> dict[str, Any]:
        """Its ``analyze --json`` record (the same rule, :func:`analyzed_trial`, and numbers)."""
        mission, segment = analyzed_trial(self.spans, [t.segment for t in self.trials])
        if segment is not None:
            return next(t.record for t in self.trials if t.segment is segment)
        if len(self.trials) == 1:
            return self.trials[0].record
        return trial_metrics(self.arrays, mission, None).as_json()


@dataclass(frozen=True)
class Stat:
    """Mean and sample standard deviation of one metric over the complete trials of a row."""

    mean: float | None
    """Mean (None if no trial has the figure)."""
    std: float | None
    """Sample standard deviation, ddof = 1 (None for fewer than two values)."""
    n: int
    """Number of values."""
    of: int
    """Number of complete trials in the row."""


@dataclass(frozen=True)
class Row:
    """One controller x source row of a mission's table."""

    controller: str
    """Controller."""
    source: str
    """Source (driver)."""
    stats: dict[str, Stat]
    """Per metric key."""
    complete: int
    """Complete trials of undamaged logs (the ones averaged)."""
    excluded: int
    """Aborted or truncated trials, and trials of damaged logs (listed, not averaged)."""


def load_trials(
    path: str | Path, missions: dict[str, Mission] | None = None, vehicle: str | None = None
) -> LoadedLog:
    """Read one log (``vehicle``: that vehicle of a fleet log) and compute its trials' metrics
    (LogError on a bad log); see :func:`trials_of`."""
    return trials_of(load_log(path, vehicle), missions)


def load_log_trials(
    path: str | Path, missions: dict[str, Mission] | None = None
) -> list[LoadedLog]:
    """Read one log once: a single-vehicle log's trials, or each vehicle's of a fleet log (one
    :class:`LoadedLog` per vehicle, in instance order)."""
    return [trials_of(LogArrays(v), missions) for v in each_vehicle(read_log(path))]


def trials_of(arrays: LogArrays, missions: dict[str, Mission] | None = None) -> LoadedLog:
    """A log's trials and their metrics (LogError if it holds none).

    ``missions`` caches parsed missions by their text across logs (a campaign's logs share a
    few missions, and validating one samples its whole reference).
    """
    record = arrays.metadata.get("mission", {})
    text = record.get("text")
    # The name too: a formation's vehicles share the text, each flies its own shifted mission.
    key = None if text is None else f"{record.get('name', '')}\n{text}"
    cached = missions.get(key) if missions is not None and key is not None else None
    mission = cached if cached is not None else mission_of_log(arrays)
    if missions is not None and key is not None:
        missions[key] = mission
    spans = tuple(spans_of_log(arrays, mission, missions))
    segments = segment_log(arrays, spans=spans)
    if not segments:
        raise LogError(
            f"{arrays.path}: no trial in the log (no trial_start event and no reference)"
        )
    # One trial and one mission: exactly what `analyze` computes for the log; else one window
    # each (with selections, the reference around a trial may be another mission's).
    whole = len(segments) == 1 and len(spans) == 1
    results: list[TrialResult] = []
    for seg in segments:
        m = seg.mission if seg.mission is not None else mission
        lm = trial_metrics(arrays, m, None if whole else seg)
        results.append(
            TrialResult(arrays.path, seg, len(segments), lm.as_json(), m, arrays.vehicle)
        )
    return LoadedLog(arrays=arrays, mission=mission, trials=results, spans=spans)


def order_by(values: Sequence[str], preferred: Sequence[str]) -> list[str]:
    rank = {v: i for i, v in enumerate(preferred)}
    return sorted(set(values), key=lambda v: (rank.get(v, len(rank)), v))


def stat_of(values: list[float], of: int) -> Stat:
    if not values:
        return Stat(None, None, 0, of)
    a = np.array(values, dtype=float)
    return Stat(
        mean=float(np.mean(a)),
        std=float(np.std(a, ddof=1)) if a.size > 1 else None,
        n=int(a.size),
        of=of,
    )


def summarize(trials: Sequence[TrialResult]) -> dict[str, list[Row]]:
    """Rows per mission: controller x source, mean ± std over complete trials."""
    out: dict[str, list[Row]] = {}
    for mission in sorted({t.mission for t in trials}):
        mt = [t for t in trials if t.mission == mission]
        rows: list[Row] = []
        for ctrl in order_by([t.controller for t in mt], CONTROLLER_ORDER):
            for src in order_by([t.source for t in mt if t.controller == ctrl], SOURCE_ORDER):
                group = [t for t in mt if t.controller == ctrl and t.source == src]
                done = [t for t in group if t.averaged]
                stats = {}
                for key, _, _ in METRIC_COLUMNS:
                    vals = [v for t in done if (v := t.value(key)) is not None]
                    stats[key] = stat_of(vals, len(done))
                rows.append(Row(ctrl, src, stats, len(done), len(group) - len(done)))
        out[mission] = rows
    return out


def fmt(v: float | None) -> str:
    """A number as the report prints it (4 significant digits; "n/a" for None)."""
    return "n/a" if v is None else f"{v:.4g}"


def fmt_stat(s: Stat) -> str:
    """ "mean ± std" with the count where some trials lack the figure."""
    if s.mean is None:
        return "n/a"
    text = fmt(s.mean) if s.std is None else f"{fmt(s.mean)} ± {fmt(s.std)}"
    return text if s.n == s.of else f"{text} (n={s.n})"


def columns_for(kind_step_like: bool) -> list[tuple[str, str, str]]:
    return [c for c in METRIC_COLUMNS if kind_step_like or c[0] not in STEP_KEYS]


def report_notes(trials: Sequence[TrialResult], logs: Sequence[LoadedLog]) -> list[str]:
    notes: list[str] = []
    seen: set[Path] = set()  # a fleet log's file-wide notes once, not once per vehicle
    for lg in logs:
        a = lg.arrays
        first = a.path not in seen
        seen.add(a.path)
        if first and a.damage is not None:
            notes.append(
                f"{a.path}: damaged: {a.damage.describe()}; its figures come from what could be "
                "read, and its trials are listed but left out of the means."
            )
        elif first and not a.complete:
            end = "no message" if a.end_t_s is None else f"t = {a.end_t_s:.3f} s"
            notes.append(
                f"{a.path}: the log ends at {end} without its closing summary (cut short, e.g. by a crash); "
                "its last trial is judged up to there."
            )
        if lg.selections:
            flown = ", ".join(
                f"{t.segment.index + 1}: {t.mission} with {t.controller}" for t in lg.trials
            )
            notes.append(
                f"{a.path}: the mission or controller was changed {lg.selections} time"
                f"{'s' if lg.selections > 1 else ''} on the ground; each trial is judged against "
                f"the mission in force at its start (trial {flown})."
            )
    for t in trials:
        if t.segment.status != "complete":
            w = t.record["window_s"]
            notes.append(
                f"{t.where} trial {t.segment.index + 1}: {t.segment.status} ({t.segment.reason}); "
                f"metrics cover mission time [{w[0]:.2f}, {w[1]:.2f}] s and are left out of the means."
            )
    return notes
