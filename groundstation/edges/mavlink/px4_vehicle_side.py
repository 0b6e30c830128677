"""The *vehicle* side of a PX4 MAVLink link over UDP: what the mock vehicle speaks.

:class:`Px4VehicleLink` behaves like a PX4 SITL MAVLink instance: it binds 14580, sends to
127.0.0.1:14540 until somebody talks to it and from then on to the first address that did (plus
the configured target, de-duplicated), like PX4's ``mavlink_main.cpp`` with a broadcast partner.
It can impair itself (link down, packet loss, fixed delay) so the mock can play a bad radio.
Messages are the dataclasses of ``vehicle_messages.py`` (re-exported here), mapped to pymavlink
by ``vehicle_codec.py``; the socket, framing and counters are the shared ``udp.py`` endpoint.
"""

from __future__ import annotations

import asyncio
import logging
import math
import random
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any

from groundstation.edges.mavlink.signing import SigningKey
from groundstation.edges.mavlink.udp import (
    Address,
    EndpointCounts,
    MavlinkUdpEndpoint,
    RateLimitedLog,
)
from groundstation.edges.mavlink.vehicle_codec import decode, encode
from groundstation.edges.mavlink.vehicle_messages import (
    AttitudeTargetIn,
    Inbound,
    Outbound,
    Received,
    UnhandledIn,
)

__all__ = [
    "Address",
    "AttitudeTargetIn",
    "Inbound",
    "LinkImpairment",
    "LinkStats",
    "Outbound",
    "Px4VehicleLink",
    "ReceiveHandler",
    "Received",
    "VehicleLinkConfig",
    "decode",
    "encode",
]

_log = logging.getLogger(__name__)

_PX4_SIGNING_LINK_ID = 1
"""PX4 signs with its MAVLink instance number as link id (``MavlinkSignControl::start``); the
offboard-API link of SITL is instance 1 (after the GCS link, 0)."""


@dataclass(frozen=True)
class VehicleLinkConfig:
    """Where the vehicle side listens and whom it talks to (PX4 SITL's offboard-API link)."""

    bind_host: str = "0.0.0.0"
    """Local address to bind."""
    bind_port: int = 14580
    """Local UDP port (PX4 SITL instance 0 binds 14580; 0 = any free port)."""
    target_host: str = "127.0.0.1"
    """Where to send before anybody has talked to us (and always, as well as to the first peer)."""
    target_port: int = 14540
    """Target port (14540 = PX4's offboard-API link; 14550 stays free for a GCS)."""
    system_id: int = 1
    """Our MAVLink system id."""
    component_id: int = 1
    """Our MAVLink component id (1 = autopilot)."""
    signing_key: SigningKey | None = None
    """MAVLink 2 signing, as PX4 with a key provisioned: every message we send is signed, and
    what arrives unsigned or wrongly signed is dropped and counted unless PX4 accepts its id
    unsigned (``signing.UNSIGNED_ALLOWED``). None: signing off (everything accepted)."""


@dataclass(frozen=True)
class LinkImpairment:
    """A bad link, applied to both directions (``down_in`` / ``down_out``: one direction)."""

    down: bool = False
    """Nothing goes out and nothing comes in."""
    down_in: bool = False
    """Nothing comes in (ground -> vehicle lost)."""
    down_out: bool = False
    """Nothing goes out (vehicle -> ground lost)."""
    loss: float = 0.0
    """Probability that one datagram is dropped, 0..1."""
    delay_s: float = 0.0
    """Fixed extra latency of every datagram, s."""

    def __post_init__(self) -> None:
        if not 0.0 <= self.loss <= 1.0:
            raise ValueError(f"loss = {self.loss}: must be in [0, 1]")
        if not (math.isfinite(self.delay_s) and self.delay_s >= 0.0):
            raise ValueError(f"delay_s = {self.delay_s}: must be finite and >= 0")


@dataclass
class LinkStats(EndpointCounts):
    """Counters of a :class:`Px4VehicleLink` (read :meth:`Px4VehicleLink.stats`)."""

    dropped_in: int = 0
    """Datagrams dropped on arrival by the impairment."""
    dropped_out: int = 0
    """Messages dropped on sending by the impairment."""
    unhandled: dict[str, int] = field(default_factory=dict)
    """Valid messages nobody acts on, by name."""


ReceiveHandler = Callable[[Received], None]


