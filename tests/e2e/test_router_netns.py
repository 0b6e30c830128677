"""Hosts joined by a zenoh router: mocap, ground station and a dashboard viewer in network
namespaces of their own, a take-off flown across them.

Topology (``ip netns``, veth pairs made inside the namespaces; CI runs as root; the lab
topology of groundstation/bench/netns.py, which ``groundstation bench --only router`` flies too)::

    mocap  (mock vehicle + its mocap publisher) --lan-- router --lan-- gs (groundstation fly)
       \\______________ radio (MAVLink UDP only) ________________/       |
    viewer (headless Chromium) --lan-- router                           |

Each host has one /30 link to the ``router`` namespace and no default route, and the router
namespace forwards nothing (``net.ipv4.ip_forward = 0``): a host reaches only the router's
namespace. zenoh traffic goes through ``groundstation router`` there: fly's mocap.toml is a
client (``connect`` the router, ``listen = []``), the mock's publisher a peer connecting to the
router, multicast scouting off on every session. MAVLink UDP is the vehicle's telemetry radio: a
point-to-point link between the mocap and gs namespaces that carries nothing else (no zenoh
session listens or connects on it). The dashboard listens on the station's loopback, as fly
always binds it; the viewer reaches it through two plain TCP relays (this file run as a script):
one on the router host (its viewer-side address -> the station), one on the station (its LAN
address -> its loopback), as a lab's jump host and ``ssh -L`` would carry it.

Latency through the router (``E2E_P99_BOUND_MS``): pose publish -> setpoint on the wire, per
setpoint, from fly's log: the pose's age at arrival (UNIX clock, the one clock all namespaces
share, minus the mock's emulated exposure latency) + arrival -> setpoint sent (monotonic); the
one definition the bench measures too (``router_latency.trial_latencies_ms``).

The command itself on loopback: a client and a peer joined through it, SIGTERM's clean exit
with its JSON, and one-line refusals (exit 2) of a malformed endpoint, a busy port and an
address no interface has.
"""

from __future__ import annotations

import dataclasses
import inspect
import json
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pytest

# The loopback flights' tolerances and sim comparison (imported by basename: pytest's default
# import mode puts tests/e2e on sys.path).
from test_flights import TOL, assert_close, sim_metrics

from groundstation.analysis.trial import analyze_log
from groundstation.bench.netns import (
    LINKS,
    RADIO,
    ROUTER_PORT,
    Hosts,
    lab_hosts,
    netns_unavailable,
    router_calibration,
)
from groundstation.bench.router_latency import (
    CONTROLLER,
    MAVLINK_GS_PORT,
    MAVLINK_VEHICLE_PORT,
    log_latencies_ms,
)
from groundstation.config.mission_loader import load_mission
from groundstation.config.mocap_config import ZenohSettings, parse_mocap_config
from groundstation.edges.mcap_log import read_log
from groundstation.edges.mocap_zenoh import MocapPublisher, MocapSubscriber
from groundstation.edges.ports import free_port
from groundstation.edges.realtime import (
    DEFAULT_PRIORITY,
    realtime_permitted,
    set_policy_all_threads,
)
from groundstation.mock.service import MockMocapConfig

if TYPE_CHECKING:
    from conftest import Lab

pytestmark = [pytest.mark.e2e, pytest.mark.timeout(180)]

REPO = Path(__file__).resolve().parents[2]
TOOLS = Path(__file__).with_name("netns_tools.py")
"""The relay and the dashboard viewer, run as scripts inside the namespaces."""
RT_PRIORITY = DEFAULT_PRIORITY
"""SCHED_FIFO priority of the processes a test starts: fly --realtime's."""
DASHBOARD_PORT = 8080
RELAY_PORT = 8081
COM_OF_LOSS_T_S = 1.0
"""The mock's (and the lab's) offboard-loss timeout."""

E2E_P50_BOUND_MS = 5.0
E2E_P99_BOUND_MS = 20.0
"""Median and p99 of pose publish -> setpoint sent through the router. On loopback the same
path (``groundstation bench --only e2e --ticks 300``, this 2-core host under load, SCHED_FIFO,
30 Hz ticks on the mocap) measured p50 1.18 ms and p99 1.76 ms (publish -> arrival at the mock);
the router adds two TCP hops over veth and its own forwarding, tens of microseconds each. Six
runs of this test measured p50 1.26-1.68 ms and p99 1.67-8.62 ms (one scheduling spike of the
loaded host: max 14.7 ms). The median bound is the router's cost with room for the load; the
p99 bound catches a systematic stall (batching, a starved router) and stays well under the
mocap gate's 50 ms staleness limit, past which poses would be refused."""

