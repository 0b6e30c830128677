"""Mocap packets fuzzed (our gs1 and ROS 2 PoseStamped CDR) through decode + gate + frame
transform + estimator: nothing raises, nothing non-finite or outside the room reaches the
estimator; and the zenoh callback never lets an exception escape into zenoh's thread: it is
counted, logged once per kind, and the loop hand-off counts what it cannot deliver.
"""

from __future__ import annotations

import asyncio
import logging
import math
import random
import struct
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import zenoh
from hypothesis import given, settings
from hypothesis import strategies as st

from groundstation.bench.fuzz import (
    GATE,
    MocapPipeline,
    fuzz_mocap,
    mocap_stream,
)
from groundstation.config.mocap_config import load_mocap_config
from groundstation.core.mocap_frame import MocapFrame
from groundstation.core.mocap_gate import MocapGate, MocapSample, RejectReason
from groundstation.edges.mocap_codec import Gs1Codec, Ros2PoseStampedCodec
from groundstation.edges.mocap_zenoh import LoopPoster, MocapSubscriber

REPO = Path(__file__).resolve().parent.parent
GS1 = Gs1Codec()
ROS2 = Ros2PoseStampedCodec()
CODECS = {"gs1": GS1, "ros2": ROS2}
T0 = 1.75e9
any_double = st.floats(allow_nan=True, allow_infinity=True, width=64)


@settings(max_examples=60)
@given(st.sampled_from(["gs1", "ros2"]), st.randoms(use_true_random=False))
def test_faulty_streams_never_raise_or_leak_bad_poses(fmt: str, rnd: random.Random) -> None:
    frame = MocapFrame.from_up_axis(
        rnd.choice(("z", "y")),
        yaw_offset_deg=rnd.uniform(-360, 360),
        p_world_mocap_m=(rnd.uniform(-1000, 1000), 0.0, 0.0),
    )
    pipe = MocapPipeline(CODECS[fmt], frame)
    for payload, t_mono, t_unix, note in mocap_stream(rnd, fmt, CODECS[fmt], 40, 0.5):
        outcome, detail = pipe.offer(payload, t_mono, t_unix)
        assert outcome in ("ok", "refused"), (note, detail, payload.hex())


@settings(max_examples=300)
@given(
    st.sampled_from(["gs1", "ros2"]),
    st.lists(any_double, min_size=8, max_size=8),
    st.lists(any_double, min_size=3, max_size=3),
)
def test_any_doubles_in_a_packet(fmt: str, first: list[float], second: list[float]) -> None:
    """Two packets: a good one, then one whose doubles are anything (the second one also after
    a packet of anything, with no good anchor)."""
    good = CODECS[fmt].encode(1, T0, (0.0, 0.0, 1.0), (1.0, 0.0, 0.0, 0.0))
    for anchor in (True, False):
        pipe = MocapPipeline(CODECS[fmt], MocapFrame.identity())
        if anchor:
            assert pipe.offer(good, 10.0, T0 + 0.005)[0] == "ok"
        b = bytearray(good)
        start = 12 if fmt == "gs1" else len(b) - 56
        doubles = first if fmt == "gs1" else first[:7]
        for k, v in enumerate(doubles):
            struct.pack_into("<d", b, start + 8 * k, v)
        outcome, detail = pipe.offer(bytes(b), 10.01, T0 + 0.015)
        assert outcome in ("ok", "refused"), detail
        # And a third packet moving by `second` from wherever the gate stands.
        p = [c if math.isfinite(c) else 0.0 for c in second]
        third = CODECS[fmt].encode(3, T0 + 0.02, p, (1.0, 0.0, 0.0, 0.0))
        outcome, detail = pipe.offer(third, 10.02, T0 + 0.025)
        assert outcome in ("ok", "refused"), detail


@settings(max_examples=200)
@given(st.binary(max_size=200))
def test_random_bytes_are_refused_or_valid(raw: bytes) -> None:
    for codec in CODECS.values():
        outcome, detail = MocapPipeline(codec, MocapFrame.identity()).offer(raw, 1.0, T0)
        assert outcome in ("ok", "refused"), detail


def test_a_huge_jump_is_refused_and_counted_not_raised() -> None:
    gate = MocapGate(GATE)
    assert gate.check(T0, T0 + 0.005, (0.0, 0.0, 1.0), (1, 0, 0, 0)).accepted
    v = gate.check(T0 + 0.01, T0 + 0.015, (1e155, 0.0, 1.0), (1, 0, 0, 0))
    assert v.reason is RejectReason.OUT_OF_RANGE
    # Within the room, a jump is measured with hypot (no overflow) and refused as a jump.
    assert gate.check(T0 + 0.02, T0 + 0.025, (999.0, 0.0, 1.0), (1, 0, 0, 0)).reason is (
        RejectReason.JUMP
    )
    assert gate.counters.out_of_range == 1 and gate.counters.jump == 1


