"""Mission and controller selection: what the control tick takes from them, built off the loop.

A selection (``select_mission`` with a mission file, ``select_controller`` with a name of
LIVE_CONTROLLERS) is honoured only on the ground and disarmed (``reconfigure_refusal``: the
state machine streams nothing there). An accepted one is built on the build thread (a Tube-MPC
designs its tube there while poses, external vision and ticks go on), then swapped in on the
loop between two ticks in one step (:class:`ControlSetup`).
"""

from __future__ import annotations

import asyncio
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, replace
from typing import Any

from groundstation.config.mission_loader import load_mission
from groundstation.core.controllers.base import PositionController
from groundstation.core.controllers.registry import make_controller
from groundstation.core.live_view import MissionView, OperatorCommand, mission_view
from groundstation.core.missions import Reference
from groundstation.edges.realtime import to_normal_priority
from groundstation.edges.run_metadata import build_metadata
from groundstation.errors import MissionError
from groundstation.live.settings import LIVE_CONTROLLERS, LiveSettings


@dataclass(frozen=True)
class ControlSetup:
    """What the control tick takes from the choice of mission and controller, built together so
    that the service swaps it in one step."""

    settings: LiveSettings
    """The settings, with this mission and controller."""
    reference: Reference
    """The mission's reference."""
    controller: PositionController | None
    """The position controller, built for the mission's rate and geofence (None for ``px4``)."""
    view: MissionView
    """The mission's static scene, for views."""


def controller_config(s: LiveSettings) -> Any:
    """The calibration's config of ``s.controller`` (None for ``px4``)."""
    return getattr(s.calibration.controllers, s.controller.replace("-", "_"), None)


def build_setup(settings: LiveSettings) -> ControlSetup:
    """Reference, controller and scene of ``settings`` (CPU work only: a Tube-MPC designs its
    tube here)."""
    controller = (
        None
        if settings.controller == "px4"
        else make_controller(
            settings.controller,
            settings.calibration.controllers,
            settings.calibration.params,
            settings.mission,
        )
    )
    return ControlSetup(
        settings=settings,
        reference=Reference(settings.mission),
        controller=controller,
        view=mission_view(settings.mission),
    )


@dataclass(frozen=True)
class Selection:
    """A selected mission and controller, built and ready to swap in."""

    setup: ControlSetup
    """What the control tick will use."""
    records: dict[str, dict[str, str]]
    """Its ``mission`` and ``controller`` metadata records, as a log's metadata has them (the
    controllers file's text, unchanged, left out)."""


def build_selection(current: LiveSettings, mission_path: str | None, controller: str) -> Selection:
    """Load ``mission_path`` (None: keep the current mission) and build ``controller`` for it.

    Runs on the build thread. A bad file raises MissionError (one line: file, field, value); a
    controller that cannot be built for the mission raises ConfigError/ValueError.
    """
    mission = current.mission if mission_path is None else load_mission(mission_path)
    if mission.formation is not None:
        raise MissionError(
            f"{mission_path}: a formation mission ({len(mission.formation.vehicles)} vehicles) is "
            "flown by `groundstation fly` on it (the fleet), not selected for one vehicle"
        )
    settings = replace(current, mission=mission, controller=controller)
    setup = build_setup(settings)
    md = build_metadata(
        driver="live",
        mission=mission,
        params=settings.calibration.params,
        controller=controller,
        controller_config=controller_config(settings),
        controllers_text="",
        seed=None,
        attitude="px4",
    )
    ctrl = {k: v for k, v in md["controller"].items() if k != "file_text"}
    return Selection(setup=setup, records={"mission": md["mission"], "controller": ctrl})


def request_refusal(kind: str, arg: str) -> str:
    """Why a ``select_*`` command's argument is refused before anything is built ('' if not)."""
    if kind == "select_controller" and arg not in LIVE_CONTROLLERS:
        return f"unknown controller {arg!r} (allowed: {', '.join(LIVE_CONTROLLERS)})"
    if kind == "select_mission" and not arg:
        return "no mission file given"
    return ""


@dataclass(frozen=True)
class Building:
    """A selection on the build thread."""

    command: OperatorCommand
    """What asked for it."""
    what: str
    """"<controller> for <mission>", for messages."""
    future: asyncio.Future[Selection]
    """Its result, resolved on the loop."""


class SelectionBuilder:
    """Builds one selection at a time on its own thread (normal priority: a tube design must not
    run at the loop's real-time priority)."""

    def __init__(self) -> None:
        self.building: Building | None = None
        """The selection being built (None: none)."""
        self._pool: ThreadPoolExecutor | None = None

    def start(
        self,
        loop: asyncio.AbstractEventLoop,
        current: LiveSettings,
        cmd: OperatorCommand,
        on_built: Callable[[asyncio.Future[Selection]], None],
    ) -> Building:
        """Build what ``cmd`` selects on top of ``current``; ``on_built`` runs on the loop."""
        arg = cmd.arg.strip()
        mission_path = arg if cmd.kind == "select_mission" else None
        controller = arg if cmd.kind == "select_controller" else current.controller
        what = f"{controller} for {mission_path or current.mission.name}"
        if self._pool is None:
            self._pool = ThreadPoolExecutor(
                max_workers=1, thread_name_prefix="selection-build", initializer=to_normal_priority
            )
        future = loop.run_in_executor(self._pool, _build, current, mission_path, controller)
        self.building = Building(cmd, what, future)
        future.add_done_callback(on_built)
        return self.building

    def take(self, future: asyncio.Future[Selection]) -> Building | None:
        """The building that ``future`` resolves, now done (None if it is not the current one or
        was cancelled)."""
        b = self.building
        if b is None or b.future is not future or future.cancelled():
            return None
        self.building = None
        return b

    def close(self) -> None:
        """Cancel what is being built and stop the thread."""
        if self.building is not None:
            self.building.future.cancel()
            self.building = None
        if self._pool is not None:
            self._pool.shutdown(wait=False, cancel_futures=True)


def _build(current: LiveSettings, mission_path: str | None, controller: str) -> Selection:
    # Looked up at call time, so that a test can slow the build down.
    return build_selection(current, mission_path, controller)
