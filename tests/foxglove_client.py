"""A minimal Foxglove WebSocket client for the tests (what the Foxglove app does, in short).

Protocol (https://github.com/foxglove/ws-protocol, docs/spec.md; foxglove-sdk 0.30's server
speaks it under the subprotocol ``foxglove.sdk.v1`` and refuses a client that does not offer
that name): JSON text frames with an ``op`` (the server's ``serverInfo`` and ``advertise``,
the client's ``subscribe``), and binary message data frames: opcode 0x01, u32 subscription id,
u64 log time in ns (both little-endian), then the message as the channel encodes it (JSON
here).
"""

from __future__ import annotations

import json
import socket
import struct
import time
from dataclasses import dataclass, field
from typing import Any

from websockets.sync.client import ClientConnection, connect
from websockets.typing import Subprotocol

SUBPROTOCOL = "foxglove.sdk.v1"
MESSAGE_DATA = 0x01
_HEADER = struct.Struct("<BIQ")


@dataclass
class Received:
    """What the client has seen so far."""

    channels: dict[str, dict[str, Any]] = field(default_factory=dict)
    """topic -> the channel as advertised (id, encoding, schemaName, schema, ...)."""
    messages: dict[str, list[tuple[int, dict[str, Any]]]] = field(default_factory=dict)
    """topic -> (log time ns, decoded JSON) per message data frame."""
    server_info: dict[str, Any] | None = None


class FoxgloveClient:
    """One connection; :meth:`close` (or ``with``) at the end."""

    def __init__(
        self,
        url: str,
        *,
        open_timeout_s: float = 5.0,
        max_queue: int = 64,
        rcvbuf_bytes: int | None = None,
    ) -> None:
        """``max_queue``: frames buffered before the client stops reading its socket (a
        stalled client is one that never calls :meth:`pump` with ``max_queue=1``);
        ``rcvbuf_bytes``: the socket's receive buffer (small: the server's sends back up
        sooner)."""
        sock = None
        if rcvbuf_bytes is not None:
            host, port = url.removeprefix("ws://").rstrip("/").rsplit(":", 1)
            sock = socket.socket()
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf_bytes)
            sock.settimeout(open_timeout_s)
            sock.connect((host, int(port)))
        self.ws: ClientConnection = connect(
            url,
            sock=sock,
            subprotocols=[Subprotocol(SUBPROTOCOL)],
            open_timeout=open_timeout_s,
            max_queue=max_queue,
            compression=None,
            ping_interval=None,
        )
        self.got = Received()
        self._topic_of_sub: dict[int, str] = {}

    def pump(self, timeout_s: float) -> bool:
        """Handle one frame (False if none came within ``timeout_s``)."""
        try:
            frame = self.ws.recv(timeout=timeout_s)
        except TimeoutError:
            return False
        if isinstance(frame, str):
            msg = json.loads(frame)
            if msg["op"] == "serverInfo":
                self.got.server_info = msg
            elif msg["op"] == "advertise":
                for ch in msg["channels"]:
                    self.got.channels[ch["topic"]] = ch
            return True
        op, sub_id, log_time_ns = _HEADER.unpack_from(frame)
        if op == MESSAGE_DATA:
            topic = self._topic_of_sub[sub_id]
            payload = json.loads(frame[_HEADER.size :])
            self.got.messages.setdefault(topic, []).append((log_time_ns, payload))
        return True

    def wait_for(self, what: str, ok: Any, timeout_s: float) -> None:
        """Handle frames until ``ok()`` is true; AssertionError naming ``what`` after the
        timeout."""
        deadline = time.monotonic() + timeout_s
        while not ok():
            left = deadline - time.monotonic()
            if left <= 0.0:
                raise AssertionError(
                    f"timed out after {timeout_s:.0f} s waiting for {what}; advertised "
                    f"{sorted(self.got.channels)}, received "
                    f"{ {t: len(m) for t, m in self.got.messages.items()} }"
                )
            self.pump(min(left, 0.5))

    def subscribe(self, topics: list[str], timeout_s: float = 10.0) -> None:
        """Wait until every topic is advertised, then subscribe to them."""
        self.wait_for(
            f"the advertisement of {topics}",
            lambda: all(t in self.got.channels for t in topics),
            timeout_s,
        )
        subs = []
        for topic in topics:
            sub_id = len(self._topic_of_sub) + 1
            self._topic_of_sub[sub_id] = topic
            subs.append({"id": sub_id, "channelId": self.got.channels[topic]["id"]})
        self.ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))

    def count(self, topic: str) -> int:
        return len(self.got.messages.get(topic, []))

    def close(self) -> None:
        self.ws.close()

    def __enter__(self) -> FoxgloveClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
