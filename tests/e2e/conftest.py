"""End-to-end rig: ``groundstation mock`` and ``groundstation fly`` as real subprocesses.

Real zenoh sessions on loopback, real UDP, the wall clock; nothing is faked. Every test gets its
own calibration directory (a copy of ./calibration whose mocap.toml listens on a free zenoh port)
and its own free MAVLink and control ports, so tests never meet PX4 SITL or each other. Every
wait is bounded; every process is killed at teardown.

Side by side (``pytest -n 2 --dist loadgroup``, as ``make test`` runs this directory; the tests
flying several labs at once on one worker, :data:`SEVERAL_LABS`): each xdist worker draws its
labs' ports from its own share of 20000 up to the kernel's ephemeral ports (``worker_ports``),
so two workers never pick the same port between a probe and the bind, and no socket the kernel
numbers itself (a connect, an unbound sendto) takes one. Nothing else is shared: zenoh sessions
connect only to named endpoints with multicast scouting off (mocap.toml; gossip travels only
over sessions already made), files live in each test's tmp_path, and the namespace test names
its namespaces by the worker's pid.

Scheduling: on a busy host a normal-priority process can wait 100+ ms for a CPU (measured here:
sleep overshoot up to 216 ms on a saturated 2-core machine), which stales the mocap and turns a
flight into a failsafe test. A lab runs the ground station under SCHED_FIFO (``fly
--realtime``), and so does this rig when the OS permits it (root or CAP_SYS_NICE), for both the
mock and ``fly``. ``GS_E2E_REALTIME=0`` turns that off (figures then measure the scheduler);
``=1`` requires it.

Missions are the repository's four kinds, shortened (``mission_file``), with the paper's sigma
off: the mock is started without the mission and applies only its own faults (wind, fan), so
the fast sim that the flights are compared with must fly the same undisturbed mission; the fan
trial gets the mission's fan on the mock through the control channel when the trial starts.
"""

from __future__ import annotations

import contextlib
import itertools
import math
import os
import re
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest

from groundstation.bench.fleet import free_port_block
from groundstation.config.calibration_copy import make_calibration_dir
from groundstation.config.mission_loader import load_mission
from groundstation.edges.mcap_log import LogData, read_log
from groundstation.edges.realtime import (
    DEFAULT_PRIORITY,
    realtime_permitted,
    set_policy_all_threads,
)
from groundstation.mock.service import control_request

REPO = Path(__file__).resolve().parents[2]
RT_PRIORITY = DEFAULT_PRIORITY
"""SCHED_FIFO priority of the processes a test starts: fly --realtime's."""


def _realtime_wanted() -> bool:
    mode = os.environ.get("GS_E2E_REALTIME", "auto")
    if mode == "0":
        return False
    ok = realtime_permitted()
    if mode == "1" and not ok:
        raise RuntimeError("GS_E2E_REALTIME=1 but SCHED_FIFO is not permitted here")
    return ok


REALTIME = _realtime_wanted()


def _to_fifo(pid: int) -> None:
    """Every thread of process ``pid`` to SCHED_FIFO (after its set-up: numba compiling the
    physics on a fresh machine is seconds of CPU that must not run at RT priority)."""
    set_policy_all_threads(os.SCHED_FIFO, RT_PRIORITY, pid)


SEVERAL_LABS = "several_labs"
"""xdist group of the tests that fly several labs (or a fleet) at once."""


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """A test that makes its labs itself (``new_lab`` without ``lab``) flies several at once:
    such tests share one xdist worker (``--dist loadgroup``), one after another. Three labs are
    about a core of SCHED_FIFO processes; two such tests together on a 2-core machine would
    starve every normal-priority process, a mock starting up among them."""
    for item in items:
        names = getattr(item, "fixturenames", ())
        if "new_lab" in names and "lab" not in names:
            item.add_marker(pytest.mark.xdist_group(SEVERAL_LABS))


# ------------------------------------------------------------------------------ missions

_COMMON = """[geofence]
min_m = [-1.8, -1.8, 0.0]
max_m = [1.8, 1.8, 2.0]

[disturbance]
paper_sigma = false
"""

