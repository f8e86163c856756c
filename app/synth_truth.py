"""Ground truth of a synthetic sequence: writing ``DIR/truth/`` and rebuilding the true body from it.

Files (all in ``DIR/truth/``)
-----------------------------
- ``joints.csv``: ``frame,time_s,joint,x,y,z`` — every joint of the skeleton (CMU names), world frame,
  metres, from forward kinematics of ``poses.bvh``.
- ``poses.bvh``: the skeleton and the pose of every output frame at the output frame rate (Y-up BVH, CMU
  units, as :func:`tracking.bvh.write_bvh` writes). Frame 0 is the sequence's first frame — there is *no*
  reference pose to skip. ``read_bvh`` → ``global_poses()`` → ``forward_kinematics`` gives joints.csv.
- ``body.json``: ``{"shape": BodyShape.to_dict(), "voxel_m": …, "texture_seed": …, "height_m": …}``;
  ``BodyModel(read_bvh(poses.bvh).skeleton, BodyShape.from_dict(shape)).skin_mesh(G_t, Θ_t, voxel_m=…)``
  is exactly the skin that was rendered in frame t (:func:`truth_skin`).
- ``meta.json``: how the sequence was made (clips, seed, start, fps, distance, heading, blend) and, per
  frame, the activity label, the blend weight, the gait phase and the clip times.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from app.atomic import write_text_atomic
from app.synth_scene import BodyLabels, Room, body_labels, camera_rays, room_depth
from stereo.errors import InputError
from stereo.rig import Camera
from tracking.body import BodyModel, BodyShape, SkinMesh
from tracking.bvh import Motion, read_bvh
from tracking.skeleton import forward_kinematics

JOINTS_HEADER = "frame,time_s,joint,x,y,z"


def joints_csv_text(motion: Motion) -> str:
    """The ``joints.csv`` text of a motion: one row per frame and joint, positions in metres (µm precision)."""
    _, positions = forward_kinematics(motion.skeleton, motion.global_poses(), motion.rotations)
    lines = [JOINTS_HEADER]
    for f in range(motion.n_frames):
        t = f * motion.frame_time_s
        for j, name in enumerate(motion.skeleton.names):
            x, y, z = positions[f, j]
            lines.append(f"{f},{t:.6f},{name},{x:.6f},{y:.6f},{z:.6f}")
    return "\n".join(lines) + "\n"


def read_joints_csv(path: str | os.PathLike[str]) -> tuple[tuple[str, ...], np.ndarray]:
    """Read a ``joints.csv``: joint names (J,) in first-seen order and positions (F, J, 3) metres."""
    rows = Path(path).read_text(encoding="utf-8").splitlines()
    if not rows or rows[0].strip() != JOINTS_HEADER:
        raise InputError(f"{path}: expected the header {JOINTS_HEADER!r}")
    names: dict[str, int] = {}
    data: dict[tuple[int, int], tuple[float, float, float]] = {}
    for number, row in enumerate(rows[1:], start=2):
        parts = row.split(",")
        if len(parts) != 6:
            raise InputError(f"{path}:{number}: expected 6 columns, found {len(parts)}")
        j = names.setdefault(parts[2], len(names))
        data[(int(parts[0]), j)] = (float(parts[3]), float(parts[4]), float(parts[5]))
    n_frames = 1 + max(f for f, _ in data)
    out = np.full((n_frames, len(names), 3), np.nan)
    for (f, j), xyz in data.items():
        out[f, j] = xyz
    return tuple(names), out


def write_json(path: Path, data: dict) -> None:
    """Write ``data`` as indented JSON (keys in insertion order, so the bytes are reproducible)."""
    write_text_atomic(path, json.dumps(data, indent=1, ensure_ascii=False) + "\n")


@dataclass(frozen=True)
class Truth:
    """The ground truth of a synthetic sequence folder: its motion, its body model and its metadata."""

    motion: Motion
    model: BodyModel   # or app.synth_capsule_body.CapsuleBody ("body_model": "capsules"): same skin_mesh
    voxel_m: float
    meta: dict

    def skin(self, frame: int) -> SkinMesh:
        """The true skin mesh of ``frame`` (world frame, metres)."""
        if not 0 <= frame < self.motion.n_frames:
            raise InputError(f"frame: expected 0..{self.motion.n_frames - 1}, found {frame}")
        g = self.motion.global_poses()[frame]
        return self.model.skin_mesh(g, self.motion.rotations[frame], voxel_m=self.voxel_m)


    def room(self) -> Room | None:
        """The room the sequence was rendered in (from meta.json), or None if the metadata lacks it."""
        room = self.meta.get("room")
        if not room:
            return None
        return Room(wall_point_m=np.array(room["wall_point_m"], dtype=float),
                    wall_normal=np.array(room["wall_normal"], dtype=float),
                    light_m=np.array(room["light_m"], dtype=float), seed=int(self.meta.get("texture_seed", 0)))

    def labels(self, frame: int, camera: Camera) -> BodyLabels:
        """Per-pixel body mask, part ids and depth of ``frame`` seen by ``camera`` (hidden by the floor as in
        the images) — the true segmentation and depth for evaluating stereo."""
        rays = camera_rays(camera)
        room = self.room()
        depth = room_depth(camera, room, rays) if room is not None else None
        return body_labels(camera, self.skin(frame), rays=rays, room_depth_m=depth)


def load_truth(folder: str | os.PathLike[str]) -> Truth:
    """Read ``poses.bvh``, ``body.json`` and ``meta.json`` of ``folder`` (a sequence folder or its ``truth/``)."""
    folder = Path(folder)
    truth = folder if (folder / "poses.bvh").is_file() else folder / "truth"
    for name in ("poses.bvh", "body.json"):
        if not (truth / name).is_file():
            raise InputError(f"{truth / name}: missing (not a folder written by `strider synth`?)")
    motion = read_bvh(truth / "poses.bvh")
    try:
        body = json.loads((truth / "body.json").read_text(encoding="utf-8"))
        meta_path = truth / "meta.json"
        meta = json.loads(meta_path.read_text(encoding="utf-8")) if meta_path.is_file() else {}
    except json.JSONDecodeError as e:
        raise InputError(f"{truth}: body.json or meta.json is not valid JSON ({e.msg})") from e
    if body.get("body_model", "soft") == "capsules":
        from app.synth_capsule_body import CapsuleBody

        model = CapsuleBody(motion.skeleton)
    else:
        model = BodyModel(motion.skeleton, BodyShape.from_dict(body.get("shape", {})))
    return Truth(motion=motion, model=model, voxel_m=float(body.get("voxel_m", 0.01)), meta=meta)
