"""Mocap over zenoh 1.x: a subscriber that decodes, gates and transforms poses, and a publisher.

One key per rigid body (``MocapConfig.key_for(body)``, ``mocap/<body>/pose`` by default). Nothing
happens at import or construction: :meth:`MocapSubscriber.start` / :meth:`MocapPublisher.start`
open (or adopt) a session, :meth:`close` ends it; both are context managers. Both sessions are
configured by :func:`build_zenoh_config`, mutual TLS included when mocap.toml has ``[zenoh.tls]``.

Threads: zenoh runs subscriber callbacks on its own threads. :class:`MocapSubscriber` guards its
state with a lock, so :meth:`MocapSubscriber.latest` and :meth:`MocapSubscriber.status` are safe
from any thread (an asyncio task can poll the latest-sample slot). ``on_sample`` runs on zenoh's
thread, or, given ``loop=``, on that asyncio loop (each sample handed over with
``loop.call_soon_threadsafe``; :func:`post_to_loop` does the same for a bare handler).

Nothing raised in a callback is lost: an exception in zenoh's thread (decoding, gating, the
transform) or in ``on_sample`` (on either thread) is caught, counted per kind in
:class:`CallbackErrors` (:attr:`MocapSubscriber.callback_errors`), and logged with its traceback
the first time each kind occurs (later ones at DEBUG). Samples that reach a closed loop are
counted too (:attr:`MocapSubscriber.dropped_after_close`).

Clocks: ``clock`` stamps arrivals for the driver (monotonic in the live service); ``source_clock``
(UNIX time by default, which ROS 2 and gs1 stamps use) is read at arrival to compute each sample's
age for the staleness test. The two are separate because the source's stamps are wall-clock times
from another process or host (keep lab hosts NTP/PTP-synchronised, or staleness is meaningless).
"""

from __future__ import annotations

import asyncio
import json
import logging
import threading
import time
from collections.abc import Callable, Sequence
from types import TracebackType
from typing import Any

import zenoh

from groundstation.config.mocap_config import MocapConfig, ZenohSettings, ZenohTls
from groundstation.core.mocap_frame import MocapFrame
from groundstation.core.mocap_gate import (
    MocapGate,
    MocapGateStatus,
    MocapSample,
    RejectReason,
)
from groundstation.core.signals import FloatArray
from groundstation.edges.mocap_codec import (
    MocapDecodeError,
    PoseCodec,
    RmwAttachment,
    make_codec,
)
from groundstation.errors import GroundstationError

_log = logging.getLogger(__name__)

SampleHandler = Callable[[MocapSample], None]


class ZenohSessionError(GroundstationError, ConnectionError):
    """A zenoh session or declaration could not be made (names mode, endpoints and the cause)."""


def build_zenoh_config(settings: ZenohSettings) -> zenoh.Config:
    """A zenoh.Config with exactly the given mode, endpoints, scouting and TLS.

    ``listen`` is always written, so an empty list really listens nowhere instead of zenoh's
    mode-dependent default (``tcp/[::]:0`` for peers, ``tcp/[::]:7447`` for routers). Both ends
    of the mocap link (the ground station's subscriber, the mock's publisher) are built here.
    """
    cfg = zenoh.Config()
    cfg.insert_json5("mode", json.dumps(settings.mode))
    cfg.insert_json5("connect/endpoints", json.dumps(list(settings.connect)))
    cfg.insert_json5("listen/endpoints", json.dumps(list(settings.listen)))
    cfg.insert_json5("scouting/multicast/enabled", json.dumps(settings.multicast_scouting))
    if settings.tls is not None:
        for key, value in _tls_entries(settings.tls).items():
            cfg.insert_json5(key, json.dumps(value))
    return cfg


