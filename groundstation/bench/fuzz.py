"""Fuzzing the input surfaces: mission files, calibration files, mocap packets, the two
MAVLink receive paths (ground station and mock vehicle, in ``bench/fuzz_mavlink.py``) and the
log reader (damaged copies of a sim log, in ``bench/fuzz_logs.py``).

Each surface is fed generated inputs (mutants of the repository's own files, or packets of a
simulated mocap stream with faults injected) and every outcome is classified:

- ``ok``              accepted, and the result passes an independent check (finite, within the
                      documented bounds of ``core/limits.py``; for missions the reference, sampled,
                      stays finite and inside the geofence; for mocap the pose that reaches the
                      estimator and the estimate are finite and in the room);
- ``refused``         refused with the project's error on one line (loaders), or decoded-and-
                      rejected / rejected by the gate with a counted reason (mocap);
- ``tracebacks``      any other exception, or a project error whose message is not one line;
- ``hangs``           an input that took longer than ``HANG_S`` (interrupted there);
- ``silently_wrong``  accepted, but the independent check fails.

The generators are plain ``random.Random`` code, seeded, so a count is reproducible; the tests
(``tests/test_fuzz_*.py``) drive the same checks from hypothesis with fewer examples.
"""

from __future__ import annotations

import dataclasses
import math
import random
import signal
import struct
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from groundstation.bench.fuzz_checks import (
    check_controllers,
    check_disturbance,
    check_mission,
    check_mocap_config,
    check_vehicle,
)
from groundstation.bench.fuzz_mutants import formation_layout, mutate_toml
from groundstation.config.calibration_loader import parse_vehicle
from groundstation.config.controller_config import parse_disturbance
from groundstation.config.controllers_loader import parse_controllers
from groundstation.config.mission_loader import parse_mission
from groundstation.config.mocap_config import parse_mocap_config
from groundstation.core.estimator import EstimatorConfig, PoseEstimator
from groundstation.core.mocap_frame import MocapFrame
from groundstation.core.mocap_gate import MocapGate, MocapGateParams
from groundstation.core.signals import PoseSample
from groundstation.edges.mocap_codec import (
    GS1_SIZE,
    Gs1Codec,
    MocapDecodeError,
    PoseCodec,
    Ros2PoseStampedCodec,
)
from groundstation.errors import GroundstationError

SURFACES = ("missions", "calibration", "mocap", "mavlink_ground", "mavlink_mock", "logs")
HANG_S = 5.0
"""An input that takes longer than this is a hang, s."""

REPO = Path(__file__).resolve().parents[2]
MISSION_FILES = ("takeoff", "point_to_point", "circle", "fan", "wall_circle", "formation_circle")
FORMATION_FILE = "formation_circle"
"""The mission file whose vehicles :func:`fuzz_missions` also lays out anew."""
CALIBRATION_FILES = ("vehicle", "controllers", "disturbance", "mocap")


@dataclass
class FuzzCounts:
    """Outcomes of one surface's inputs."""

    surface: str
    inputs: int = 0
    ok: int = 0
    refused: int = 0
    tracebacks: int = 0
    hangs: int = 0
    silently_wrong: int = 0
    wall_s: float = 0.0
    examples: dict[str, list[str]] = field(default_factory=dict)
    """A few inputs of each failing class (tracebacks, hangs, silently_wrong), for replay."""

    @property
    def failures(self) -> int:
        """Tracebacks + hangs + silently wrong: what must be 0."""
        return self.tracebacks + self.hangs + self.silently_wrong

    def add(self, outcome: str, example: str = "") -> None:
        """Count one outcome (and keep up to 5 examples of a failing one)."""
        self.inputs += 1
        setattr(self, outcome, getattr(self, outcome) + 1)
        if outcome in ("tracebacks", "hangs", "silently_wrong"):
            kept = self.examples.setdefault(outcome, [])
            if len(kept) < 5:
                kept.append(example[:200_000])

    def as_json(self) -> dict[str, Any]:
        """The numbers (and the kept examples)."""
        d = dataclasses.asdict(self)
        d["inputs_per_s"] = self.inputs / self.wall_s if self.wall_s > 0 else None
        return d


