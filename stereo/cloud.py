"""The stereo stage's output record, one person cloud per frame, and its PLY files (Open3D).

A PLY is written under a temporary name in the same folder and renamed over the final name, so an
interrupted run never leaves a half-written cloud behind.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from stereo.errors import InputError


@dataclass(frozen=True)
class Cloud:
    """The person's cloud of one frame.

    points: (N, 3) float32, world frame (Z up), metres. colors: (N, 3) float32 RGB in 0..1 (from camera 0),
    or None. n_raw: points before the clean-up (voxel grid, outliers, clustering). timings_ms: milliseconds
    per stage (``rectify``, ``mask``, ``sgbm_h``, ``sgbm_v``, ``sgbm`` (wall time of both), ``fuse``,
    ``filter``, ``total``). at_border: the person's foreground in camera 0 reaches the edge of the image, so
    they are probably partly out of view and the cloud lacks what lies outside
    (:func:`stereo.segment.touches_border`). outline_px: (K, 2) float32 camera-0 pixels (u, v, distorted
    image coordinates) on the outline of the person's foreground (:func:`stereo.segment.foreground_outline`);
    empty without a background to subtract.
    """

    frame: int
    points: np.ndarray
    colors: np.ndarray | None = None
    n_raw: int = 0
    timings_ms: dict[str, float] = field(default_factory=dict)
    at_border: bool = False
    outline_px: np.ndarray = field(default_factory=lambda: np.zeros((0, 2), dtype=np.float32))


def write_cloud_ply(path: str | os.PathLike[str], cloud: Cloud) -> None:
    """Write ``cloud`` as a binary PLY (points, and colours when present), atomically."""
    import open3d as o3d

    final = Path(path)
    tmp = final.with_name(f".{final.stem}.partial{final.suffix}")
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(cloud.points, dtype=np.float64)))
    if cloud.colors is not None and len(cloud.colors) == len(cloud.points):
        pcd.colors = o3d.utility.Vector3dVector(np.asarray(cloud.colors, dtype=np.float64))
    try:
        if not o3d.io.write_point_cloud(str(tmp), pcd, write_ascii=False):
            raise OSError(f"{final}: Open3D could not write the point cloud")
        os.replace(tmp, final)
    finally:
        if tmp.exists():
            tmp.unlink()


def read_cloud_ply(path: str | os.PathLike[str], frame: int = 0) -> Cloud:
    """Read a PLY written by :func:`write_cloud_ply` (or any point-cloud PLY) as a Cloud."""
    import open3d as o3d

    p = Path(path)
    if not p.is_file():
        raise InputError(f"{p}: no such point-cloud file")
    pcd = o3d.io.read_point_cloud(str(p), format="ply")
    points = np.asarray(pcd.points, dtype=np.float32).reshape(-1, 3)
    if len(points) == 0 and p.stat().st_size > 0 and b"element vertex 0" not in p.read_bytes()[:512]:
        raise InputError(f"{p}: not a readable PLY point cloud")
    colors = np.asarray(pcd.colors, dtype=np.float32).reshape(-1, 3) if pcd.has_colors() else None
    return Cloud(frame=frame, points=points, colors=colors, n_raw=len(points))
