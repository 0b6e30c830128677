"""Acceptance gate and rate monitor for mocap pose samples (pure: every time is an argument).

Each decoded sample is offered to :meth:`MocapGate.check` with its source stamp and its arrival
stamp, both on the *same* clock (the live adapter uses UNIX time, which ROS 2 header stamps and
our ``gs1`` stamps use). The first failing test, in this order, rejects the sample:

1. ``non_finite``      a NaN or inf in the stamp, the position or the quaternion;
   ``out_of_range``    a position coordinate beyond ``max_position_m`` (the room; 1 km by
                       default), so every later difference and distance is small and finite;
2. ``bad_quaternion``  | ||q|| - 1 | > ``quat_norm_tol`` (within it, q is re-normalised);
3. ``duplicate``       source stamp equal to the last accepted one (a frozen or repeated stream);
4. ``out_of_order``    source stamp older than the last accepted one;
5. ``stale``           age = arrival - source > ``max_staleness_s``;
   ``future``          age < -``max_staleness_s`` (the two clocks disagree: sync them);
6. ``jump``            | p - p_last | > ``max_speed_mps`` * (t - t_last) + ``jump_tolerance_m``,
                       against the last *accepted* sample, so the allowance grows with the gap and
                       a real move after a dropout is accepted once it is physically possible.

Payloads that cannot be decoded at all are counted with :meth:`MocapGate.count_malformed`.
The rate monitor counts accepted samples whose *arrival* stamps fall in the sliding window
(now - ``rate_window_s``, now]; the gate is position-frame agnostic (rotations keep distances).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, replace
from enum import StrEnum

from groundstation.core.limits import ROOM_EXTENT_M
from groundstation.core.rotations import Quat
from groundstation.core.signals import FloatArray, PoseSample

_RENORM_EPS = 1e-9


class RejectReason(StrEnum):
    """Why a sample was rejected (the value is the counter's name)."""

    MALFORMED = "malformed"
    NON_FINITE = "non_finite"
    OUT_OF_RANGE = "out_of_range"
    BAD_QUATERNION = "bad_quaternion"
    DUPLICATE = "duplicate"
    OUT_OF_ORDER = "out_of_order"
    STALE = "stale"
    FUTURE = "future"
    JUMP = "jump"


@dataclass(frozen=True)
class MocapGateParams:
    """Thresholds of the gate and the rate monitor (from ``calibration/mocap.toml`` [gate])."""

    max_speed_mps: float
    """Velocity gate: the fastest the rigid body can really move, m/s."""
    jump_tolerance_m: float
    """Allowance added to max_speed * dt for measurement noise, m."""
    max_staleness_s: float
    """Largest accepted age (arrival - source stamp), s; also bounds negative ages."""
    expected_rate_hz: float
    """Nominal sample rate of the mocap stream, Hz."""
    min_rate_hz: float
    """Rate below which the stream is reported not OK, Hz (<= expected_rate_hz)."""
    rate_window_s: float
    """Length of the sliding window the rate is measured over, s."""
    quat_norm_tol: float
    """Largest accepted | ||q|| - 1 |; smaller errors are re-normalised away."""
    max_position_m: float = ROOM_EXTENT_M
    """Largest accepted |coordinate| of a position, m (the room the mocap system sees)."""

    def __post_init__(self) -> None:
        for name in (
            "max_speed_mps",
            "max_staleness_s",
            "expected_rate_hz",
            "min_rate_hz",
            "rate_window_s",
            "quat_norm_tol",
            "max_position_m",
        ):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise ValueError(f"{name} = {v!r}: must be a finite number > 0")
        if not (math.isfinite(self.jump_tolerance_m) and self.jump_tolerance_m >= 0.0):
            raise ValueError(f"jump_tolerance_m = {self.jump_tolerance_m!r}: must be >= 0")
        if self.min_rate_hz > self.expected_rate_hz:
            raise ValueError(
                f"min_rate_hz = {self.min_rate_hz!r}: must be <= expected_rate_hz "
                f"({self.expected_rate_hz!r})"
            )
        if self.quat_norm_tol >= 1.0:
            raise ValueError(f"quat_norm_tol = {self.quat_norm_tol!r}: must be < 1")


@dataclass(frozen=True)
class MocapGateCounters:
    """How many samples were offered, accepted, and rejected for each reason."""

    received: int = 0
    """Samples offered (checked plus malformed)."""
    accepted: int = 0
    """Samples that passed every test."""
    renormalized: int = 0
    """Accepted samples whose quaternion norm was off by more than 1e-9 and was fixed."""
    malformed: int = 0
    """Payloads that could not be decoded."""
    non_finite: int = 0
    """Rejected: NaN or inf in stamp, position or quaternion."""
    out_of_range: int = 0
    """Rejected: a position coordinate beyond max_position_m."""
    bad_quaternion: int = 0
    """Rejected: quaternion norm beyond tolerance."""
    duplicate: int = 0
    """Rejected: source stamp equal to the last accepted one."""
    out_of_order: int = 0
    """Rejected: source stamp older than the last accepted one."""
    stale: int = 0
    """Rejected: older than max_staleness_s on arrival."""
    future: int = 0
    """Rejected: stamped more than max_staleness_s after its arrival (clock disagreement)."""
    jump: int = 0
    """Rejected: moved faster than the velocity gate allows."""

    @property
    def rejected(self) -> int:
        """Samples rejected for any reason (including malformed payloads)."""
        return self.received - self.accepted

    def count(self, reason: RejectReason) -> int:
        """The counter of one rejection reason."""
        return int(getattr(self, reason.value))


@dataclass(frozen=True)
class GateVerdict:
    """The gate's answer for one sample."""

    accepted: bool
    """Whether the sample passed."""
    reason: RejectReason | None
    """Why it was rejected, None if accepted."""
    q_unit: Quat
    """The quaternion (w, x, y, z), re-normalised if accepted, as given otherwise."""
    age_s: float
    """arrival - source stamp, s (NaN if a stamp was not finite)."""


@dataclass(frozen=True)
class MocapGateStatus:
    """A snapshot of one rigid body's stream at an instant ``now_s``."""

    counters: MocapGateCounters
    """Counts so far."""
    rate_hz: float
    """Accepted samples in (now - window, now] divided by the window, Hz."""
    window_full: bool
    """Whether the first accepted sample is at least one window old (rate is meaningful)."""
    rate_ok: bool
    """window_full and rate_hz >= min_rate_hz."""
    last_arrival_s: float | None
    """Arrival stamp of the newest accepted sample, s (None before the first)."""
    age_s: float | None
    """now - source stamp of the newest accepted sample, s (None before the first)."""
    last_latency_s: float | None
    """Age on arrival (arrival - source stamp) of the newest accepted sample, s."""


@dataclass(frozen=True)
class MocapSample:
    """An accepted mocap pose in the world frame, with its stamps (the live adapter's output)."""

    body: str
    """Rigid-body name (as in the key expression)."""
    seq: int | None
    """Source sequence number, if the payload carries one (gs1 does, ROS 2 PoseStamped not)."""
    t_source_s: float
    """Source stamp (exposure time), on the source clock (UNIX time), s."""
    t_arrival_s: float
    """Arrival stamp on the driver's clock (monotonic in the live service), s."""
    latency_s: float
    """Age on arrival: source clock at arrival - t_source_s, s."""
    p_world_m: FloatArray
    """Position of the body origin, world ENU, m, shape (3,)."""
    q_world_body: FloatArray
    """Attitude, body FLU -> world ENU, (w, x, y, z), unit."""

    @property
    def t_s(self) -> float:
        """The instant the pose was valid, on the driver's clock: t_arrival_s - latency_s."""
        return self.t_arrival_s - self.latency_s

    def fresh(self, now_s: float, stale_s: float) -> bool:
        """Arrived less than ``stale_s`` before ``now_s`` (both on the driver's clock)."""
        return now_s - self.t_arrival_s < stale_s

    @property
    def pose(self) -> PoseSample:
        """The pose as the estimator takes it (stamped on the driver's clock)."""
        return PoseSample(t_s=self.t_s, p_world_m=self.p_world_m, q_world_body=self.q_world_body)


class MocapGate:
    """Accepts or rejects the samples of one rigid body's stream and counts why (no clock)."""

    def __init__(self, params: MocapGateParams) -> None:
        self._params = params
        self._counters = MocapGateCounters()
        self._last_t_source_s: float | None = None
        self._last_p_m: tuple[float, float, float] | None = None
        self._last_arrival_s: float | None = None
        self._last_latency_s: float | None = None
        self._newest_t_source_s: float | None = None
        self._first_arrival_s: float | None = None
        self._arrivals: deque[float] = deque()

    @property
    def params(self) -> MocapGateParams:
        """The thresholds in use."""
        return self._params

    @property
    def counters(self) -> MocapGateCounters:
        """Counts so far (an immutable snapshot)."""
        return self._counters

    def reset(self) -> None:
        """Forget the last accepted pose (the next sample re-anchors ordering and velocity gate).

        Counters and the rate window are kept.
        """
        self._last_t_source_s = None
        self._last_p_m = None

    def count_malformed(self) -> None:
        """Count a payload that could not be decoded."""
        c = self._counters
        self._counters = replace(c, received=c.received + 1, malformed=c.malformed + 1)

    def check(
        self,
        t_source_s: float,
        t_arrival_s: float,
        p_m: Sequence[float] | FloatArray,
        q_wxyz: Sequence[float] | FloatArray,
    ) -> GateVerdict:
        """Test one sample; on acceptance it becomes the reference for the next one."""
        x, y, z = (float(c) for c in p_m)
        qw, qx, qy, qz = (float(c) for c in q_wxyz)
        q_in: Quat = (qw, qx, qy, qz)
        ts, ta = float(t_source_s), float(t_arrival_s)
        age = ta - ts
        p = self._params
        if not all(math.isfinite(v) for v in (ts, ta, x, y, z, qw, qx, qy, qz)):
            return self._reject(RejectReason.NON_FINITE, q_in, age)
        if max(abs(x), abs(y), abs(z)) > p.max_position_m:
            return self._reject(RejectReason.OUT_OF_RANGE, q_in, age)
        # hypot, not a sum of squares: finite for any finite components (no overflow).
        norm = math.hypot(qw, qx, qy, qz)
        if abs(norm - 1.0) > p.quat_norm_tol:
            return self._reject(RejectReason.BAD_QUATERNION, q_in, age)
        if self._last_t_source_s is not None:
            if ts == self._last_t_source_s:
                return self._reject(RejectReason.DUPLICATE, q_in, age)
            if ts < self._last_t_source_s:
                return self._reject(RejectReason.OUT_OF_ORDER, q_in, age)
        if age > p.max_staleness_s:
            return self._reject(RejectReason.STALE, q_in, age)
        if age < -p.max_staleness_s:
            return self._reject(RejectReason.FUTURE, q_in, age)
        if self._last_t_source_s is not None and self._last_p_m is not None:
            lx, ly, lz = self._last_p_m
            allowed_m = p.max_speed_mps * (ts - self._last_t_source_s) + p.jump_tolerance_m
            if math.hypot(x - lx, y - ly, z - lz) > allowed_m:
                return self._reject(RejectReason.JUMP, q_in, age)

        q_unit: Quat = (qw / norm, qx / norm, qy / norm, qz / norm)
        c = self._counters
        self._counters = replace(
            c,
            received=c.received + 1,
            accepted=c.accepted + 1,
            renormalized=c.renormalized + (abs(norm - 1.0) > _RENORM_EPS),
        )
        self._last_t_source_s = ts
        self._last_p_m = (x, y, z)
        self._last_arrival_s = ta
        self._last_latency_s = age
        self._newest_t_source_s = ts
        if self._first_arrival_s is None:
            self._first_arrival_s = ta
        self._arrivals.append(ta)
        horizon = ta - p.rate_window_s
        while self._arrivals and self._arrivals[0] <= horizon:
            self._arrivals.popleft()
        return GateVerdict(True, None, q_unit, age)

    def status(self, now_s: float) -> MocapGateStatus:
        """The stream's state at ``now_s`` (same clock as the arrival stamps)."""
        p = self._params
        horizon = now_s - p.rate_window_s
        n = sum(1 for t in self._arrivals if horizon < t <= now_s)
        rate_hz = n / p.rate_window_s
        window_full = self._first_arrival_s is not None and self._first_arrival_s <= horizon
        newest = self._newest_t_source_s
        age = None if newest is None else now_s - newest
        return MocapGateStatus(
            counters=self._counters,
            rate_hz=rate_hz,
            window_full=window_full,
            rate_ok=window_full and rate_hz >= p.min_rate_hz,
            last_arrival_s=self._last_arrival_s,
            age_s=age,
            last_latency_s=self._last_latency_s,
        )

    def _reject(self, reason: RejectReason, q: Quat, age_s: float) -> GateVerdict:
        c = self._counters
        self._counters = replace(
            c, received=c.received + 1, **{reason.value: getattr(c, reason.value) + 1}
        )
        return GateVerdict(False, reason, q, age_s)
