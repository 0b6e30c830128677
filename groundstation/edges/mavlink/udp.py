"""One MAVLink-over-UDP socket, used by the ground station's link and by the mock vehicle's.

A datagram carries whole frames: a tail that ends inside a frame is a truncated frame, never the
start of the next datagram's, so the parser starts clean after one. Garbage, bad CRCs, unknown
message ids and truncated tails are counted (:class:`EndpointCounts`), reported through
``on_bad`` and dropped; valid messages go to ``on_messages`` together with their source address
and arrival time. An exception from a callback is counted and logged, never raised into the
event loop.

With a :class:`~groundstation.edges.mavlink.signing.SigningKey` the endpoint speaks MAVLink 2
signing (``signing.py``): every frame it packs is signed, and a received frame that is unsigned,
wrongly signed, replayed or stale is dropped unless its id is on PX4's allow-list, whether the
dialect knows its id or not; each drop is counted (``signing_rejected``) and the first of each
kind logged.
"""

from __future__ import annotations

import asyncio
import logging
import socket
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, cast

from groundstation.edges.mavlink.signing import (
    REJECTED_REASON,
    SignatureVerifier,
    SigningKey,
    install_verifier,
    signing_state,
    timestamp_at,
)
from groundstation.edges.mavlink.wire import dialect as mavlink2
from groundstation.edges.mavlink.wire import frame_sender, message_name, unknown_message_id

Address = tuple[str, int]
"""(host, port) of a UDP peer."""

MessagesHandler = Callable[[list[Any], Address, float], None]
"""``on_messages(messages, source, t_rx_s)``: the valid pymavlink messages of one datagram."""
BadDataHandler = Callable[[str, bytes, Address], None]
"""``on_bad(reason, data, source)``: one run of bytes that was not a valid message."""
UnknownHandler = Callable[[int, int, Address], None]
"""``on_unknown(msg_id, sysid, source)``: a well-formed frame whose id the dialect lacks."""

_LOG_EVERY = 100
"""A repeating bad-input kind is logged on its 1st, 101st, 201st, ... occurrence."""


@dataclass
class EndpointCounts:
    """What one endpoint has received and sent (counts only grow)."""

    datagrams_in: int = 0
    """UDP datagrams received (any source)."""
    messages_in: int = 0
    """Valid MAVLink messages decoded (any source)."""
    messages_out: int = 0
    """MAVLink messages sent."""
    bad_data: int = 0
    """Garbage bytes / bad CRC / bad length runs (pymavlink's BAD_DATA)."""
    truncated_datagrams: int = 0
    """Datagrams that ended inside a MAVLink frame."""
    unknown_messages: int = 0
    """Well-formed frames with a message id unknown to the dialect (from anyone but the
    vehicle, where the owner tells the two apart)."""
    foreign_address: int = 0
    """Messages from another UDP address than the peer's."""
    socket_errors: int = 0
    """Errors the socket reported (ICMP port unreachable, a failed send, ...)."""
    callback_errors: int = 0
    """Exceptions raised by a message handler or observer (logged, swallowed)."""
    signing_rejected: int = 0
    """Signing on: frames dropped because they were unsigned, wrongly signed, replayed or
    stale, and not on the allow-list of ids accepted unsigned."""


class RateLimitedLog:
    """Logs a repeating kind of bad input on its 1st, 101st, 201st, ... occurrence (``every``;
    None = the first only)."""

    def __init__(
        self, logger: logging.Logger, level: int = logging.WARNING, every: int | None = _LOG_EVERY
    ) -> None:
        self._logger = logger
        self._level = level
        self._every = every
        self._counts: dict[str, int] = {}

    def __call__(self, kind: str, fmt: str, *args: object) -> None:
        n = self._counts.get(kind, 0)
        self._counts[kind] = n + 1
        if self._every is None:
            if n == 0:
                self._logger.log(self._level, fmt, *args)
        elif n % self._every == 0:
            self._logger.log(self._level, fmt + " (occurrence %d)", *args, n + 1)


