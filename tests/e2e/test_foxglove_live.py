"""``fly --foxglove``: a Foxglove WebSocket client watches a mock flight live.

The client (tests/foxglove_client.py) speaks what the Foxglove app speaks: the server's
``advertise`` lists the channels, the client subscribes, message data frames come back. It
receives ``/tf`` and ``/scene`` while the vehicle flies, decoded to the schemas' fields, and each
message it got is one the log has (the same channels as the log, no second copy). A port in
use is one line and exit 2 before anything arms.
"""

from __future__ import annotations

import re
import socket
from typing import TYPE_CHECKING

import pytest
from foxglove_client import FoxgloveClient
from websockets.exceptions import ConnectionClosed

from groundstation.config.mocap_config import load_mocap_config
from groundstation.edges.mcap_log import schema_for_topic
from groundstation.edges.ports import free_port

if TYPE_CHECKING:
    from conftest import Lab

pytestmark = [pytest.mark.e2e, pytest.mark.timeout(150)]

CONTROLLER = "tube-mpc"
"""Its nominal plan and tube are what ``/scene`` draws (a controller without one has no
``/scene``)."""

COM_OF_LOSS_T_S = 1.0
"""The mock's (and the lab's) offboard-loss timeout."""

WANT = 10
"""Messages per channel the client must receive while the vehicle flies (the views are logged
at 10 Hz, so about a second of flight)."""


def test_a_websocket_client_receives_tf_and_scene_during_a_mock_flight(lab: Lab) -> None:
    lab.start_mock()
    port = free_port(socket.SOCK_STREAM)
    flight = lab.fly(lab.mission("takeoff"), CONTROLLER, "--foxglove", str(port))
    flight.wait_for(rf"Foxglove live view at ws://127\.0\.0\.1:{port}\b", 60.0)
    body = load_mocap_config(lab.cal_dir / "mocap.toml").bodies[0]

    url = f"ws://127.0.0.1:{port}"
    # A second viewer subscribes to everything and never reads (its socket buffer small): it
    # may lose messages, it must not slow the flight or hold fly's exit.
    stalled = FoxgloveClient(url, max_queue=1, rcvbuf_bytes=4096)
    with FoxgloveClient(url) as client:
        # /tf and /scene are created with the first pipeline tick (take-off), after arming.
        client.subscribe(["/tf", "/scene"], timeout_s=90.0)
        stalled.subscribe(sorted(client.got.channels))
        client.wait_for(
            f"{WANT} messages on /tf and /scene",
            lambda: client.count("/tf") >= WANT and client.count("/scene") >= WANT,
            30.0,
        )
        armed_while_received = lab.status()["armed"]
        # A well-behaved viewer reads until the flight ends; fly then closes the connection.
        with pytest.raises(ConnectionClosed):
            client.wait_for("fly to end", lambda: flight.proc.popen.poll() is not None, 110.0)
            client.wait_for("the server to close", lambda: False, 10.0)
    code = flight.wait(10.0)
    stalled.close()
    assert code == 0, f"exit {code}\n" + flight.proc.stderr()[-3000:]
    assert armed_while_received, "the messages came while the vehicle was on the ground"

    got = client.got
    for topic in ("/tf", "/scene"):
        ch = got.channels[topic]
        assert (ch["schemaName"], ch["encoding"]) == (schema_for_topic(topic), "json"), ch
    # Decoded to the schemas' fields: world -> body from the estimate; the tube box and the
    # nominal path in the world frame.
    _, tf = got.messages["/tf"][-1]
    (transform,) = tf["transforms"]
    assert (transform["parent_frame_id"], transform["child_frame_id"]) == ("world", body)
    assert set(transform["translation"]) == set("xyz")
    assert set(transform["rotation"]) == set("xyzw")
    assert set(transform["timestamp"]) == {"sec", "nsec"}
    # The client watched the take-off to the 1 m start point (and the landing that follows).
    top_m = max(m["transforms"][0]["translation"]["z"] for _, m in got.messages["/tf"])
    assert 0.8 < top_m < 1.3, top_m
    _, scene = got.messages["/scene"][-1]
    assert scene["entities"], scene
    for entity in scene["entities"]:
        assert entity["frame_id"] == "world", entity
        assert entity["cubes"] or entity["lines"], entity
    # Every message the client got is one the log has, at the same log time.
    log = flight.log()
    assert set(got.channels) <= set(log.messages), sorted(set(got.channels) - set(log.messages))
    for topic in ("/tf", "/scene"):
        logged = {round(m["t_s"] * 1e9) for m in log.topic(topic)}
        received = [(ns, m) for ns, m in got.messages[topic]]
        assert all(ns in logged and ns == round(m["t_s"] * 1e9) for ns, m in received), topic
    # The live view cost the flight nothing it could notice.
    status = lab.status()
    assert not status["armed"] and status["on_ground"], status["mode"]
    assert flight.max_setpoint_gap_in_offboard() < COM_OF_LOSS_T_S
    assert flight.summary()["tick_errors"] == 0


def test_a_busy_foxglove_port_is_one_line_and_exit_2_before_arming(lab: Lab) -> None:
    lab.start_mock()
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        flight = lab.fly(lab.mission("takeoff"), CONTROLLER, "--foxglove", str(port))
        code = flight.wait(60.0)
    err = flight.proc.stderr()
    assert code == 2, f"exit {code}\n{err[-3000:]}"
    lines = [ln for ln in err.splitlines() if "error" in ln.lower()]
    assert len(lines) == 1, err[-3000:]
    assert re.fullmatch(
        rf"groundstation fly: error: --foxglove: cannot listen on 127\.0\.0\.1:{port} "
        r"\(Failed to bind port: Address already in use.*\)",
        lines[0],
    ), lines
    assert "Traceback" not in err
    assert not flight.log_path.exists()
    assert not lab.status()["armed"]
