"""The live Foxglove view of a LogWriter: channels and messages reach a WebSocket client while
they go to the file; a stalled client does not hold the writer up; a busy port is one clear
error before any file exists; close() stops the server."""

from __future__ import annotations

import contextlib
import json
import socket
import time
from pathlib import Path

import pytest
from foxglove_client import FoxgloveClient
from websockets.exceptions import ConnectionClosed

from groundstation.core.log_time import stamp
from groundstation.edges.foxglove_live import LiveViewConfig
from groundstation.edges.mcap_log import SCHEMAS, LogWriter, read_log
from groundstation.errors import UsageError

META = {"run": {"log_format_version": "1", "driver": "test"}}


def tf(t_s: float, pad: str = "") -> dict[str, object]:
    return {
        "transforms": [
            {
                "timestamp": stamp(t_s),
                "parent_frame_id": "world",
                "child_frame_id": "body" + pad,
                "translation": {"x": t_s, "y": 0.0, "z": 1.0},
                "rotation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0},
            }
        ],
        "t_s": t_s,
    }


def live_writer(path: Path, **kw: float) -> LogWriter:
    return LogWriter(path, META, live=LiveViewConfig(port=0), **kw)  # type: ignore[arg-type]


def test_a_client_gets_the_logged_channels_and_messages_within_the_hand_over_interval(
    tmp_path: Path,
) -> None:
    # A flush interval far beyond the messages' times: only the live hand-over delivers them.
    w = live_writer(tmp_path / "x.mcap", flush_interval_s=100.0)
    assert w.live is not None and w.live.port > 0
    w.write("/tf", 0.0, tf(0.0))
    with FoxgloveClient(w.live.url) as client:
        client.subscribe(["/tf"])
        ch = client.got.channels["/tf"]
        assert ch["schemaName"] == "foxglove.FrameTransforms"
        assert ch["encoding"] == "json"
        assert json.loads(ch["schema"]) == SCHEMAS["foxglove.FrameTransforms"]
        assert client.got.server_info is not None
        assert client.got.server_info["name"] == "groundstation"
        # The subscription is in place once the server has seen it; write until data flows.
        t = 0.0
        deadline = time.monotonic() + 10.0
        while client.count("/tf") < 20:
            assert time.monotonic() < deadline, client.got.messages
            t += 0.01
            w.write("/tf", t, tf(t))
            client.pump(0.01)
        w.write("/events", t, {"t_s": t, "kind": "x", "message": "later channel"})
        w.write("/tf", t + 1.0, tf(t + 1.0))  # past the interval: hands /events over
        client.wait_for("/events advertised", lambda: "/events" in client.got.channels, 5.0)
        log_ns, msg = client.got.messages["/tf"][-1]
        assert msg["transforms"][0]["child_frame_id"] == "body"
        assert log_ns == round(msg["t_s"] * 1e9)
        received_t = [m["t_s"] for _, m in client.got.messages["/tf"]]
        assert received_t == sorted(received_t)
    w.close()
    logged_t = [m["t_s"] for m in read_log(tmp_path / "x.mcap").topic("/tf")]
    assert set(received_t) <= set(logged_t)
    assert len(logged_t) == round(t / 0.01) + 2


def test_a_stalled_client_does_not_hold_up_the_writer(tmp_path: Path) -> None:
    n, pad = 10_000, "x" * 4000  # 40 MB: many times the outbox (1024 messages) and socket buffers
    w = live_writer(tmp_path / "x.mcap")
    assert w.live is not None
    w.write("/tf", 0.0, tf(0.0))
    w.flush()
    # max_queue=1: after a frame or two the client stops reading its socket.
    stalled = FoxgloveClient(w.live.url, max_queue=1)
    stalled.subscribe(["/tf"])
    stalled.pump(1.0)  # serverInfo/advertise handled; the server has the subscription
    time.sleep(0.5)
    step_s = []
    for i in range(1, n + 1):
        t0 = time.perf_counter()
        w.write("/tf", i * 0.1, tf(i * 0.1, pad))  # every write past the interval: hands over
        step_s.append(time.perf_counter() - t0)
    port = w.live.port
    t0 = time.monotonic()
    w.close()  # the SDK's own stop would wait for this client for good
    close_s = time.monotonic() - t0
    assert close_s < w.live.config.stop_timeout_s + 2.0, close_s
    with socket.socket() as s, pytest.raises(ConnectionRefusedError):
        s.connect(("127.0.0.1", port))
    # A blocking send would have hung the loop above; a dropping one costs what no client
    # costs (measured: median ~10 us per 4 kB message with or without the stalled client).
    step_s.sort()
    assert step_s[len(step_s) // 2] < 1e-3, f"median write {step_s[len(step_s) // 2]:.6f} s"
    assert len(read_log(tmp_path / "x.mcap").topic("/tf")) == n + 1
    # The client reads at last: the SDK dropped what did not fit instead of queueing it all.
    with contextlib.suppress(ConnectionClosed):
        while stalled.pump(1.0):
            pass
    got = stalled.count("/tf")
    stalled.close()
    assert 0 < got < n / 2, got


def test_a_busy_port_is_one_clear_error_and_leaves_no_log(tmp_path: Path) -> None:
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        with pytest.raises(UsageError, match=rf"--foxglove: cannot listen on 127\.0\.0\.1:{port} "):
            LogWriter(tmp_path / "x.mcap", META, live=LiveViewConfig(port=port))
    assert not (tmp_path / "x.mcap").exists()


def test_close_stops_the_server(tmp_path: Path) -> None:
    w = live_writer(tmp_path / "x.mcap")
    assert w.live is not None
    url, port = w.live.url, w.live.port
    with FoxgloveClient(url):
        pass
    w.close()
    w.close()
    with socket.socket() as s, pytest.raises(ConnectionRefusedError):
        s.connect(("127.0.0.1", port))


def test_a_writer_without_a_live_view_serves_nothing(tmp_path: Path) -> None:
    w = LogWriter(tmp_path / "x.mcap", META)
    assert w.live is None
    w.close()


@pytest.mark.parametrize(
    ("host", "loopback"),
    [
        ("127.0.0.1", True),
        ("127.0.0.2", True),
        ("::1", True),
        ("localhost", True),
        ("0.0.0.0", False),
        ("192.168.1.5", False),
        ("lab-pc", False),
    ],
)
def test_only_loopback_addresses_count_as_private(host: str, loopback: bool) -> None:
    assert LiveViewConfig(host=host).loopback_only is loopback


@pytest.mark.parametrize("port", [-1, 65536])
def test_a_port_out_of_range_is_refused(port: int) -> None:
    with pytest.raises(UsageError, match=f"--foxglove port {port}"):
        LiveViewConfig(port=port)
