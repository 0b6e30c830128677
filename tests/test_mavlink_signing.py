"""MAVLink 2 signing on both ends of the link, without sockets: frames are built with pymavlink
encoders (a ground station with or without the key, or with another key) and fed to the
endpoints' datagram entry point; the mock PX4 behind the vehicle side says what was obeyed.
One test runs the mock vehicle service on a loopback socket, for what it sends on its own.
"""

from __future__ import annotations

import asyncio
import hashlib
import itertools
import logging
import os
import socket
import time
from pathlib import Path
from typing import Any

import pytest
from pymavlink.dialects.v20 import development as mavlink2

from groundstation.cli.main import main
from groundstation.core.attitude.px4_like import Px4AttitudeConfig, Px4LikeAttitude
from groundstation.core.params import PAPER_VEHICLE
from groundstation.core.vehicle import SimulatedVehicle
from groundstation.edges.mavlink.link_config import Px4LinkConfig
from groundstation.edges.mavlink.px4_link import Px4Link
from groundstation.edges.mavlink.px4_vehicle_side import Px4VehicleLink, VehicleLinkConfig
from groundstation.edges.mavlink.signing import (
    EPOCH_2015_UNIX_S,
    UNSIGNED_ALLOWED,
    SigningKey,
    SigningKeyError,
    load_signing_key,
    timestamp_at,
)
from groundstation.edges.mavlink.udp import MavlinkUdpEndpoint
from groundstation.edges.mavlink.vehicle_messages import CommandAckOut, Outbound, Received
from groundstation.edges.mavlink.wire import MavCmd, MavResult
from groundstation.mock.foreign_dialect import (
    ForeignMavlinkMessage,
    current_event_sequence,
    link_node_status,
    time_estimate_to_target,
)
from groundstation.mock.px4 import MockPx4, MockPx4Config
from groundstation.mock.service import MockConfig, MockMocapConfig, MockVehicleService

REPO = Path(__file__).resolve().parents[1]
KEY = SigningKey(bytes(range(1, 33)))
OTHER_KEY = SigningKey(bytes(range(101, 133)))
GCS = ("127.0.0.1", 14540)
UNIX_NOW = 1_750_000_000.0


def _ground_encoder(key: SigningKey | None, *, unix_s: float = UNIX_NOW) -> Any:
    """A pymavlink MAVLink object as a ground station (sysid 255) would pack with: signing set
    up as pymavlink's documentation shows (``MAVLink.signing``)."""
    mav = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
    if key is not None:
        mav.signing.secret_key = key.secret
        mav.signing.link_id = 0
        mav.signing.timestamp = timestamp_at(unix_s)
        mav.signing.sign_outgoing = True
    return mav


