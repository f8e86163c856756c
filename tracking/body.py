"""The articulated soft-object body: field (Eq. 2), attachment (Eq. 3), the objective Eq. 4 and its Jacobian.

Field
-----
Primitive i (an ellipsoid with radii r_i, riding on joint j_i; layout in :mod:`tracking.body_shape`) maps a
world point X to its scaled coordinates ``u_i = diag(1/r_i) A_iᵀ (R_jᵀ (X − p_j) − c_i)`` (R_j, p_j the
joint's world rotation and position from forward kinematics, c_i, A_i the centre and axes in the bone
frame). Its algebraic distance is ``d_i = |u_i|² − 1`` (0 on the ellipsoid, −1 at its centre) and its field

    f_i(X) = b_i · exp(−a_i · d_i(X)),    b_i = C,    a_i = sharpness · r̄_i / 2,

with r̄_i the mean of the two smaller radii. So an isolated primitive's level set f_i = C is exactly its
ellipsoid, and the field's gradient there is |∇f_i| ≈ C · sharpness (the same on thin and thick parts,
``BodyShape.field_sharpness_per_m``, default 60 /m): near the skin, ``(f − C) / (C·sharpness)`` is about
the depth below the skin in metres. Part b's field is the sum over its primitives, f^b = Σ f_i (Eq. 2);
primitives of one part blend, parts do not. The level is C = 1 (:attr:`BodyModel.level`).

Attachment (Eq. 3): X goes to argmin_b |f^b(X) − C|. It is an outlier (−1) when it lies more than
``max_distance_m`` outside every part. The metric distance to part b is estimated as the smallest radial
distance to its ellipsoids, ``|q_i| (1 − 1/|u_i|)`` with q_i = r_i ⊙ u_i (exact for spheres and along
principal axes, an overestimate elsewhere; negative inside), so points inside the body are never outliers.
:meth:`BodyModel.attach` evaluates every primitive's exponent −a_i d_i as one quadratic polynomial of the
point (one small matrix product per block of points), and needs the radial distance only for the points
that are not provably within ``max_distance_m`` of some ellipsoid (see ``BodyModel._attach_form``).

Residual along the line of sight (beyond the paper)
---------------------------------------------------
Stereo measures a point's range along its ray from the camera; its noise lies along that ray (σ of several
centimetres at 4–7 m). Fitting f − C, a function of the distance to the skin, to such points is biased: on a
convex part a point pushed outwards along its ray lies farther from the skin than one pushed inwards as far,
and Eq. 3 hands points more than ln 2/sharpness inside a part to another part's near-zero field, while points
as far outside stay and pull. Both draw the body towards the camera (a 6 cm cylinder under 4 cm of ray noise:
31 mm; the tracked legs: 19–22 mm). Given the point the ranges were measured from,
:meth:`BodyModel._ray_terms` measures each cloud point along its own ray instead: Δ = ρ − t*, ρ its range and
t* where the ray enters the skin of its part (Eq. 2's level set, by one quadratic per ray and a few Newton
steps), with the residual C·k·σ_r·tanh(Δ/σ_r) (k the sharpness, σ_r = 1/k): f − C near the skin, odd in Δ,
bounded both ways. Such points are attached to the part they lie inside when they lie inside one (the
highest field, ``prefer_inside`` of :meth:`BodyModel.attach_frames`; outside, that is the part nearest C, as
Eq. 3), and their residual stays bounded however deep. A point whose ray misses its part or grazes it (cos
< :data:`RAY_MIN_COSINE` against the skin's normal) keeps f − C, bounded alike (:meth:`BodyModel._bounded`).
A body may also carry a range bias by obliquity (``BodyModel.sight_bias``, :func:`fit_sight_bias`): where a
stereo rig ranges skin seen obliquely too far (or too near), Δ is measured from the skin moved back by the
bias b(cos) at the crossing's obliquity, Δ − b. Each point's b is fixed when it is attached
(:meth:`BodyModel.sight_offsets_frames`, and :meth:`BodyModel.attached_costs` at the poses it attaches at)
and held until the next attachment, as the attachment is, so the residual's derivative stays exact; a
``sight`` argument (origin, mask) may carry those offsets (N,) as a third element.

Jacobian
--------
Moving DOF k moves every descendant bone by the screw ``dP/dθ_k = ω_k × (P − c_k)`` (world axis ω_k,
centre c_k; :func:`tracking.skeleton.dof_axes`). A data point X is fixed in the world, so relative to the
bone it moves the other way and, with g = ∇_X f^b(X),

    ∂f^b/∂θ_k = −g · (ω_k × (X − c_k)) = [g, X × g] · [ω_k × c_k, −ω_k],     ∂f^b/∂t = −g.

Each point therefore needs only its field gradient g (3) and moment X × g (3); each DOF a 6-vector twist;
the Jacobian is one (n, 6) @ (6, K) product masked by "DOF k is an ancestor of the point's part" — the
O(log ndof)-times-F cost of the paper's §4.4 in practice (see ``benchmarks/objective.py``). A point is
only evaluated against the primitives of the part it is attached to. The chain rule to the motion model's
μ and α (Eq. 9) is ``J_dofs @ ∂θ/∂(μ, α)``, done by :mod:`tracking.problem`.
"""

from __future__ import annotations

import copy
import functools
import math

import numpy as np

from stereo.errors import InputError
from tracking.body_frames import FramePoints, _Blocks, _segment_groups, _segment_rows
from tracking.body_mesh import SkinMesh, marching_cubes_skin, sample_mesh
from tracking.body_shape import PART_JOINT_NAMES, PART_NAMES, BodyShape, build_primitives
from tracking.skeleton import Skeleton

__all__ = ["PART_NAMES", "BodyModel", "BodyShape", "FramePoints", "SkinMesh", "robust_weights"]


def _skew(v: np.ndarray) -> np.ndarray:
    """(..., 3) → (..., 3, 3) cross-product matrices."""
    out = np.zeros(v.shape[:-1] + (3, 3))
    out[..., 0, 1], out[..., 0, 2], out[..., 1, 2] = -v[..., 2], v[..., 1], -v[..., 0]
    out[..., 1, 0], out[..., 2, 0], out[..., 2, 1] = v[..., 2], -v[..., 1], v[..., 0]
    return out


def _root_rotation(g: np.ndarray) -> np.ndarray:
    """R_z R_y R_x (3, 3) of a global pose g (6,) (angles g[3:], radians)."""
    cx, sx, cy, sy, cz, sz = (math.cos(g[3]), math.sin(g[3]), math.cos(g[4]), math.sin(g[4]),
                              math.cos(g[5]), math.sin(g[5]))
    return np.array([[cz * cy, cz * sy * sx - sz * cx, cz * sy * cx + sz * sx],
                     [sz * cy, sz * sy * sx + cz * cx, sz * sy * cx - cz * sx],
                     [-sy, cy * sx, cy * cx]])


_SINGLE_THREAD_MNK = 2**18
_FLOAT32_POINTS = 512  # BodyModel._attach_points: float32 from this many points (see _float32_points)
_FIELD_CHUNK = 8192  # BodyModel._attached_field: points per pass (8192–16384 are fastest here)
_FRAMES_PASS_POINTS = 1 << 15  # frame-batched kernels: whole segments up to about this many points per pass
RAY_SATURATION = 1.0  # the residual along the ray saturates at this many 1/sharpness (BodyModel._ray_terms)
RAY_MIN_COSINE = 0.3  # rays more grazing than this keep f − C
RAY_NEWTON_STEPS = 4  # from the dominant ellipsoid's crossing onto the part's skin
# fit_sight_bias: the obliquity bins (cos at the crossing) and the fewest points a bin needs
SIGHT_BIAS_BINS = (0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0)
SIGHT_BIAS_MIN_POINTS = 200


