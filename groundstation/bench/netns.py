"""Hosts of a lab as Linux network namespaces (``ip netns``, veth pairs; needs root, as CI has).

The lab's topology (:data:`LINKS`, :data:`RADIO`): each host namespace has one /30 link
(``lan``) to the ``router`` namespace and no default route, and the router namespace forwards
nothing (``net.ipv4.ip_forward = 0``), so a host reaches only the router's namespace; a second
point-to-point link (``radio``, MAVLink UDP only) joins the ``mocap`` and ``gs`` hosts, as a
vehicle's telemetry radio would. zenoh traffic crosses the router namespace only through a zenoh
router listening there (:func:`router_calibration` points a host's mocap.toml at it).

Used by the namespace end-to-end test (tests/e2e/test_router_netns.py) and ``groundstation
bench --only router`` (:mod:`groundstation.bench.router_latency`).
"""

from __future__ import annotations

import contextlib
import os
import re
import shutil
import signal
import subprocess
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from groundstation.errors import BenchError

NS_PREFIX = "gsn"
"""Namespaces made here are named ``gsn<pid>-<role>`` (the pid of the process that made them)."""
ROUTER_PORT = 7447
"""The zenoh router's port (zenohd's)."""

# Addresses: one /30 per link; .1 the router's end of a LAN link.
LINKS = {
    "mocap": ("10.71.1.1", "10.71.1.2"),
    "gs": ("10.71.2.1", "10.71.2.2"),
    "viewer": ("10.71.3.1", "10.71.3.2"),
}
"""Host role -> (the router namespace's address on its link, the host's address)."""
RADIO = ("10.71.9.1", "10.71.9.2")
"""The MAVLink radio link: (the mocap host's end, the ground station's end)."""


def netns_unavailable() -> str | None:
    """None if this process may make network namespaces, else why not (one line)."""
    if shutil.which("ip") is None:
        return "the ip command (iproute2) is missing"
    if os.geteuid() != 0:
        return "ip netns needs root (CI runs as root)"
    return None


def _ip(*args: str) -> None:
    done = subprocess.run(["ip", *args], capture_output=True, timeout=10, text=True)
    if done.returncode != 0:
        raise BenchError(f"ip {' '.join(args)}: {done.stderr.strip() or done.returncode}")


def delete_orphans() -> None:
    """Delete namespaces named ``gsn<pid>-<role>`` whose process ``pid`` is gone: left by a run
    that was killed before its clean-up ran."""
    listed = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True, timeout=10)
    for line in listed.stdout.splitlines():
        m = re.fullmatch(rf"{NS_PREFIX}(\d+)-([a-z0-9]+)", line.split(" ")[0])
        if m is not None and not Path(f"/proc/{m.group(1)}").exists():
            subprocess.run(["ip", "netns", "delete", m.group(0)], capture_output=True, timeout=10)


@dataclass
class Hosts:
    """The namespaces; ``ns[role]`` is the namespace's name. Processes in ``procs`` are stopped
    (SIGINT, then killed) when :func:`lab_hosts` exits."""

    ns: dict[str, str]
    procs: list[subprocess.Popen[bytes]] = field(default_factory=list)

    def exec_args(self, role: str, *cmd: str) -> list[str]:
        """``cmd`` run in ``role``'s namespace (``ip netns exec`` execs it: the pid is its)."""
        return ["ip", "netns", "exec", self.ns[role], *cmd]

    def run(self, role: str, *cmd: str) -> str:
        """Run ``cmd`` in ``role``'s namespace to completion; its stdout."""
        out = subprocess.run(
            self.exec_args(role, *cmd), check=True, capture_output=True, timeout=10, text=True
        )
        return out.stdout

    def spawn(
        self, role: str, cmd: Sequence[str], out: Path, err: Path, cwd: Path | None = None
    ) -> subprocess.Popen[bytes]:
        """Start ``cmd`` in ``role``'s namespace, stdout/stderr to files; stopped at exit."""
        with out.open("wb") as fo, err.open("wb") as fe:
            p = subprocess.Popen(self.exec_args(role, *cmd), cwd=cwd, stdout=fo, stderr=fe)
        self.procs.append(p)
        return p

    def listening(self, role: str, addr: str, port: int) -> bool:
        """Whether a TCP socket listens on addr:port in ``role``'s namespace (``ss``)."""
        return f"{addr}:{port} " in self.run(role, "ss", "-Htln")