def _arm_frame(mav: Any) -> bytes:
    msg = mav.command_long_encode(1, 1, MavCmd.COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
    return bytes(msg.pack(mav))


class Vehicle:
    """The mock PX4 behind its signing link, on a fake clock, preflight checks off (so an obeyed
    arm command arms at once)."""

    def __init__(self, key: SigningKey | None = KEY) -> None:
        att = Px4LikeAttitude(Px4AttitudeConfig(), PAPER_VEHICLE)
        self.px4 = MockPx4(
            MockPx4Config(require_global_origin=False, require_vision=False),
            SimulatedVehicle(PAPER_VEHICLE, att),
        )
        self.replies: list[Outbound] = []
        self.received: list[Received] = []
        self.link = Px4VehicleLink(
            VehicleLinkConfig(bind_port=0, signing_key=key),
            self._on_receive,
            clock=lambda: 1.0,
            unix_clock=lambda: UNIX_NOW,
        )

    def _on_receive(self, rx: Received) -> None:
        self.received.append(rx)
        self.replies.extend(self.px4.handle(1.0, rx))

    def feed(self, frame: bytes) -> None:
        self.link.receive(frame, GCS, 1.0)

    @property
    def acks(self) -> list[CommandAckOut]:
        return [r for r in self.replies if isinstance(r, CommandAckOut)]


# ------------------------------------------------------------------------------ the vehicle side


def test_signed_arm_is_obeyed() -> None:
    v = Vehicle()
    v.feed(_arm_frame(_ground_encoder(KEY)))
    assert [a.result for a in v.acks] == [MavResult.ACCEPTED]
    assert v.px4.armed
    assert v.link.stats().signing_rejected == 0


def test_unsigned_command_long_is_ignored_and_counted(caplog: pytest.LogCaptureFixture) -> None:
    v = Vehicle()
    with caplog.at_level(logging.WARNING):
        v.feed(_arm_frame(_ground_encoder(None)))
        v.feed(_arm_frame(_ground_encoder(None)))
    assert v.received == [] and v.acks == []
    assert not v.px4.armed
    stats = v.link.stats()
    assert stats.signing_rejected == 2
    assert stats.bad_data == 0  # a signature drop is not garbage
    lines = [r.getMessage() for r in caplog.records if "MAVLink signing" in r.getMessage()]
    assert len(lines) == 1  # logged once per kind
    assert "COMMAND_LONG" in lines[0] and "unsigned" in lines[0]


def test_wrongly_signed_command_long_is_ignored_and_counted(
    caplog: pytest.LogCaptureFixture,
) -> None:
    v = Vehicle()
    with caplog.at_level(logging.WARNING):
        v.feed(_arm_frame(_ground_encoder(OTHER_KEY)))
    assert v.received == [] and v.acks == [] and not v.px4.armed
    assert v.link.stats().signing_rejected == 1
    assert any("bad signature" in r.getMessage() for r in caplog.records)


def test_tampered_signed_frame_is_rejected() -> None:
    frame = bytearray(_arm_frame(_ground_encoder(KEY)))
    frame[-1] ^= 0x01  # one bit of the signature
    v = Vehicle()
    v.feed(bytes(frame))
    assert not v.px4.armed and v.link.stats().signing_rejected == 1


def test_replayed_frame_is_rejected() -> None:
    frame = _arm_frame(_ground_encoder(KEY))
    v = Vehicle()
    v.feed(frame)
    v.feed(frame)
    assert len(v.acks) == 1
    assert v.link.stats().signing_rejected == 1


def test_stale_new_stream_is_rejected() -> None:
    # A stream first heard more than a minute behind the vehicle's clock (a recorded session).
    v = Vehicle()
    v.feed(_arm_frame(_ground_encoder(KEY, unix_s=UNIX_NOW - 3600.0)))
    assert not v.px4.armed and v.link.stats().signing_rejected == 1


def test_forged_future_timestamp_does_not_lock_out_the_genuine_stream() -> None:
    # Wrong key, timestamp far ahead, same stream ids as the genuine ground station: it must not
    # move the stream's last timestamp (pymavlink's own check would), so the genuine frame that
    # follows is obeyed.
    v = Vehicle()
    forged = _arm_frame(_ground_encoder(OTHER_KEY, unix_s=UNIX_NOW + 10 * 365 * 86400.0))
    v.feed(forged)
    v.feed(_arm_frame(_ground_encoder(KEY)))
    assert [a.result for a in v.acks] == [MavResult.ACCEPTED]
    assert v.link.stats().signing_rejected == 1


def test_unsigned_heartbeat_is_accepted_as_on_px4s_allow_list() -> None:
    assert mavlink2.MAVLINK_MSG_ID_HEARTBEAT in UNSIGNED_ALLOWED
    assert {109, 246, 247} <= UNSIGNED_ALLOWED  # RADIO_STATUS, ADSB_VEHICLE, COLLISION
    mav = _ground_encoder(None)
    v = Vehicle()
    v.feed(bytes(mav.heartbeat_encode(6, 8, 0, 0, 4).pack(mav)))
    assert [type(r.message).__name__ for r in v.received] == ["HeartbeatIn"]
    assert v.link.stats().signing_rejected == 0
    assert v.link.peer == GCS


def test_without_a_key_the_vehicle_accepts_unsigned_commands() -> None:
    v = Vehicle(key=None)
    v.feed(_arm_frame(_ground_encoder(None)))
    assert v.px4.armed


def test_what_the_signing_vehicle_sends_is_signed_with_increasing_timestamps() -> None:
    wall = [UNIX_NOW]
    ep = MavlinkUdpEndpoint(
        system_id=1,
        component_id=1,
        on_messages=lambda *_: None,
        clock=lambda: 0.0,
        signing_key=KEY,
        signing_link_id=1,
        unix_clock=lambda: wall[0],
    )
    frames = []
    for _ in range(3):
        frames.append(ep.pack(ep.mav.heartbeat_encode(2, 12, 0, 0, 3)))
    wall[0] -= 5.0  # the wall clock stepped back: timestamps must not
    frames.append(ep.pack(ep.mav.heartbeat_encode(2, 12, 0, 0, 3)))
    stamps = []
    for f in frames:
        assert f[2] & mavlink2.MAVLINK_IFLAG_SIGNED
        assert f[-13] == 1  # link id
        stamps.append(int.from_bytes(f[-12:-6], "little"))
        digest = hashlib.sha256(KEY.secret + f[:-6]).digest()[:6]
        assert f[-6:] == digest
    assert all(b > a for a, b in itertools.pairwise(stamps))
    # 10 us units since 2015-01-01, from the wall clock (within the +1 per message).
    assert abs(stamps[0] - (UNIX_NOW - EPOCH_2015_UNIX_S) * 100_000) <= 3


FOREIGN_IDS = [8, 380, 411]
"""LINK_NODE_STATUS, TIME_ESTIMATE_TO_TARGET, CURRENT_EVENT_SEQUENCE: outside our dialect."""


def _signed_by(f: bytes, key: SigningKey) -> bool:
    """Whether frame ``f`` carries a valid signature with ``key`` (checked here, by the spec's
    formula: pymavlink's parser never checks the signature of an id outside its dialect)."""
    signed = bool(f[2] & mavlink2.MAVLINK_IFLAG_SIGNED)
    return signed and f[-6:] == hashlib.sha256(key.secret + f[:-6]).digest()[:6]


def _msg_id(f: bytes) -> int:
    return int.from_bytes(f[7:10], "little")


def test_the_vehicles_foreign_dialect_frames_are_signed_as_everything_else() -> None:
    v = Vehicle()
    foreign = [link_node_status(1000, 5, 6), time_estimate_to_target(), current_event_sequence(3)]
    hb = v.link.pack(v.link.mav.heartbeat_encode(2, 12, 0, 0, 3))
    frames = [v.link.pack(ForeignMavlinkMessage(m)) for m in foreign]
    frames.append(v.link.pack(v.link.mav.heartbeat_encode(2, 12, 0, 0, 3)))
    assert [_msg_id(f) for f in frames[:3]] == FOREIGN_IDS
    assert all(_signed_by(f, KEY) and not _signed_by(f, OTHER_KEY) for f in [hb, *frames])
    assert [f[4] for f in [hb, *frames]] == [(hb[4] + k) % 256 for k in range(5)]  # one stream
    assert {f[-13] for f in [hb, *frames]} == {hb[-13]}  # one link id
    stamps = [int.from_bytes(f[-12:-6], "little") for f in [hb, *frames]]
    assert all(b > a for a, b in itertools.pairwise(stamps))
    # A vehicle without a key sends them unsigned, as before.
    plain = Vehicle(key=None)
    assert not plain.link.pack(ForeignMavlinkMessage(foreign[0]))[2] & 1


def test_the_mock_service_signs_the_foreign_dialect_frames_it_sends() -> None:
    # The service's own sending path: ~1.5 s of a signing mock on loopback, every datagram
    # caught and handed to a ground endpoint holding the key.
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.settimeout(0.0)
    datagrams: list[bytes] = []

    async def scenario() -> None:
        link = VehicleLinkConfig(
            bind_host="127.0.0.1", bind_port=0, target_port=sock.getsockname()[1], signing_key=KEY
        )
        service = MockVehicleService(MockConfig(link=link, mocap=MockMocapConfig(enabled=False)))
        await service.start()
        try:
            for _ in range(60):  # the foreign messages come once a second, from 1 s
                await asyncio.sleep(0.05)
                while True:
                    try:
                        datagrams.append(sock.recv(4096))
                    except BlockingIOError:
                        break
                if any(int.from_bytes(d[7:10], "little") == 411 for d in datagrams):
                    break
        finally:
            await service.stop()

    try:
        asyncio.run(scenario())
    finally:
        sock.close()
    ids = [_msg_id(d) for d in datagrams]
    assert [i for i in ids if i in FOREIGN_IDS] == FOREIGN_IDS, ids
    unsigned = [i for i, d in zip(ids, datagrams, strict=True) if not _signed_by(d, KEY)]
    assert unsigned == [], f"message ids sent unsigned or wrongly signed: {unsigned}"
    stamps = [int.from_bytes(d[-12:-6], "little") for d in datagrams]
    assert all(b > a for a, b in itertools.pairwise(stamps))  # one signing stream


# ------------------------------------------------------------------------------ the ground side


def _vehicle_frames(key: SigningKey | None) -> tuple[bytes, bytes]:
    """A HEARTBEAT and an ATTITUDE_QUATERNION as a vehicle with ``key`` sends them."""
    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    if key is not None:
        mav.signing.secret_key = key.secret
        mav.signing.link_id = 1
        mav.signing.timestamp = timestamp_at(UNIX_NOW)
        mav.signing.sign_outgoing = True
    hb = bytes(mav.heartbeat_encode(2, 12, 0, 0, 3).pack(mav))
    att = bytes(mav.attitude_quaternion_encode(1000, 1.0, 0.0, 0.0, 0.0, 0, 0, 0).pack(mav))
    return hb, att


@pytest.mark.parametrize("vehicle_key", [None, OTHER_KEY])
def test_ground_drops_vehicle_traffic_not_signed_with_its_key(
    vehicle_key: SigningKey | None,
) -> None:
    got: list[str] = []
    ground = MavlinkUdpEndpoint(
        system_id=245,
        component_id=190,
        on_messages=lambda msgs, *_: got.extend(m.get_type() for m in msgs),
        clock=lambda: 0.0,
        signing_key=KEY,
        unix_clock=lambda: UNIX_NOW,
    )
    hb, att = _vehicle_frames(vehicle_key)
    ground.receive(hb, ("127.0.0.1", 14580))
    ground.receive(att, ("127.0.0.1", 14580))
    assert got == ["HEARTBEAT"]  # on the allow-list; the attitude is not
    assert ground.counts.signing_rejected == 1


def test_ground_accepts_vehicle_traffic_signed_with_its_key() -> None:
    got: list[tuple[str, bool]] = []
    ground = MavlinkUdpEndpoint(
        system_id=245,
        component_id=190,
        on_messages=lambda msgs, *_: got.extend((m.get_type(), m.get_signed()) for m in msgs),
        clock=lambda: 0.0,
        signing_key=KEY,
        unix_clock=lambda: UNIX_NOW,
    )
    for f in _vehicle_frames(KEY):
        ground.receive(f, ("127.0.0.1", 14580))
    assert got == [("HEARTBEAT", True), ("ATTITUDE_QUATERNION", True)]
    assert ground.counts.signing_rejected == 0


# Ids outside the dialect: pymavlink's parser returns them before its signature check, so the
# endpoint checks their raw frames itself, by the same rules, on both ends.

VEHICLE = ("127.0.0.1", 14580)
FOREIGN = [link_node_status(1000, 5, 6), time_estimate_to_target(), current_event_sequence(3)]


def _foreign_frames(
    key: SigningKey | None, *, unix_s: float = UNIX_NOW, sysid: int = 1
) -> list[bytes]:
    """LINK_NODE_STATUS, TIME_ESTIMATE_TO_TARGET, CURRENT_EVENT_SEQUENCE framed by a pymavlink
    encoder as ``sysid`` with ``key`` (None: unsigned)."""
    mav = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=1)
    if key is not None:
        mav.signing.secret_key = key.secret
        mav.signing.link_id = 1
        mav.signing.timestamp = timestamp_at(unix_s)
        mav.signing.sign_outgoing = True
    return [bytes(ForeignMavlinkMessage(m).pack(mav)) for m in FOREIGN]


