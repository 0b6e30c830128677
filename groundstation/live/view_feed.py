"""What the live service hands its views (the dashboard): the mission's static scene when it
changes and a snapshot at the view rate, each view behind a guard (a view that raises is logged
and must never disturb the flight); and the one-second windows its snapshot's rates count."""

from __future__ import annotations

import asyncio
import logging
from collections import deque
from collections.abc import Callable

from groundstation.core.live_view import LiveSnapshot, MissionView

_log = logging.getLogger(__name__)


class RateWindow:
    """Times of the last second's messages (vision sent, MAVLink received): their rate, Hz."""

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

    def rate_hz(self, now: float) -> float:
        """Messages in the second up to ``now``."""
        self._drop_older_than_1s(now)
        return float(len(self._times))

    def _drop_older_than_1s(self, now: float) -> None:
        times = self._times
        while times and now - times[0] > 1.0:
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
        while True:
            await asyncio.sleep(period_s)
            if not self._views:
                continue
            snap = snapshot()
            for view in self._views:
                try:
                    view(snap)
                except Exception:  # a view must never disturb the flight
                    _log.exception("view update failed")
