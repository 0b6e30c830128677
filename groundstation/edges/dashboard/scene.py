"""The dashboard's 3D scene (world ENU, z up): vehicle, trail, reference, nominal plan, tube,
geofence, fan.

Used by the dashboard's push thread only. viser skips a property assignment whose value did not
change, so a push sends only what moved.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import viser

from groundstation.core.live_view import LiveSnapshot, MissionView, Vec3
from groundstation.edges.dashboard import geometry

BACKGROUND_RGB: Vec3 = (255.0, 255.0, 255.0)
VEHICLE_RGB = (40, 40, 40)
HEADING_RGB = (220, 40, 40)
TRAIL_RGB: Vec3 = (230.0, 90.0, 0.0)
REFERENCE_RGB = (30, 160, 60)
NOMINAL_RGB = (190, 0, 190)
TUBE_RGB = (30, 110, 255)
"""Tube colour while the measured position is inside (the browser test looks for it)."""
TUBE_VIOLATION_RGB = (235, 30, 30)
"""Tube colour while the measured position is outside."""
TUBE_OPACITY = 0.22
GEOFENCE_RGB = (120, 120, 120)
FAN_RGB = (0, 160, 170)


def setup_world(scene: viser.SceneApi) -> None:
    """The scene's fixed part: up direction, lights, floor grid, world axes."""
    scene.set_up_direction("+z")
    # viser's default image-based lighting (an HDRI environment map) and cascaded shadows
    # cost most of each frame and tell an operator nothing: without them a laptop's
    # integrated GPU, or software WebGL (headless CI), keeps up with the update rate.
    # Measured in headless Chromium: GPU-process CPU per 5 s of trial 12 s -> 5 s.
    scene.configure_environment_map(hdri=None)
    scene.configure_default_lights(enabled=True, cast_shadow=False)
    # In place of the environment map: an even ambient light keeps the translucent tube
    # boxes their own colour from every side.
    scene.add_light_ambient("/lights/ambient", intensity=2.2)
    scene.add_grid(
        "/grid",
        width=6.0,
        height=6.0,
        plane="xy",
        cell_size=0.5,
        section_size=1.0,
        shadow_opacity=0.0,
    )
    scene.add_frame("/world_axes", axes_length=0.4, axes_radius=0.012)


@dataclass(frozen=True)
class VehicleColours:
    """The colours of one vehicle's nodes."""

    frame: tuple[int, int, int] = VEHICLE_RGB
    trail: Vec3 = TRAIL_RGB
    nominal: tuple[int, int, int] = NOMINAL_RGB
    tube: tuple[int, int, int] = TUBE_RGB


