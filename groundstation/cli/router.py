"""``groundstation router``: a zenoh router that joins hosts which cannot reach each other.

Examples::

    groundstation router                                   # tcp/0.0.0.0:7447, like zenohd
    groundstation router --listen tcp/10.0.0.1:7447 --status-interval 5
    groundstation router --listen tcp/127.0.0.1:7448 --duration 60 --json

A zenoh session in router mode (eclipse-zenoh 1.x, the same engine as zenohd) with exactly the
given listen endpoints, no outgoing connections and multicast scouting off: nothing joins that
was not pointed at it. The mocap publisher, the ground station and other viewers connect to it
(mocap.toml ``[zenoh]`` ``mode = "client"``, ``connect = ["tcp/<router>:7447"]``,
``listen = []``; README "Hosts joined by a zenoh router"). The session is configured by the one
``build_zenoh_config``.

Every session that opens or closes is printed (remote id, kind, address); ``--json`` prints the
sessions seen at exit. SIGINT/SIGTERM close the session and exit 0. A malformed endpoint or a
port already in use is one line and exit 2.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading
import time
from dataclasses import asdict, dataclass, replace
from typing import Any

import zenoh

from groundstation.config.mocap_config import ZenohSettings, is_endpoint
from groundstation.edges.mocap_zenoh import ZenohSessionError, open_session
from groundstation.errors import UsageError

DEFAULT_LISTEN = "tcp/0.0.0.0:7447"
"""zenohd's port, on every IPv4 address."""


@dataclass(frozen=True)
class SessionSeen:
    """A remote zenoh node that opened a session with the router."""

    zid: str
    """Its zenoh id."""
    whatami: str
    """Its mode: client, peer or router."""
    remote: str
    """The locator it connected from (e.g. ``tcp/10.0.0.2:51234``), or "" if unknown."""
    t_open_s: float
    """When the session opened, s since the router started."""
    t_close_s: float | None
    """When it closed, s since the router started (None: still open)."""


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg,unused-ignore]
    """Add the ``router`` command."""
    p = sub.add_parser(
        "router",
        help="run a zenoh router that joins the mocap, ground-station and viewer hosts",
        description="Run a zenoh router (a zenoh 1.x session in router mode, as zenohd): it "
        "listens on the given endpoints, connects nowhere itself and has multicast scouting "
        "off, so only the hosts pointed at it join. Clients (the ground station's mocap "
        "subscriber, the mocap publisher or bridge) connect with mocap.toml [zenoh] "
        'mode = "client", connect = ["tcp/<router>:7447"], listen = []. Prints every session '
        "that opens or closes; SIGINT/SIGTERM stop it cleanly.",
    )
    p.add_argument(
        "--listen",
        action="append",
        default=None,
        metavar="ENDPOINT",
        help=f"endpoint to listen on, repeatable (default {DEFAULT_LISTEN}, zenohd's port; "
        "e.g. tcp/10.0.0.1:7447 for one interface)",
    )
    p.add_argument(
        "--status-interval",
        type=float,
        default=0.0,
        metavar="S",
        help="print the open sessions every S seconds (default: only opens and closes)",
    )
    p.add_argument("--duration", type=float, default=None, help="stop after this many seconds")
    p.add_argument("--json", action="store_true", help="print the sessions seen as JSON at exit")
    p.set_defaults(func=run)


def router_settings(listen: list[str] | None) -> ZenohSettings:
    """The router's zenoh settings; a malformed endpoint is a UsageError."""
    endpoints = tuple(listen) if listen else (DEFAULT_LISTEN,)
    for e in endpoints:
        if not is_endpoint(e):
            raise UsageError(
                f"--listen {e!r}: not a zenoh endpoint (allowed: <protocol>/<address>, "
                "e.g. tcp/0.0.0.0:7447 or tcp/10.0.0.1:7447)"
            )
        if e.startswith("tls/"):
            raise UsageError(f"--listen {e!r}: the router serves plain tcp/ endpoints only")
    return ZenohSettings(mode="router", connect=(), listen=endpoints, multicast_scouting=False)


