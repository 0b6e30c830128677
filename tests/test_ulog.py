"""PX4 ULog import: topics as arrays, clocks aligned with the ground-station log, NED -> ENU.

The ULog files are written here, byte by byte, after the ULog format (header, flag bits,
formats, subscriptions, data), so the test needs no file from outside.
"""

from __future__ import annotations

import math
import struct
from pathlib import Path

import numpy as np
import pytest

from groundstation.analysis.arrays import load_log
from groundstation.analysis.ulog import (
    align_ulog,
    load_ulog,
    onboard_arrays,
    px4_attitude_enu,
    px4_position_enu,
)
from groundstation.config.mission_loader import parse_mission
from groundstation.core.params import PAPER_VEHICLE
from groundstation.edges.mavlink.frames import q_enu_flu_to_ned_frd
from groundstation.edges.mcap_log import LogWriter, stamp
from groundstation.edges.run_metadata import build_metadata
from groundstation.errors import LogError

OFFSET_S = 123.456
"""t_gs = t_boot + OFFSET_S."""


def motion(t: float) -> tuple[np.ndarray, float, float]:
    """Position (ENU), vertical velocity and yaw of a non-periodic flight."""
    z = (
        1.0
        + 0.3 * math.sin(0.7 * t)
        + 0.15 * math.sin(1.9 * t + 0.4)
        + 0.05 * math.sin(0.05 * t * t)
    )
    vz = (
        0.21 * math.cos(0.7 * t)
        + 0.285 * math.cos(1.9 * t + 0.4)
        + 0.005 * t * math.cos(0.05 * t * t)
    )
    p = np.array([0.4 * math.sin(0.3 * t), 0.2 * math.cos(0.5 * t), z])
    return p, vz, 0.5 * math.sin(0.2 * t)


def _msg(kind: bytes, payload: bytes) -> bytes:
    return struct.pack("<HB", len(payload), kind[0]) + payload


def write_ulog(path: Path, t_boot: np.ndarray) -> None:
    out = bytearray(b"ULog\x01\x12\x35" + bytes([1]) + struct.pack("<Q", 0))
    out += _msg(b"B", bytes(16) + struct.pack("<3Q", 0, 0, 0))
    out += _msg(
        b"F",
        b"vehicle_local_position:uint64_t timestamp;float x;float y;float z;float vx;float vy;float vz;",
    )
    out += _msg(b"F", b"vehicle_attitude:uint64_t timestamp;float[4] q;")
    out += _msg(b"A", struct.pack("<BH", 0, 0) + b"vehicle_local_position")
    out += _msg(b"A", struct.pack("<BH", 0, 1) + b"vehicle_attitude")
    for tb in t_boot:
        t = float(tb) + OFFSET_S
        p, vz, yaw = motion(t)
        us = round(float(tb) * 1e6)
        ned = (p[1], p[0], -p[2])
        out += _msg(b"D", struct.pack("<HQ6f", 0, us, *ned, 0.0, 0.0, -vz))
        q_enu = (math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2))
        out += _msg(b"D", struct.pack("<HQ4f", 1, us, *q_enu_flu_to_ned_frd(q_enu)))
    path.write_bytes(bytes(out))


def write_gs_log(path: Path, telemetry: bool, seed: int = 0) -> None:
    rng = np.random.default_rng(seed)
    mission = parse_mission(
        """
[mission]
name = "hover"
kind = "fan"
duration_s = 20.0
[geofence]
min_m = [-2.0, -2.0, 0.0]
max_m = [2.0, 2.0, 2.5]
[fan]
hover_m = [0.0, 0.0, 1.0]
""",
        "test",
    )
    meta = build_metadata(
        driver="live",
        mission=mission,
        params=PAPER_VEHICLE,
        controller="lqr",
        controller_config=None,
        controllers_text="",
        seed=None,
        attitude="px4",
    )
    with LogWriter(path, meta) as w:
        for k in range(130 * 120, 150 * 120):
            t = k / 120.0
            p, _, yaw = motion(t)
            w.write(
                "/mocap/quad/pose",
                t,
                {
                    "timestamp": stamp(t),
                    "frame_id": "world",
                    "pose": {
                        "position": {"x": p[0], "y": p[1], "z": p[2]},
                        "orientation": {
                            "x": 0.0,
                            "y": 0.0,
                            "z": math.sin(yaw / 2),
                            "w": math.cos(yaw / 2),
                        },
                    },
                    "t_s": t,
                    "arrival_t_s": t,
                },
            )
            if telemetry and k % 6 == 0:
                arrival = t + 0.002 + rng.exponential(0.004)
                w.write(
                    "/vehicle/telemetry",
                    arrival,
                    {
                        "t_s": arrival,
                        "name": "ATTITUDE_QUATERNION",
                        "time_boot_s": t - OFFSET_S,
                        "q_world_body": [math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)],
                    },
                )


