"""The mock fleet: N PX4 look-alikes on their instance ports, N rigid bodies on one zenoh session.

The instance convention (ports, system ids, seeds, names, start positions) and the port limit are
checked on configurations; a 3-vehicle fleet runs on real UDP sockets and a real zenoh session on
loopback (free ports, no multicast scouting), as the ground station would meet it: a HEARTBEAT
answered per port with that instance's system id, each body's poses on its own key at the mocap
rate from its own start, and a fault on one vehicle's control port reaching only that vehicle.
"""

from __future__ import annotations

import asyncio
import json
import re
import socket
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink2

from groundstation.cli.main import build_parser, main
from groundstation.cli.mock import build_fleet
from groundstation.config.mission_loader import load_mission
from groundstation.config.mocap_config import MocapConfig, parse_mocap_config
from groundstation.core.formation import start_points_m
from groundstation.core.mocap_gate import MocapSample
from groundstation.edges.mavlink.px4_vehicle_side import VehicleLinkConfig
from groundstation.edges.mocap_zenoh import MocapSubscriber
from groundstation.edges.ports import free_port
from groundstation.errors import UsageError
from groundstation.mock.fleet import (
    SEED_STRIDE,
    MockFleet,
    check_ports,
    default_names,
    fleet_configs,
    spaced_starts,
)
from groundstation.mock.px4 import MockPx4Config
from groundstation.mock.service import MockConfig, control_request

REPO = Path(__file__).resolve().parents[1]


def _mocap(port: int) -> MocapConfig:
    text = (REPO / "calibration" / "mocap.toml").read_text()
    text = re.sub(r"^listen = .*$", f'listen = ["tcp/127.0.0.1:{port}"]', text, flags=re.M)
    return parse_mocap_config(text, base_dir=REPO / "calibration")


def test_instance_convention_ports_system_ids_seeds_names_starts() -> None:
    base = MockConfig(control_port=14590, seed=3, px4=MockPx4Config(seed=5))
    names = default_names(3)
    starts = spaced_starts((0.5, -1.0, 0.0), (1.0, 0.25, 0.0), 3)
    configs = fleet_configs(base, names, starts)
    assert names == ("quad1", "quad2", "quad3")
    for i, c in enumerate(configs):
        assert (c.link.bind_port, c.link.target_port, c.control_port) == (
            14580 + i,
            14540 + i,
            14590 + i,
        )
        assert c.link.system_id == c.px4.system_id == i + 1
        assert c.link.target_host == base.link.target_host
        assert c.mocap.body == names[i]
        assert c.initial_p_world_m == pytest.approx((0.5 + i, -1.0 + 0.25 * i, 0.0), abs=1e-12)
        assert (c.seed, c.px4.seed) == (3 + i * SEED_STRIDE, 5 + i * SEED_STRIDE)
        assert c.faults == base.faults
    # Port 0 (any free port) stays 0 for every instance.
    free = fleet_configs(
        replace(base, link=VehicleLinkConfig(bind_port=0), control_port=0), names, starts
    )
    assert {c.link.bind_port for c in free} == {0} and {c.control_port for c in free} == {0}


def test_ten_vehicles_fit_the_default_ports_eleven_are_one_line() -> None:
    base = MockConfig(control_port=14590)
    check_ports(base, 10)
    with pytest.raises(UsageError, match=r"overlap .*\(at most 10 vehicles") as err:
        check_ports(base, 11)
    assert "\n" not in str(err.value)
    check_ports(replace(base, control_port=None), 11)  # no control channel: MAVLink vs target
    with pytest.raises(UsageError, match=r"pass 65535"):
        check_ports(replace(base, link=VehicleLinkConfig(bind_port=65530)), 7)
    with pytest.raises(UsageError, match="below the ground"):
        fleet_configs(base, ("a", "b"), ((0.0, 0.0, 0.0), (0.0, 0.0, -0.1)))
    with pytest.raises(UsageError, match="unique"):
        fleet_configs(base, ("a", "a"), ((0.0, 0.0, 0.0), (1.0, 0.0, 0.0)))


def _heartbeat_from(sock: socket.socket, port: int, timeout_s: float) -> int:
    """Send a GCS HEARTBEAT to ``port`` and return the system id of the HEARTBEAT answered."""
    mav = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
    hb = mav.heartbeat_encode(mavlink2.MAV_TYPE_GCS, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0, 0)
    sock.sendto(hb.pack(mav), ("127.0.0.1", port))
    parser = mavlink2.MAVLink(None)
    parser.robust_parsing = True
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        sock.settimeout(max(0.01, deadline - time.monotonic()))
        try:
            data, addr = sock.recvfrom(4096)
        except TimeoutError:
            break
        assert addr[1] == port, "an answer from another vehicle's port"
        for msg in parser.parse_buffer(data) or []:
            if msg.get_type() == "HEARTBEAT":
                return int(msg.get_srcSystem())
    raise AssertionError(f"no HEARTBEAT from port {port} within {timeout_s} s")


