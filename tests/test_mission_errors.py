"""Bad input through the real CLI: a non-zero exit and ONE line on stderr that names the file,
the field and the value, never a traceback.

The cases the issue lists run ``python -m groundstation sim ...`` in a subprocess (the real
process exit, stderr and all); further cases call the same entry point, ``cli.main``, in-process,
because each interpreter start costs ~0.6 s. The subprocesses start together (one fixture) and
are checked one test per case.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from groundstation.cli.main import main

REPO = Path(__file__).resolve().parent.parent
CIRCLE = (REPO / "missions" / "circle.toml").read_text(encoding="utf-8")
VEHICLE = (REPO / "calibration" / "vehicle.toml").read_text(encoding="utf-8")


def start_cli(*args: str) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-m", "groundstation", *args],
        cwd=REPO,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def assert_one_line_error(res: subprocess.CompletedProcess[str], *must_contain: str) -> str:
    assert res.returncode != 0
    assert "Traceback" not in res.stderr
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1, res.stderr
    for text in must_contain:
        assert text in lines[0], (text, lines[0])
    assert res.stdout == ""
    return lines[0]


def edited(old: str, new: str) -> str:
    assert old in CIRCLE
    return CIRCLE.replace(old, new)


SUBPROCESS_CASES = (
    "missing field",
    "wrong type",
    "negative radius",
    "unknown key",
    "unreadable TOML",
)

CASES = {
    # name: (file text, what the one line must name besides the file)
    "missing field": (edited("radius_m = 1.0\n", ""), ("circle.radius_m", "missing")),
    "wrong type": (
        edited("radius_m = 1.0", 'radius_m = "one"'),
        ("circle.radius_m", "'one'", "number"),
    ),
    "negative radius": (
        edited("radius_m = 1.0", "radius_m = -1.0"),
        ("circle.radius_m", "-1.0", "> 0"),
    ),
    "unknown key": (
        edited("laps = 2.0", "laps = 2.0\nlapz = 3"),
        ("circle.lapz", "3", "unknown key"),
    ),
    "unknown top-level table": (CIRCLE + "\n[extra]\nx = 1\n", ("extra", "unknown key")),
    "unknown kind": (
        edited('kind = "circle"', 'kind = "spiral"'),
        ("mission.kind", "'spiral'", "circle"),
    ),
    "wrong vector length": (
        edited("center_m = [0.0, 0.0]", "center_m = [0.0]"),
        ("circle.center_m", "[0.0]", "2 numbers"),
    ),
    "table expected": (
        "circle = 3\n" + edited("[circle]\n", "[circle_params]\n"),
        ("circle", "3", "table"),
    ),
    "inverted geofence": (
        edited("max_m = [1.8, 1.8, 2.0]", "max_m = [1.8, -1.9, 2.0]"),
        ("geofence.max_m", "-1.9", "min_m"),
    ),
    "unreadable TOML": (edited("radius_m = 1.0", "radius_m = = 1.0"), ("not valid TOML", "line")),
}


Runs = dict[str, tuple[Path, subprocess.CompletedProcess[str]]]


@pytest.fixture(scope="module")
def cli_runs(tmp_path_factory: pytest.TempPathFactory) -> Runs:
    """Each subprocess case run once through the real CLI: {case: (mission file, result)}."""
    d = tmp_path_factory.mktemp("bad_missions")
    args: dict[str, tuple[Path, list[str]]] = {}
    for i, case in enumerate(SUBPROCESS_CASES):
        path = d / f"bad{i}.toml"
        path.write_text(CASES[case][0], encoding="utf-8")
        args[case] = (path, ["sim", str(path), "--controller", "lqr", "--log", str(d / "x.mcap")])
    utf = d / "not_utf8.toml"
    utf.write_bytes(b"\xff\xfe[mission]\n")
    args["not utf-8"] = (utf, ["sim", str(utf), "--controller", "lqr", "--log", str(d / "x.mcap")])
    circle = REPO / "missions" / "circle.toml"
    args["unknown controller"] = (
        circle,
        ["sim", str(circle), "--controller", "nope", "--log", str(d / "x.mcap")],
    )
    procs = {case: (path, a, start_cli(*a)) for case, (path, a) in args.items()}
    runs: Runs = {}
    for case, (path, a, proc) in procs.items():
        out, err = proc.communicate(timeout=60)
        runs[case] = (path, subprocess.CompletedProcess(a, proc.returncode, out, err))
    # No case got as far as writing a log.
    assert not (d / "x.mcap").exists()
    return runs


@pytest.mark.parametrize("case", SUBPROCESS_CASES)
def test_bad_mission_file(cli_runs: Runs, case: str) -> None:
    path, res = cli_runs[case]
    assert_one_line_error(res, str(path), *CASES[case][1])


@pytest.mark.parametrize("case", [c for c in CASES if c not in SUBPROCESS_CASES])
def test_bad_mission_file_in_process(
    tmp_path: Path, case: str, capsys: pytest.CaptureFixture[str]
) -> None:
    text, names = CASES[case]
    path = tmp_path / "bad.toml"
    path.write_text(text, encoding="utf-8")
    code = main(["sim", str(path), "--controller", "lqr", "--log", str(tmp_path / "x.mcap")])
    out = capsys.readouterr()
    res = subprocess.CompletedProcess([], code, out.out, out.err)
    assert_one_line_error(res, str(path), *names)


def test_not_utf8(cli_runs: Runs) -> None:
    path, res = cli_runs["not utf-8"]
    assert_one_line_error(res, str(path), "UTF-8")


def test_missing_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "nowhere.toml"
    code = main(["sim", str(path), "--controller", "lqr"])
    out = capsys.readouterr()
    res = subprocess.CompletedProcess([], code, out.out, out.err)
    assert_one_line_error(res, str(path), "cannot read")


def test_unknown_controller(cli_runs: Runs) -> None:
    _, res = cli_runs["unknown controller"]
    line = assert_one_line_error(res, "--controller", "'nope'", "lqr", "pid")
    assert "unknown controller" in line


def test_bad_calibration_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    cal = tmp_path / "cal"
    cal.mkdir()
    bad = VEHICLE.replace("mass_kg = 0.318", "mass_kg = -0.318")
    assert bad != VEHICLE
    (cal / "vehicle.toml").write_text(bad, encoding="utf-8")
    mission = str(REPO / "missions" / "takeoff.toml")
    code = main(["sim", mission, "--controller", "lqr", "--calibration", str(cal)])
    out = capsys.readouterr()
    res = subprocess.CompletedProcess([], code, out.out, out.err)
    assert_one_line_error(res, str(cal / "vehicle.toml"), "vehicle.mass_kg", "-0.318")


def test_analyze_a_file_that_is_not_a_log(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "fake.mcap"
    path.write_text("hello", encoding="utf-8")
    code = main(["analyze", str(path)])
    out = capsys.readouterr()
    res = subprocess.CompletedProcess([], code, out.out, out.err)
    assert_one_line_error(res, str(path), "not an MCAP file")
