"""A second synthetic person for ``strider synth --body-model capsules``: a surface that is *not* the tracker's.

The tracker fits the soft-object body of :mod:`tracking.body` (sums of Gaussian-like ellipsoid fields);
rendering that same body makes every test "in-model". This body is built differently, on the same
skeleton (so the truth joints are still the skeleton's):

- each limb bone a *round cone* (a cone tangent to two spheres) between its two joints, radii tapering
  thigh 8.5 → 5.5 cm, shank 5.5 → 4.0, upper arm 4.5 → 3.5, forearm 3.5 → 2.5;
- the trunk a smooth union of rounded boxes (pelvis on ``Hips``, abdomen on ``Spine``, chest on
  ``Spine1``) and a shoulder-girdle capsule between the shoulder joints; a neck capsule and an
  ellipsoidal head on ``Head``;
- each foot three rounded boxes on ``Foot``: a heel block (6 cm behind the ankle) and a forefoot block
  (4 cm behind the toe joint to the toe tip) on one sole plane ``ANKLE_HEIGHT_M`` below the ankle, and a
  slab along the foot bone (ankle → toe joint) between them; each hand a flat ellipsoid.

Every length is for a skeleton whose rest height (:meth:`tracking.skeleton.Skeleton.rest_height`, toe
tips to the head's end site) is ``REFERENCE_REST_HEIGHT_M`` (a person of about 1.72 m) and is scaled by
rest height / reference. The primitives' signed distances (exact for the round cones and rounded boxes,
the usual first-order estimate k₀(k₀ − 1)/k₁ for ellipsoids) are merged one after the other by the
polynomial smooth minimum smin(a, b; k) = min(a, b) − max(k − |a − b|, 0)² / (4k) (Quílez), with
k = ``BLEND_M`` between parts (no creases at the joints; the union bulges by at most k/4) and a small
``FOOT_BLEND_M`` between a foot's boxes (where they meet on the sole it dips by at most 1 mm). The skin is the zero
level set, extracted by scikit-image's marching cubes on a voxel grid around the posed body; each
primitive is evaluated only inside its own box grown by k + 3 voxels, which leaves every value within
3 voxels of the skin exact. Each vertex takes the part of its nearest primitive (by unblended distance)
and the outward normal of the grid field's gradient (marching cubes' normals).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from stereo.errors import InputError
from tracking.body_mesh import SkinMesh
from tracking.body_shape import PART_JOINT_NAMES, PART_NAMES
from tracking.skeleton import Skeleton, forward_kinematics

REFERENCE_REST_HEIGHT_M = 1.40
BLEND_M = 0.015
FOOT_BLEND_M = 0.004
ANKLE_HEIGHT_M = 0.075

# (part, proximal joint, distal joint, proximal radius m, distal radius m) at the reference size
LIMBS = (
    ("thigh", "UpLeg", "Leg", 0.085, 0.055),
    ("shin", "Leg", "Foot", 0.055, 0.040),
    ("upper_arm", "Arm", "ForeArm", 0.045, 0.035),
    ("forearm", "ForeArm", "Hand", 0.035, 0.025),
)
NEEDED_JOINTS = ("Hips", "Spine", "Spine1", "Neck1", "Head") + tuple(
    f"{side}{j}" for side in ("Left", "Right")
    for j in ("UpLeg", "Leg", "Foot", "ToeBase", "Arm", "ForeArm", "Hand"))


@dataclass(frozen=True)
class _Cones:
    """Round cones: part (C,), joints a/b (C,), rest offsets from them (C, 3) m, radii (C,) m."""

    part: np.ndarray
    joint_a: np.ndarray
    joint_b: np.ndarray
    offset_a: np.ndarray
    offset_b: np.ndarray
    radius_a: np.ndarray
    radius_b: np.ndarray


@dataclass(frozen=True)
class _Solids:
    """Rounded boxes and ellipsoids riding on one joint: part (S,), joint (S,), rest centre offset (S, 3),
    rest axes (S, 3, 3) (columns), half sizes (S, 3) m, rounding (S,) m (boxes), is_box (S,) bool."""

    part: np.ndarray
    joint: np.ndarray
    centre: np.ndarray
    axes: np.ndarray
    half: np.ndarray
    rounding: np.ndarray
    is_box: np.ndarray


def smooth_min(a: np.ndarray, b: np.ndarray, k: float) -> np.ndarray:
    """Polynomial smooth minimum of two signed distances (same shapes); k ≤ 0 gives min(a, b)."""
    if k <= 0:
        return np.minimum(a, b)
    h = np.maximum(k - np.abs(a - b), 0.0) / k
    return np.minimum(a, b) - h * h * (0.25 * k)


def round_cone_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray, ra: np.ndarray, rb: np.ndarray) -> np.ndarray:
    """Exact signed distance (N, C) of points p (N, 3) to C round cones (ends a, b (C, 3), radii (C,))."""
    ba = b - a                                            # (C, 3)
    l2 = np.einsum("ck,ck->c", ba, ba)
    rr = ra - rb
    a2 = l2 - rr * rr
    il2 = 1.0 / l2
    pa = p[:, None, :] - a[None]                          # (N, C, 3)
    y = np.einsum("nck,ck->nc", pa, ba)
    z = y - l2
    w = pa * l2[None, :, None] - ba[None] * y[..., None]
    x2 = np.einsum("nck,nck->nc", w, w)
    y2 = y * y * l2
    z2 = z * z * l2
    k = np.sign(rr) * rr * rr * x2
    d_b = np.sqrt(x2 + z2) * il2 - rb
    d_a = np.sqrt(x2 + y2) * il2 - ra
    d_side = (np.sqrt(np.maximum(x2 * a2 * il2, 0.0)) + y * rr) * il2 - ra
    return np.where(np.sign(z) * a2 * z2 > k, d_b, np.where(np.sign(y) * a2 * y2 < k, d_a, d_side))


def solid_distance(p: np.ndarray, centre: np.ndarray, axes: np.ndarray, half: np.ndarray, rounding: np.ndarray,
                   is_box: np.ndarray) -> np.ndarray:
    """Signed distance (N, S) of points p (N, 3) to S rounded boxes / ellipsoids (world centre (S, 3), axes
    (S, 3, 3) columns, half sizes (S, 3), rounding (S,), is_box (S,)): exact for boxes, k₀(k₀−1)/k₁ for
    ellipsoids."""
    q = np.einsum("nck,cki->nci", p[:, None, :] - centre[None], axes)   # local coordinates (N, S, 3)
    inner = np.maximum(half - rounding[:, None], 0.0)
    e = np.abs(q) - inner[None]
    box = np.linalg.norm(np.maximum(e, 0.0), axis=2) + np.minimum(e.max(axis=2), 0.0) - rounding[None]
    k0 = np.linalg.norm(q / half[None], axis=2)
    k1 = np.linalg.norm(q / (half * half)[None], axis=2)
    ell = k0 * (k0 - 1.0) / np.maximum(k1, 1e-12)
    return np.where(is_box[None], box, ell)


def _frame(long_axis: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """Orthonormal columns (long, second ≈ reference, third)."""
    u = long_axis / np.linalg.norm(long_axis)
    v = reference - np.dot(reference, u) * u
    if np.linalg.norm(v) < 1e-6:
        v = np.cross(u, [1.0, 0.0, 0.0]) if abs(u[0]) < 0.9 else np.cross(u, [0.0, 1.0, 0.0])
    v = v / np.linalg.norm(v)
    return np.stack([u, v, np.cross(u, v)], axis=1)


class CapsuleBody:
    """The capsule-and-box person on ``skeleton`` (CMU joint names), see the module docstring.

    Same rendering interface as :class:`tracking.body.BodyModel`: ``part_names`` and
    ``skin_mesh(global_pose, joint_angles, voxel_m=…)`` → :class:`tracking.body_mesh.SkinMesh`.
    """

    def __init__(self, skeleton: Skeleton) -> None:
        missing = [n for n in NEEDED_JOINTS if n not in skeleton.names]
        if missing:
            raise InputError(f"skeleton: the capsule body needs CMU joints; missing {', '.join(missing)}")
        self.skeleton = skeleton
        self.part_names = PART_NAMES
        self.part_joint = np.array([skeleton.index(PART_JOINT_NAMES[b]) for b in PART_NAMES])
        self.scale = float(skeleton.rest_height() / REFERENCE_REST_HEIGHT_M)
        self._build()

    # ------------------------------------------------------------------------------------------ layout
    def _build(self) -> None:
        sk, s = self.skeleton, self.scale
        _, rest = forward_kinematics(sk, np.zeros(6), np.zeros((sk.n_joints, 3)))
        pos = {name: rest[j] for j, name in enumerate(sk.names)}
        part = {name: b for b, name in enumerate(PART_NAMES)}
        x, y, z = np.eye(3)
        cones: list[tuple] = []
        solids: list[tuple] = []
        order: list[tuple[str, int, float]] = []  # (kind, index, blend into the union so far)

        def cone(name, ja, jb, ra, rb, off_a=(0, 0, 0), off_b=(0, 0, 0)) -> None:
            order.append(("cone", len(cones), BLEND_M))
            cones.append((part[name], sk.index(ja), sk.index(jb), np.asarray(off_a, float) * s,
                          np.asarray(off_b, float) * s, ra * s, rb * s))

        def solid(name, joint, centre_world, axes, half, rounding, is_box, blend=BLEND_M) -> None:
            order.append(("solid", len(solids), blend))
            solids.append((part[name], sk.index(joint), np.asarray(centre_world, float) - pos[joint],
                           np.asarray(axes, float), np.asarray(half, float) * s, rounding * s, is_box))

        eye = np.eye(3)
        # Trunk (x lateral, −y forward, z up in the CMU rest pose); offsets from each box's joint, reference size.
        solid("pelvis", "Hips", pos["Hips"] + s * np.array([0.0, -0.02, -0.045]), eye, [0.165, 0.105, 0.095],
              0.07, True)
        solid("abdomen", "Spine", pos["Spine"] + s * np.array([0.0, -0.015, 0.0]), eye, [0.145, 0.095, 0.085],
              0.07, True)
        solid("chest", "Spine1", pos["Spine1"] + s * np.array([0.0, -0.005, -0.01]), eye, [0.165, 0.105, 0.12],
              0.08, True)
        cone("chest", "LeftArm", "RightArm", 0.055, 0.055, (-0.02, 0.0, -0.01), (0.02, 0.0, -0.01))
        cone("head", "Neck1", "Head", 0.055, 0.05)
        solid("head", "Head", pos["Head"] + s * np.array([0.0, -0.015, 0.065]), eye, [0.078, 0.098, 0.112],
              0.0, False)
        for side, lr in (("Left", "left"), ("Right", "right")):
            for name, ja, jb, ra, rb in LIMBS:
                cone(f"{lr}_{name}", side + ja, side + jb, ra, rb)
            # hand: a flat ellipsoid from the wrist towards the index finger
            hand = pos[f"{side}Hand"]
            tip = pos.get(f"{side}HandIndex1", hand)
            if f"{side}HandIndex1" in sk.names:
                end = sk.end_sites[sk.index(f"{side}HandIndex1")]
                tip = tip + (0.0 if np.isnan(end[0]) else end)
            direction = tip - hand
            if np.linalg.norm(direction) < 1e-6:
                direction = hand - pos[f"{side}ForeArm"]
            direction = direction / np.linalg.norm(direction)
            solid(f"{lr}_hand", f"{side}Hand", hand + 0.085 * s * direction, _frame(direction, y),
                  [0.09, 0.045, 0.016], 0.0, False)
            # foot: heel and toes boxes on one sole plane, a midfoot slab along the bone, all on the ankle
            ankle, toe = pos[f"{side}Foot"], pos[f"{side}ToeBase"]
            end = sk.end_sites[sk.index(f"{side}ToeBase")]
            toe_tip = toe + (0.0 if np.isnan(end[0]) else end)
            forward = toe_tip - ankle
            forward = forward - np.dot(forward, z) * z
            forward = forward / np.linalg.norm(forward)
            axes = _frame(forward, x)  # forward, lateral, up (≈ z)
            if axes[2, 2] < 0:
                axes[:, 1:] = -axes[:, 1:]
            t_toe = float(np.dot(toe - ankle, forward)) / s
            t_tip = max(float(np.dot(toe_tip - ankle, forward)) / s, t_toe + 0.04)
            sole = -ANKLE_HEIGHT_M
            boxes = (  # (from, to along forward; height above the sole; half width; rounding), reference size
                (-0.06, 0.04, ANKLE_HEIGHT_M - 0.005, 0.033, 0.025),
                (t_toe - 0.04, t_tip, 0.04, 0.046, 0.014),
            )
            for k, (t0, t1, height, half_w, rnd) in enumerate(boxes):
                centre = ankle + s * (0.5 * (t0 + t1) * forward + (sole + 0.5 * height) * z)
                solid(f"{lr}_foot", f"{side}Foot", centre, axes, [0.5 * (t1 - t0), half_w, 0.5 * height], rnd,
                      True, blend=BLEND_M if k == 0 else FOOT_BLEND_M)
            bone = toe - ankle
            slab = _frame(bone, x)
            if slab[2, 2] < 0:
                slab[:, 1:] = -slab[:, 1:]
            solid(f"{lr}_foot", f"{side}Foot", ankle + 0.5 * bone, slab,
                  [0.5 * np.linalg.norm(bone) / s + 0.02, 0.042, 0.025], 0.018, True, blend=FOOT_BLEND_M)
        c = list(zip(*cones, strict=True))
        self._cones = _Cones(np.array(c[0]), np.array(c[1]), np.array(c[2]), np.stack(c[3]), np.stack(c[4]),
                             np.array(c[5]), np.array(c[6]))
        q = list(zip(*solids, strict=True))
        self._solids = _Solids(np.array(q[0]), np.array(q[1]), np.stack(q[2]), np.stack(q[3]), np.stack(q[4]),
                               np.array(q[5]), np.array(q[6], dtype=bool))
        self._order = tuple(order)

    def to_dict(self) -> dict:
        """A JSON-ready description of the construction (for ``truth/body.json``)."""
        return {"reference_rest_height_m": REFERENCE_REST_HEIGHT_M, "scale": round(self.scale, 6),
                "blend_m": BLEND_M, "foot_blend_m": FOOT_BLEND_M, "ankle_height_m": ANKLE_HEIGHT_M,
                "limb_radii_m": {name: [ra, rb] for name, _, _, ra, rb in LIMBS}}

    # ------------------------------------------------------------------------------------------ posing
    def _posed(self, global_pose: np.ndarray, joint_angles: np.ndarray):
        """World geometry of every primitive in one pose: (cone ends a, b (C, 3)), (solid centres (S, 3),
        axes (S, 3, 3)), and the joint frames (rot (J, 3, 3), pos (J, 3))."""
        rot, pos = forward_kinematics(self.skeleton, np.asarray(global_pose, float), np.asarray(joint_angles, float))
        c, q = self._cones, self._solids
        a = pos[c.joint_a] + np.einsum("cij,cj->ci", rot[c.joint_a], c.offset_a)
        b = pos[c.joint_b] + np.einsum("cij,cj->ci", rot[c.joint_b], c.offset_b)
        centre = pos[q.joint] + np.einsum("cij,cj->ci", rot[q.joint], q.centre)
        axes = rot[q.joint] @ q.axes
        return (a, b), (centre, axes), (rot, pos)

    def _boxes(self, cones, solids, grow: float) -> list[tuple[np.ndarray, np.ndarray]]:
        """World (low, high) corners of each primitive of ``self._order``, grown by ``grow`` metres."""
        (a, b), (centre, axes) = cones, solids
        c, q = self._cones, self._solids
        out = []
        for kind, i, _ in self._order:
            if kind == "cone":
                lo = np.minimum(a[i] - c.radius_a[i], b[i] - c.radius_b[i])
                hi = np.maximum(a[i] + c.radius_a[i], b[i] + c.radius_b[i])
            else:
                ext = np.abs(axes[i]) @ q.half[i]
                lo, hi = centre[i] - ext, centre[i] + ext
            out.append((lo - grow, hi + grow))
        return out

    def _distance_of(self, kind: str, i: int, points: np.ndarray, cones, solids) -> np.ndarray:
        (a, b), (centre, axes) = cones, solids
        if kind == "cone":
            c = self._cones
            return round_cone_distance(points, a[i:i + 1], b[i:i + 1], c.radius_a[i:i + 1], c.radius_b[i:i + 1])[:, 0]
        q = self._solids
        return solid_distance(points, centre[i:i + 1], axes[i:i + 1], q.half[i:i + 1], q.rounding[i:i + 1],
                              q.is_box[i:i + 1])[:, 0]

    def part_distances(self, global_pose: np.ndarray, joint_angles: np.ndarray, points: np.ndarray) -> np.ndarray:
        """(N, B) signed distance (m) of points (N, 3) to each part's nearest primitive (unblended)."""
        cones, solids, _ = self._posed(global_pose, joint_angles)
        return self._part_distances(np.asarray(points, float), cones, solids)

    def _part_distances(self, points, cones, solids) -> np.ndarray:
        (a, b), (centre, axes) = cones, solids
        c, q = self._cones, self._solids
        dc = round_cone_distance(points, a, b, c.radius_a, c.radius_b)
        ds = solid_distance(points, centre, axes, q.half, q.rounding, q.is_box)
        out = np.full((len(points), len(PART_NAMES)), np.inf)
        for d, parts in ((dc, c.part), (ds, q.part)):
            for p in np.unique(parts):
                out[:, p] = np.minimum(out[:, p], d[:, parts == p].min(axis=1))
        return out

    def signed_distance(self, global_pose: np.ndarray, joint_angles: np.ndarray, points: np.ndarray) -> np.ndarray:
        """(N,) signed distance estimate (m, negative inside) of points (N, 3) to the blended skin."""
        cones, solids, _ = self._posed(global_pose, joint_angles)
        points = np.asarray(points, float)
        d = np.full(len(points), np.inf)
        for kind, i, k in self._order:
            d = smooth_min(d, self._distance_of(kind, i, points, cones, solids), k)
        return d

    def sole_heights(self, global_poses: np.ndarray, joint_angles: np.ndarray) -> np.ndarray:
        """(T,) height (m) of the lowest point of either foot's boxes in each frame (exact for rounded boxes:
        centre_z − Σ_k |axis_k,z|·(half_k − rounding) − rounding; the blends lower it by < 1 mm)."""
        q = self._solids
        feet = [PART_NAMES.index("left_foot"), PART_NAMES.index("right_foot")]
        sel = np.flatnonzero(np.isin(q.part, feet))
        rot, pos = forward_kinematics(self.skeleton, np.asarray(global_poses, float), np.asarray(joint_angles, float))
        r = rot[:, q.joint[sel]]                                            # (T, P, 3, 3)
        centre_z = pos[:, q.joint[sel], 2] + np.einsum("tpk,pk->tp", r[:, :, 2, :], q.centre[sel])
        axes_z = np.einsum("tpk,pkl->tpl", r[:, :, 2, :], q.axes[sel])       # z row of the world axes (T, P, 3)
        inner = q.half[sel] - q.rounding[sel][:, None]
        low = centre_z - np.einsum("tpl,pl->tp", np.abs(axes_z), inner) - q.rounding[sel][None]
        return low.min(axis=1)

    # ------------------------------------------------------------------------------------------ skin
    def skin_mesh(self, global_pose: np.ndarray, joint_angles: np.ndarray, *, voxel_m: float = 0.01) -> SkinMesh:
        """The skin (zero level set of the blended distance) as a triangle mesh, marching cubes at ``voxel_m``."""
        from skimage.measure import marching_cubes

        if not voxel_m > 0:
            raise InputError(f"voxel_m: expected a positive size in metres, found {voxel_m!r}")
        cones, solids, (rot, pos) = self._posed(global_pose, joint_angles)
        grow = BLEND_M + 3 * voxel_m
        boxes = self._boxes(cones, solids, grow)
        origin = np.min([lo for lo, _ in boxes], axis=0) - voxel_m
        top = np.max([hi for _, hi in boxes], axis=0) + voxel_m
        shape = np.ceil((top - origin) / voxel_m).astype(int) + 1
        field = np.full(tuple(shape), grow)
        for (kind, i, k), (lo, hi) in zip(self._order, boxes, strict=True):
            i0 = np.maximum(np.floor((lo - origin) / voxel_m).astype(int), 0)
            i1 = np.minimum(np.ceil((hi - origin) / voxel_m).astype(int) + 1, shape)
            axes = [origin[d] + voxel_m * np.arange(i0[d], i1[d]) for d in range(3)]
            grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
            d = self._distance_of(kind, i, grid, cones, solids).reshape(tuple(i1 - i0))
            sub = field[i0[0]:i1[0], i0[1]:i1[1], i0[2]:i1[2]]
            sub[...] = smooth_min(sub, d, k)
        verts, faces, normals, _ = marching_cubes(field, level=0.0, spacing=(voxel_m,) * 3)
        verts = verts + origin
        # skimage's normals point towards lower values (inside here): flip them outwards (the tests check)
        normals = -normals / np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-12)
        tri = verts[faces]
        face_n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        if np.einsum("tk,tk->", face_n, normals[faces].sum(axis=1)) < 0:
            faces = faces[:, ::-1]
        part = np.argmin(self._part_distances(verts, cones, solids), axis=1)
        rb, pb = rot[self.part_joint[part]], pos[self.part_joint[part]]
        local = (rb.transpose(0, 2, 1) @ (verts - pb)[:, :, None])[:, :, 0]
        return SkinMesh(vertices=verts, triangles=np.ascontiguousarray(faces), normals=normals,
                        vertex_part=part, vertex_local=local)

    def rest_height(self, voxel_m: float = 0.01) -> float:
        """Height (m) of the skin in the rest pose, soles to crown."""
        skin = self.skin_mesh(np.zeros(6), np.zeros((self.skeleton.n_joints, 3)), voxel_m=voxel_m)
        return float(np.ptp(skin.vertices[:, 2]))