ROLES = ("router", "mocap", "gs", "viewer")


@pytest.fixture
def hosts() -> Iterator[Hosts]:
    """Makes the namespaces and links; deletes them (and stops what ran there) on every exit."""
    why = netns_unavailable()
    if why is not None:
        pytest.fail(f"network namespaces unavailable: {why}")
    with lab_hosts(ROLES) as h:
        yield h


def _spawn(h: Hosts, role: str, work: Path, name: str, *cmd: str) -> subprocess.Popen[bytes]:
    return h.spawn(role, cmd, work / f"{name}.out", work / f"{name}.err", cwd=REPO)


def _gs(h: Hosts, role: str, work: Path, name: str, *args: str) -> subprocess.Popen[bytes]:
    return _spawn(h, role, work, name, sys.executable, "-m", "groundstation", *args)


def _text(work: Path, name: str, stream: str = "err") -> str:
    return (work / f"{name}.{stream}").read_text(errors="replace")


def _wait_for(what: str, ok: Any, timeout_s: float, every_s: float = 0.1) -> Any:
    deadline = time.monotonic() + timeout_s
    while True:
        v = ok()
        if v:
            return v
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s:.0f} s waiting for {what}")
        time.sleep(every_s)


def _stop(p: subprocess.Popen[bytes], timeout_s: float = 10.0) -> int:
    if p.poll() is None:
        p.send_signal(signal.SIGINT)
    return p.wait(timeout=timeout_s)


