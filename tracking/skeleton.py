"""The kinematic tree: forward kinematics, the world axes of every degree of freedom, generic skeletons.

Frames and units
----------------
- World frame: right-handed, Z up, metres. Offsets are stored in the world-aligned Z-up frame, so the
  rest pose (all angles 0, identity global rotation) stands upright; a CMU skeleton faces −Y at rest
  and its left side is +X.
- Every joint j has three Euler angles ``joint_angles[..., j, :]`` (radians) in ``skeleton.orders[j]``
  (world axes, e.g. ``"YZX"`` for a CMU joint whose BVH channels are Zrotation Yrotation Xrotation;
  see :mod:`tracking.bvh`). Its local rotation is ``euler_to_matrix(joint_angles[j], orders[j])``.
- The root's own angles are not used: the global pose ``G = (tx, ty, tz, θx, θy, θz)`` (metres,
  radians) places the root, with ``R_G = R_Z(θz) R_Y(θy) R_X(θx)`` (paper §4, the six DOF of G_t).

Forward kinematics: ``R_j = R_parent(j) · E_j``, ``p_j = p_parent(j) + R_parent(j) · offset_j``; the root
sits at G's translation (a BVH root's OFFSET is folded into its position channels on reading).

Derivatives: a world point P rigidly attached to joint b's frame moves, for any rotational DOF k that is
an ancestor of b (or b itself), as ``dP/dθ_k = ω_k × (P − c_k)`` where ω_k is the DOF's world axis and
c_k its centre (the joint's position); translations give ``dP/dt_i = e_i``. :func:`dof_axes` returns
ω_k, c_k and the ancestor mask, from which the body model builds the Jacobian of Eq. 4 without finite
differences.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tracking.rotations import axis_rotation, euler_to_matrix

GLOBAL_POSE_NAMES = ("tx", "ty", "tz", "rx", "ry", "rz")


@dataclass(frozen=True)
class Skeleton:
    """A kinematic tree.

    names: (J,) joint names (CMU names for CMU skeletons), parents before children.
    parents: (J,) int, −1 for the root.
    offsets: (J, 3) metres, each joint's position in its parent's frame (world-aligned at rest, Z up).
    orders: (J,) Euler orders in world axes, one per joint.
    end_sites: (J, 3) metres, the End Site offset of a leaf joint, NaN where the joint has none.
    """

    names: tuple[str, ...]
    parents: np.ndarray
    offsets: np.ndarray
    orders: tuple[str, ...]
    end_sites: np.ndarray

    @property
    def n_joints(self) -> int:
        return len(self.names)

    def index(self, name: str) -> int:
        """Index of joint ``name``; KeyError if absent."""
        try:
            return self.names.index(name)
        except ValueError as e:
            raise KeyError(f"no joint named {name!r} in the skeleton") from e

    def ancestors_mask(self) -> np.ndarray:
        """(J, J) bool: ``mask[a, j]`` is True when joint a is j itself or one of its ancestors."""
        n = self.n_joints
        mask = np.eye(n, dtype=bool)
        for j in range(n):
            p = self.parents[j]
            if p >= 0:
                mask[:, j] |= mask[:, p]
        return mask

    def scaled(self, factor: float) -> Skeleton:
        """The same tree with every length multiplied by ``factor``."""
        return Skeleton(self.names, self.parents, self.offsets * factor, self.orders, self.end_sites * factor)

    def rest_height(self) -> float:
        """Standing height in metres: from the lowest to the highest point of the rest pose (joints and
        end sites). For a CMU skeleton this runs from the toe tips to the top of the head's end site."""
        _, positions = forward_kinematics(self, np.zeros(6), np.zeros((self.n_joints, 3)))
        pts = [positions]
        has_end = ~np.isnan(self.end_sites[:, 0])
        pts.append(positions[has_end] + self.end_sites[has_end])
        z = np.concatenate(pts)[:, 2]
        return float(z.max() - z.min())


def global_rotation(global_pose: np.ndarray) -> np.ndarray:
    """R_G = R_Z(θz) R_Y(θy) R_X(θx) from a global pose (..., 6) → (..., 3, 3)."""
    g = np.asarray(global_pose, dtype=float)
    return euler_to_matrix(g[..., [5, 4, 3]], "ZYX")


