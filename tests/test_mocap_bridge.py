"""The mocap bridge: libmotioncapture frames -> the zenoh publisher, counters, frames.

The counting and conversion run on a scripted source and a recording sink; the whole path runs
on libmotioncapture's own mock source into the ground station's :class:`MocapSubscriber` over
real zenoh sessions on loopback (gs1 and ROS 2 payloads, a Y-up mocap.toml).
"""

from __future__ import annotations

import math
import re
import socket
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from groundstation.cli.main import main
from groundstation.config.mocap_config import MocapConfig, parse_mocap_config
from groundstation.core.mocap_gate import MocapSample
from groundstation.edges import mocap_bridge
from groundstation.edges.mocap_bridge import (
    MocapBridge,
    MocapSourceError,
    connect_source,
    probe_server,
    source_config,
)
from groundstation.edges.mocap_zenoh import MocapPublisher, MocapSubscriber
from groundstation.edges.ports import free_port

REPO = Path(__file__).resolve().parents[1]


def _config(*, up_axis: str = "z", port: int = 7447, payload: str = "gs1") -> MocapConfig:
    text = (REPO / "calibration" / "mocap.toml").read_text()
    text = re.sub(r'^up_axis = "z"', f'up_axis = "{up_axis}"', text, flags=re.M)
    text = re.sub(r"^yaw_offset_deg = 0.0", "yaw_offset_deg = 30.0", text, flags=re.M)
    text = re.sub(r"^listen = .*$", f'listen = ["tcp/127.0.0.1:{port}"]', text, flags=re.M)
    text = re.sub(r'^payload_format = "gs1"', f'payload_format = "{payload}"', text, flags=re.M)
    return parse_mocap_config(text, base_dir=REPO / "calibration")


@dataclass
class _Quat:
    w: float
    x: float
    y: float
    z: float


@dataclass
class _Body:
    position: Any
    rotation: _Quat


class _Sink:
    def __init__(self) -> None:
        self.sent: list[tuple[str, float, np.ndarray, np.ndarray, int]] = []

    def publish(self, body: str, t: float, p: Any, q: Any, seq: int) -> None:
        self.sent.append((body, t, np.asarray(p, float), np.asarray(q, float), seq))


class _Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


LEVEL = _Quat(1.0, 0.0, 0.0, 0.0)


def test_source_config_mock_defaults_and_options() -> None:
    cfg = source_config("mock", None, {}, bodies=("a", "b"), rate_hz=120.0)
    assert cfg == {"rigid_bodies": "a(0,0,0,1,0,0,0);b(0,0,0,1,0,0,0)", "frequency": "120"}
    cfg = source_config("mock", None, {"frequency": "250"}, bodies=("a",), rate_hz=120.0)
    assert cfg["frequency"] == "250"
    cfg = source_config("optitrack", "10.0.0.7", {"interface_ip": "10.0.0.2"}, bodies=("a",),
                        rate_hz=120.0)  # fmt: skip
    assert cfg == {"hostname": "10.0.0.7", "interface_ip": "10.0.0.2"}


def test_unknown_system_type_is_one_line() -> None:
    with pytest.raises(MocapSourceError, match="cannot connect to nokov"):
        connect_source("nokov", {})  # type: ignore[arg-type]