FAN: dict[str, Any] = {
    "position_m": (-1.5, 0.0, 1.0),
    "direction": (1.0, 0.0, 0.0),
    "force_n": 0.15,
    "reference_distance_m": 1.0,
    "spread_deg": 20.0,
    "gust_fraction": 0.3,
    "gust_time_constant_s": 0.5,
    "start_s": 2.0,
}
"""The repository's fan (missions/fan.toml), switched on 2 s into the trial."""


def _v(x: tuple[float, ...]) -> str:
    return "[" + ", ".join(repr(float(c)) for c in x) + "]"


def mission_text(kind: str, rate_hz: float = 30.0) -> str:
    """The repository's mission of ``kind``, shortened for real time, without paper sigma."""
    head = f'[mission]\nname = "{kind}"\nkind = "{kind}"\nrate_hz = {rate_hz}\nyaw_deg = 0.0\n'
    if kind == "takeoff":
        return (
            head
            + "duration_s = 6.0\n\n"
            + _COMMON
            + ("\n[takeoff]\nstart_m = [0.0, 0.0]\nheight_m = 1.0\n")
        )
    if kind == "point_to_point":
        wps = [((-0.5, 0.0, 1.0), 1.5), ((0.5, 0.0, 1.0), 4.0), ((-0.5, 0.0, 1.0), 4.0)]
        body = "\n[point_to_point]\n"
        for p, hold in wps:
            body += f"[[point_to_point.waypoints]]\nposition_m = {_v(p)}\nhold_s = {hold}\n"
        return head + "\n" + _COMMON + body
    if kind == "circle":
        return (
            head
            + "\n"
            + _COMMON
            + (
                "\n[circle]\ncenter_m = [0.0, 0.0]\nradius_m = 0.8\nheight_m = 1.0\n"
                "speed_mps = 0.5\nlaps = 0.5\nramp_s = 2.0\nstart_s = 0.5\n"
            )
        )
    if kind == "fan":
        fan = "\n[disturbance.fan]\n" + "".join(
            f"{k} = {_v(v) if isinstance(v, tuple) else v}\n" for k, v in FAN.items()
        )
        return (
            head + "duration_s = 8.0\n\n" + _COMMON + fan + "\n[fan]\nhover_m = [0.0, 0.0, 1.0]\n"
        )
    if kind == "hover":
        return (
            f'[mission]\nname = "hover"\nkind = "fan"\nrate_hz = {rate_hz}\nyaw_deg = 0.0\n'
            "duration_s = 12.0\n\n" + _COMMON + "\n[fan]\nhover_m = [0.0, 0.0, 1.0]\n"
        )
    raise ValueError(f"unknown mission kind {kind!r}")


def mission_file(directory: Path, kind: str, rate_hz: float = 30.0) -> Path:
    """Write :func:`mission_text` to ``directory``/<kind>.toml (validated by loading it)."""
    path = directory / f"{kind}.toml"
    path.write_text(mission_text(kind, rate_hz))
    load_mission(path)
    return path


def mock_fan_fault(mock_t_s: float) -> dict[str, Any]:
    """The mission's fan as a mock fault table; its start on the mock's clock."""
    return {
        "position_world_m": list(FAN["position_m"]),
        "direction_world": list(FAN["direction"]),
        "force_n": FAN["force_n"],
        "reference_distance_m": FAN["reference_distance_m"],
        "spread_rad": math.radians(float(FAN["spread_deg"])),
        "gust_fraction": FAN["gust_fraction"],
        "gust_time_constant_s": FAN["gust_time_constant_s"],
        "start_s": mock_t_s,
    }


# ------------------------------------------------------------------------------ processes