def _thin_matmul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a (n, k) @ b (k, m) in row blocks small enough (n·k·m ≤ 2¹⁸) that OpenBLAS runs each block on one
    thread: for these thin products its threads cost more than they save, and on a shared 2-core machine
    a threaded GEMM that waits for a busy core can be ten times slower."""
    rows = max(64, _SINGLE_THREAD_MNK // max(1, a.shape[1] * b.shape[1]))
    if len(a) <= rows:
        return a @ b
    out = np.empty((len(a), b.shape[1]))
    for i in range(0, len(a), rows):
        np.matmul(a[i:i + rows], b, out=out[i:i + rows])
    return out


def robust_weights(residuals: np.ndarray, scale: float, kind: str = "geman_mcclure") -> np.ndarray:
    """Multipliers w (n,) for the residuals (pass as ``weights``) so that Σ (w r)² is, at the current
    residuals, an iteratively reweighted form of a robust cost (IRLS).

    kind: ``"geman_mcclure"`` (ρ = r²/(r² + σ²): w = σ² / (r² + σ²)) or ``"huber"`` (w = 1 inside σ,
    √(σ/|r|) outside). scale σ is in field units (≈ C·sharpness·metres near the skin).
    """
    r = np.asarray(residuals, dtype=float)
    if not scale > 0:
        raise InputError(f"robust_weights: scale must be positive, found {scale!r}")
    if kind == "geman_mcclure":
        return scale**2 / (r**2 + scale**2)
    if kind == "huber":
        a = np.abs(r)
        return np.where(a <= scale, 1.0, np.sqrt(scale / np.maximum(a, scale)))
    raise InputError(f"robust_weights: kind must be 'geman_mcclure' or 'huber', found {kind!r}")


def fit_sight_bias(deltas: np.ndarray, cosines: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """The range bias by obliquity of a sequence's clouds (module docstring, "Residual along the line of
    sight"): from the residuals Δ (n,) (metres behind the skin along the ray) of points whose ray crosses their
    part cleanly and the cosines (n,) of the skin's normal to the ray there, the median Δ of each bin of
    :data:`SIGHT_BIAS_BINS` (at its points' median cosine) less that of the frontal bin (a common offset is
    the body's position, not a bias). Returns (cosines (K,), offsets (K,)) to interpolate, or None when fewer
    than two bins have :data:`SIGHT_BIAS_MIN_POINTS` points."""
    knots, values = [], []
    for lo, hi in zip(SIGHT_BIAS_BINS[:-1], SIGHT_BIAS_BINS[1:], strict=True):
        sel = (cosines >= lo) & ((cosines < hi) | (hi == SIGHT_BIAS_BINS[-1]))
        if np.count_nonzero(sel) >= SIGHT_BIAS_MIN_POINTS:
            knots.append(float(np.median(cosines[sel])))
            values.append(float(np.median(deltas[sel])))
    if len(knots) < 2:
        return None
    values = np.asarray(values)
    return np.asarray(knots), values - values[-1]


def _sight_rows(sight: tuple | None, rows) -> tuple | None:
    """``sight`` (origin, mask (N,)[, offsets (N,)]) for the points ``rows`` of its N."""
    return None if sight is None else (sight[0],) + tuple(None if v is None else v[rows] for v in sight[1:])


def _sight_offsets(sight: tuple | None) -> np.ndarray | None:
    """The held offsets (N,) a ``sight`` argument carries, or None."""
    return sight[2] if sight is not None and len(sight) > 2 and sight[2] is not None else None


@functools.cache
def _float32_points() -> int | float:
    """The segment size from which the attachment runs in float32: ``_FLOAT32_POINTS`` where this machine's
    float32 matrix products give every column the same bits whatever the width of the product (OpenBLAS's
    float64 kernels do; its float32 kernels do on some processors and not on others, e.g. its Haswell kernels
    on an AMD EPYC of 2026-12), else never (float64 throughout). A frame's attachment must not depend on the
    frames it is evaluated with (:meth:`BodyModel._attach_segments`), or the results would depend on how the
    frames are shared out between processes. Probed once, on products of the attachment's shapes."""
    rng = np.random.default_rng(0)
    for rows, inner in ((28, 10), (16, 28)):
        a = rng.standard_normal((rows, inner)).astype(np.float32)
        b = rng.standard_normal((inner, 1024)).astype(np.float32)
        whole = a @ b
        for width in (4, 16, 32, 256, 512):
            parts = np.concatenate([a @ b[:, i:i + width] for i in range(0, b.shape[1], width)], axis=1)
            if not np.array_equal(parts, whole):
                return math.inf
    return _FLOAT32_POINTS


class BodyModel:
    """Soft-object body dressed on a skeleton (paper §3.1).

    Attributes: ``skeleton``; ``shape`` (:class:`BodyShape`); ``level`` C; ``part_names`` (B,);
    ``part_joint`` (B,) the skeleton joint each part rides on; ``primitives`` (layout in bone frames).
    Every method takes ``global_pose`` (6,) = (tx, ty, tz m, θx, θy, θz rad) and ``joint_angles`` (J, 3)
    radians in ``skeleton.orders``; points are (N, 3) metres, world frame.
    """

    def __init__(self, skeleton: Skeleton, shape: BodyShape | None = None) -> None:
        self.level = 1.0
        # the clouds' range bias by obliquity (cosines (K,), metres (K,), fit_sight_bias), or None
        self.sight_bias: tuple[np.ndarray, np.ndarray] | None = None
        self._fk_cache_size = 256
        self.part_names = PART_NAMES
        self.part_joint = np.array([skeleton.index(PART_JOINT_NAMES[b]) for b in PART_NAMES])
        self._dof_cache: dict[bytes, np.ndarray] = {}
        # kinematics: only the joints that carry parts and their ancestors
        n_joints = skeleton.n_joints
        anc = skeleton.ancestors_mask()
        anc[0, :] = False  # the root's own angles are ignored by forward kinematics
        self._anc_part = anc[:, self.part_joint]  # (J, B): DOFs of joint j move part b
        anc_full = skeleton.ancestors_mask()
        needed = anc_full[:, self.part_joint].any(axis=1)
        self._needed_joints = np.flatnonzero(needed)
        # forward kinematics by pointer jumping over the needed joints (compact indices 0..K−1, K = an
        # identity): after step s, joint k holds the product of the 2^(s+1) transforms ending at it
        n_needed = len(self._needed_joints)
        compact = np.full(n_joints, n_needed)
        compact[self._needed_joints] = np.arange(n_needed)
        ptr = np.append(compact[np.maximum(skeleton.parents[self._needed_joints], 0)], n_needed)
        ptr[compact[0]] = n_needed
        self._fk_steps: list[np.ndarray] = []
        while (ptr[:n_needed] != n_needed).any():
            self._fk_steps.append(ptr)
            ptr = ptr[ptr]
        order_axes = np.array([["XYZ".index(c) for c in o] for o in skeleton.orders])  # (J, 3)
        self._order_axes = order_axes
        eye = np.eye(3)
        self._k1 = _skew(eye[order_axes])  # (J, 3 slots, 3, 3)
        self._k2 = self._k1 @ self._k1
        self._rodrigues_base = eye + self._k2  # R = (I + K²) + sin θ K − cos θ K²
        self._neg_k2 = -self._k2
        self._parent0 = np.maximum(skeleton.parents, 0)
        self._set_geometry(skeleton, shape if shape is not None else BodyShape.default())

    def __getstate__(self) -> dict:
        """Pickled without its caches (a body sent to a worker process, :mod:`tracking.parallel`, would carry
        up to 256 poses' kinematics); they refill on use."""
        state = self.__dict__.copy()
        for name in state:
            if name.endswith("_cache") or name == "_rigid_forms":  # every cache is a dict named so
                state[name] = {}
        return state

    def _set_geometry(self, skeleton: Skeleton, shape: BodyShape) -> None:
        """Everything that depends on the bone lengths and the girths (not on the tree): the primitives and
        their constants, the forward-kinematics template; the caches emptied."""
        self.skeleton = skeleton
        self.shape = shape
        self._fk_cache: dict[bytes, tuple] = {}
        self._frames_cache: dict[bytes, tuple] = {}  # _kinematics_frames: the last batch of poses
        self._attach_cache: dict[float, tuple[np.ndarray, np.ndarray]] = {}
        self._rigid_forms: dict[bytes, tuple] = {}
        prims = build_primitives(skeleton, self.shape)
        self.primitives = prims
        n_prim, n_parts = len(prims.part), len(PART_NAMES)
        self._n_prim = n_prim
        radii = prims.radii
        rbar = 0.5 * (np.sort(radii, axis=1)[:, :2]).sum(axis=1)
        # per-primitive constants, with a dummy primitive at index n_prim (b = 0: no field)
        self._a = np.append(0.5 * self.shape.field_sharpness_per_m * rbar, 0.0)
        self._b = np.append(np.full(n_prim, self.level), 0.0)
        self._scaled_axes = prims.axes.transpose(0, 2, 1) / radii[:, :, None]  # diag(1/r) Aᵀ
        counts = np.bincount(prims.part, minlength=n_parts)
        slots = np.full((n_parts, counts.max()), n_prim)
        for b in range(n_parts):
            slots[b, : counts[b]] = np.flatnonzero(prims.part == b)
        self._slots = slots
        self._part_of_prim = np.zeros((n_prim, n_parts))
        self._part_of_prim[np.arange(n_prim), prims.part] = 1.0
        # attachment: ρ_i² = (X − o_i)ᵀ M_i (X − o_i) with M_i = R_j A_i diag(1/r_i²) A_iᵀ R_jᵀ
        metric_bone = (prims.axes / radii[:, None, :] ** 2) @ prims.axes.transpose(0, 2, 1)
        self._metric_bone_a = -self._a[:-1, None, None] * metric_bone  # −a_i A_i diag(1/r_i²) A_iᵀ
        self._upper = np.array([0, 4, 8, 1, 2, 5])  # (0,0), (1,1), (2,2), (0,1), (0,2), (1,2) of a 3×3
        self._upper_factor = np.array([1.0, 1.0, 1.0, 2.0, 2.0, 2.0])
        self._r_max = radii.max(axis=1)
        self._inv_a = 1.0 / self._a[:-1]
        # Eq. 2 per primitive as exp(a_i + ln b_i − |√a_i u_i|²); the dummy's exp(−700) ≈ 10⁻³⁰⁴ is below any
        # sum's rounding and, unlike ln 0 = −∞ (or anything under −708), on numpy's fast path for exp: the
        # same tracks to the printed digit over the nine benchmark sequences, 2–4 % less CPU time
        self._sqrt_a_scaled_axes = self._scaled_axes * np.sqrt(self._a[:-1])[:, None, None]
        self._log_b_plus_a = np.full(n_prim + 1, -700.0)
        self._log_b_plus_a[:-1] = np.log(self._b[:-1]) + self._a[:-1]
        n_needed = len(self._needed_joints)
        self._fk_template = np.zeros((n_needed + 1, 4, 4))  # local homogeneous transforms [R_local, offset]
        self._fk_template[:, 3, 3] = 1.0
        self._fk_template[n_needed, :3, :3] = np.eye(3)
        self._fk_template[:n_needed, :3, 3] = skeleton.offsets[self._needed_joints]

    def with_sight_bias(self, bias: tuple[np.ndarray, np.ndarray] | None) -> BodyModel:
        """This body (its geometry shared) measuring the points along their lines of sight against the skin moved
        back by ``bias`` (:func:`fit_sight_bias`; None: none)."""
        out = copy.copy(self)
        out.sight_bias = bias
        return out

    def with_empty_caches(self, poses: int | None = None) -> BodyModel:
        """This body (its geometry shared, not copied) with empty caches, its kinematics cache holding at most
        ``poses`` poses (default: as this one's)."""
        out = copy.copy(self)  # copied by __getstate__: the caches start empty
        if poses is not None:
            out._fk_cache_size = max(int(poses), 2)
        return out

    def resized(self, skeleton: Skeleton, shape: BodyShape) -> BodyModel:
        """This body on ``skeleton`` (the same tree, other bone lengths) with girths ``shape``: equal to
        ``BodyModel(skeleton, shape)``, without redoing the tree's tables (for fits of the proportions)."""
        same_tree = (skeleton.names == self.skeleton.names and skeleton.orders == self.skeleton.orders
                     and np.array_equal(skeleton.parents, self.skeleton.parents))
        if not same_tree:
            return BodyModel(skeleton, shape)
        out = copy.copy(self)
        out._dof_cache = dict(self._dof_cache)
        out._set_geometry(skeleton, shape)
        return out

    # ---------------------------------------------------------------- kinematics
    def relevant_dofs(self) -> list[tuple[int, int]]:
        """Every (joint, slot) whose angle moves some part: all three slots of the part joints and their
        ancestors, the root excluded (it moves through the global pose)."""
        js = [j for j in self._needed_joints if j != 0]
        return [(int(j), s) for j in js for s in range(3)]

    def _kinematics(self, global_pose: np.ndarray, joint_angles: np.ndarray):
        """World rotations (J,3,3) and positions (J,3) of the needed joints (zeros elsewhere), the root's
        rotation factors, and the per-joint partial products needed for DOF axes.

        The last results are kept (keyed by the exact pose bytes): an optimiser evaluates one pose several
        times (attachment, residuals, Jacobian).
        """
        key = global_pose.tobytes() + joint_angles.tobytes()
        hit = self._fk_cache.get(key)
        if hit is not None:
            return hit
        out = self._kinematics_uncached(global_pose, joint_angles)
        if len(self._fk_cache) >= self._fk_cache_size:
            self._fk_cache.pop(next(iter(self._fk_cache)))
        self._fk_cache[key] = out
        return out

    def _kinematics_uncached(self, global_pose: np.ndarray, joint_angles: np.ndarray):
        """Forward kinematics of the needed joints (see :meth:`_kinematics`) of one pose; as
        :meth:`_kinematics_many` with scalar trigonometry for the root (a third faster for one pose).

        The root's rotation R_z R_y R_x and its factors come from scalar trigonometry; each joint slot's
        rotation from Rodrigues' formula (I + K²) + sin θ K − cos θ K² with the slot's constant axis
        matrix K; the world transforms by ⌈log₂ depth⌉ pointer-jumping steps over stacked 4×4 homogeneous
        transforms (three steps for the CMU tree) instead of one step per tree level.
        """
        g = global_pose
        cx, sx, cy, sy, cz, sz = (math.cos(g[3]), math.sin(g[3]), math.cos(g[4]), math.sin(g[4]),
                                  math.cos(g[5]), math.sin(g[5]))
        czy, szy = cz * sy, sz * sy
        root = np.array([[[cz, -sz, 0.0], [sz, cz, 0.0], [0.0, 0.0, 1.0]],  # R_z
                         [[cz * cy, -sz, czy], [sz * cy, cz, szy], [-sy, 0.0, cy]],  # R_z R_y
                         [[cz * cy, czy * sx - sz * cx, czy * cx + sz * sx],  # R_z R_y R_x
                          [sz * cy, szy * sx + cz * cx, szy * cx - cz * sx],
                          [-sy, cy * sx, cy * cx]]])
        e = np.sin(joint_angles)[:, :, None, None] * self._k1  # (J, 3, 3, 3): Rodrigues per slot
        e += np.cos(joint_angles)[:, :, None, None] * self._neg_k2
        e += self._rodrigues_base
        e01 = e[:, 0] @ e[:, 1]
        needed = self._needed_joints
        k = len(needed)
        t = self._fk_template.copy()
        np.matmul(e01[needed], e[needed, 2], out=t[:k, :3, :3])
        t[0, :3, :3] = root[2]
        t[0, :3, 3] = g[:3] + self.skeleton.offsets[0]
        for ptr in self._fk_steps:
            t = t[ptr] @ t
        n = self.skeleton.n_joints
        rot = np.zeros((n, 3, 3))
        pos = np.zeros((n, 3))
        rot[needed] = t[:k, :3, :3]
        pos[needed] = t[:k, :3, 3]
        return rot, pos, (root[0], root[1]), (e[:, 0], e01)

    def prefetch_kinematics(self, global_poses: np.ndarray, joint_angles: np.ndarray, *, minimum: int = 2) -> None:
        """Forward kinematics of T poses, G (T, 6) and Θ (T, J, 3), in one vectorised pass, kept for the
        calls that follow (a sequence problem evaluates every frame at each new x). Fewer than ``minimum``
        poses not yet kept are left to the one-pose path (a third faster); 1: every pose by the vectorised
        pass (the same arithmetic whatever poses come with it, :class:`tracking.frame_terms.FrameTerms`)."""
        g = np.asarray(global_poses, dtype=float)
        a = np.asarray(joint_angles, dtype=float)
        keys = [g[t].tobytes() + a[t].tobytes() for t in range(len(g))]
        todo = [t for t, key in enumerate(keys) if key not in self._fk_cache]
        if not todo or len(todo) < minimum or len(todo) > self._fk_cache_size // 2:
            return
        rot, pos, (rz, rzy), (e0, e01) = self._kinematics_many(g[todo], a[todo])
        for i, t in enumerate(todo):
            if len(self._fk_cache) >= self._fk_cache_size:
                self._fk_cache.pop(next(iter(self._fk_cache)))
            self._fk_cache[keys[t]] = (rot[i], pos[i], (rz[i], rzy[i]), (e0[i], e01[i]))

    def _kinematics_frames(self, global_poses: np.ndarray, joint_angles: np.ndarray):
        """:meth:`_kinematics` of T poses (T, 6), (T, J, 3), stacked: rotations (T, J, 3, 3), positions
        (T, J, 3), the root's factors ((T, 3, 3), (T, 3, 3)) and the partial products ((T, J, 3, 3) ×2), the same
        values as one call per pose (computed by :meth:`prefetch_kinematics`, kept in the cache)."""
        if len(global_poses) == 1:
            rot, pos, (rz, rzy), (e0, e01) = self._kinematics(global_poses[0], joint_angles[0])
            return rot[None], pos[None], (rz[None], rzy[None]), (e0[None], e01[None])
        key = global_poses.tobytes() + joint_angles.tobytes()  # a sequence problem asks for the same T poses
        hit = self._frames_cache.get(key)  # several times per x (merit, reattach, normal equations)
        if hit is not None:
            return hit
        self.prefetch_kinematics(global_poses, joint_angles)
        kin = [self._kinematics(g, a) for g, a in zip(global_poses, joint_angles, strict=True)]
        out = (np.stack([k[0] for k in kin]), np.stack([k[1] for k in kin]),
               (np.stack([k[2][0] for k in kin]), np.stack([k[2][1] for k in kin])),
               (np.stack([k[3][0] for k in kin]), np.stack([k[3][1] for k in kin])))
        self._frames_cache.clear()  # one batch: ~20 kB a pose, and the merit's last x is the one accepted
        self._frames_cache[key] = out
        return out

    def _kinematics_many(self, global_poses: np.ndarray, joint_angles: np.ndarray):
        """Forward kinematics of T poses (T, 6), (T, J, 3): rotations (T, J, 3, 3), positions (T, J, 3) of
        the needed joints (zeros elsewhere), the root's factors R_z, R_z R_y (T, 3, 3) each, and each joint's
        E_0 and E_0 E_1 (T, J, 3, 3) each.

        The root's rotation R_z R_y R_x and its factors come from its angles' sines and cosines; each joint
        slot's rotation from Rodrigues' formula (I + K²) + sin θ K − cos θ K² with the slot's constant axis
        matrix K; the world transforms by ⌈log₂ depth⌉ pointer-jumping steps over stacked 4×4 homogeneous
        transforms (three steps for the CMU tree) instead of one step per tree level.
        """
        g = global_poses
        n_poses = len(g)
        cx, cy, cz = np.cos(g[:, 3:]).T
        sx, sy, sz = np.sin(g[:, 3:]).T
        czy, szy = cz * sy, sz * sy
        rz = np.zeros((n_poses, 3, 3))
        rz[:, 0, 0], rz[:, 0, 1], rz[:, 1, 0], rz[:, 1, 1], rz[:, 2, 2] = cz, -sz, sz, cz, 1.0
        rzy = np.empty((n_poses, 3, 3))
        rzy[:, 0, 0], rzy[:, 0, 1], rzy[:, 0, 2] = cz * cy, -sz, czy
        rzy[:, 1, 0], rzy[:, 1, 1], rzy[:, 1, 2] = sz * cy, cz, szy
        rzy[:, 2, 0], rzy[:, 2, 1], rzy[:, 2, 2] = -sy, 0.0, cy
        needed = self._needed_joints
        k = len(needed)
        t = np.repeat(self._fk_template[None], n_poses, axis=0)
        rzyx = t[:, 0, :3, :3]  # R_z R_y R_x
        rzyx[:, 0, 0], rzyx[:, 0, 1], rzyx[:, 0, 2] = cz * cy, czy * sx - sz * cx, czy * cx + sz * sx
        rzyx[:, 1, 0], rzyx[:, 1, 1], rzyx[:, 1, 2] = sz * cy, szy * sx + cz * cx, szy * cx - cz * sx
        rzyx[:, 2, 0], rzyx[:, 2, 1], rzyx[:, 2, 2] = -sy, cy * sx, cy * cx
        e = np.sin(joint_angles)[..., None, None] * self._k1  # (T, J, 3, 3, 3): Rodrigues per slot
        e += np.cos(joint_angles)[..., None, None] * self._neg_k2
        e += self._rodrigues_base
        e01 = e[:, :, 0] @ e[:, :, 1]
        rest = needed[1:]  # the root (compact index 0) turns by G, not by its own angles
        np.matmul(e01[:, rest], e[:, rest, 2], out=t[:, 1:k, :3, :3])
        t[:, 0, :3, 3] = g[:, :3] + self.skeleton.offsets[0]
        for ptr in self._fk_steps:
            t = t[:, ptr] @ t
        n = self.skeleton.n_joints
        rot = np.zeros((n_poses, n, 3, 3))
        pos = np.zeros((n_poses, n, 3))
        rot[:, needed] = t[:, :k, :3, :3]
        pos[:, needed] = t[:, :k, :3, 3]
        return rot, pos, (rz, rzy), (e[:, :, 0], e01)

    def _dof_twists(self, rot, pos, factors, partial, dofs: np.ndarray) -> np.ndarray:
        """(T, 6, 3 + K) twists [ω × c; −ω] of θx, θy, θz of G then of each (joint, slot) in ``dofs``, for T
        poses (the stacked kinematics of :meth:`_kinematics_frames`).

        Slot s of joint j turns about the world axis ω = R_parent · (E_0 ⋯ E_{s−1}) e_axis through the
        joint's position c (:func:`tracking.skeleton.dof_axes`)."""
        rz, rzy = factors
        e0, e01 = partial
        j, slot = dofs[:, 0], dofs[:, 1]
        ax = self._order_axes[j, slot]
        n_poses, k = len(rot), len(dofs)
        before = np.empty((n_poses, e0.shape[1], 3, 3, 3))  # (T, J, slot, 3, 3): the product of the slots before
        before[:, :, 0] = np.eye(3)
        before[:, :, 1] = e0
        before[:, :, 2] = e01
        omega = np.empty((n_poses, 3 + k, 3))
        omega[:, 0], omega[:, 1], omega[:, 2] = rzy[:, :, 0], rz[:, :, 1], (0.0, 0.0, 1.0)
        column = before.transpose(0, 1, 2, 4, 3)[:, j, slot, ax]  # (T, K, 3): column ax of the product
        np.matmul(rot[:, self._parent0[j]], column[..., None], out=omega[:, 3:, :, None])
        centre = np.empty((n_poses, 3 + k, 3))
        centre[:, :3] = pos[:, :1]
        centre[:, 3:] = pos[:, j]
        o, c = omega.transpose(2, 0, 1), centre.transpose(2, 0, 1)  # (3, T, 3 + K)
        out = np.empty((n_poses, 6, 3 + k))
        np.multiply(o[1], c[2], out=out[:, 0])
        out[:, 0] -= o[2] * c[1]
        np.multiply(o[2], c[0], out=out[:, 1])
        out[:, 1] -= o[0] * c[2]
        np.multiply(o[0], c[1], out=out[:, 2])
        out[:, 2] -= o[1] * c[0]
        np.negative(o.transpose(1, 0, 2), out=out[:, 3:])
        return out

    def _prim_transforms(self, rot: np.ndarray, pos: np.ndarray):
        """Per primitive (with the dummy last): S (P+1, 3, 3) world → scaled coordinates, and S·o (P+1, 3)."""
        pj = self.primitives.joint
        rj = rot[pj]
        s = np.zeros((self._n_prim + 1, 3, 3))
        s[:-1] = self._scaled_axes @ rj.transpose(0, 2, 1)
        origin = pos[pj] + (rj @ self.primitives.centres[:, :, None])[:, :, 0]
        so = np.zeros((self._n_prim + 1, 3))
        so[:-1] = (s[:-1] @ origin[:, :, None])[:, :, 0]
        return s, so

    # ---------------------------------------------------------------- validation
    def _check(self, global_pose, joint_angles, points, attachment=None):
        g = np.asarray(global_pose, dtype=float)
        a = np.asarray(joint_angles, dtype=float)
        x = np.asarray(points, dtype=float)
        if g.shape != (6,):
            raise InputError(f"global_pose: expected shape (6,), found {g.shape}")
        if a.shape != (self.skeleton.n_joints, 3):
            raise InputError(f"joint_angles: expected shape ({self.skeleton.n_joints}, 3), found {a.shape}")
        if x.ndim != 2 or x.shape[1] != 3:
            raise InputError(f"points: expected shape (N, 3), found {x.shape}")
        if attachment is None:
            return g, a, x
        return g, a, x, self._check_attachment(attachment, len(x))

    # ---------------------------------------------------------------- Eq. 2 and 3
    def part_fields(self, global_pose: np.ndarray, joint_angles: np.ndarray, points: np.ndarray) -> np.ndarray:
        """f^b(X) of every part at every point (Eq. 2): (N, B), field units (C on the skin)."""
        g, a, x = self._check(global_pose, joint_angles, points)
        rot, pos, _, _ = self._kinematics(g, a)
        return self._fields_and_distances(x, rot, pos)[0]

    def _attach_constants(self, max_distance_m: float) -> tuple[np.ndarray, np.ndarray]:
        """Pose-independent parts of :meth:`_attach_form` for one ``max_distance_m``: the constant terms
        a_i + s_i (P,) and the part weights b_i exp(−s_i) (P, B). Kept for the last few distances."""
        hit = self._attach_cache.get(max_distance_m)
        if hit is not None:
            return hit
        a = self._a[:-1]
        t_in = (1.0 + max_distance_m / self._r_max) ** 2 * (1.0 - 1e-9)
        shift = np.minimum(a * (t_in - 1.0), 30.0)
        out = (a + shift, (self._b[:-1] * np.exp(-shift))[:, None] * self._part_of_prim)
        if len(self._attach_cache) >= 8:
            self._attach_cache.pop(next(iter(self._attach_cache)))
        self._attach_cache[max_distance_m] = out
        return out

    def _attach_form(self, rot: np.ndarray, pos: np.ndarray,
                     max_distance_m: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The exponents of Eq. 2 as one linear map of quadratic features of the point, for :meth:`_attach_points`.

        With Y = X − p_root and d_i = o_i − p_root (o_i the primitive's world centre), ρ_i² = |u_i|² =
        (Y − d_i)ᵀ M_i (Y − d_i), M_i = R_j A_i diag(1/r_i²) A_iᵀ R_jᵀ, is a quadratic polynomial in Y, so
        every primitive's shifted exponent E'_i = −a_i (ρ_i² − 1) + s_i is ``coef (P, 10) @ φ(Y)`` with
        φ = (y₀², y₁², y₂², y₀y₁, y₀y₂, y₁y₂, y₀, y₁, y₂, 1). The shift s_i = min(a_i (T_i − 1), 30),
        T_i = (1 + max_distance_m / r_max,i)², makes E'_i ≥ 0 a sufficient test for "within the outlier
        distance of primitive i": it implies ρ_i² ≤ T_i, so the radial distance |q_i| (1 − 1/ρ_i) ≤
        r_max,i (ρ_i − 1) ≤ max_distance_m. The part weights (P, B) carry exp(−s_i) so that
        exp(E')ᵀ @ weights = f^b. (The expansion costs accuracy: E' is exact to about 1e-12, against 1e-14
        for the per-primitive evaluation of :meth:`_fields_and_distances`.)

        Returns coef (P, 10), weights (P, B), the root position p_root (3,) and the centres d (P, 3); for
        T poses at once (rot (T, J, 3, 3), pos (T, J, 3)), coef (T, P, 10), p_root (T, 3) and d (T, P, 3).
        """
        const, weights = self._attach_constants(max_distance_m)
        pj = self.primitives.joint
        rj = rot[..., pj, :, :]
        root = pos[..., 0, :]
        d = pos[..., pj, :] - root[..., None, :] + (rj @ self.primitives.centres[:, :, None])[..., 0]
        m = rj @ self._metric_bone_a @ np.swapaxes(rj, -1, -2)  # (…, P, 3, 3): −a_i M_i
        md = (m @ d[..., None])[..., 0]
        coef = np.empty(d.shape[:-1] + (10,))
        np.multiply(np.take(m.reshape(*m.shape[:-2], 9), self._upper, axis=-1), self._upper_factor,
                    out=coef[..., :6])
        np.multiply(md, -2.0, out=coef[..., 6:9])
        coef[..., 9] = (d * md).sum(axis=-1)
        coef[..., 9] += const
        return coef, weights, root, d

    def _attach_points(self, x: np.ndarray, rot: np.ndarray, pos: np.ndarray, max_distance_m: float,
                       chunk: int = 2048, form: tuple | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Eq. 3 for points x (N, 3) of one pose: the part (N,) (−1 for outliers) and f^b (N,) of the part
        nearest C; :meth:`_attach_segments` with one segment. ``form``: :meth:`_attach_form`'s result for this
        pose, when already computed (then rot, pos unused)."""
        coef, weights, root, centres = form if form is not None else self._attach_form(rot, pos, max_distance_m)
        return self._attach_segments(x, (len(x),), (coef[None], weights, root[None], centres[None]),
                                     max_distance_m, chunk)

    def _attach_segments(self, x: np.ndarray, counts: np.ndarray, form: tuple, max_distance_m: float,
                         chunk: int = 2048, prefer_inside: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """Eq. 3 for S segments of points at once: x (N, 3) holds segment s's counts[s] points after those of
        the segments before, each attached with its own pose's form (:meth:`_attach_form` for S poses: coef
        (S, P, 10), weights (P, B), p_root (S, 3), d (S, P, 3)). Returns the part (N,) (−1 for outliers) and
        f^b (N,) of the part nearest C.

        Every primitive's exponent comes from one (P, 10) @ (10, n) product per block of a segment's points,
        the blocks of many segments stacked in one matmul; then one exp and one (B, P) @ (P, n) product give
        the fields; no per-primitive temporaries. The argmin over parts is one integer min: |f^b − C| ≥ 0, as
        float32 bits, orders like its value, so with the part index written into its lowest bits the smallest
        key names the part (near-ties closer than 2⁻¹⁹ relative broken by index). Outliers: a point with
        E'_i ≥ 10⁻³ for some i is within ``max_distance_m`` (:meth:`_attach_form`); for the others (every
        ρ_i > 1 or nearly) the radial distances |q_i| (1 − 1/ρ_i) come from the same features, with
        ρ_i² = (a_i + s_i − E'_i) / a_i and |q_i|² = |Y − d_i|², the squared distance to the centre.

        In float32 for segments of ``_FLOAT32_POINTS`` points or more (where this machine's float32 products
        allow it, :func:`_float32_points`): this decides a discrete attachment and
        values the line search's merit, where a relative error of ~10⁻⁴ in f^b (from the expansion's
        cancellation, |E'_i| terms of a few hundred) is harmless (the merit of a frame moves by ~10⁻⁶
        relative), and it halves the time of the solver's most frequent kernel; the points whose every field
        is below 10⁻³ are decided again in float64. Smaller segments stay float64 (no faint points to redo).
        The residuals and Jacobians of the normal equations stay float64 (:meth:`_attached_field`).

        Each point's arithmetic is the same whatever the other segments and ``chunk`` (the point blocks are
        whole within a segment and every BLAS call spans at least four points, where OpenBLAS's results do
        not depend on the matrix width), so the attachment of a frame equals the one-frame call exactly.
        """
        if len(x) == 0:
            return np.zeros(0, dtype=np.intp), np.zeros(0)
        if len(counts) == 1:
            return self._attach_group(x, counts, form, max_distance_m,
                                      np.float32 if len(x) >= _float32_points() else np.float64, chunk, prefer_inside)
        coef, weights, root, centres = form
        counts = np.asarray(counts, dtype=np.intp)
        groups = _segment_groups(counts, _FRAMES_PASS_POINTS)
        if len(groups) > 1:  # bounded temporaries: a few passes over whole segments
            ends = np.cumsum(counts)
            out = [self._attach_segments(x[ends[s0] - counts[s0]:ends[s1 - 1]], counts[s0:s1],
                                         (coef[s0:s1], weights, root[s0:s1], centres[s0:s1]), max_distance_m, chunk,
                                         prefer_inside)
                   for s0, s1 in groups]
            return np.concatenate([p for p, _ in out]), np.concatenate([f for _, f in out])
        small = (counts > 0) & (counts < _float32_points())
        large = counts >= _float32_points()
        if not small.any() or not large.any():
            return self._attach_group(x, counts, form, max_distance_m, np.float32 if large.any() else np.float64,
                                      chunk, prefer_inside)
        part, f_part = np.empty(len(x), dtype=np.intp), np.empty(len(x))
        for real, sel in ((np.float64, small), (np.float32, large)):
            segs = np.flatnonzero(sel)
            rows = _segment_rows(counts, segs)
            part[rows], f_part[rows] = self._attach_group(
                x[rows], counts[segs], (coef[segs], weights, root[segs], centres[segs]), max_distance_m, real, chunk,
                prefer_inside)
        return part, f_part

    def _attach_group(self, x: np.ndarray, counts: np.ndarray, form: tuple, max_distance_m: float, real,
                      chunk: int, prefer_inside: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`_attach_segments` for segments that all use the precision ``real``."""
        coef, weights, root, centres = form
        n_seg, n_parts, n_prim = len(counts), weights.shape[1], self._n_prim
        whole = np.int32 if real is np.float32 else np.int64
        blocks = _Blocks(counts, 4 if n_seg == 1 else (256 if real is np.float32 else 32))
        width = blocks.size
        coef_r = coef.astype(real, copy=False)
        weights_r = np.ascontiguousarray(weights.T, dtype=real) if real is np.float32 else None  # (B, P)
        low = (1 << max(1, (n_parts - 1).bit_length())) - 1
        code, faint_key = self._key_constants(real, whole, n_parts, low)
        part = np.empty(width, dtype=np.intp)
        f_part = np.empty(width, dtype=real)
        near = np.empty(width, dtype=bool)
        faint = np.zeros(width, dtype=bool) if real is np.float32 else None
        yt = blocks.relative_points(x, root, real)  # (3, size): Y = X − p_root of each point's pose
        per = max(1, chunk // blocks.block)
        column = np.arange(min(per * blocks.block, width))
        dev = np.empty((n_parts, len(column)), dtype=real)
        for i, m, e in blocks.products(coef_r, yt, per):  # (P, m): E'_i
            np.greater_equal(e.max(axis=0), 1e-3, out=near[i:i + m])
            if real is np.float64:
                np.maximum(e, -600.0, out=e)  # float64 exp is several times slower where it underflows
            np.exp(e, out=e)  # float32's underflows to 0 without slowing
            if real is np.float64:  # few points: argmin over the (m, B) fields, the fewest calls
                f = e.T @ weights  # (m, B): f^b
                p = np.argmax(f, axis=1) if prefer_inside else np.argmin(np.abs(f - self.level), axis=1)
                part[i:i + m] = p
                f_part[i:i + m] = f[column[:m], p]
                continue
            f = weights_r @ e  # (B, m): f^b
            d = np.subtract(f, self.level, out=dev[:, :m])
            np.abs(d, out=d)
            if prefer_inside:  # inside a part: the highest field first (keys 10⁻⁶ C/f, below any outside one)
                inside = f > self.level
                d[inside] = (1e-6 * self.level) / f[inside]
            key = d.view(whole)
            key &= ~low
            key |= code
            p = key.min(axis=0)
            faint[i:i + m] = p >= faint_key
            p &= low
            part[i:i + m] = p
            p *= m
            p += column[:m]
            np.take(f.reshape(-1), p, out=f_part[i:i + m], mode="clip")  # indices valid; "raise" would buffer
        part, f_part, near = blocks.gather(part), blocks.gather(f_part), blocks.gather(near)
        far = np.flatnonzero(~near)
        if len(far):
            dist_coef = np.zeros((n_seg, 2 * n_prim, 10))  # rows: ρ_i² = (a_i + s_i − E'_i) / a_i, |Y − d_i|²
            np.multiply(coef, -self._inv_a[:, None], out=dist_coef[:, :n_prim])
            dist_coef[:, :n_prim, 9] += self._attach_constants(max_distance_m)[0] * self._inv_a
            dist_coef[:, n_prim:, :3] = 1.0
            dist_coef[:, n_prim:, 6:9] = -2.0 * centres
            dist_coef[:, n_prim:, 9] = (centres * centres).sum(axis=-1)
            sub = blocks.subset(far, 4 if n_seg == 1 else 16)
            outlier = np.empty(sub.size, dtype=bool)
            for i, m, r2 in sub.products(dist_coef.astype(real), sub.columns_of(yt, blocks, far),
                                         max(1, chunk // sub.block)):  # (2P, m)
                np.maximum(r2, 1e-12, out=r2)  # ρ_i ≳ 1 and |q_i| ≥ r_min,i ρ_i > 0 here; guards rounding only
                np.sqrt(r2, out=r2)
                q, rho = r2[n_prim:], r2[:n_prim]
                np.divide(q, rho, out=rho)
                q -= rho  # |q_i| (1 − 1/ρ_i)
                np.greater(q.min(axis=0), max_distance_m, out=outlier[i:i + m])
            part[far[sub.gather(outlier)]] = -1
        faint_idx = np.flatnonzero(blocks.gather(faint) & (part >= 0)) if faint is not None else ()  # outliers stay
        if len(faint_idx):  # every field below 10⁻³: float32's 1 − f^b cannot tell them apart; redo in float64
            sub = blocks.subset(faint_idx, 4 if n_seg == 1 else 16)
            fp = np.empty(sub.size, dtype=np.intp)
            ff = np.empty(sub.size)
            for i, m, e in sub.products(coef, sub.columns_of(yt, blocks, faint_idx).astype(float),
                                        max(1, chunk // sub.block)):
                np.maximum(e, -600.0, out=e)
                f = np.exp(e, out=e).T @ weights  # (m, B)
                fp[i:i + m] = p = (np.argmax(f, axis=1) if prefer_inside
                                   else np.argmin(np.abs(f - self.level), axis=1))
                ff[i:i + m] = f[np.arange(m), p]
            part[faint_idx] = sub.gather(fp)
            f_part[faint_idx] = sub.gather(ff)
        return part, f_part.astype(float, copy=False)

    _key_cache: dict = {}

    @staticmethod
    def _key_constants(real, whole, n_parts: int, low: int) -> tuple[np.ndarray, np.ndarray]:
        """The part codes (B, 1) and the key of |f − C| = 1 − 10⁻³ for :meth:`_attach_points` keys."""
        key = (real, n_parts)
        hit = BodyModel._key_cache.get(key)
        if hit is None:
            hit = BodyModel._key_cache[key] = (np.arange(n_parts, dtype=whole)[:, None],
                                               np.array(1.0 - 1e-3, dtype=real).view(whole) & ~low)
        return hit

    def _fields_and_distances(self, x: np.ndarray, rot: np.ndarray, pos: np.ndarray,
                              chunk: int = 1024) -> tuple[np.ndarray, np.ndarray]:
        """Every part's field (N, B) and the radial distance (N,) to the nearest primitive (metres,
        negative inside), in blocks of ``chunk`` points so the temporaries stay in cache."""
        pj = self.primitives.joint
        world = rot[pj] @ self.primitives.axes  # (P, 3, 3) primitive → world
        origin = pos[pj] + (rot[pj] @ self.primitives.centres[:, :, None])[:, :, 0]
        t = world.transpose(1, 2, 0).reshape(3, -1)  # columns (k, i): q_ik = world_i[:, k] · (X − o_i)
        offset = np.einsum("pmk,pm->kp", world, origin).reshape(-1)
        inv_r2 = (1.0 / self.primitives.radii**2).T  # (3, P)
        a = self._a[:-1]
        weights = self._b[:-1, None] * self._part_of_prim  # (P, B)
        r_min = self.primitives.radii.min(axis=1)
        n_prim = self._n_prim
        fields = np.empty((len(x), len(self.part_names)))
        dist = np.empty(len(x))
        for i in range(0, len(x), chunk):
            q = (x[i:i + chunk] @ t - offset).reshape(-1, 3, n_prim)  # metres, (n, 3, P)
            q0, q1, q2 = q[:, 0] * q[:, 0], q[:, 1] * q[:, 1], q[:, 2] * q[:, 2]
            rho2 = q0 * inv_r2[0] + q1 * inv_r2[1] + q2 * inv_r2[2]
            fields[i:i + chunk] = np.exp(-a * (rho2 - 1.0)) @ weights
            rho = np.sqrt(rho2)
            norm = np.sqrt(q0 + q1 + q2)
            radial = np.where(rho > 1e-9, norm - norm / np.maximum(rho, 1e-9), -r_min)
            dist[i:i + chunk] = radial.min(axis=1)
        return fields, dist

    def attach(self, global_pose: np.ndarray, joint_angles: np.ndarray, points: np.ndarray, *,
               max_distance_m: float = 0.1) -> np.ndarray:
        """Part index (N,) of each point by Eq. 3 (field nearest C); −1 for outliers, points more than
        ``max_distance_m`` (metres, radial estimate, see module docstring) outside every part."""
        if not max_distance_m > 0:
            raise InputError(f"max_distance_m: expected a positive distance, found {max_distance_m!r}")
        g, a, x = self._check(global_pose, joint_angles, points)
        rot, pos, _, _ = self._kinematics(g, a)
        return self._attach_points(x, rot, pos, max_distance_m)[0]

    def attach_and_residuals(self, global_pose: np.ndarray, joint_angles: np.ndarray, points: np.ndarray, *,
                             max_distance_m: float = 0.1) -> tuple[np.ndarray, np.ndarray]:
        """The attachment (N,) of :meth:`attach` (Eq. 3) and the residuals f^b(X) − C (n,) of Eq. 4 over the
        attached points in their order, as ``residuals(…, attach(…))`` but from one field evaluation: the
        field of the chosen part is the one Eq. 3 compared with C."""
        if not max_distance_m > 0:
            raise InputError(f"max_distance_m: expected a positive distance, found {max_distance_m!r}")
        g, a, x = self._check(global_pose, joint_angles, points)
        rot, pos, _, _ = self._kinematics(g, a)
        part, f_part = self._attach_points(x, rot, pos, max_distance_m)
        return part, f_part[part >= 0] - self.level

    def attached_cost(self, global_pose: np.ndarray, joint_angles: np.ndarray, points: np.ndarray,
                      max_distance_m: float) -> tuple[float, np.ndarray]:
        """F_t/N_t of Eq. 4 with the points attached at this pose (Eq. 3) and outliers charged C² (so that a
        pose cannot lower its cost by losing points), and that attachment (N,)."""
        if len(points) == 0:
            return 0.0, np.zeros(0, dtype=int)
        attachment, r = self.attach_and_residuals(global_pose, joint_angles, points, max_distance_m=max_distance_m)
        return (float(r @ r) + (len(points) - len(r)) * float(self.level) ** 2) / len(points), attachment

    def attach_frames(self, global_poses: np.ndarray, joint_angles: np.ndarray, frames: FramePoints, *,
                      max_distance_m: float = 0.1, prefer_inside: bool | np.ndarray = False) -> np.ndarray:
        """:meth:`attach` (Eq. 3) of T frames at once, G (T, 6), Θ (T, J, 3), frame t's points those of
        ``frames``: the parts (N,) (−1 for outliers) in the order of ``frames.points``, each frame's equal to
        its own :meth:`attach`. ``prefer_inside`` (for every point, or a mask (N,) of points): a point inside
        some part goes to the part whose field is highest there, not to the one nearest C (module docstring,
        "Residual along the line of sight"); outside the body the two rules agree."""
        g, a = self._check_frames(global_poses, joint_angles, frames, max_distance_m)
        if not isinstance(prefer_inside, bool):
            prefer_inside = np.asarray(prefer_inside, dtype=bool).reshape(len(frames.points))
        return self._attach_frames(g, a, frames, max_distance_m, prefer_inside)[0]

    def _attach_frames(self, g: np.ndarray, a: np.ndarray, frames: FramePoints, max_distance_m: float,
                       prefer_inside: bool | np.ndarray = False) -> tuple[np.ndarray, np.ndarray]:
        """Parts (N,) and f^b (N,) of :meth:`_attach_segments`, each frame with its own pose's form (the
        kinematics and forms of all poses in one vectorised pass); ``prefer_inside`` for all points, or for
        those of a mask (N,) (the others by Eq. 3 as it stands, in a second pass)."""
        rot, pos, _, _ = self._kinematics_frames(g, a)
        form = self._attach_form(rot, pos, max_distance_m)
        if isinstance(prefer_inside, bool):
            return self._attach_segments(frames.points, frames.counts, form, max_distance_m,
                                         prefer_inside=prefer_inside)
        part, f_part = np.empty(len(frames.points), dtype=np.intp), np.empty(len(frames.points))
        for chosen, inside in ((prefer_inside, True), (~prefer_inside, False)):
            if chosen.any():
                part[chosen], f_part[chosen] = self._attach_segments(
                    frames.points[chosen], np.bincount(frames.frame[chosen], minlength=len(g)), form, max_distance_m,
                    prefer_inside=inside)
        return part, f_part

    def _check_frames(self, global_poses, joint_angles, frames: FramePoints, max_distance_m: float | None = None):
        g = np.asarray(global_poses, dtype=float)
        a = np.asarray(joint_angles, dtype=float)
        t = len(frames.counts)
        if g.shape != (t, 6) or a.shape != (t, self.skeleton.n_joints, 3):
            raise InputError(f"global_poses, joint_angles: expected ({t}, 6) and ({t}, {self.skeleton.n_joints}, 3), "
                             f"found {g.shape} and {a.shape}")
        if max_distance_m is not None and not max_distance_m > 0:
            raise InputError(f"max_distance_m: expected a positive distance, found {max_distance_m!r}")
        return g, a

    def _segment_costs(self, part: np.ndarray, f_part: np.ndarray, counts: np.ndarray) -> np.ndarray:
        """Per segment (S,) F/N of :meth:`attached_cost` from the attachment (N,) and fields (N,) of consecutive
        segments of sizes ``counts`` (S,): Σ (f^b − C)² over the attached points plus C² per outlier, over N_s."""
        out = np.zeros(len(counts))
        used = np.flatnonzero(counts)
        if len(used):
            r = np.where(part >= 0, f_part - self.level, self.level)
            out[used] = np.add.reduceat(r * r, (np.cumsum(counts) - counts)[used]) / counts[used]
        return out

    def attached_costs(self, global_poses: np.ndarray, joint_angles: np.ndarray,
                       clouds: list[np.ndarray] | FramePoints, max_distance_m: float,
                       sight: tuple[np.ndarray, np.ndarray] | None = None,
                       offsets_out: np.ndarray | None = None) -> tuple[np.ndarray, list[np.ndarray]]:
        """:meth:`attached_cost` of T poses, G (T, 6) and Θ (T, J, 3), each with its cloud (T × (N_t, 3), or
        the T frames' points as :class:`FramePoints`): the costs (T,) and attachments (T × (N_t,)), all frames
        attached at once (:meth:`_attach_segments`: a sequence's merit evaluates every frame). ``sight``:
        (origin (3,), mask (N,)), the points of the mask measured along their lines of sight from the origin
        (module docstring, "Residual along the line of sight"; attached with ``prefer_inside``), each against
        the skin moved back by the body's ``sight_bias`` at these poses (offsets held in ``sight`` are not used:
        this attaches anew); ``offsets_out`` (N,): filled with those offsets (0 for the other points)."""
        frames = clouds if isinstance(clouds, FramePoints) else FramePoints.of(clouds)
        g, a = self._check_frames(global_poses, joint_angles, frames, max_distance_m)
        part, f_part = self._attach_frames(g, a, frames, max_distance_m, False if sight is None else sight[1])
        r = np.where(part >= 0, f_part - self.level, self.level)
        if offsets_out is not None:
            offsets_out[:] = 0.0
        if sight is not None:
            sel = np.flatnonzero(sight[1] & (part >= 0))
            if len(sel):
                rot, pos, _, _ = self._kinematics_frames(g, a)
                offsets = None if offsets_out is None else np.zeros(len(sel))
                r[sel] = self._along_sight(frames.points[sel], self._prim_columns(part[sel], frames.frame[sel]),
                                           self._field_table(rot, pos), sight[0], r[sel], offsets_out=offsets)
                if offsets_out is not None:
                    offsets_out[sel] = offsets
        return self._segment_costs(part, r + self.level, frames.counts), frames.split(part)

    def sight_offsets_frames(self, global_poses: np.ndarray, joint_angles: np.ndarray, frames: FramePoints,
                             attachment: np.ndarray, sight: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
        """The offsets (N,) of the skin along the points' lines of sight by the body's ``sight_bias`` at these
        poses (G (T, 6), Θ (T, J, 3)), for their attachment (N,): what :meth:`attached_costs` measures them
        against when it attaches them there; 0 for the points outside ``sight``'s mask, the outliers, the rays
        that do not cross cleanly, and without a bias. To be held with the attachment (the third element of a
        ``sight`` argument)."""
        self._check_frames(global_poses, joint_angles, frames)
        att = self._check_attachment(attachment, len(frames.points))
        out = np.zeros(len(frames.points))
        sel = np.flatnonzero(sight[1] & (att >= 0))
        if len(sel) and self.sight_bias is not None:
            offsets = np.zeros(len(sel))
            self._attached_ray_terms(global_poses, joint_angles, frames, att, sel, sight[0], offsets_out=offsets)
            out[sel] = offsets
        return out

    def sight_residuals_frames(self, global_poses: np.ndarray, joint_angles: np.ndarray, frames: FramePoints,
                               attachment: np.ndarray, origin: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """For :func:`fit_sight_bias`: Δ (n,) (metres behind the skin along the ray, from the skin itself, no
        bias) and the cosine (n,) of the skin's normal to the ray where it crosses, of the attached points whose
        ray crosses their part cleanly, at these poses (G (T, 6), Θ (T, J, 3))."""
        att = self._check_attachment(attachment, len(frames.points))
        sel = np.flatnonzero(att >= 0)
        cosine, delta = np.empty(len(sel)), np.empty(len(sel))
        hit = self._attached_ray_terms(global_poses, joint_angles, frames, att, sel, np.asarray(origin, dtype=float),
                                       cosine_out=cosine, delta_out=delta, unbiased=True)
        return delta[hit], cosine[hit]

    def _attached_ray_terms(self, global_poses: np.ndarray, joint_angles: np.ndarray, frames: FramePoints,
                            att: np.ndarray, rows: np.ndarray, origin: np.ndarray, **outputs) -> np.ndarray:
        """:meth:`_ray_terms` (without the gradient) of the points ``rows`` of ``frames``, attached by ``att``
        (N,), at the T poses G (T, 6), Θ (T, J, 3) seen from ``origin``; ``outputs`` its ``*_out`` arrays and
        ``unbiased``. Returns hit (len(rows),)."""
        g, a = self._check_frames(global_poses, joint_angles, frames)
        rot, pos, _, _ = self._kinematics_frames(g, a)
        hit, _, _ = self._ray_terms(frames.points[rows], self._prim_columns(att[rows], frames.frame[rows]),
                                    self._field_table(rot, pos), origin, False, **outputs)
        return hit

    def rigidly_attached_cost(self, global_pose: np.ndarray, joint_angles: np.ndarray, points: np.ndarray,
                              max_distance_m: float) -> tuple[float, np.ndarray]:
        """:meth:`attached_cost` for calls that change only G (the recursive global pose): Eq. 3 does not
        change when body and points move together, so the body is posed once at G = 0 (its attachment form
        kept for the last few joint angles) and the points are brought into its frame,
        X' = R(G)ᵀ (X − p_root(G)) + p_root(0), instead of posing the body at every G."""
        g, a, x = self._check(global_pose, joint_angles, points)
        if not max_distance_m > 0:
            raise InputError(f"max_distance_m: expected a positive distance, found {max_distance_m!r}")
        if len(x) == 0:
            return 0.0, np.zeros(0, dtype=int)
        key = a.tobytes() + np.float64(max_distance_m).tobytes()
        form = self._rigid_forms.get(key)
        if form is None:
            rot, pos, _, _ = self._kinematics(np.zeros(6), a)
            form = self._attach_form(rot, pos, max_distance_m)
            if len(self._rigid_forms) >= 4:
                self._rigid_forms.pop(next(iter(self._rigid_forms)))
            self._rigid_forms[key] = form
        offset = self.skeleton.offsets[0]
        moved = (x - (g[:3] + offset)) @ _root_rotation(g) + offset
        part, f_part = self._attach_points(moved, None, None, max_distance_m, form=form)
        res = f_part[part >= 0] - self.level
        return (float(res @ res) + (len(x) - len(res)) * float(self.level) ** 2) / len(x), part

    def attached_cost_table(self, global_poses: np.ndarray, joint_angles: np.ndarray, clouds: list[np.ndarray],
                            max_distance_m: float) -> np.ndarray:
        """:meth:`attached_cost` of every frame t (G_t (T, 6), cloud T × (N_t, 3)) with every angle set k
        (Θ_k (K, J, 3)): the table (T, K) of a phase search. As in :meth:`rigidly_attached_cost`, the body is
        posed at G = 0 once per angle set and each frame's points are moved into its frame once; no forward
        kinematics per (t, k), and the T·K (frame, angle set) pairs attached together by
        :meth:`_attach_segments`, in groups of frames of about ``_FRAMES_PASS_POINTS`` pair points."""
        g = np.asarray(global_poses, dtype=float).reshape(-1, 6)
        a = np.asarray(joint_angles, dtype=float)
        if len(g) != len(clouds) or a.ndim != 3 or a.shape[1:] != (self.skeleton.n_joints, 3):
            raise InputError(f"global_poses, joint_angles: expected ({len(clouds)}, 6) and "
                             f"(K, {self.skeleton.n_joints}, 3), found {g.shape} and {a.shape}")
        if not max_distance_m > 0:
            raise InputError(f"max_distance_m: expected a positive distance, found {max_distance_m!r}")
        n_sets = len(a)
        counts = np.array([len(c) for c in clouds], dtype=np.intp)
        table = np.zeros((len(g), n_sets))
        if counts.sum() == 0 or n_sets == 0:
            return table
        rot, pos, _, _ = self._kinematics_many(np.zeros((n_sets, 6)), a)
        coef, weights, root, centres = self._attach_form(rot, pos, max_distance_m)
        offset = self.skeleton.offsets[0]
        # segments (t, k): frame t's points with angle set k, a group of frames per pass (bounded temporaries)
        for t0, t1 in _segment_groups(counts * n_sets, _FRAMES_PASS_POINTS):
            frames = FramePoints.of(clouds[t0:t1])
            rotation = np.stack([_root_rotation(pose) for pose in g[t0:t1]])[frames.frame]  # (n, 3, 3)
            # X' = R(G_t)ᵀ (X − p_root(G_t)) + p_root(0): each frame's points in the body's G = 0 frame
            moved = np.matmul((frames.points - (g[t0:t1, :3] + offset)[frames.frame])[:, None, :], rotation)[:, 0]
            moved += offset
            pairs = np.repeat(frames.counts, n_sets)
            which = np.tile(np.arange(n_sets), t1 - t0)
            rows = _segment_rows(frames.counts, np.repeat(np.arange(t1 - t0), n_sets))
            form = (coef[which], weights, root[which], centres[which])
            part, f_part = self._attach_segments(moved[rows], pairs, form, max_distance_m)
            table[t0:t1] = self._segment_costs(part, f_part, pairs).reshape(t1 - t0, n_sets)
        return table

    # ---------------------------------------------------------------- Eq. 4 and its Jacobian
    def _field_table(self, rot: np.ndarray, pos: np.ndarray) -> np.ndarray:
        """Per primitive (with the dummy last) the constants of Eq. 2 for :meth:`_attached_field` of T poses
        (rot (T, J, 3, 3), pos (T, J, 3)), (13, T·(P+1)), pose t's primitive i in column t·(P+1) + i
        (:meth:`_prim_columns`): rows 3m + k hold √a_i S_i[k, m], rows 9 + k √a_i (S_i o_i)_k and row 12
        a_i + ln b_i, so that f_i(X) = exp(row 12 − |√a_i (S_i X − S_i o_i)|²) (S_i, o_i as in
        :meth:`_prim_transforms`)."""
        pj = self.primitives.joint
        n_poses, n_prim = len(rot), self._n_prim
        rj = rot[:, pj]
        sa = self._sqrt_a_scaled_axes @ rj.transpose(0, 1, 3, 2)  # √a_i S_i, (T, P, 3, 3)
        origin = pos[:, pj] + (rj @ self.primitives.centres[:, :, None])[..., 0]
        table = np.zeros((13, n_poses, n_prim + 1))
        table[:9, :, :-1] = sa.transpose(3, 2, 0, 1).reshape(9, n_poses, n_prim)
        table[9:12, :, :-1] = (sa @ origin[..., None])[..., 0].transpose(2, 0, 1)
        table[12] = self._log_b_plus_a
        return table.reshape(13, -1)

    def _prim_columns(self, att: np.ndarray, frame: np.ndarray | None = None) -> np.ndarray:
        """(Pmax, n) the columns of :meth:`_field_table` of the primitives of each point's part att (n,) (the
        dummy where a part has fewer), in the table of its pose frame (n,) when there are several."""
        idx = np.take(self._slots, att, axis=0).T
        if frame is not None:
            idx += frame * (self._n_prim + 1)
        return idx

    def _attached_field(self, x: np.ndarray, idx: np.ndarray, table: np.ndarray,
                        gradient: bool) -> tuple[np.ndarray, np.ndarray | None]:
        """f^b (n,) of each point x (n, 3) in its own part (Eq. 2), and ∇_X f^b as (3, n) if ``gradient``:
        with v_i = √a_i u_i, ∇f_i = −2 f_i (√a_i S_i)ᵀ v_i.

        Only the primitives of the point's part are evaluated: idx (Pmax, n) their columns of ``table``
        (:meth:`_prim_columns`, :meth:`_field_table`, padded with the dummy), gathered at once. Arrays are
        component-major, (3, Pmax, n), so every step is an elementwise pass over contiguous rows; in chunks of
        ``_FIELD_CHUNK`` points, so that they stay in cache.
        """
        if len(x) > _FIELD_CHUNK:
            parts = [self._attached_field(x[i:i + _FIELD_CHUNK], idx[:, i:i + _FIELD_CHUNK], table, gradient)
                     for i in range(0, len(x), _FIELD_CHUNK)]
            return (np.concatenate([p[0] for p in parts]),
                    np.concatenate([p[1] for p in parts], axis=1) if gradient else None)
        xt = np.ascontiguousarray(x.T)
        tg = np.take(table, idx, axis=1)  # (13, Pmax, n)
        v = tg[0:3] * xt[0]
        v += tg[3:6] * xt[1]
        v += tg[6:9] * xt[2]
        v -= tg[9:12]  # √a_i u_i, (3, Pmax, n)
        e = tg[12] - v[0] * v[0]
        e -= v[1] * v[1]
        e -= v[2] * v[2]
        f = np.exp(e, out=e)  # (Pmax, n)
        if not gradient:
            return f.sum(axis=0), None
        v *= -2.0 * f
        grad = np.einsum("mkpn,kpn->mn", tg[:9].reshape(3, 3, *idx.shape), v)  # Σ_i Σ_k √a_i S_i[k, m] (−2 f_i v_ik)
        return f.sum(axis=0), grad

    @staticmethod
    def _select_attached(x: np.ndarray, att: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The attached points (n, 3), their parts (n,) and the mask (N,) att ≥ 0 (no copies if all are)."""
        mask = att >= 0
        if mask.all():
            return x, att, mask
        keep = np.flatnonzero(mask)
        return np.take(x, keep, axis=0), att[keep], mask  # take: a third of x[keep]'s time

    def _dof_part_mask(self, dofs: np.ndarray) -> np.ndarray:
        """(B, K) 1.0 where DOF k = dofs[k] moves part b, else 0.0; kept for the last few DOF lists."""
        key = dofs.tobytes()
        hit = self._dof_cache.get(key)
        if hit is None:
            if len(self._dof_cache) >= 8:
                self._dof_cache.pop(next(iter(self._dof_cache)))
            hit = self._dof_cache[key] = np.ascontiguousarray(self._anc_part[dofs[:, 0]].T, dtype=float)
        return hit

    @staticmethod
    def _masked_dof_jacobian(screw: np.ndarray, twists: np.ndarray, att: np.ndarray,
                             part_mask: np.ndarray) -> np.ndarray:
        """J_dofs (n, K) = (screw (n, 6) @ twists (6, K)) ⊙ part_mask[att] (part_mask (B, K) from
        :meth:`_dof_part_mask`: zero where DOF k does not move the point's part), in the row blocks of
        :func:`_thin_matmul`, each block's mask rows gathered into one reused buffer (a cache-sized
        temporary instead of an (n, K) one)."""
        n, k = len(screw), twists.shape[1]
        out = np.empty((n, k))
        rows = max(64, _SINGLE_THREAD_MNK // max(1, 6 * k))
        buf = np.empty((min(rows, n), k))
        for i in range(0, n, rows):
            block = out[i:i + rows]
            np.matmul(screw[i:i + rows], twists, out=block)
            block *= np.take(part_mask, att[i:i + rows], axis=0, out=buf[:len(block)], mode="clip")
        return out

    def _weights(self, weights, att_mask, n):
        if weights is None:
            return None
        w = np.asarray(weights, dtype=float)
        if w.shape == (len(att_mask),):
            return w[att_mask]
        if w.shape == (n,):
            return w
        raise InputError(f"weights: expected shape ({len(att_mask)},) or ({n},), found {w.shape}")

    def residuals(self, global_pose: np.ndarray, joint_angles: np.ndarray, points: np.ndarray,
                  attachment: np.ndarray, weights: np.ndarray | None = None) -> np.ndarray:
        """r = w · (f^b(X) − C) (n,) over the attached points (attachment ≥ 0), in their order (Eq. 4).

        weights: optional multipliers, (N,) aligned with ``points`` or (n,) aligned with the residuals.
        """
        g, a, x, att = self._check(global_pose, joint_angles, points, attachment)
        r, mask = self._residuals_frames(g[None], a[None], x, None, att)
        w = self._weights(weights, mask, len(r))
        return r if w is None else r * w

    def residuals_frames(self, global_poses: np.ndarray, joint_angles: np.ndarray, frames: FramePoints,
                         attachment: np.ndarray, sight: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
        """:meth:`residuals` of T frames at once (G (T, 6), Θ (T, J, 3), the points of ``frames`` with their
        attachment (N,)): f^b(X) − C over the attached points, frame after frame, in their order (Eq. 4);
        ``sight`` as in :meth:`attached_costs`."""
        g, a = self._check_frames(global_poses, joint_angles, frames)
        att = self._check_attachment(attachment, len(frames.points))
        return self._residuals_frames(g, a, frames.points, frames.frame if len(g) > 1 else None, att, sight)[0]

    def _residuals_frames(self, g: np.ndarray, a: np.ndarray, x: np.ndarray, frame: np.ndarray | None,
                          att: np.ndarray, sight: tuple[np.ndarray, np.ndarray] | None = None
                          ) -> tuple[np.ndarray, np.ndarray]:
        """f^b − C (n,) of the attached points (att ≥ 0) of points x (N, 3), point i posed by G, Θ of
        frame[i] (g (T, 6), a (T, J, 3); frame None: T = 1), and the mask att ≥ 0 (N,)."""
        x, att, mask = self._select_attached(x, att)
        if frame is not None and not mask.all():
            frame = frame[mask]
        rot, pos, _, _ = self._kinematics_frames(g, a)
        idx, table = self._prim_columns(att, frame), self._field_table(rot, pos)
        f, _ = self._attached_field(x, idx, table, gradient=False)
        r = f - self.level
        if sight is not None and sight[1][mask].any():
            sel = np.flatnonzero(sight[1][mask])
            offsets = _sight_offsets(sight)
            r[sel] = self._along_sight(x[sel], idx[:, sel], table, sight[0], r[sel],
                                       None if offsets is None else offsets[mask][sel])
        return r, mask

    def _check_attachment(self, attachment: np.ndarray, n: int) -> np.ndarray:
        att = np.asarray(attachment)
        if att.dtype.kind not in "iu":
            raise InputError(f"attachment: expected integer part indices, found dtype {att.dtype}")
        if att.shape != (n,):
            raise InputError(f"attachment: expected shape ({n},), found {att.shape}")
        if len(att) and (att.min() < -1 or att.max() >= len(PART_NAMES)):
            raise InputError(f"attachment: expected part indices in [-1, {len(PART_NAMES)}), "
                             f"found [{att.min()}, {att.max()}]")
        return att

    def residuals_and_jacobian(self, global_pose: np.ndarray, joint_angles: np.ndarray, points: np.ndarray,
                               attachment: np.ndarray, dofs: list[tuple[int, int]],
                               weights: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Residuals r (n,) as :meth:`residuals`, J_global (n, 6) with respect to (tx, ty, tz, θx, θy, θz)
        and J_dofs (n, K) with respect to ``joint_angles[j, slot]`` for each (j, slot) in ``dofs``
        (analytic, through forward kinematics; the root's own angles get zero columns)."""
        g, a, x, att = self._check(global_pose, joint_angles, points, attachment)
        r, j_global, j_dofs, mask = self._point_jacobian(self._kinematics_frames(g[None], a[None]), x, None, att,
                                                         self._check_dofs(dofs))
        w = self._weights(weights, mask, len(r))
        if w is not None:
            r, j_global, j_dofs = r * w, j_global * w[:, None], j_dofs * w[:, None]
        return r, j_global, j_dofs

    def residuals_and_jacobian_frames(self, global_poses: np.ndarray, joint_angles: np.ndarray, frames: FramePoints,
                                      attachment: np.ndarray, dofs: list[tuple[int, int]],
                                      sight: tuple[np.ndarray, np.ndarray] | None = None
                                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`residuals_and_jacobian` of T frames at once (G (T, 6), Θ (T, J, 3), the points of ``frames``
        with their attachment (N,)): r (n,) as :meth:`residuals_frames`, and each attached point's row of
        J_global (n, 6) and J_dofs (n, K) with respect to its own frame's G_t and Θ_t[j, slot] for each (j,
        slot) in ``dofs`` (analytic, Eq. 4 through forward kinematics); ``sight`` as in :meth:`attached_costs`
        (the rows of the points measured along their lines of sight are those of :meth:`_ray_terms`)."""
        g, a = self._check_frames(global_poses, joint_angles, frames)
        att = self._check_attachment(attachment, len(frames.points))
        r, j_global, j_dofs, _ = self._point_jacobian(self._kinematics_frames(g, a), frames.points,
                                                      frames.frame if len(g) > 1 else None, att,
                                                      self._check_dofs(dofs), sight)
        return r, j_global, j_dofs

    def _point_jacobian(self, kinematics: tuple, x: np.ndarray, frame: np.ndarray | None, att: np.ndarray,
                        d: np.ndarray, sight: tuple | None = None
                        ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The residuals and Jacobian rows of :meth:`residuals_and_jacobian_frames` on checked arrays: the T
        poses' stacked kinematics (:meth:`_kinematics_frames`), the points x (N, 3), frame (N,) each point's
        pose (None: one pose), their attachment (N,); also the mask (N,) of the attached points."""
        x, att, mask = self._select_attached(x, att)
        if frame is not None:
            frame = frame[mask]
        screw, twists = self._screws(kinematics, x, self._prim_columns(att, frame), d, _sight_rows(sight, mask))
        j_global = np.empty((len(x), 6))
        j_global[:, :3] = -screw[:3].T
        j_dofs = np.empty((len(x), len(d)))
        part_mask = self._dof_part_mask(d)
        # the points come frame after frame: one product per frame (T small), none per point
        starts = [0, len(x)] if frame is None else np.searchsorted(frame, np.arange(len(twists) + 1))
        for t in range(len(twists)):
            rows = slice(starts[t], starts[t + 1])
            j_global[rows, 3:] = _thin_matmul(screw[:6, rows].T, twists[t, :, :3])
            j_dofs[rows] = self._masked_dof_jacobian(screw[:6, rows].T, twists[t, :, 3:], att[rows], part_mask)
        return screw[6].copy(), j_global, j_dofs, mask

    def _check_dofs(self, dofs: list[tuple[int, int]]) -> np.ndarray:
        d = np.asarray(dofs, dtype=int).reshape(-1, 2)
        if len(d) and (d[:, 0].min() < 0 or d[:, 0].max() >= self.skeleton.n_joints
                       or d[:, 1].min() < 0 or d[:, 1].max() > 2):
            raise InputError(f"dofs: expected (joint in [0, {self.skeleton.n_joints}), slot in 0..2) pairs, "
                             f"found {dofs!r}")
        return d

    def _sight_table(self, table: np.ndarray, origin: np.ndarray) -> np.ndarray:
        """(11, columns) per primitive column of ``table`` (:meth:`_field_table`) the constants of ln f_i along
        rays from ``origin``: with M_i = √a_i S_i (world → scaled, times √a_i) and v_i(X) = M_i X − M_i o_i,
        Q_i = M_iᵀ M_i (rows 0–5: (0,0), (1,1), (2,2), (0,1), (0,2), (1,2)), b_i = M_iᵀ v_i(origin) (rows 6–8),
        |v_i(origin)|² (row 9) and a_i + ln b_i (row 10), so that along X(t) = origin + t·d
        ln f_i = row 10 − (t² dᵀQ_i d + 2t d·b_i + row 9) and ∇f_i = −2 f_i (b_i + t Q_i d)."""
        m = table[:9].reshape(3, 3, -1)  # m[j, k] = √a_i S_i[k, j]
        v0 = np.einsum("jkc,j->kc", m, origin) - table[9:12]
        q = np.einsum("jkc,lkc->jlc", m, m)
        out = np.empty((11, table.shape[1]))
        out[0], out[1], out[2], out[3], out[4], out[5] = q[0, 0], q[1, 1], q[2, 2], q[0, 1], q[0, 2], q[1, 2]
        out[6:9] = np.einsum("jkc,kc->jc", m, v0)
        out[9] = np.einsum("kc,kc->c", v0, v0)
        out[10] = table[12]
        return out

    def _ray_terms(self, x: np.ndarray, idx: np.ndarray, table: np.ndarray, origin: np.ndarray,
                   gradient: bool, cosine_out: np.ndarray | None = None, offsets: np.ndarray | None = None,
                   offsets_out: np.ndarray | None = None, delta_out: np.ndarray | None = None,
                   unbiased: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        """Eq. 4's residual measured along each point's line of sight (beyond the paper; module docstring,
        "Residual along the line of sight"), for the attached points x (n, 3) seen from ``origin`` (3,) (their
        primitive columns idx (Pmax, n) of ``table``, :meth:`_field_table`).

        Along the ray X(t) = o + t·d through the point (range ρ), ln f_i(t) = e_i − (A_i t² + 2 B_i t + C_i) is
        a quadratic in t for every primitive (:meth:`_sight_table`). The ray is crossed with the ellipsoid of
        the primitive whose field is highest at the point (the front root of one quadratic), then moved onto
        the part's own skin f^b = C (the sum of its primitives' fields, Eq. 2) by :data:`RAY_NEWTON_STEPS`
        Newton steps along t. With Δ = ρ − t* (m, > 0 behind the skin), r = C·k·σ_r·tanh(Δ/σ_r), k the field's
        sharpness and σ_r = :data:`RAY_SATURATION`/k: near the skin r is f − C of a point as deep, and it is
        odd in Δ, so range noise along the ray pulls neither way.

        Returns hit (n,) (the ray reaches the skin in front of the camera, at least :data:`RAY_MIN_COSINE`
        from grazing), r (n,) (meaningful where hit), and, if ``gradient``, the screws (6, n) [g̃; X* × g̃]
        with g̃ = ∂r/∂Δ · ∇f^b(X*) / (∇f^b(X*) · d), so that ∂r/∂θ_k = screw · twist_k as for f − C (the
        crossing moves by −∂f/∂θ / (∂f/∂t)).

        With a ``sight_bias`` (and not ``unbiased``) Δ is measured from the skin moved back by the offsets (n,)
        given (held since the attachment), or else by the bias at each crossing's obliquity here (written to
        ``offsets_out``; 0 where the ray does not cross cleanly). ``cosine_out``, ``delta_out`` (n,): filled with
        the cosine of the skin's normal to the ray at the crossing and with Δ itself. In blocks of
        ``_FIELD_CHUNK`` points, so that the temporaries stay in cache."""
        n = len(x)
        hit, r = np.empty(n, dtype=bool), np.empty(n)
        screw = np.empty((6, n)) if gradient else None
        sight = self._sight_table(table, origin)
        k = self.shape.field_sharpness_per_m
        sat = RAY_SATURATION / k
        log_level = math.log(self.level)
        for i in range(0, n, _FIELD_CHUNK):
            rows = slice(i, min(n, i + _FIELD_CHUNK))
            st = np.take(sight, idx[:, rows], axis=1)  # (11, Pmax, m)
            ray = x[rows].T - origin[:, None]
            rho = np.maximum(np.sqrt(np.einsum("kn,kn->n", ray, ray)), 1e-9)  # a point at the origin: no ray
            d = ray / rho
            qd = np.empty((3,) + st.shape[1:])  # Q_i d
            qd[0] = st[0] * d[0] + st[3] * d[1] + st[4] * d[2]
            qd[1] = st[3] * d[0] + st[1] * d[1] + st[5] * d[2]
            qd[2] = st[4] * d[0] + st[5] * d[1] + st[2] * d[2]
            qa = np.einsum("kpn,kn->pn", qd, d)
            qb = np.einsum("kpn,kn->pn", st[6:9], d)
            qc, e0 = st[9], st[10]
            cols = np.arange(len(rho))
            dom = np.argmax(e0 - rho * (rho * qa + 2.0 * qb) - qc, axis=0)  # the highest field at the point
            a1, b1 = qa[dom, cols], qb[dom, cols]
            c1 = qc[dom, cols] - (e0[dom, cols] - log_level)
            disc = b1 * b1 - a1 * c1
            t_star = (-b1 - np.sqrt(np.maximum(disc, 0.0))) / np.maximum(a1, 1e-300)
            f_i = np.exp(e0 - t_star * (t_star * qa + 2.0 * qb) - qc)  # (Pmax, m)
            f = f_i.sum(axis=0)
            for _ in range(RAY_NEWTON_STEPS):  # onto the blended skin
                slope = -2.0 * ((t_star * qa + qb) * f_i).sum(axis=0)  # ∂f/∂t, > 0 entering
                t_star -= (f - self.level) / np.where(slope > 1e-9, slope, 1.0)
                f_i = np.exp(e0 - t_star * (t_star * qa + 2.0 * qb) - qc)
                f = f_i.sum(axis=0)
            slope = -2.0 * ((t_star * qa + qb) * f_i).sum(axis=0)
            grad = -2.0 * (f_i * (st[6:9] + t_star * qd)).sum(axis=1)  # ∇f^b(X*), (3, m)
            cosine = slope / np.maximum(np.sqrt(np.einsum("jn,jn->n", grad, grad)), 1e-12)
            hit[rows] = ((disc > 0.0) & (t_star > 0.0) & (cosine >= RAY_MIN_COSINE)
                         & (np.abs(f - self.level) < 1e-3 * self.level))
            if cosine_out is not None:
                cosine_out[rows] = cosine
            delta = rho - t_star
            if delta_out is not None:
                delta_out[rows] = delta
            if offsets is not None:
                delta = delta - offsets[rows]
            elif self.sight_bias is not None and not unbiased:
                shift = np.where(hit[rows], np.interp(cosine, *self.sight_bias), 0.0)
                delta = delta - shift
                if offsets_out is not None:
                    offsets_out[rows] = shift
            th = np.tanh(delta / sat)
            r[rows] = self.level * k * sat * th
            if not gradient:
                continue
            grad *= np.where(hit[rows], self.level * k * (1.0 - th * th) / np.where(hit[rows], slope, 1.0), 0.0)
            xs = origin[:, None] + t_star * d
            screw[:3, rows] = grad
            screw[3, rows] = xs[1] * grad[2] - xs[2] * grad[1]
            screw[4, rows] = xs[2] * grad[0] - xs[0] * grad[2]
            screw[5, rows] = xs[0] * grad[1] - xs[1] * grad[0]
        return hit, r, screw

    def _along_sight(self, x: np.ndarray, idx: np.ndarray, table: np.ndarray, origin: np.ndarray,
                     r: np.ndarray, offsets: np.ndarray | None = None,
                     offsets_out: np.ndarray | None = None) -> np.ndarray:
        """The residuals (n,) of attached points x (n, 3) seen from ``origin``, their f − C given as r (n,):
        :meth:`_ray_terms`'s where the ray crosses the part cleanly (``offsets``, ``offsets_out`` as there), r
        bounded (:meth:`_bounded`) elsewhere."""
        hit, along, _ = self._ray_terms(x, idx, table, origin, False, offsets=offsets, offsets_out=offsets_out)
        return np.where(hit, along, self._bounded(r)[0])

    def _bounded(self, r: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """f − C of a point seen along a ray whose ray does not cross its part cleanly, bounded as the ray
        residual is (C·k·σ_r·tanh(r / (C·k·σ_r))), and the factor (n,) of its derivative."""
        scale = self.level * RAY_SATURATION
        th = np.tanh(r / scale)
        return scale * th, 1.0 - th * th

    def _screws(self, kinematics: tuple, x: np.ndarray, idx: np.ndarray, d: np.ndarray,
                sight: tuple[np.ndarray, np.ndarray] | None = None) -> tuple[np.ndarray, np.ndarray]:
        """For the attached points x (n, 3) (primitive columns idx of :meth:`_prim_columns`) of T poses
        (kinematics of :meth:`_kinematics_frames`): their screws and residuals [g; X × g; f^b − C] (7, n)
        (g = ∇_X f^b), and each pose's DOF twists (T, 6, 3 + K) of :meth:`_dof_twists` (module docstring,
        "Jacobian"). ``sight`` (origin, mask (n,)): the masked points' screws and residuals along their lines
        of sight instead (:meth:`_ray_terms`, against the offsets (n,) ``sight`` carries, if any; f − C
        bounded where the ray does not cross cleanly)."""
        rot, pos, factors, partial = kinematics
        table = self._field_table(rot, pos)
        f, grad = self._attached_field(x, idx, table, gradient=True)
        twists = self._dof_twists(rot, pos, factors, partial, d)
        xt = np.ascontiguousarray(x.T)
        screw = np.empty((7, len(x)))  # [g; X × g; r], component-major
        screw[:3] = grad
        screw[3] = xt[1] * grad[2] - xt[2] * grad[1]
        screw[4] = xt[2] * grad[0] - xt[0] * grad[2]
        screw[5] = xt[0] * grad[1] - xt[1] * grad[0]
        np.subtract(f, self.level, out=screw[6])
        if sight is not None and sight[1].any():
            sel = np.flatnonzero(sight[1])
            offsets = _sight_offsets(sight)
            hit, r, s = self._ray_terms(x[sel], idx[:, sel], table, sight[0], True,
                                        offsets=None if offsets is None else offsets[sel])
            rows = sel[hit]
            screw[:6, rows] = s[:, hit]
            screw[6, rows] = r[hit]
            miss = sel[~hit]
            screw[6, miss], factor = self._bounded(screw[6, miss])
            screw[:6, miss] *= factor
        return screw, twists

    def normal_statistics(self, global_pose: np.ndarray, joint_angles: np.ndarray, points: np.ndarray,
                          attachment: np.ndarray, dofs: list[tuple[int, int]]
                          ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Eq. 4's residuals and its Gauss–Newton normal equations without the Jacobian (§4.4).

        Row i of J = [J_global, J_dofs] (:meth:`residuals_and_jacobian`) is s_iᵀ E_b, s_i = [g; X × g] the
        point's screw and E_b (6, 6 + K) the twists of (tx, ty, tz, θx, θy, θz, dofs…) with the DOFs that do
        not move the point's part b zeroed. So JᵀJ = Σ_b E_bᵀ H_b E_b and Jᵀr = Σ_b E_bᵀ S_b with the part
        moments H_b = Σ_{i∈b} s_i s_iᵀ and S_b = Σ_{i∈b} r_i s_i: O(36 n) work a frame instead of O(n K²).

        Returns r (n,) as :meth:`residuals` (attached points, their order), E (B, 6, 6 + K), H (B, 6, 6),
        S (B, 6). (:meth:`normal_statistics_frames` with one frame.)
        """
        g, a, x, att = self._check(global_pose, joint_angles, points, attachment)
        r, twists, moments, weighted = self._normal_statistics_frames(self._kinematics_frames(g[None], a[None]), x,
                                                                      None, att, self._check_dofs(dofs))
        return r, twists[0], moments[0], weighted[0]

    def normal_statistics_frames(self, global_poses: np.ndarray, joint_angles: np.ndarray, frames: FramePoints,
                                 attachment: np.ndarray, dofs: list[tuple[int, int]],
                                 sight: tuple[np.ndarray, np.ndarray] | None = None
                                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`normal_statistics` of T frames at once (G (T, 6), Θ (T, J, 3), the points of ``frames``
        with their attachment (N,), the same DOFs): the residuals (n,) of the attached points frame after
        frame, in their order, and per frame E (T, B, 6, 6 + K), H (T, B, 6, 6), S (T, B, 6) (zero moments for
        a frame without attached points); ``sight`` as in :meth:`attached_costs`."""
        g, a = self._check_frames(global_poses, joint_angles, frames)
        att = self._check_attachment(attachment, len(frames.points))
        d = self._check_dofs(dofs)
        kinematics = self._kinematics_frames(g, a)
        if len(g) == 1:
            return self._normal_statistics_frames(kinematics, frames.points, None, att, d, sight)
        out = []  # a few passes over whole frames: temporaries bounded whatever T
        for t0, t1 in _segment_groups(frames.counts, _FRAMES_PASS_POINTS):
            rows = slice(frames.starts[t0], frames.starts[t1 - 1] + frames.counts[t1 - 1])
            rot, pos, (rz, rzy), (e0, e01) = kinematics
            part = (rot[t0:t1], pos[t0:t1], (rz[t0:t1], rzy[t0:t1]), (e0[t0:t1], e01[t0:t1]))
            out.append(self._normal_statistics_frames(part, frames.points[rows], frames.frame[rows] - t0, att[rows], d,
                                                      _sight_rows(sight, rows)))
        return tuple(np.concatenate(parts) for parts in zip(*out, strict=True))

    def _normal_statistics_frames(self, kinematics: tuple, x: np.ndarray, frame: np.ndarray | None,
                                  att: np.ndarray, d: np.ndarray, sight: tuple[np.ndarray, np.ndarray] | None = None
                                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`normal_statistics_frames` on checked arrays: the T poses' stacked kinematics
        (:meth:`_kinematics_frames`), frame (N,) each point's pose (None: one pose).

        The attached points are sorted by (frame, part) (a radix sort), their fields, gradients and screws
        evaluated at once, so that each of the T·B moments H_b, S_b of Eq. 4's normal equations is one product
        over a run of consecutive points (one BLAS call per run: the same sums, in the same order, as a call
        for one frame, and no cheaper when blocked: the products are a pass over the screws either way)."""
        n_frames, n_parts, k = len(kinematics[0]), len(self.part_names), len(d)
        x, att, mask = self._select_attached(x, att)
        if frame is not None and not mask.all():
            frame = frame[mask]
        key = att if frame is None else frame * n_parts + att
        n_runs = n_frames * n_parts
        order = np.argsort(key.astype(np.int8 if n_runs < 128 else np.int16 if n_runs < 32768 else np.int32),
                           kind="stable")  # radix sort
        x, att, key = np.take(x, order, axis=0), att[order], key[order]
        if sight is not None:
            sight = _sight_rows(_sight_rows(sight, mask), order)
        screw, twists = self._screws(kinematics, x, self._prim_columns(att, None if frame is None else key // n_parts),
                                     d, sight)
        runs = np.bincount(key, minlength=n_runs)
        ends = np.cumsum(runs)
        moments = np.zeros((n_runs, 6, 6))
        weighted = np.zeros((n_runs, 6))
        s, r_sorted = screw[:6], screw[6]
        used = np.flatnonzero(runs)
        for run, start, end in zip(used.tolist(), (ends - runs)[used].tolist(), ends[used].tolist(), strict=True):
            block = s[:, start:end]  # one (6, n_b) @ (n_b, 6) product per run, as one frame's call makes
            np.matmul(block, block.T, out=moments[run])
            np.matmul(block, r_sorted[start:end], out=weighted[run])
        moments = moments.reshape(n_frames, n_parts, 6, 6)
        weighted = weighted.reshape(n_frames, n_parts, 6)
        twists_b = np.empty((n_frames, n_parts, 6, 6 + k))
        twists_b[:, :, :3, :3] = -np.eye(3)
        twists_b[:, :, 3:, :3] = 0.0
        twists_b[:, :, :, 3:6] = twists[:, None, :, :3]
        np.multiply(twists[:, None, :, 3:], self._dof_part_mask(d)[None, :, None, :], out=twists_b[:, :, :, 6:])
        r = np.empty(len(x))
        r[order] = r_sorted
        return r, twists_b, moments, weighted

    def objective(self, global_pose: np.ndarray, joint_angles: np.ndarray, points: np.ndarray,
                  attachment: np.ndarray) -> float:
        """F_t = Σ (f^b(X) − C)² over the attached points (Eq. 4), field units squared."""
        r = self.residuals(global_pose, joint_angles, points, attachment)
        return float(r @ r)

    # ---------------------------------------------------------------- skin
    def field_and_gradient(self, global_pose: np.ndarray, joint_angles: np.ndarray, points: np.ndarray,
                           part: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """f^b (N,) and ∇_X f^b (N, 3) (field units, per metre, world frame) of each point in part ``part``
        (N,) (all ≥ 0)."""
        g, a, x, att = self._check(global_pose, joint_angles, points, part)
        if len(att) and att.min() < 0:
            raise InputError("part: expected part indices ≥ 0, found −1")
        rot, pos, _, _ = self._kinematics(g, a)
        f, grad = self._attached_field(x, self._prim_columns(att), self._field_table(rot[None], pos[None]),
                                       gradient=True)
        return f, grad.T

    def closest_on_rays(self, global_poses: np.ndarray, joint_angles: np.ndarray, origin: np.ndarray,
                        directions: np.ndarray, frame: np.ndarray, *, min_range_m: float = 0.1) -> np.ndarray:
        """For rays from ``origin`` (3,) along unit ``directions`` (n, 3), ray i posed by G, Θ of frame[i]
        (G (T, 6), Θ (T, J, 3)): the point (n, 3) of each ray where it comes closest to the body, i.e. where
        some primitive's field (Eq. 2) along it peaks, the primitive whose peak is highest (the smallest
        algebraic distance |u_i|² − 1 along the ray).

        Along the ray X(s) = o + s·d, primitive i's scaled coordinates are u_i(s) = u_i(0) + s·w_i, so
        |u_i|² is least at s_i = −u_i(0)·w_i / |w_i|²: one closed form per ray and primitive, no search. The
        range is kept ≥ ``min_range_m`` (in front of the camera).
        """
        g = np.asarray(global_poses, dtype=float).reshape(-1, 6)
        a = np.asarray(joint_angles, dtype=float).reshape(len(g), self.skeleton.n_joints, 3)
        d = np.asarray(directions, dtype=float).reshape(-1, 3)
        frame = np.asarray(frame, dtype=np.intp)
        o = np.asarray(origin, dtype=float).reshape(3)
        out = np.empty_like(d)
        if len(d) == 0:
            return out
        rot, pos, _, _ = self._kinematics_frames(g, a)
        pj = self.primitives.joint
        rj = rot[:, pj]                                                          # (T, P, 3, 3)
        scaled = self._scaled_axes @ np.swapaxes(rj, -1, -2)                     # world → scaled, (T, P, 3, 3)
        centre = pos[:, pj] + (rj @ self.primitives.centres[:, :, None])[..., 0]  # (T, P, 3)
        u0 = (scaled @ (o - centre)[..., None])[..., 0]                          # the origin, scaled: (T, P, 3)
        n_prim = len(pj)
        a_prim = self._a[:-1]
        for t in np.unique(frame):
            rows = np.flatnonzero(frame == t)
            w = (d[rows] @ scaled[t].reshape(-1, 3).T).reshape(len(rows), n_prim, 3)   # u_i(s) = u0_i + s·w_i
            uw = np.einsum("npk,pk->np", w, u0[t])
            ww = np.maximum(np.einsum("npk,npk->np", w, w), 1e-12)
            reach = np.maximum(-uw / ww, min_range_m)
            rho2 = np.einsum("pk,pk->p", u0[t], u0[t]) + reach * (2.0 * uw + reach * ww)   # |u_i(s_i)|²
            best = reach[np.arange(len(rows)), np.argmax(-a_prim * (rho2 - 1.0), axis=1)]
            out[rows] = o + best[:, None] * d[rows]
        return out

    def bone_frames(self, global_pose: np.ndarray, joint_angles: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """World rotation (B, 3, 3) and position (B, 3) of each part's bone frame."""
        g, a, _ = self._check(global_pose, joint_angles, np.zeros((0, 3)))
        rot, pos, _, _ = self._kinematics(g, a)
        return rot[self.part_joint], pos[self.part_joint]

    def bone_frames_many(self, global_poses: np.ndarray, joint_angles: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`bone_frames` of T poses (T, 6), (T, J, 3): rotations (T, B, 3, 3), positions (T, B, 3)."""
        g = np.asarray(global_poses, dtype=float).reshape(-1, 6)
        a = np.asarray(joint_angles, dtype=float).reshape(len(g), self.skeleton.n_joints, 3)
        if not len(g):
            return np.zeros((0, len(self.part_joint), 3, 3)), np.zeros((0, len(self.part_joint), 3))
        rot, pos, _, _ = self._kinematics_frames(g, a)
        return rot[:, self.part_joint], pos[:, self.part_joint]

    def skin_mesh(self, global_pose: np.ndarray, joint_angles: np.ndarray, *, voxel_m: float = 0.01) -> SkinMesh:
        """The skin ∪_b {f^b = C} as a triangle mesh (marching cubes, voxel ``voxel_m`` metres)."""
        if not voxel_m > 0:
            raise InputError(f"voxel_m: expected a positive size in metres, found {voxel_m!r}")
        g, a, _ = self._check(global_pose, joint_angles, np.zeros((0, 3)))
        rot, pos, _, _ = self._kinematics(g, a)
        s, so = self._prim_transforms(rot, pos)
        return marching_cubes_skin(self, g, a, rot, pos, s, so, voxel_m)

    def sample_skin(self, global_pose: np.ndarray, joint_angles: np.ndarray, n: int,
                    rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """n points (n, 3) on the skin (area-uniform on the mesh, then projected onto f^b = C by Newton
        steps) and the part (n,) each lies on."""
        if n < 0:
            raise InputError(f"n: expected a non-negative count, found {n!r}")
        mesh = self.skin_mesh(global_pose, joint_angles, voxel_m=0.01)
        return sample_mesh(self, global_pose, joint_angles, mesh, n, rng)