class _Sessions:
    """Sessions opened with the router, kept from zenoh's transport-event thread."""

    def __init__(self, t0: float) -> None:
        self._t0 = t0
        self._lock = threading.Lock()
        self._seen: list[SessionSeen] = []
        self._link_dst: dict[str, str] = {}
        """Remote locator per zid from link events: zenoh reports a session's transport and its
        link from different threads, in either order."""

    def on_link(self, event: Any) -> None:
        """A link opened: its address completes its session, printed once both are known."""
        if event.kind != zenoh.SampleKind.PUT:
            return
        zid, dst = str(event.link.zid), str(event.link.dst)
        with self._lock:
            self._link_dst[zid] = dst
            s = self._complete(zid)
        if s is not None:
            self._print("opened", s)

    def on_transport(self, event: Any) -> None:
        tr = event.transport
        zid, now = str(tr.zid), time.monotonic() - self._t0
        with self._lock:
            if event.kind == zenoh.SampleKind.PUT:
                self._seen.append(SessionSeen(zid, str(tr.whatami).lower(), "", now, None))
                opened = self._complete(zid)
            else:
                opened = None
                self._link_dst.pop(zid, None)
                for i, old in enumerate(self._seen):
                    if old.zid == zid and old.t_close_s is None:
                        self._seen[i] = closed = replace(old, t_close_s=now)
                        break
                else:
                    return
        if opened is not None:
            self._print("opened", opened)
        elif event.kind != zenoh.SampleKind.PUT:
            self._print("closed", closed)

    def _complete(self, zid: str) -> SessionSeen | None:
        """The open session of ``zid`` given its link's address, if both are known now (call
        with the lock held)."""
        dst = self._link_dst.get(zid)
        if dst is None:
            return None
        for i, old in enumerate(self._seen):
            if old.zid == zid and old.t_close_s is None and not old.remote:
                self._seen[i] = s = replace(old, remote=dst)
                return s
        return None

    def _print(self, verb: str, s: SessionSeen) -> None:
        t = s.t_open_s if s.t_close_s is None else s.t_close_s
        print(
            f"groundstation router: t={t:.1f}s session {verb}: {s.whatami} {s.zid} {s.remote}",
            file=sys.stderr,
            flush=True,
        )

    def snapshot(self) -> list[SessionSeen]:
        with self._lock:
            return list(self._seen)


def run(args: argparse.Namespace) -> int:
    """Run the router until SIGINT/SIGTERM (or ``--duration``)."""
    settings = router_settings(args.listen)
    for flag, value in (("--status-interval", args.status_interval), ("--duration", args.duration)):
        if value is not None and not (0.0 <= value < 1e7):
            raise UsageError(f"{flag} {value}: must be a number of seconds >= 0")
    stop = threading.Event()
    previous = {
        sig: signal.signal(sig, lambda _s, _f: stop.set())
        for sig in (signal.SIGINT, signal.SIGTERM)
    }
    t0 = time.monotonic()
    sessions = _Sessions(t0)
    try:
        try:
            session = open_session(settings)
        except ZenohSessionError as exc:
            raise UsageError(_open_failure(settings, str(exc))) from None
        try:
            transports = session.info.declare_transport_events_listener(
                sessions.on_transport, history=True
            )
            links = session.info.declare_link_events_listener(sessions.on_link, history=True)
            print(
                f"groundstation router: zenoh router {session.zid()} listening on "
                f"{', '.join(settings.listen)}; multicast scouting off",
                file=sys.stderr,
                flush=True,
            )
            _wait(stop, args, sessions, t0)
            transports.undeclare()
            links.undeclare()
        finally:
            session.close()
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    seen = sessions.snapshot()
    if args.json:
        out = {
            "listen": list(settings.listen),
            "uptime_s": time.monotonic() - t0,
            "sessions": [asdict(s) for s in seen],
        }
        print(json.dumps(out))
    else:
        print(f"groundstation router: stopped; {len(seen)} sessions seen")
    return 0


def _wait(stop: threading.Event, args: argparse.Namespace, sessions: _Sessions, t0: float) -> None:
    deadline = None if args.duration is None else t0 + args.duration
    interval = args.status_interval if args.status_interval > 0 else None
    while not stop.is_set():
        timeout = interval if interval is not None else 0.5
        if deadline is not None:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return
            timeout = min(timeout, remaining)
        if stop.wait(timeout):
            return
        if interval is not None:
            now = [s for s in sessions.snapshot() if s.t_close_s is None]
            print(
                f"groundstation router: t={time.monotonic() - t0:.1f}s {len(now)} open sessions"
                + "".join(f"; {s.whatami} {s.remote or s.zid}" for s in now),
                file=sys.stderr,
                flush=True,
            )


def _open_failure(settings: ZenohSettings, reason: str) -> str:
    """One line for a session that would not open (a busy port named as such)."""
    where = ", ".join(settings.listen)
    if "Address already in use" in reason:
        return f"--listen {where}: the address is already in use (another router or zenohd?)"
    if "Cannot assign requested address" in reason:
        return f"--listen {where}: no interface of this host has that address"
    # zenoh's own message names the source file it came from; the cause comes before " at /".
    return f"--listen {where}: cannot listen: {reason.split(' at /')[0]}"
