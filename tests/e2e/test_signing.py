"""MAVLink 2 signing end to end: ``groundstation mock --signing-key`` plays PX4 with a key
provisioned, ``groundstation fly --signing-key`` the ground station.

- Same key on both: the (shortened) circle is flown and landed; nothing of the link is dropped
  for its signature; afterwards an unsigned COMMAND_LONG (DO_SET_MODE) sent to the mock from another
  socket is ignored (the mode stays) and counted, while the same command signed with the key is
  obeyed (so the drop is the signature's doing, not the address's). That an ignored command
  gets no COMMAND_ACK is in tests/test_mavlink_signing.py (the mock answers only its peer).
- Different keys: the vehicle never arms and ``fly`` ends (exit 3, not armed) with one line
  naming the signature check.
- The key appears in none of the outputs: not in the MCAP log's bytes, not in ``--json``, not in
  either process's stdout or stderr (raw, hex or upper-case hex).
"""

from __future__ import annotations

import os
import socket
import time
from pathlib import Path
from typing import TYPE_CHECKING

import pytest
from pymavlink.dialects.v20 import development as mavlink2

from groundstation.analysis.trial import analyze_log
from groundstation.config.mission_loader import load_mission
from groundstation.edges.mavlink.px4_modes import AUTO_LOITER, POSCTL, Px4Mode
from groundstation.edges.mavlink.signing import load_signing_key, timestamp_at
from groundstation.edges.mavlink.wire import MavCmd

if TYPE_CHECKING:
    from conftest import Lab

pytestmark = [pytest.mark.e2e, pytest.mark.timeout(150)]

NOT_ARMED = 3
"""fly's exit code when auto mode could not arm."""


def _key_file(directory: Path, name: str) -> tuple[Path, bytes]:
    path = directory / name
    secret = os.urandom(32)
    path.write_bytes(secret)
    os.chmod(path, 0o600)
    return path, secret


def _assert_secret_absent(secret: bytes, where: str, data: bytes) -> None:
    for form in (secret, secret.hex().encode(), secret.hex().upper().encode()):
        assert form not in data, f"the signing key appears in {where}"


def _set_mode_frame(secret: bytes | None, mode: Px4Mode) -> bytes:
    """A DO_SET_MODE COMMAND_LONG from a stranger (sysid 250), signed with ``secret`` or not
    (PX4 switches modes freely while disarmed, so an obeyed one shows in the mock's mode)."""
    mav = mavlink2.MAVLink(None, srcSystem=250, srcComponent=190)
    if secret is not None:
        mav.signing.secret_key = secret
        mav.signing.link_id = 7
        mav.signing.timestamp = timestamp_at(time.time())
        mav.signing.sign_outgoing = True
    p1, p2, p3 = mode.do_set_mode_params
    msg = mav.command_long_encode(1, 1, MavCmd.DO_SET_MODE, 0, p1, p2, p3, 0, 0, 0, 0)
    return bytes(msg.pack(mav))


def test_signed_flight_flies_the_circle_and_unsigned_commands_are_ignored(lab: Lab) -> None:
    key, secret = _key_file(lab.work, "signing.key")
    mock = lab.start_mock("--signing-key", str(key))
    flight = lab.fly(lab.mission("circle"), "lqr", "--signing-key", str(key))
    code = flight.wait(110.0)
    assert code == 0, flight.proc.stderr()[-3000:]
    log = flight.log()
    assert log.complete
    assert [k for _, k, _ in flight.events() if k.startswith("trial_")] == [
        "trial_start",
        "trial_end",
    ]
    live = analyze_log(flight.log_path).as_json()
    duration = load_mission(lab.work / "circle.toml").duration_s
    assert live["window_s"][1] >= duration - 0.2, "the circle was not flown to its end"
    key_id = load_signing_key(key).key_id
    assert log.metadata["run"]["mavlink_signing"] == f"on (key id {key_id})"
    status = lab.wait_landed_disarmed(20.0)
    assert status["link"]["signing_rejected"] == 0, status["link"]
    assert status["link"]["messages_in"] > 100

    # A stranger on the mock's port asks for another mode: unsigned, then signed with the key.
    mode = AUTO_LOITER if status["mode"] != AUTO_LOITER.name else POSCTL
    stranger = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        stranger.bind(("127.0.0.1", 0))
        mock_addr = ("127.0.0.1", lab.mock_port)
        stranger.sendto(_set_mode_frame(None, mode), mock_addr)
        time.sleep(0.5)
        after = lab.status()
        assert after["mode"] == status["mode"] and not after["armed"]
        assert after["link"]["signing_rejected"] == 1, after["link"]
        stranger.sendto(_set_mode_frame(secret, mode), mock_addr)
        lab.wait_until(
            f"the signed DO_SET_MODE to switch the mock to {mode.name}",
            lambda: lab.status()["mode"] == mode.name,
            5.0,
        )
        assert lab.status()["link"]["signing_rejected"] == 1
    finally:
        stranger.close()

    mock.stop()
    for where, path in (
        ("the MCAP log", flight.log_path),
        ("fly's stdout (--json)", flight.proc.out_path),
        ("fly's stderr", flight.proc.err_path),
        ("the mock's stdout", mock.out_path),
        ("the mock's stderr", mock.err_path),
    ):
        _assert_secret_absent(secret, where, path.read_bytes())
    assert f"signing on (key id {key_id})" in mock.stderr()


def test_mismatched_keys_never_arm_and_fly_says_why(lab: Lab) -> None:
    vehicle_key, vehicle_secret = _key_file(lab.work, "vehicle.key")
    ground_key, ground_secret = _key_file(lab.work, "ground.key")
    mock = lab.start_mock("--signing-key", str(vehicle_key))
    flight = lab.fly(
        lab.mission("circle"), "lqr", "--signing-key", str(ground_key), "--arm-timeout", "12"
    )
    seen_armed = False

    def exited() -> bool:
        nonlocal seen_armed
        seen_armed = seen_armed or bool(lab.status()["armed"])
        return flight.proc.popen.poll() is not None

    lab.wait_until("fly to give up arming", exited, 60.0, every_s=0.2)
    code = flight.wait(5.0)
    assert code == NOT_ARMED, flight.proc.stderr()[-3000:]
    assert not seen_armed
    out = flight.proc.stdout()
    print(out)
    assert "MAVLink signing:" in out and "--signing-key" in out, out
    status = lab.status()
    assert not status["armed"]
    assert status["link"]["signing_rejected"] > 10, status["link"]
    mock.stop()
    for secret in (vehicle_secret, ground_secret):
        for path in (flight.log_path, flight.proc.out_path, flight.proc.err_path, mock.err_path):
            _assert_secret_absent(secret, str(path), path.read_bytes())


def test_a_world_readable_key_file_is_refused(lab: Lab) -> None:
    key, secret = _key_file(lab.work, "open.key")
    os.chmod(key, 0o644)
    flight = lab.fly(lab.mission("circle"), "lqr", "--signing-key", str(key))
    assert flight.wait(30.0) == 2
    err = flight.proc.stderr().strip().splitlines()
    assert err and "chmod 600" in err[-1] and "0644" in err[-1], err
    _assert_secret_absent(secret, "fly's stderr", flight.proc.err_path.read_bytes())
