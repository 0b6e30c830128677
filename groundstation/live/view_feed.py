"""What the live service hands its views (the dashboard): the mission's static scene when it
changes and a snapshot at the view rate, each view behind a guard (a view that raises is logged
and must never disturb the flight); and the one-second windows its snapshot's rates count."""

from __future__ import annotations

import asyncio
import logging
from collections import deque
from collections.abc import Callable, Sequence
from typing import TypeVar

from groundstation.core.live_view import LiveSnapshot, MissionView

_log = logging.getLogger(__name__)

_T = TypeVar("_T")


class RateWindow:
    """Times of the last second's messages (vision sent, MAVLink received): their rate, Hz.
    Every time given is on one clock, the service's (s)."""

    def __init__(self) -> None:
        self._times: deque[float] = deque()

    def add(self, t_s: float) -> None:
        """Count a message at ``t_s``; those more than 1 s older are dropped here, not only by
        :meth:`rate_hz`, since a run without views (``fly --no-dashboard``) never asks it."""
        self._times.append(t_s)
        self._drop_older_than_1s(t_s)

    def __len__(self) -> int:
        """Messages held now: at most the last second's since the newest."""
        return len(self._times)

    def rate_hz(self, now_s: float) -> float:
        """Messages in the second up to ``now_s``."""
        self._drop_older_than_1s(now_s)
        return float(len(self._times))

    def _drop_older_than_1s(self, now_s: float) -> None:
        times = self._times
        while times and now_s - times[0] > 1.0:
            times.popleft()


class ViewFeed:
    """The views of one service: ``views`` take snapshots, ``mission_view`` the mission's
    scene (either may be absent)."""

    def __init__(
        self,
        views: list[Callable[[LiveSnapshot], None]] | None,
        mission_view: Callable[[MissionView], None] | None,
    ) -> None:
        self._views = views or []
        self._mission_view = mission_view

    def show_mission(self, view: MissionView) -> None:
        """Hand ``view`` (reference path, geofence, fan) to the mission view."""
        if self._mission_view is None:
            return
        try:
            self._mission_view(view)
        except Exception:  # a view must never disturb the flight
            _log.exception("mission view update failed")

    async def run(self, period_s: float, snapshot: Callable[[], LiveSnapshot]) -> None:
        """Every ``period_s`` until cancelled: one ``snapshot()`` to every view (none taken
        without views)."""
        await call_every(period_s, self._views, snapshot, "view update")


async def call_every(
    period_s: float, targets: Sequence[Callable[[_T], None]], arg: Callable[[], _T], what: str
) -> None:
    """Every ``period_s`` until cancelled: one ``arg()`` to every target of ``targets`` (read
    each time: it may grow; no ``arg()`` while it is empty), each behind a guard (one that
    raises is logged as ``what`` failing)."""
    while True:
        await asyncio.sleep(period_s)
        if not targets:
            continue
        x = arg()
        for target in targets:
            try:
                target(x)
            except Exception:  # a view must never disturb the flight
                _log.exception("%s failed", what)
