"""Mission files fuzzed: every mutant of the repository's missions is either a valid mission
(finite, within the documented bounds, its reference inside the geofence and under the speed
limit) or refused with ONE line naming the file, in bounded time; through the CLI a bad file
gives one line on stderr and exit 2, never a traceback.

The generators are the bench's (``groundstation bench --only fuzz`` runs >= 1e5 of them); here
hypothesis drives them with fewer examples, plus values it draws itself.
"""

from __future__ import annotations

import dataclasses
import json
import math
import random
import subprocess
import sys
import time
import tomllib
from pathlib import Path
from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from groundstation.bench.fuzz import (
    MISSION_FILES,
    bench_fuzz,
    classify_load,
    fuzz_missions,
)
from groundstation.bench.fuzz_checks import check_mission
from groundstation.bench.fuzz_mutants import formation_layout, mutate_toml
from groundstation.config.mission_loader import parse_mission
from groundstation.core.missions import CircleTrial
from groundstation.errors import MissionError

REPO = Path(__file__).resolve().parent.parent
TEXTS = {n: (REPO / "missions" / f"{n}.toml").read_text(encoding="utf-8") for n in MISSION_FILES}
FAILURES = ("tracebacks", "hangs", "silently_wrong")


def toml_value(v: Any) -> str:
    """Our own TOML writer for generated values (inline tables and arrays)."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return repr(v) if math.isfinite(v) else ("nan" if math.isnan(v) else repr(v))
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(toml_value(e) for e in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{json.dumps(k)} = {toml_value(e)}" for k, e in v.items()) + " }"
    raise TypeError(type(v))


def dump_toml(doc: dict[str, Any]) -> str:
    return "".join(f"{json.dumps(k)} = {toml_value(v)}\n" for k, v in doc.items())


def leaves(doc: Any, path: tuple[Any, ...] = ()) -> list[tuple[Any, ...]]:
    if isinstance(doc, dict):
        return [p for k, v in doc.items() for p in leaves(v, (*path, k))]
    if isinstance(doc, list) and doc and all(isinstance(e, dict) for e in doc):
        return [p for i, v in enumerate(doc) for p in leaves(v, (*path, i))]
    return [path]


def replaced(doc: Any, path: tuple[Any, ...], value: Any) -> Any:
    if not path:
        return value
    out = dict(doc) if isinstance(doc, dict) else list(doc)
    out[path[0]] = value if len(path) == 1 else replaced(doc[path[0]], path[1:], value)  # type: ignore[index]
    return out


def removed(doc: Any, path: tuple[Any, ...]) -> Any:
    out = dict(doc) if isinstance(doc, dict) else list(doc)
    if len(path) == 1:
        del out[path[0]]  # type: ignore[arg-type]
    else:
        out[path[0]] = removed(doc[path[0]], path[1:])  # type: ignore[index]
    return out


scalars = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.floats(min_value=-1e-250, max_value=1e-250),
    st.integers(min_value=-(10**400), max_value=10**400),
    st.sampled_from([0, -1, 1e-300, 1e300, 123456789, 1e6, 2**63, 10**309, 0.5]),
    st.booleans(),
    st.text(max_size=20),
)
values = st.one_of(
    scalars,
    st.lists(scalars, max_size=5),
    st.lists(st.floats(), min_size=2, max_size=3),
    st.dictionaries(st.sampled_from(["a", "x", "hold_s"]), scalars, max_size=2),
)


def assert_no_failure(outcome: str, detail: str) -> None:
    assert outcome not in FAILURES, detail
    if outcome == "refused":
        assert len(detail.splitlines()) == 1 and detail.isprintable(), detail


@settings(max_examples=300)
@given(st.sampled_from(MISSION_FILES), st.randoms(use_true_random=False))
def test_mutants_of_the_repository_missions(name: str, rnd: random.Random) -> None:
    text = mutate_toml(TEXTS[name], rnd)
    outcome, detail = classify_load(parse_mission, check_mission, text, f"{name}.toml")
    assert_no_failure(outcome, detail)
    if outcome == "refused":
        assert detail.startswith(f"{name}.toml: ")


@settings(max_examples=200)
@given(st.randoms(use_true_random=False))
def test_other_formation_layouts(rnd: random.Random) -> None:
    text = formation_layout(TEXTS["formation_circle"], rnd)
    if rnd.random() < 0.5:
        text = mutate_toml(text, rnd)
    outcome, detail = classify_load(parse_mission, check_mission, text, "f.toml")
    assert_no_failure(outcome, detail)


def test_formation_layouts_reach_other_sizes_accepted_and_refused() -> None:
    """The generator is not all refusals: formations of other sizes than the file's 3 load (and
    pass the independent check), others are refused (too close, too many, a repeated name)."""
    rng = random.Random(5)
    accepted, refused = set(), set()
    for _ in range(300):
        text = formation_layout(TEXTS["formation_circle"], rng)
        outcome, detail = classify_load(parse_mission, check_mission, text, "f.toml")
        assert_no_failure(outcome, detail)
        if outcome == "ok":
            formation = parse_mission(text, "f.toml").formation
            assert formation is not None
            accepted.add(len(formation.vehicles))
        else:
            refused.add(detail.split(" ", 2)[1])
    assert {2, 4, 10} <= accepted and accepted <= set(range(2, 11))
    assert {"formation.vehicle", "formation.min_separation_m"} <= {r.rstrip(":") for r in refused}


@settings(max_examples=300)
@given(st.sampled_from(MISSION_FILES), st.data())
def test_any_value_anywhere(name: str, data: st.DataObject) -> None:
    doc = tomllib.loads(TEXTS[name])
    path = data.draw(st.sampled_from(leaves(doc)))
    action = data.draw(st.sampled_from(["replace", "remove", "extra"]))
    if action == "replace":
        doc = replaced(doc, path, data.draw(values))
    elif action == "remove":
        doc = removed(doc, path)
    else:
        doc = replaced(
            doc,
            (*path[:-1], data.draw(st.sampled_from(["period_s", "zz", "laps"]))),
            data.draw(values),
        )
    outcome, detail = classify_load(parse_mission, check_mission, dump_toml(doc), "m.toml")
    assert_no_failure(outcome, detail)


CIRCLE = TEXTS["circle"]


@pytest.mark.parametrize(
    ("old", "new", "names"),
    [
        ("laps = 2.0", "laps = 1e6", ("circle.laps", "[0.05, 1000]")),
        ("laps = 2.0", "laps = 999", ("circle.laps", "would last", "3600 s")),
        ("laps = 2.0", "laps = 1e-300", ("circle.laps", "[0.05, 1000]")),
        ("radius_m = 1.0", "radius_m = 1e-300", ("circle.radius_m", "[0.05, 1000]")),
        ("speed_mps = 0.5", "period_s = 0.5", ("circle.period_s", "12.57 m/s", "[0.01, 5]")),
        ("speed_mps = 0.5", "period_s = 1e-300", ("circle.period_s", "[0.1, 3600] s")),
        ("speed_mps = 0.5", "period_s = 0.2", ("circle.period_s", "31.42 m/s")),
        ("speed_mps = 0.5", "period_s = 1e300", ("circle.period_s", "3600")),
        ("speed_mps = 0.5", "speed_mps = 1e-300", ("circle.speed_mps",)),
        ("laps = 2.0", f"laps = {10**400}", ("circle.laps", "finite")),
        ("laps = 2.0", "laps = " + "9" * 5000, ("not valid TOML",)),
        ("laps = 2.0", "laps = " + "[" * 100_000 + "]" * 100_000, ("nested too deeply",)),
        ("[mission]", "[mission]\nduration_s = 123456789", ("mission.duration_s", "3600")),
        (
            "radius_m = 1.0\nheight_m = 1.0\nspeed_mps = 0.5",
            "radius_m = 0.05\nheight_m = 1.0\nspeed_mps = 1.0",
            ("circle.radius_m", "20 m/s^2", "<= 10 m/s^2"),
        ),
        ("laps = 2.0", 'laps = 2.0\n"a\\nb" = 1', ("unknown key",)),
    ],
)
def test_the_issue_cases_are_refused_quickly_on_one_line(
    old: str, new: str, names: tuple[str, ...]
) -> None:
    assert old in CIRCLE
    t0 = time.perf_counter()
    with pytest.raises(MissionError) as info:
        parse_mission(CIRCLE.replace(old, new, 1), "c.toml")
    assert time.perf_counter() - t0 < 1.0
    msg = str(info.value)
    assert len(msg.splitlines()) == 1 and msg.startswith("c.toml: "), msg
    for n in names:
        assert n in msg, (n, msg)


def test_a_negative_zero_is_read_as_zero() -> None:
    """Found by the bench: sigma_noise_max_mps2 = -0.0 passed ">= 0" and made numpy's uniform
    raise in the disturbance model."""
    text = CIRCLE.replace("paper_sigma = true", "paper_sigma = true\nsigma_noise_max_mps2 = -0.0")
    m = parse_mission(text, "c.toml")
    assert m.disturbance.paper_sigma is not None
    assert math.copysign(1.0, m.disturbance.paper_sigma.noise_max_mps2) == 1.0
    assert check_mission(m) is None


def test_fan_spread_of_1e_300_is_refused() -> None:
    text = TEXTS["fan"].replace("spread_deg = 20.0", "spread_deg = 1e-300")
    with pytest.raises(MissionError, match=r"disturbance\.fan\.spread_deg = 1e-300: must be in"):
        parse_mission(text, "f.toml")


def test_a_long_hour_long_circle_is_checked_in_bounded_time() -> None:
    # 50 laps of a 1 m circle at 0.01 m/s would be 8.7 h: refused; 1000 laps at 5 m/s on a 3 m
    # circle is ~3770 s: refused; 900 laps is ~3400 s: accepted, and checked without sampling.
    t0 = time.perf_counter()
    text = CIRCLE.replace("radius_m = 1.0", "radius_m = 1.5").replace(
        "speed_mps = 0.5", "speed_mps = 1.5"
    )
    m = parse_mission(text.replace("laps = 2.0", "laps = 500"), "c.toml")
    assert m.duration_s > 3000.0
    assert time.perf_counter() - t0 < 0.2


def test_the_check_itself_flags_a_wrong_mission() -> None:
    """The independent check can fail: a circle at 12.6 m/s, or leaving its fence, is flagged."""
    m = parse_mission(CIRCLE, "c.toml")
    assert check_mission(m) is None
    tr = m.trial
    assert isinstance(tr, CircleTrial)
    fast = dataclasses.replace(m, trial=dataclasses.replace(tr, speed_mps=12.6))
    assert check_mission(fast) is not None
    big = dataclasses.replace(m, trial=dataclasses.replace(tr, radius_m=1.7, speed_mps=0.5))
    fence = dataclasses.replace(m.geofence, max_m=(1.0, 1.8, 2.0))
    assert "geofence" in (check_mission(dataclasses.replace(big, geofence=fence)) or "")


def test_a_bench_batch_has_no_failure() -> None:
    c = fuzz_missions(400, seed=3)
    assert c.inputs == 400 and c.failures == 0, c.examples
    assert c.ok > 0 and c.refused > 0


def test_the_bench_fuzzes_the_surfaces_and_seed_it_is_given() -> None:
    a = bench_fuzz(60, seed=5, surfaces=("mocap", "missions"))
    assert a["surfaces"] == ["mocap", "missions"] and a["seed"] == 5
    assert "logs" not in a and a["mocap"]["inputs"] == 60 and a["missions"]["inputs"] == 60
    assert a["failures"] == 0
    direct = fuzz_missions(60, seed=5)  # the seed reaches the generator
    assert (a["missions"]["ok"], a["missions"]["refused"]) == (direct.ok, direct.refused)


def test_an_unknown_fuzz_surface_is_one_line_and_exit_2() -> None:
    r = subprocess.run(
        [sys.executable, "-m", "groundstation", "bench", "--only", "fuzz", "--fuzz-surfaces", "x"],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 2
    assert r.stderr.strip().count("\n") == 0 and "--fuzz-surfaces 'x'" in r.stderr
    assert "mocap" in r.stderr and "Traceback" not in r.stderr


CLI_CASES = {
    "hour-long duration": CIRCLE.replace("[mission]", "[mission]\nduration_s = 123456789", 1),
    "deep nesting": CIRCLE.replace("laps = 2.0", "laps = " + "[" * 50_000 + "]" * 50_000),
    "integer beyond float": CIRCLE.replace("laps = 2.0", f"laps = {10**400}"),
    "period too short": CIRCLE.replace("speed_mps = 0.5", "period_s = 0.5"),
}


@pytest.fixture(scope="module")
def cli_runs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, tuple[Path, Any]]:
    d = tmp_path_factory.mktemp("fuzz_cli")
    procs = {}
    for i, (case, text) in enumerate(CLI_CASES.items()):
        path = d / f"bad{i}.toml"
        path.write_text(text, encoding="utf-8")
        args = [sys.executable, "-m", "groundstation", "sim", str(path), "--log", str(d / "x.mcap")]
        procs[case] = (
            path,
            subprocess.Popen(
                args, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
            ),
        )
    out = {}
    for case, (path, proc) in procs.items():
        stdout, stderr = proc.communicate(timeout=60)
        out[case] = (path, subprocess.CompletedProcess(proc.args, proc.returncode, stdout, stderr))
    assert not (d / "x.mcap").exists()
    return out


@pytest.mark.parametrize("case", list(CLI_CASES))
def test_a_bad_file_through_the_cli_is_one_line_and_exit_2(
    cli_runs: dict[str, tuple[Path, Any]], case: str
) -> None:
    path, res = cli_runs[case]
    assert res.returncode == 2
    assert "Traceback" not in res.stderr
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and str(path) in lines[0], res.stderr
    assert res.stdout == ""
