"""The person's proportions: segment-length factors of the skeleton fitted to the whole sequence.

Beyond the paper (which used a body model fitted beforehand): the generic skeleton scaled to the stature
gets every bone length wrong by a few per cent, which costs centimetres of joint error. From the poses of
a first batch fit, we fit s = (log-scales of segment groups, a common vertical offset of the root) to
Eq. 7 by Levenberg–Marquardt, with each picked frame's leg angles and root position free about the batch
fit's (``free_poses``). The few (ten) shape parameters each change the whole body, so their
Jacobian columns are taken by forward differences of the exact residuals (one evaluation of Eq. 7 per
parameter and iteration, on :meth:`BodyModel.resized` bodies). The free poses' are analytic for the points
(:meth:`BodyModel.residuals_and_jacobian_frames`) and differences for the few rows without points, every
frame's DOF of a kind at once (a frame's rows depend on its own pose alone). A Gaussian prior on the
log-scales (σ = 0.08, i.e. ±8 %) keeps unobserved segments at the generic proportions, and one on the thigh's
against the shank's (σ = 0.05) keeps the knee from sliding along the leg.

Groups (left and right alike): pelvis width (hip joints), thigh (hip → knee), shank (knee → ankle),
trunk (spine, neck, head), upper arm and forearm, and the whole body's size; plus three girths (the trunk's
widths and depths, the limbs' radii, and the thighs' against the other limbs': people are not all built
alike, and a heavy person's thighs grow more than their knees, calves and arms).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import scipy.sparse as sp

from tracking.body import BodyModel, BodyShape
from tracking.frame_terms import OutlinePoints, Outlines
from tracking.hinges import Hinge
from tracking.parallel import FramePool, split_frames
from tracking.skeleton import Skeleton, forward_kinematics
from tracking.solver import levenberg_marquardt

SEGMENT_GROUPS: dict[str, tuple[str, ...]] = {
    "pelvis": ("LeftUpLeg", "RightUpLeg"),
    "thigh": ("LeftLeg", "RightLeg"),
    "shank": ("LeftFoot", "RightFoot"),
    "trunk": ("Spine", "Spine1", "Neck1", "Head"),
    "upper_arm": ("LeftForeArm", "RightForeArm"),
    "forearm": ("LeftHand", "RightHand"),
    "overall": (),
}


def rescale(skeleton: Skeleton, log_scales: np.ndarray) -> Skeleton:
    """The skeleton with each group's bone offsets (the offsets of the listed child joints) scaled."""
    offsets = skeleton.offsets.copy()
    end_sites = skeleton.end_sites.copy()
    for (group, joints), s in zip(SEGMENT_GROUPS.items(), log_scales, strict=True):
        if group == "overall":
            offsets *= np.exp(s)
            end_sites *= np.exp(s)
        for name in joints:
            if name in skeleton.names:
                offsets[skeleton.index(name)] *= np.exp(s)
    return replace(skeleton, offsets=offsets, end_sites=end_sites)


FOOT_PARTS = ("left_foot", "right_foot")
# free_poses: the joints whose angles move with the proportions in each picked frame (the legs', whose lengths
# the poses co-adapt with: fitted under poses held from a fit with the generic skeleton, the shank came out
# 3–5 % long and the thigh short; given the true poses, within 0.6 %)
FREE_LEG_JOINTS = ("LeftUpLeg", "LeftLeg", "LeftFoot", "RightUpLeg", "RightLeg", "RightFoot")


def _free_pose_dofs(skeleton: Skeleton) -> list[tuple[int, int]]:
    """(joint, Euler slot) of every angle of :data:`FREE_LEG_JOINTS` the skeleton has (free_poses)."""
    return [(skeleton.index(n), k) for n in FREE_LEG_JOINTS if n in skeleton.names for k in range(3)]


def _pose_types(skeleton: Skeleton, free_poses: bool) -> int:
    """The DOF types of each picked frame's free pose: its legs' Euler angles, then its root position (0 when
    the poses are held)."""
    return len(_free_pose_dofs(skeleton)) + 3 if free_poses else 0


