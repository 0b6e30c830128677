"""Finding and loading the calibration directory (vehicle.toml, controllers.toml, ...).

``--calibration DIR`` names it; without it, ``./calibration`` is used if it exists, else the
embedded defaults (the paper's vehicle and the default controller configs).
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

from groundstation.config.calibration_loader import load_vehicle
from groundstation.config.controller_config import load_disturbance
from groundstation.config.controllers_loader import load_controllers
from groundstation.core.controllers.suite import ControllersConfig
from groundstation.core.params import PAPER_VEHICLE, VehicleParams
from groundstation.errors import CalibrationError


@dataclass(frozen=True)
class Calibration:
    """What a run needs from calibration/."""

    directory: Path | None
    """Where it was read from (None = embedded defaults)."""
    params: VehicleParams
    """Vehicle."""
    controllers: ControllersConfig
    """Controller configurations."""


def resolve_calibration_dir(arg: str | None) -> Path | None:
    """The directory to read, or None for the embedded defaults."""
    if arg is not None:
        p = Path(arg)
        if not p.is_dir():
            raise CalibrationError(f"--calibration {arg}: not a directory")
        return p
    default = Path("calibration")
    return default if default.is_dir() else None


def load_calibration(arg: str | None) -> Calibration:
    """Load vehicle.toml and controllers.toml (each optional in the directory)."""
    d = resolve_calibration_dir(arg)
    if d is None:
        return Calibration(directory=None, params=PAPER_VEHICLE, controllers=ControllersConfig())
    vehicle_path = d / "vehicle.toml"
    params = load_vehicle(vehicle_path)[0] if vehicle_path.exists() else PAPER_VEHICLE
    ctrl_path = d / "controllers.toml"
    controllers = load_controllers(ctrl_path) if ctrl_path.exists() else ControllersConfig()
    dist_path = d / "disturbance.toml"
    if dist_path.exists():
        controllers = replace(controllers, disturbance=load_disturbance(dist_path))
    return Calibration(directory=d, params=params, controllers=controllers)
