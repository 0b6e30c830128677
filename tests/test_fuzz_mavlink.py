"""Both MAVLink receive paths under generated input (hypothesis), and the issue's cases.

Ground station: any well-formed message of a type it decodes, with any field values the wire
allows, is published finite and within bounds or dropped and counted as bad input, never raised.
Mock vehicle: any such message leaves it stepping, with every reply and telemetry message
packable and its state finite; out-of-range origins and homes are refused with PX4's answer.
"""

from __future__ import annotations

import asyncio
import logging
import math
import random
import socket
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import development as mavlink2

from groundstation.bench.fuzz_mavlink import (
    GROUND_DECODES,
    INT_RANGES,
    MESSAGE_CLASSES,
    MOCK_DECODES,
    VEHICLE_ADDR,
    GroundHarness,
    MockHarness,
    fuzz_mavlink_ground,
    fuzz_mavlink_mock,
)
from groundstation.edges.mavlink.px4_vehicle_side import VehicleLinkConfig
from groundstation.edges.mavlink.wire import MavCmd

GCS = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
VEHICLE = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
FAILURES = ("tracebacks", "hangs", "silently_wrong")


def _field(ftype: str, length: int) -> st.SearchStrategy[Any]:
    if ftype == "char":
        return st.binary(max_size=length)
    if ftype in ("float", "double"):
        base: st.SearchStrategy[Any] = st.floats(width=32)
    else:
        lo, hi = INT_RANGES[ftype]
        base = st.integers(lo, hi)
    return st.lists(base, min_size=length, max_size=length) if length else base


def message(name: str) -> st.SearchStrategy[Any]:
    """Any message of type ``name`` with any values its fields can carry (NaN and inf too)."""
    cls = MESSAGE_CLASSES[name]
    lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths, strict=True))
    fields = [_field(t, lengths[f]) for f, t in zip(cls.fieldnames, cls.fieldtypes, strict=True)]
    return st.tuples(*fields).map(lambda args: cls(*args))


def _frame(msg: Any, mav: Any) -> bytes:
    return bytes(msg.pack(mav))


# -- hypothesis ---------------------------------------------------------------------------------


@pytest.mark.parametrize("name", GROUND_DECODES)
@settings(max_examples=120, deadline=None)
@given(data=st.data())
def test_ground_station_publishes_only_sane_telemetry(name: str, data: st.DataObject) -> None:
    harness = GroundHarness()
    outcome, detail = harness.offer(_frame(data.draw(message(name)), VEHICLE), VEHICLE_ADDR)
    assert outcome in ("ok", "refused"), detail


@pytest.mark.parametrize("name", MOCK_DECODES)
@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data())
def test_mock_takes_any_message_and_keeps_stepping(name: str, data: st.DataObject) -> None:
    harness = MockHarness(random.Random(data.draw(st.integers(0, 3))))
    outcome, detail = harness.offer(_frame(data.draw(message(name)), GCS), ("127.0.0.1", 14540))
    assert outcome in ("ok", "refused"), detail


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    command=st.one_of(st.sampled_from(list(MavCmd)), st.integers(0, 2**16 - 1)),
    params=st.lists(st.floats(width=32), min_size=7, max_size=7),
    use_int=st.booleans(),
    frame=st.sampled_from((0, 1, 5, 6)),
    xy=st.tuples(st.integers(-(2**31), 2**31 - 1), st.integers(-(2**31), 2**31 - 1)),
)
def test_mock_answers_any_command_with_packable_replies(
    command: int, params: list[float], use_int: bool, frame: int, xy: tuple[int, int]
) -> None:
    harness = MockHarness(random.Random(1))
    if use_int:
        msg = GCS.command_int_encode(1, 1, frame, command, 0, 0, *params[:4], *xy, params[6])
    else:
        msg = GCS.command_long_encode(1, 1, command, 0, *params)
    outcome, detail = harness.offer(_frame(msg, GCS), ("127.0.0.1", 14540))
    assert outcome in ("ok", "refused"), detail
    # What was stored is what EKF2 would take.
    assert harness.px4.origin is None or harness.px4.origin.in_range()


def test_bench_generators_find_no_failure_on_a_small_run() -> None:
    for fuzz in (fuzz_mavlink_ground, fuzz_mavlink_mock):
        counts = fuzz(1500, 7, None)
        assert counts.inputs == 1500
        assert counts.failures == 0, counts.examples
        assert counts.ok > 0 and counts.refused > 0


# -- the issue's cases: ground station --------------------------------------------------------