class Px4VehicleLink(MavlinkUdpEndpoint):
    """A PX4-like MAVLink UDP endpoint: ``await open()``, ``send(out)``, ``close()``.

    Inbound messages are decoded and handed to ``on_receive`` on the event loop; a handler that
    raises is logged and counted, never fatal (bad input must not take the vehicle down).
    """

    def __init__(
        self,
        config: VehicleLinkConfig,
        on_receive: ReceiveHandler,
        *,
        clock: Callable[[], float] = time.monotonic,
        seed: int = 0,
        unix_clock: Callable[[], float] = time.time,
    ) -> None:
        self._stats = LinkStats()
        super().__init__(
            system_id=config.system_id,
            component_id=config.component_id,
            on_messages=self._on_messages,
            clock=clock,
            log_bad=RateLimitedLog(_log, logging.DEBUG),
            counts=self._stats,
            signing_key=config.signing_key,
            signing_link_id=_PX4_SIGNING_LINK_ID,
            unix_clock=unix_clock,
        )
        self._config = config
        self._on_receive = on_receive
        self._rng = random.Random(seed)
        self._loop: asyncio.AbstractEventLoop | None = None
        self._peer: Address | None = None
        self._target: Address = (config.target_host, config.target_port)
        self._impairment = LinkImpairment()

    async def open(self, host: str | None = None, port: int | None = None, **kw: Any) -> None:
        """Bind the configured address (raises OSError if the port is taken)."""
        self._loop = asyncio.get_running_loop()
        await super().open(
            self._config.bind_host if host is None else host,
            self._config.bind_port if port is None else port,
            **kw,
        )

    @property
    def peer(self) -> Address | None:
        """The first address that talked to us (PX4 answers only there), or None."""
        return self._peer

    @property
    def impairment(self) -> LinkImpairment:
        """The current impairment."""
        return self._impairment

    def set_impairment(self, impairment: LinkImpairment) -> None:
        """Change the impairment at run time."""
        self._impairment = impairment

    def stats(self) -> LinkStats:
        """A snapshot of the counters."""
        return replace(self._stats, unhandled=dict(self._stats.unhandled))

    def destinations(self) -> list[Address]:
        """Where :meth:`send` sends: the first peer and the configured target, de-duplicated."""
        dests = [self._target]
        if self._peer is not None and self._peer != self._target:
            dests.insert(0, self._peer)
        return dests

    def send(self, out: Outbound) -> None:
        """Encode and send one message to :meth:`destinations` (subject to the impairment)."""
        if not self.is_open:
            return
        data = self.pack(encode(out, self.mav))
        if self._impaired(self._impairment.down_out):
            self._stats.dropped_out += 1
            return
        delay_s = self._impairment.delay_s
        if delay_s > 0.0 and self._loop is not None:
            self._loop.call_later(delay_s, self.transmit, data, self.destinations())
        else:
            self.transmit(data, self.destinations())

    def datagram_received(self, data: bytes, addr: tuple[Any, ...]) -> None:
        if self._impaired(self._impairment.down_in):
            self._stats.datagrams_in += 1
            self._stats.dropped_in += 1
            return
        source: Address = (str(addr[0]), int(addr[1]))
        t_rx = self._clock()
        delay_s = self._impairment.delay_s
        if delay_s > 0.0 and self._loop is not None:
            self._loop.call_later(delay_s, self.receive, data, source, t_rx + delay_s)
        else:
            self.receive(data, source, t_rx)

    def _impaired(self, direction_down: bool) -> bool:
        imp = self._impairment
        return imp.down or direction_down or (imp.loss > 0.0 and self._rng.random() < imp.loss)

    def _on_messages(self, msgs: list[Any], source: Address, t_rx: float) -> None:
        if self._peer is None:
            self._peer = source
        elif source != self._peer:
            self._stats.foreign_address += len(msgs)
        for msg in msgs:
            try:
                inbound = decode(msg)
            except (AttributeError, TypeError, ValueError) as exc:
                self.log_bad(
                    "undecodable", "cannot decode %s from %s: %s", msg.get_type(), source, exc
                )
                inbound = None
            if inbound is None:
                self._stats.bad_data += 1
                continue
            if isinstance(inbound, UnhandledIn):
                unhandled = self._stats.unhandled
                unhandled[inbound.name] = unhandled.get(inbound.name, 0) + 1
            received = Received(t_rx, source, msg.get_srcSystem(), msg.get_srcComponent(), inbound)
            self.guarded(type(inbound).__name__, self._on_receive, received)
