"""``groundstation fly`` with a trace of what can stall its loop: garbage collections and the
log writer's hand-overs and flushes, each with its start (CLOCK_MONOTONIC, the flight log's
clock) and duration.

``python -m groundstation.bench.traced_fly OUT -- fly ...`` runs ``groundstation fly ...`` in
this process and writes OUT (JSON) when it ends: ``{"gc": [[t_s, dt_s, generation, collected],
...], "log": [[t_s, dt_s, "flush" | "hand_over"], ...]}``. The bench (``e2e --trace``) starts
``fly`` this way; the flight path itself carries no instrumentation.
"""

from __future__ import annotations

import gc
import json
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any


class StallTrace:
    """Garbage collections and log hand-overs of this process, as they happen."""

    def __init__(self) -> None:
        self.gc: list[list[float]] = []
        self.log: list[list[Any]] = []
        self._gc_t0 = 0.0

    def on_gc(self, phase: str, info: dict[str, int]) -> None:
        """A ``gc.callbacks`` entry."""
        now = time.monotonic()
        if phase == "start":
            self._gc_t0 = now
        else:
            self.gc.append(
                [self._gc_t0, now - self._gc_t0, info["generation"], info.get("collected", 0)]
            )

    def timed(self, kind: str, fn: Callable[..., Any]) -> Callable[..., Any]:
        """``fn`` recording each call's start and duration as ``kind``."""

        def wrapper(*args: Any, **kwargs: Any) -> Any:
            t0 = time.monotonic()
            try:
                return fn(*args, **kwargs)
            finally:
                self.log.append([t0, time.monotonic() - t0, kind])

        return wrapper

    def install(self) -> None:
        """Start recording (garbage collections; the log writer's flush and hand-over)."""
        from groundstation.edges.mcap_log import LogWriter

        gc.callbacks.append(self.on_gc)
        LogWriter.flush = self.timed("flush", LogWriter.flush)  # type: ignore[method-assign]
        LogWriter._hand_over = self.timed(  # type: ignore[method-assign]
            "hand_over", LogWriter._hand_over
        )

    def as_json(self) -> dict[str, Any]:
        """The trace, with the objects the collector tracks and those frozen now, and how long
        a full collection of the heap as it is takes (what one during the flight stopped the
        loop for)."""
        t0 = time.monotonic()
        gc.collect()
        full_s = time.monotonic() - t0
        return {
            "gc": self.gc,
            "log": self.log,
            "tracked_objects": len(gc.get_objects()),
            "frozen_objects": gc.get_freeze_count(),
            "full_collection_at_exit_s": full_s,
        }


def main(argv: Sequence[str] | None = None) -> int:
    args = list(sys.argv[1:] if argv is None else argv)
    if len(args) < 2 or args[1] != "--":
        print("usage: python -m groundstation.bench.traced_fly OUT -- fly ...", file=sys.stderr)
        return 2
    out = Path(args[0])
    trace = StallTrace()
    trace.install()
    from groundstation.cli.main import main as gs_main

    try:
        return gs_main(args[2:])
    finally:
        out.write_text(json.dumps(trace.as_json()))


if __name__ == "__main__":
    raise SystemExit(main())