def _signing_ground(key: SigningKey | None = KEY) -> MavlinkUdpEndpoint:
    return MavlinkUdpEndpoint(
        system_id=245,
        component_id=190,
        on_messages=lambda *_: None,
        clock=lambda: 0.0,
        signing_key=key,
        unix_clock=lambda: UNIX_NOW,
    )


@pytest.mark.parametrize("sender_key", [None, OTHER_KEY], ids=["unsigned", "other_key"])
def test_ground_drops_foreign_ids_not_signed_with_its_key(
    sender_key: SigningKey | None, caplog: pytest.LogCaptureFixture
) -> None:
    ground = _signing_ground()
    frames = _foreign_frames(sender_key)
    assert [_msg_id(f) for f in frames] == FOREIGN_IDS
    with caplog.at_level(logging.WARNING):
        for f in frames:
            ground.receive(f, VEHICLE)
    assert ground.counts.signing_rejected == 3
    assert ground.counts.unknown_messages == 0 and ground.counts.bad_data == 0
    kind = "unsigned" if sender_key is None else "bad signature"
    lines = [r.getMessage() for r in caplog.records if "MAVLink signing" in r.getMessage()]
    assert len(lines) == 1 and "message id 8" in lines[0] and kind in lines[0], lines


def test_ground_accepts_foreign_ids_signed_with_its_key_as_unknown_ids() -> None:
    ground = _signing_ground()
    for f in _foreign_frames(KEY):
        ground.receive(f, VEHICLE)
    assert ground.counts.signing_rejected == 0
    assert ground.counts.unknown_messages == 3