def _stop_all(procs: Sequence[subprocess.Popen[bytes]]) -> None:
    for p in reversed(procs):
        if p.poll() is None:
            p.send_signal(signal.SIGINT)
            try:
                p.wait(timeout=8.0)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(timeout=5.0)


@contextlib.contextmanager
def lab_hosts(roles: Sequence[str], *, radio: bool = True) -> Iterator[Hosts]:
    """Make the namespaces ``roles`` with the lab's links (a ``router`` role gets a LAN link to
    every other role in :data:`LINKS`; ``radio`` joins ``mocap`` and ``gs``); loopback up in
    each. A role outside :data:`LINKS` and not ``router`` is a lone namespace (loopback only).
    On every exit the processes started through the hosts are stopped and the namespaces (with
    their veth ends) deleted. BenchError if a namespace or link cannot be made."""
    why = netns_unavailable()
    if why is not None:
        raise BenchError(f"network namespaces unavailable: {why}")
    delete_orphans()
    tag = f"{NS_PREFIX}{os.getpid()}"
    h = Hosts({role: f"{tag}-{role}" for role in roles})
    made: list[str] = []
    try:
        for name in h.ns.values():
            _ip("netns", "add", name)
            made.append(name)
            _ip("-n", name, "link", "set", "lo", "up")
        if "router" in h.ns:
            r = h.ns["router"]
            h.run("router", "sysctl", "-q", "-w", "net.ipv4.ip_forward=0")
            for role, (r_addr, h_addr) in LINKS.items():
                if role not in h.ns:
                    continue
                _ip("-n", r, "link", "add", f"to-{role}", "type", "veth", "peer", "name", "lan",
                    "netns", h.ns[role])  # fmt: skip
                _ip("-n", r, "addr", "add", f"{r_addr}/30", "dev", f"to-{role}")
                _ip("-n", r, "link", "set", f"to-{role}", "up")
                _ip("-n", h.ns[role], "addr", "add", f"{h_addr}/30", "dev", "lan")
                _ip("-n", h.ns[role], "link", "set", "lan", "up")
        if radio and "mocap" in h.ns and "gs" in h.ns:
            _ip("-n", h.ns["mocap"], "link", "add", "radio", "type", "veth", "peer", "name",
                "radio", "netns", h.ns["gs"])  # fmt: skip
            for role, addr in (("mocap", RADIO[0]), ("gs", RADIO[1])):
                _ip("-n", h.ns[role], "addr", "add", f"{addr}/30", "dev", "radio")
                _ip("-n", h.ns[role], "link", "set", "radio", "up")
        yield h
    finally:
        _stop_all(h.procs)
        for name in made:
            # Deleting a namespace deletes its veth ends (and so their peers).
            subprocess.run(["ip", "netns", "delete", name], capture_output=True, timeout=10)


def router_calibration(src: Path, dst: Path, role: str, port: int = ROUTER_PORT) -> Path:
    """A copy of calibration directory ``src`` at ``dst`` whose mocap.toml is a zenoh client of
    the router from ``role``'s side (``connect`` the router's end of its link, ``listen = []``,
    multicast scouting off). BenchError if mocap.toml has no [zenoh] table."""
    shutil.copytree(src, dst)
    mocap = dst / "mocap.toml"
    text = mocap.read_text()
    head, sep, rest = text.partition("[zenoh]\n")
    if not sep:
        raise BenchError(f"{mocap}: no [zenoh] table to point at the router")
    nxt = rest.find("\n[")
    body = (
        'mode = "client"\n'
        f'connect = ["tcp/{LINKS[role][0]}:{port}"]\n'
        "listen = []\n"
        "multicast_scouting = false\n"
    )
    mocap.write_text(head + sep + body + rest[nxt + 1 :])
    return dst
