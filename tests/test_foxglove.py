"""Foxglove-ready logs: our messages against Foxglove's published schema definitions, and the
files' structure through the mcap library (reader, summary, indexes, CRCs)."""

from __future__ import annotations

import decimal
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from groundstation.analysis import foxglove as fx
from groundstation.analysis.arrays import load_log
from groundstation.config.mission_loader import parse_mission
from groundstation.core import foxglove_views as fv
from groundstation.core.controllers.suite import ControllersConfig
from groundstation.core.params import PAPER_VEHICLE
from groundstation.edges.mcap_log import (
    CHANNEL_SCHEMAS,
    SCHEMAS,
    LogWriter,
    read_log,
    schema_for_topic,
)
from groundstation.sim.fast_sim import SimSetup, run_sim

MISSIONS = Path(__file__).resolve().parents[1] / "missions"
HALF_M = 0.12


@pytest.fixture(scope="module")
def tube_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A short sim log with a tube and a nominal path on every tick (as Tube-MPC logs them)."""
    d = tmp_path_factory.mktemp("fx")
    text = (MISSIONS / "fan.toml").read_text().replace("duration_s = 30.0", "duration_s = 3.0")
    mission = parse_mission(text, "fan (short)")
    plain = d / "plain.mcap"
    run_sim(SimSetup(mission, "lqr", 1, PAPER_VEHICLE, ControllersConfig()), plain)
    raw = read_log(plain)
    out = d / "tube.mcap"
    with LogWriter(out, raw.metadata) as w:
        for t, topic, m in raw.merged():
            w.write(topic, t, m)
            if topic == "/estimate":
                t = m["t_s"]  # a tick's messages carry the tick's time, as the sim writes them
                p = np.array(m["p_world_m"])
                nominal = p + np.outer(np.arange(11), [0.01, 0.0, 0.0])
                w.write(
                    "/control/nominal",
                    t,
                    {"t_s": t, "p_world_m": nominal.tolist(), "v_world_mps": []},
                )
                w.write(
                    "/control/tube",
                    t,
                    {
                        "t_s": t,
                        "halfwidth_m": [HALF_M, HALF_M, HALF_M],
                        "center_world_m": nominal[0].tolist(),
                    },
                )
    return out


@pytest.mark.parametrize("name", fx.WELL_KNOWN)
def test_embedded_schemas_match_foxglove(name: str) -> None:
    assert fx.check_embedded_schema(name) == []


def test_embedded_schema_check_can_fail() -> None:
    bad = {
        "type": "object",
        "properties": {
            "transforms": {"type": "object"},
            "frame": {"type": "string"},
        },
    }
    problems = fx.check_embedded_schema("foxglove.FrameTransforms", bad)
    assert any("repeated" in p for p in problems) and any("frame" in p for p in problems)
    wrong_type = {"type": "object", "properties": {"frame_id": {"type": "number"}}}
    assert fx.check_embedded_schema("foxglove.PoseInFrame", wrong_type)


def test_channels_for_foxglove_are_registered() -> None:
    assert schema_for_topic("/tf") == "foxglove.FrameTransforms"
    assert schema_for_topic("/scene") == "foxglove.SceneUpdate"
    assert schema_for_topic("/scene/reference") == "foxglove.SceneUpdate"
    assert CHANNEL_SCHEMAS["/control/error"] in SCHEMAS


def test_builders_give_complete_valid_messages() -> None:
    mission = parse_mission((MISSIONS / "circle.toml").read_text(), "circle")
    tf = fv.frame_transforms(1.5, [0.1, 0.2, 1.0], [1.0, 0.0, 0.0, 0.0], "quad")
    assert fx.validate("foxglove.FrameTransforms", tf, complete=True) == []
    assert tf["transforms"][0]["rotation"] == {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}
    nominal: Any = [[0, 0, 1], [0.1, 0, 1]]
    scene = fv.control_scene(
        2.0,
        nominal_p_world_m=nominal,
        tube_center_world_m=[0, 0, 1],
        tube_halfwidth_m=[0.1, 0.2, 0.3],
    )
    assert fx.validate("foxglove.SceneUpdate", scene, complete=True) == []
    size = scene["entities"][0]["cubes"][0]["size"]
    assert (size["x"], size["y"], size["z"]) == pytest.approx((0.2, 0.4, 0.6))
    ref = fv.reference_scene(0.0, mission)
    assert fx.validate("foxglove.SceneUpdate", ref, complete=True) == []
    pts = ref["entities"][0]["lines"][0]["points"]
    radius = [np.hypot(p["x"], p["y"]) for p in pts]
    assert np.allclose(radius, 1.0)  # the circle mission's reference, r = 1 m
    fence = ref["entities"][1]["lines"][0]
    assert fence["type"] == fv.LINE_LIST and len(fence["points"]) == 24  # 12 box edges


def test_validation_rejects_what_foxglove_would_not_read() -> None:
    scene = fv.control_scene(0.0, tube_center_world_m=[0, 0, 1], tube_halfwidth_m=[0.1, 0.1, 0.1])
    scene["entities"][0]["lifetime"] = {"sec": 0, "nsec": 2_000_000_000}
    scene["entities"][0]["cubes"][0]["color"]["r"] = "red"
    scene["entities"][0]["shape"] = "box"
    line = fv.line_primitive([[0, 0, 0], [1, 1, 1]], (1, 1, 1, 1))
    line["type"] = 7
    scene["entities"][0]["lines"] = [line]
    problems = fx.validate("foxglove.SceneUpdate", scene)
    assert len(problems) == 4
    assert any("lifetime" in p for p in problems) and any("color.r" in p for p in problems)
    assert any("shape" in p for p in problems) and any("lines[0].type" in p for p in problems)
    assert fx.validate("foxglove.Log", {"level": 2, "message": "x", "t_s": 0.0, "kind": "k"}) == []


def test_json_schema_is_derived_from_the_definitions() -> None:
    s = fx.json_schema("foxglove.SceneUpdate")
    entity = s["$defs"]["foxglove.SceneEntity"]["properties"]
    assert set(entity) == {f.name for f in fx.descriptor("foxglove.SceneEntity").fields}
    assert entity["lines"]["items"] == {"$ref": "#/$defs/foxglove.LinePrimitive"}
    line_type = s["$defs"]["foxglove.LinePrimitive"]["properties"]["type"]
    assert line_type == {"type": "integer", "enum": [0, 1, 2]}


def test_exported_log_is_foxglove_ready_and_structurally_valid(
    tube_log: Path, tmp_path: Path
) -> None:
    out = fx.export_foxglove(tube_log, tmp_path / "fox.mcap")
    check = fx.check_mcap(out)
    assert check.problems == ()
    assert check.channels["/tf"] == "foxglove.FrameTransforms"
    assert check.channels["/scene"] == "foxglove.SceneUpdate"
    assert check.channels["/scene/reference"] == "foxglove.SceneUpdate"
    assert check.channels["/mocap/quad/pose"] == "foxglove.PoseInFrame"
    assert check.channels["/events"] == "foxglove.Log"
    assert check.chunks > 1
    src, dst = load_log(tube_log), load_log(out)
    regenerated = {"/tf", "/scene", "/scene/reference", "/control/error"}
    for topic in src:
        if topic not in regenerated:
            assert len(dst[topic]) == len(src[topic])
    assert len(dst["/tf"]) == len(src["/mocap/quad/pose"])
    assert len(dst["/scene"]) == len(src["/control/tube"])
    errors = dst["/control/error"]
    est_p = src["/estimate"]["p_world_m"]
    ref_p = src["/reference"]["p_world_m"]
    assert np.allclose(errors["e_world_m"], est_p - ref_p)
    tube = dst.raw.topic("/scene")[10]["entities"][0]
    assert tube["id"] == "tube" and tube["cubes"][0]["size"]["x"] == pytest.approx(2 * HALF_M)
    # The reference scene is refreshed at 1 Hz over the 3.5 s of log.
    assert 3 <= len(dst["/scene/reference"]) <= 5


def test_sim_log_passes_structural_validation(tube_log: Path) -> None:
    assert fx.check_mcap(tube_log).problems == ()


def test_structural_validation_finds_damage(tube_log: Path, tmp_path: Path) -> None:
    data = bytearray(tube_log.read_bytes())
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(bytes(data[: len(data) // 2]))
    assert "no summary" in fx.check_mcap(cut).problems[0]
    # Flip one byte inside a message payload: the chunk CRC no longer matches.
    i = data.index(b'"frame_id":"world"', 5000)
    data[i + 14] ^= 0x01
    bad = tmp_path / "flipped.mcap"
    bad.write_bytes(bytes(data))
    assert any("crc" in p.lower() for p in fx.check_mcap(bad).problems)


@settings(max_examples=200, deadline=None)
@given(
    st.lists(st.floats(-1e3, 1e3, allow_nan=False), min_size=3, max_size=3),
    st.lists(st.floats(-1e3, 1e3, allow_nan=False), min_size=3, max_size=3),
)
def test_tracking_error_is_the_difference_and_its_norm(p: list[float], r: list[float]) -> None:
    """The plain-float form gives e = p - p_ref and |e|, from arrays (the sim) or lists (a log's
    messages), against the definition: the difference is exactly rounded on every CPU (IEEE
    754), and |e| is within 1 ulp of sqrt(sum e_i^2) computed exactly in decimal."""
    e = [a - b for a, b in zip(p, r, strict=True)]
    with decimal.localcontext() as ctx:
        ctx.prec = 1000  # the sum of three squared doubles, exactly
        exact = float(sum(decimal.Decimal(c) ** 2 for c in e).sqrt())
    for args in ((np.asarray(p), np.asarray(r)), (p, r)):
        m = fv.tracking_error(1.5, 1.0, *args)
        assert m["e_world_m"] == e  # IEEE subtraction: one correctly rounded result
        assert abs(m["e_norm_m"] - exact) <= math.ulp(exact)
        assert (m["t_s"], m["mission_t_s"]) == (1.5, 1.0)
    assert all(type(c) is float for c in m["e_world_m"])