@pytest.mark.alone  # asserts the latency through the router (p50, p99): no other flight beside it
def test_a_take_off_across_namespaces_joined_only_by_the_zenoh_router(
    hosts: Hosts, lab: Lab
) -> None:
    h, work = hosts, lab.work
    realtime = realtime_permitted()
    cal_mocap = router_calibration(lab.cal_dir, work / "cal-mocap", "mocap")
    cal_gs = router_calibration(lab.cal_dir, work / "cal-gs", "gs")

    # Isolation first: no host has a route beyond its own links, the router forwards nothing.
    assert h.run("router", "sysctl", "-n", "net.ipv4.ip_forward").strip() == "0"
    for role in ("mocap", "gs", "viewer"):
        routes = h.run(role, "ip", "-4", "route", "show")
        assert "default" not in routes and "via" not in routes, (role, routes)

    router = _gs(h, "router", work, "router", "router", "--listen",
                 f"tcp/0.0.0.0:{ROUTER_PORT}", "--json")  # fmt: skip
    _wait_for("the router to listen", lambda: "listening on" in _text(work, "router"), 30.0)
    assert router.poll() is None, _text(work, "router")
    if realtime:
        # The router host is a machine of its own in a lab; here it shares two cores with a
        # software-rendering browser, and every pose crosses it.
        set_policy_all_threads(os.SCHED_FIFO, RT_PRIORITY, router.pid)

    mock = _gs(h, "mocap", work, "mock", "mock",
               "--ports", f"{MAVLINK_VEHICLE_PORT}:{MAVLINK_GS_PORT}",
               "--target-host", RADIO[1], "--calibration", str(cal_mocap),
               "--ekf2-fusion-delay", "3", "--ev-alignment", "1", "--json")  # fmt: skip
    _wait_for("the mock to start", lambda: "groundstation mock: MAVLink" in _text(work, "mock"), 30)
    if realtime:
        set_policy_all_threads(os.SCHED_FIFO, RT_PRIORITY, mock.pid)

    # The station's relay listens on its LAN address (the router's side), not on the radio.
    _spawn(h, "gs", work, "relay-gs", sys.executable, str(TOOLS), "relay", LINKS["gs"][1],
           str(RELAY_PORT), "127.0.0.1", str(DASHBOARD_PORT))  # fmt: skip
    _spawn(h, "router", work, "relay-router", sys.executable, str(TOOLS), "relay",
           LINKS["viewer"][0], str(DASHBOARD_PORT), LINKS["gs"][1], str(RELAY_PORT))  # fmt: skip

    mission = lab.mission("takeoff")
    log_path = work / "fly-takeoff.mcap"
    fly_args = ["fly", str(mission), "--controller", CONTROLLER, "--calibration", str(cal_gs),
                "--vehicle", f"udpin://0.0.0.0:{MAVLINK_GS_PORT}", "--log", str(log_path),
                "--dashboard-port", str(DASHBOARD_PORT), "--json"]  # fmt: skip
    if realtime:
        fly_args.append("--realtime")
    fly = _gs(h, "gs", work, "fly", *fly_args)

    for role, addr, port in (
        ("gs", LINKS["gs"][1], RELAY_PORT),
        ("router", LINKS["viewer"][0], DASHBOARD_PORT),
        ("gs", "127.0.0.1", DASHBOARD_PORT),  # fly's dashboard
    ):
        _wait_for(
            f"{addr}:{port} to listen in {role}",
            lambda r=role, a=addr, p=port: h.listening(r, a, p),
            60.0,
        )
        assert fly.poll() is None, _text(work, "fly")[-3000:]
    viewer = subprocess.Popen(
        h.exec_args("viewer", sys.executable, str(TOOLS), "viewer",
                    f"{LINKS['viewer'][0]}:{DASHBOARD_PORT}"),
        cwd=REPO, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
    )  # fmt: skip
    h.procs.append(viewer)
    assert viewer.stdout is not None and viewer.stdin is not None
    line = viewer.stdout.readline().decode().strip()
    assert line.startswith("connected "), (
        "the viewer did not reach the dashboard through the relays: "
        + (viewer.stderr.read().decode(errors="replace")[-2000:] if viewer.stderr else "")
    )
    code = fly.wait(timeout=120.0)
    assert code == 0, f"fly exit {code}\n" + _text(work, "fly")[-3000:]
    viewer.stdin.close()
    seen = json.loads(viewer.stdout.read().decode())
    viewer.wait(timeout=10.0)

    assert _stop(mock) == 0, _text(work, "mock")[-2000:]
    assert _stop(router) == 0, _text(work, "router")[-2000:]
    status = json.loads(_text(work, "mock", "out"))
    sessions = json.loads(_text(work, "router", "out"))["sessions"]

    # zenoh went through the router: fly's client from the station's LAN address, the mock's
    # publisher from the mocap host's, and nothing else.
    remotes = {(s["whatami"], s["remote"].rsplit(":", 1)[0]) for s in sessions}
    assert remotes == {
        ("client", f"tcp/{LINKS['gs'][1]}"),
        ("peer", f"tcp/{LINKS['mocap'][1]}"),
    }, sessions

    e2e, hop = log_latencies_ms(log_path, MockMocapConfig().latency_s)
    assert len(e2e) >= 150, len(e2e)
    p50, p99 = (float(np.percentile(e2e, q)) for q in (50, 99))
    hop50, hop99 = (float(np.percentile(hop, q)) for q in (50, 99))
    print(
        f"\nthrough the router ({len(e2e)} setpoints): publish -> setpoint p50 {p50:.2f} ms, "
        f"p99 {p99:.2f} ms, max {max(e2e):.2f} ms; publish -> fly's zenoh callback p50 "
        f"{hop50:.2f} ms, p99 {hop99:.2f} ms; realtime {realtime}"
    )
    # The viewer got the dashboard's page and its live stream all through the trial.
    assert seen["http_status"] == 200 and seen["page_bytes"] > 200, seen
    log_events = read_log(log_path).topic("/events")
    trial_s = [e["t_s"] for e in log_events if e["kind"] in ("trial_start", "trial_end")]
    assert len(trial_s) == 2, trial_s
    in_trial = [t for t in seen["message_t_s"] if trial_s[0] <= t <= trial_s[1]]
    assert len(in_trial) >= 20, (len(in_trial), seen["messages"])

    # The flight: the trial flown to its end, landed and disarmed, no starvation, no tick errors.
    log = read_log(log_path)
    assert log.complete
    faults = [e["message"] for e in log.topic("/events")
              if e["kind"] == "fsm" and e["message"].startswith("fault")]  # fmt: skip
    assert not faults, faults
    live = analyze_log(log_path).as_json()
    sim = sim_metrics(mission, CONTROLLER, cal_gs, work / "sim-takeoff.mcap")
    print(f"\ntakeoff/{CONTROLLER} across namespaces:\n  live {live}\n  sim  {sim}")
    duration = load_mission(mission).duration_s
    assert live["driver"] == "live" and live["mission"] == "takeoff"
    assert live["window_s"][1] >= duration - 0.2, "the trial was not flown to its end"
    assert live["samples"] >= int(0.95 * duration * 30.0), live
    # The single-vehicle e2e tolerances (tests/e2e/test_flights.py).
    assert live["rmse_m"] <= TOL["rmse_rel"] * sim["rmse_m"] + TOL["rmse_abs_m"], (live, sim)
    assert live["max_error_m"] <= TOL["max_rel"] * sim["max_error_m"] + TOL["max_abs_m"]
    assert len(live["steps"]) == len(sim["steps"])
    for i, (ls, ss) in enumerate(zip(live["steps"], sim["steps"], strict=True)):
        assert_close(f"step {i} rise", ls["rise_time_s"], ss["rise_time_s"],
                     TOL["rise_rel"], TOL["rise_abs_s"])  # fmt: skip
        assert ls["overshoot_pct"] <= ss["overshoot_pct"] + TOL["overshoot_pp"], (ls, ss)
        if ss["settling_time_s"] is not None:
            assert_close(f"step {i} settling", ls["settling_time_s"], ss["settling_time_s"],
                         TOL["settling_rel"], TOL["settling_abs_s"])  # fmt: skip
    e2e_rig = inspect.getmodule(type(lab))  # tests/e2e/conftest.py, whose log checks these are
    assert e2e_rig is not None
    assert e2e_rig.max_setpoint_gap_in_offboard(log) < COM_OF_LOSS_T_S
    assert not status["armed"] and status["on_ground"], status["mode"]
    text = _text(work, "fly", "out")
    summary = json.loads(text[text.index("{") :])
    assert summary["tick_errors"] == 0, summary

    assert p50 < E2E_P50_BOUND_MS and p99 < E2E_P99_BOUND_MS, (p50, p99)