def test_ground_without_a_key_counts_foreign_ids_as_unknown_whether_signed_or_not() -> None:
    ground = _signing_ground(None)
    for f in [*_foreign_frames(None), *_foreign_frames(OTHER_KEY)]:
        ground.receive(f, VEHICLE)
    assert ground.counts.unknown_messages == 6 and ground.counts.signing_rejected == 0


def test_foreign_id_replayed_or_stale_is_dropped() -> None:
    ground = _signing_ground()
    genuine = _foreign_frames(KEY)[0]
    ground.receive(genuine, VEHICLE)
    ground.receive(genuine, VEHICLE)  # the same timestamp again
    assert (ground.counts.unknown_messages, ground.counts.signing_rejected) == (1, 1)
    # A new stream (another sysid) more than a minute behind our clock.
    ground.receive(_foreign_frames(KEY, unix_s=UNIX_NOW - 3600.0, sysid=7)[0], VEHICLE)
    assert (ground.counts.unknown_messages, ground.counts.signing_rejected) == (1, 2)


def test_foreign_id_with_a_forged_future_timestamp_does_not_lock_out_the_stream() -> None:
    ground = _signing_ground()
    ground.receive(_foreign_frames(OTHER_KEY, unix_s=UNIX_NOW + 10 * 365 * 86400.0)[0], VEHICLE)
    ground.receive(_foreign_frames(KEY)[0], VEHICLE)
    assert (ground.counts.unknown_messages, ground.counts.signing_rejected) == (1, 1)