@pytest.mark.parametrize(
    "q",
    [(math.nan, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 0.0), (math.inf, 0.0, 0.0, 0.0), (2.0, 0, 0, 0)],
)
def test_bad_attitude_quaternion_is_counted_not_published(q: tuple[float, ...]) -> None:
    harness = GroundHarness()
    good = VEHICLE.attitude_quaternion_encode(10, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    assert harness.offer(_frame(good, VEHICLE), VEHICLE_ADDR) == ("ok", "")
    before = harness.link.counters().bad_data
    bad = VEHICLE.attitude_quaternion_encode(20, *q, 0.0, 0.0, 0.0)
    outcome, _ = harness.offer(_frame(bad, VEHICLE), VEHICLE_ADDR)
    assert outcome == "refused"
    assert harness.link.counters().bad_data == before + 1
    assert not harness.samples
    att = harness.link.telemetry().attitude
    assert att is not None and att.time_boot_s == pytest.approx(0.010, abs=1e-9)


@pytest.mark.parametrize(
    "fields",
    [
        (math.inf, 0.0, 0.0, 0.0, 0.0, 0.0),
        (0.0, math.nan, 0.0, 0.0, 0.0, 0.0),
        (0.0, 0.0, 0.0, 0.0, 0.0, -math.inf),
        (1e9, 0.0, 0.0, 0.0, 0.0, 0.0),
    ],
)
def test_bad_local_position_is_counted_not_published(fields: tuple[float, ...]) -> None:
    harness = GroundHarness()
    msg = VEHICLE.local_position_ned_encode(10, *fields)
    assert harness.offer(_frame(msg, VEHICLE), VEHICLE_ADDR)[0] == "refused"
    assert harness.link.counters().bad_data == 1
    assert harness.link.telemetry().local_position is None


def test_a_repeated_bad_kind_is_logged_once_not_per_message(
    caplog: pytest.LogCaptureFixture,
) -> None:
    harness = GroundHarness()
    bad = VEHICLE.attitude_quaternion_encode(20, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    with caplog.at_level(logging.WARNING, logger="groundstation.edges.mavlink.px4_link"):
        for _ in range(50):
            harness.offer(_frame(bad, VEHICLE), VEHICLE_ADDR)
    lines = [r for r in caplog.records if "ATTITUDE_QUATERNION" in r.getMessage()]
    assert len(lines) == 1
    assert harness.link.counters().bad_data == 50


# -- the issue's cases: the mock ----------------------------------------------------------------


def _ack(harness: MockHarness, msg: Any) -> list[Any]:
    harness.offer(_frame(msg, GCS), ("127.0.0.1", 14540))
    return [o for o in harness._replies if type(o).__name__ == "CommandAckOut"]


def test_set_global_origin_with_3e6_m_altitude_fails_as_ekf2_does() -> None:
    harness = MockHarness(random.Random(3), with_origin=False)
    long_cmd = GCS.command_long_encode(
        1, 1, MavCmd.DO_SET_GLOBAL_ORIGIN, 0, 0, 0, 0, 0, 47.4, 8.5, 3e6
    )
    (ack,) = _ack(harness, long_cmd)
    assert ack.result.name == "FAILED"
    int_cmd = GCS.command_int_encode(
        1, 1, 0, MavCmd.DO_SET_GLOBAL_ORIGIN, 0, 0, 0, 0, 0, 0, 474_000_000, 85_000_000, 3e6
    )
    (ack,) = _ack(harness, int_cmd)
    assert ack.result.name == "FAILED"
    assert harness.px4.origin is None
    # The message form has no ACK: counted, not stored (2e6 m: 3e6 m does not fit its int32 mm).
    harness.offer(
        _frame(GCS.set_gps_global_origin_encode(1, 474_000_000, 85_000_000, 2_000_000_000), GCS),
        ("127.0.0.1", 14540),
    )
    assert harness.px4.origin is None
    assert harness.px4.counters["origin_out_of_range"] == 3  # the two commands and this
    # A sane origin is still taken.
    ok = GCS.command_long_encode(1, 1, MavCmd.DO_SET_GLOBAL_ORIGIN, 0, 0, 0, 0, 0, 47.4, 8.5, 400)
    (ack,) = _ack(harness, ok)
    assert ack.result.name == "ACCEPTED" and harness.px4.origin is not None


def test_set_home_1e9_is_denied_and_get_home_position_still_packs() -> None:
    harness = MockHarness(random.Random(0), with_origin=True)
    for p5, p6, p7 in ((1e9, 8.5, 400.0), (47.4, 1e9, 400.0), (47.4, 8.5, 1e9)):
        home = GCS.command_long_encode(1, 1, MavCmd.DO_SET_HOME, 0, 0, 0, 0, 0, p5, p6, p7)
        (ack,) = _ack(harness, home)
        assert ack.result.name == "DENIED"
    assert harness.px4.home is None
    get = GCS.command_long_encode(1, 1, MavCmd.GET_HOME_POSITION, 0, 0, 0, 0, 0, 0, 0, 0)
    outcome, detail = harness.offer(_frame(get, GCS), ("127.0.0.1", 14540))
    assert outcome in ("ok", "refused"), detail


def test_origin_at_a_pole_gives_packable_global_positions() -> None:
    harness = MockHarness(random.Random(5), with_origin=False)
    pole = GCS.command_long_encode(1, 1, MavCmd.DO_SET_GLOBAL_ORIGIN, 0, 0, 0, 0, 0, 90.0, 0, 0)
    (ack,) = _ack(harness, pole)
    assert ack.result.name == "ACCEPTED"
    lat, lon, _ = harness.px4._global((5.0, 3.0, 1.0))
    assert -90.0 <= lat <= 90.0 and -180.0 <= lon < 180.0


# -- the mock service keeps stepping (one real UDP socket) --------------------------------------


def _recv_all(sock: socket.socket) -> list[Any]:
    parser = mavlink2.MAVLink(None)
    parser.robust_parsing = True
    msgs: list[Any] = []
    while True:
        try:
            data = sock.recv(65536)
        except BlockingIOError:
            return msgs
        msgs.extend(m for m in parser.parse_buffer(data) or [] if m.get_type() != "BAD_DATA")


def test_mock_service_refuses_the_issue_inputs_and_keeps_sending_telemetry() -> None:
    from groundstation.mock.service import MockConfig, MockMocapConfig, MockVehicleService

    gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    gcs.bind(("127.0.0.1", 0))
    gcs.setblocking(False)

    async def scenario() -> None:
        config = MockConfig(
            link=VehicleLinkConfig(
                bind_host="127.0.0.1", bind_port=0, target_port=gcs.getsockname()[1]
            ),
            mocap=MockMocapConfig(enabled=False),
        )
        service = MockVehicleService(config)
        await service.start()
        try:
            dest = service.link.local_address
            for msg in (
                GCS.command_long_encode(
                    1, 1, MavCmd.DO_SET_GLOBAL_ORIGIN, 0, 0, 0, 0, 0, 47, 8, 3e6
                ),
                GCS.command_long_encode(
                    1, 1, MavCmd.DO_SET_GLOBAL_ORIGIN, 0, 0, 0, 0, 0, 47, 8, 4e2
                ),
                GCS.command_long_encode(1, 1, MavCmd.DO_SET_HOME, 0, 0, 0, 0, 0, 1e9, 1e9, 1e9),
                GCS.command_long_encode(1, 1, MavCmd.GET_HOME_POSITION, 0, 0, 0, 0, 0, 0, 0, 0),
            ):
                gcs.sendto(_frame(msg, GCS), dest)
            await asyncio.sleep(0.3)
            first = _recv_all(gcs)
            t_before = service.px4.vehicle.t_s
            await asyncio.sleep(0.3)
            later = _recv_all(gcs)
            assert service.px4.vehicle.t_s > t_before + 0.2
        finally:
            await service.stop()
        acks = [(m.command, m.result) for m in first if m.get_type() == "COMMAND_ACK"]
        assert acks == [
            (MavCmd.DO_SET_GLOBAL_ORIGIN, mavlink2.MAV_RESULT_FAILED),
            (MavCmd.DO_SET_GLOBAL_ORIGIN, mavlink2.MAV_RESULT_ACCEPTED),
            (MavCmd.DO_SET_HOME, mavlink2.MAV_RESULT_DENIED),
            (MavCmd.GET_HOME_POSITION, mavlink2.MAV_RESULT_ACCEPTED),
        ]
        # Still stepping and streaming 300 ms later (attitude at 50 Hz).
        kinds = [m.get_type() for m in later]
        assert kinds.count("ATTITUDE_QUATERNION") >= 5
        assert service.errors == {}

    try:
        asyncio.run(scenario())
    finally:
        gcs.close()


def test_mock_service_survives_a_failing_step_and_logs_it_once(
    caplog: pytest.LogCaptureFixture,
) -> None:
    from groundstation.mock.service import MockConfig, MockMocapConfig, MockVehicleService

    async def scenario() -> None:
        config = MockConfig(
            link=VehicleLinkConfig(bind_host="127.0.0.1", bind_port=0, target_port=9),
            mocap=MockMocapConfig(enabled=False),
        )
        service = MockVehicleService(config)
        real_step = service.px4.step
        calls = {"n": 0}

        def failing_step(t_s: float) -> None:
            calls["n"] += 1
            if calls["n"] <= 10:
                raise OverflowError("injected")
            real_step(t_s)

        service.px4.step = failing_step  # type: ignore[method-assign]
        await service.start()
        try:
            await asyncio.sleep(0.3)
        finally:
            await service.stop()
        assert service.errors == {"step:OverflowError": 10}
        assert calls["n"] > 30
        assert service.px4.vehicle.t_s > 0.1

    with caplog.at_level(logging.WARNING, logger="groundstation.mock.service"):
        asyncio.run(scenario())
    assert len([r for r in caplog.records if "injected" in r.getMessage()]) == 1