# ------------------------------------------------------------------------------ the command


def _router_proc(tmp: Path, *args: str) -> subprocess.Popen[bytes]:
    with open(tmp / "router.out", "wb") as fo, open(tmp / "router.err", "wb") as fe:
        return subprocess.Popen([sys.executable, "-m", "groundstation", "router", *args],
                                cwd=REPO, stdout=fo, stderr=fe)  # fmt: skip


def test_router_joins_a_client_and_a_peer_and_stops_on_sigterm(tmp_path: Path) -> None:
    """On loopback: fly's subscriber as a client, the mock's publisher as its counterpart peer,
    both pointed at the router only; poses flow; SIGTERM ends it with exit 0 and its JSON."""
    port = free_port(socket.SOCK_STREAM)
    router = _router_proc(tmp_path, "--listen", f"tcp/127.0.0.1:{port}", "--json")
    try:
        _wait_for("the router to listen",
                  lambda: "listening on" in (tmp_path / "router.err").read_text(), 30.0)  # fmt: skip
        text = (REPO / "calibration" / "mocap.toml").read_text()
        config = parse_mocap_config(text, base_dir=REPO / "calibration")
        config = dataclasses.replace(config, zenoh=ZenohSettings(
            mode="client", connect=(f"tcp/127.0.0.1:{port}",), listen=(),
            multicast_scouting=False))  # fmt: skip
        body = config.bodies[0]
        got: list[int | None] = []
        with (
            MocapSubscriber(config, on_sample=lambda s: got.append(s.seq)),
            MocapPublisher(config, drop_when_congested=False) as pub,
        ):
            assert pub.wait_for_subscribers(10.0), "no subscriber seen through the router"
            for i in range(20):
                pub.publish(body, time.time(), (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0), i)
                time.sleep(0.005)
            _wait_for("20 poses through the router", lambda: len(got) >= 20, 5.0, 0.01)
        assert got == list(range(20))
        router.send_signal(signal.SIGTERM)
        assert router.wait(timeout=10.0) == 0, (tmp_path / "router.err").read_text()
    finally:
        if router.poll() is None:
            router.kill()
    out = json.loads((tmp_path / "router.out").read_text())
    kinds = sorted(s["whatami"] for s in out["sessions"])
    assert kinds == ["client", "peer"], json.dumps(out)
    assert all(s["remote"].startswith("tcp/127.0.0.1:") for s in out["sessions"]), out


def test_router_bad_endpoint_and_busy_port_are_one_line_and_exit_2(tmp_path: Path) -> None:
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        for args, message in (
            (["--listen", "7447"], "not a zenoh endpoint"),
            (["--listen", f"tcp/127.0.0.1:{port}"], "already in use"),
            (["--listen", "tcp/10.255.255.254:7447"], "no interface of this host"),
        ):
            p = subprocess.run([sys.executable, "-m", "groundstation", "router", *args],
                               cwd=REPO, capture_output=True, text=True, timeout=30)  # fmt: skip
            lines = p.stderr.strip().splitlines()
            assert p.returncode == 2 and len(lines) == 1 and message in lines[0], (args, p.stderr)