def test_a_signed_foreign_id_and_a_known_one_share_the_streams_replay_window() -> None:
    # One stream, one timestamp sequence: a known frame signed after a foreign one moves the
    # window past it, so replaying the foreign frame afterwards is refused.
    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    mav.signing.secret_key = KEY.secret
    mav.signing.link_id = 1
    mav.signing.timestamp = timestamp_at(UNIX_NOW)
    mav.signing.sign_outgoing = True
    foreign = bytes(ForeignMavlinkMessage(FOREIGN[0]).pack(mav))
    att = bytes(mav.attitude_quaternion_encode(1000, 1.0, 0.0, 0.0, 0.0, 0, 0, 0).pack(mav))
    ground = _signing_ground()
    for f in (foreign, att, foreign):
        ground.receive(f, VEHICLE)
    c = ground.counts
    assert (c.unknown_messages, c.messages_in, c.signing_rejected) == (1, 1, 1)


def test_one_datagram_with_refused_known_and_foreign_frames_logs_each_by_name(
    caplog: pytest.LogCaptureFixture,
) -> None:
    ground = _signing_ground()
    unsigned_foreign = _foreign_frames(None)[2]
    _, wrongly_signed_att = _vehicle_frames(OTHER_KEY)
    with caplog.at_level(logging.WARNING):
        ground.receive(unsigned_foreign + wrongly_signed_att, VEHICLE)
    assert ground.counts.signing_rejected == 2
    lines = sorted(r.getMessage() for r in caplog.records if "MAVLink signing" in r.getMessage())
    assert len(lines) == 2
    assert "ATTITUDE_QUATERNION" in lines[0] and "bad signature" in lines[0]
    assert "message id 411" in lines[1] and "unsigned" in lines[1]


def test_px4_link_drops_unsigned_foreign_ids_before_counting_them() -> None:
    # The ground station's own endpoint (its owner counts unknown ids: on_unknown).
    link = Px4Link(Px4LinkConfig(url="udpin://127.0.0.1:0", signing_key=KEY))
    counts = link._endpoint.counts
    for f in _foreign_frames(None):
        link._endpoint.receive(f, VEHICLE)
    assert counts.signing_rejected == 3
    for f in _foreign_frames(KEY, unix_s=time.time()):  # the link signs by the wall clock
        link._endpoint.receive(f, VEHICLE)
    assert counts.signing_rejected == 3
    assert counts.unknown_messages + link._counts.undecoded_messages == 3


