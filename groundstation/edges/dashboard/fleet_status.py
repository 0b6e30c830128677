"""Text of a fleet's dashboard, built from its vehicles' snapshots (pure: no viser, no clock).

One row per vehicle (state, ready for the trial when the snapshot tells it, mocap rate, link,
battery, tracking error, last command) and the formation's separation: the smallest distance
between two vehicles' mocap positions now, against the formation's minimum when it is known.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

from groundstation.core.formation import NAME_RULE, closest_pair, valid_vehicle_name
from groundstation.core.live_view import LiveSnapshot, Vec3
from groundstation.errors import UsageError

RESERVED_NAMES = frozenset({"mission", "grid", "lights", "world_axes"})
"""Top-level scene nodes of the dashboard itself: no vehicle may be named like one."""

PALETTE: tuple[tuple[int, int, int], ...] = (
    (31, 119, 180),
    (255, 127, 14),
    (44, 160, 44),
    (148, 103, 189),
    (140, 86, 75),
    (227, 119, 194),
    (127, 127, 127),
    (188, 189, 34),
    (23, 190, 207),
    (0, 0, 128),
)
"""One colour per vehicle, in formation order (red is the tube violation's, never a vehicle's)."""


def check_vehicle_names(vehicles: Sequence[str]) -> tuple[str, ...]:
    """The fleet's vehicle names, checked: at least one, unique, scene-node names, at most one
    per colour of :data:`PALETTE`; otherwise a one-line :class:`UsageError`."""
    names = tuple(vehicles)
    if not names:
        raise UsageError("fleet dashboard: no vehicles: a fleet has at least one")
    if len(names) > len(PALETTE):
        raise UsageError(f"fleet dashboard: {len(names)} vehicles: allowed at most {len(PALETTE)}")
    for name in names:
        # A formation's names (the scene's node names /<name>/...), not the dashboard's own.
        if not valid_vehicle_name(name) or name in RESERVED_NAMES:
            raise UsageError(
                f"fleet dashboard: vehicle name {name!r}: allowed {NAME_RULE}, none of "
                f"{', '.join(sorted(RESERVED_NAMES))}"
            )
    if len(set(names)) != len(names):
        raise UsageError(f"fleet dashboard: vehicle names {', '.join(names)}: each once")
    return names


def min_separation(
    p_world_m: Mapping[str, Vec3 | None],
) -> tuple[float, str, str] | None:
    """The closest pair of vehicles with a position (distance m, a, b; a < b), or None with
    fewer than two positions."""
    pair = closest_pair({n: p for n, p in p_world_m.items() if p is not None})
    if pair is None:
        return None
    a, b, d = pair
    return (d, a, b)


def _cell(text: str) -> str:
    # A '|' would end the table's cell.
    return text.replace("|", "/")


def vehicle_row(name: str, s: LiveSnapshot | None, with_ready: bool) -> str:
    """One vehicle's row of the status table."""
    if s is None:
        cells = [name, "**waiting**", *(["-"] if with_ready else []), "-", "-", "-", "-", "-"]
        return "| " + " | ".join(cells) + " |"
    ready = getattr(s, "ready_for_trial", None)
    mocap = f"{s.mocap_rate_hz:.0f} Hz" if s.mocap_rate_hz > 0.0 else "**DOWN**"
    link = f"{s.link_rate_hz:.0f} Hz" if s.link_up else "**DOWN**"
    battery = "?" if s.battery_pct is None else f"{s.battery_pct:.0f} %"
    error = (
        "-" if s.position_error_m is None else f"{100.0 * math.hypot(*s.position_error_m):.1f} cm"
    )
    cells = [
        name,
        f"**{s.flight_state}**",
        *([("yes" if ready else "no") if ready is not None else "-"] if with_ready else []),
        mocap,
        link,
        battery,
        error,
        _cell(s.last_command_result or "-"),
    ]
    return "| " + " | ".join(cells) + " |"


def fleet_markdown(
    vehicles: Sequence[str],
    snapshots: Mapping[str, LiveSnapshot] | None,
    min_separation_m: float | None = None,
) -> str:
    """The fleet's status block: the vehicles' table and the formation's separation."""
    snaps = snapshots or {}
    with_ready = any(hasattr(s, "ready_for_trial") for s in snaps.values())
    head = ["vehicle", "state", *(["ready"] if with_ready else []), "mocap", "link"]
    head += ["battery", "error", "last command"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    lines += [vehicle_row(name, snaps.get(name), with_ready) for name in vehicles]
    return "\n".join(lines) + "\n\n" + separation_markdown(vehicles, snaps, min_separation_m)


def separation_markdown(
    vehicles: Sequence[str],
    snapshots: Mapping[str, LiveSnapshot],
    min_separation_m: float | None,
) -> str:
    """'Separation: 1.20 m (quad1-quad2) · minimum 0.80 m', flagged when below the minimum."""
    limit = "" if min_separation_m is None else f" &middot; minimum {min_separation_m:.2f} m"
    closest = min_separation(
        {n: (snapshots[n].p_world_m if n in snapshots else None) for n in vehicles}
    )
    if closest is None:
        return f"Separation: n/a (fewer than two vehicles seen){limit}"
    d, a, b = closest
    below = min_separation_m is not None and d < min_separation_m
    flag = " **BELOW THE MINIMUM**" if below else ""
    return f"Separation: {d:.2f} m ({a}-{b}){flag}{limit}"