class _Hang(BaseException):
    """Raised by the alarm inside an input that ran past HANG_S (not an Exception: code under
    test cannot swallow it)."""


@contextmanager
def _time_limit(seconds: float) -> Iterator[None]:
    """Interrupt the body after ``seconds`` (SIGALRM; main thread on POSIX only, else no-op)."""
    usable = hasattr(signal, "setitimer") and threading.current_thread() is threading.main_thread()
    if not usable:
        yield
        return

    def on_alarm(signum: int, frame: object) -> None:
        raise _Hang

    old = signal.signal(signal.SIGALRM, on_alarm)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0.0)
        signal.signal(signal.SIGALRM, old)


def one_line(message: str) -> bool:
    """Whether an error message is one printable line."""
    return len(message.splitlines()) == 1 and message.isprintable()


# ------------------------------------------------------------------------------ loaders


def classify_load(
    load: Callable[[str, str], Any], check: Callable[[Any], str | None], text: str, source: str
) -> tuple[str, str]:
    """Run a loader on ``text`` under the hang limit: (outcome, detail)."""
    t0 = time.perf_counter()
    try:
        with _time_limit(HANG_S):
            obj = load(text, source)
            bad = check(obj)
    except _Hang:
        return "hangs", f"> {HANG_S} s"
    except GroundstationError as exc:
        msg = str(exc)
        if not one_line(msg):
            return "tracebacks", f"message not one line: {msg[:300]!r}"
        if time.perf_counter() - t0 > HANG_S:
            return "hangs", f"refused after {time.perf_counter() - t0:.1f} s"
        return "refused", msg
    except Exception as exc:
        return "tracebacks", f"{type(exc).__name__}: {exc}"[:500]
    if time.perf_counter() - t0 > HANG_S:
        return "hangs", f"accepted after {time.perf_counter() - t0:.1f} s"
    if bad is not None:
        return "silently_wrong", bad
    return "ok", ""


def _mission_check(obj: Any) -> str | None:
    return check_mission(obj)


def _vehicle_load(text: str, source: str) -> Any:
    return parse_vehicle(text, source)[0]


CALIBRATION_LOADERS: dict[str, tuple[Callable[[str, str], Any], Callable[[Any], str | None]]] = {
    "vehicle": (_vehicle_load, check_vehicle),
    "controllers": (parse_controllers, check_controllers),
    "disturbance": (parse_disturbance, check_disturbance),
    "mocap": (parse_mocap_config, check_mocap_config),
}
"""Calibration file -> (text loader, independent check)."""


def _repo_texts(folder: str, names: tuple[str, ...]) -> dict[str, str]:
    return {n: (REPO / folder / f"{n}.toml").read_text(encoding="utf-8") for n in names}


def fuzz_missions(
    n: int, seed: int = 0, progress: Callable[[str], None] | None = None
) -> FuzzCounts:
    """``n`` mutants of missions/*.toml through ``parse_mission``; half the formation mutants
    start from another layout of vehicles (:func:`formation_layout`), half of those unmutated."""
    texts = _repo_texts("missions", MISSION_FILES)
    rng = random.Random(seed)
    counts = FuzzCounts("missions")
    t0 = time.perf_counter()
    for i in range(n):
        name = MISSION_FILES[i % len(MISSION_FILES)]
        text = texts[name]
        if name == FORMATION_FILE and rng.random() < 0.5:
            text = formation_layout(text, rng)
            if rng.random() < 0.5:
                text = mutate_toml(text, rng)
        else:
            text = mutate_toml(text, rng)
        outcome, detail = classify_load(parse_mission, _mission_check, text, f"{name}.toml")
        counts.add(outcome, f"{detail}\n---\n{text}")
        _tick(progress, counts, n, t0)
    counts.wall_s = time.perf_counter() - t0
    return counts