def wait_until(what: str, ok: Callable[[], Any], timeout_s: float, every_s: float = 0.05) -> Any:
    """Poll ``ok()`` until it returns something truthy; AssertionError naming ``what`` after
    ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    while True:
        value = ok()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s:.0f} s waiting for {what}")
        time.sleep(every_s)


@dataclass
class Proc:
    """A subprocess with its output in files (no pipe can fill up and block it)."""

    name: str
    popen: subprocess.Popen[bytes]
    out_path: Path
    err_path: Path

    def stderr(self) -> str:
        return self.err_path.read_text(errors="replace")

    def stdout(self) -> str:
        return self.out_path.read_text(errors="replace")

    def wait(self, timeout_s: float) -> int:
        try:
            return self.popen.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            raise AssertionError(
                f"{self.name} did not exit within {timeout_s:.0f} s; stderr tail:\n"
                + "\n".join(self.stderr().splitlines()[-25:])
            ) from None

    def kill(self) -> None:
        if self.popen.poll() is None:
            self.popen.kill()
            with contextlib.suppress(subprocess.TimeoutExpired):
                self.popen.wait(timeout=5.0)

    def stop(self, timeout_s: float = 8.0) -> None:
        """SIGINT, then SIGKILL if it does not go."""
        if self.popen.poll() is None:
            self.popen.send_signal(signal.SIGINT)
            try:
                self.popen.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                self.kill()


@dataclass
class Flight:
    """A running ``groundstation fly``."""

    proc: Proc
    log_path: Path

    def wait_for(self, pattern: str, timeout_s: float) -> re.Match[str]:
        """Wait for a line of fly's log output (stderr) matching ``pattern``."""
        rx = re.compile(pattern)

        def seen() -> re.Match[str] | None:
            m = rx.search(self.proc.stderr())
            if m is None and self.proc.popen.poll() is not None:
                raise AssertionError(
                    f"fly exited ({self.proc.popen.returncode}) before {pattern!r}; stderr:\n"
                    + "\n".join(self.proc.stderr().splitlines()[-25:])
                )
            return m

        return wait_until(f"fly to log {pattern!r}", seen, timeout_s)

    def wait(self, timeout_s: float) -> int:
        return self.proc.wait(timeout_s)

    def trial_started(self) -> bool:
        """fly has logged the trial's start."""
        return "trial_start: " in self.proc.stderr()

    def log(self) -> LogData:
        return read_log(self.log_path)

    def summary(self) -> dict[str, Any]:
        """The JSON ``fly --json`` printed at the end."""
        return fly_summary(self)

    def events(self) -> list[tuple[float, str, str]]:
        """(t_s, kind, message) of the log's events."""
        return events(self.log())

    def max_setpoint_gap_in_offboard(self) -> float:
        """The longest time PX4 went without a setpoint while OFFBOARD and armed, s."""
        return max_setpoint_gap_in_offboard(self.log())


MOCK_ALIGNMENT_ARGS = ("--ekf2-fusion-delay", "3", "--ev-alignment", "1")
"""The mock's shortened EKF2 alignment for the e2e flights (PX4: 30 s + 2 s)."""