class VehicleNodes:
    """One vehicle's moving nodes under ``prefix`` ("" for the single vehicle's ``/vehicle``,
    ``/trail``, ``/nominal``, ``/tube``; "/quad2" for a fleet's ``/quad2/vehicle``, ...)."""

    def __init__(
        self,
        server: viser.ViserServer,
        trail_points: int,
        prefix: str = "",
        colours: VehicleColours = VehicleColours(),
    ) -> None:
        self._server = server
        self._prefix = prefix
        self._colours = colours
        scene = server.scene
        self._vehicle = scene.add_frame(f"{prefix}/vehicle", show_axes=False, visible=False)
        scene.add_line_segments(
            f"{prefix}/vehicle/frame",
            geometry.quad_frame_segments(),
            colours.frame,
            thickness=0.012,
        )
        scene.add_line_segments(
            f"{prefix}/vehicle/heading", geometry.heading_segment(), HEADING_RGB, thickness=0.015
        )
        self._trail_points = trail_points
        self._trail = scene.add_line_segments(
            f"{prefix}/trail",
            np.zeros((trail_points - 1, 2, 3)),
            geometry.trail_colors(trail_points - 1, colours.trail, BACKGROUND_RGB),
            thickness=0.015,
            visible=False,
        )
        self._nominal = scene.add_line_segments(
            f"{prefix}/nominal", np.zeros((1, 2, 3)), colours.nominal, thickness=0.02, visible=False
        )
        self._cube_v, self._cube_f = geometry.unit_cube_mesh()
        self._tube: viser.BatchedMeshHandle | None = None
        self._tube_n = 0
        self._tube_violation = False

    def push(self, s: LiveSnapshot, trail_m: np.ndarray) -> None:
        """Move everything that changes to snapshot ``s``; ``trail_m`` is (trail_points, 3)."""
        if s.p_world_m is None:
            self._vehicle.visible = False
        else:
            self._vehicle.position = s.p_world_m
            if s.q_world_body is not None:
                self._vehicle.wxyz = s.q_world_body
            self._vehicle.visible = True
        if trail_m.shape[0] >= 2 and s.p_world_m is not None:
            self._trail.points = geometry.polyline_segments(trail_m).astype(np.float32)
            self._trail.visible = True
        self._push_nominal(s)

    def _push_nominal(self, s: LiveSnapshot) -> None:
        nominal = np.asarray(s.nominal_p_world_m, dtype=np.float64).reshape(-1, 3)
        n = nominal.shape[0]
        if n >= 2:
            self._nominal.points = geometry.polyline_segments(nominal).astype(np.float32)
            self._nominal.visible = True
        else:
            self._nominal.visible = False
        if n == 0 or s.tube_halfwidth_m is None:
            if self._tube is not None:
                self._tube.visible = False
            return
        if self._tube is None or self._tube_n != n:
            self._make_tube(n)
        assert self._tube is not None
        self._tube.batched_positions = nominal.astype(np.float32)
        self._tube.batched_scales = np.tile(
            2.0 * np.asarray(s.tube_halfwidth_m, dtype=np.float32), (n, 1)
        )
        if s.tube_violation != self._tube_violation:
            self._tube.batched_colors = np.array(
                TUBE_VIOLATION_RGB if s.tube_violation else self._colours.tube, dtype=np.uint8
            )
            self._tube_violation = s.tube_violation
        self._tube.visible = True

    def _make_tube(self, n: int) -> None:
        """(Re)create the tube's batched boxes for a horizon of n points (rare: horizon change)."""
        if self._tube is not None:
            self._tube.remove()
        # The box around the nominal state now is the one the measured position is judged
        # against: it is drawn strongest, the boxes further along the horizon fainter.
        opacities = np.linspace(1.0, 0.35, n) if n > 1 else np.ones(1)
        self._tube = self._server.scene.add_batched_meshes_simple(
            f"{self._prefix}/tube",
            self._cube_v,
            self._cube_f,
            batched_wxyzs=np.tile([1.0, 0.0, 0.0, 0.0], (n, 1)),
            batched_positions=np.zeros((n, 3)),
            batched_scales=np.full((n, 3), 1e-3),
            batched_colors=np.array(
                TUBE_VIOLATION_RGB if self._tube_violation else self._colours.tube, dtype=np.uint8
            ),
            batched_opacities=opacities,
            opacity=TUBE_OPACITY,
            side="double",
            cast_shadow=False,
            receive_shadow=False,
            lod="off",
            visible=False,
        )
        self._tube_n = n


class SceneView:
    """Owns the scene nodes of one viser server (one vehicle)."""

    def __init__(self, server: viser.ViserServer, trail_points: int) -> None:
        self._server = server
        setup_world(server.scene)
        self._vehicle = VehicleNodes(server, trail_points)
        self._mission_nodes: list[viser.SceneNodeHandle] = []

    def set_mission(self, view: MissionView) -> None:
        """Draw the static part of a trial (replacing the previous one)."""
        for node in self._mission_nodes:
            node.remove()
        self._mission_nodes = mission_nodes(self._server.scene, view)

    def push(self, s: LiveSnapshot, trail_m: np.ndarray) -> None:
        """Move everything that changes to snapshot ``s``; ``trail_m`` is (trail_points, 3)."""
        self._vehicle.push(s, trail_m)


def mission_nodes(
    scene: viser.SceneApi,
    view: MissionView,
    *,
    reference_name: str = "/mission/reference",
    reference_rgb: tuple[int, int, int] = REFERENCE_RGB,
    shared: bool = True,
) -> list[viser.SceneNodeHandle]:
    """Draw a trial's reference path at ``reference_name``; with ``shared`` also its geofence
    and fan (``/mission/...``: a formation's vehicles share them)."""
    nodes: list[viser.SceneNodeHandle] = []
    if shared:
        nodes.append(
            scene.add_line_segments(
                "/mission/geofence",
                geometry.box_edges(view.geofence_min_m, view.geofence_max_m),
                GEOFENCE_RGB,
                thickness=0.008,
            )
        )
    segments = geometry.polyline_segments(view.reference_path_world_m)
    if segments.shape[0] > 0:
        nodes.append(
            scene.add_line_segments(reference_name, segments, reference_rgb, thickness=0.01)
        )
    if shared and view.fan_position_world_m is not None and view.fan_direction_world is not None:
        nodes.append(
            scene.add_box(
                "/mission/fan_body",
                color=FAN_RGB,
                dimensions=(0.08, 0.3, 0.3),
                wxyz=geometry.quat_x_to(view.fan_direction_world),
                position=view.fan_position_world_m,
            )
        )
        nodes.append(
            scene.add_arrows(
                "/mission/fan_direction",
                geometry.arrow_from(view.fan_position_world_m, view.fan_direction_world, 0.6),
                FAN_RGB,
                shaft_radius=0.015,
                head_radius=0.04,
                head_length=0.1,
            )
        )
    return nodes
