"""Render the dressed body (skin mesh) in a walking pose of CMU clip 07_01 to docs/img/body.png.

Run: .venv/bin/python docs/body_figure.py [--frame F] [--out PATH]
Off-screen Open3D (legacy Visualizer, hidden window; EGL/Mesa when headless). Three views side by side:
front, side, three-quarter; each part its own colour.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from tracking.body import BodyModel
from tracking.bvh import read_bvh
from tracking.model_files import MOCAP_DIR

ROOT = Path(__file__).resolve().parents[1]


def _part_colours(n: int) -> np.ndarray:
    import matplotlib

    cmap = matplotlib.colormaps["tab20"]
    return np.array([cmap(i % 20)[:3] for i in range(n)])


def render_views(mesh, yaws_deg: list[float], size: tuple[int, int] = (480, 720)) -> list[np.ndarray]:
    """One image (H, W, 3) per camera yaw about the vertical; Lambert shading is baked into the vertex
    colours (the legacy renderer's lights are not reliable off-screen)."""
    import open3d as o3d

    colours = _part_colours(16)[mesh.vertex_part]
    vis = o3d.visualization.Visualizer()
    vis.create_window(width=size[0], height=size[1], visible=False)
    opt = vis.get_render_option()
    opt.background_color = np.array([1.0, 1.0, 1.0])
    opt.light_on = False
    centre = mesh.vertices.mean(axis=0)
    images = []
    for yaw_deg in yaws_deg:
        yaw = np.radians(yaw_deg)
        front = np.array([np.sin(yaw), -np.cos(yaw), 0.15])  # camera on the −Y side: the subject faces it
        front /= np.linalg.norm(front)
        light = front + np.array([0.3, 0.0, 0.6])
        light /= np.linalg.norm(light)
        shade = 0.35 + 0.65 * np.clip(mesh.normals @ light, 0.0, 1.0)
        o3d_mesh = mesh.to_open3d()
        o3d_mesh.vertex_colors = o3d.utility.Vector3dVector(np.clip(colours * shade[:, None], 0.0, 1.0))
        vis.clear_geometries()
        vis.add_geometry(o3d_mesh)
        ctl = vis.get_view_control()
        ctl.set_lookat(centre)
        ctl.set_front(front)
        ctl.set_up([0.0, 0.0, 1.0])
        ctl.set_zoom(0.7)
        vis.poll_events()
        vis.update_renderer()
        images.append(np.asarray(vis.capture_screen_float_buffer(do_render=True)))
    vis.destroy_window()
    return images


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--frame", type=int, default=60)
    parser.add_argument("--out", type=Path, default=ROOT / "docs" / "img" / "body.png")
    args = parser.parse_args()
    motion = read_bvh(MOCAP_DIR / "07" / "07_01.bvh")
    body = BodyModel(motion.skeleton)
    g = motion.global_poses()[args.frame]
    mesh = body.skin_mesh(g, motion.rotations[args.frame], voxel_m=0.008)
    views = render_views(mesh, [0.0, 90.0, 35.0])
    import matplotlib.pyplot as plt

    plt.imsave(args.out, np.clip(np.hstack(views), 0, 1))
    print(f"wrote {args.out} ({len(mesh.vertices)} vertices, {len(mesh.triangles)} triangles)")


if __name__ == "__main__":
    main()