@dataclass
class Lab:
    """One test's mock vehicle (or ``vehicles`` of them: ``start_mock("--formation", FILE)``,
    vehicle i on each port + i, PX4 SITL's instance convention), ports and calibration; starts
    ``fly`` against it. The per-vehicle calls take ``vehicle`` = i (default 0)."""

    work: Path
    cal_dir: Path
    gs_port: int
    mock_port: int
    control_port: int
    vehicles: int = 1
    procs: list[Proc] = field(default_factory=list)
    mock: Proc | None = None
    wait_until = staticmethod(wait_until)

    def _spawn(
        self, name: str, args: list[str], preexec_fn: Callable[[], None] | None = None
    ) -> Proc:
        out = self.work / f"{name}-{len(self.procs)}.out"
        err = self.work / f"{name}-{len(self.procs)}.err"
        with open(out, "wb") as fo, open(err, "wb") as fe:
            popen = subprocess.Popen(
                [sys.executable, "-m", "groundstation", *args],
                cwd=REPO,
                stdout=fo,
                stderr=fe,
                preexec_fn=preexec_fn,
            )
        proc = Proc(name, popen, out, err)
        self.procs.append(proc)
        return proc

    def start_mock(self, *extra: str) -> Proc:
        """``groundstation mock`` on this lab's ports; returns once its control channel answers."""
        self.mock = self._spawn(
            "mock",
            [
                "mock",
                "--ports",
                f"{self.mock_port}:{self.gs_port}",
                "--control-port",
                str(self.control_port),
                "--calibration",
                str(self.cal_dir),
                # PX4's 30 s EKF2 alignment shortened to 3 s (+ 1 s convergence) so a flight
                # starts within the service's fixed arming wait; still nonzero, so every flight
                # arms through PX4's refusals first. The land detector keeps PX4's timing.
                *MOCK_ALIGNMENT_ARGS,
                *extra,
            ],
        )

        def answers() -> bool:
            if self.mock is not None and self.mock.popen.poll() is not None:
                raise AssertionError("mock exited at start:\n" + self.mock.stderr())
            try:
                return bool(self.control({"cmd": "status"}, timeout_s=0.5, attempts=1)["ok"])
            except (TimeoutError, ConnectionError):
                return False

        wait_until("the mock's control channel", answers, 30.0, every_s=0.2)
        if REALTIME:
            _to_fifo(self.mock.popen.pid)  # groundstation mock has no --realtime of its own
        return self.mock

    def control(
        self,
        request: dict[str, Any],
        timeout_s: float = 2.0,
        attempts: int = 3,
        vehicle: int = 0,
    ) -> dict[str, Any]:
        """One request on the mock's control channel of ``vehicle`` (UDP: asked again if no
        answer comes)."""
        for i in range(attempts):
            try:
                return control_request(self.control_port + vehicle, request, timeout_s=timeout_s)
            except TimeoutError:
                if i == attempts - 1:
                    raise
        raise AssertionError("unreachable")

    def status(self, vehicle: int = 0) -> dict[str, Any]:
        """The mock's status (PX4 state, true state, counters)."""
        reply = self.control({"cmd": "status"}, vehicle=vehicle)
        assert reply["ok"], reply
        return reply["status"]

    def faults(
        self, changes: dict[str, Any], for_s: float | None = None, vehicle: int = 0
    ) -> dict[str, Any]:
        """Change the mock's faults (for ``for_s`` seconds, or until changed back)."""
        req: dict[str, Any] = {"cmd": "faults", "set": changes}
        if for_s is not None:
            req["for_s"] = for_s
        reply = self.control(req, vehicle=vehicle)
        assert reply["ok"], reply
        return reply

    def mission(self, kind: str, rate_hz: float = 30.0) -> Path:
        """A shortened mission of ``kind`` in this lab's directory (see ``mission_text``)."""
        return mission_file(self.work, kind, rate_hz)

    def fan_on(self) -> None:
        """Give the mock the mission's fan, switching on ``FAN["start_s"]`` from now (call it
        when the trial starts)."""
        self.faults({"fan": mock_fan_fault(self.status()["t_s"] + float(FAN["start_s"]))})

    def fly(
        self,
        mission: Path,
        controller: str = "lqr",
        *extra: str,
        preexec_fn: Callable[[], None] | None = None,
    ) -> Flight:
        """Start ``groundstation fly`` against the mock (auto mode, no dashboard); ``preexec_fn``
        runs in the child before exec (resource limits for the fault matrix)."""
        log_path = self.work / f"fly-{mission.stem}-{controller}-{len(self.procs)}.mcap"
        args = [
            "fly",
            str(mission),
            "--controller",
            controller,
            "--no-dashboard",
            "--calibration",
            str(self.cal_dir),
            "--vehicle",
            f"udpin://127.0.0.1:{self.gs_port}",
            "--log",
            str(log_path),
            "--json",
            *extra,
        ]
        if REALTIME:
            args.append("--realtime")
        return Flight(self._spawn("fly", args, preexec_fn), log_path)

    def wait_landed_disarmed(self, timeout_s: float, vehicle: int = 0) -> dict[str, Any]:
        """Until the mock says disarmed and on the ground; returns that status."""

        def landed() -> dict[str, Any] | None:
            s = self.status(vehicle)
            return s if (not s["armed"] and s["on_ground"]) else None

        return wait_until("the mock to be landed and disarmed", landed, timeout_s, 0.2)

    def close(self) -> None:
        for p in reversed(self.procs):
            if p.name == "fly":
                p.kill()
        for p in self.procs:
            if p.name == "mock":
                p.stop()
        for p in self.procs:
            p.kill()


EPHEMERAL_PORTS = Path("/proc/sys/net/ipv4/ip_local_port_range")
RIG_FIRST_PORT = 20000


@pytest.fixture(scope="session")
def worker_ports() -> range:
    """This xdist worker's share (``PYTEST_XDIST_WORKER`` gwI of ``_COUNT``) of the ports from
    :data:`RIG_FIRST_PORT` up to the first the kernel numbers sockets from; all of it alone."""
    try:
        stop = int(EPHEMERAL_PORTS.read_text().split()[0])
    except (OSError, ValueError, IndexError):
        stop = 32768  # Linux's default first ephemeral port
    count = int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1"))
    index = int(os.environ.get("PYTEST_XDIST_WORKER", "gw0").removeprefix("gw"))
    share = (stop - RIG_FIRST_PORT) // count
    return range(RIG_FIRST_PORT + index * share, RIG_FIRST_PORT + (index + 1) * share)