def test_three_vehicles_on_real_sockets_and_one_zenoh_session() -> None:
    mocap = _mocap(free_port(socket.SOCK_STREAM))
    names = default_names(3)
    starts = spaced_starts((-1.0, 0.5, 0.0), (1.0, 0.0, 0.0), 3)
    base = MockConfig(
        link=VehicleLinkConfig(bind_host="127.0.0.1", bind_port=0, target_port=free_port()),
        px4=MockPx4Config(ekf2_fusion_delay_s=0.0),
        mocap_config=mocap,
        control_port=0,
    )
    configs = fleet_configs(base, names, starts)
    got: dict[str, list[MocapSample]] = {n: [] for n in names}
    sub_config = replace(mocap, bodies=names)

    async def fly() -> None:
        loop = asyncio.get_running_loop()
        fleet = MockFleet(configs)
        await fleet.start()
        try:
            ports = [v.link.local_address[1] for v in fleet.vehicles]
            controls = [v.control_port for v in fleet.vehicles]
            assert len(set(ports)) == 3 and None not in controls and len(set(controls)) == 3
            socks = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in ports]
            try:
                for s in socks:
                    s.bind(("127.0.0.1", 0))
                for i, (s, port) in enumerate(zip(socks, ports, strict=True)):
                    sysid = await loop.run_in_executor(None, _heartbeat_from, s, port, 3.0)
                    assert sysid == i + 1
            finally:
                for s in socks:
                    s.close()
            await asyncio.sleep(1.5)  # poses flow
            counts = {n: len(got[n]) for n in names}
            # Vehicle 2's control port: its mocap drops; the others' poses keep coming.
            reply = await loop.run_in_executor(
                None,
                control_request,
                controls[1],
                {"cmd": "faults", "set": {"mocap-dropout": True}},
            )
            assert reply["ok"] and reply["faults"]["mocap_dropout"] is True
            await asyncio.sleep(0.1)  # what was in flight arrives
            dropped_at = {n: len(got[n]) for n in names}
            await asyncio.sleep(0.5)
            after = {n: len(got[n]) - dropped_at[n] for n in names}
            status = fleet.status()
            assert not any(status[n]["faults"]["mocap_dropout"] for n in ("quad1", "quad3"))
        finally:
            await fleet.stop()
        assert min(counts.values()) > 0, counts
        assert after["quad2"] == 0, after
        # 0.5 s at 120 Hz is 60 poses; half of that rules out a stalled or dropped stream.
        assert after["quad1"] > 30 and after["quad3"] > 30, after

    with MocapSubscriber(sub_config, on_sample=lambda s: got[s.body].append(s)):
        asyncio.run(fly())

    for name, start in zip(names, starts, strict=True):
        samples = got[name]
        # On the ground at its start: noise is 0.5 mm (1 sigma), 5 mm is ten sigma.
        p = np.array([s.p_world_m for s in samples])
        np.testing.assert_allclose(np.median(p, axis=0), start, atol=5e-3)
        # The rate from the source stamps of the uninterrupted stretch (before the dropout):
        # the mock publishes at 120 Hz; 10 % either side covers a loaded scheduler.
        stamps = [s.t_source_s for s in samples[: min(len(samples), 150)]]
        rate_hz = (len(stamps) - 1) / (stamps[-1] - stamps[0])
        assert 108.0 <= rate_hz <= 132.0, (name, rate_hz)
        seqs = [s.seq for s in samples]
        assert seqs == sorted(seqs), name  # one vehicle's own sequence, in order


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--vehicles", "11"], r"11 vehicles: .*at most 10 vehicles"),
        (["--vehicles", "0"], r"--vehicles 0: must be in 1\.\."),
        (["--vehicles", "2", "--spacing", "1,x,0"], r"--spacing '1,x,0': must be three numbers"),
        (["--vehicles", "2", "--spacing", "1,0"], r"--spacing '1,0': must be three numbers"),
        (["--vehicles", "2", "--fault-vehicle", "quad7"], r"quad7.*allowed: quad1, quad2"),
    ],
)
def test_cli_refuses_bad_fleet_options_in_one_line(
    argv: list[str], message: str, capsys: pytest.CaptureFixture[str]
) -> None:
    code = main(["mock", "--no-mocap", *argv, "--duration", "0"])
    err = capsys.readouterr().err.strip()
    assert code == 2, err
    assert len(err.splitlines()) == 1 and re.search(message, err), err


def test_cli_formation_places_each_vehicle_on_the_floor_below_its_start(
    capsys: pytest.CaptureFixture[str],
) -> None:
    path = REPO / "missions" / "formation_circle.toml"
    mission = load_mission(path)
    assert mission.formation is not None
    starts = start_points_m(mission)
    argv = ["mock", "--formation", str(path), "--no-mocap", "--ports", f"0:{free_port()}"]
    assert main([*argv, "--control-port", "-1", "--duration", "0", "--json"]) == 0
    vehicles = json.loads(capsys.readouterr().out)["vehicles"]
    names = [v.name for v in mission.formation.vehicles]
    assert list(vehicles) == names
    for i, name in enumerate(names):
        assert vehicles[name]["system_id"] == i + 1
        expected = (starts[name][0], starts[name][1], 0.0)  # the floor below the start
        np.testing.assert_allclose(vehicles[name]["p_world_m"], expected, atol=1e-9)
    assert any(starts[n][2] > 0.5 for n in names)  # a circle starts in the air: z was dropped
    assert main(["mock", "--formation", str(path), "--vehicles", "2"]) == 2
    assert "--vehicles with --formation" in capsys.readouterr().err


def test_cli_faults_apply_to_every_vehicle_or_the_one_named() -> None:
    argv = ["mock", "--no-mocap", "--vehicles", "3", "--fault", "mocap-dropout"]
    configs, timed, target = build_fleet(build_parser().parse_args([*argv, "--fault", "fan@4"]))
    assert [c.faults.mocap_dropout for c in configs] == [True, True, True] and target is None
    assert timed == (({"fan": True}, 4.0),)
    args = build_parser().parse_args([*argv, "--fault-vehicle", "quad2"])
    configs, timed, target = build_fleet(args)
    assert [c.faults.mocap_dropout for c in configs] == [False, True, False] and target == 1
