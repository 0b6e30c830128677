"""Foxglove views of a control tick, as JSON messages of Foxglove's well-known schemas.

Pure builders (no I/O): the body frame in the world (``/tf``, ``foxglove.FrameTransforms``),
the tube box and nominal path (``/scene``, ``foxglove.SceneUpdate``), the whole reference path
and geofence (``/scene/reference``) and the tracking error (``/control/error``). Every
position is in the ``world`` frame (ENU, z up); quaternions come in as (w, x, y, z) and go out
in Foxglove's {x, y, z, w}. ``analysis/foxglove.py`` checks these messages against Foxglove's
published schema definitions.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
import numpy.typing as npt

from groundstation.core.log_time import stamp
from groundstation.core.missions import Mission, Reference

WORLD_FRAME = "world"
"""The frame every position is expressed in (ENU, z up)."""

LINE_STRIP = 0
LINE_LIST = 2


def _vec(v: Sequence[float] | npt.NDArray[np.float64]) -> dict[str, float]:
    return {"x": float(v[0]), "y": float(v[1]), "z": float(v[2])}


def _quat_xyzw(q_wxyz: Sequence[float] | npt.NDArray[np.float64]) -> dict[str, float]:
    return {
        "x": float(q_wxyz[1]),
        "y": float(q_wxyz[2]),
        "z": float(q_wxyz[3]),
        "w": float(q_wxyz[0]),
    }


_IDENTITY_POSE = {
    "position": {"x": 0.0, "y": 0.0, "z": 0.0},
    "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0},
}


def _duration(t_s: float) -> dict[str, int]:
    return stamp(t_s)


def frame_transforms(
    t_s: float,
    p_world_m: Sequence[float] | npt.NDArray[np.float64],
    q_world_body: Sequence[float] | npt.NDArray[np.float64],
    child_frame_id: str,
    parent_frame_id: str = WORLD_FRAME,
) -> dict[str, Any]:
    """``/tf``: the body frame in the world (q in (w, x, y, z), body FLU -> world ENU)."""
    return {
        "transforms": [
            {
                "timestamp": stamp(t_s),
                "parent_frame_id": parent_frame_id,
                "child_frame_id": child_frame_id,
                "translation": _vec(p_world_m),
                "rotation": _quat_xyzw(q_world_body),
            }
        ],
        "t_s": t_s,
    }


def _color(r: float, g: float, b: float, a: float) -> dict[str, float]:
    return {"r": r, "g": g, "b": b, "a": a}


def _entity(
    t_s: float,
    entity_id: str,
    lifetime_s: float,
    *,
    cubes: list[Any] | None = None,
    lines: list[Any] | None = None,
) -> dict[str, Any]:
    return {
        "timestamp": stamp(t_s),
        "frame_id": WORLD_FRAME,
        "id": entity_id,
        "lifetime": _duration(lifetime_s),
        "frame_locked": False,
        "metadata": [],
        "arrows": [],
        "cubes": cubes or [],
        "spheres": [],
        "cylinders": [],
        "lines": lines or [],
        "triangles": [],
        "texts": [],
        "models": [],
    }


def line_primitive(
    points_world_m: npt.ArrayLike,
    color: tuple[float, float, float, float],
    thickness: float = 0.01,
    line_type: int = LINE_STRIP,
) -> dict[str, Any]:
    """A ``foxglove.LinePrimitive`` through world points (N, 3); thickness in m."""
    pts = np.asarray(points_world_m, dtype=float).reshape(-1, 3)
    return {
        "type": line_type,
        "pose": _IDENTITY_POSE,
        "thickness": thickness,
        "scale_invariant": False,
        "points": [_vec(p) for p in pts],
        "color": _color(*color),
        "colors": [],
        "indices": [],
    }


def box_primitive(
    center_world_m: npt.ArrayLike,
    halfwidth_m: npt.ArrayLike,
    color: tuple[float, float, float, float],
) -> dict[str, Any]:
    """A ``foxglove.CubePrimitive``: the axis-aligned box center ± halfwidth (world, m)."""
    c = np.asarray(center_world_m, dtype=float).reshape(3)
    h = np.asarray(halfwidth_m, dtype=float).reshape(3)
    return {
        "pose": {"position": _vec(c), "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}},
        "size": _vec(2.0 * h),
        "color": _color(*color),
    }


TUBE_COLOR = (0.2, 0.6, 1.0, 0.25)
NOMINAL_COLOR = (0.2, 0.6, 1.0, 1.0)
REFERENCE_COLOR = (0.1, 0.1, 0.1, 1.0)
FENCE_COLOR = (1.0, 0.3, 0.2, 0.6)


def control_scene(
    t_s: float,
    *,
    nominal_p_world_m: npt.ArrayLike | None = None,
    tube_center_world_m: npt.ArrayLike | None = None,
    tube_halfwidth_m: npt.ArrayLike | None = None,
    lifetime_s: float = 0.5,
) -> dict[str, Any]:
    """``/scene`` on a control tick: the tube box and the nominal path (what the tick has)."""
    entities = []
    if tube_center_world_m is not None and tube_halfwidth_m is not None:
        entities.append(
            _entity(
                t_s,
                "tube",
                lifetime_s,
                cubes=[box_primitive(tube_center_world_m, tube_halfwidth_m, TUBE_COLOR)],
            )
        )
    if nominal_p_world_m is not None and np.asarray(nominal_p_world_m).size >= 6:
        entities.append(
            _entity(
                t_s,
                "nominal",
                lifetime_s,
                lines=[line_primitive(nominal_p_world_m, NOMINAL_COLOR, 0.01)],
            )
        )
    return {"deletions": [], "entities": entities, "t_s": t_s}


def _fence_lines(lo: Sequence[float], hi: Sequence[float]) -> npt.NDArray[np.float64]:
    c = np.array(
        [[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])]
    )
    pairs = [(i, j) for i in range(8) for j in range(i + 1, 8) if bin(i ^ j).count("1") == 1]
    return np.array([c[k] for pair in pairs for k in pair])


def reference_scene(t_s: float, mission: Mission, samples: int = 400) -> dict[str, Any]:
    """``/scene/reference``: the whole reference path and the geofence (entities kept forever)."""
    path = (
        Reference(mission).preview(0.0, mission.duration_s / (samples - 1), samples - 1).p_world_m
    )
    g = mission.geofence
    return {
        "deletions": [],
        "entities": [
            _entity(t_s, "reference", 0.0, lines=[line_primitive(path, REFERENCE_COLOR, 0.008)]),
            _entity(
                t_s,
                "geofence",
                0.0,
                lines=[
                    line_primitive(_fence_lines(g.min_m, g.max_m), FENCE_COLOR, 0.005, LINE_LIST)
                ],
            ),
        ],
        "t_s": t_s,
    }


def tracking_error(
    t_s: float, mission_t_s: float, p_world_m: npt.ArrayLike, p_ref_world_m: npt.ArrayLike
) -> dict[str, Any]:
    """``/control/error``: e = p - p_ref (world ENU, m) and |e|, for a plot panel."""
    # Plain floats: on a control tick numpy's per-call overhead on two 3-vectors costs more
    # than the arithmetic. hypot neither underflows nor overflows.
    px, py, pz = np.asarray(p_world_m, dtype=float).reshape(3).tolist()
    rx, ry, rz = np.asarray(p_ref_world_m, dtype=float).reshape(3).tolist()
    ex, ey, ez = px - rx, py - ry, pz - rz
    return {
        "t_s": t_s,
        "mission_t_s": mission_t_s,
        "e_world_m": [ex, ey, ez],
        "e_norm_m": math.hypot(ex, ey, ez),
    }
