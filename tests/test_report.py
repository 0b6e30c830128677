"""``analyze --report``: numbers equal ``analyze --json`` exactly, sources side by side, truncated
logs, bad input (one line, non-zero exit)."""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from groundstation.analysis.report import Report, write_report
from groundstation.analysis.report_tables import fmt_stat, summarize
from groundstation.cli import analyze as cmd_analyze
from groundstation.cli.main import main
from groundstation.config.mission_loader import parse_mission
from groundstation.core.controllers.suite import ControllersConfig
from groundstation.core.params import PAPER_VEHICLE
from groundstation.edges.mcap_log import LogWriter, read_log
from groundstation.sim.fast_sim import SimSetup, run_sim

MISSIONS = Path(__file__).resolve().parents[1] / "missions"


def short(name: str, duration_s: float) -> str:
    text = (MISSIONS / f"{name}.toml").read_text()
    if "duration_s" in text:
        return text.replace("duration_s = 12.0", f"duration_s = {duration_s}")
    return text.replace("[mission]\n", f"[mission]\nduration_s = {duration_s}\n", 1)


@pytest.fixture(scope="module")
def logs(tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    d = tmp_path_factory.mktemp("logs")
    out = []
    takeoff = parse_mission(short("takeoff", 5.0), "takeoff (short)")
    for controller in ("lqr", "pid"):
        for seed in (1, 2):
            p = d / f"takeoff-{controller}-{seed}.mcap"
            run_sim(SimSetup(takeoff, controller, seed, PAPER_VEHICLE, ControllersConfig()), p)
            out.append(p)
    fan = parse_mission(short("fan", 4.0), "fan (short)")
    p = d / "fan-lqr-1.mcap"
    run_sim(SimSetup(fan, "lqr", 1, PAPER_VEHICLE, ControllersConfig()), p)
    out.append(p)
    # The same takeoff as if flown against the mock: another source, same mission.
    src = read_log(out[0])
    meta = {k: dict(v) for k, v in src.metadata.items()}
    meta["run"]["driver"] = "mock"
    mock = d / "takeoff-lqr-mock.mcap"
    with LogWriter(mock, meta) as w:
        for t, topic, m in src.merged():
            if topic.startswith("/mocap/"):
                m = json.loads(json.dumps(m))
                m["pose"]["position"]["x"] += 0.01
            w.write(topic, t, m)
    out.append(mock)
    return out


@pytest.fixture(scope="module")
def report(logs: list[Path], tmp_path_factory: pytest.TempPathFactory) -> Report:
    return write_report(logs, tmp_path_factory.mktemp("report"))


def analyze_json(paths: list[Path], capsys: pytest.CaptureFixture[str]) -> list[dict[str, Any]]:
    assert main(["analyze", *map(str, paths), "--json"]) == 0
    return json.loads(capsys.readouterr().out)


def test_report_numbers_equal_analyze_json(
    logs: list[Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    expected = analyze_json(logs, capsys)
    assert (
        main(["analyze", *map(str, logs), "--report", str(tmp_path / "rep"), "--no-figures"]) == 0
    )
    capsys.readouterr()
    rep = json.loads((tmp_path / "rep" / "report.json").read_text())
    assert len(rep["trials"]) == len(expected)
    for want, got in zip(expected, rep["trials"], strict=True):
        assert {k: got[k] for k in want} == want
    # --json alongside --report prints exactly what --json alone prints.
    assert (
        main(
            [
                "analyze",
                *map(str, logs),
                "--json",
                "--report",
                str(tmp_path / "rep2"),
                "--no-figures",
            ]
        )
        == 0
    )
    assert json.loads(capsys.readouterr().out) == expected


def test_tables_are_mean_and_std_of_the_json_values(
    logs: list[Path], report: Report, capsys: pytest.CaptureFixture[str]
) -> None:
    expected = analyze_json(logs, capsys)
    rep = report
    md = rep.markdown.read_text()
    rows = {(r.controller, r.source): r for r in rep.tables["takeoff"]}
    assert set(rows) == {("lqr", "sim"), ("pid", "sim"), ("lqr", "mock")}
    for (ctrl, src), row in rows.items():
        vals = [
            r["rmse_m"]
            for r in expected
            if r["controller"] == ctrl and r["driver"] == src and r["mission"] == "takeoff"
        ]
        assert row.stats["rmse_m"].mean == float(np.mean(vals))
        if len(vals) > 1:
            assert row.stats["rmse_m"].std == float(np.std(vals, ddof=1))
        assert fmt_stat(row.stats["rmse_m"]) in md
    # A fan trial is not step-like: no rise/overshoot/settling columns for it.
    fan_section = md.split("## Mission `fan`")[1].split("## ")[0]
    assert "rise time" not in fan_section and "RMSE" in fan_section
    assert "Sources side by side: sim, mock." in md


def test_html_is_self_contained_with_figures(report: Report) -> None:
    rep = report
    html = rep.html.read_text()
    assert html.count("data:image/png;base64,") == len(rep.figures) >= 12
    assert "src='figures/" not in html and "http" not in html.split("<body>")[1]
    names = {p.name for p in rep.figures}
    for kind in ("trajectory_3d", "trajectory_top", "error", "setpoints", "solver", "mocap"):
        assert f"takeoff_{kind}.png" in names
    for p in rep.figures:
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert f"figures/{p.name}" in rep.markdown.read_text()


def test_truncated_log_still_reports_where_it_ends(
    logs: list[Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    data = logs[0].read_bytes()
    cut = tmp_path / "crashed.mcap"
    cut.write_bytes(data[: int(len(data) * 0.6)])
    expected = analyze_json([cut, logs[1]], capsys)
    assert expected[0]["complete"] is False
    assert main(["analyze", str(cut), str(logs[1]), "--report", str(tmp_path / "rep")]) == 0
    out = capsys.readouterr().out
    end = expected[0]["end_t_s"]
    assert isinstance(end, float)
    line = f"the log ends at t = {end:.3f} s"
    assert line in out
    md = (tmp_path / "rep" / "report.md").read_text()
    assert line in md and "truncated" in md
    rep = json.loads((tmp_path / "rep" / "report.json").read_text())
    assert rep["trials"][0]["status"] == "truncated"
    assert {k: rep["trials"][0][k] for k in expected[0]} == expected[0]


def test_log_cut_before_its_trial_is_left_out_with_a_note(
    logs: list[Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    data = logs[0].read_bytes()
    early = tmp_path / "early.mcap"
    early.write_bytes(data[:3000])
    assert (
        main(["analyze", str(early), str(logs[1]), "--report", str(tmp_path / "r"), "--no-figures"])
        == 0
    )
    out = capsys.readouterr().out
    assert f"note: {early}" in out and "left out" in out
    rep = json.loads((tmp_path / "r" / "report.json").read_text())
    assert [t["log"] for t in rep["trials"]] == [str(logs[1])]
    # Alone, it is an error: there is nothing to report.
    assert main(["analyze", str(early), "--report", str(tmp_path / "r2")]) == 2
    assert "early.mcap" in capsys.readouterr().err


def _one_error_line(argv: list[str], capsys: pytest.CaptureFixture[str]) -> str:
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1
    return err[0]


def test_bad_input_is_one_line_and_nonzero(
    logs: list[Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    rep = str(tmp_path / "rep")
    text = tmp_path / "notes.mcap"
    text.write_text("this is not a log\n")
    assert "not an MCAP file" in _one_error_line(["analyze", str(text), "--report", rep], capsys)

    src = read_log(logs[0])
    meta = {k: dict(v) for k, v in src.metadata.items()}
    meta["run"]["log_format_version"] = "99"
    future = tmp_path / "future.mcap"
    with LogWriter(future, meta) as w:
        w.event(0.0, "sim_start", "x")
    line = _one_error_line(["analyze", str(future), "--report", rep], capsys)
    assert "log format version '99'" in line

    meta["run"]["log_format_version"] = src.metadata["run"]["log_format_version"]
    bare = tmp_path / "bare.mcap"
    with LogWriter(bare, meta) as w:
        w.event(0.0, "trial_start", "x")
        w.event(1.0, "trial_end", "x")
    assert "no /reference" in _one_error_line(["analyze", str(bare), "--report", rep], capsys)

    nomocap = tmp_path / "nomocap.mcap"
    with LogWriter(nomocap, meta) as w:
        for t, topic, m in src.merged():
            if not topic.startswith("/mocap/"):
                w.write(topic, t, m)
    assert "no /mocap/<body>/pose" in _one_error_line(
        ["analyze", str(nomocap), "--report", rep], capsys
    )


def test_cmd_analyze_registers_report_option() -> None:
    parser = argparse.ArgumentParser()
    cmd_analyze.register(parser.add_subparsers())
    args = parser.parse_args(["analyze", "a.mcap", "--report", "out"])
    assert args.report == "out" and args.func is cmd_analyze.run


def test_summary_skips_aborted_trials(logs: list[Path]) -> None:
    from dataclasses import replace

    from groundstation.analysis.report_tables import load_trials

    trials = [t for p in logs[:2] for t in load_trials(p).trials]
    aborted = replace(trials[1], segment=replace(trials[1].segment, status="aborted"))
    rows = summarize([trials[0], aborted])
    row = rows["takeoff"][0]
    assert row.complete == 1 and row.excluded == 1
    assert row.stats["rmse_m"].mean == trials[0].record["rmse_m"]
    assert row.stats["rmse_m"].std is None and not math.isnan(row.stats["rmse_m"].mean or 0.0)
