"""Typed, validated reading of TOML tables with one-line errors naming file, field and value.

Usage::

    t = load_table(path, MissionError)
    radius_m = t.number("radius_m", positive=True)
    t.done()   # unknown keys are errors, so typos never pass silently

Every accessor raises ``error_cls`` with ``"<file>: <field> = <value>: <what is allowed>"``, always
on one line (control characters in keys and values are escaped; long values are shortened), and
whatever the text: integers beyond float range, nesting too deep for the parser and numbers too
long to convert are refused the same way, never raised as OverflowError or RecursionError.
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from groundstation.core.limits import Bound
from groundstation.errors import ConfigError

_MISSING: Any = object()
REQUIRED: Any = _MISSING
"""The ``default`` that makes a key required (the accessors' own default)."""
_SHOW_MAX = 80
"""Longest shown value in a message, characters."""


def one_line(text: str) -> str:
    """``text`` with every non-printable character (newlines, tabs, line separators) escaped."""
    if text.isprintable():
        return text
    return "".join(
        c if c.isprintable() else c.encode("unicode_escape").decode("ascii") for c in text
    )


def show(value: Any) -> str:
    """A short, one-line repr of a value for messages (safe for huge ints and deep nesting)."""
    try:
        text = repr(value)
    except (ValueError, RecursionError):
        # int -> str is capped (sys.set_int_max_str_digits); deep lists exceed the stack.
        if isinstance(value, int):
            return f"<integer of about {int(value.bit_length() * 0.30103)} digits>"
        return f"<{type(value).__name__} too large or too deeply nested to show>"
    text = one_line(text)
    return text if len(text) <= _SHOW_MAX else text[: _SHOW_MAX - 5] + " ...>"


def _as_float(v: Any) -> float | None:
    """A TOML int or float as a float; None if it is not a number or not representable."""
    if isinstance(v, bool) or not isinstance(v, int | float):
        return None
    try:
        # + 0.0 turns -0.0 into 0.0: a zero's sign means nothing in a file, and would reach
        # code that tests the sign bit (numpy's uniform(0, -0.0) raises).
        return float(v) + 0.0
    except OverflowError:
        return math.inf if v > 0 else -math.inf


def load_table(path: str | Path, error_cls: type[ConfigError] = ConfigError) -> Table:
    """Read a TOML file into a :class:`Table`; unreadable or malformed files raise ``error_cls``."""
    return parse_table(read_text(path, error_cls), str(path), error_cls)


def read_text(path: str | Path, error_cls: type[ConfigError] = ConfigError) -> str:
    """A config file's text (UTF-8); an unreadable file raises ``error_cls`` with one line."""
    p = Path(path)
    try:
        return p.read_text(encoding="utf-8")
    except OSError as exc:
        raise error_cls(one_line(f"{p}: cannot read file ({exc.strerror or exc})")) from None
    except UnicodeDecodeError as exc:
        raise error_cls(
            one_line(
                f"{p}: byte {exc.start} = {exc.object[exc.start : exc.start + 1]!r}: not UTF-8 "
                "text (TOML files must be UTF-8)"
            )
        ) from None


def parse_table(text: str, source: str, error_cls: type[ConfigError] = ConfigError) -> Table:
    """Parse TOML text; ``source`` names it in errors."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise error_cls(one_line(f"{source}: not valid TOML ({exc})")) from None
    except RecursionError:
        raise error_cls(
            one_line(f"{source}: not valid TOML (arrays or tables nested too deeply to read)")
        ) from None
    except ValueError as exc:
        # tomllib lets int()'s own limit through (integers of more than 4300 digits).
        raise error_cls(one_line(f"{source}: not valid TOML ({exc})")) from None
    return Table(data, source, "", error_cls)


class Table:
    """One TOML table being read; remembers which keys were used so ``done()`` can flag typos."""

    def __init__(
        self, data: dict[str, Any], source: str, prefix: str, error_cls: type[ConfigError]
    ):
        self._data = data
        self._source = source
        self._prefix = prefix
        self._error_cls = error_cls
        self._used: set[str] = set()

    @property
    def source(self) -> str:
        """The file (or text source) this table came from."""
        return self._source

    def field_name(self, key: str) -> str:
        """Dotted name of ``key`` in this table, for messages."""
        return f"{self._prefix}{key}"

    def error(self, key: str, value: Any, allowed: str) -> ConfigError:
        """The error for a bad value of ``key`` (one line whatever the key and value hold)."""
        return self.fail(f"{self.field_name(key)} = {show(value)}: {allowed}")

    def fail(self, message: str) -> ConfigError:
        """An error ``"<file>: <message>"`` of this table's class, on one line."""
        return self._error_cls(one_line(f"{self._source}: {message}"))

    def has(self, key: str) -> bool:
        """Whether ``key`` is present."""
        return key in self._data

    def keys(self) -> list[str]:
        """Keys present in the table."""
        return list(self._data)

    def raw(self, key: str) -> Any:
        """The value of ``key`` as parsed, unchecked (for a table merged into another file's)."""
        return self._get(key, _MISSING)

    def _get(self, key: str, default: Any) -> Any:
        self._used.add(key)
        if key in self._data:
            return self._data[key]
        if default is _MISSING:
            raise self.fail(f"{self.field_name(key)} is missing: required")
        return default

    def number(
        self,
        key: str,
        default: Any = _MISSING,
        *,
        positive: bool = False,
        nonnegative: bool = False,
        min_value: float | None = None,
        max_value: float | None = None,
        bound: Bound | None = None,
    ) -> float:
        """A finite real number (TOML int or float), within ``bound`` if one is given."""
        v = self._get(key, default)
        f = _as_float(v)
        if f is None:
            raise self.error(key, v, "must be a number")
        if not math.isfinite(f):
            raise self.error(key, v, "must be finite (and within float range)")
        if positive and f <= 0.0:
            raise self.error(key, v, "must be > 0")
        if nonnegative and f < 0.0:
            raise self.error(key, v, "must be >= 0")
        if min_value is not None and f < min_value:
            raise self.error(key, v, f"must be >= {min_value}")
        if max_value is not None and f > max_value:
            raise self.error(key, v, f"must be <= {max_value}")
        if bound is not None and not bound.contains(f):
            raise self.error(key, v, bound.allowed)
        return f

    def integer(
        self,
        key: str,
        default: Any = _MISSING,
        *,
        min_value: int | None = None,
        max_value: int | None = None,
    ) -> int:
        """An integer."""
        v = self._get(key, default)
        if isinstance(v, bool) or not isinstance(v, int):
            raise self.error(key, v, "must be an integer")
        if min_value is not None and v < min_value:
            raise self.error(key, v, f"must be >= {min_value}")
        if max_value is not None and v > max_value:
            raise self.error(key, v, f"must be <= {max_value}")
        return v

    def boolean(self, key: str, default: Any = _MISSING) -> bool:
        """true or false."""
        v = self._get(key, default)
        if not isinstance(v, bool):
            raise self.error(key, v, "must be true or false")
        return v

    def string(
        self, key: str, default: Any = _MISSING, *, choices: Sequence[str] | None = None
    ) -> str:
        """A string, optionally one of ``choices``."""
        v = self._get(key, default)
        if not isinstance(v, str):
            raise self.error(key, v, "must be a string")
        if choices is not None and v not in choices:
            raise self.error(key, v, f"must be one of {', '.join(choices)}")
        return v

    def vector(
        self, key: str, length: int, default: Any = _MISSING, *, bound: Bound | None = None
    ) -> tuple[float, ...]:
        """A list of ``length`` finite numbers, each within ``bound`` if one is given."""
        v = self._get(key, default)
        out = [_as_float(c) for c in v] if isinstance(v, list | tuple) else None
        if out is None or len(out) != length or any(c is None for c in out):
            raise self.error(key, v, f"must be a list of {length} numbers")
        floats = tuple(c for c in out if c is not None)
        if not all(math.isfinite(c) for c in floats):
            raise self.error(key, v, "must be finite (and within float range)")
        if bound is not None and not all(bound.contains(c) for c in floats):
            raise self.error(key, v, f"every component {bound.allowed}")
        return floats

    def vec3(
        self, key: str, default: Any = _MISSING, *, bound: Bound | None = None
    ) -> tuple[float, float, float]:
        """A list of 3 finite numbers, each within ``bound`` if one is given."""
        x, y, z = self.vector(key, 3, default, bound=bound)
        return (x, y, z)

    def table(self, key: str, default: Any = _MISSING) -> Table:
        """A sub-table (``[key]``)."""
        v = self._get(key, default)
        if not isinstance(v, dict):
            raise self.error(key, v, "must be a table")
        return Table(v, self._source, f"{self.field_name(key)}.", self._error_cls)

    def optional_table(self, key: str) -> Table | None:
        """A sub-table if present, else None."""
        if key not in self._data:
            self._used.add(key)
            return None
        return self.table(key)

    def tables(self, key: str, default: Any = _MISSING) -> list[Table]:
        """An array of tables (``[[key]]``)."""
        v = self._get(key, default)
        if not isinstance(v, list) or not all(isinstance(e, dict) for e in v):
            raise self.error(key, v, "must be an array of tables")
        return [
            Table(e, self._source, f"{self.field_name(key)}[{i}].", self._error_cls)
            for i, e in enumerate(v)
        ]

    def done(self) -> None:
        """Raise for any key no accessor read (unknown keys are typos until proven otherwise)."""
        unknown = [k for k in self._data if k not in self._used]
        if unknown:
            k = unknown[0]
            allowed = ", ".join(sorted(self._used)) or "none"
            raise self.fail(
                f"{self.field_name(k)} = {show(self._data[k])}: unknown key "
                f"(allowed here: {allowed})"
            )
