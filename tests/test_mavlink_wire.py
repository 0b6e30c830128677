"""The MAVLink wire module both ends share: dialect enums, parameter packing, the global origin,
the UDP endpoint's framing and counters; and that pymavlink stays behind the adapter."""

from __future__ import annotations

import math
import re
import struct
from pathlib import Path
from typing import Any

import pytest
from hypothesis import given
from hypothesis import strategies as st
from pymavlink.dialects.v20 import development as mavlink2

from groundstation.edges.mavlink import wire
from groundstation.edges.mavlink.px4_link import Px4Link
from groundstation.edges.mavlink.px4_vehicle_side import Px4VehicleLink, VehicleLinkConfig
from groundstation.edges.mavlink.udp import MavlinkUdpEndpoint
from groundstation.edges.mavlink.wire import GlobalOrigin, MavResult, ParamType
from groundstation.mock.px4 import FORCE_MAGIC

PACKAGE = Path(__file__).resolve().parents[1] / "groundstation"


@pytest.mark.parametrize(
    ("enum", "prefix"),
    [
        (wire.MavResult, "MAV_RESULT_"),
        (wire.LandedState, "MAV_LANDED_STATE_"),
        (wire.ParamType, "MAV_PARAM_TYPE_"),
        (wire.EstimatorType, "MAV_ESTIMATOR_TYPE_"),
        (wire.Severity, "MAV_SEVERITY_"),
        (wire.SystemStatus, "MAV_STATE_"),
        (wire.MavCmd, "MAV_CMD_"),
    ],
)
def test_enum_values_are_the_dialects(enum: Any, prefix: str) -> None:
    for member in enum:
        if member is MavResult.UNKNOWN:
            continue
        assert getattr(mavlink2, prefix + member.name) == member.value


def test_unknown_results_keep_a_sentinel_outside_the_dialect() -> None:
    assert wire.result_from_code(mavlink2.MAV_RESULT_DENIED) is MavResult.DENIED
    assert wire.result_from_code(200) is MavResult.UNKNOWN
    assert MavResult.UNKNOWN.value not in mavlink2.enums["MAV_RESULT"]


def test_one_force_magic_for_both_sides() -> None:
    assert FORCE_MAGIC == wire.ARM_DISARM_FORCE_MAGIC == 21196


@given(st.integers(-(2**31), 2**31 - 1))
def test_int32_params_travel_bytewise(value: int) -> None:
    raw4 = wire.param_to_bytes(value, ParamType.INT32)
    assert raw4 == struct.pack("<i", value)
    assert wire.param_from_bytes(raw4, ParamType.INT32) == value
    raw = wire.pack_param_value(value, ParamType.INT32)
    if math.isnan(raw):
        # Signalling-NaN bit patterns may be quietened by float conversions; PX4's small enum
        # and bitmask parameters never land there (the link decodes from the payload bytes).
        return
    assert struct.pack("<f", raw) == raw4
    assert wire.unpack_param_value(raw, ParamType.INT32) == value


@pytest.mark.parametrize(
    ("ptype", "fmt", "value"),
    [
        (ParamType.UINT8, "<B", 200),
        (ParamType.INT8, "<b", -5),
        (ParamType.UINT16, "<H", 60000),
        (ParamType.INT16, "<h", -30000),
        (ParamType.UINT32, "<I", 4_000_000_000),
    ],
)
def test_short_int_params_sit_in_the_low_bytes(ptype: ParamType, fmt: str, value: int) -> None:
    raw4 = wire.param_to_bytes(value, ptype)
    assert raw4 == struct.pack(fmt, value).ljust(4, b"\x00")
    assert wire.param_from_bytes(raw4, ptype) == value


def test_real32_params_are_plain_floats() -> None:
    assert wire.pack_param_value(1.5, ParamType.REAL32) == 1.5
    assert wire.param_from_bytes(struct.pack("<f", -0.25), ParamType.REAL32) == -0.25


