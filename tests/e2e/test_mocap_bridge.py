"""``groundstation mocap bridge --system mock`` feeds ``fly``: libmotioncapture's own mock source
-> the bridge -> zenoh -> fly's mocap gate -> vision to the mock PX4, which fuses it and arms.

The mock vehicle runs with ``--no-mocap``: every pose fly sees comes from the bridge. The
calibration is Y-up (Motive's default), so the world pose fly logs is the bridge's mocap-frame
pose converted by mocap.toml's ``[frame]``, and the mock vehicle starts where that pose says.

What is achieved, and why not more: libmotioncapture's mock serves *static* rigid bodies, so the
vehicle can be seen on the ground and armed on them, not flown (once it lifts off, the static
pose would contradict it). The test therefore ends at the arming: fly's gate accepted the stream
(rate, freshness, ordering), fly forwarded it to PX4 as vision, and PX4's EKF2 fused it for its
alignment and armed. Flights on a moving stream are the other e2e tests' (the mock's publisher,
the same zenoh adapter the bridge publishes with).
"""

from __future__ import annotations

import json
import math
import os
import re
from typing import TYPE_CHECKING

import numpy as np
import pytest

from groundstation.config.mocap_config import load_mocap_config
from groundstation.edges.mcap_log import read_log
from groundstation.edges.realtime import realtime_permitted, set_policy_all_threads

if TYPE_CHECKING:
    from conftest import Lab

pytestmark = [pytest.mark.e2e, pytest.mark.timeout(150)]

P_MOCAP_M = (0.3, 0.0, -0.2)
"""The rigid body in Motive's Y-up frame: world ENU (x, -z, y) = (0.3, 0.2, 0.0), on the floor."""
P_WORLD_M = (0.3, 0.2, 0.0)
BRIDGE_HZ = 250
"""libmotioncapture's mock sleeps 1/frequency per frame (no catch-up): asked for 250 Hz it
delivers 110-200 Hz on a loaded host, above the gate's 96 Hz minimum for flight."""


def test_fly_accepts_the_bridges_poses_and_px4_arms_on_them(lab: Lab) -> None:
    mocap = lab.cal_dir / "mocap.toml"
    mocap.write_text(re.sub(r'^up_axis = "z"', 'up_axis = "y"', mocap.read_text(), flags=re.M))
    config = load_mocap_config(mocap)
    body = config.bodies[0]
    lab.start_mock("--no-mocap", "--start", ",".join(map(str, P_WORLD_M)))
    pose = ",".join(map(str, (*P_MOCAP_M, 1.0, 0.0, 0.0, 0.0)))
    bridge = lab._spawn("bridge", [
        "mocap", "bridge", "--system", "mock", "--calibration", str(lab.cal_dir),
        "--option", f"rigid_bodies={body}({pose})", "--option", f"frequency={BRIDGE_HZ}",
        "--status-interval", "1", "--json",
    ])  # fmt: skip
    lab.wait_until("the bridge to start", lambda: "mocap bridge: mock" in bridge.stderr(), 30.0)
    if realtime_permitted():
        set_policy_all_threads(os.SCHED_FIFO, 10, bridge.popen.pid)  # as the mock and fly are
    flight = lab.fly(lab.mission("takeoff"), "lqr")

    armed = lab.wait_until("PX4 to arm on the bridge's poses",
                           lambda: (s := lab.status())["armed"] and s, 90.0, every_s=0.1)  # fmt: skip
    assert armed["ev_fused"], armed
    flight.proc.stop()
    bridge.stop()
    assert bridge.popen.returncode == 0, bridge.stderr()[-2000:]
    out = bridge.stdout()
    totals = json.loads(out[out.index("{") :])

    poses = read_log(flight.log_path).topic(f"/mocap/{body}/pose")
    assert len(poses) >= 200, len(poses)  # several seconds of preflight at >= 96 Hz
    assert totals["published"][body] >= len(poses)
    assert totals["missing"] == {} and totals["invalid"] == {}, totals
    seqs = [p["seq"] for p in poses]
    assert seqs == sorted(seqs) and len(set(seqs)) == len(seqs)
    last = poses[-1]["pose"]
    p = np.array([last["position"][k] for k in "xyz"])
    q = np.array([last["orientation"][k] for k in "wxyz"])
    # float32 in libmotioncapture: 1e-6 is its rounding.
    np.testing.assert_allclose(p, P_WORLD_M, atol=1e-6)
    assert abs(abs(q[0]) - 1.0) < 1e-6, q  # level, nose along world +x
    assert all(math.isfinite(x["latency_s"]) and x["latency_s"] < config.gate.max_staleness_s
               for x in poses)  # fmt: skip
    assert "rejected" not in flight.proc.stderr(), flight.proc.stderr()[-3000:]