def forward_kinematics(
    skeleton: Skeleton, global_pose: np.ndarray, joint_angles: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """World rotations and positions of every joint.

    global_pose: (..., 6) — tx, ty, tz (m), θx, θy, θz (rad).
    joint_angles: (..., J, 3) radians in ``skeleton.orders`` (the root's row is ignored).
    Returns rotations (..., J, 3, 3) and positions (..., J, 3), world frame, metres.
    """
    g = np.asarray(global_pose, dtype=float)
    angles = np.asarray(joint_angles, dtype=float)
    batch = np.broadcast_shapes(g.shape[:-1], angles.shape[:-2])
    n = skeleton.n_joints
    rotations = np.empty(batch + (n, 3, 3))
    positions = np.empty(batch + (n, 3))
    local = _local_rotations(skeleton, np.broadcast_to(angles, batch + (n, 3)))
    for j in range(n):
        p = skeleton.parents[j]
        if p < 0:
            rotations[..., j, :, :] = global_rotation(g)
            positions[..., j, :] = g[..., :3]
        else:
            rp = rotations[..., p, :, :]
            rotations[..., j, :, :] = rp @ local[..., j, :, :]
            positions[..., j, :] = positions[..., p, :] + np.einsum("...ab,b->...a", rp, skeleton.offsets[j])
    return rotations, positions


def _local_rotations(skeleton: Skeleton, joint_angles: np.ndarray) -> np.ndarray:
    """(..., J, 3) angles → (..., J, 3, 3) local rotations, grouped by Euler order for speed."""
    out = np.empty(joint_angles.shape + (3,))
    orders = np.array(skeleton.orders)
    for order in set(skeleton.orders):
        sel = np.flatnonzero(orders == order)
        out[..., sel, :, :] = euler_to_matrix(joint_angles[..., sel, :], order)
    return out


def end_site_positions(skeleton: Skeleton, rotations: np.ndarray, positions: np.ndarray) -> np.ndarray:
    """World positions (..., J, 3) of each joint's End Site (NaN where it has none)."""
    return positions + np.einsum("...jab,jb->...ja", rotations, skeleton.end_sites)


@dataclass(frozen=True)
class DofAxes:
    """World axes and centres of the rotational degrees of freedom, for the chain rule.

    axes: (..., K, 3) unit world axis of each DOF; centres: (..., K, 3) metres;
    joint: (K,) the joint each DOF belongs to (0 for the global rotation DOFs);
    affects: (K, J) bool, True where DOF k moves joint j's frame.
    """

    axes: np.ndarray
    centres: np.ndarray
    joint: np.ndarray
    affects: np.ndarray


def dof_axes(
    skeleton: Skeleton,
    global_pose: np.ndarray,
    joint_angles: np.ndarray,
    dofs: list[tuple[int, int]],
    rotations: np.ndarray | None = None,
    positions: np.ndarray | None = None,
) -> DofAxes:
    """World axes of DOFs for the chain rule ``dP/dθ_k = ω_k × (P − c_k)``.

    dofs: list of (joint index, Euler slot 0..2) pairs; joint index −1 means the global rotation, with
    slot 0, 1, 2 standing for θx, θy, θz of G. global_pose: (6,); joint_angles: (J, 3).
    rotations/positions: the result of :func:`forward_kinematics`, if already computed.
    """
    g = np.asarray(global_pose, dtype=float)
    angles = np.asarray(joint_angles, dtype=float)
    if rotations is None or positions is None:
        rotations, positions = forward_kinematics(skeleton, g, angles)
    anc = skeleton.ancestors_mask()
    k_count = len(dofs)
    axes = np.empty((k_count, 3))
    centres = np.empty((k_count, 3))
    joint = np.empty(k_count, dtype=int)
    affects = np.empty((k_count, skeleton.n_joints), dtype=bool)
    rz = axis_rotation(2, g[5])
    ry = axis_rotation(1, g[4])
    global_axes = {2: np.array([0.0, 0.0, 1.0]), 1: rz[:, 1], 0: (rz @ ry)[:, 0]}
    for k, (j, slot) in enumerate(dofs):
        if j < 0:
            axes[k] = global_axes[slot]
            centres[k] = positions[0]
            joint[k] = 0
            affects[k] = True
            continue
        order = skeleton.orders[j]
        p = skeleton.parents[j]
        frame = rotations[p] if p >= 0 else rotations[0]
        for s in range(slot):
            frame = frame @ axis_rotation("XYZ".index(order[s]), angles[j, s])
        axes[k] = frame[:, "XYZ".index(order[slot])]
        centres[k] = positions[j]
        joint[k] = j
        affects[k] = anc[j]
    return DofAxes(axes=axes, centres=centres, joint=joint, affects=affects)


def generic_skeleton(height_m: float | None = None) -> Skeleton:
    """The shipped generic CMU skeleton (bone lengths averaged over the shipped subjects).

    height_m: if given, the skeleton is scaled so that :meth:`Skeleton.rest_height` equals it.
    """
    from tracking.bvh import read_bvh
    from tracking.model_files import generic_skeleton_path

    skeleton = read_bvh(generic_skeleton_path()).skeleton
    if height_m is not None:
        skeleton = skeleton.scaled(height_m / skeleton.rest_height())
    return skeleton


# The CMU joints Strider needs in a person's motion: the body model's parts and their ends
# (tracking.body_shape) and the motion models' degrees of freedom (tracking.motion_model.LOCOMOTION_JOINTS).
CMU_JOINTS = (
    "Hips", "LeftUpLeg", "LeftLeg", "LeftFoot", "LeftToeBase", "RightUpLeg", "RightLeg", "RightFoot",
    "RightToeBase", "LowerBack", "Spine", "Spine1", "Neck", "Neck1", "Head", "LeftArm", "LeftForeArm",
    "LeftHand", "LeftHandIndex1", "RightArm", "RightForeArm", "RightHand", "RightHandIndex1",
)


def require_cmu_joints(skeleton: Skeleton, where: str) -> None:
    """InputError naming ``where`` (a file) unless ``skeleton`` has every joint of :data:`CMU_JOINTS`."""
    from stereo.errors import InputError

    missing = [n for n in CMU_JOINTS if n not in skeleton.names]
    if missing:
        raise InputError(f"{where}: not a CMU skeleton: lacks the joints {', '.join(missing)}")