def test_param_packing_survives_a_pymavlink_round_trip() -> None:
    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    raw = wire.pack_param_value(-1, ParamType.INT32)
    frame = mav.param_value_encode(b"EKF2_HGT_REF", raw, ParamType.INT32, 10, 3).pack(mav)
    (msg,) = mavlink2.MAVLink(None).parse_buffer(frame)
    assert wire.unpack_param_value(msg.param_value, msg.param_type) == -1


@given(
    st.floats(-90.0, 90.0),
    st.floats(-180.0, 180.0),
    st.floats(-500.0, 9000.0),
)
def test_global_origin_wire_round_trip(lat: float, lon: float, alt: float) -> None:
    lat_e7, lon_e7, alt_mm = GlobalOrigin(lat, lon, alt).to_wire()
    back = GlobalOrigin.from_wire(lat_e7, lon_e7, alt_mm)
    # degE7 resolves 1e-7 deg, millimetres 1e-3 m: half a step is the rounding bound.
    assert back.lat_deg == pytest.approx(lat, abs=0.5e-7 + 1e-12)
    assert back.lon_deg == pytest.approx(lon, abs=0.5e-7 + 1e-12)
    assert back.alt_m == pytest.approx(alt, abs=0.5e-3 + 1e-12)


# ------------------------------------------------------------------------------ the endpoint


def _frame(seq_from: Any) -> bytes:
    return bytes(seq_from.heartbeat_encode(2, 12, 1, 0, 3).pack(seq_from))


def _endpoint() -> tuple[MavlinkUdpEndpoint, list[Any], list[tuple[str, bytes]]]:
    got: list[Any] = []
    bad: list[tuple[str, bytes]] = []
    ep = MavlinkUdpEndpoint(
        system_id=1,
        component_id=1,
        on_messages=lambda msgs, src, t: got.extend(msgs),
        on_bad=lambda reason, data, src: bad.append((reason, data)),
        clock=lambda: 0.0,
    )
    return ep, got, bad


