"""The mock PX4's parameter table: PX4's names, types and defaults (``px4_config.py``), served as
PX4's ``src/modules/mavlink/mavlink_parameters.cpp`` does (by name or index, byte-wise ints)."""

from __future__ import annotations

from dataclasses import dataclass

from groundstation.edges.mavlink.vehicle_messages import (
    ParamRequestReadIn,
    ParamSetIn,
    ParamValueOut,
)
from groundstation.edges.mavlink.wire import ParamType, unpack_param_value
from groundstation.mock.px4_config import ParamDef


@dataclass
class _Param:
    name: str
    value: float | int
    param_type: ParamType


class ParamTable:
    """Values by name, in PX4's order (the index PARAM_VALUE reports)."""

    def __init__(self, defs: tuple[ParamDef, ...]) -> None:
        self._params = {p.name: _Param(p.name, p.default, p.param_type) for p in defs}
        self._names = [p.name for p in defs]

    def __getitem__(self, name: str) -> float | int:
        return self._params[name].value

    def set(self, name: str, value: float | int) -> None:
        """Set a value (as from the PX4 shell); KeyError if unknown."""
        entry = self._params[name]
        entry.value = int(value) if entry.param_type is ParamType.INT32 else float(value)

    def message(self, name: str) -> ParamValueOut:
        """PARAM_VALUE of one parameter."""
        p = self._params[name]
        return ParamValueOut(
            p.name, p.value, p.param_type, len(self._names), self._names.index(name)
        )

    def all_messages(self) -> list[ParamValueOut]:
        """PARAM_VALUE of every parameter, in order (the answer to PARAM_REQUEST_LIST)."""
        return [self.message(name) for name in self._names]

    def read(self, msg: ParamRequestReadIn) -> ParamValueOut | None:
        """The answer to PARAM_REQUEST_READ (by index if >= 0, else by name), None if unknown."""
        if msg.param_index >= 0:
            if msg.param_index < len(self._names):
                return self.message(self._names[msg.param_index])
            return None
        return self.message(msg.param_id) if msg.param_id in self._params else None

    def write(self, msg: ParamSetIn) -> tuple[ParamValueOut, bool] | None:
        """Apply PARAM_SET; (the new PARAM_VALUE, whether the declared type matched), or None
        for an unknown name. PX4 copies the 4 bytes into the parameter whatever type the sender
        declared."""
        entry = self._params.get(msg.param_id)
        if entry is None:
            return None
        entry.value = unpack_param_value(msg.raw, entry.param_type)
        return self.message(entry.name), msg.param_type == entry.param_type
