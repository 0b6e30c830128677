"""Finding and loading the calibration directory (vehicle.toml, controllers.toml, ...) and the
airframe flown in it.

``--calibration DIR`` names it; without it, ``./calibration`` is used if it exists, else the
embedded defaults (the paper's vehicle and the default controller configs).

**Airframes.** A directory's ``vehicle.toml`` is its default airframe (as shipped: the paper's
quadrotor); ``DIR/airframes/<name>.toml`` are others (a vehicle file each, e.g. ``sih``: PX4
SIH's quadrotor). ``--airframe NAME`` (``cli/calibration_options.py``) selects one: it resolves
to the argument ``DIR/airframes/NAME.toml``, which every command passes where it passed the
directory, so :func:`load_calibration` alone decides what is flown. Everything else in the
directory (controllers.toml, disturbance.toml, mocap.toml) is shared by its airframes; an
airframe file may carry its own ``[px4_attitude]`` / ``[cfo_mcc]`` keys, which replace
controllers.toml's for that airframe only.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from groundstation.config.calibration_loader import load_airframe
from groundstation.config.controller_config import load_disturbance
from groundstation.config.controllers_loader import load_controllers, parse_controllers
from groundstation.core.controllers.suite import ControllersConfig
from groundstation.core.params import DEFAULT_AIRFRAME, PAPER_VEHICLE, VehicleParams
from groundstation.errors import CalibrationError

AIRFRAMES_SUBDIR = "airframes"
"""Where a calibration directory keeps its other airframes' vehicle files."""

PAPER_CFO_MCC_TORQUE_LIMIT_NM = (0.1, 0.1, 0.03)
"""The paper's vehicle's CFO-MCC clamp, N m (below its motors' 0.15 N m on roll and pitch: lab
estimate); the embedded defaults carry it as calibration/vehicle.toml's ``[cfo_mcc]`` does."""

_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]*")


@dataclass(frozen=True)
class Calibration:
    """What a run needs from calibration/."""

    directory: Path | None
    """Where it was read from (None = embedded defaults)."""
    params: VehicleParams
    """Vehicle (of the selected airframe; ``params.airframe`` names it)."""
    controllers: ControllersConfig
    """Controller configurations (with the airframe's own attitude-loop keys)."""
    vehicle_path: Path | None = None
    """The vehicle file read (None = the embedded paper vehicle)."""

    @property
    def airframe(self) -> str:
        """``default`` (the directory's vehicle.toml) or the name of airframes/<name>.toml."""
        return self.params.airframe

    @property
    def argument(self) -> str | None:
        """The ``--calibration`` value that loads this calibration again (for subprocesses)."""
        if self.airframe != DEFAULT_AIRFRAME and self.vehicle_path is not None:
            return str(self.vehicle_path)
        return None if self.directory is None else str(self.directory)


def _airframe_file(arg: str) -> Path | None:
    """``arg`` as an airframe file DIR/airframes/NAME.toml, or None if it is not one."""
    p = Path(arg)
    if p.suffix == ".toml" and p.parent.name == AIRFRAMES_SUBDIR:
        if not p.is_file():
            raise CalibrationError(f"--calibration {arg}: no such airframe file")
        return p
    return None


def resolve_calibration_dir(arg: str | None) -> Path | None:
    """The directory to read, or None for the embedded defaults.

    ``arg`` is a directory, or an airframe file DIR/airframes/NAME.toml (what ``--airframe NAME``
    resolves to), whose directory is DIR.
    """
    if arg is not None:
        airframe = _airframe_file(arg)
        if airframe is not None:
            return airframe.parent.parent
        p = Path(arg)
        if not p.is_dir():
            raise CalibrationError(f"--calibration {arg}: not a directory")
        return p
    default = Path("calibration")
    return default if default.is_dir() else None


def vehicle_file(arg: str | None, directory: Path) -> Path:
    """The vehicle file ``arg`` selects in ``directory`` (its resolved directory): the airframe
    file it names, else ``directory/vehicle.toml`` (either may be absent)."""
    airframe_file = _airframe_file(arg) if arg is not None else None
    return airframe_file if airframe_file is not None else directory / "vehicle.toml"


def airframes_in(directory: Path | None) -> list[str]:
    """The airframes a calibration directory offers: ``default`` first, then airframes/*.toml."""
    if directory is None:
        return [DEFAULT_AIRFRAME]
    found = sorted(p.stem for p in (directory / AIRFRAMES_SUBDIR).glob("*.toml"))
    return [DEFAULT_AIRFRAME, *(n for n in found if n != DEFAULT_AIRFRAME)]


def calibration_argument(calibration: str | None, airframe: str | None) -> str | None:
    """``--calibration`` with ``--airframe`` folded in: the directory unchanged for the default
    airframe (or none given), else the airframe's file DIR/airframes/NAME.toml."""
    if airframe is None:
        return calibration
    d = resolve_calibration_dir(calibration)
    if airframe == DEFAULT_AIRFRAME:
        return calibration if d is None or calibration is None else str(d)
    offered = ", ".join(airframes_in(d))
    if not _NAME.fullmatch(airframe):
        raise CalibrationError(f"--airframe {airframe!r}: not a name (airframes: {offered})")
    if d is None:
        raise CalibrationError(
            f"--airframe {airframe}: no calibration directory (./calibration or --calibration "
            f"DIR) to find {AIRFRAMES_SUBDIR}/{airframe}.toml in"
        )
    path = d / AIRFRAMES_SUBDIR / f"{airframe}.toml"
    if not path.is_file():
        raise CalibrationError(f"--airframe {airframe}: no {path} (airframes here: {offered})")
    return str(path)


def _paper_clamp(controllers: ControllersConfig) -> ControllersConfig:
    """The embedded paper airframe's CFO-MCC clamp, unless controllers.toml sets one."""
    if controllers.cfo_mcc.torque_limit_nm is not None:
        return controllers
    cfo = replace(controllers.cfo_mcc, torque_limit_nm=PAPER_CFO_MCC_TORQUE_LIMIT_NM)
    return replace(controllers, cfo_mcc=cfo)


def load_calibration(arg: str | None) -> Calibration:
    """Load the airframe's vehicle file and controllers.toml (each optional in the directory)
    and disturbance.toml; ``arg`` as for :func:`resolve_calibration_dir`."""
    d = resolve_calibration_dir(arg)
    if d is None:
        return Calibration(None, PAPER_VEHICLE, _paper_clamp(ControllersConfig()))
    vehicle_path = vehicle_file(arg, d)
    ctrl_path = d / "controllers.toml"
    if not vehicle_path.exists():
        params: VehicleParams = PAPER_VEHICLE
        read: Path | None = None
        loops: dict[str, dict[str, Any]] = {}
    else:
        name = DEFAULT_AIRFRAME if vehicle_path == d / "vehicle.toml" else vehicle_path.stem
        airframe = load_airframe(vehicle_path, name)
        params, read, loops = airframe.params, vehicle_path, airframe.loop_tables
    if ctrl_path.exists():
        controllers = load_controllers(ctrl_path, loops, str(vehicle_path))
    elif loops:
        controllers = parse_controllers("", f"{ctrl_path} (absent)", loops, str(vehicle_path))
    else:
        controllers = ControllersConfig()
    if read is None:
        controllers = _paper_clamp(controllers)
    dist_path = d / "disturbance.toml"
    if dist_path.exists():
        controllers = replace(controllers, disturbance=load_disturbance(dist_path))
    return Calibration(directory=d, params=params, controllers=controllers, vehicle_path=read)
