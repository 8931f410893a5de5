"""02 — Build the dashboard's vehicle mesh (an F450-sized quadrotor) as static/quadrotor.glb.

The mesh is in the body FRD frame (x forward, y right, z down), metres; the front arms are red
so the heading reads at a glance in the 3-D view.

usage: python examples/02_make_vehicle_mesh.py [--out static/quadrotor.glb]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import trimesh


def quadrotor() -> trimesh.Scene:
    scene = trimesh.Scene()
    body = trimesh.creation.box((0.14, 0.14, 0.05))
    body.visual.face_colors = (60, 60, 60, 255)
    scene.add_geometry(body, node_name="body")
    half = 0.45 / 2.0  # F450: 450 mm motor-to-motor diagonal
    for i, angle in enumerate(np.radians([45.0, 135.0, 225.0, 315.0])):
        direction = np.array([np.cos(angle), np.sin(angle), 0.0])
        arm = trimesh.creation.box((half, 0.02, 0.015))
        arm.apply_translation([half / 2.0, 0.0, 0.0])
        arm.apply_transform(trimesh.transformations.rotation_matrix(angle, [0, 0, 1]))
        front = direction[0] > 0
        arm.visual.face_colors = (200, 40, 40, 255) if front else (40, 40, 40, 255)
        scene.add_geometry(arm, node_name=f"arm{i}")
        rotor = trimesh.creation.cylinder(radius=0.12, height=0.005, sections=32)
        rotor.apply_translation(direction * half + np.array([0.0, 0.0, -0.03]))
        rotor.visual.face_colors = (120, 170, 230, 140)
        scene.add_geometry(rotor, node_name=f"rotor{i}")
    return scene


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument(
        "--out", default=str(Path(__file__).resolve().parents[1] / "static" / "quadrotor.glb")
    )
    args = p.parse_args()
    data = quadrotor().export(file_type="glb")
    Path(args.out).write_bytes(data)
    print(f"wrote {args.out} ({len(data)} bytes)")


if __name__ == "__main__":
    main()