@pytest.fixture
def new_lab(tmp_path: Path, worker_ports: range) -> Iterator[Callable[..., Lab]]:
    """Makes labs (own calibration copy and free ports each, from ``worker_ports``;
    ``vehicles=N``: N consecutive ports each) in ``tmp_path``/<name>; every process of every
    lab is killed at teardown."""
    import socket

    labs: list[Lab] = []

    def make(name: str, vehicles: int = 1) -> Lab:
        work = tmp_path / name
        work.mkdir()
        cal = make_calibration_dir(
            work / "calibration",
            zenoh_port=free_port_block(1, kind=socket.SOCK_STREAM, within=worker_ports),
            source=REPO / "calibration",
        )
        lab = Lab(
            work=work,
            cal_dir=cal,
            gs_port=free_port_block(vehicles, within=worker_ports),
            mock_port=free_port_block(vehicles, within=worker_ports),
            control_port=free_port_block(vehicles, within=worker_ports),
            vehicles=vehicles,
        )
        labs.append(lab)
        return lab

    try:
        yield make
    finally:
        for lab in labs:
            lab.close()


@pytest.fixture
def lab(new_lab: Callable[[str], Lab]) -> Lab:
    """One lab."""
    return new_lab("lab")


# ------------------------------------------------------------------------------ log checks


def events(log: LogData, ns: str = "") -> list[tuple[float, str, str]]:
    """(t_s, kind, message) of every /events record (``ns``: a fleet vehicle's, "/quad2")."""
    return [(e["t_s"], e["kind"], e["message"]) for e in log.topic(f"{ns}/events")]


def event_times(log: LogData, kind: str, contains: str = "") -> list[float]:
    """Times of the events of ``kind`` whose message contains ``contains``."""
    return [t for t, k, m in events(log) if k == kind and contains in m]


OFFBOARD_MAIN_MODE = 6
ARMED_FLAG = 128


def offboard_armed_windows(log: LogData, ns: str = "", sysid: int = 1) -> list[tuple[float, float]]:
    """Intervals during which the newest vehicle HEARTBEAT said OFFBOARD and armed (``ns``,
    ``sysid``: a fleet vehicle's namespace and system id)."""
    hbs = [
        m
        for m in log.topic(f"{ns}/vehicle/telemetry")
        if m["direction"] == "in"
        and m["name"] == "HEARTBEAT"
        and m["fields"].get("_sysid") == sysid
    ]
    windows: list[tuple[float, float]] = []
    start: float | None = None
    for m in hbs:
        f = m["fields"]
        on = ((int(f["custom_mode"]) >> 16) & 0xFF) == OFFBOARD_MAIN_MODE and bool(
            int(f["base_mode"]) & ARMED_FLAG
        )
        if on and start is None:
            start = m["t_s"]
        elif not on and start is not None:
            windows.append((start, m["t_s"]))
            start = None
    if start is not None and log.end_t_s is not None:
        windows.append((start, log.end_t_s))
    return windows


def setpoint_times(log: LogData, ns: str = "") -> list[float]:
    """When setpoints went on the wire (SET_ATTITUDE_TARGET / SET_POSITION_TARGET_LOCAL_NED)."""
    return [
        m["t_s"]
        for m in log.topic(f"{ns}/vehicle/telemetry")
        if m["direction"] == "out"
        and m["name"] in ("SET_ATTITUDE_TARGET", "SET_POSITION_TARGET_LOCAL_NED")
    ]


def max_setpoint_gap_in_offboard(log: LogData, ns: str = "", sysid: int = 1) -> float:
    """The longest time PX4 went without a setpoint while OFFBOARD and armed, s."""
    sent = setpoint_times(log, ns)
    worst = 0.0
    for a, b in offboard_armed_windows(log, ns, sysid):
        inside = [t for t in sent if a <= t <= b]
        points = [a, *inside, b]
        for t0, t1 in itertools.pairwise(points):
            worst = max(worst, t1 - t0)
    return worst


def fly_summary(flight: Flight) -> dict[str, Any]:
    """The JSON ``fly --json`` printed at the end."""
    import json

    text = flight.proc.stdout()
    return json.loads(text[text.index("{") :])