def test_a_truncated_tail_is_counted_and_does_not_poison_the_next_datagram() -> None:
    ep, got, bad = _endpoint()
    sender = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    good = _frame(sender)
    ep.receive(good + good[: len(good) // 2], ("127.0.0.1", 1))
    ep.receive(_frame(sender), ("127.0.0.1", 1))
    assert len(got) == 2 and all(m.get_type() == "HEARTBEAT" for m in got)
    c = ep.counts
    assert (c.datagrams_in, c.messages_in, c.truncated_datagrams) == (2, 2, 1)
    assert bad == [("truncated", good[: len(good) // 2])]


def test_garbage_and_unknown_ids_are_counted_never_delivered() -> None:
    ep, got, bad = _endpoint()
    payload = b"\x01\x02\x03"
    unknown = (
        struct.pack("<BBBBBBB", 0xFD, len(payload), 0, 0, 0, 1, 1)
        + (60000).to_bytes(3, "little")
        + payload
        + b"\x00\x00"
    )
    ep.receive(b"\x00garbage\xff", ("127.0.0.1", 1))
    ep.receive(unknown, ("127.0.0.1", 1))
    assert got == []
    assert ep.counts.bad_data >= 1 and ep.counts.unknown_messages == 1
    assert len(bad) == ep.counts.bad_data


def test_a_raising_handler_is_counted() -> None:
    def boom(*_: Any) -> None:
        raise RuntimeError("handler bug")

    ep = MavlinkUdpEndpoint(system_id=1, component_id=1, on_messages=boom, clock=lambda: 0.0)
    ep.receive(_frame(mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)), ("127.0.0.1", 1))
    assert ep.counts.callback_errors == 1


def test_both_sides_use_the_one_endpoint_and_counter_names() -> None:
    gcs = Px4Link()
    vehicle = Px4VehicleLink(VehicleLinkConfig(), lambda rx: None)
    assert isinstance(gcs._endpoint, MavlinkUdpEndpoint)
    assert isinstance(vehicle, MavlinkUdpEndpoint)
    shared = {"datagrams_in", "messages_in", "messages_out", "bad_data", "truncated_datagrams"}
    assert shared <= set(vars(gcs.counters())) and shared <= set(vars(vehicle.stats()))


def test_pymavlink_stays_behind_the_mavlink_adapter() -> None:
    allowed = (PACKAGE / "edges" / "mavlink", PACKAGE / "mock")
    pattern = re.compile(r"^\s*(from\s+pymavlink\S*\s+import|import\s+pymavlink)", re.MULTILINE)
    offenders = [
        str(path.relative_to(PACKAGE))
        for path in PACKAGE.rglob("*.py")
        if not any(path.is_relative_to(a) for a in allowed) and pattern.search(path.read_text())
    ]
    assert offenders == []
    direct = [
        str(path.relative_to(PACKAGE))
        for path in (PACKAGE / "edges" / "mavlink").glob("*.py")
        if path.name != "wire.py" and pattern.search(path.read_text())
    ]
    assert direct == [], "only wire.py imports the dialect; others use wire.dialect"


def test_no_nan_hides_in_a_real32_pack() -> None:
    assert math.isnan(wire.pack_param_value(math.nan, ParamType.REAL32))


@given(
    st.tuples(*[st.floats(-3.0, 3.0)] * 3),
    st.tuples(*[st.floats(-1.0, 1.0)] * 4).filter(lambda q: math.hypot(*q) > 0.1),
    st.floats(1e-4, 0.05),
    st.floats(1e-3, 0.5),
)
def test_odometry_velocity_and_covariance_survive_the_wire(
    v: tuple[float, float, float],
    q_raw: tuple[float, float, float, float],
    pos_std: float,
    vel_std: float,
) -> None:
    """What the ground station's VisionForwarder puts in ODOMETRY (velocity in body FRD, the
    per-axis standard deviations on the covariance diagonals) is what the vehicle side decodes,
    back in world ENU. Tolerance: the wire carries float32 (relative 1e-6 of the magnitudes)."""
    import numpy as np

    from groundstation.core.signals import PoseSample
    from groundstation.edges.mavlink.link_config import VisionConfig
    from groundstation.edges.mavlink.streams import VisionForwarder
    from groundstation.edges.mavlink.vehicle_codec import decode

    n = math.hypot(*q_raw)
    q = np.array([c / n for c in q_raw])
    fwd = VisionForwarder(VisionConfig(position_std_m=pos_std))
    pose = PoseSample(t_s=1.0, p_world_m=np.array([0.5, -0.2, 1.0]), q_world_body=q)
    msg = fwd.message(mavlink2.MAVLink(None), pose, np.array(v), 1.0, velocity_std_mps=vel_std)
    frame = msg.pack(mavlink2.MAVLink(None, srcSystem=1, srcComponent=1))
    (rx,) = mavlink2.MAVLink(None).parse_buffer(frame)
    got = decode(rx)
    assert got is not None and got.v_world_mps is not None
    np.testing.assert_allclose(got.v_world_mps, v, rtol=0.0, atol=1e-5)
    assert got.position_std_m == pytest.approx(pos_std, rel=1e-6)
    assert got.velocity_std_mps == pytest.approx(vel_std, rel=1e-6)


def test_odometry_without_velocity_or_covariance_decodes_as_unknown() -> None:
    import numpy as np

    from groundstation.core.signals import PoseSample
    from groundstation.edges.mavlink.link_config import VisionConfig
    from groundstation.edges.mavlink.streams import VisionForwarder
    from groundstation.edges.mavlink.vehicle_codec import decode

    pose = PoseSample(t_s=1.0, p_world_m=np.zeros(3), q_world_body=np.array([1.0, 0, 0, 0]))
    msg = VisionForwarder(VisionConfig()).message(mavlink2.MAVLink(None), pose, None, 1.0)
    (rx,) = mavlink2.MAVLink(None).parse_buffer(
        msg.pack(mavlink2.MAVLink(None, srcSystem=1, srcComponent=1))
    )
    got = decode(rx)
    assert got is not None
    assert (got.v_world_mps, got.position_std_m, got.velocity_std_mps) == (None, None, None)