def _tls_entries(tls: ZenohTls) -> dict[str, object]:
    """zenoh 1.x ``transport/link/tls`` keys (and the protocol whitelist) for ``tls``.

    Only TLS links are opened or accepted, so an address learnt by gossip never yields a plain
    TCP session. The same identity serves the listener and outgoing connections; with
    ``mutual`` a listener demands a CA-signed certificate (``enable_mtls``) and a connecting
    side presents its own. Server names are always verified against the endpoint's host.
    """
    base = "transport/link/tls/"
    entries: dict[str, object] = {
        "transport/link/protocols": ["tls"],
        base + "root_ca_certificate": str(tls.ca_file),
        base + "listen_certificate": str(tls.identity.cert_file),
        base + "listen_private_key": str(tls.identity.key_file),
        base + "enable_mtls": tls.mutual,
        base + "verify_name_on_connect": True,
    }
    if tls.mutual:
        entries[base + "connect_certificate"] = str(tls.identity.cert_file)
        entries[base + "connect_private_key"] = str(tls.identity.key_file)
    return entries


def open_session(settings: ZenohSettings) -> zenoh.Session:
    """Open a zenoh session; failures raise :class:`ZenohSessionError` with a one-line reason."""
    try:
        return zenoh.open(build_zenoh_config(settings))
    except zenoh.ZError as exc:
        tls = " over TLS" if settings.tls is not None else ""
        raise ZenohSessionError(
            f"cannot open zenoh session{tls} (mode {settings.mode}, connect "
            f"{list(settings.connect)}, listen {list(settings.listen)}): {_one_line(exc)}"
        ) from None


class CallbackErrors:
    """Exceptions caught in callbacks, counted per kind ("<where>: <type>"); thread-safe.

    The first exception of each kind is logged at ERROR with its traceback, later ones at DEBUG,
    so a fault repeated at 120 Hz is seen once and counted always.
    """

    def __init__(self, logger: logging.Logger = _log) -> None:
        self._logger = logger
        self._lock = threading.Lock()
        self._counts: dict[str, int] = {}
        self._dropped = 0

    @property
    def total(self) -> int:
        """Exceptions caught so far."""
        with self._lock:
            return sum(self._counts.values())

    @property
    def by_kind(self) -> dict[str, int]:
        """Exceptions caught so far per kind (a copy)."""
        with self._lock:
            return dict(self._counts)

    @property
    def dropped(self) -> int:
        """Samples dropped because the loop they were posted to had closed."""
        with self._lock:
            return self._dropped

    def record(self, where: str, exc: BaseException) -> None:
        """Count ``exc`` (caught in ``where``) and log it if its kind is new."""
        kind = f"{where}: {type(exc).__name__}"
        with self._lock:
            n = self._counts.get(kind, 0) + 1
            self._counts[kind] = n
        if n == 1:
            self._logger.error(
                "mocap %s raised (counted; further ones logged at DEBUG)",
                where,
                exc_info=(type(exc), exc, exc.__traceback__),
            )
        else:
            self._logger.debug("mocap %s raised again (%d times): %r", where, n, exc)

    def count_dropped(self) -> None:
        """Count a sample that could not be handed over (loop closed)."""
        with self._lock:
            first = self._dropped == 0
            self._dropped += 1
        if first:
            self._logger.info("mocap: loop closed, samples are dropped (counted)")

    def call(self, where: str, handler: SampleHandler, sample: MocapSample) -> None:
        """Run ``handler(sample)``, recording (never raising) what it raises."""
        try:
            handler(sample)
        except Exception as exc:
            self.record(where, exc)


class LoopPoster:
    """An ``on_sample`` handler that runs ``handler`` on ``loop``'s thread instead of zenoh's.

    What ``handler`` raises on the loop is recorded in :attr:`errors`; samples that arrive after
    the loop has closed are counted there as dropped. A :class:`MocapSubscriber` given a poster
    reports the poster's errors as its own.
    """

    def __init__(
        self,
        loop: asyncio.AbstractEventLoop,
        handler: SampleHandler,
        errors: CallbackErrors | None = None,
    ) -> None:
        self._loop = loop
        self._handler = handler
        self.errors = errors if errors is not None else CallbackErrors()
        """Where exceptions and dropped samples are counted."""

    def __call__(self, sample: MocapSample) -> None:
        try:
            self._loop.call_soon_threadsafe(
                self.errors.call, "on_sample handler (loop)", self._handler, sample
            )
        except RuntimeError:
            # call_soon_threadsafe raises RuntimeError once the loop is closed (shutdown).
            self.errors.count_dropped()


