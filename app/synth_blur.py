"""Motion blur for ``strider synth --motion-blur S``: each image integrates the scene over an open shutter.

A camera's shutter stays open for a fraction ``S`` of the frame interval (the paper's Digiclops needed a fast
shutter to avoid blur, §4.1; most cameras and renderers blur a running leg by centimetres). Each frame's
radiance is the mean of renders at ``samples`` instants spread evenly over [t − S/2, t + S/2] frame
intervals around the frame's time t (clamped to the sequence), so the truth (the pose at t) is the middle
of the exposure.

The body at an instant between frames is the frame's skin mesh with every vertex carried rigidly by its
part's bone: each joint's world rotation slerped and its position interpolated linearly between the
neighbouring frames (:func:`joint_frames_at`). Where two bones turn apart, the skin near their joint then
opens by a few millimetres at the shutter's ends (a running knee turns about 5° in 1/112 s, at 2–3 cm from the
joint), against centimetres of blur; building a mesh per instant would cost a marching-cubes pass each.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from tracking.body_shape import PART_JOINT_NAMES
from tracking.rotations import matrix_to_quaternion, quaternion_to_matrix, slerp
from tracking.skeleton import Skeleton, forward_kinematics


def shutter_instants(frame: int, n_frames: int, shutter: float, samples: int) -> np.ndarray:
    """(samples,) fractional frame indices spread evenly over ``frame`` ± ``shutter``/2, within [0, n − 1]."""
    offsets = (np.arange(samples) + 0.5) / samples - 0.5
    return np.clip(frame + shutter * offsets, 0.0, n_frames - 1.0)


def joint_frames(skeleton: Skeleton, global_poses: np.ndarray, rotations: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Every frame's joint world rotations (F, J, 3, 3), the same as quaternions (F, J, 4) (for
    :func:`joint_frames_at`), and positions (F, J, 3)."""
    rot, pos = forward_kinematics(skeleton, global_poses, rotations)
    return rot, matrix_to_quaternion(rot), pos


def joint_frames_at(quaternions: np.ndarray, positions: np.ndarray, instant: float
                    ) -> tuple[np.ndarray, np.ndarray]:
    """The joints' world rotations (J, 3, 3) and positions (J, 3) at a fractional frame index: slerp and
    linear interpolation between the two frames around it (``quaternions`` (F, J, 4), ``positions`` (F, J, 3))."""
    f0 = int(np.floor(instant))
    f1 = min(f0 + 1, len(positions) - 1)
    w = instant - f0
    q = slerp(quaternions[f0], quaternions[f1], np.full(quaternions.shape[1], w))
    return quaternion_to_matrix(q), (1.0 - w) * positions[f0] + w * positions[f1]


def part_joints(skeleton: Skeleton, part_names: tuple[str, ...]) -> np.ndarray:
    """(B,) the joint whose bone carries each part."""
    return np.array([skeleton.index(PART_JOINT_NAMES[name]) for name in part_names])


def carried_skin(skin, joints_of_parts: np.ndarray, at_frame: tuple[np.ndarray, np.ndarray],
                 at_instant: tuple[np.ndarray, np.ndarray]):
    """The skin mesh (``SkinMesh``, posed at a frame whose joint rotations and positions are ``at_frame``)
    with each vertex and normal carried by its part's bone to the joints' ``at_instant``."""
    joint = joints_of_parts[skin.vertex_part]  # (V,)
    r0, p0 = at_frame
    r1, p1 = at_instant
    turn = r1 @ np.swapaxes(r0, -1, -2)  # (J, 3, 3) world rotation of each bone from the frame to the instant
    t = turn[joint]
    vertices = np.einsum("vab,vb->va", t, skin.vertices - p0[joint]) + p1[joint]
    normals = np.einsum("vab,vb->va", t, skin.normals)
    return replace(skin, vertices=vertices, normals=normals)
