"""The operator's command queue: commands for the state machine, selections started off the
loop, and the result shown for the last command."""

from __future__ import annotations

import asyncio
import logging
from collections import deque
from collections.abc import Callable

from groundstation.core.live_view import COMMAND_KINDS, SELECT_KINDS, CommandKind, OperatorCommand
from groundstation.errors import GroundstationError
from groundstation.live.events import Event
from groundstation.live.selection import Selection, SelectionBuilder, request_refusal
from groundstation.live.settings import LiveSettings

_log = logging.getLogger(__name__)


class CommandDesk:
    """Takes commands in order; ``refusal`` says why a selection may not happen now ('' if it
    may), ``apply`` swaps a built selection in (on the loop, between ticks)."""

    def __init__(
        self,
        *,
        refusal: Callable[[], str],
        apply: Callable[[str, Selection], None],
        on_event: Callable[[Event], None],
    ) -> None:
        self.queue: deque[OperatorCommand] = deque()
        """Commands waiting for the next tick (appended on the loop only)."""
        self.last_result = ""
        """The last command's result, as views show it."""
        self.selections = SelectionBuilder()
        self._refusal = refusal
        self._apply = apply
        self._on_event = on_event

    def next(
        self, loop: asyncio.AbstractEventLoop | None, current: LiveSettings
    ) -> CommandKind | None:
        """The next command for this tick's state machine (None if none).

        Selections are started here (and built off the loop); an arm waits for a selection being
        built; a kind the service does not know is refused. The rest goes to the state machine.
        """
        if not self.queue:
            return None
        cmd = self.queue.popleft()
        kind = cmd.kind
        if kind != CommandKind.STOP:
            self.last_result = ""
        if kind in SELECT_KINDS:
            self._start_selection(loop, current, cmd)
            return None
        if kind != CommandKind.STOP and kind not in COMMAND_KINDS:
            self.refuse(kind, f"unknown command (allowed: {', '.join(COMMAND_KINDS)})")
            return None
        building = self.selections.building
        if kind == CommandKind.ARM and building is not None:
            self.refuse(kind, f"{building.what} is being built: try again when it is accepted")
            return None
        return kind

    def refuse(self, kind: str, reason: str) -> None:
        """Show and log that ``kind`` was refused, and why."""
        self.last_result = f"{kind}: refused: {reason}"
        self._on_event(Event("refused", self.last_result, 3))

    def _start_selection(
        self, loop: asyncio.AbstractEventLoop | None, current: LiveSettings, cmd: OperatorCommand
    ) -> None:
        building = self.selections.building
        reason = self._refusal()
        if not reason and building is not None:
            reason = f"{building.what} is still being built: try again when it is done"
        reason = reason or request_refusal(cmd.kind, cmd.arg.strip())
        if not reason and loop is None:
            reason = "the service is not running"
        if reason or loop is None:
            self.refuse(cmd.kind, reason)
            return
        b = self.selections.start(loop, current, cmd, self._on_built)
        self.last_result = f"{cmd.kind}: building {b.what}"
        self._on_event(Event("selecting", f"{cmd.kind} {cmd.arg.strip()!r}: building {b.what}"))

    def _on_built(self, future: asyncio.Future[Selection]) -> None:
        building = self.selections.take(future)
        if building is None:
            return
        kind = building.command.kind
        exc = future.exception()
        if isinstance(exc, GroundstationError | ValueError | ArithmeticError | OSError):
            # A bad mission file, or a controller that cannot be built for it: nothing changes.
            self.refuse(kind, _one_line(exc))
            return
        if exc is not None:
            _log.error("building %s failed", building.what, exc_info=exc)
            self.refuse(kind, f"building {building.what} failed: {_one_line(exc)}")
            return
        reason = self._refusal()
        if reason:
            self.refuse(kind, f"{reason} (the state changed while it was built)")
            return
        self._apply(kind, future.result())


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    return text or type(exc).__name__
