"""Logs as numpy arrays: fields, derived pose arrays, ragged lists, and a log cut anywhere."""

from __future__ import annotations

import functools
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from groundstation.analysis.arrays import load_log
from groundstation.config.mission_loader import parse_mission
from groundstation.core.controllers.suite import ControllersConfig
from groundstation.core.params import PAPER_VEHICLE
from groundstation.edges.mcap_log import LogWriter, read_log
from groundstation.edges.run_metadata import build_metadata
from groundstation.errors import LogError
from groundstation.sim.fast_sim import SimSetup, run_sim

MISSIONS = Path(__file__).resolve().parents[1] / "missions"


@functools.cache
def sim_log_bytes() -> bytes:
    import tempfile

    text = (MISSIONS / "takeoff.toml").read_text().replace("duration_s = 12.0", "duration_s = 2.0")
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "t.mcap"
        run_sim(
            SimSetup(parse_mission(text, "takeoff"), "lqr", 1, PAPER_VEHICLE, ControllersConfig()),
            p,
        )
        return p.read_bytes()


@settings(max_examples=30, deadline=None)
@given(st.floats(0.0, 1.0))
@example(1.0)  # cut inside the closing magic: unclosed, not damaged
def test_a_cut_log_gives_the_first_rows_of_every_field(
    tmp_path_factory: pytest.TempPathFactory, frac: float
) -> None:
    data = sim_log_bytes()
    d = tmp_path_factory.mktemp("cut")
    (d / "full.mcap").write_bytes(data)
    full = load_log(d / "full.mcap")
    p = d / "cut.mcap"
    p.write_bytes(data[: min(len(data) - 1, max(8, int(len(data) * frac)))])  # always cut
    try:
        cut = load_log(p)
    except LogError as exc:
        assert "run" in str(exc)  # cut before the run metadata was written
        return
    assert not cut.complete and cut.damage is None
    for topic in cut:
        n = len(cut[topic])
        assert 0 < n <= len(full[topic])
        assert np.array_equal(cut[topic].log_t_s, full[topic].log_t_s[:n])
        for name in cut[topic].names:
            a, b = cut[topic][name], full[topic][name][:n]
            if a.dtype == object:
                assert [np.asarray(x).tolist() for x in a] == [np.asarray(x).tolist() for x in b]
            else:
                assert np.array_equal(a, b, equal_nan=a.dtype.kind == "f"), (topic, name)


def test_channel_arrays(tmp_path: Path) -> None:
    p = tmp_path / "t.mcap"
    p.write_bytes(sim_log_bytes())
    log = load_log(p)
    raw = read_log(p)
    est = log["/estimate"]
    assert est["p_world_m"].shape == (len(raw.topic("/estimate")), 3)
    assert np.array_equal(
        est["p_world_m"], np.array([m["p_world_m"] for m in raw.topic("/estimate")])
    )
    assert np.array_equal(est.t_s, [m["t_s"] for m in raw.topic("/estimate")])
    pose = log["/mocap/quad/pose"]
    first = raw.topic("/mocap/quad/pose")[0]["pose"]
    assert tuple(pose["p_world_m"][0]) == tuple(first["position"][k] for k in "xyz")
    assert tuple(pose["q_world_body"][0]) == tuple(first["orientation"][k] for k in "wxyz")
    assert pose["pose.position.x"][0] == first["position"]["x"]
    diag = log["/control/diagnostics"]
    assert np.all(np.isnan(diag["solve_time_s"]))  # null for LQR -> NaN
    assert diag["status"][0] == "ok"
    assert log["/events"]["kind"].tolist() == ["sim_start", "trial_start", "trial_end"]
    with pytest.raises(KeyError, match="no field"):
        est["nope"]
    with pytest.raises(KeyError, match="no channel"):
        log["/nope"]


def test_ragged_and_object_lists(tmp_path: Path) -> None:
    mission = parse_mission((MISSIONS / "fan.toml").read_text(), "fan")
    meta = build_metadata(
        driver="sim",
        mission=mission,
        params=PAPER_VEHICLE,
        controller="lqr",
        controller_config=None,
        controllers_text="",
        seed=1,
        attitude="px4",
    )
    p = tmp_path / "r.mcap"
    with LogWriter(p, meta) as w:
        w.write("/control/nominal", 0.0, {"t_s": 0.0, "p_world_m": [[0, 0, 1]], "v_world_mps": []})
        w.write(
            "/control/nominal",
            0.1,
            {"t_s": 0.1, "p_world_m": [[0, 0, 1], [0, 0, 2]], "v_world_mps": []},
        )
        w.write("/tf", 0.1, {"transforms": [{"parent_frame_id": "world"}], "t_s": 0.1})
        w.write(
            "/control/tube",
            0.2,
            {"t_s": 0.2, "halfwidth_m": [0.1, 0.1, float("nan")], "center_world_m": [0, 0, 1]},
        )
    log = load_log(p)
    nom = log["/control/nominal"]["p_world_m"]
    assert nom.dtype == object and nom[1].shape == (2, 3)
    assert log["/tf"]["transforms"][0][0]["parent_frame_id"] == "world"
    assert math.isnan(log["/control/tube"]["halfwidth_m"][0, 2])


def test_not_an_mcap_file(tmp_path: Path) -> None:
    p = tmp_path / "x.mcap"
    p.write_text("hello")
    with pytest.raises(LogError, match="not an MCAP file"):
        load_log(p)
    with pytest.raises(LogError, match="cannot read"):
        load_log(tmp_path / "missing.mcap")