def test_probe_refuses_an_absent_vicon_and_a_silent_natnet_server(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """libmotioncapture's own clients would wait for these forever with the GIL held."""
    with socket.socket() as listener:
        listener.bind(("127.0.0.1", 0))
        listener.listen()
        monkeypatch.setattr(mocap_bridge, "VICON_PORT", listener.getsockname()[1])
        probe_server("vicon", {"hostname": "127.0.0.1"}, 2.0)  # a listener: accepted
    with pytest.raises(MocapSourceError, match=r"no Vicon DataStream at 127\.0\.0\.1"):
        probe_server("vicon", {"hostname": "127.0.0.1"}, 2.0)  # closed now: refused
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as server:
        server.bind(("127.0.0.1", 0))
        port = str(server.getsockname()[1])
        cfg = {"hostname": "127.0.0.1", "port_command": port}
        with pytest.raises(MocapSourceError, match=r"no NatNet server .* no answer"):
            probe_server("optitrack", cfg, 0.3)  # bound, never answers

        def answer() -> None:
            data, peer = server.recvfrom(64)
            assert data == b"\x00\x00\x00\x00"  # NAT_CONNECT, no payload
            server.sendto(b"\x01\x00\x00\x00", peer)

        server.settimeout(5.0)
        server.recvfrom(64)  # the unanswered probe's datagram
        t = threading.Thread(target=answer)
        t.start()
        probe_server("optitrack", cfg, 5.0)
        t.join(5.0)


def test_counters_missing_invalid_and_dropped_frames() -> None:
    sink, clock = _Sink(), _Clock()
    config = _config()
    bridge = MocapBridge(None, sink, config, bodies=("a", "b", "c"), clock=clock,
                         unix_clock=lambda: 1.0e9 + clock.t)  # fmt: skip
    period = 1.0 / config.gate.expected_rate_hz
    good = _Body(np.array([1.0, 2.0, 3.0], np.float32), _Quat(2.0, 0.0, 0.0, 0.0))
    nan = _Body(np.array([math.nan, 0.0, 0.0]), LEVEL)
    zero_q = _Body(np.zeros(3), _Quat(0.0, 0.0, 0.0, 0.0))
    for i in range(5):
        bridge.handle_frame({"a": good, "b": nan if i % 2 else zero_q})
        clock.t += period
    clock.t += 3 * period  # three frames lost
    bridge.handle_frame({"a": good})
    totals = bridge.totals()
    assert totals["frames"] == 6
    assert totals["published"] == {"a": 6}
    assert totals["invalid"] == {"b": 5}
    assert totals["missing"] == {"c": 6, "b": 1}
    assert totals["dropped_frames"] == 3
    # Sequence numbers per body, the quaternion re-normalised, stamped on the UNIX clock.
    assert [s[4] for s in sink.sent] == list(range(6))
    np.testing.assert_allclose(sink.sent[0][3], [1.0, 0.0, 0.0, 0.0])
    assert sink.sent[0][1] == pytest.approx(1.0e9 + 100.0)
    w = bridge.window()
    assert w.frames == 5 and w.rate_hz == pytest.approx(5 / (8 * period))


def test_every_tracked_body_without_a_list_and_the_world_frame() -> None:
    sink = _Sink()
    config = _config(up_axis="y")
    bridge = MocapBridge(None, sink, config, bodies=None, frame="world")
    q = _Quat(math.cos(0.2), 0.0, math.sin(0.2), 0.0)  # a yaw about Motive's y (up)
    bridge.handle_frame({"z": _Body([0.5, 1.0, -2.0], q), "y": _Body([0.0, 0.0, 0.0], LEVEL)})
    assert [s[0] for s in sink.sent] == ["y", "z"]
    p_w, q_w = config.frame.to_world([0.5, 1.0, -2.0], [q.w, q.x, q.y, q.z])
    np.testing.assert_allclose(sink.sent[1][2], p_w, atol=1e-12)
    np.testing.assert_allclose(sink.sent[1][3], q_w, atol=1e-12)
    # Y-up: Motive's up is world up, Motive's +z is world south (before the 30 deg yaw).
    assert sink.sent[1][2][2] == pytest.approx(1.0)


@pytest.mark.parametrize("payload", ["gs1", "ros2"])
def test_libmotioncapture_mock_poses_are_accepted_by_the_ground_stations_subscriber(
    payload: str,
) -> None:
    """motioncapture's mock -> bridge -> zenoh -> MocapSubscriber (gate, Y-up frame)."""
    config = _config(up_axis="y", port=free_port(socket.SOCK_STREAM), payload=payload)
    body = config.bodies[0]
    p_mocap, q_mocap = (0.3, 1.2, -0.4), (math.cos(0.25), 0.0, math.sin(0.25), 0.0)
    cfg = source_config("mock", None, {
        "rigid_bodies": f"{body}({','.join(map(str, p_mocap + q_mocap))})",
        "frequency": "200",
    }, bodies=config.bodies, rate_hz=120.0)  # fmt: skip
    got: list[MocapSample] = []
    with MocapSubscriber(config, on_sample=got.append) as sub:
        with MocapPublisher(config, drop_when_congested=False) as pub:
            assert pub.wait_for_subscribers(5.0)
            bridge = MocapBridge(connect_source("mock", cfg), pub, config, bodies=(body,))
            worker = threading.Thread(target=bridge.run, kwargs={"max_frames": 60})
            worker.start()
            worker.join(10.0)
            assert not worker.is_alive()
            deadline = time.monotonic() + 2.0
            while len(got) < 60 and time.monotonic() < deadline:
                time.sleep(0.01)
        status = sub.status(body)
    assert bridge.totals()["published"] == {body: 60}
    c = status.counters
    # The first poses may age past the gate's staleness limit while the first publish and decode
    # warm up (rosbags builds its CDR serialisers on first use): counted as stale, never lost.
    assert c.received == 60 and c.accepted == len(got) and c.accepted + c.stale == 60, c
    assert c.stale <= 5, c
    assert [s.seq for s in got] == list(range(60 - len(got), 60))
    p_w, q_w = config.frame.to_world(np.float32(p_mocap), np.float32(q_mocap))
    # float32 from libmotioncapture, re-normalised in double: 1e-6 is the float32 rounding.
    np.testing.assert_allclose(got[-1].p_world_m, p_w, atol=1e-6)
    np.testing.assert_allclose(got[-1].q_world_body, q_w / np.linalg.norm(q_w), atol=1e-6)
    assert max(s.latency_s for s in got) < config.gate.max_staleness_s


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--system", "vicon"], "--system vicon needs --host"),
        (["--system", "mock", "--option", "frequency"], "must be KEY=VALUE"),
        (["--system", "mock", "--connect", "7447"], "not a zenoh endpoint"),
        (["--system", "mock", "--body", "a", "--all-bodies"], "exclude each other"),
        (["--system", "mock", "--duration", "-1"], "must be a number of seconds"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(
    argv: list[str], message: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["mocap", "bridge", "--calibration", str(REPO / "calibration"), *argv]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0], err
