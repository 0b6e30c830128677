"""Fuzzing the two MAVLink receive paths, in process (no sockets), as ``bench/fuzz.py`` does the
file and mocap surfaces.

- ``mavlink_ground``: frames a vehicle (or anybody else) might send to the ground station,
  through :class:`~groundstation.edges.mavlink.px4_link.Px4Link`'s datagram entry point: framing,
  the vehicle filter, COMMAND_ACK / TIMESYNC handling and the telemetry decoders. Every sample
  published to ``on_telemetry`` is checked: finite (NaN only where the wire says "not
  reported"), unit quaternions, positions, velocities and rates within ``telemetry.py``'s bounds,
  an origin EKF2 accepts.
- ``mavlink_mock``: frames a ground station (or anybody else) might send to the mock vehicle,
  through :class:`~groundstation.edges.mavlink.px4_vehicle_side.Px4VehicleLink`'s decoder into
  :meth:`MockPx4.handle`; every reply is encoded and packed, and the mock is stepped with its
  telemetry encoded and packed after each input, as ``mock/service.py``'s physics task does.
  Checked: the vehicle's state and EKF2's estimate stay finite, a stored origin is one EKF2
  accepts, home is finite.

Inputs: messages of every type each side decodes, from plausible templates with some fields
replaced by extreme values (NaN, inf, float32's largest, huge, zero quaternions, integer limits),
or with every field random; COMMAND_LONG / COMMAND_INT with the handled commands (and random
ones) and random parameters; other dialect messages; wrong system ids and addresses; truncated,
bit-flipped, concatenated and random frames. Outcomes as in :class:`~groundstation.bench.fuzz.
FuzzCounts`: ``refused`` = a bad-input counter (link or mock) grew or a command was answered
other than ACCEPTED; ``tracebacks`` = an exception reached a guard (the link's callback guard,
the mock service's loop guard) or a reply could not be packed; ``silently_wrong`` = a check
above failed.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import random
import struct
import time
from collections.abc import Callable, Iterator
from typing import Any

import numpy as np

from groundstation.bench.fuzz import HANG_S, FuzzCounts, _Hang, _tick, _time_limit
from groundstation.core.attitude.px4_like import Px4AttitudeConfig, Px4LikeAttitude
from groundstation.core.params import PAPER_VEHICLE
from groundstation.core.vehicle import SimulatedVehicle
from groundstation.edges.mavlink import telemetry as tm
from groundstation.edges.mavlink.link_config import Px4LinkConfig
from groundstation.edges.mavlink.px4_link import Px4Link
from groundstation.edges.mavlink.px4_vehicle_side import Px4VehicleLink, VehicleLinkConfig
from groundstation.edges.mavlink.vehicle_codec import encode
from groundstation.edges.mavlink.vehicle_messages import (
    CommandAckOut,
    Outbound,
    Received,
    SetGlobalOriginIn,
)
from groundstation.edges.mavlink.wire import GlobalOrigin, MavCmd, MavResult
from groundstation.edges.mavlink.wire import dialect as mavlink2
from groundstation.live.stats import BAD_LINK_COUNTERS
from groundstation.mock.px4 import MockPx4, MockPx4Config

VEHICLE_ADDR = ("127.0.0.1", 14580)
GCS_ADDR = ("127.0.0.1", 14540)
STREAM = 200
"""Inputs per fresh link (and mock): state carries over within a stream."""
DT_S = 0.004
"""Mock time per physics step (the service's 250 Hz)."""

FLOAT32_MAX = 3.4028234663852886e38
EXTREME_FLOATS = (
    math.nan,
    math.inf,
    -math.inf,
    FLOAT32_MAX,
    -FLOAT32_MAX,
    1e30,
    -1e30,
    1e9,
    -1e9,
    3e6,
    1e5,
    -12_000.0,
    1.4e-45,
    0.0,
    -0.0,
    1.0,
    -1.0,
    90.0001,
    -180.0001,
    2.0,
)
"""Values a float field is set to when it is made extreme (all representable as float32)."""

INT_RANGES = {
    "uint8_t": (0, 2**8 - 1),
    "int8_t": (-(2**7), 2**7 - 1),
    "uint16_t": (0, 2**16 - 1),
    "int16_t": (-(2**15), 2**15 - 1),
    "uint32_t": (0, 2**32 - 1),
    "int32_t": (-(2**31), 2**31 - 1),
    "uint64_t": (0, 2**64 - 1),
    "int64_t": (-(2**63), 2**63 - 1),
}

GROUND_DECODES = (
    "HEARTBEAT",
    "ATTITUDE_QUATERNION",
    "LOCAL_POSITION_NED",
    "EXTENDED_SYS_STATE",
    "SYS_STATUS",
    "BATTERY_STATUS",
    "ESTIMATOR_STATUS",
    "GPS_GLOBAL_ORIGIN",
    "STATUSTEXT",
    "PARAM_VALUE",
    "COMMAND_ACK",
    "TIMESYNC",
)
"""Every message type the ground station acts on."""
MOCK_DECODES = (
    "HEARTBEAT",
    "COMMAND_LONG",
    "COMMAND_INT",
    "SET_GPS_GLOBAL_ORIGIN",
    "ODOMETRY",
    "VISION_POSITION_ESTIMATE",
    "SET_ATTITUDE_TARGET",
    "SET_POSITION_TARGET_LOCAL_NED",
    "PARAM_REQUEST_LIST",
    "PARAM_REQUEST_READ",
    "PARAM_SET",
    "TIMESYNC",
    "PING",
    "SET_MODE",
)
"""Every message type the mock vehicle acts on."""

MESSAGE_CLASSES = {cls.msgname: cls for cls in mavlink2.mavlink_map.values()}
_ALL_NAMES = tuple(sorted(MESSAGE_CLASSES))


# ------------------------------------------------------------------------------ generators


def random_value(rng: random.Random, ftype: str, extreme: bool) -> Any:
    """One scalar of MAVLink type ``ftype``: extreme (limits, NaN, inf, ...) or moderate."""
    if ftype in ("float", "double"):
        if extreme:
            return rng.choice(EXTREME_FLOATS)
        return rng.choice((rng.uniform(-10.0, 10.0), rng.uniform(-1e4, 1e4), rng.randint(-3, 3)))
    lo, hi = INT_RANGES[ftype]
    if extreme:
        return rng.choice((lo, hi, 0, 1, hi // 2 + 1, -1 if lo < 0 else hi - 1))
    return rng.randint(max(lo, -1000), min(hi, 1000))


def _field_value(rng: random.Random, ftype: str, length: int, extreme: bool) -> Any:
    if ftype == "char":
        n = rng.randint(0, max(1, length))
        return bytes(rng.randrange(0, 256) if extreme else rng.randrange(32, 127) for _ in range(n))
    if length:
        return [random_value(rng, ftype, extreme and rng.random() < 0.5) for _ in range(length)]
    return random_value(rng, ftype, extreme)


def _unit_quat(rng: random.Random) -> list[float]:
    q = [rng.gauss(0.0, 1.0) for _ in range(4)]
    n = math.sqrt(sum(c * c for c in q)) or 1.0
    return [c / n for c in q]


def _template(rng: random.Random, name: str) -> dict[str, Any]:
    """Plausible values for the fields that decide whether a message is sane."""
    u = rng.uniform
    if name == "ATTITUDE_QUATERNION":
        q = _unit_quat(rng)
        return {"q1": q[0], "q2": q[1], "q3": q[2], "q4": q[3], "rollspeed": u(-3, 3)}
    if name == "LOCAL_POSITION_NED":
        return {k: u(-5, 5) for k in ("x", "y", "z", "vx", "vy", "vz")}
    if name in ("GPS_GLOBAL_ORIGIN", "SET_GPS_GLOBAL_ORIGIN"):
        return {
            "latitude": round(u(-90, 90) * 1e7),
            "longitude": round(u(-180, 180) * 1e7),
            "altitude": round(u(-500, 5000) * 1e3),
            "target_system": 1,
        }
    if name == "ESTIMATOR_STATUS":
        return {k: u(0, 2) for k in ("vel_ratio", "pos_horiz_ratio", "pos_vert_ratio")}
    if name == "PARAM_VALUE":
        return {"param_value": u(-100, 100), "param_type": 9, "param_id": b"MPC_XY_VEL_MAX"}
    if name == "HEARTBEAT":
        return {
            "type": 2,
            "autopilot": 12,
            "base_mode": rng.choice((81, 209)),
            "mavlink_version": 3,
        }
    if name in ("COMMAND_LONG", "COMMAND_INT"):
        return {
            "command": int(rng.choice(list(MavCmd)))
            if rng.random() < 0.9
            else rng.randrange(2**16),
            "target_system": 1 if rng.random() < 0.9 else rng.randrange(256),
            "target_component": rng.choice((0, 1, 1, 1, 190)),
            "param1": rng.choice((0.0, 1.0, 6.0, 29.0, 49.0, 242.0, rng.uniform(-10, 10))),
            "param2": rng.choice((0.0, 1.0, 6.0, 21196.0, 1e4, rng.uniform(-1e6, 1e6))),
            "param5": u(-90, 90),
            "param6": u(-180, 180),
            "param7": u(-100, 3000),
            "x": round(u(-90, 90) * 1e7),
            "y": round(u(-180, 180) * 1e7),
            "z": u(-100, 3000),
            "frame": rng.choice((0, 5, 6, 1)),
        }
    if name == "SET_ATTITUDE_TARGET":
        q = _unit_quat(rng)
        return {
            "q": q,
            "thrust": u(0, 1),
            "type_mask": rng.choice((7, 0, 128, 71)),
            "target_system": 1,
        }
    if name == "SET_POSITION_TARGET_LOCAL_NED":
        return {
            **{k: u(-3, 3) for k in ("x", "y", "z", "vx", "vy", "vz", "afx", "afy", "afz", "yaw")},
            "coordinate_frame": 1,
            "type_mask": rng.choice((0, 0xDF8, 0xDC7, 0x3F, rng.randrange(2**16))),
            "target_system": 1,
            "target_component": 1,
        }
    if name == "ODOMETRY":
        return {
            "q": _unit_quat(rng),
            "frame_id": 1,
            "child_frame_id": rng.choice((1, 8, 12)),
            "estimator_type": rng.choice((1, 2, 3, 6)),
            **{k: u(-2, 2) for k in ("x", "y", "z", "vx", "vy", "vz")},
        }
    if name in ("PARAM_SET", "PARAM_REQUEST_READ"):
        return {
            "param_id": rng.choice((b"COM_OF_LOSS_T", b"EKF2_EV_CTRL", b"MPC_THR_HOVER", b"X")),
            "param_type": rng.choice((6, 9)),
            "target_system": 1,
            "target_component": 1,
            "param_index": -1,
        }
    return {}


def random_message(rng: random.Random, name: str) -> Any:
    """One message of type ``name``: its template with some fields made extreme, or every field
    random (moderate or extreme)."""
    cls = MESSAGE_CLASSES[name]
    mode = rng.random()
    template = _template(rng, name) if mode < 0.75 else {}
    extreme_p = 0.15 if mode < 0.75 else rng.choice((0.0, 0.3, 1.0))
    lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths, strict=True))
    args = []
    for field, ftype in zip(cls.fieldnames, cls.fieldtypes, strict=True):
        length = lengths[field]
        if field in template and rng.random() >= extreme_p:
            args.append(template[field])
        else:
            args.append(_field_value(rng, ftype, length, rng.random() < max(extreme_p, 0.05)))
    if name == "ATTITUDE_QUATERNION" and rng.random() < 0.05:
        args[1:5] = [0.0, 0.0, 0.0, 0.0]
    return cls(*args)


def _garble(rng: random.Random, data: bytes) -> bytes:
    """A truncated, bit-flipped, doubled, padded or random frame."""
    r = rng.random()
    b = bytearray(data)
    if r < 0.3:
        return bytes(b[: rng.randrange(len(b))])
    if r < 0.55:
        for _ in range(rng.randint(1, 3)):
            i = rng.randrange(len(b))
            b[i] ^= 1 << rng.randrange(8)
        return bytes(b)
    if r < 0.7:
        return bytes(b) + bytes(b)
    if r < 0.85:
        return bytes(b) + bytes(rng.randrange(256) for _ in range(rng.randint(1, 40)))
    return bytes(rng.randrange(256) for _ in range(rng.choice((0, 1, 12, 40, 280))))


def mavlink_inputs(
    rng: random.Random, names: tuple[str, ...], sysid: int, compid: int, home: tuple[str, int]
) -> Iterator[tuple[bytes, tuple[str, int], str]]:
    """Endless (datagram, source address, note) for one side: messages of ``names`` (80 %) or
    of any dialect type, from ``sysid``/``compid`` at ``home`` mostly, some garbled."""
    senders: dict[tuple[int, int], Any] = {}
    while True:
        name = rng.choice(names) if rng.random() < 0.8 else rng.choice(_ALL_NAMES)
        ids = (sysid, compid) if rng.random() < 0.9 else (rng.randrange(256), rng.randrange(256))
        mav = senders.get(ids)
        if mav is None:
            mav = senders[ids] = mavlink2.MAVLink(None, srcSystem=ids[0], srcComponent=ids[1])
        try:
            data = bytes(random_message(rng, name).pack(mav))
        except (OverflowError, struct.error):
            continue  # struct refused a generated value: the generator's limit, not the code's
        note = f"{name} from {ids}"
        if rng.random() < 0.1:
            data = _garble(rng, data)
            note += " garbled"
        addr = home if rng.random() < 0.95 else ("127.0.0.1", rng.randrange(1024, 65536))
        yield data, addr, note


# ------------------------------------------------------------------------------ checks


def _finite(x: Any) -> bool:
    return bool(np.all(np.isfinite(np.asarray(x, dtype=float))))


def check_telemetry(sample: Any) -> str | None:
    """Why a published telemetry sample is wrong, or None."""
    if not math.isfinite(sample.t_s):
        return f"t_s not finite: {sample}"
    if isinstance(sample, tm.AttitudeTelemetry):
        q = np.asarray(sample.q_world_body, dtype=float)
        if not _finite(q) or abs(float(np.linalg.norm(q)) - 1.0) > 1e-6 or q[0] < 0.0:
            return f"attitude quaternion not unit: {q}"
        w = sample.omega_body_radps
        if not all(tm.BODY_RATE_RADPS.contains(float(c)) for c in w):
            return f"body rates out of bounds: {w}"
    elif isinstance(sample, tm.LocalPositionTelemetry):
        if not all(tm.LOCAL_POSITION_M.contains(float(c)) for c in sample.p_world_m):
            return f"local position out of bounds: {sample.p_world_m}"
        if not all(tm.LOCAL_VELOCITY_MPS.contains(float(c)) for c in sample.v_world_mps):
            return f"local velocity out of bounds: {sample.v_world_mps}"
    elif isinstance(sample, tm.BatteryTelemetry):
        r = sample.remaining_fraction
        if not (math.isnan(r) or 0.0 <= r <= 1.0):
            return f"battery remaining {r}"
        if math.isinf(sample.voltage_v) or math.isinf(sample.current_a):
            return f"battery not finite: {sample}"
    elif isinstance(sample, tm.GlobalOriginTelemetry):
        if not sample.origin.in_range():
            return f"origin out of range: {sample.origin}"
    elif isinstance(sample, tm.EstimatorStatus):
        for f in dataclasses.fields(sample):
            v = getattr(sample, f.name)
            if (
                isinstance(v, float)
                and f.name != "t_s"
                and not (math.isnan(v) or 0.0 <= v < math.inf)
            ):
                return f"EstimatorStatus.{f.name} = {v} (NaN = not reported, else finite >= 0)"
    else:
        for f in dataclasses.fields(sample):
            v = getattr(sample, f.name)
            if isinstance(v, float) and not math.isfinite(v):
                return f"{type(sample).__name__}.{f.name} = {v}"
    return None


def check_mock(px4: MockPx4) -> str | None:
    """Why the mock's state is wrong, or None."""
    s = px4.vehicle.state
    for name in ("p_world_m", "v_world_mps", "q_world_body", "w_body_radps"):
        if not _finite(getattr(s, name)):
            return f"vehicle {name} not finite: {getattr(s, name)}"
    p, v = px4.ekf2.estimate()
    if not (_finite(p) and _finite(v)):
        return f"EKF2 estimate not finite: {p} {v}"
    if px4.origin is not None and not px4.origin.in_range():
        return f"origin stored out of range: {px4.origin}"
    if px4.home is not None and not _finite(px4.home.p_local_m):
        return f"home not finite: {px4.home}"
    return None


# ------------------------------------------------------------------------------ harnesses


class GroundHarness:
    """A Px4Link (never started: no socket) that has discovered a vehicle at VEHICLE_ADDR."""

    def __init__(self) -> None:
        self.t_s = 0.0
        self.samples: list[Any] = []
        self.link = Px4Link(
            Px4LinkConfig(), clock=lambda: self.t_s, on_telemetry=self.samples.append
        )
        # The endpoint's datagram entry point, as the socket calls it.
        self._endpoint = self.link._endpoint
        self._errors: list[BaseException] = []
        inner = self._endpoint._on_messages

        def recording(msgs: list[Any], addr: tuple[str, int], t_s: float) -> None:
            try:
                inner(msgs, addr, t_s)
            except Exception as exc:
                self._errors.append(exc)
                raise

        self._endpoint._on_messages = recording
        hb = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
        self._endpoint.receive(bytes(hb.heartbeat_encode(2, 12, 81, 0, 3).pack(hb)), VEHICLE_ADDR)

    def offer(self, data: bytes, addr: tuple[str, int]) -> tuple[str, str]:
        """One datagram: (outcome, detail)."""
        self.t_s += 0.001
        self.samples.clear()
        self._errors.clear()
        before = self.link.counters()
        self._endpoint.receive(data, addr, self.t_s)
        after = self.link.counters()
        if self._errors or after.callback_errors > before.callback_errors:
            return "tracebacks", f"{self._errors[:1]!r}"
        for sample in self.samples:
            bad = check_telemetry(sample)
            if bad is not None:
                return "silently_wrong", bad
        grown = [k for k in BAD_LINK_COUNTERS if getattr(after, k) > getattr(before, k)]
        if grown or after.before_discovery > before.before_discovery:
            return "refused", ",".join(grown)
        return "ok", ""


class MockHarness:
    """A MockPx4 behind a Px4VehicleLink (never opened), stepped like the service's loop."""

    def __init__(self, rng: random.Random, *, with_origin: bool | None = None) -> None:
        """``with_origin``: start with a global origin set (None: half the time, by ``rng``)."""
        self.t_s = 0.0
        config = MockPx4Config(
            ekf2_fusion_delay_s=0.0,
            ev_alignment_s=0.1,
            require_vision=rng.random() < 0.5,
            seed=rng.randrange(2**31),
        )
        attitude = Px4LikeAttitude(Px4AttitudeConfig(), PAPER_VEHICLE)
        self.px4 = MockPx4(config, SimulatedVehicle(PAPER_VEHICLE, attitude))
        self.link = Px4VehicleLink(VehicleLinkConfig(), self._on_receive)
        self._replies: list[Outbound] = []
        self._errors: list[BaseException] = []
        if with_origin is None:
            with_origin = rng.random() < 0.5
        if with_origin:
            # Half the streams start with an origin, so arming and flying are reachable.
            origin = SetGlobalOriginIn(1, GlobalOrigin(47.397742, 8.545594, 488.0))
            self.px4.handle(0.0, Received(0.0, GCS_ADDR, 255, 190, origin))

    def _on_receive(self, rx: Received) -> None:
        try:
            self._replies.extend(self.px4.handle(self.t_s, rx))
        except Exception as exc:
            self._errors.append(exc)
            raise

    def _pack(self, out: Outbound) -> None:
        self.link.pack(encode(out, self.link.mav))

    def offer(self, data: bytes, addr: tuple[str, int]) -> tuple[str, str]:
        """One datagram, then one physics step with its telemetry: (outcome, detail)."""
        self._replies.clear()
        self._errors.clear()
        stats0, counters0 = self.link.stats(), dict(self.px4.counters)
        self.link.receive(data, addr, self.t_s)
        if self._errors:
            return "tracebacks", f"handle raised {self._errors[0]!r}"
        for out in self._replies:
            try:
                self._pack(out)
            except Exception as exc:
                return "tracebacks", f"reply {out} not packable: {exc!r}"
        self.t_s += DT_S
        try:
            self.px4.step(self.t_s)
            for out in self.px4.telemetry(self.t_s):
                self._pack(out)
        except Exception as exc:
            return "tracebacks", f"step/telemetry raised {exc!r}"
        bad = check_mock(self.px4)
        if bad is not None:
            return "silently_wrong", bad
        stats = self.link.stats()
        refused = (
            stats.bad_data > stats0.bad_data
            or stats.truncated_datagrams > stats0.truncated_datagrams
            or stats.unknown_messages > stats0.unknown_messages
            or self.px4.counters != counters0
            or any(
                isinstance(o, CommandAckOut) and o.result != MavResult.ACCEPTED
                for o in self._replies
            )
        )
        return ("refused", "") if refused else ("ok", "")


# ------------------------------------------------------------------------------ the surfaces


def _run(
    surface: str,
    n: int,
    seed: int,
    progress: Callable[[str], None] | None,
    new_harness: Callable[[random.Random], Any],
    inputs: Callable[[random.Random], Iterator[tuple[bytes, tuple[str, int], str]]],
) -> FuzzCounts:
    rng = random.Random(seed)
    counts = FuzzCounts(surface)
    t0 = time.perf_counter()
    # Every refusal is logged (rate-limited per link); the counts say it all here.
    logging.disable(logging.WARNING)
    try:
        _feed(counts, n, rng, progress, t0, new_harness, inputs)
    finally:
        logging.disable(logging.NOTSET)
    counts.wall_s = time.perf_counter() - t0
    return counts


def _feed(
    counts: FuzzCounts,
    n: int,
    rng: random.Random,
    progress: Callable[[str], None] | None,
    t0: float,
    new_harness: Callable[[random.Random], Any],
    inputs: Callable[[random.Random], Iterator[tuple[bytes, tuple[str, int], str]]],
) -> None:
    while counts.inputs < n:
        harness = new_harness(rng)
        source = inputs(rng)
        for _ in range(min(STREAM, n - counts.inputs)):
            data, addr, note = next(source)
            t_in = time.perf_counter()
            try:
                with _time_limit(HANG_S):
                    outcome, detail = harness.offer(data, addr)
            except _Hang:
                outcome, detail = "hangs", f"> {HANG_S} s"
            except Exception as exc:
                outcome, detail = "tracebacks", f"{type(exc).__name__}: {exc}"
            if outcome != "hangs" and time.perf_counter() - t_in > HANG_S:
                outcome, detail = "hangs", f"took {time.perf_counter() - t_in:.1f} s"
            counts.add(outcome, f"{note}: {detail}: {data.hex()}")
            _tick(progress, counts, n, t0)
            if outcome in ("tracebacks", "silently_wrong"):
                break  # the harness may be in a state the next input would inherit


def fuzz_mavlink_ground(
    n: int, seed: int = 0, progress: Callable[[str], None] | None = None
) -> FuzzCounts:
    """``n`` datagrams to the ground station's link (streams of 200 on a fresh link)."""
    return _run(
        "mavlink_ground",
        n,
        seed,
        progress,
        lambda rng: GroundHarness(),
        lambda rng: mavlink_inputs(rng, GROUND_DECODES, 1, 1, VEHICLE_ADDR),
    )


def fuzz_mavlink_mock(
    n: int, seed: int = 0, progress: Callable[[str], None] | None = None
) -> FuzzCounts:
    """``n`` datagrams to the mock vehicle (streams of 200 on a fresh mock), each followed by
    one physics step and its telemetry."""
    return _run(
        "mavlink_mock",
        n,
        seed,
        progress,
        MockHarness,
        lambda rng: mavlink_inputs(rng, MOCK_DECODES, 255, 190, GCS_ADDR),
    )
