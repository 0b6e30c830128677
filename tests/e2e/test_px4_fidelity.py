"""The live service against a mock that answers as PX4 v1.15 does (``groundstation fly`` and
``groundstation mock`` as subprocesses, one flight):

- a cold boot with a nonzero EKF2 alignment: the flight arms once the mock's vision fusion is
  aligned and not before, saying what it waits for once per change, never once per tick;
- the landing never sends a forced disarm (the mock, like PX4, denies a normal one until its
  land detector fires): checked on the COMMAND_LONGs the service sent and on the mock's side;
- every ODOMETRY carries a finite velocity and covariances;
- PX4's messages outside the dialect (ids 8, 380, 411) are named by id once each and are not
  bad input.
"""

from __future__ import annotations

import math
import time
from typing import TYPE_CHECKING

import pytest

from groundstation.edges.mavlink.wire import ARM_DISARM_FORCE_MAGIC, MavCmd

if TYPE_CHECKING:
    from conftest import Lab

pytestmark = [pytest.mark.e2e, pytest.mark.timeout(150)]

FUSION_DELAY_S = 5.0
EV_ALIGNMENT_S = 1.0


def test_cold_boot_landing_vision_and_dialect_as_against_px4(lab: Lab) -> None:
    lab.start_mock(
        "--ekf2-fusion-delay", f"{FUSION_DELAY_S:g}", "--ev-alignment", f"{EV_ALIGNMENT_S:g}"
    )
    # The mock's clock starts at its boot; both processes read CLOCK_MONOTONIC.
    boot_s = time.monotonic() - lab.status()["t_s"]
    flight = lab.fly(lab.mission("hover"), "lqr")
    code = flight.wait(120.0)
    assert code == 0, flight.proc.stderr()[-3000:]
    status = lab.wait_landed_disarmed(10.0)

    log = flight.log()
    assert log.complete
    ev = flight.events()

    # Armed once aligned, not before; the wait said once per condition.
    armed = [t for t, k, _ in ev if k == "state:armed"]
    assert len(armed) == 1
    assert armed[0] - boot_s >= FUSION_DELAY_S + EV_ALIGNMENT_S - 0.1
    waits = [m for _, k, m in ev if k == "preflight_wait"]
    assert 1 <= len(waits) <= 8, waits
    assert len(set(waits)) == len(waits)
    assert all(m.startswith("waiting to arm: ") and "s so far)" in m for m in waits)

    # Landing: no forced disarm ever sent, and the vehicle ended disarmed on the ground.
    tel = log.topic("/vehicle/telemetry")
    arm_cmds = [
        m["fields"]
        for m in tel
        if m["direction"] == "out"
        and m["name"] == "COMMAND_LONG"
        and int(m["fields"]["command"]) == MavCmd.COMPONENT_ARM_DISARM
    ]
    assert arm_cmds, "no arm command sent"
    assert all(round(f["param2"]) != ARM_DISARM_FORCE_MAGIC for f in arm_cmds)
    assert not any("forced" in text for _, text in status["events"])
    assert not status["armed"]
    denied = [
        m
        for m in tel
        if m["direction"] == "in"
        and m["name"] == "STATUSTEXT"
        and "not landed" in str(m["fields"].get("text", ""))
    ]
    assert denied == [], "a disarm was asked for before PX4's land detector fired"

    # External vision: finite velocity and covariances in every ODOMETRY sent.
    odo = [m["fields"] for m in tel if m["direction"] == "out" and m["name"] == "ODOMETRY"]
    assert len(odo) > 100
    for f in odo:
        assert all(math.isfinite(f[k]) for k in ("vx", "vy", "vz"))
        assert math.isfinite(f["pose_covariance"][0])
        assert math.isfinite(f["velocity_covariance"][0])

    # PX4's messages outside the dialect: named once each, counted, not bad input.
    named = sorted(m for _, k, m in ev if k == "undecoded_message")
    assert [m.split(" id ")[1].split(",")[0] for m in named] == ["380", "411", "8"]
    counters = [m["fields"] for m in tel if m["name"] == "LINK_COUNTERS"][-1]
    assert set(counters["undecoded_ids"]) == {"8", "380", "411"}
    assert counters["unknown_messages"] == 0
    assert not any("unknown_messages" in m for _, k, m in ev if k == "bad_input")
