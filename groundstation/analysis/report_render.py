"""A report's documents: Markdown (figures as ``figures/*.png``), self-contained HTML (figures
embedded as base64) and JSON (every trial's record and the table numbers, unrounded).
"""

from __future__ import annotations

import base64
import html
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from groundstation.analysis.report_figures import Figure
from groundstation.analysis.report_tables import (
    SOURCE_ORDER,
    Row,
    TrialResult,
    columns_for,
    fmt,
    fmt_stat,
    order_by,
)
from groundstation.core.missions import Mission


def _md_table(head: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(head) + " |", "|" + "|".join("---" for _ in head) + "|"]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines)


def _html_table(head: list[str], rows: list[list[str]]) -> str:
    th = "".join(f"<th>{html.escape(h)}</th>" for h in head)
    body = "".join(
        "<tr>" + "".join(f"<td>{html.escape(c)}</td>" for c in r) + "</tr>" for r in rows
    )
    return f"<table><thead><tr>{th}</tr></thead><tbody>{body}</tbody></table>"


def _summary_rows(
    rows: list[Row], cols: list[tuple[str, str, str]]
) -> tuple[list[str], list[list[str]]]:
    head = ["controller", "source", "trials"] + [f"{title} [{unit}]" for _, title, unit in cols]
    body = []
    for r in rows:
        n = f"{r.complete}" + (f" (+{r.excluded} excluded)" if r.excluded else "")
        body.append([r.controller, r.source, n] + [fmt_stat(r.stats[k]) for k, _, _ in cols])
    return head, body


def _trial_rows(
    trials: Sequence[TrialResult], cols: list[tuple[str, str, str]]
) -> tuple[list[str], list[list[str]]]:
    head = ["log", "trial", "controller", "source", "seed", "status", "window [s]"] + [
        f"{title} [{unit}]" for _, title, unit in cols
    ]
    body = []
    for t in trials:
        w = t.record["window_s"]
        body.append(
            [
                Path(str(t.record["log"])).name,
                f"{t.segment.index + 1}/{t.trials_in_log}",
                t.controller,
                t.source,
                str(t.record["seed"]),
                t.segment.status + (" (damaged log)" if t.damaged else ""),
                f"{w[0]:.2f}-{w[1]:.2f}",
            ]
            + [fmt(t.value(k)) for k, _, _ in cols]
        )
    return head, body


_CSS = (
    "body{font-family:sans-serif;max-width:1400px;margin:2em auto;padding:0 1em;color:#222}"
    "table{border-collapse:collapse;margin:1em 0;font-size:13px}"
    "th,td{border:1px solid #bbb;padding:3px 7px;text-align:right}"
    "th{background:#eee}td:first-child,td:nth-child(2){text-align:left}"
    "img{max-width:100%;border:1px solid #ddd;margin:.5em 0}.note{color:#a33}"
    "figure{margin:1em 0}figcaption{font-size:13px;color:#555}"
)


_METHOD = (
    "Metrics (as `groundstation analyze`): error e = p_mocap - p_ref at each reference sample of the "
    "trial window (mission time 0 to the trial's duration); RMSE and max of |e|; for step-like trials "
    "rise time (10-90 %), overshoot and settling time (2 % band) of the first step. Tables give "
    "mean ± sample std (ddof = 1) over the complete trials of each controller and source; "
    "(n=k) where only k trials have the figure."
)


def documents(
    trials: Sequence[TrialResult],
    logs: int,
    tables: dict[str, list[Row]],
    notes: Sequence[str],
    missions: dict[str, Mission],
    rendered: dict[str, list[Figure]],
    stamp: str,
) -> tuple[str, str]:
    """The Markdown and the HTML of a report."""
    md: list[str] = [
        "# Flight report",
        "",
        f"{len(trials)} trials from {logs} logs; generated {stamp} by `groundstation analyze --report`.",
        "",
        _METHOD,
        "",
    ]
    hp: list[str] = [
        f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>Flight report</title><style>{_CSS}</style></head><body>",
        "<h1>Flight report</h1>",
        f"<p>{len(trials)} trials from {logs} logs; generated {html.escape(stamp)} by <code>groundstation analyze --report</code>.</p>",
        "<p>" + html.escape(_METHOD.replace("`", "")) + "</p>",
    ]
    if notes:
        md += ["## Notes", ""] + [f"- {n}" for n in notes] + [""]
        hp += (
            ["<h2>Notes</h2><ul>"]
            + [f"<li class='note'>{html.escape(n)}</li>" for n in notes]
            + ["</ul>"]
        )
    for name in sorted(tables):
        mission = missions[name]
        cols = columns_for(mission.step_like)
        sources = sorted({r.source for r in tables[name]})
        md += [f"## Mission `{name}` ({mission.kind}, {mission.duration_s:g} s)", ""]
        hp += [
            f"<h2>Mission <code>{html.escape(name)}</code> ({html.escape(mission.kind)}, {mission.duration_s:g} s)</h2>"
        ]
        if len(sources) > 1:
            line = f"Sources side by side: {', '.join(order_by(sources, SOURCE_ORDER))}."
            md += [line, ""]
            hp += [f"<p>{html.escape(line)}</p>"]
        head, body = _summary_rows(tables[name], cols)
        md += [_md_table(head, body), ""]
        hp += [_html_table(head, body)]
        for f in rendered.get(name, []):
            md += [f"![{f.title}](figures/{f.name}.png)", "", f"*{f.title}*", ""]
            b64 = base64.b64encode(f.png).decode("ascii")
            hp += [
                f"<figure><img alt='{html.escape(f.title)}' src='data:image/png;base64,{b64}'>"
                f"<figcaption>{html.escape(f.title)}</figcaption></figure>"
            ]
    md += ["## Every trial", ""]
    hp += ["<h2>Every trial</h2>"]
    for name in sorted(tables):
        cols = columns_for(missions[name].step_like)
        head, body = _trial_rows([t for t in trials if t.mission == name], cols)
        md += [f"### `{name}`", "", _md_table(head, body), ""]
        hp += [f"<h3>{html.escape(name)}</h3>", _html_table(head, body)]
    hp += ["</body></html>"]
    return "\n".join(md) + "\n", "\n".join(hp) + "\n"


def report_json(
    trials: Sequence[TrialResult], tables: dict[str, list[Row]], notes: Sequence[str]
) -> str:
    """report.json: every trial's record with its place in the log, and the table numbers."""
    doc: dict[str, Any] = {
        "trials": [
            {
                **t.record,
                "trial": t.segment.index,
                "trials_in_log": t.trials_in_log,
                "status": t.segment.status,
                "segment_source": t.segment.source,
                "segment_reason": t.segment.reason,
                "start_t_s": t.segment.start_t_s,
                "end_t_s_trial": t.segment.end_t_s,
            }
            for t in trials
        ],
        "tables": {
            name: [
                {
                    "controller": r.controller,
                    "source": r.source,
                    "complete": r.complete,
                    "excluded": r.excluded,
                    "stats": {
                        k: {"mean": s.mean, "std": s.std, "n": s.n} for k, s in r.stats.items()
                    },
                }
                for r in rows
            ]
            for name, rows in tables.items()
        },
        "notes": list(notes),
    }
    return json.dumps(doc, indent=1)
