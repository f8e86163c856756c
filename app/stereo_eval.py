"""Accuracy of the stereo stage against the true skin of a synthetic sequence (``strider synth`` folders).

Per frame, with the true skin rebuilt from ``truth/poses.bvh`` + ``truth/body.json``
(:func:`app.synth_truth.load_truth`):

* **accuracy** — the distance from every cloud point to the true skin mesh (unsigned, metres, Open3D
  ``RaycastingScene.compute_distance``): median, 90th percentile, fraction within 5 cm;
* **completeness** — the skin visible from camera 0 (every body pixel of the true label image, back-projected
  with its true depth): the fraction that has a cloud point within 3 cm;
* the person's distance: camera-0 depth of the pelvis (``Hips``) in that frame.

Pooled figures count every point (accuracy) or every visible skin pixel (completeness) of the sequence.
This lives in ``app`` because it needs the body model (``tracking``), which ``stereo`` must not know.

Run: ``python -m app.stereo_eval sample_data/walk [--frames A:B] [--json OUT.json]``.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Iterable
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from stereo.cloud import Cloud
from stereo.frames import InputFolder, open_input_folder, read_frame
from stereo.pipeline import StereoConfig, StereoProcessor


@dataclass(frozen=True)
class FrameAccuracy:
    """One frame: distances in millimetres, fractions in 0..1, the pelvis depth from camera 0 in metres."""

    frame: int
    pelvis_depth_m: float
    n_points: int
    median_mm: float
    p90_mm: float
    within_5cm: float
    n_visible: int
    coverage_3cm: float
    total_ms: float


@dataclass(frozen=True)
class StereoAccuracy:
    """A sequence: per-frame figures and the pooled ones (every point / every visible skin pixel)."""

    frames: tuple[FrameAccuracy, ...]
    median_mm: float
    p90_mm: float
    within_5cm: float
    coverage_3cm: float
    n_points: int

    def by_distance(self, edges_m: tuple[float, ...] = (0.0, 3.25, 3.75, 4.5, 10.0)) -> list[dict]:
        """Frame-averaged figures in bins of pelvis depth (metres): a list of dicts, one per non-empty bin."""
        rows = []
        for lo, hi in zip(edges_m[:-1], edges_m[1:], strict=True):
            sel = [f for f in self.frames if lo <= f.pelvis_depth_m < hi and f.n_points > 0]
            if sel:
                rows.append({"depth_m": f"{lo:.2f}–{hi:.2f}", "frames": len(sel),
                             "median_mm": float(np.mean([f.median_mm for f in sel])),
                             "p90_mm": float(np.mean([f.p90_mm for f in sel])),
                             "within_5cm": float(np.mean([f.within_5cm for f in sel])),
                             "coverage_3cm": float(np.mean([f.coverage_3cm for f in sel])),
                             "points": float(np.mean([f.n_points for f in sel]))})
        return rows


def visible_skin_points(labels_depth_m: np.ndarray, camera) -> np.ndarray:
    """World points (M, 3) of the body pixels of a true depth image (H, W) metres (NaN off the body)."""
    import cv2

    v, u = np.nonzero(np.isfinite(labels_depth_m))
    px = np.stack([u, v], axis=1).astype(np.float64).reshape(-1, 1, 2)
    criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-10)
    norm = cv2.undistortPoints(px, camera.K, camera.dist, None, None, None, criteria).reshape(-1, 2)
    cam_pts = np.concatenate([norm, np.ones((len(norm), 1))], axis=1) * labels_depth_m[v, u][:, None]
    return (cam_pts - camera.t) @ camera.R


def frame_accuracy(cloud: Cloud, skin_vertices: np.ndarray, skin_triangles: np.ndarray,
                   visible_world: np.ndarray, pelvis_depth_m: float) -> FrameAccuracy:
    """Figures of one frame (see module docstring); distances of the points are returned in the record."""
    from scipy.spatial import cKDTree

    d = point_to_mesh_m(cloud.points, skin_vertices, skin_triangles)
    if len(cloud.points) and len(visible_world):
        nearest = cKDTree(cloud.points).query(visible_world, distance_upper_bound=0.03)[0]
        coverage = float(np.mean(np.isfinite(nearest)))
    else:
        coverage = 0.0
    return FrameAccuracy(
        frame=cloud.frame, pelvis_depth_m=float(pelvis_depth_m), n_points=len(d),
        median_mm=float(np.median(d) * 1e3) if len(d) else float("nan"),
        p90_mm=float(np.percentile(d, 90) * 1e3) if len(d) else float("nan"),
        within_5cm=float(np.mean(d < 0.05)) if len(d) else 0.0, n_visible=len(visible_world),
        coverage_3cm=coverage, total_ms=float(cloud.timings_ms.get("total", 0.0)))


def point_to_mesh_m(points: np.ndarray, vertices: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Unsigned distance (N,) metres from points (N, 3) to a triangle mesh (Open3D ray-casting scene)."""
    import open3d as o3d

    if len(points) == 0:
        return np.zeros(0)
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(np.asarray(vertices, dtype=np.float32)),
                        o3d.core.Tensor(np.asarray(triangles, dtype=np.uint32)))
    return scene.compute_distance(o3d.core.Tensor(np.asarray(points, dtype=np.float32))).numpy().astype(float)


