"""Paper-style report of many logs: Markdown + self-contained HTML + PNG figures + JSON.

``write_report(logs, out_dir)`` reads each log once (a fleet log: each vehicle's view of it, its
trials judged on the vehicle's own mission), cuts it into trials (``segment.py``),
computes each trial's metrics with the ``analyze`` definitions (a log holding one trial gives
exactly its ``analyze --json`` record; a log holding several gives one record per trial), and
groups trials by mission, then by controller and source (the run metadata's ``driver``: sim,
mock, live), so logs of one mission from different sources sit side by side. Each trial is
judged against the mission and named by the controller in force at its start: a live log's
``selection`` events change both between trials (its metadata names only the first).

Per mission: one table (:mod:`report_tables`), then figures drawn from one representative run
(lowest seed) per controller and source (:mod:`report_figures`). Outputs in ``out_dir``
(:mod:`report_render`): ``report.md`` (figures as ``figures/*.png``), ``report.html`` (figures
embedded as base64, no external file), ``report.json`` (every trial's record and the table
numbers, unrounded).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path

from groundstation.analysis.report_figures import Figure, FigureRun, render_figures
from groundstation.analysis.report_render import documents, report_json
from groundstation.analysis.report_tables import (
    LoadedLog,
    Row,
    TrialResult,
    load_log_trials,
    report_notes,
    summarize,
)
from groundstation.core.missions import Mission
from groundstation.edges.mcap_log import read_log
from groundstation.errors import LogError


@dataclass(frozen=True)
class Report:
    """What :func:`write_report` wrote."""

    markdown: Path
    """report.md."""
    html: Path
    """report.html."""
    json: Path
    """report.json."""
    figures: tuple[Path, ...]
    """PNG files."""
    trials: tuple[TrialResult, ...]
    """Every trial."""
    tables: dict[str, list[Row]]
    """Rows per mission."""
    notes: tuple[str, ...]
    """Lines about truncated, aborted or damaged trials and logs."""
    logs: tuple[LoadedLog, ...]
    """The logs read, in the order given."""


def write_report(
    logs: Sequence[str | Path],
    out_dir: str | Path,
    *,
    figures: bool = True,
    progress: Callable[[str], None] | None = None,
) -> Report:
    """Write report.md, report.html, report.json and figures/*.png for ``logs`` into ``out_dir``."""
    loaded: list[LoadedLog] = []
    cache: dict[str, Mission] = {}
    skipped: list[str] = []
    for p in logs:
        if progress is not None:
            progress(str(p))
        try:
            loaded.extend(load_log_trials(p, cache))
        except LogError as exc:
            # A log cut short or damaged before its trial is a fault to mention, not bad input.
            why = _unmeasurable(p)
            if why is None:
                raise
            skipped.append(f"{exc}; {why}: left out.")
    if not loaded:
        raise LogError(skipped[0] if skipped else "no log to report on")
    trials = [t for lg in loaded for t in lg.trials]
    tables = summarize(trials)
    notes = skipped + report_notes(trials, loaded)
    for name in sorted({t.mission_def.name for t in trials}):
        variants = {t.mission_def.text for t in trials if t.mission_def.name == name}
        if len(variants) > 1:
            durations = sorted(
                {t.mission_def.duration_s for t in trials if t.mission_def.name == name}
            )
            notes.append(
                f"mission {name!r} comes in {len(variants)} different definitions (durations "
                f"{', '.join(f'{d:g}' for d in durations)} s): grouped by name, each trial judged "
                "on its own."
            )
    out = Path(out_dir)
    fig_dir = out / "figures"
    fig_dir.mkdir(parents=True, exist_ok=True)

    missions = {t.mission_def.name: t.mission_def for t in trials}
    rendered: dict[str, list[Figure]] = {}
    if figures:
        for name, mission in missions.items():
            rendered[name] = render_figures(mission, _representative_runs(name, trials, loaded))
    fig_paths: list[Path] = []
    for figs in rendered.values():
        for f in figs:
            path = fig_dir / f"{f.name}.png"
            path.write_bytes(f.png)
            fig_paths.append(path)

    stamp = datetime.now(UTC).strftime("%Y-%m-%d %H:%M UTC")
    md, hp = documents(trials, len(loaded), tables, notes, missions, rendered, stamp)
    md_path, html_path, json_path = out / "report.md", out / "report.html", out / "report.json"
    md_path.write_text(md, encoding="utf-8")
    html_path.write_text(hp, encoding="utf-8")
    json_path.write_text(report_json(trials, tables, notes), encoding="utf-8")
    return Report(
        markdown=md_path,
        html=html_path,
        json=json_path,
        figures=tuple(fig_paths),
        trials=tuple(trials),
        tables=tables,
        notes=tuple(notes),
        logs=tuple(loaded),
    )


def _representative_runs(
    mission: str, trials: Sequence[TrialResult], loaded: Sequence[LoadedLog]
) -> list[FigureRun]:
    """One run per controller and source: averaged trials first, then the lowest seed."""
    runs: list[FigureRun] = []
    seen: set[tuple[str, str]] = set()
    ranked = sorted(
        (t for t in trials if t.mission_def.name == mission),
        key=lambda t: (not t.averaged, _seed_key(t), str(t.log), t.segment.index),
    )
    by_log = {(lg.arrays.path, lg.arrays.vehicle): lg for lg in loaded}
    for t in ranked:
        key = (t.controller, t.source)
        if key in seen:
            continue
        seen.add(key)
        lg = by_log[(t.log, t.vehicle)]
        runs.append(
            FigureRun(
                f"{t.controller} ({t.source})",
                t.controller,
                t.source,
                lg.arrays,
                t.segment,
                t.trials_in_log > 1 or lg.selections > 0,
                t.mission_def,
            )
        )
    return runs


def _unmeasurable(path: str | Path) -> str | None:
    """Why a readable log cannot be measured when it is cut short or damaged (None otherwise)."""
    try:
        raw = read_log(path)
    except LogError:
        return None
    if raw.damage is not None:
        return f"the log is damaged ({raw.damage.describe()})"
    if raw.complete:
        return None
    end = "no message" if raw.end_t_s is None else f"t = {raw.end_t_s:.3f} s"
    return f"the log ends at {end} without its closing summary"


def _seed_key(t: TrialResult) -> tuple[int, str]:
    s = str(t.record["seed"])
    return (int(s), s) if s.lstrip("-").isdigit() else (1 << 30, s)