@pytest.fixture(scope="module")
def ulog_path(tmp_path_factory: pytest.TempPathFactory) -> Path:
    p = tmp_path_factory.mktemp("ulog") / "flight.ulg"
    write_ulog(p, np.arange(0.0, 40.0, 0.02))  # 50 Hz over 40 s of boot time (covers the log)
    return p


def test_topics_load_as_arrays(ulog_path: Path) -> None:
    u = load_ulog(ulog_path)
    assert set(u) == {"vehicle_local_position", "vehicle_attitude"}
    lp = u["vehicle_local_position"]
    assert lp.t_boot_s.shape == (2000,) and lp.t_boot_s[1] == pytest.approx(0.02)
    assert set(lp.fields) == {"x", "y", "z", "vx", "vy", "vz"}


def test_clock_alignment_from_telemetry(ulog_path: Path, tmp_path: Path) -> None:
    gs = tmp_path / "gs.mcap"
    write_gs_log(gs, telemetry=True)
    a = align_ulog(load_ulog(ulog_path), load_log(gs))
    assert a.method.startswith("telemetry")
    assert abs(a.offset_s - OFFSET_S) < 0.003  # within the smallest link latency


def test_clock_alignment_from_motion(ulog_path: Path, tmp_path: Path) -> None:
    gs = tmp_path / "gs.mcap"
    write_gs_log(gs, telemetry=False)
    a = align_ulog(load_ulog(ulog_path), load_log(gs))
    assert a.method.startswith("motion")
    assert abs(a.offset_s - OFFSET_S) <= a.spread_s + 1e-9


def test_onboard_signals_overlay_ours(ulog_path: Path, tmp_path: Path) -> None:
    gs = tmp_path / "gs.mcap"
    write_gs_log(gs, telemetry=True)
    log, u = load_log(gs), load_ulog(ulog_path)
    a = align_ulog(u, log)
    t, _ = onboard_arrays(u["vehicle_local_position"], a)
    p_px4, v_px4 = px4_position_enu(u["vehicle_local_position"])
    pose = log["/mocap/quad/pose"]
    inside = (t > pose.t_s[0]) & (t < pose.t_s[-1])
    ours = np.column_stack(
        [np.interp(t[inside], pose.t_s, pose["p_world_m"][:, i]) for i in range(3)]
    )
    assert np.max(np.abs(ours - p_px4[inside])) < 0.01
    assert np.allclose(v_px4[:, :2], 0.0)
    q = px4_attitude_enu(u["vehicle_attitude"])
    t_att, _ = onboard_arrays(u["vehicle_attitude"], a)
    yaw = 2 * np.arctan2(q[:, 3], q[:, 0])
    want = np.array([motion(float(x))[2] for x in t_att])
    # Within what the clock offset error (a few ms) makes of a yaw rate <= 0.1 rad/s.
    assert np.max(np.abs(np.angle(np.exp(1j * (yaw - want))))) < 1e-3


def test_not_a_ulog_is_one_clear_error(tmp_path: Path) -> None:
    bad = tmp_path / "bad.ulg"
    bad.write_bytes(b"not a ulog at all, just text\n" * 4)
    with pytest.raises(LogError, match=r"bad\.ulg"):
        load_ulog(bad)
