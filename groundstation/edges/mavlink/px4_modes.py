"""PX4 flight modes as they travel in MAVLink: HEARTBEAT.custom_mode and MAV_CMD_DO_SET_MODE.

PX4 packs its mode into the 32-bit ``custom_mode``: the main mode in bits 16-23 and the sub mode
in bits 24-31 (bits 0-15 unused), so OFFBOARD is ``6 << 16`` and AUTO.LAND is
``(4 << 16) | (6 << 24)``. The numbers follow PX4's ``px4_custom_mode.h``. The same pair goes
into MAV_CMD_DO_SET_MODE as param1 = MAV_MODE_FLAG_CUSTOM_MODE_ENABLED (1), param2 = main mode,
param3 = sub mode.

The PX4 mode numbers are not in pymavlink's dialect (PX4 defines them in
``src/modules/commander/px4_custom_mode.h``); the base-mode flags are (``wire.py``). Both ends use
this module: the link decodes what the mock encodes.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum

from groundstation.edges.mavlink.wire import (
    MAV_MODE_FLAG_CUSTOM_MODE_ENABLED as MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
)
from groundstation.edges.mavlink.wire import (
    MAV_MODE_FLAG_SAFETY_ARMED as MAV_MODE_FLAG_SAFETY_ARMED,
)

MAIN_MODE_SHIFT = 16
"""Bit position of PX4's main mode inside custom_mode."""
SUB_MODE_SHIFT = 24
"""Bit position of PX4's sub mode inside custom_mode."""


class Px4MainMode(IntEnum):
    """PX4_CUSTOM_MAIN_MODE."""

    MANUAL = 1
    ALTCTL = 2
    POSCTL = 3
    AUTO = 4
    ACRO = 5
    OFFBOARD = 6
    STABILIZED = 7
    RATTITUDE = 8
    """RATTITUDE_LEGACY (removed from PX4; the number stays reserved)."""
    SIMPLE = 9
    """Reserved, unused by PX4."""
    TERMINATION = 10
    ALTITUDE_CRUISE = 11
    """Newer PX4 (fixed-wing altitude cruise)."""


class Px4AutoSubMode(IntEnum):
    """PX4_CUSTOM_SUB_MODE_AUTO (sub modes of main mode AUTO)."""

    READY = 1
    TAKEOFF = 2
    LOITER = 3
    MISSION = 4
    RTL = 5
    LAND = 6
    RESERVED_DO_NOT_USE = 7
    """Was RTGS, deleted from PX4 in 2020."""
    FOLLOW_TARGET = 8
    PRECLAND = 9
    VTOL_TAKEOFF = 10
    EXTERNAL1 = 11
    EXTERNAL2 = 12
    EXTERNAL3 = 13
    EXTERNAL4 = 14
    EXTERNAL5 = 15
    EXTERNAL6 = 16
    EXTERNAL7 = 17
    EXTERNAL8 = 18


class Px4PosctlSubMode(IntEnum):
    """PX4_CUSTOM_SUB_MODE_POSCTL (sub modes of main mode POSCTL)."""

    POSCTL = 0
    ORBIT = 1
    SLOW = 2


