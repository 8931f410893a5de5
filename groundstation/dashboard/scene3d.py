"""The 3-D scene: pattern on the ground, vehicle and camera frustum, goal ghost, flown trail."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np
import viser
import viser.transforms as tf

from evtau.geometry.frames import matrix_from_euler, rot_z
from groundstation.runtime import Runtime
from groundstation.snapshots import Snapshot

__all__ = ["Scene3D", "static_dir"]


def static_dir() -> Path:
    """The repository's ``static/`` folder (dashboard assets)."""
    return Path(__file__).resolve().parents[2] / "static"


class Scene3D:
    """Owns the 3-D nodes; :meth:`update` moves them from a snapshot (world NED, z down)."""

    def __init__(self, server: viser.ViserServer, runtime: Runtime, world: dict[str, Any]) -> None:
        self.server = server
        self.runtime = runtime
        sc = server.scene
        sc.add_grid(
            "/ground", width=8.0, height=8.0, plane="xy", cell_size=0.5, position=(0.0, 0.0, 0.001)
        )
        self.pattern_node = None
        self.set_pattern(world.get("segments"), world.get("colors"))
        self.vehicle = sc.add_frame("/vehicle", axes_length=0.25, axes_radius=0.01)
        mesh = static_dir() / "quadrotor.glb"
        if mesh.is_file():
            sc.add_glb("/vehicle/body", mesh.read_bytes(), scale=1.0)
        else:
            sc.add_box("/vehicle/body", color=(60, 60, 60), dimensions=(0.3, 0.3, 0.06))
        cam = runtime.camera
        fov = 2.0 * np.arctan2(cam.height / 2.0, cam.fy)
        R_bc = np.asarray(runtime.config.mounting.R_body_cam)
        self.frustum = sc.add_camera_frustum(
            "/vehicle/camera",
            fov=float(fov),
            aspect=cam.width / cam.height,
            scale=0.25,
            wxyz=tf.SO3.from_matrix(R_bc).wxyz,
            color=(20, 120, 220),
        )
        self.goal = sc.add_frame("/goal", axes_length=0.2, axes_radius=0.008, visible=False)
        sc.add_box("/goal/ghost", color=(200, 0, 200), dimensions=(0.3, 0.3, 0.06), opacity=0.35)
        self.trail = None
        self._last_trail = 0.0
        self._last_tex = 0.0

    def set_pattern(self, segments: np.ndarray | None, colors: np.ndarray | None = None) -> None:
        if segments is None or len(segments) == 0:
            return
        seg = np.asarray(segments, dtype=np.float32)
        cols = np.full((len(seg), 2, 3), 30, dtype=np.uint8) if colors is None else colors
        self.pattern_node = self.server.scene.add_line_segments(
            "/pattern", seg, cols, thickness=4.0, thickness_units="screen"
        )

    def update(self, snap: Snapshot, event_rgb: np.ndarray) -> None:
        v = snap.vehicle
        R = matrix_from_euler(v.roll, v.pitch, v.yaw)
        self.vehicle.position = v.position_ned_m
        self.vehicle.wxyz = tf.SO3.from_matrix(R).wxyz
        now = time.monotonic()
        if now - self._last_tex > 0.2:
            self._last_tex = now
            self.frustum.image = event_rgb[::4, ::4]
        if snap.goal_pose is not None:
            self.goal.visible = True
            self.goal.position = snap.goal_pose[:3]
            self.goal.wxyz = tf.SO3.from_matrix(rot_z(snap.goal_pose[3])).wxyz
        else:
            self.goal.visible = False
        if now - self._last_trail > 0.25 and len(snap.trail) >= 2:
            self._last_trail = now
            pts = snap.trail[-600:].astype(np.float32)
            seg = np.stack([pts[:-1], pts[1:]], axis=1)
            cols = np.full((len(seg), 2, 3), (230, 120, 0), dtype=np.uint8)
            self.trail = self.server.scene.add_line_segments(
                "/trail", seg, cols, thickness=2.0, thickness_units="screen"
            )
