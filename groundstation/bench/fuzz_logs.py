"""Fuzzing the log reader: damaged copies of one short sim log through ``read_log`` and
``analyze_log``, as ``bench/fuzz.py`` does the other surfaces.

The original is a 1 s take-off flown in the fast sim (about 170 kB, 4 chunks, ~440 messages;
one read costs a few ms). Each mutant is 1 to 4 mutations of it (:func:`mutate_log`): a cut at
a random offset, random bit flips, a block of random size zeroed or filled with random bytes, a
byte range duplicated or two swapped, bytes inserted. A third of the offsets fall in the last or
first 4 KiB, where the summary, footer and metadata live. Outcomes (:class:`LogFuzzCounts`):

- ``ok``: read complete and identical to the original (messages with their log times, metadata
  and ``analyze_log``'s metrics), or read as incomplete or damaged with messages that are the
  original's per topic, in order, and nothing else (a prefix when incomplete and undamaged), a
  count of lost messages (where one is given) that adds up to what was written (at most that if
  the copy was cut), and ``analyze_log`` saying incomplete and, if damaged, damaged (or
  refusing with LogError);
- ``refused``: LogError on one line (from ``read_log``, or from decoding a topic);
- ``tracebacks``: any other exception (from the reader or the analysis), or a multi-line error;
- ``hangs``: longer than ``HANG_S``;
- ``silently_wrong``: complete but different; incomplete or damaged with messages the original
  never had, out of order or repeated, or a loss count that does not add up; incomplete and
  undamaged but not the original's start; metrics that do not say the log is incomplete or
  damaged; metadata other than the original's in a read that is not damaged and says its
  metadata was checked;
- ``metadata_unchecked`` (apart, see :class:`LogFuzzCounts`): cut short, undamaged, saying its
  metadata is unchecked (no digest found), with metadata other than the original's.
"""

from __future__ import annotations

import dataclasses
import math
import random
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from groundstation.analysis.trial import analyze_log
from groundstation.bench.fuzz import (
    HANG_S,
    REPO,
    FuzzCounts,
    _Hang,
    _tick,
    _time_limit,
    one_line,
)
from groundstation.config.mission_loader import parse_mission
from groundstation.core.controllers.suite import ControllersConfig
from groundstation.core.params import PAPER_VEHICLE
from groundstation.edges.mcap_log import read_log
from groundstation.edges.mcap_read import LogData
from groundstation.errors import LogError
from groundstation.sim.fast_sim import SimSetup, run_sim

ORIGINAL_DURATION_S = 1.0
"""Trial length of the original log (after the sim's 0.5 s pre-roll), s."""
EDGE_BYTES = 4096
"""Bytes at each end of the file where a third of the mutations land (summary, footer, metadata)."""
MAX_MUTATIONS = 4

Messages = dict[str, list[tuple[int, Any]]]
"""Per topic, (log time ns, decoded message) in file order."""


@dataclass(frozen=True)
class Original:
    """The log every mutant is made from, as read back whole."""

    data: bytes
    """The file's bytes."""
    messages: Messages
    """What it holds."""
    metadata: dict[str, dict[str, str]]
    """Its metadata records."""
    metrics: dict[str, Any]
    """``analyze_log(...).as_json()`` without the ``log`` key."""

    @property
    def message_count(self) -> int:
        """Messages in the file."""
        return sum(len(m) for m in self.messages.values())


def messages_of(log: LogData) -> Messages:
    """Every topic's messages with their log times (decodes them: may raise LogError)."""
    return {
        name: list(zip(rec.log_time_ns, rec.messages, strict=True))
        for name, rec in log.topics.items()
    }


def metrics_of(path: Path) -> dict[str, Any]:
    """``analyze_log``'s JSON record without the file name."""
    rec = analyze_log(path).as_json()
    del rec["log"]
    return rec


def make_original(folder: Path, repo: Path) -> Original:
    """Fly the short take-off (``missions/takeoff.toml`` cut to ``ORIGINAL_DURATION_S``) into
    ``folder`` and read it back."""
    text = (repo / "missions" / "takeoff.toml").read_text(encoding="utf-8")
    mission = dataclasses.replace(parse_mission(text, "takeoff"), duration_s=ORIGINAL_DURATION_S)
    path = folder / "original.mcap"
    run_sim(SimSetup(mission, "lqr", 1, PAPER_VEHICLE, ControllersConfig()), path)
    log = read_log(path)
    if not log.complete:
        raise RuntimeError(f"the original log does not read complete: {log.damage}")
    return Original(path.read_bytes(), messages_of(log), log.metadata, metrics_of(path))