def fuzz_calibration(
    n: int, seed: int = 0, progress: Callable[[str], None] | None = None
) -> FuzzCounts:
    """``n`` mutants of calibration/*.toml through their loaders."""
    texts = _repo_texts("calibration", CALIBRATION_FILES)
    rng = random.Random(seed)
    counts = FuzzCounts("calibration")
    t0 = time.perf_counter()
    for i in range(n):
        name = CALIBRATION_FILES[i % len(CALIBRATION_FILES)]
        load, check = CALIBRATION_LOADERS[name]
        text = mutate_toml(texts[name], rng)
        outcome, detail = classify_load(load, check, text, f"{name}.toml")
        counts.add(outcome, f"{name}: {detail}\n---\n{text}")
        _tick(progress, counts, n, t0)
    counts.wall_s = time.perf_counter() - t0
    return counts


# ------------------------------------------------------------------------------ mocap packets

_EXTREME_DOUBLES = (
    math.nan,
    math.inf,
    -math.inf,
    1e154,
    -1e155,
    1.7976931348623157e308,
    -1.7976931348623157e308,
    1e300,
    1e-300,
    5e-324,
    0.0,
    -0.0,
    1001.0,
    -999.999,
    2.0,
)
GATE = MocapGateParams(
    max_speed_mps=10.0,
    jump_tolerance_m=0.02,
    max_staleness_s=0.05,
    expected_rate_hz=120.0,
    min_rate_hz=96.0,
    rate_window_s=1.0,
    quat_norm_tol=0.01,
)
"""The repository's gate thresholds (calibration/mocap.toml [gate])."""


def _random_frame(rng: random.Random) -> MocapFrame:
    return MocapFrame.from_up_axis(
        rng.choice(("z", "y")),
        yaw_offset_deg=rng.uniform(-360.0, 360.0),
        p_world_mocap_m=[
            rng.uniform(-1000.0, 1000.0) if rng.random() < 0.2 else 0.0 for _ in "xyz"
        ],
        body_yaw_offset_deg=rng.uniform(-360.0, 360.0),
    )


def _corrupt(payload: bytes, fmt: str, rng: random.Random) -> bytes:
    """One fault in an encoded packet: an extreme double in a field, a bit flip, a truncation,
    extra bytes, random bytes, or an extreme ROS stamp."""
    b = bytearray(payload)
    r = rng.random()
    if r < 0.5:
        # gs1: the 8 doubles start at 12; ros2: the 7 doubles are the last 56 bytes.
        starts = (
            [12 + 8 * k for k in range(8)]
            if fmt == "gs1"
            else [len(b) - 56 + 8 * k for k in range(7)]
        )
        for s in rng.sample(starts, rng.randint(1, 2)):
            struct.pack_into("<d", b, s, rng.choice(_EXTREME_DOUBLES))
        return bytes(b)
    if r < 0.65 and b:
        i = rng.randrange(len(b))
        b[i] ^= 1 << rng.randrange(8)
        return bytes(b)
    if r < 0.75:
        return bytes(b[: rng.randrange(len(b) + 1)])
    if r < 0.82:
        return bytes(b) + bytes(rng.randrange(256) for _ in range(rng.randint(1, 64)))
    if r < 0.9:
        return bytes(rng.randrange(256) for _ in range(rng.choice((0, 4, GS1_SIZE, len(b), 300))))
    if fmt == "ros2":
        struct.pack_into("<i", b, 4, rng.choice((-(2**31), 2**31 - 1, 0, -1)))
        struct.pack_into("<I", b, 8, rng.choice((0, 999_999_999, 2**32 - 1)))
    else:
        struct.pack_into("<I", b, 8, rng.randrange(2**32))
    return bytes(b)