@dataclass(frozen=True)
class Px4Mode:
    """One PX4 mode: the (main, sub) pair PX4 puts into custom_mode."""

    main: int
    """Main mode number (Px4MainMode value, or an unknown number as received)."""
    sub: int = 0
    """Sub mode number (0 where the main mode has none)."""

    def __post_init__(self) -> None:
        # Plain ints, so a mode built from enum members equals one decoded from the wire.
        encode_custom_mode(self.main, self.sub)
        object.__setattr__(self, "main", int(self.main))
        object.__setattr__(self, "sub", int(self.sub))

    @property
    def custom_mode(self) -> int:
        """The HEARTBEAT.custom_mode value of this mode."""
        return encode_custom_mode(self.main, self.sub)

    @property
    def name(self) -> str:
        """PX4's display name, e.g. "OFFBOARD", "AUTO.LAND", "POSCTL.ORBIT"; unknown as numbers."""
        try:
            main = Px4MainMode(self.main)
        except ValueError:
            return f"UNKNOWN({self.main}.{self.sub})"
        if main is Px4MainMode.AUTO:
            try:
                return f"AUTO.{Px4AutoSubMode(self.sub).name}"
            except ValueError:
                return f"AUTO.UNKNOWN({self.sub})"
        if main is Px4MainMode.POSCTL:
            try:
                sub = Px4PosctlSubMode(self.sub)
            except ValueError:
                return f"POSCTL.UNKNOWN({self.sub})"
            return "POSCTL" if sub is Px4PosctlSubMode.POSCTL else f"POSCTL.{sub.name}"
        return main.name if self.sub == 0 else f"{main.name}.UNKNOWN({self.sub})"

    @property
    def is_offboard(self) -> bool:
        """Main mode OFFBOARD (whatever the sub mode)."""
        return self.main == Px4MainMode.OFFBOARD

    @property
    def do_set_mode_params(self) -> tuple[float, float, float]:
        """(param1, param2, param3) of MAV_CMD_DO_SET_MODE selecting this mode."""
        return (float(MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float(self.main), float(self.sub))


def encode_custom_mode(main: int, sub: int = 0) -> int:
    """(main, sub) -> custom_mode; both must fit in a byte."""
    if not (0 <= main <= 0xFF and 0 <= sub <= 0xFF):
        raise ValueError(f"PX4 mode numbers must be 0..255, got main={main}, sub={sub}")
    return (main << MAIN_MODE_SHIFT) | (sub << SUB_MODE_SHIFT)


def decode_custom_mode(custom_mode: int) -> Px4Mode:
    """HEARTBEAT.custom_mode -> the PX4 mode (bits 0-15 are ignored, as PX4 leaves them 0)."""
    return Px4Mode(
        main=(custom_mode >> MAIN_MODE_SHIFT) & 0xFF, sub=(custom_mode >> SUB_MODE_SHIFT) & 0xFF
    )


def mode_from_name(name: str) -> Px4Mode:
    """PX4's display name ("OFFBOARD", "AUTO.LAND", "POSCTL", "POSCTL.ORBIT") -> the mode."""
    for mode in ALL_MODES:
        if mode.name == name.upper():
            return mode
    allowed = ", ".join(m.name for m in ALL_MODES)
    raise ValueError(f"unknown PX4 mode {name!r}: allowed {allowed}")


def _all_modes() -> tuple[Px4Mode, ...]:
    modes: list[Px4Mode] = []
    for main in Px4MainMode:
        if main is Px4MainMode.AUTO:
            modes.extend(Px4Mode(main, sub) for sub in Px4AutoSubMode)
        elif main is Px4MainMode.POSCTL:
            modes.extend(Px4Mode(main, sub) for sub in Px4PosctlSubMode)
        else:
            modes.append(Px4Mode(main, 0))
    return tuple(modes)


ALL_MODES: tuple[Px4Mode, ...] = _all_modes()
"""Every named PX4 mode, main modes with their sub modes."""

OFFBOARD = Px4Mode(Px4MainMode.OFFBOARD)
"""OFFBOARD; custom_mode = 6 << 16."""
AUTO_LAND = Px4Mode(Px4MainMode.AUTO, Px4AutoSubMode.LAND)
"""AUTO.LAND."""
AUTO_LOITER = Px4Mode(Px4MainMode.AUTO, Px4AutoSubMode.LOITER)
"""AUTO.LOITER (PX4's "Hold")."""
AUTO_TAKEOFF = Px4Mode(Px4MainMode.AUTO, Px4AutoSubMode.TAKEOFF)
"""AUTO.TAKEOFF."""
AUTO_RTL = Px4Mode(Px4MainMode.AUTO, Px4AutoSubMode.RTL)
"""AUTO.RTL."""
TERMINATION = Px4Mode(Px4MainMode.TERMINATION)
"""TERMINATION (motors cut)."""
POSCTL = Px4Mode(Px4MainMode.POSCTL, Px4PosctlSubMode.POSCTL)
"""POSCTL."""


PILOT_MAIN_MODES = frozenset(
    {
        Px4MainMode.MANUAL,
        Px4MainMode.STABILIZED,
        Px4MainMode.ACRO,
        Px4MainMode.ALTCTL,
        Px4MainMode.POSCTL,
    }
)
"""Main modes a pilot flies with sticks (PX4 ``px4_custom_mode.h``; an RC mode switch selects
them): a ground station that lost OFFBOARD to one of these must leave the vehicle alone."""


def is_pilot_mode(name: str) -> bool:
    """Whether PX4's display name (``Px4Mode.name``) is a pilot's mode (plain, no sub mode such as
    POSCTL.ORBIT, which a GCS commands)."""
    return name in {m.name for m in PILOT_MAIN_MODES}