@pytest.mark.parametrize("sender_key", [None, OTHER_KEY], ids=["unsigned", "other_key"])
def test_the_vehicle_drops_foreign_ids_not_signed_with_its_key(
    sender_key: SigningKey | None,
) -> None:
    v = Vehicle()
    for f in _foreign_frames(sender_key, sysid=255):
        v.feed(f)
    stats = v.link.stats()
    assert (stats.signing_rejected, stats.unknown_messages) == (3, 0)
    for f in _foreign_frames(KEY, sysid=255):
        v.feed(f)
    stats = v.link.stats()
    assert (stats.signing_rejected, stats.unknown_messages) == (3, 3)
    assert v.received == []


def test_px4_link_signs_with_the_configured_key() -> None:
    # The ground station's own endpoint packs an arm command the signing vehicle obeys.
    link = Px4Link(Px4LinkConfig(url="udpin://127.0.0.1:0", signing_key=KEY))
    endpoint = link._endpoint
    assert endpoint.signing_key_id == KEY.key_id
    msg = endpoint.mav.command_long_encode(
        1, 1, MavCmd.COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0
    )
    v = Vehicle()
    v.feed(endpoint.pack(msg))
    assert v.px4.armed
    assert Px4Link(Px4LinkConfig(url="udpin://127.0.0.1:0"))._endpoint.signing_key_id is None


# ------------------------------------------------------------------------------ the key file


def _write_key(tmp_path: Path, data: bytes, mode: int = 0o600) -> Path:
    p = tmp_path / "key"
    p.write_bytes(data)
    os.chmod(p, mode)
    return p


def test_key_file_raw_or_hex(tmp_path: Path) -> None:
    raw = os.urandom(32)
    assert load_signing_key(_write_key(tmp_path, raw)).secret == raw
    assert load_signing_key(_write_key(tmp_path, raw.hex().encode() + b"\n")).secret == raw
    assert load_signing_key(_write_key(tmp_path, raw.hex().upper().encode())).secret == raw


@pytest.mark.parametrize("mode", [0o644, 0o640, 0o604, 0o660, 0o606])
def test_key_file_readable_by_others_is_refused(tmp_path: Path, mode: int) -> None:
    raw = os.urandom(32)
    p = _write_key(tmp_path, raw, mode)
    with pytest.raises(SigningKeyError) as err:
        load_signing_key(p)
    text = str(err.value)
    assert "chmod 600" in text and f"{mode:04o}" in text and "\n" not in text
    assert raw.hex() not in text.lower()


@pytest.mark.parametrize(
    "data", [b"", b"short", bytes(31), bytes(33), b"zz" * 32, bytes(32), b"00" * 32]
)
def test_bad_key_files_are_refused_without_echoing_them(tmp_path: Path, data: bytes) -> None:
    with pytest.raises(SigningKeyError) as err:
        load_signing_key(_write_key(tmp_path, data))
    assert str(tmp_path / "key") in str(err.value)
    if len(data) > 4:
        assert data.hex() not in str(err.value) and repr(data) not in str(err.value)


def test_demo_takes_the_key_and_refuses_a_bad_file_before_it_starts(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    with pytest.raises(SystemExit):
        main(["demo", "--help"])
    assert "--signing-key FILE" in capsys.readouterr().out
    p = _write_key(tmp_path, os.urandom(32), 0o644)
    args = ["--mission", str(REPO / "missions" / "circle.toml")]
    args += ["--calibration", str(REPO / "calibration")]
    assert main(["demo", *args, "--signing-key", str(p)]) == 2
    captured = capsys.readouterr()
    err = captured.err.strip().splitlines()
    assert len(err) == 1 and "--signing-key" in err[0] and "chmod 600" in err[0]
    assert "dashboard" not in captured.out  # nothing was started


def test_missing_key_file(tmp_path: Path) -> None:
    with pytest.raises(SigningKeyError, match="No such file"):
        load_signing_key(tmp_path / "nope")


def test_the_key_never_prints() -> None:
    cfg = Px4LinkConfig(signing_key=KEY)
    vcfg = VehicleLinkConfig(signing_key=KEY)
    for text in (repr(KEY), str(KEY), repr(cfg), repr(vcfg), f"{KEY}"):
        assert KEY.secret.hex() not in text and repr(KEY.secret) not in text
        assert KEY.key_id in text
    assert SigningKey(KEY.secret) == KEY
    assert KEY != OTHER_KEY
    assert KEY.key_id != OTHER_KEY.key_id
