"""A fleet's 3D scene (world ENU, z up): every vehicle under its own node, in its own colour.

Vehicle ``quad2``'s nodes: ``/quad2`` (its root), ``/quad2/vehicle`` (pose, with the label
``/quad2/vehicle/label`` riding along), ``/quad2/trail``, ``/quad2/reference`` (the reference
point now), ``/quad2/nominal`` (the predicted plan), ``/quad2/tube`` (red while outside) and
``/quad2/mission/reference`` (its trial's path). The geofence and fan are the formation's,
shared, at ``/mission/...`` as in the single vehicle's scene.

Used by the dashboard's push thread only.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
import viser

from groundstation.core.live_view import LiveSnapshot, MissionView
from groundstation.edges.dashboard.fleet_status import PALETTE
from groundstation.edges.dashboard.scene import (
    VehicleColours,
    VehicleNodes,
    mission_nodes,
    setup_world,
)

REFERENCE_RADIUS_M = 0.03
"""Radius of the ball marking a vehicle's reference point now, m."""
LABEL_HEIGHT_M = 0.18
"""Height of a vehicle's label above its body origin, m."""


def _lighter(rgb: tuple[int, int, int], f: float = 0.45) -> tuple[int, int, int]:
    """``rgb`` mixed towards white by ``f`` (a vehicle's path, under its plan)."""
    r, g, b = (round(c + (255 - c) * f) for c in rgb)
    return (r, g, b)


def vehicle_colour(index: int) -> tuple[int, int, int]:
    """Vehicle ``index``'s colour (formation order)."""
    return PALETTE[index % len(PALETTE)]


class _Vehicle:
    """One vehicle's nodes."""

    def __init__(
        self, server: viser.ViserServer, name: str, rgb: tuple[int, int, int], trail_points: int
    ) -> None:
        scene = server.scene
        self.root = scene.add_frame(f"/{name}", show_axes=False)
        colours = VehicleColours(
            frame=rgb,
            trail=(float(rgb[0]), float(rgb[1]), float(rgb[2])),
            nominal=rgb,
            tube=rgb,
        )
        self.nodes = VehicleNodes(server, trail_points, prefix=f"/{name}", colours=colours)
        self.label = scene.add_label(
            f"/{name}/vehicle/label",
            name,
            position=(0.0, 0.0, LABEL_HEIGHT_M),
            anchor="bottom-center",
        )
        self.reference = scene.add_icosphere(
            f"/{name}/reference",
            radius=REFERENCE_RADIUS_M,
            color=rgb,
            subdivisions=2,
            cast_shadow=False,
            receive_shadow=False,
            visible=False,
        )
        self.rgb = rgb

    def push(self, s: LiveSnapshot, trail_m: np.ndarray) -> None:
        self.nodes.push(s, trail_m)
        if s.reference_p_world_m is None:
            self.reference.visible = False
        else:
            self.reference.position = s.reference_p_world_m
            self.reference.visible = True


class FleetSceneView:
    """Owns the scene nodes of a fleet's viser server."""

    def __init__(
        self, server: viser.ViserServer, vehicles: Sequence[str], trail_points: int
    ) -> None:
        self._server = server
        setup_world(server.scene)
        self._vehicles = {
            name: _Vehicle(server, name, vehicle_colour(i), trail_points)
            for i, name in enumerate(vehicles)
        }
        self._mission_nodes: list[viser.SceneNodeHandle] = []

    def set_missions(self, views: Mapping[str, MissionView]) -> None:
        """Draw each vehicle's trial path, and the formation's geofence and fan once (from the
        first vehicle's view: the formation's vehicles share them)."""
        for node in self._mission_nodes:
            node.remove()
        nodes: list[viser.SceneNodeHandle] = []
        shared = True
        for name, vehicle in self._vehicles.items():
            view = views.get(name)
            if view is None:
                continue
            nodes += mission_nodes(
                self._server.scene,
                view,
                reference_name=f"/{name}/mission/reference",
                reference_rgb=_lighter(vehicle.rgb),
                shared=shared,
            )
            shared = False
        self._mission_nodes = nodes

    def push(self, name: str, s: LiveSnapshot, trail_m: np.ndarray) -> None:
        """Move vehicle ``name``'s nodes to its snapshot ``s``."""
        self._vehicles[name].push(s, trail_m)
