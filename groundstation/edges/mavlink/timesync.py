"""TIMESYNC on the ground-station side: the clock offset to the vehicle from our round trips.

A request is ``tc1 = 0, ts1 = our stamp``; the answer carries ``tc1 = their stamp`` and our
``ts1`` back. With the answer's arrival at ``now``, offset = tc1 - (ts1 + now) / 2.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

_SMOOTHING = 0.2
"""Weight of a new round trip in the offset estimate (the offset drifts slowly, single round
trips jitter)."""


@dataclass(frozen=True)
class TimesyncEstimate:
    """Clock offset between the vehicle and us, from our TIMESYNC round trips."""

    offset_s: float
    """Vehicle clock minus link clock, s (filtered)."""
    rtt_s: float
    """Round-trip time of the latest accepted exchange, s."""
    samples: int
    """Exchanges used."""


class TimesyncTracker:
    """Our outstanding requests and the offset estimate."""

    def __init__(self, max_rtt_s: float) -> None:
        self._max_rtt_ns = max_rtt_s * 1e9
        self._pending: deque[int] = deque(maxlen=16)
        self.estimate: TimesyncEstimate | None = None
        """The estimate, or None before the first accepted round trip."""

    def request(self, now_ns: int) -> int:
        """Note a request stamped ``now_ns`` (never 0: tc1 == 0 marks requests); its ts1."""
        self._pending.append(now_ns)
        return now_ns

    def on_answer(self, tc1_ns: int, ts1_ns: int, now_ns: int) -> bool:
        """Feed an answer; True if it updated the estimate (ours, and a short round trip)."""
        if ts1_ns not in self._pending:
            return False
        self._pending.remove(ts1_ns)
        rtt_ns = now_ns - ts1_ns
        if rtt_ns < 0 or rtt_ns > self._max_rtt_ns:
            return False
        offset_s = (tc1_ns - (ts1_ns + now_ns) / 2.0) * 1e-9
        prev = self.estimate
        if prev is None:
            self.estimate = TimesyncEstimate(offset_s, rtt_ns * 1e-9, 1)
        else:
            filtered = prev.offset_s + _SMOOTHING * (offset_s - prev.offset_s)
            self.estimate = TimesyncEstimate(filtered, rtt_ns * 1e-9, prev.samples + 1)
        return True