def post_to_loop(loop: asyncio.AbstractEventLoop, handler: SampleHandler) -> LoopPoster:
    """Wrap ``handler`` so that it runs on ``loop``'s thread (for ``on_sample``)."""
    return LoopPoster(loop, handler)


class MocapSubscriber:
    """Subscribes to every configured body; decodes, gates, transforms to world and hands over.

    ``on_sample`` (optional) gets each *accepted* sample, on zenoh's thread, or on ``loop``
    if one is given (see module doc). Rejected and malformed samples are counted per body in
    :meth:`status`; exceptions in the callbacks are counted in :attr:`callback_errors`; neither
    is ever raised into zenoh.
    """

    def __init__(
        self,
        config: MocapConfig,
        on_sample: SampleHandler | None = None,
        clock: Callable[[], float] = time.monotonic,
        *,
        source_clock: Callable[[], float] = time.time,
        settings: ZenohSettings | None = None,
        session: zenoh.Session | None = None,
        loop: asyncio.AbstractEventLoop | None = None,
    ) -> None:
        """``settings`` default to ``config.zenoh``; a given ``session`` is used, not closed."""
        self._config = config
        self._on_sample: SampleHandler | None
        if isinstance(on_sample, LoopPoster):
            self._errors = on_sample.errors
            self._on_sample = on_sample
        else:
            self._errors = CallbackErrors()
            self._on_sample = (
                LoopPoster(loop, on_sample, self._errors)
                if loop is not None and on_sample is not None
                else on_sample
            )
        self._clock = clock
        self._source_clock = source_clock
        self._settings = settings if settings is not None else config.zenoh
        self._session = session
        self._owns_session = session is None
        self._codec: PoseCodec = make_codec(
            config.payload_format, ros2_frame_id=config.ros2_frame_id
        )
        self._frame: MocapFrame = config.frame
        self._lock = threading.Lock()
        self._gates = {b: MocapGate(config.gate) for b in config.bodies}
        self._latest: dict[str, MocapSample | None] = dict.fromkeys(config.bodies)
        self._warned: set[tuple[str, RejectReason]] = set()
        self._subscribers: list[Any] = []

    @property
    def bodies(self) -> tuple[str, ...]:
        """The rigid bodies subscribed to."""
        return self._config.bodies

    @property
    def callback_errors(self) -> int:
        """Exceptions caught in the callbacks (zenoh's thread and ``on_sample``), all kinds."""
        return self._errors.total

    @property
    def errors(self) -> CallbackErrors:
        """The callback exceptions per kind, and samples dropped after the loop closed."""
        return self._errors

    @property
    def dropped_after_close(self) -> int:
        """Accepted samples that could not reach the loop because it had closed."""
        return self._errors.dropped

    def start(self) -> None:
        """Open the session (unless one was given) and declare one subscriber per body."""
        if self._subscribers:
            return
        if self._session is None:
            self._session = open_session(self._settings)
        for body in self._config.bodies:
            key = self._config.key_for(body)
            try:
                sub = self._session.declare_subscriber(key, self._make_callback(body))
            except zenoh.ZError as exc:
                self.close()
                raise ZenohSessionError(f"cannot subscribe to {key!r}: {_one_line(exc)}") from None
            self._subscribers.append(sub)

    def close(self) -> None:
        """Undeclare the subscribers and close the session if this object opened it."""
        subs, self._subscribers = self._subscribers, []
        for sub in subs:
            sub.undeclare()
        if self._owns_session and self._session is not None:
            self._session.close()
            self._session = None

    def __enter__(self) -> MocapSubscriber:
        self.start()
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    def latest(self, body: str) -> MocapSample | None:
        """The newest accepted sample of ``body`` (None before the first)."""
        with self._lock:
            return self._latest[body]

    def status(self, body: str) -> MocapGateStatus:
        """Counters, rate and freshness of ``body``'s stream now (read on ``source_clock``)."""
        now = self._source_clock()
        with self._lock:
            return self._gates[body].status(now)

    def reset(self, body: str) -> None:
        """Re-anchor ``body``'s gate (ordering and velocity gate restart at the next sample)."""
        with self._lock:
            self._gates[body].reset()

    def _make_callback(self, body: str) -> Callable[[zenoh.Sample], None]:
        def on_zenoh_sample(zsample: zenoh.Sample) -> None:
            # Nothing may escape into zenoh's thread, where it would be printed or lost.
            try:
                sample = self._handle(body, zsample)
            except Exception as exc:
                self._errors.record(f"{body} sample handling", exc)
                return
            if sample is not None and self._on_sample is not None:
                self._errors.call(f"{body} on_sample handler", self._on_sample, sample)

        return on_zenoh_sample

    def _handle(self, body: str, zsample: zenoh.Sample) -> MocapSample | None:
        """Decode, gate and transform one sample; the accepted sample, or None (counted)."""
        t_arrival = self._clock()
        t_arrival_source = self._source_clock()
        gate = self._gates[body]
        if zsample.kind != zenoh.SampleKind.PUT:
            with self._lock:
                gate.count_malformed()
            self._warn(body, RejectReason.MALFORMED, f"{zsample.kind} sample on {zsample.key_expr}")
            return None
        try:
            d = self._codec.decode(zsample.payload.to_bytes(), check_finite=False)
        except MocapDecodeError as exc:
            with self._lock:
                gate.count_malformed()
            self._warn(body, RejectReason.MALFORMED, str(exc))
            return None
        seq = d.seq if d.seq is not None else _rmw_seq(zsample)
        # Check and store under one lock so that the latest slot follows the gate's order.
        with self._lock:
            verdict = gate.check(d.t_source_s, t_arrival_source, d.p_mocap_m, d.q_mocap_rb)
            if verdict.reason is None:
                p_world_m, q_world_body = self._frame.to_world(d.p_mocap_m, verdict.q_unit)
                sample = MocapSample(
                    body=body,
                    seq=seq,
                    t_source_s=d.t_source_s,
                    t_arrival_s=t_arrival,
                    latency_s=verdict.age_s,
                    p_world_m=p_world_m,
                    q_world_body=q_world_body,
                )
                self._latest[body] = sample
        if verdict.reason is not None:
            detail = f"t_source_s={d.t_source_s!r} age_s={verdict.age_s:.4f}"
            self._warn(body, verdict.reason, detail)
            return None
        return sample

    def _warn(self, body: str, reason: RejectReason, detail: str) -> None:
        with self._lock:
            first = (body, reason) not in self._warned
            self._warned.add((body, reason))
        _log.log(
            logging.WARNING if first else logging.DEBUG,
            "mocap %s: rejected (%s): %s%s",
            body,
            reason.value,
            detail,
            " (further ones logged at DEBUG)" if first else "",
        )