@dataclass
class MocapPipeline:
    """decode -> gate -> frame transform -> estimator, as the live service runs it."""

    codec: PoseCodec
    frame: MocapFrame
    gate: MocapGate = field(default_factory=lambda: MocapGate(GATE))
    estimator: PoseEstimator = field(default_factory=lambda: PoseEstimator(EstimatorConfig()))

    def offer(
        self, payload: bytes, t_arrival_s: float, t_arrival_source_s: float
    ) -> tuple[str, str]:
        """One packet: (outcome, detail) with the outcomes of :class:`FuzzCounts`."""
        try:
            d = self.codec.decode(payload, check_finite=False)
        except MocapDecodeError as exc:
            msg = str(exc)
            return ("refused", msg) if one_line(msg) else ("tracebacks", f"multi-line: {msg!r}")
        verdict = self.gate.check(d.t_source_s, t_arrival_source_s, d.p_mocap_m, d.q_mocap_rb)
        if not verdict.accepted:
            return "refused", str(verdict.reason)
        p_world, q_world = self.frame.to_world(d.p_mocap_m, verdict.q_unit)
        room = GATE.max_position_m * math.sqrt(3.0) + math.hypot(*self.frame.p_world_mocap_m)
        if not (np.all(np.isfinite(p_world)) and np.all(np.isfinite(q_world))):
            return "silently_wrong", f"non-finite world pose {p_world} {q_world}"
        if float(np.linalg.norm(p_world)) > room * (1 + 1e-9):
            return "silently_wrong", f"world position outside the room: {p_world}"
        if abs(float(np.linalg.norm(q_world)) - 1.0) > 1e-9:
            return "silently_wrong", f"world quaternion not unit: {q_world}"
        pose = PoseSample(t_s=t_arrival_s - verdict.age_s, p_world_m=p_world, q_world_body=q_world)
        self.estimator.update(pose)
        est = self.estimator.estimate(t_arrival_s)
        if est is None or not (
            np.all(np.isfinite(est.p_world_m)) and np.all(np.isfinite(est.v_world_mps))
        ):
            return "silently_wrong", f"estimate not finite after {pose}"
        return "ok", ""


def mocap_stream(
    rng: random.Random, fmt: str, codec: PoseCodec, packets: int, fault_rate: float
) -> Iterator[tuple[bytes, float, float, str]]:
    """A moving body's packets with faults: (payload, arrival monotonic, arrival UNIX, note)."""
    t_unix0 = 1.7e9 + rng.uniform(0.0, 1e8)
    t_mono0 = rng.uniform(0.0, 1e6)
    p = np.array([rng.uniform(-2, 2), rng.uniform(-2, 2), rng.uniform(0, 2)])
    seq = rng.randrange(2**32)
    for k in range(packets):
        t = k / 120.0
        p = np.clip(p + rng.uniform(-0.05, 0.05) * np.ones(3), -5.0, 5.0)
        yaw = rng.uniform(-math.pi, math.pi)
        q = (math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2))
        latency = rng.uniform(0.0, 0.02)
        t_src, p_sent, note = t_unix0 + t, p, "clean"
        if rng.random() < fault_rate:
            kind = rng.random()
            if kind < 0.15:
                t_src += rng.choice((-1.0, -1e9, 1e9, 5e-3, -5e-3, 1e300))
                note = "stamp shifted"
            elif kind < 0.25:
                p_sent = p + rng.choice((1.0, 1e3, 1e154, 1e300)) * np.array([1.0, 0.0, 0.0])
                note = "jump"
        if fmt == "ros2" and not -(2.0**31) <= t_src < 2.0**31:
            t_src = t_unix0 + t  # ROS time cannot carry it; the corruption below may
        payload = codec.encode(seq + k, t_src, p_sent.tolist(), q)
        if note == "clean" and rng.random() < fault_rate:
            payload = _corrupt(payload, fmt, rng)
            note = "corrupted"
        yield payload, t_mono0 + t + latency, t_unix0 + t + latency, note


def fuzz_mocap(n: int, seed: int = 0, progress: Callable[[str], None] | None = None) -> FuzzCounts:
    """``n`` packets in streams of 200 (gs1 and ros2 alternately), faults in ~30 % of them."""
    rng = random.Random(seed)
    counts = FuzzCounts("mocap")
    codecs: dict[str, PoseCodec] = {"gs1": Gs1Codec(), "ros2": Ros2PoseStampedCodec()}
    t0 = time.perf_counter()
    stream = 0
    while counts.inputs < n:
        fmt = ("gs1", "ros2")[stream % 2]
        stream += 1
        pipe = MocapPipeline(codecs[fmt], _random_frame(rng))
        for payload, t_mono, t_unix, note in mocap_stream(
            rng, fmt, codecs[fmt], min(200, n - counts.inputs), 0.3
        ):
            try:
                with _time_limit(HANG_S):
                    outcome, detail = pipe.offer(payload, t_mono, t_unix)
            except _Hang:
                outcome, detail = "hangs", f"> {HANG_S} s"
            except Exception as exc:
                outcome, detail = "tracebacks", f"{type(exc).__name__}: {exc}"
            counts.add(outcome, f"{fmt} {note}: {detail}: {payload.hex()}")
            _tick(progress, counts, n, t0)
    counts.wall_s = time.perf_counter() - t0
    return counts


