"""An entry of the ``/events`` channel as the live side's pure parts return it."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Event:
    """One ``/events`` entry (the service stamps and writes it)."""

    kind: str
    """What happened: ``state:<state>``, ``fsm``, ``refused``, ``trial_start``, ..."""
    message: str
    """Human-readable, one line (a ``selection`` adds its records on a second)."""
    level: int = 2
    """Foxglove log level: 2 info, 3 warning, 4 error."""
