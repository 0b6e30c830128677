"""The metadata every log records: mission, calibration, controller config, seed, versions, git
commit and the frame conventions."""

from __future__ import annotations

import dataclasses
import json
import platform
import subprocess
from pathlib import Path
from typing import Any

from groundstation import __version__
from groundstation.core.missions import Mission
from groundstation.core.params import VehicleParams
from groundstation.edges.mcap_log import LOG_FORMAT_VERSION

FRAMES = (
    "world ENU (x east, y north, z up), body FLU; quaternions (w, x, y, z), q_world_body maps "
    "body vectors to world; SI units; t_s = driver clock in s, mission_t_s = time since trial start"
)


def git_commit() -> str:
    """The commit of the source tree this package runs from, or 'unknown'."""
    here = Path(__file__).resolve().parent
    try:
        out = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=here, capture_output=True, text=True, timeout=5
        )
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return out.stdout.strip() if out.returncode == 0 and out.stdout.strip() else "unknown"


def jsonable(o: Any) -> Any:
    """``o`` as JSON-ready data: dataclasses as dicts (their long ``text`` fields left out),
    tuples as lists; anything JSON cannot hold as its repr."""
    if dataclasses.is_dataclass(o) and not isinstance(o, type):
        return {
            f.name: jsonable(getattr(o, f.name)) for f in dataclasses.fields(o) if f.name != "text"
        }
    if isinstance(o, tuple | list):
        return [jsonable(v) for v in o]
    if isinstance(o, dict):
        return {str(k): jsonable(v) for k, v in o.items()}
    if isinstance(o, float | int | str | bool) or o is None:
        return o
    return repr(o)


def build_metadata(
    *,
    driver: str,
    mission: Mission,
    params: VehicleParams,
    controller: str,
    controller_config: Any,
    controllers_text: str,
    seed: int | None,
    attitude: str,
    extra: dict[str, str] | None = None,
) -> dict[str, dict[str, str]]:
    """Metadata records by name (MCAP metadata values are strings)."""
    run = {
        "driver": driver,
        "seed": "" if seed is None else str(seed),
        "groundstation_version": __version__,
        "git_commit": git_commit(),
        "python": platform.python_version(),
        "log_format_version": LOG_FORMAT_VERSION,
        "frames": FRAMES,
        "attitude_loop": attitude,
    }
    run.update(extra or {})
    return {
        "run": run,
        "mission": {
            "name": mission.name,
            "kind": mission.kind,
            "source": mission.source,
            "duration_s": repr(mission.duration_s),
            "rate_hz": repr(mission.rate_hz),
            "text": mission.text,
        },
        "calibration": {"vehicle": json.dumps(jsonable(params))},
        "controller": {
            "name": controller,
            "config": json.dumps(jsonable(controller_config)),
            "file_text": controllers_text,
        },
    }