class MavlinkUdpEndpoint(asyncio.DatagramProtocol):
    """A UDP socket speaking MAVLink 2 as ``system_id``/``component_id``.

    ``mav`` builds messages (``mav.heartbeat_encode(...)``), :meth:`pack` turns one into bytes
    (advancing the sequence number; signed when ``signing_key`` is given), :meth:`transmit`
    sends bytes. :meth:`receive` is the datagram entry point (the socket calls it; tests may
    too, without a socket). ``unix_clock`` (UNIX time, s) dates the signatures: a signing
    timestamp is at least the wall clock's and one more than the last one sent.
    """

    def __init__(
        self,
        *,
        system_id: int,
        component_id: int,
        on_messages: MessagesHandler,
        clock: Callable[[], float],
        on_bad: BadDataHandler | None = None,
        log_bad: RateLimitedLog | None = None,
        counts: EndpointCounts | None = None,
        on_unknown: UnknownHandler | None = None,
        signing_key: SigningKey | None = None,
        signing_link_id: int = 0,
        unix_clock: Callable[[], float] = time.time,
    ) -> None:
        self.counts = counts if counts is not None else EndpointCounts()
        """Live counters; an owner may pass a subclass carrying its own counts too."""
        self.mav = mavlink2.MAVLink(None, srcSystem=system_id, srcComponent=component_id)
        """Encoder: builds messages stamped with our ids and sequence numbers."""
        self.log_bad = log_bad or RateLimitedLog(logging.getLogger(__name__))
        """Rate-limited logging of bad input (shared with the owner's own checks)."""
        self._on_messages = on_messages
        self._on_bad = on_bad
        self._on_unknown = on_unknown
        self._clock = clock
        self._unix_clock = unix_clock
        self._signing: Any = None
        self._verifier: SignatureVerifier | None = None
        self._log_signing = RateLimitedLog(logging.getLogger(__name__), every=None)
        self.signing_key_id: str | None = None
        """Signing on: the key's id (never the key); None: signing off."""
        if signing_key is not None:
            self._signing, self._verifier = signing_state(
                signing_key, link_id=signing_link_id, unix_s=unix_clock()
            )
            install_verifier(self.mav, self._signing, self._verifier)
            self.signing_key_id = signing_key.key_id
        self._parser = self._new_parser()
        self._transport: asyncio.DatagramTransport | None = None

    def _new_parser(self) -> Any:
        parser = mavlink2.MAVLink(None)
        parser.robust_parsing = True
        if self._signing is not None and self._verifier is not None:
            # The parser shares the encoder's signing state: stream timestamps survive a
            # parser reset, and what we receive pushes our own timestamp forward (the spec).
            install_verifier(parser, self._signing, self._verifier)
        return parser

    # -- life -------------------------------------------------------------------------------

    async def open(self, host: str, port: int, *, family: int = socket.AF_UNSPEC) -> None:
        """Bind ``host:port`` (port 0 = any free one); OSError if it is taken."""
        loop = asyncio.get_running_loop()
        await loop.create_datagram_endpoint(lambda: self, local_addr=(host, port), family=family)

    def close(self) -> None:
        """Close the socket (idempotent)."""
        if self._transport is not None:
            self._transport.close()
            self._transport = None

    @property
    def is_open(self) -> bool:
        """The socket is bound and not closed."""
        return self._transport is not None

    @property
    def local_address(self) -> Address:
        """The bound (host, port)."""
        if self._transport is None:
            raise ConnectionError("MAVLink UDP endpoint not open")
        host, port = self._transport.get_extra_info("sockname")[:2]
        return (str(host), int(port))

    # -- sending ----------------------------------------------------------------------------

    def pack(self, msg: Any) -> bytes:
        """One message -> its MAVLink 2 frame (the sequence number advances)."""
        if self._signing is not None:
            now = timestamp_at(self._unix_clock())
            self._signing.timestamp = max(self._signing.timestamp, now)
        data = bytes(msg.pack(self.mav))
        self.mav.seq = (self.mav.seq + 1) % 256
        return data

    def transmit(self, data: bytes, destinations: Sequence[Address]) -> None:
        """Send one frame to every destination (nothing while closed); counted once."""
        if self._transport is None:
            return
        self.counts.messages_out += 1
        for dest in destinations:
            try:
                self._transport.sendto(data, dest)
            except OSError as exc:
                self.error_received(exc)

    # -- receiving --------------------------------------------------------------------------

    def receive(self, data: bytes, source: Address, t_rx_s: float | None = None) -> None:
        """Parse one datagram and hand its valid messages on (``t_rx_s`` defaults to now)."""
        t_s = self._clock() if t_rx_s is None else t_rx_s
        c = self.counts
        c.datagrams_in += 1
        if self._verifier is not None:
            self._verifier.rejections.clear()
        try:
            parsed = self._parser.parse_buffer(data) or []
        except (mavlink2.MAVError, ValueError, IndexError) as exc:
            # Robust parsing reports bad frames as BAD_DATA; anything still raised is counted.
            parsed = []
            c.bad_data += 1
            self.log_bad("bad_data", "MAVLink parse error from %s: %s", source, exc)
            self._bad("parse_error", data, source)
        if self._parser.buf_len() > 0:
            c.truncated_datagrams += 1
            self.log_bad("truncated", "MAVLink datagram from %s ends inside a frame", source)
            self._bad("truncated", bytes(self._parser.buf[self._parser.buf_index :]), source)
            self._parser = self._new_parser()
        valid: list[Any] = []
        verifier = self._verifier
        for msg in parsed:
            if isinstance(msg, mavlink2.MAVLink_bad_data) and msg.reason == REJECTED_REASON:
                kind, rejected_id = (
                    verifier.rejections.popleft() if verifier and verifier.rejections else ("?", -1)
                )
                self._signing_rejected(source, kind, rejected_id)
            elif isinstance(msg, mavlink2.MAVLink_bad_data):
                c.bad_data += 1
                self.log_bad("bad_data", "bad MAVLink data from %s: %s", source, msg.reason)
                self._bad(str(msg.reason), bytes(msg.data), source)
            elif isinstance(msg, mavlink2.MAVLink_unknown):
                msg_id = unknown_message_id(msg)
                # The parser returns an unknown id before its signature check: ours, here.
                refused = verifier.check_frame(bytes(msg.get_msgbuf())) if verifier else None
                if refused is not None:
                    self._signing_rejected(source, refused, msg_id)
                elif self._on_unknown is not None:
                    # The owner counts it: it knows whether the sender is its peer.
                    sysid = frame_sender(bytes(msg.get_msgbuf()))[0]
                    self.guarded("on_unknown", self._on_unknown, msg_id, sysid, source)
                else:
                    c.unknown_messages += 1
                    self.log_bad(
                        "unknown",
                        "MAVLink message id %d (not in the dialect) from %s",
                        msg_id,
                        source,
                    )
            else:
                c.messages_in += 1
                valid.append(msg)
        if valid:
            self.guarded("on_messages", self._on_messages, valid, source, t_s)

    def guarded(self, what: str, fn: Callable[..., None], *args: Any) -> None:
        """Call an owner's callback; an exception is counted and logged, never raised."""
        try:
            fn(*args)
        except Exception as exc:  # a failing handler must not take the endpoint down
            self.counts.callback_errors += 1
            self.log_bad("callback", "%s raised %r", what, exc)

    def _signing_rejected(self, source: Address, kind: str, msg_id: int) -> None:
        self.counts.signing_rejected += 1
        self._log_signing(
            f"signing_{kind}",
            "MAVLink signing: dropped %s from %s: %s (logged once per kind; every drop counts "
            "as signing_rejected)",
            message_name(msg_id) or f"message id {msg_id}",
            source,
            kind.replace("_", " "),
        )

    def _bad(self, reason: str, data: bytes, source: Address) -> None:
        if self._on_bad is not None:
            self.guarded("on_bad", self._on_bad, reason, data, source)

    # -- asyncio.DatagramProtocol -----------------------------------------------------------

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        # The selector loop's datagram transport does not subclass DatagramTransport.
        self._transport = cast(asyncio.DatagramTransport, transport)

    def connection_lost(self, exc: Exception | None) -> None:
        self._transport = None

    def datagram_received(self, data: bytes, addr: tuple[Any, ...]) -> None:
        self.receive(data, (str(addr[0]), int(addr[1])))

    def error_received(self, exc: Exception) -> None:
        # ICMP port unreachable while nobody listens yet is normal before the peer starts.
        self.counts.socket_errors += 1
        self.log_bad("socket_error", "MAVLink socket error: %s", exc)