# ------------------------------------------------------------------------------ mutants


def _offset(rng: random.Random, n: int) -> int:
    """A byte offset in ``[0, n]``: a third of them in the first or last ``EDGE_BYTES``."""
    r = rng.random()
    if r < 0.22:
        return rng.randint(max(0, n - EDGE_BYTES), n)
    if r < 0.33:
        return rng.randint(0, min(n, EDGE_BYTES))
    return rng.randint(0, n)


def _length(rng: random.Random, n: int) -> int:
    """A block length, log-uniform from 1 byte to 32 KiB (at most ``n``)."""
    return max(1, min(n, int(2.0 ** rng.uniform(0.0, 15.0))))


def _mutate_once(b: bytearray, rng: random.Random) -> str:
    """One mutation of ``b`` in place; what it did, one line."""
    n = len(b)
    op = rng.random()
    if op < 0.2 or n < 2:
        at = _offset(rng, n)
        del b[at:]
        return f"cut at {at}"
    if op < 0.4:
        flips = []
        for _ in range(rng.choice((1, 1, 1, 2, 3, 8))):
            at = min(_offset(rng, n), n - 1)
            bit = rng.randrange(8)
            b[at] ^= 1 << bit
            flips.append(f"{at}.{bit}")
        return f"bits flipped {' '.join(flips)}"
    if op < 0.6:
        at = min(_offset(rng, n), n - 1)
        length = min(_length(rng, n), n - at)
        fill = "zeroed" if rng.random() < 0.5 else "random"
        b[at : at + length] = bytes(length) if fill == "zeroed" else rng.randbytes(length)
        return f"{'tail: ' if at + length == n else ''}bytes {at}+{length} {fill}"
    if op < 0.72:
        src = rng.randrange(n)
        length = min(_length(rng, n), n - src)
        at = _offset(rng, n)
        b[at:at] = b[src : src + length]
        return f"bytes {src}+{length} copied to {at}"
    if op < 0.85:
        length = _length(rng, n // 2)
        first = rng.randrange(n - 2 * length + 1)
        second = rng.randrange(first + length, n - length + 1)
        a, c = bytes(b[first : first + length]), bytes(b[second : second + length])
        b[first : first + length], b[second : second + length] = c, a
        return f"bytes {first}+{length} and {second}+{length} swapped"
    at = _offset(rng, n)
    length = rng.choice((1, 2, 4, 8, 9, 13, 64, 4096))
    fill = rng.choice(("zero", "random", "copy"))
    if fill == "zero":
        chunk = bytes(length)
    elif fill == "random":
        chunk = rng.randbytes(length)
    else:
        src = rng.randrange(n)
        chunk = bytes(b[src : src + length])
    b[at:at] = chunk
    return f"{len(chunk)} {fill} bytes inserted at {at}"


@dataclass(frozen=True)
class Mutant:
    """A damaged copy of the original."""

    data: bytes
    """Its bytes."""
    what: str
    """The mutations, one line."""
    cut: bool
    """Whether one of them cut the file, or overwrote it to its end (the messages of its tail
    are gone: a reader cannot count them)."""


def mutate_log(data: bytes, rng: random.Random) -> Mutant:
    """1 to ``MAX_MUTATIONS`` mutations of ``data`` (see the module)."""
    b = bytearray(data)
    done = [_mutate_once(b, rng) for _ in range(rng.randint(1, MAX_MUTATIONS))]
    return Mutant(bytes(b), "; ".join(done), any(d.startswith(("cut", "tail")) for d in done))


# ------------------------------------------------------------------------------ checks


def _same(a: Any, b: Any) -> bool:
    """Equal, NaN equal to NaN (a metric may be NaN in both)."""
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, list | tuple) and isinstance(b, list | tuple):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    return bool(a == b)


def _in_order(got: list[tuple[int, Any]], want: list[tuple[int, Any]]) -> bool:
    """Whether ``got`` is ``want`` with some elements left out (order kept, none repeated)."""
    it = iter(want)
    return all(any(g == w for w in it) for g in got)