def test_a_first_sample_beyond_the_room_is_refused() -> None:
    gate = MocapGate(GATE)
    v = gate.check(T0, T0 + 0.005, (1.7976931348623157e308, 0.0, 0.0), (1, 0, 0, 0))
    assert v.reason is RejectReason.OUT_OF_RANGE and gate.counters.accepted == 0
    assert gate.check(T0, T0 + 0.005, (1000.0, -1000.0, 1000.0), (1, 0, 0, 0)).accepted


def test_a_bench_batch_has_no_failure() -> None:
    c = fuzz_mocap(3000, seed=11)
    assert c.inputs == 3000 and c.failures == 0, c.examples
    assert c.ok > 1000 and c.refused > 300


# ------------------------------------------------------------------------------ zenoh callback


@dataclass
class FakePayload:
    raw: bytes

    def to_bytes(self) -> bytes:
        return self.raw


class FakeSample:
    """What the subscriber reads of a zenoh.Sample (no session needed)."""

    def __init__(self, payload: FakePayload) -> None:
        self.payload = payload
        self.kind = zenoh.SampleKind.PUT
        self.key_expr = "mocap/quad1/pose"
        self.attachment = None


def sample_of(t_s: float, p: tuple[float, float, float]) -> FakeSample:
    return FakeSample(FakePayload(GS1.encode(1, t_s, p, (1.0, 0.0, 0.0, 0.0))))


@pytest.fixture
def config() -> Any:
    return load_mocap_config(REPO / "calibration" / "mocap.toml")


def test_an_exception_in_the_callback_is_counted_and_logged_once_per_kind(
    config: Any, caplog: pytest.LogCaptureFixture, monkeypatch: pytest.MonkeyPatch
) -> None:
    got: list[MocapSample] = []
    clock = [T0]
    sub = MocapSubscriber(config, got.append, source_clock=lambda: clock[0])
    callback = sub._make_callback("quad1")

    def boom(*args: object) -> None:
        raise OverflowError("math range error")

    monkeypatch.setattr(sub._gates["quad1"], "check", boom)
    with caplog.at_level(logging.DEBUG, logger="groundstation.edges.mocap_zenoh"):
        for k in range(3):
            callback(sample_of(T0 + k / 120, (0.0, 0.0, 1.0)))  # must not raise
    assert sub.callback_errors == 3 and got == []
    assert sub.errors.by_kind == {"quad1 sample handling: OverflowError": 3}
    errors = [r for r in caplog.records if r.levelno >= logging.ERROR]
    assert len(errors) == 1 and errors[0].exc_info is not None


def test_a_handler_that_raises_is_counted_per_kind(config: Any) -> None:
    calls = [0]

    def handler(sample: MocapSample) -> None:
        calls[0] += 1
        raise (ValueError if calls[0] % 2 else KeyError)("bad")

    sub = MocapSubscriber(config, handler, source_clock=lambda: T0 + 0.5)
    callback = sub._make_callback("quad1")
    for k in range(4):
        callback(sample_of(T0 + 0.5 - 0.004 + k * 1e-4, (0.0, 0.0, 1.0)))
    assert calls[0] == 4 and sub.callback_errors == 4
    assert sub.errors.by_kind == {
        "quad1 on_sample handler: ValueError": 2,
        "quad1 on_sample handler: KeyError": 2,
    }


def test_the_loop_hand_off_counts_errors_on_the_loop_and_drops_after_close(config: Any) -> None:
    loop = asyncio.new_event_loop()
    seen: list[np.ndarray] = []

    def on_loop(sample: MocapSample) -> None:
        seen.append(sample.p_world_m)
        if len(seen) == 2:
            raise RuntimeError("handler failed on the loop")

    sub = MocapSubscriber(config, on_loop, source_clock=lambda: T0 + 0.5, loop=loop)
    callback = sub._make_callback("quad1")
    for k in range(3):
        callback(sample_of(T0 + 0.5 - 0.004 + k * 1e-4, (0.0, 0.0, 1.0)))
    loop.run_until_complete(asyncio.sleep(0.01))
    assert len(seen) == 3 and sub.callback_errors == 1
    loop.close()
    callback(sample_of(T0 + 0.5 - 0.001, (0.0, 0.0, 1.0)))
    assert sub.dropped_after_close == 1 and len(seen) == 3


def test_a_subscriber_adopts_the_errors_of_a_poster_it_is_given(config: Any) -> None:
    loop = asyncio.new_event_loop()
    poster = LoopPoster(loop, lambda s: None)
    sub = MocapSubscriber(config, poster)
    assert sub.errors is poster.errors
    loop.close()