def evaluate_clouds(folder: InputFolder, clouds: Iterable[Cloud]) -> StereoAccuracy:
    """Compare clouds of a synthetic folder's frames with its true skin (one frame in memory at a time)."""
    from app.synth_scene import body_labels, camera_rays, room_depth
    from app.synth_truth import load_truth
    from tracking.skeleton import forward_kinematics

    truth = load_truth(folder.root)
    cam0 = folder.rig.cameras[0]
    rays = camera_rays(cam0)  # once: the true labels of every frame reuse camera 0's rays and room depth
    room = truth.room()
    room_m = room_depth(cam0, room, rays) if room is not None else None
    _, joints = forward_kinematics(truth.motion.skeleton, truth.motion.global_poses(), truth.motion.rotations)
    hips = truth.motion.skeleton.index("Hips")
    frames, all_d, covered, visible = [], [], 0.0, 0
    for cloud in clouds:
        skin = truth.skin(cloud.frame)
        labels = body_labels(cam0, skin, rays=rays, room_depth_m=room_m)
        vis = visible_skin_points(labels.depth_m, cam0)
        pelvis_z = float((cam0.R @ joints[cloud.frame, hips] + cam0.t)[2])
        fa = frame_accuracy(cloud, skin.vertices, skin.triangles, vis, pelvis_z)
        frames.append(fa)
        all_d.append(point_to_mesh_m(cloud.points, skin.vertices, skin.triangles))
        covered += fa.coverage_3cm * fa.n_visible
        visible += fa.n_visible
    d = np.concatenate(all_d) if all_d else np.zeros(0)
    return StereoAccuracy(
        frames=tuple(frames), median_mm=float(np.median(d) * 1e3) if len(d) else float("nan"),
        p90_mm=float(np.percentile(d, 90) * 1e3) if len(d) else float("nan"),
        within_5cm=float(np.mean(d < 0.05)) if len(d) else 0.0,
        coverage_3cm=covered / visible if visible else 0.0, n_points=len(d))


def evaluate_folder(path: str | Path, config: StereoConfig | None = None,
                    frames: Iterable[int] | None = None) -> StereoAccuracy:
    """Run the stereo stage on a synthetic folder and evaluate it against the truth."""
    config = config or StereoConfig()
    folder = open_input_folder(path)
    indices = range(folder.n_frames) if frames is None else frames
    with StereoProcessor.for_folder(folder, config) as proc:
        clouds = (proc.process(read_frame(folder, i), frame=i) for i in indices)
        return evaluate_clouds(folder, clouds)


def format_report(acc: StereoAccuracy) -> str:
    """A plain-text table: per distance bin, then the pooled figures."""
    lines = ["pelvis depth  frames  median mm  p90 mm  ≤5 cm  coverage@3cm  points"]
    for row in acc.by_distance():
        lines.append(f"{row['depth_m']:>12}  {row['frames']:>6}  {row['median_mm']:9.1f}  {row['p90_mm']:6.1f}  "
                     f"{row['within_5cm']:5.1%}  {row['coverage_3cm']:12.1%}  {row['points']:6.0f}")
    lines.append(f"{'all':>12}  {len(acc.frames):>6}  {acc.median_mm:9.1f}  {acc.p90_mm:6.1f}  "
                 f"{acc.within_5cm:5.1%}  {acc.coverage_3cm:12.1%}  {acc.n_points / max(1, len(acc.frames)):6.0f}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m app.stereo_eval", description=__doc__.splitlines()[0])
    parser.add_argument("folder", type=Path, help="a folder written by `strider synth` (with truth/)")
    parser.add_argument("--frames", help="A:B or A:B:STEP, a slice of frames (default all)")
    parser.add_argument("--json", type=Path, help="also write the per-frame figures here")
    args = parser.parse_args(argv)
    frames = None
    if args.frames:
        parts = [int(x) if x else None for x in args.frames.split(":")]
        frames = range(open_input_folder(args.folder).n_frames)[slice(*parts)]
    acc = evaluate_folder(args.folder, frames=frames)
    print(format_report(acc))
    if args.json:
        args.json.write_text(json.dumps(asdict(acc), indent=1) + "\n", encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