def check_read(orig: Original, log: LogData, got: Messages, cut: bool) -> str | None:
    """None if what was read is honest about the file (see the module); else what is wrong.
    ``cut``: the file was cut short, so a loss count covers only what is left of it."""
    if log.complete:
        if log.damage is not None:
            return f"complete and damaged: {log.damage.describe()}"
        if got != orig.messages:
            return "complete, but the messages differ"
        if log.metadata != orig.metadata:
            return "complete, but the metadata differ"
        return None
    for topic, msgs in got.items():
        want = orig.messages.get(topic)
        if want is None:
            return f"topic {topic!r} ({len(msgs)} messages) is not in the original"
        if log.damage is None and msgs != want[: len(msgs)]:
            return f"incomplete, undamaged, but {topic!r} is not the original's start"
        if not _in_order(msgs, want):
            return f"{topic!r} has messages the original does not have (or out of order)"
    if log.damage is None:
        return None
    if not log.damage.problems:
        return "damaged without a problem named"
    lost = log.damage.messages_lost
    read = sum(len(m) for m in got.values())
    if lost is not None and (
        read + lost > orig.message_count or (not cut and read + lost < orig.message_count)
    ):
        return f"{read} messages read + {lost} reported lost, {orig.message_count} written"
    return None


def check_metrics(orig: Original, log: LogData, rec: dict[str, Any]) -> str | None:
    """None if ``analyze_log``'s record says what the read said (same numbers when complete)."""
    if log.complete:
        return None if _same(rec, orig.metrics) else "complete, but the metrics differ"
    if rec["complete"] is not False:
        return "metrics of an incomplete log say complete"
    if (rec["damage"] is None) != (log.damage is None):
        return f"metrics' damage {rec['damage']} but the read's {log.damage}"
    return None


def classify_log(orig: Original, mutant: Mutant, path: Path) -> tuple[str, str]:
    """Write ``mutant`` to ``path``, read and analyze it under the hang limit: (outcome, detail)."""
    path.write_bytes(mutant.data)
    t0 = time.perf_counter()
    try:
        with _time_limit(HANG_S):
            try:
                log = read_log(path)
                got = messages_of(log)
            except LogError as exc:
                msg = str(exc)
                return ("refused", msg) if one_line(msg) else ("tracebacks", f"multi-line {msg!r}")
            bad = check_read(orig, log, got, mutant.cut)
            if bad is None:
                try:
                    bad = check_metrics(orig, log, metrics_of(path))
                except LogError as exc:
                    if not one_line(str(exc)):
                        return "tracebacks", f"analyze_log: multi-line {str(exc)!r}"
    except _Hang:
        return "hangs", f"> {HANG_S} s"
    except Exception as exc:
        return "tracebacks", f"{type(exc).__name__}: {exc}"[:500]
    if time.perf_counter() - t0 > HANG_S:
        return "hangs", f"read after {time.perf_counter() - t0:.1f} s"
    if bad is not None:
        return "silently_wrong", bad
    if not log.complete and log.damage is None:
        differ = sorted(k for k, v in log.metadata.items() if orig.metadata.get(k) != v)
        if differ and log.metadata_checked:
            return "silently_wrong", f"incomplete, metadata {', '.join(differ)} differ, checked"
        if differ:
            return "metadata_unchecked", f"incomplete, metadata {', '.join(differ)} differ"
    return "ok", "complete" if log.complete else "damaged" if log.damage else "incomplete"


@dataclass
class LogFuzzCounts(FuzzCounts):
    """The outcomes, with the ``ok`` ones split by how the log read."""

    complete: int = 0
    """Read complete and identical to the original."""
    incomplete: int = 0
    """Read as cut short (not damaged)."""
    damaged: int = 0
    """Read as damaged."""
    metadata_unchecked: int = 0
    """Read as cut short, not damaged, saying its metadata is unchecked, with metadata other
    than the original's (not ``ok``, not counted in ``failures``). MCAP checks metadata only by
    the data section's CRC, which a cut file lacks; the writer's digest attachment, ahead of the
    metadata, checks it, so a mutant lands here only if its digest was lost without a trace (the
    attachment's opcode turned into one the reader skips, as MCAP readers skip unknown
    records)."""


def fuzz_logs(
    n: int, seed: int = 0, progress: Callable[[str], None] | None = None
) -> LogFuzzCounts:
    """``n`` mutants of the short take-off log through ``read_log`` and ``analyze_log``."""
    rng = random.Random(seed)
    counts = LogFuzzCounts("logs")
    with tempfile.TemporaryDirectory(prefix="gs-fuzz-logs-") as tmp:
        folder = Path(tmp)
        orig = make_original(folder, REPO)
        path = folder / "mutant.mcap"
        t0 = time.perf_counter()
        for i in range(n):
            mutant = mutate_log(orig.data, rng)
            outcome, detail = classify_log(orig, mutant, path)
            if outcome == "ok":
                setattr(counts, detail, getattr(counts, detail) + 1)
            counts.add(outcome, f"mutant {i} of seed {seed} ({mutant.what}): {detail}")
            _tick(progress, counts, n, t0)
        counts.wall_s = time.perf_counter() - t0
    return counts
