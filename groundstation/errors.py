"""Domain errors. Each is also the built-in a caller would expect, so generic handlers still work.

The CLI turns a ``GroundstationError`` into one line on stderr and a non-zero exit; messages name
the file, the field, the value and what is allowed.
"""

from __future__ import annotations


class GroundstationError(Exception):
    """Base of every error this package raises on purpose."""


class ConfigError(GroundstationError, ValueError):
    """A mission, calibration or controller file is invalid (names file, field, value, allowed)."""


class MissionError(ConfigError):
    """A mission file is invalid."""


class CalibrationError(ConfigError):
    """A calibration file is invalid."""


class ControllerConfigError(ConfigError):
    """A controller configuration is invalid (Q not PSD, Nc > Np, empty tightened sets, ...)."""


class LogError(GroundstationError, ValueError):
    """An MCAP log cannot be read or lacks what is asked of it."""


class UsageError(GroundstationError, ValueError):
    """A command-line request that cannot be honoured (unknown controller, bad option value)."""


class BenchError(GroundstationError, RuntimeError):
    """A benchmark flight could not be flown or measured (names the flight and why)."""
