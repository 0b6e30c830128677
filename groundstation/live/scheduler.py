"""When control ticks run: a grid of deadlines at the mission's rate, started by a pose or by the
clock.

- ``TickSource.MOCAP``: the tick for deadline D runs on the arrival of the first pose in
  [D - w, D + w] (w = half a mocap period, at most half a tick), so the setpoint leaves right
  after the newest pose instead of up to a mocap period later; the grid is pulled towards the
  arrivals (a phase lock, gain ``phase_gain``), so with 120 Hz mocap and a 30 Hz tick every
  fourth pose triggers one. No pose by D + w: the tick runs then, on the estimate predicted from
  the older pose. Period jitter is then the mocap stream's own.
- ``TickSource.CLOCK``: on the deadlines, an asyncio sleep to ``spin_s`` before the deadline and
  a busy wait for the rest (asyncio's sleep wakes up late by up to epoll's 1 ms resolution).

A tick that ends so late that the next one's window has passed counts the skipped deadlines as
missed. On a loaded host the OS scheduler, not this loop, is the limit (``fly --realtime``).

A pose that comes late at the source never costs a deadline here: the window's end runs the tick
on the predicted estimate, so what is counted is the ground station's own lateness. This count
(``fly``'s ``missed_ticks``) is the grid's: a tick may end up to a period and a window after its
deadline without a skip. ``bench.e2e`` also counts each deadline whose setpoint left after the
next deadline (``deadlines_missed_in_trial``), and, as before, gaps of more than 1.5 periods
between two ticks (``missed_ticks_in_trial``), which two ticks at opposite ends of their windows
make without any deadline missed.
"""

from __future__ import annotations

import asyncio
import math
from collections.abc import Callable
from dataclasses import dataclass
from enum import StrEnum

from groundstation.live.settings import TickSource


class TickTrigger(StrEnum):
    """What started one tick."""

    MOCAP = "mocap"
    """A pose arrival in the deadline's window."""
    CLOCK = "clock"
    """The deadline (clock mode), or the end of its window without a pose (mocap mode)."""


@dataclass(frozen=True)
class TickSlot:
    """The deadline one tick runs for."""

    deadline_s: float
    """The grid's deadline, service clock, s."""
    trigger: TickTrigger
    """What started the tick."""
    start_s: float
    """When it started, s."""


class TickScheduler:
    """The deadline grid (no clock of its own except in :meth:`run`)."""

    def __init__(
        self,
        source: TickSource,
        *,
        phase_gain: float,
        spin_s: float,
        period_s: float,
        mocap_rate_hz: float,
    ) -> None:
        self.source = source
        self.phase_gain = phase_gain
        self.spin_s = spin_s
        self.period_s = period_s
        self.window_s = 0.0
        self.deadline_s: float | None = None
        """The next deadline (None before :meth:`run` starts the grid), s."""
        self.set_rate(period_s, mocap_rate_hz, now_s=None)

    def set_rate(self, period_s: float, mocap_rate_hz: float, now_s: float | None) -> None:
        """Tick every ``period_s``; a running grid at a new rate restarts one period after
        ``now_s``."""
        old = self.period_s
        self.period_s = period_s
        # Half a mocap period (a pose always falls in a window this wide), at most half a tick.
        self.window_s = (
            min(0.5 / mocap_rate_hz, 0.5 * period_s) if self.source is TickSource.MOCAP else 0.0
        )
        if now_s is not None and self.deadline_s is not None and period_s != old:
            self.deadline_s = now_s + period_s

    def due_on_pose(self, now_s: float) -> bool:
        """A pose arriving at ``now_s`` starts the current deadline's tick."""
        return (
            self.source is TickSource.MOCAP
            and self.deadline_s is not None
            and now_s >= self.deadline_s - self.window_s
        )

    def begin(self, now_s: float, trigger: TickTrigger) -> TickSlot:
        """A tick starts at ``now_s``: the deadline it is for."""
        deadline = self.deadline_s if self.deadline_s is not None else now_s
        return TickSlot(deadline, trigger, now_s)

    def end(self, slot: TickSlot, done_s: float) -> int:
        """The tick of ``slot`` ended at ``done_s``: move to the next deadline; returns how many
        deadlines were skipped (missed) because it ended past the next one's window."""
        nxt = slot.deadline_s + self.period_s
        if slot.trigger is TickTrigger.MOCAP:
            w = self.window_s
            nxt += self.phase_gain * min(max(slot.start_s - slot.deadline_s, -w), w)
        limit = nxt + self.window_s
        skipped = 0
        if done_s > limit:
            skipped = math.floor((done_s - limit) / self.period_s) + 1
            nxt += skipped * self.period_s
        self.deadline_s = nxt
        return skipped

    async def run(
        self, clock: Callable[[], float], on_tick: Callable[[float, TickTrigger], None]
    ) -> None:
        """Start the grid one period from now; call ``on_tick`` for every deadline no pose has
        taken by the end of its window."""
        self.deadline_s = clock() + self.period_s
        spin = self.source is TickSource.CLOCK
        while True:
            deadline = self.deadline_s
            await _sleep_until(clock, deadline + self.window_s, self.spin_s if spin else None)
            if self.deadline_s != deadline:
                continue  # a pose ran this tick while we slept
            on_tick(clock(), TickTrigger.CLOCK)


async def _sleep_until(clock: Callable[[], float], t: float, spin_s: float | None) -> None:
    remaining = t - clock()
    margin = spin_s if spin_s is not None else 0.0
    if remaining > margin:
        await asyncio.sleep(remaining - margin)
    if spin_s is not None:
        while clock() < t:
            pass