class MocapPublisher:
    """Publishes poses in the configured payload format: the mock vehicle's mocap system.

    ``settings`` default to ``config.zenoh.counterpart()`` (a peer that connects to the ground
    station's listen endpoints); a given ``session`` is used, not closed.
    """

    def __init__(
        self,
        config: MocapConfig,
        *,
        settings: ZenohSettings | None = None,
        session: zenoh.Session | None = None,
        drop_when_congested: bool = True,
    ) -> None:
        """``drop_when_congested=False`` blocks ``publish`` instead (tests that count samples)."""
        self._config = config
        self._settings = settings if settings is not None else config.zenoh.counterpart()
        self._congestion = (
            zenoh.CongestionControl.DROP if drop_when_congested else zenoh.CongestionControl.BLOCK
        )
        self._session = session
        self._owns_session = session is None
        self._codec: PoseCodec = make_codec(
            config.payload_format, ros2_frame_id=config.ros2_frame_id
        )
        self._lock = threading.Lock()
        self._publishers: dict[str, Any] = {}
        self._gid = b"groundstation-mk"  # 16 bytes, rmw_zenoh attachment publisher id

    def start(self) -> None:
        """Open the session (unless one was given) and declare a publisher per configured body."""
        if self._session is None:
            self._session = open_session(self._settings)
        for body in self._config.bodies:
            self._publisher(body)

    def close(self) -> None:
        """Undeclare the publishers and close the session if this object opened it."""
        with self._lock:
            pubs, self._publishers = self._publishers, {}
        for pub in pubs.values():
            pub.undeclare()
        if self._owns_session and self._session is not None:
            self._session.close()
            self._session = None

    def __enter__(self) -> MocapPublisher:
        self.start()
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    def wait_for_subscribers(self, timeout_s: float, bodies: Sequence[str] | None = None) -> bool:
        """Block until every body's key has a matching subscriber, or ``timeout_s`` passes."""
        deadline = time.monotonic() + timeout_s
        names = tuple(bodies) if bodies is not None else self._config.bodies
        while True:
            if all(_matching(self._publisher(b)) for b in names):
                return True
            if time.monotonic() >= deadline:
                return False
            time.sleep(0.005)

    def publish(
        self,
        body: str,
        t_source_s: float,
        p_mocap_m: Sequence[float] | FloatArray,
        q_mocap_rb: Sequence[float] | FloatArray,
        seq: int,
    ) -> None:
        """Send one pose of ``body`` (mocap frame, rigid-body attitude (w, x, y, z)).

        ``t_source_s`` is the exposure time on the source clock (UNIX time). In ros2 format the
        sample carries rmw_zenoh's attachment (``seq``, the stamp in ns, a fixed GID), so ROS 2
        subscribers over rmw_zenoh accept it. Non-finite values are sent as they are (faults).
        """
        payload = self._codec.encode(seq, t_source_s, p_mocap_m, q_mocap_rb)
        pub = self._publisher(body)
        if self._codec.payload_format == "ros2":
            att = RmwAttachment(seq, round(t_source_s * 1e9), self._gid).encode()
            pub.put(payload, attachment=att)
        else:
            pub.put(payload)

    def publish_raw(self, body: str, payload: bytes) -> None:
        """Send arbitrary bytes on ``body``'s key (fault injection: malformed payloads)."""
        self._publisher(body).put(payload)

    def _publisher(self, body: str) -> Any:
        with self._lock:
            pub = self._publishers.get(body)
            if pub is not None:
                return pub
            if self._session is None:
                raise RuntimeError("MocapPublisher.start() has not been called")
            key = self._config.key_for(body)
            if "*" in key or "$" in key:
                raise ZenohSessionError(
                    f"cannot publish on {key!r}: publish keys take no wildcards"
                )
            try:
                # express: send at once instead of batching (latency); DROP by default: a late
                # pose is worthless, so the mock's loop is never blocked by a congested link.
                pub = self._session.declare_publisher(
                    key, express=True, congestion_control=self._congestion
                )
            except zenoh.ZError as exc:
                raise ZenohSessionError(f"cannot publish on {key!r}: {_one_line(exc)}") from None
            self._publishers[body] = pub
            return pub


def _matching(publisher: Any) -> bool:
    # The stub says bool, zenoh 1.x returns a MatchingStatus object (always truthy).
    status = publisher.matching_status
    return bool(getattr(status, "matching", status))


def _rmw_seq(zsample: zenoh.Sample) -> int | None:
    att = zsample.attachment
    if att is None:
        return None
    try:
        return RmwAttachment.decode(att.to_bytes()).seq
    except MocapDecodeError:
        return None


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split())