def sole_heights(body: BodyModel, global_poses: np.ndarray, joint_angles: np.ndarray) -> np.ndarray:
    """(T,) height (m) of the lowest point of either foot's ellipsoids in each frame.

    The lowest point of an ellipsoid with centre c and semi-axes M = R·A·diag(r) is c_z − ‖Mᵀ e_z‖.
    """
    rotations, positions = forward_kinematics(body.skeleton, global_poses, joint_angles)
    return _soles(body, rotations, positions)


def _soles(body: BodyModel, rotations: np.ndarray, positions: np.ndarray) -> np.ndarray:
    """:func:`sole_heights` from the joints' world rotations (T, J, 3, 3) and positions (T, J, 3)."""
    prims = body.primitives
    feet = [body.part_names.index(n) for n in FOOT_PARTS if n in body.part_names]
    sel = np.flatnonzero(np.isin(prims.part, feet))
    r = rotations[:, prims.joint[sel]]                                   # (T, P, 3, 3)
    centre_z = positions[:, prims.joint[sel], 2] + np.einsum("tpk,pk->tp", r[:, :, 2, :], prims.centres[sel])
    axes_z = np.einsum("tpk,pkl->tpl", r[:, :, 2, :], prims.axes[sel]) * prims.radii[sel][None]   # (T, P, 3)
    return np.min(centre_z - np.linalg.norm(axes_z, axis=2), axis=1)


TRUNK_GIRTH = ("pelvis_width", "pelvis_depth", "waist_width", "waist_depth", "chest_width", "chest_depth")
LIMB_GIRTH = ("deltoid_radius", "upper_arm_radius", "forearm_radius", "wrist_radius", "thigh_radius",
              "knee_radius", "calf_radius", "ankle_radius")


# the girths fitted after the segment groups' log-scales (regirth's arguments, in order). The thighs' own girth
# (session 11): a heavy person's thighs grow more than the other limbs (the robustness sweep's heavy body: thighs
# ×1.33, calves ×1.25, knees and ankles as generic). Its lower-body MPJPE over seeds 0, 1, 2: 20.0 / 18.7 / 17.6
# → 17.5 / 17.0 / 15.6 mm, knee 4.24 / 3.02 / 2.84 → 2.96 / 2.68 / 2.47°; nine sequences × two seeds 19.74 →
# 19.86 mm, knee 3.60 → 3.55°; the robustness sweep 16.52 → 16.44 mm, knee 2.92 → 2.92°
GIRTHS = ("trunk", "limbs", "thighs")
N_GROUPS = len(SEGMENT_GROUPS) + len(GIRTHS)  # the shape's unknowns: x[:N_GROUPS] of the fit


def regirth(shape: BodyShape, log_trunk: float, log_limbs: float, log_thighs: float = 0.0) -> BodyShape:
    """The body shape with the trunk's widths/depths and the limbs' radii scaled by e^log_trunk, e^log_limbs,
    and the thighs' radius by e^log_thighs on top."""
    values = {k: getattr(shape, k) * np.exp(log_trunk) for k in TRUNK_GIRTH}
    values.update({k: getattr(shape, k) * np.exp(log_limbs) for k in LIMB_GIRTH})
    values["thigh_radius"] *= np.exp(log_thighs)
    return replace(shape, **values)


def _shaped(skeleton: Skeleton, shape: BodyShape, groups: np.ndarray) -> tuple[Skeleton, BodyShape]:
    """The skeleton and body shape of the fit's shape unknowns ``groups`` (N_GROUPS,): the segment groups'
    log-scales (:func:`rescale`), then the girths (:data:`GIRTHS`, :func:`regirth`)."""
    return rescale(skeleton, groups[:len(SEGMENT_GROUPS)]), regirth(shape, *groups[len(SEGMENT_GROUPS):N_GROUPS])


