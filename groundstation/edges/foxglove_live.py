"""Live Foxglove view: the log's channels served over the Foxglove SDK's WebSocket server.

The server is a sink on the :class:`~groundstation.edges.mcap_log.LogWriter`'s own
``foxglove.Context``, next to its MCAP writer: every channel the log has is advertised to
Foxglove as it is created, and every message handed to the SDK goes to the file and to each
subscribed client, with no second copy made by us. Foxglove connects to ``ws://HOST:PORT``
(the SDK 0.30 server speaks the ``foxglove.sdk.v1`` subprotocol of the Foxglove WebSocket
protocol; it refuses a client that does not offer it).

A slow or stalled client cannot hold up the writer, which runs on the control loop: a message
is put on each client's bounded outbox with a non-blocking send (``send_lossy`` in the SDK's
``websocket/connected_client``); when the outbox is full the oldest message is dropped, and a
client whose control queue fills is disconnected. The sockets are written by the SDK's own
threads. Stopping is bounded too (:meth:`LiveView.stop`). tests/test_foxglove_live_server.py
measures the writer and the stop with a client that never reads; tests/e2e/test_foxglove_live.py
flies with one.
"""

from __future__ import annotations

import ipaddress
import logging
import socket
import threading
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING

from groundstation.errors import UsageError

if TYPE_CHECKING:
    import foxglove
    from foxglove.websocket import WebSocketServer

FOXGLOVE_PORT = 8765
"""Foxglove's default WebSocket port."""

LOOPBACK = "127.0.0.1"

_log = logging.getLogger(__name__)

SERVER_NAME = "groundstation"


@dataclass(frozen=True)
class LiveViewConfig:
    """Where the live view listens and how fresh it is."""

    port: int = FOXGLOVE_PORT
    """TCP port (0: any free port, :attr:`LiveView.port` says which)."""
    host: str = LOOPBACK
    """Address to bind; loopback by default, so only this machine can watch."""
    hand_over_interval_s: float = 0.05
    """Log time between two hand-overs of the waiting messages to the SDK, s: how stale the
    live view may be (without a live view the writer hands over at each flush)."""
    backlog_messages: int = 1024
    """Messages queued per client before the oldest is dropped (the SDK's default)."""
    stop_timeout_s: float = 1.0
    """How long :meth:`LiveView.stop` waits for the clients' connections to close, s."""

    def __post_init__(self) -> None:
        if not 0 <= self.port <= 65535:
            raise UsageError(f"--foxglove port {self.port}: must be in 0..65535")
        if not self.host:
            raise UsageError("--foxglove-host: empty address")
        if not 0.0 < self.hand_over_interval_s <= 1.0:
            raise UsageError(
                f"live view hand-over interval {self.hand_over_interval_s!r} s: must be in (0, 1]"
            )
        if self.backlog_messages < 1:
            raise UsageError(f"live view backlog {self.backlog_messages}: must be >= 1")
        if not self.stop_timeout_s >= 0.0:
            raise UsageError(f"live view stop timeout {self.stop_timeout_s!r} s: must be >= 0")

    @property
    def loopback_only(self) -> bool:
        """Only this machine can connect (a loopback address or ``localhost``)."""
        if self.host == "localhost":
            return True
        try:
            return ipaddress.ip_address(self.host).is_loopback
        except ValueError:
            return False


class LiveView:
    """A running WebSocket server on a logging context. :meth:`stop` on every path (idempotent)."""

    def __init__(self, context: foxglove.Context, config: LiveViewConfig) -> None:
        """Start listening; a port in use or an address that cannot be bound -> UsageError."""
        import foxglove

        self.config = config
        try:
            self._server: WebSocketServer | None = foxglove.start_server(
                name=SERVER_NAME,
                host=config.host,
                port=config.port,
                context=context,
                message_backlog_size=config.backlog_messages,
            )
        except RuntimeError as exc:  # the SDK's FoxgloveError: "Failed to bind port: ..."
            raise UsageError(
                f"--foxglove: cannot listen on {config.host}:{config.port} "
                f"({str(exc).removeprefix('FoxgloveError: ')})"
            ) from None
        self.port = self._server.port
        """The port listened on (the configured one, or the one chosen for port 0)."""

    @property
    def url(self) -> str:
        """What to open in Foxglove (Open connection, Foxglove WebSocket)."""
        host = self.config.host
        return f"ws://[{host}]:{self.port}" if ":" in host else f"ws://{host}:{self.port}"

    def stop(self) -> None:
        """Close the listening socket and every client connection, waiting at most
        ``stop_timeout_s``.

        The SDK's ``stop`` waits for each client's connection to close gracefully, which
        never happens for a client that stopped reading (its socket buffer is full): measured,
        it blocks for good. So it runs on a daemon thread, and a connection still open when the
        process ends goes with it. The listening socket is dropped by the SDK's runtime thread,
        which on a loaded machine can be after ``stop`` has returned: the port is waited for
        too (same bound), so that it is free when this returns.
        """
        server, self._server = self._server, None
        if server is None:
            return
        deadline_s = time.monotonic() + self.config.stop_timeout_s
        stopper = threading.Thread(target=server.stop, name="foxglove-stop", daemon=True)
        stopper.start()
        stopper.join(self.config.stop_timeout_s)
        if stopper.is_alive():
            _log.warning(
                "Foxglove live view: a client is not reading; its connection closes at exit"
            )
        while _port_taken(self.config.host, self.port) and time.monotonic() < deadline_s:
            time.sleep(0.005)
        if _port_taken(self.config.host, self.port):
            _log.warning("Foxglove live view: port %d still listening after stop", self.port)


def _port_taken(host: str, port: int) -> bool:
    """Whether a socket still listens on ``host:port`` (a bind with SO_REUSEADDR, which only a
    listener refuses, not connections left in TIME_WAIT; nothing connects to the server)."""
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    with socket.socket(family, socket.SOCK_STREAM) as probe:
        probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            probe.bind((host, port))
        except OSError:
            return True
    return False
