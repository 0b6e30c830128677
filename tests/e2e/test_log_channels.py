"""A ``groundstation fly`` log against the mock has the channels and schemas of a fast-sim log of
the same mission and controller: one tick record for every driver.

The differences that belong to the drivers: the sim knows the vehicle's truth
(``/vehicle/true_state``), the live side logs what went over MAVLink (``/vehicle/telemetry``).
Read with the ``mcap`` library's reader (schema names and JSON schema text per channel).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING, Any

import pytest
from mcap.reader import make_reader

from groundstation.config.calibration_dir import load_calibration
from groundstation.config.mission_loader import load_mission
from groundstation.config.mocap_config import load_mocap_config
from groundstation.sim.fast_sim import MocapSimConfig, SimSetup, run_sim

if TYPE_CHECKING:
    from conftest import Lab

pytestmark = [pytest.mark.e2e, pytest.mark.timeout(150)]

CONTROLLER = "tube-mpc"
"""Its nominal plan, tube and extra diagnostics exercise every per-tick channel."""

FOXGLOVE = {"/tf", "/scene", "/scene/reference", "/control/error"}


def channels(path: Path) -> dict[str, tuple[str, str]]:
    """topic -> (schema name, schema text) of every channel of the log at ``path``."""
    with path.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None, path
    return {
        ch.topic: (summary.schemas[ch.schema_id].name, summary.schemas[ch.schema_id].data.decode())
        for ch in summary.channels.values()
    }


def first_message(path: Path, topic: str) -> dict[str, Any]:
    with path.open("rb") as f:
        for _schema, _channel, message in make_reader(f).iter_messages(topics=[topic]):
            return dict(json.loads(message.data))
    raise AssertionError(f"{path}: no message on {topic}")


def test_a_mock_flights_log_has_the_channels_and_schemas_of_a_sim_log(lab: Lab) -> None:
    lab.start_mock()
    mission = lab.mission("takeoff")
    flight = lab.fly(mission, CONTROLLER)
    code = flight.wait(110.0)
    assert code == 0, f"exit {code}\n" + flight.proc.stderr()[-3000:]

    cal = load_calibration(str(lab.cal_dir))
    # The same rigid body as the lab's mocap (the sim's own default name is another).
    body = load_mocap_config(lab.cal_dir / "mocap.toml").bodies[0]
    sim_log = lab.work / "sim-takeoff.mcap"
    run_sim(
        SimSetup(
            mission=load_mission(mission),
            controller=CONTROLLER,
            seed=0,
            params=cal.params,
            controllers=cal.controllers,
            mocap=MocapSimConfig(body=body),
        ),
        sim_log,
    )
    live, sim = channels(flight.log_path), channels(sim_log)
    assert set(live) >= FOXGLOVE, sorted(set(live))
    expected = {t: v for t, v in sim.items() if t != "/vehicle/true_state"}
    assert "/vehicle/telemetry" not in expected
    assert set(live) == set(expected) | {"/vehicle/telemetry"}
    for topic, (name, text) in expected.items():
        assert live[topic] == (name, text), topic

    # The controller's extra diagnostics reach the live log; the live side adds its timing.
    live_diag = first_message(flight.log_path, "/control/diagnostics")
    sim_diag = first_message(sim_log, "/control/diagnostics")
    assert set(sim_diag) <= set(live_diag), sorted(set(sim_diag) - set(live_diag))
    assert (
        set(sim_diag)
        - {"t_s", "controller", "status", "cost", "iterations"}
        - {
            "solve_time_s",
            "fallback_count",
            "step_latency_s",
        }
    ), "the sim logs no extra diagnostics: nothing is compared"
    assert {"tick_trigger", "sent_t_s", "pose_seq"} <= set(live_diag)
