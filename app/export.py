"""Exports of a :class:`~tracking.tracker.Track`: joints.csv, angles.csv, track.json, poses.bvh.

Formats (world frame Z up, metres; degrees only here, in human-facing files):

- ``joints.csv``: ``frame,time_s,joint,x,y,z`` — every joint of the skeleton, metres.
- ``angles.csv``: ``frame,time_s,joint,dof,degrees`` — for each joint of the motion model its three
  Euler angles (dof ``rotX``/``rotY``/``rotZ``, world-axis Euler order of the skeleton), the root's
  global orientation, and the clinical angles ``flexion`` of hips and knees (see tracking.metrics).
- ``track.json``: per frame global pose, phase, coefficients, activity, residual, points used and
  attached, flags (residual_rms is the RMS point-to-skin distance in metres); plus the run's method,
  settings, iterations and timings.
- ``poses.bvh``: a Y-up BVH (CMU hierarchy and channel order) that Blender imports and plays.

Every writer writes to a temporary name and renames (app.atomic).
"""

from __future__ import annotations

import csv
import io
import json
from pathlib import Path

import numpy as np

from app.atomic import write_text_atomic
from stereo.errors import InputError
from tracking.bvh import Motion, write_bvh
from tracking.metrics import hip_flexion, knee_flexion
from tracking.rotations import matrix_to_euler
from tracking.skeleton import global_rotation
from tracking.tracker import Track

CMU_CHANNELS = ("Zrotation", "Yrotation", "Xrotation")


def write_joints_csv(path: Path, track: Track) -> None:
    """``frame,time_s,joint,x,y,z`` for every frame and joint (metres, world frame)."""
    names = track.skeleton.names
    buf = io.StringIO()
    buf.write("frame,time_s,joint,x,y,z\n")
    for t in range(track.n_frames):
        for j, name in enumerate(names):
            x, y, z = track.joint_positions[t, j]
            buf.write(f"{t},{track.times_s[t]:.6f},{name},{x:.6f},{y:.6f},{z:.6f}\n")
    write_text_atomic(path, buf.getvalue())


def write_angles_csv(path: Path, track: Track, model_joints: tuple[str, ...]) -> None:
    """``frame,time_s,joint,dof,degrees``: model joints' Euler angles, root orientation, hip/knee flexion."""
    sk = track.skeleton
    names = sk.names
    buf = io.StringIO()
    buf.write("frame,time_s,joint,dof,degrees\n")
    joints = [j for j, n in enumerate(names) if n in set(model_joints)]
    flex = {
        ("LeftUpLeg", "flexion"): hip_flexion(track.joint_positions, names, "Left"),
        ("RightUpLeg", "flexion"): hip_flexion(track.joint_positions, names, "Right"),
        ("LeftLeg", "flexion"): knee_flexion(track.joint_positions, names, "Left"),
        ("RightLeg", "flexion"): knee_flexion(track.joint_positions, names, "Right"),
    }
    degrees = np.rad2deg(track.joint_angles)
    root = np.rad2deg(track.global_poses[:, 3:6])
    for t in range(track.n_frames):
        time_s = f"{track.times_s[t]:.6f}"
        for k, axis in enumerate("XYZ"):
            buf.write(f"{t},{time_s},{names[0]},rot{axis},{root[t, k]:.4f}\n")
        for j in joints:
            for slot, axis in enumerate(sk.orders[j]):
                buf.write(f"{t},{time_s},{names[j]},rot{axis},{degrees[t, j, slot]:.4f}\n")
        for (joint, dof), values in flex.items():
            buf.write(f"{t},{time_s},{joint},{dof},{np.rad2deg(values[t]):.4f}\n")
    write_text_atomic(path, buf.getvalue())


def _json_float(v: float) -> float | None:
    return None if not np.isfinite(v) else float(v)