# ------------------------------------------------------------------------------ the bench


def _fuzz_mavlink_ground(
    n: int, seed: int = 0, progress: Callable[[str], None] | None = None
) -> FuzzCounts:
    from groundstation.bench.fuzz_mavlink import fuzz_mavlink_ground  # it imports this module

    return fuzz_mavlink_ground(n, seed, progress)


def _fuzz_mavlink_mock(
    n: int, seed: int = 0, progress: Callable[[str], None] | None = None
) -> FuzzCounts:
    from groundstation.bench.fuzz_mavlink import fuzz_mavlink_mock

    return fuzz_mavlink_mock(n, seed, progress)


def _fuzz_logs(n: int, seed: int = 0, progress: Callable[[str], None] | None = None) -> FuzzCounts:
    from groundstation.bench.fuzz_logs import fuzz_logs  # it imports this module

    return fuzz_logs(n, seed, progress)


FUZZERS: dict[str, Callable[[int, int, Callable[[str], None] | None], FuzzCounts]] = {
    "missions": fuzz_missions,
    "calibration": fuzz_calibration,
    "mocap": fuzz_mocap,
    "mavlink_ground": _fuzz_mavlink_ground,
    "mavlink_mock": _fuzz_mavlink_mock,
    "logs": _fuzz_logs,
}


def _tick(progress: Callable[[str], None] | None, c: FuzzCounts, n: int, t0: float) -> None:
    if progress is None or (c.inputs % 5000 and c.inputs != n):
        return
    dt = time.perf_counter() - t0
    progress(
        f"fuzz {c.surface}: {c.inputs}/{n} ({c.inputs / dt:.0f}/s): ok {c.ok}, refused "
        f"{c.refused}, tracebacks {c.tracebacks}, hangs {c.hangs}, silently wrong "
        f"{c.silently_wrong}"
    )


def bench_fuzz(
    n_per_surface: int,
    seed: int = 0,
    progress: Callable[[str], None] | None = None,
    surfaces: tuple[str, ...] = tuple(FUZZERS),
) -> dict[str, Any]:
    """Each of ``surfaces`` (names in :data:`FUZZERS`) with ``n_per_surface`` inputs: the counts
    per surface and in total."""
    out: dict[str, Any] = {
        "inputs_per_surface": n_per_surface,
        "seed": seed,
        "hang_s": HANG_S,
        "surfaces": list(surfaces),
    }
    t0 = time.perf_counter()
    for name in surfaces:
        out[name] = FUZZERS[name](n_per_surface, seed, progress).as_json()
    out["wall_s"] = time.perf_counter() - t0
    out["failures"] = sum(
        out[s]["tracebacks"] + out[s]["hangs"] + out[s]["silently_wrong"] for s in surfaces
    )
    return out


def format_fuzz(f: dict[str, Any]) -> str:
    """The counts as a table."""
    rows = [
        f"fuzz, {f['inputs_per_surface']} inputs per surface (seed {f['seed']}), "
        f"{f['wall_s']:.0f} s wall:",
        f"  {'surface':14s} {'inputs':>8s} {'ok':>8s} {'refused':>8s} {'tracebacks':>10s} "
        f"{'hangs':>6s} {'wrong':>6s} {'rate/s':>8s}",
    ]
    for s in f["surfaces"]:
        c = f[s]
        rows.append(
            f"  {s:14s} {c['inputs']:8d} {c['ok']:8d} {c['refused']:8d} {c['tracebacks']:10d} "
            f"{c['hangs']:6d} {c['silently_wrong']:6d} {c['inputs_per_s'] or 0:8.0f}"
        )
        for kind, examples in c["examples"].items():
            rows.append(f"    first {kind}: {examples[0].splitlines()[0][:200]}")
    return "\n".join(rows)