@dataclass(frozen=True)
class _Rows:
    """The soft rows of the proportions fit: the log-scales' prior (σ ``prior_sigma``), the thigh against the
    shank (σ ``ratio_sigma``), and the floor contact (``floor_weight`` per metre) of the ``n_floor`` lowest
    soles."""

    prior_sigma: float
    ratio_sigma: float
    floor_weight: float
    n_floor: int
    angle_sigma: float = 0.2      # rad: each picked frame's leg angles about the held ones (free_poses)
    position_sigma: float = 0.03  # m: its root position about the held one
    hinge_weight: float = 50.0    # per radian off the axis: the free poses' hinge joints (fit_proportions' hinges)


class ProportionTerms:
    """Eq. 7's residuals over the proportions fit's unknowns x (log-scales, girths, root offset; with
    ``free_poses`` also each picked frame's leg angles and root position about the held ones, type after type:
    x[n_shape + c·F + t] is DOF type c of frame t), the picked frames' points held, with their attachment and
    the body of the last x: one in each process of a pool (:meth:`tracking.parallel.FramePool.build`), each
    taking some of the column groups of the Jacobian (:meth:`columns`: one evaluation per shape unknown, most
    of the fit's time, and the poses' group, :meth:`pose_columns`), which :meth:`jacobian` assembles."""

    def __init__(self, skeleton: Skeleton, shape: BodyShape, clouds: list[np.ndarray], global_poses: np.ndarray,
                 joint_angles: np.ndarray, max_distance_m: float, rows: _Rows, outlines: Outlines | None = None,
                 sight_origin: np.ndarray | None = None, free_poses: bool = False,
                 hinges: tuple[Hinge, ...] = ()) -> None:
        self.skeleton, self.shape, self.rows = skeleton, shape, rows
        self.base = BodyModel(skeleton, shape)
        # the picked frames' points, evaluated at once: each frame's cloud, then one point per outline ray
        # (tracking.frame_terms), placed where the ray passes closest to the body at every re-attachment
        self._outline = OutlinePoints(clouds, outlines)
        self.points = self._outline.frames
        self.attachment = np.full(len(self.points.points), -1)
        # the clouds' points measured along their lines of sight (as in the batch fits, tracking.frame_terms)
        self._sight = self._outline.sight(sight_origin)
        self.global_poses, self.angles = global_poses, joint_angles
        self.max_distance_m = max_distance_m
        self.n_groups = N_GROUPS                  # segment groups, then the girths (GIRTHS)
        self.n_shape = self.n_groups + 1          # … and the root offset
        # with free_poses: the DOF types of every picked frame, its legs' Euler angles, then its root position
        self.pose_dofs = _free_pose_dofs(skeleton) if free_poses else []
        self.n_types = _pose_types(skeleton, free_poses)
        # the free poses' hinge joints (none when the poses are held: their rows would not depend on x)
        self.hinges = tuple(h for h in hinges if h.joint in skeleton.names) if free_poses else ()
        # each DOF type's σ about the held pose (the prior rows')
        self._pose_sigma = (np.repeat([rows.angle_sigma, rows.position_sigma], [len(self.pose_dofs), 3])
                            if free_poses else np.zeros(0))
        self.n_frames = len(global_poses)
        self.n_unknowns = self.n_shape + self.n_types * self.n_frames
        self._built: dict[bytes, BodyModel] = {}  # the last body built (the root offset x[-1] changes no body)
        self._last: dict[bytes, np.ndarray] = {}  # the last residuals (the solver asks for them twice at each x)
        self._row_frame = np.zeros(0, dtype=np.intp)  # the picked frame of each residual row at the last x (−1: none)

    def _pose_deltas(self, x: np.ndarray) -> np.ndarray:
        """(n_types, F) the poses' unknowns of x, type after type."""
        return x[self.n_shape:].reshape(self.n_types, self.n_frames)

    def _posed(self, x: np.ndarray) -> tuple[BodyModel, np.ndarray, np.ndarray]:
        """The body of x's shape, and the picked frames' G (F, 6) and Θ (F, J, 3) at x (kinematics prefetched)."""
        g = self.global_poses.copy()
        g[:, 2] += x[self.n_groups]
        angles = self.angles
        if self.n_types:
            deltas = self._pose_deltas(x)
            angles = angles.copy()
            for c, (joint, slot) in enumerate(self.pose_dofs):
                angles[:, joint, slot] += deltas[c]
            g[:, :3] += deltas[len(self.pose_dofs):].T
        key = x[:self.n_groups].tobytes()
        if key not in self._built:
            self._built.clear()
            self._built[key] = self.base.resized(*_shaped(self.skeleton, self.shape, x[:self.n_groups]))
        body = self._built[key]
        body.prefetch_kinematics(g, angles)
        return body, g, angles

    def reattach(self, x: np.ndarray) -> None:
        body, g, angles = self._posed(x)
        self._outline.place(body, g, angles)
        self.attachment[:] = body.attach_frames(g, angles, self.points, max_distance_m=self.max_distance_m,
                                                prefer_inside=False if self._sight is None else self._sight[1])
        self._last.clear()  # the residuals depend on the attachment

    def residuals(self, x: np.ndarray) -> np.ndarray:
        """The points' residuals (Eq. 4, frame t's scaled by 1/√n_t), then the soft rows (:class:`_Rows`)."""
        key = x.tobytes()
        if key in self._last:
            return self._last[key]
        body, g, angles = self._posed(x)
        points, attachment = self.points, self.attachment
        r = body.residuals_frames(g, angles, points, attachment, self._sight)
        others, lowest, hinge_frames, n_prior = self._soft_rows(x, body, g, angles)
        self._row_frame = np.concatenate([points.frame[attachment >= 0], np.full(self.n_groups + 1, -1), lowest,
                                          hinge_frames, np.full(n_prior, -1)])
        self._last.clear()
        self._last[key] = np.concatenate([r * self._point_scales(), others])
        return self._last[key]

    def _point_scales(self) -> np.ndarray:
        """(n,) 1/√n_k of each attached point's frame k (n_k its attached points)."""
        attached = np.bincount(self.points.frame[self.attachment >= 0], minlength=self.n_frames)
        return np.repeat(1.0 / np.sqrt(np.maximum(attached, 1)), attached)

    def _soft_rows(self, x: np.ndarray, body: BodyModel, g: np.ndarray, angles: np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
        """The rows after the points' (:class:`_Rows`) at x (``body``, G, Θ of :meth:`_posed`): the shape's
        prior, thigh against shank, the floor, the hinges, the free poses' prior; with the frames of the floor's
        and the hinges' rows and the count of the poses' prior rows."""
        thigh, shank = list(SEGMENT_GROUPS).index("thigh"), list(SEGMENT_GROUPS).index("shank")
        rows = self.rows
        parts = [x[:self.n_groups] / rows.prior_sigma * 0.1]
        # thigh against shank: the surface barely says where the knee sits along the leg, so their ratio
        # keeps near the generic one (log-ratio σ = ratio_sigma)
        parts.append(np.array([(x[thigh] - x[shank]) / rows.ratio_sigma * 0.1]))
        # floor contact: in the lower third of the frames (stance) the lowest sole touches z = 0
        kinematics = [body._kinematics(g[k], angles[k]) for k in range(len(g))]  # prefetched by _posed
        heights = _soles(body, np.stack([kin[0] for kin in kinematics]), np.stack([kin[1] for kin in kinematics]))
        lowest = np.argsort(heights, kind="stable")[: rows.n_floor]
        parts.append(rows.floor_weight * heights[lowest])
        # the free poses' hinge joints turning about their axis: hinge_weight·(R h − h), each row of its frame
        # (tracking.hinges; as the refinement keeps them)
        for hinge in self.hinges:
            j = self.skeleton.index(hinge.joint)
            parts.append(rows.hinge_weight * hinge.off_axis(angles[:, j]).ravel())
        hinge_frames = np.tile(np.repeat(np.arange(len(g)), 3), len(self.hinges))
        # the free poses held near the batch fit's (σ angle_sigma, position_sigma), as weakly as the shape's prior
        n_prior = 0
        if self.n_types:
            parts.append((self._pose_deltas(x) / self._pose_sigma[:, None] * 0.1).ravel())
            n_prior = self.n_types * self.n_frames
        return np.concatenate(parts), lowest, hinge_frames, n_prior

    @property
    def n_column_groups(self) -> int:
        """Column groups of :meth:`columns`: each shape unknown, then (with free poses) all DOF types at once."""
        return self.n_shape + (1 if self.n_types else 0)

    def columns(self, x: np.ndarray, groups: slice, step: float) -> np.ndarray:
        """The Jacobian's columns of the column groups ``groups`` at x (rows, one per shape unknown and
        :attr:`n_types` for the poses' group). A shape unknown's: the forward difference (r(x + step·e) −
        r(x))/step (one evaluation; it changes the whole body). The poses' group: :meth:`pose_columns`."""
        r = self.residuals(x)
        chosen = range(*groups.indices(self.n_column_groups))
        out = np.empty((len(r), sum(self.n_types if i == self.n_shape else 1 for i in chosen)))
        column = 0
        for i in chosen:
            if i == self.n_shape:
                out[:, column:column + self.n_types] = self.pose_columns(x, step)
                column += self.n_types
                continue
            xp = x.copy()
            xp[i] += step
            out[:, column] = (self.residuals(xp) - r) / step
            column += 1
        return out

    def pose_columns(self, x: np.ndarray, step: float) -> np.ndarray:
        """(rows, n_types): each row's derivative with respect to DOF type c of its own frame (a frame's rows
        depend on its own pose alone, and its attachment is held, so :meth:`jacobian` spreads column c over
        the type's F columns by the rows' frames). The points' rows analytic (Eq. 4 through forward kinematics,
        :meth:`BodyModel.residuals_and_jacobian_frames`); the floor's and the hinges' by forward differences
        of their rows alone, every frame's unknown of a type stepped at once; the rest (the shape's prior and
        the poses' own, which :meth:`jacobian` fills in exactly) zero. The differences of the points' rows, one
        evaluation of every point per type, had taken most of the fit's time (21 of its 32 evaluations a step)."""
        r = self.residuals(x)
        body, g, angles = self._posed(x)
        _, j_global, j_dofs = body.residuals_and_jacobian_frames(g, angles, self.points, self.attachment,
                                                                 self.pose_dofs, self._sight)
        scales = self._point_scales()[:, None]
        n_points, n_dofs = len(scales), len(self.pose_dofs)
        out = np.zeros((len(r), self.n_types))
        out[:n_points, :n_dofs] = j_dofs * scales
        out[:n_points, n_dofs:] = j_global[:, :3] * scales
        soft = r[n_points:]
        for c in range(self.n_types):
            xp = x.copy()
            xp[self.n_shape + c * self.n_frames:self.n_shape + (c + 1) * self.n_frames] += step
            out[n_points:, c] = (self._soft_rows(xp, *self._posed(xp))[0] - soft) / step
        return out

    def jacobian(self, differences: np.ndarray, row_frame: np.ndarray) -> sp.csr_matrix:
        """The Jacobian (rows, n_unknowns) at x from :meth:`columns`' differences of every column group at x and
        the picked frame of each of x's residual rows (``row_frame``, −1: none; ``_row_frame`` after
        :meth:`residuals` of x): the shape's columns dense; DOF type c's difference spread over its F columns,
        each keeping its frame's point and floor rows; the poses' prior rows exact."""
        rows = len(differences)
        n_pose = self.n_types * self.n_frames
        shape = sp.csr_matrix(differences[:, :self.n_shape])
        if not self.n_types:
            return shape
        framed = np.flatnonzero(row_frame >= 0)
        types = np.arange(self.n_types)
        row_index = np.concatenate([np.tile(framed, self.n_types), rows - n_pose + np.arange(n_pose)])
        col_index = np.concatenate([(types[:, None] * self.n_frames + row_frame[framed][None]).ravel(),
                                    np.arange(n_pose)])
        values = np.concatenate([differences[framed, self.n_shape:].T.ravel(),
                                 np.repeat(0.1 / self._pose_sigma, self.n_frames)])
        pose = sp.csr_matrix((values, (row_index, col_index)), shape=(rows, n_pose))
        return sp.hstack([shape, pose], format="csr")


POSE_COLUMNS_COST = 4.5  # ProportionTerms.pose_columns against one shape column (measured: 19 against 4.2 ms)


def _proportion_terms(groups: slice, *args) -> ProportionTerms:
    return ProportionTerms(*args)


def _reattach_terms(groups: slice, terms: ProportionTerms, x: np.ndarray) -> None:
    terms.reattach(x)


def _columns(groups: slice, terms: ProportionTerms, x: np.ndarray, step: float) -> np.ndarray:
    return terms.columns(x, groups, step)


def fit_proportions(skeleton: Skeleton, shape, clouds: list[np.ndarray], global_poses: np.ndarray,
                    joint_angles: np.ndarray, *, max_distance_m: float = 0.1, prior_sigma: float = 0.08,
                    max_iterations: int = 6, frames: int = 12, floor_weight: float = 10.0, ratio_sigma: float = 0.05,
                    pool: FramePool | None = None, outlines: Outlines | None = None,
                    sight_origin: np.ndarray | None = None, free_poses: bool = True, hinges: tuple[Hinge, ...] = (),
                    hinge_weight: float = 50.0
                    ) -> tuple[Skeleton, BodyShape, np.ndarray, np.ndarray]:
    """Fit segment log-scales, the girths (:data:`GIRTHS`) and a root height offset to the picked frames' poses.

    clouds: T × (N_t, 3); global_poses (T, 6); joint_angles (T, J, 3).
    Returns (skeleton, body shape, log-scales (groups + girths, :data:`N_GROUPS`), vertical offset (m)). Uses at most
    ``frames`` evenly spread frames that have points. The ground is z = 0: ``floor_weight`` (per metre)
    pulls the lowest soles of the third of the frames where they are lowest (the stance frames, also when
    running) onto it, which fixes the leg length that a cloud seen from above the hips cannot. 10 rather than
    30: with the tracked (not the true) poses, the heavier pull made the shank 3–5 % long on every sequence.
    Nine sequences, seeds 0 and 1: 22.27 → 21.91 mm, knee 3.95 → 3.99°; at 1 500 points a frame, three seeds,
    22.45 → 22.03 mm (better on each seed), and a weight of 3 gave 22.64 against 21.80 on two. A floor that is
    not quite at z = 0 in a user's calibration also pulls less.
    ``ratio_sigma``: a prior on the thigh's log-scale against the shank's. A surface fit hardly sees where
    the knee sits along the leg; without it the fit traded one for the other (subject 09's run: thigh 6–13 %
    short, shank 5–12 % long, the knee placed high). Over seven sequences × three seeds, mean lower-body
    MPJPE 36.9 mm without, 36.5 / 36.1 / 35.8 mm at σ = 0.06 / 0.03 / 0.015 (with the poses held). 0.05 since
    the poses are freed: the shipped CMU subjects' thigh-to-shank ratios spread by 0.05 in log (0.07 with
    subject 05's 0.83; 02's is 1.04, the generic 0.94), and 0.03 held such people back. Nine sequences × two
    seeds, 20.22 / 20.79 → 20.18 / 20.79 mm, knee 3.72 / 3.83 → 3.71 / 3.79° (walk → run 31.5 / 31.8 →
    30.8 / 30.6); in ``benchmarks/robustness.py`` the heavy body's knee 4.77 → 4.19°, the capsule body's
    4.91 → 4.42°, subject 02's run 22.1 → 21.6 mm, no row worse by more than 0.1 mm.

    ``free_poses``: the picked frames' leg angles (:data:`FREE_LEG_JOINTS`) and root positions are fitted with
    the lengths, each held near the given pose (σ 0.2 rad, 3 cm); else the poses are held. Poses fitted with
    the generic skeleton have adapted to its lengths, and held, they hold the lengths there (the shank 3–5 %
    long, the thigh-to-shank ratio low); nine sequences × two seeds, mean lower-body MPJPE 21.9 → 20.9 mm,
    knee 3.99 → 3.84° (seed 0: the sample walk 19.0 → 13.9, the capsule run 32.4 → 29.4, the run → walk
    20.7 → 21.1), for 0.5 → 2.6 s of CPU on the sample walk's fit. Only the shape is returned; the batch fits
    that follow fit the poses again. σ 0.1 → 0.2 rad (session 9): nine sequences × two seeds 20.18 / 20.79 →
    20.04 / 20.29 mm, knee 3.71 / 3.79 → 3.74 / 3.77° (0.05 rad: 20.60 / 21.24; 0.4: 19.76 / 20.48, but the
    heavy and capsule bodies' knees 0.4° worse; 3 → 6 cm for the root: 19.99 / 20.76); robustness rows 6 m
    away 37.3 → 35.5, 320×240 30.6 → 29.5, the capsule body's knee 4.42 → 4.16°, the treadmill without
    ``background/`` 25.9 → 27.2 mm.
    ``hinges`` (:func:`tracking.hinges.model_hinges`, the knees): with ``free_poses``, each picked frame's
    hinge joints are held on their axis by rows ``hinge_weight``·(R h − h), as the refinement holds them;
    their three free angles had turned them off it. Nine sequences × seeds 0, 1 (session 13): 18.30 / 17.56 →
    17.90 / 17.56 mm, knee 3.24 / 3.29 → 3.19 / 3.28° (15: 17.96 / 17.49 mm, knee 3.20 / 3.33°); the
    robustness sweep 14.07 → 13.99 mm, knee 2.64 → 2.60° (24 rows better, 12 worse).

    ``pool``: the Jacobian's finite-difference column groups shared out between its processes, each holding
    the picked frames (:class:`ProportionTerms`). One difference vector per group crosses the pipe (a DOF
    type's, not its F columns: about 5 MB for 12 frames of 1 000 points and their outlines, where the spread
    columns took 45 MB), and the Jacobian is assembled sparse here (:meth:`ProportionTerms.jacobian`): the sample walk's
    fit 2.5–2.7 → 1.9–2.0 s with one worker (on a machine about 3× slower than session 13's; there, 0.85 →
    0.64 s once the poses' columns were analytic, session 15). The result is the same without it. ``outlines``,
    ``sight_origin``: as in :class:`tracking.problem.SequenceProblem`.
    """
    usable = [t for t in range(len(clouds)) if len(clouds[t]) > 0]
    if not usable:
        return skeleton, shape, np.zeros(N_GROUPS), np.zeros(1)
    pick = np.array(usable)[np.unique(np.linspace(0, len(usable) - 1, min(frames, len(usable))).astype(int))]
    n_groups = N_GROUPS
    picked = [np.asarray(clouds[t], dtype=float) for t in pick]
    rows = _Rows(prior_sigma, ratio_sigma, floor_weight, max(1, len(pick) // 3), hinge_weight=hinge_weight)
    pool = pool if pool is not None else FramePool(workers=0)
    # the Jacobian's column groups (ProportionTerms.columns) shared out between the processes, each holding every
    # picked frame
    shares = split_frames([1.0] * (n_groups + 1) + ([POSE_COLUMNS_COST] if free_poses else []), pool.parts)
    picked_outlines = None if outlines is None else Outlines(outlines.origin, tuple(outlines.rays[t] for t in pick))
    handle = pool.build(_proportion_terms, shares, skeleton, shape, picked, global_poses[pick], joint_angles[pick],
                        max_distance_m, rows, picked_outlines, sight_origin, free_poses, hinges)
    try:
        here: ProportionTerms = handle.value
        n_unknowns = here.n_unknowns

        def reattach(x):
            pool.run_blocks(_reattach_terms, shares, handle, x)  # every process's copy alike

        def residuals_and_jacobian(x):
            r = here.residuals(x)
            row_frame = here._row_frame.copy()  # of x's rows (the columns evaluate other x)
            return r, here.jacobian(np.concatenate(pool.run_blocks(_columns, shares, handle, x, 1e-5), axis=1),
                                    row_frame)

        x0 = np.zeros(n_unknowns)
        reattach(x0)
        result = levenberg_marquardt(here.residuals, residuals_and_jacobian, x0, max_iterations=max_iterations,
                                     on_accept=reattach)
    finally:
        pool.release(handle)
    x = result.x
    return (*_shaped(skeleton, shape, x[:n_groups]), x[:n_groups], x[n_groups:n_groups + 1])