def write_track_json(path: Path, track: Track, extra: dict | None = None) -> None:
    """The per-frame record and the run's settings, iterations and timings (see module docstring)."""
    frames = []
    for t in range(track.n_frames):
        frames.append({
            "frame": t,
            "time_s": float(track.times_s[t]),
            "global_pose": {k: float(v) for k, v in zip(("tx", "ty", "tz", "rx", "ry", "rz"),
                                                         track.global_poses[t], strict=True)},
            "phase": _json_float(track.phases[t]),
            "coefficients": [_json_float(v) for v in track.coefficients[t]],
            "activity": track.activity[t],
            "residual_rms": _json_float(track.residual_rms[t]),  # metres (point-to-skin)
            "points_used": int(track.points_used[t]),
            "points_attached": int(track.points_attached[t]),
            "flags": list(track.flags[t]),
        })
    flagged = [t for t in range(track.n_frames) if track.flags[t]]
    doc = {
        "format": "strider-track",
        "version": 1,
        "method": track.method,
        "n_frames": track.n_frames,
        "frames_flagged": flagged,
        "settings": _jsonable(track.settings),
        "iterations": dict(track.iterations),
        "timings_s": {k: float(v) for k, v in track.timings_s.items()},
        "frames": frames,
    }
    if extra:
        doc.update(_jsonable(extra))
    write_text_atomic(path, json.dumps(doc, indent=1))


def _jsonable(value):
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, float) and not np.isfinite(value):
        return None
    return value


def track_to_motion(track: Track) -> Motion:
    """The track as a BVH :class:`Motion` with CMU channels (root: positions + rotations)."""
    sk = track.skeleton
    rotations = track.joint_angles.copy()
    root_r = global_rotation(track.global_poses)
    rotations[:, 0] = matrix_to_euler(root_r, sk.orders[0])
    channels = tuple((("Xposition", "Yposition", "Zposition") if j == 0 else ()) + CMU_CHANNELS
                     for j in range(sk.n_joints))
    frame_time = float(track.times_s[1] - track.times_s[0]) if track.n_frames > 1 else 1.0 / 30.0
    return Motion(sk, track.global_poses[:, :3], rotations, frame_time, channels)


def write_poses_bvh(path: Path, track: Track) -> None:
    """poses.bvh: the track as a Y-up BVH (written atomically by tracking.bvh.write_bvh)."""
    write_bvh(path, track_to_motion(track))


def read_joints_csv(path: Path) -> tuple[tuple[str, ...], np.ndarray, np.ndarray]:
    """Read a ``joints.csv`` → (joint names, times (T,), positions (T, J, 3)). Bad files → InputError."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such joints file")
    try:
        rows = list(csv.reader(path.read_text().splitlines()))
    except (OSError, UnicodeDecodeError, csv.Error) as e:
        raise InputError(f"{path}: cannot read joints file ({e})") from e
    if not rows or [c.strip() for c in rows[0]] != ["frame", "time_s", "joint", "x", "y", "z"]:
        raise InputError(f"{path}:1: expected the header 'frame,time_s,joint,x,y,z'")
    names: list[str] = []
    frames: dict[int, dict[str, np.ndarray]] = {}
    times: dict[int, float] = {}
    for number, row in enumerate(rows[1:], start=2):
        if not row:
            continue
        if len(row) != 6:
            raise InputError(f"{path}:{number}: expected 6 columns, found {len(row)}")
        try:
            frame, time_s = int(row[0]), float(row[1])
            xyz = np.array([float(v) for v in row[3:6]])
        except ValueError as e:
            raise InputError(f"{path}:{number}: non-numeric value") from e
        joint = row[2].strip()
        if joint not in names:
            names.append(joint)
        frames.setdefault(frame, {})[joint] = xyz
        times[frame] = time_s
    if not frames:
        raise InputError(f"{path}: no joint rows")
    order = sorted(frames)
    positions = np.full((len(order), len(names), 3), np.nan)
    for i, f in enumerate(order):
        for j, n in enumerate(names):
            if n in frames[f]:
                positions[i, j] = frames[f][n]
    return tuple(names), np.array([times[f] for f in order]), positions
