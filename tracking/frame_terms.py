"""The per-frame data terms of the sequence problems, kept in the process that evaluates them (beyond the paper).

Eq. 7 is a sum over frames, Σ_t F_t, and F_t (Eq. 4) needs only frame t's cloud, its attachment (Eq. 3) and
its pose (G_t, Θ_t). :class:`FrameTerms` owns all of that for a contiguous block of frames — the points, the
current attachment, the bone frames each frame was last attached at, the attachments of the last few merit
evaluations — and answers with per-frame arrays only: the merit costs F_t/N_t (T_b,), Σ r² and n_t (T_b,),
and each frame's normal-equation block JᵀJ_t (q, q) and Jᵀr_t (q,) (from the part moments,
:func:`moment_normal`). :class:`FrameBlocks` holds one FrameTerms per block of a problem's frames: the first
in this process, the others resident in the workers of a :class:`tracking.parallel.FramePool` (built
there, from the clouds the workers inherited, so no cloud crosses a pipe), and joins their answers in frame
order. The priors, the scaling √(w_t/n_t), the assembly of JᵀJ and the solver stay with the problem
(:mod:`tracking.problem`), in this process.

Each frame's arithmetic is the same whatever frames are batched with it (the frame-batched kernels of
:class:`tracking.body.BodyModel` work frame by frame on sorted runs; the arrays a block receives are made
C-contiguous, the layout they have after a pipe, since numpy picks its matmul kernel by the layout), and
every FrameTerms holds its own copy of the body with its own kinematics cache (every pose by the vectorised
pass), so the per-frame arrays — and so the fits — are the same for any number of workers, bit for bit.

Outline rays (beyond the paper, :class:`Outlines`): camera 0's rays through the outline of the person's
foreground graze the skin, a lateral cue as sharp as a pixel where the stereo range is not (centimetres at
4–7 m). Each ray adds one data point to its frame, the point where it comes closest to the body
(:meth:`BodyModel.closest_on_rays`), moved there again at every re-attachment and attached by Eq. 3 like
any other: F_t then also asks the body to touch its outline rays, no nearer and no farther. Over the nine
sequences of ``benchmarks/tracking.py`` (seed 0), mean lower-body MPJPE 32.3 → 28.9 mm and knee RMSE
5.6 → 4.9°, every sequence better (the sample run 42.8 → 32.0 mm, the capsule run 50.3 → 45.6); seeds 1
and 2: 33.9 → 30.0 mm, 18 of 18 better. An outline point weighs as a cloud point: at half that weight
30.3 mm, at three times 31.5 (the treadmill 25 → 37). The proportions fit holds them too
(:class:`tracking.proportions.ProportionTerms`): the widths of the limbs and the trunk show in the
silhouette (seed 0: 28.9 → 28.1 mm, the capsule bodies 1.9 mm each; seeds 1 and 2: 30.0 → 29.4).

Lines of sight (beyond the paper, ``sight_origin``): given where the clouds' ranges were measured from,
each cloud point's residual is measured along its own ray from there and it is attached to the part it
lies inside (:mod:`tracking.body`, "Residual along the line of sight"); the outline points keep f − C.
Over the nine sequences (mean lower-body MPJPE / knee RMSE), seed 0: 27.3 mm / 4.64° → 24.2 mm / 4.26°;
seeds 1 and 2: 27.7 / 4.62 → 23.6 / 4.19; 23 of the 27 (sequence, seed) runs better.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tracking.body import BodyModel, FramePoints
from tracking.parallel import FramePool, Shared, join_blocks, split_frames

MERIT_MEMORY = 3  # merit evaluations whose attachments are kept (the solver re-attaches at the last or the one before)


@dataclass(frozen=True)
class Outlines:
    """Camera 0's outline rays of T frames: ``origin`` (3,) world metres (the camera's centre) and ``rays``
    T × (K_t, 3) unit world directions from it through the outline of the person's foreground
    (:func:`stereo.segment.foreground_outline`); every one grazes the skin."""

    origin: np.ndarray
    rays: tuple[np.ndarray, ...]

    def frames(self, frames: slice) -> Outlines:
        """The outlines of ``frames`` only."""
        return Outlines(self.origin, self.rays[frames])


class OutlinePoints:
    """Frames' points as the data terms hold them: each frame's cloud, then one point per outline ray of the
    frame (none for a frame without points), in one :class:`FramePoints` (``frames``); :meth:`place` moves
    each ray's point to where the ray passes closest to the body."""

    def __init__(self, clouds: list[np.ndarray], outlines: Outlines | None) -> None:
        given = outlines.rays if outlines is not None else (None,) * len(clouds)
        rays = [np.zeros((0, 3)) if r is None or not len(c) else np.asarray(r, dtype=float).reshape(-1, 3)
                for c, r in zip(clouds, given, strict=True)]
        self.frames = FramePoints.of([np.concatenate([np.asarray(c, dtype=float).reshape(-1, 3), np.zeros((len(r), 3))])
                                      for c, r in zip(clouds, rays, strict=True)])
        self.counts = np.array([len(r) for r in rays], dtype=np.intp)  # outline points per frame
        self.cloud_counts = np.array([len(c) for c in clouds], dtype=np.intp)  # cloud points per frame
        layout = np.stack([self.cloud_counts, self.counts], axis=1).reshape(-1)
        self.is_outline = np.repeat(np.tile([False, True], len(clouds)), layout)  # (N,) over frames.points
        self.rows = np.flatnonzero(self.is_outline)
        self.rays = np.concatenate(rays) if rays else np.zeros((0, 3))
        self.frame = np.repeat(np.arange(len(clouds)), self.counts)
        self.origin = None if outlines is None else np.asarray(outlines.origin, dtype=float)

    def sight(self, origin: np.ndarray | None) -> tuple[np.ndarray, np.ndarray] | None:
        """The ``sight`` argument of :class:`BodyModel`'s frame methods for these points: the clouds' points
        measured along their lines of sight from ``origin`` (3,), the outline points by f − C; None without an
        origin."""
        if origin is None:
            return None
        return np.asarray(origin, dtype=float).reshape(3), ~self.is_outline

    def place(self, body: BodyModel, global_poses: np.ndarray, angles: np.ndarray) -> None:
        """Each outline ray's point where the ray comes closest to ``body`` at these poses
        (:meth:`BodyModel.closest_on_rays`)."""
        if len(self.rows):
            self.frames.points[self.rows] = body.closest_on_rays(global_poses, angles, self.origin, self.rays,
                                                                 self.frame)


@dataclass(frozen=True)
class SequenceSlice:
    """Where a problem's T clouds come from: frame t is ``clouds[start + t]`` of a sequence (shared in the
    pool before its workers were forked, :meth:`tracking.parallel.FramePool.share`), emptied where the
    problem's own cloud is empty (the refinement drops lost frames); its outline rays, if any, those of frame
    ``start + t`` of ``outlines`` (shared there too)."""

    clouds: list[np.ndarray]
    start: int
    outlines: Outlines | None = None


def moment_normal(twists: np.ndarray, moments: np.ndarray, weighted: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """JᵀJ = Σ_b E_bᵀ H_b E_b (q, q) and Jᵀr = Σ_b E_bᵀ S_b (q,) from twists E (B, 6, q), moments H (B, 6, 6)
    and S (B, 6) (:meth:`BodyModel.normal_statistics`, Eq. 4's normal equations); parts without points
    (H_b = 0) are skipped. For T frames at once (E (T, B, 6, q), H (T, B, 6, 6), S (T, B, 6)): (T, q, q) and
    (T, q), every part summed (those without points add exact zeros); each frame's product is one matmul of
    the stack, the same whatever frames are stacked with it."""
    if twists.ndim == 3:
        used = np.flatnonzero(moments[:, 0, 0] > 0.0) if len(moments) else np.zeros(0, dtype=int)
        a, v = moment_normal(twists[None, used], moments[None, used], weighted[None, used])
        return a[0], v[0]
    lead, q = twists.shape[0], twists.shape[-1]
    he = np.matmul(moments, twists).reshape(lead, -1, q)
    flat = twists.reshape(lead, -1, q).transpose(0, 2, 1)
    return flat @ he, (flat @ weighted.reshape(lead, -1, 1))[..., 0]


class FrameTerms:
    """The data terms F_t (Eq. 4) of a block of T_b frames, with their state: the points (one
    :class:`FramePoints`), the attachment (Eq. 3, (N,)), the bone frames each frame was last attached at, and
    the attachments found by the last :data:`MERIT_MEMORY` merit evaluations (by their integer keys).

    Every method takes the block's poses G (T_b, 6) and joint angles Θ (T_b, J, 3) and returns per-frame
    arrays only. ``body`` is copied with empty caches (:meth:`BodyModel.__getstate__`): each process's
    FrameTerms computes its kinematics itself, as any other would."""

    def __init__(self, body: BodyModel, clouds: list[np.ndarray], *, max_distance_m: float, tolerance_m: float,
                 dofs: list[tuple[int, int]], outlines: Outlines | None = None,
                 sight_origin: np.ndarray | None = None) -> None:
        # its own kinematics cache, room for two sets of the block's poses (the solver comes back to the last
        # or the one before), every pose computed by the vectorised pass (_pose)
        self.body = body.with_empty_caches(poses=2 * len(clouds) + 2)
        # a frame's points: its cloud, then one point per outline ray, placed on the rays by every re-attachment
        self._outline = OutlinePoints(clouds, outlines)
        self.frames = self._outline.frames
        self.max_distance_m = max_distance_m
        self.tolerance_m = tolerance_m
        self.dofs = list(dofs)
        n_frames, n_parts = len(clouds), len(body.part_names)
        self.attachment = np.full(len(self.frames.points), -1, dtype=np.intp)
        self._last_rot = np.zeros((n_frames, n_parts, 3, 3))
        self._last_pos = np.zeros((n_frames, n_parts, 3))
        self._attached = np.zeros(n_frames, dtype=bool)
        self._counts: np.ndarray | None = None
        self._frame_of_attached: np.ndarray | None = None
        self._merits: dict[int, tuple[np.ndarray, np.ndarray | None]] = {}
        # the clouds' points measured along their lines of sight from sight_origin (BodyModel._ray_terms), each
        # against the skin moved back by the body's range bias (BodyModel.sight_bias) as found with its
        # attachment, and held with it (None without a bias: nothing to hold)
        self._sight = self._outline.sight(sight_origin)
        self._sight_offsets = (None if self._sight is None or body.sight_bias is None
                               else np.zeros(len(self.frames.points)))

    def _pose(self, global_poses: np.ndarray, angles: np.ndarray) -> None:
        """The block's kinematics at these poses, every pose by the one vectorised pass
        (:meth:`BodyModel.prefetch_kinematics`): a frame's arithmetic does not depend on the poses that are
        already kept, so not on the block's size either."""
        self.body.prefetch_kinematics(global_poses, angles, minimum=1)

    @property
    def n_frames(self) -> int:
        return len(self.frames.counts)

    def _attached_frames(self) -> np.ndarray:
        """(n,) the frame of each attached point, in their order (kept until the next :meth:`reattach`)."""
        if self._frame_of_attached is None:
            self._frame_of_attached = self.frames.frame[self.attachment >= 0]
        return self._frame_of_attached

    def attached_counts(self) -> np.ndarray:
        """(T_b,) the attached points n_t of each frame (kept until the next :meth:`reattach`)."""
        if self._counts is None:
            self._counts = np.bincount(self._attached_frames(), minlength=self.n_frames)
        return self._counts

    def _per_frame(self, values: np.ndarray) -> np.ndarray:
        """Σ per frame (T_b,) of values (n,) given at the attached points, in their order (one sequential sum
        per frame)."""
        return np.bincount(self._attached_frames(), weights=values, minlength=self.n_frames)

    @property
    def _held_sight(self) -> tuple | None:
        """The ``sight`` argument of the body's methods with the held offsets, if any (None without a
        viewpoint)."""
        return None if self._sight is None else (*self._sight, self._sight_offsets)

    def costs(self, global_poses: np.ndarray, angles: np.ndarray, key: int) -> np.ndarray:
        """F_t/N_t (T_b,) of every frame re-attached at the poses, outliers charged C²
        (:meth:`BodyModel.attached_costs`); the attachment (and the sight offsets found with it) kept under
        ``key`` for :meth:`reattach`."""
        self._pose(global_poses, angles)
        offsets = None if self._sight_offsets is None else np.empty(len(self.frames.points))
        costs, attachments = self.body.attached_costs(global_poses, angles, self.frames, self.max_distance_m,
                                                      self._sight, offsets)
        while len(self._merits) >= MERIT_MEMORY:
            self._merits.pop(next(iter(self._merits)))
        attachment = np.concatenate(attachments) if attachments else np.zeros(0, dtype=int)
        self._merits[key] = (attachment.astype(np.int8), offsets)
        return costs

    def reattach(self, global_poses: np.ndarray, angles: np.ndarray, key: int | None = None) -> None:
        """Eq. 3, in place, for every frame whose bones moved by more than ``tolerance_m`` since its last
        attachment (bone origins, plus bone rotations at a 0.2 m lever arm; attaching costs several times an
        evaluation of F_t, and late LM steps barely move most frames), all of them in one
        :meth:`BodyModel.attach_frames`. ``key``: a merit evaluation at these poses (:meth:`costs`): its
        attachment of every frame is taken as it is, when still kept. The outline points are first placed
        on their rays again (:class:`OutlinePoints`), then always attached."""
        self._pose(global_poses, angles)
        self._counts = self._frame_of_attached = None
        self._outline.place(self.body, global_poses, angles)
        self._attach_clouds(global_poses, angles, key)
        self._attach_outline(global_poses, angles)

    def _attach_clouds(self, global_poses: np.ndarray, angles: np.ndarray, key: int | None) -> None:
        """:meth:`reattach` for the clouds' points: the merit's attachment under ``key``, or Eq. 3 for the
        frames that moved."""
        rot, pos = self.body.bone_frames_many(global_poses, angles)
        known = self._merits.get(key) if key is not None else None
        if known is not None:
            self.attachment[:], offsets = known
            if offsets is not None:
                self._sight_offsets[:] = offsets
            self._last_rot[:], self._last_pos[:], self._attached[:] = rot, pos, True
            return
        moved = np.max(np.linalg.norm(pos - self._last_pos, axis=2)
                       + 0.2 * np.linalg.norm(rot - self._last_rot, axis=(2, 3)), axis=1)
        todo = np.flatnonzero(~self._attached | (moved >= self.tolerance_m))
        if not len(todo):
            return
        counts = self._outline.cloud_counts[todo]  # a frame's cloud comes first, its outline points after
        rows = np.arange(int(counts.sum())) + np.repeat(self.frames.starts[todo] - (np.cumsum(counts) - counts), counts)
        points = FramePoints(self.frames.points[rows], counts)
        self.attachment[rows] = self.body.attach_frames(global_poses[todo], angles[todo], points,
                                                        max_distance_m=self.max_distance_m,
                                                        prefer_inside=self._sight is not None)
        if self._sight_offsets is not None:  # the clouds' rows: all along their lines of sight
            self._sight_offsets[rows] = self.body.sight_offsets_frames(
                global_poses[todo], angles[todo], points, self.attachment[rows], (self._sight[0], self._sight[1][rows]))
        self._last_rot[todo], self._last_pos[todo], self._attached[todo] = rot[todo], pos[todo], True

    def _attach_outline(self, global_poses: np.ndarray, angles: np.ndarray) -> None:
        """Eq. 3 for the outline points (just placed: the attachment of a merit evaluation, made before they
        moved, does not hold for them), every frame's in one :meth:`BodyModel.attach_frames`."""
        rows = self._outline.rows
        if len(rows):
            self.attachment[rows] = self.body.attach_frames(
                global_poses, angles, FramePoints(self.frames.points[rows], self._outline.counts),
                max_distance_m=self.max_distance_m)

    @property
    def cloud_attachment(self) -> np.ndarray:
        """The attachment (N_clouds,) of the clouds' points alone, frame after frame (the outline points left
        out): what a problem's own point list lines up with."""
        return self.attachment[~self._outline.is_outline] if len(self._outline.rows) else self.attachment

    @property
    def cloud_sight_offsets(self) -> np.ndarray | None:
        """The held sight offsets (N_clouds,) of the clouds' points, as :attr:`cloud_attachment`; None without
        a viewpoint or a range bias."""
        if self._sight_offsets is None:
            return None
        return self._sight_offsets[~self._outline.is_outline] if len(self._outline.rows) else self._sight_offsets

    def sums(self, global_poses: np.ndarray, angles: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Σ_i r_i² over each frame's attached points (Eq. 4, unscaled) and n_t, both (T_b,)."""
        self._pose(global_poses, angles)
        r = self.body.residuals_frames(global_poses, angles, self.frames, self.attachment, self._held_sight)
        return self._per_frame(r * r), self.attached_counts()

    def normal(self, global_poses: np.ndarray, angles: np.ndarray, dtheta: np.ndarray | None = None
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Each frame's unscaled normal-equation blocks JᵀJ_t (T_b, q, q) and Jᵀr_t (T_b, q) from its part
        moments (:meth:`BodyModel.normal_statistics_frames`, :func:`moment_normal`), with Σ r² and n_t as
        :meth:`sums`. Over (G_t, θ_t) (q = 6 + ndof, the refinement), or, given ``dtheta`` = ∂θ/∂(μ_t, α)
        (T_b, ndof, 1 + m), over (G_t, μ_t, α) by the chain rule of Eq. 9 (q = 7 + m, the batch fit)."""
        self._pose(global_poses, angles)
        r, twists, moments, weighted = self.body.normal_statistics_frames(global_poses, angles, self.frames,
                                                                          self.attachment, self.dofs,
                                                                          self._held_sight)
        if dtheta is not None:
            dtheta = np.ascontiguousarray(dtheta)  # the same kernel (and rounding) whoever calls
            chain = np.empty(twists.shape[:3] + (6 + dtheta.shape[2],))  # E_b ∂(G, θ)/∂(G_t, μ_t, α)
            chain[..., :6] = twists[..., :6]
            np.matmul(twists[..., 6:], dtheta[:, None], out=chain[..., 6:])
            twists = chain
        a, v = moment_normal(twists, moments, weighted)
        return a, v, self._per_frame(r * r), self.attached_counts()


def _build(block: slice, body: BodyModel, clouds: list[np.ndarray], start: int, counts: np.ndarray,
           max_distance_m: float, tolerance_m: float, dofs: list[tuple[int, int]],
           outlines: Outlines | None = None, sight_origin: np.ndarray | None = None) -> FrameTerms:
    """The FrameTerms of frames ``block`` of a problem, frame t's cloud ``clouds[start + t]`` (empty where
    ``counts[t]`` is 0) and its outline rays those of frame ``start + t`` of ``outlines``."""
    frames = range(block.start, block.stop)
    own = [clouds[start + t] if counts[t] else np.zeros((0, 3)) for t in frames]
    if any(len(c) != counts[t] for c, t in zip(own, frames, strict=True)):
        raise ValueError("FrameTerms: the shared clouds are not the problem's")
    return FrameTerms(body, own, max_distance_m=max_distance_m, tolerance_m=tolerance_m, dofs=dofs,
                      outlines=None if outlines is None else outlines.frames(slice(start + block.start,
                                                                                   start + block.stop)),
                      sight_origin=sight_origin)


def _rows(values: np.ndarray, block: slice) -> np.ndarray:
    """The block's rows, C-contiguous: the layout an array has after a pipe (numpy picks its matmul kernel,
    and so the rounding, by the layout), here as in a worker."""
    return np.ascontiguousarray(values[block])


def _costs(block: slice, terms: FrameTerms, g: np.ndarray, angles: np.ndarray, key: int) -> np.ndarray:
    return terms.costs(_rows(g, block), _rows(angles, block), key)


def _reattach(block: slice, terms: FrameTerms, g: np.ndarray, angles: np.ndarray, key: int | None) -> None:
    terms.reattach(_rows(g, block), _rows(angles, block), key)


def _sums(block: slice, terms: FrameTerms, g: np.ndarray, angles: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return terms.sums(_rows(g, block), _rows(angles, block))


def _normal(block: slice, terms: FrameTerms, g: np.ndarray, angles: np.ndarray, dtheta: np.ndarray | None
            ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    return terms.normal(_rows(g, block), _rows(angles, block), None if dtheta is None else _rows(dtheta, block))


def _attachment(block: slice, terms: FrameTerms) -> np.ndarray:
    return terms.cloud_attachment


def _sight_offsets(block: slice, terms: FrameTerms) -> np.ndarray | None:
    return terms.cloud_sight_offsets


def _nothing(block: slice, terms: FrameTerms) -> None:
    return None


def _after_reattach(block: slice, terms: FrameTerms, pending: tuple, function, *args):
    """A pending :meth:`FrameTerms.reattach`, then ``function`` (one round trip for both)."""
    _reattach(block, terms, *pending)
    return function(block, terms, *args)


class FrameBlocks:
    """The data terms of a problem's T frames as one :class:`FrameTerms` per block (module docstring): the
    blocks :func:`split_frames` of the point counts, one per process of ``pool`` (none: all here), each
    resident where it runs. Calls take every frame's G (T, 6) and Θ (T, J, 3) and return per-frame arrays
    over all T frames in frame order. :meth:`close` (or ``with``) frees the workers' blocks.

    ``source``: where the workers take their clouds from (a sequence shared in ``pool`` before the fork),
    instead of receiving them; the problem's own ``clouds`` otherwise. ``sight_origin`` (3,): the clouds'
    points are measured along their lines of sight from there (:meth:`BodyModel._ray_terms`); None: f − C."""

    def __init__(self, body: BodyModel, clouds: list[np.ndarray], *, max_distance_m: float, tolerance_m: float,
                 dofs: list[tuple[int, int]], pool: FramePool | None = None, source: SequenceSlice | None = None,
                 outlines: Outlines | None = None, sight_origin: np.ndarray | None = None) -> None:
        self.pool = pool if pool is not None else FramePool(workers=0)
        self.counts = np.array([len(c) for c in clouds], dtype=np.intp)
        self.sight_origin = None if sight_origin is None else np.asarray(sight_origin, dtype=float).reshape(3)
        self._biased = body.sight_bias is not None  # its blocks hold sight offsets (FrameTerms)
        self.blocks = split_frames(self.counts, self.pool.parts)
        self._open = True
        self._pending: tuple | None = None  # a re-attachment not yet sent (reattach)
        if outlines is not None and len(outlines.rays) != len(clouds):
            raise ValueError(f"FrameBlocks: {len(outlines.rays)} frames of outline rays for {len(clouds)} clouds")
        if (source is not None and self.pool.workers and len(self.blocks) > 1 and self.pool.is_shared(source.clouds)
                and (outlines is None) == (source.outlines is None)
                and (source.outlines is None or self.pool.is_shared(source.outlines))):
            sequence, start, rays = source.clouds, source.start, source.outlines
        else:
            sequence, start, rays = clouds, 0, outlines
        self._handle: Shared = self.pool.build(_build, self.blocks, body, sequence, start, self.counts,
                                               max_distance_m, tolerance_m, dofs, rays, self.sight_origin)

    @property
    def here(self) -> FrameTerms | None:
        """The FrameTerms of the first block (this process's)."""
        return self._handle.value

    def _run(self, function, *args) -> list:
        """``function(block, terms, *args)`` in every block's process, after the re-attachment left pending
        (:meth:`reattach`) in the same round trip."""
        if self._pending is not None:
            pending, self._pending = self._pending, None
            return self.pool.run_blocks(_after_reattach, self.blocks, self._handle, pending, function, *args)
        return self.pool.run_blocks(function, self.blocks, self._handle, *args)

    def costs(self, global_poses: np.ndarray, angles: np.ndarray, key: int) -> np.ndarray:
        """:meth:`FrameTerms.costs` of every frame (T,)."""
        return join_blocks(self._run(_costs, global_poses, angles, key)) if self.blocks else np.zeros(0)

    def reattach(self, global_poses: np.ndarray, angles: np.ndarray, key: int | None = None) -> None:
        """:meth:`FrameTerms.reattach` of every block, in place where it is kept: done with the next call
        (the solver re-attaches, then asks for the normal equations: one round trip, not two), in the same
        order as called, so the results are the same."""
        if self._pending is not None:
            self._run(_nothing)
        self._pending = (global_poses, angles, key)

    def sums(self, global_poses: np.ndarray, angles: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`FrameTerms.sums` of every frame: Σ r² (T,) and n_t (T,)."""
        if not self.blocks:
            return np.zeros(0), np.zeros(0, dtype=np.intp)
        return join_blocks(self._run(_sums, global_poses, angles))

    def normal(self, global_poses: np.ndarray, angles: np.ndarray, dtheta: np.ndarray | None = None
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`FrameTerms.normal` of every frame: JᵀJ_t (T, q, q), Jᵀr_t (T, q), Σ r² (T,), n_t (T,)."""
        return join_blocks(self._run(_normal, global_poses, angles, dtheta))

    def attachment(self) -> np.ndarray:
        """The current attachment of every point (N,), frame after frame (gathered from the workers: for
        checks and the per-point residuals, not the solver's path); with one block, the block's own array."""
        if not self.blocks:
            return np.zeros(0, dtype=np.intp)
        attachments = self._run(_attachment)
        return self.here.cloud_attachment if len(self.blocks) == 1 else join_blocks(attachments)

    def sight_offsets(self) -> np.ndarray | None:
        """The held sight offsets of every cloud point (N,), as :meth:`attachment` (None without a
        ``sight_origin`` or without a range bias on the body)."""
        if self.sight_origin is None or not self._biased:
            return None
        if not self.blocks:
            return np.zeros(0)
        offsets = self._run(_sight_offsets)
        return self.here.cloud_sight_offsets if len(self.blocks) == 1 else join_blocks(offsets)

    def close(self) -> None:
        """Free the blocks (here and in the workers)."""
        if self._open:
            self._open = False
            self.pool.release(self._handle)

    def __enter__(self) -> FrameBlocks:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class MeritKeys:
    """The integer key of each of the last :data:`MERIT_MEMORY` merit evaluations, by the bytes of x: the
    same evaluations every :class:`FrameTerms` keeps the attachments of (:meth:`FrameTerms.costs`)."""

    def __init__(self) -> None:
        self._keys: dict[bytes, int] = {}
        self._next = 0

    def new(self, x: np.ndarray) -> int:
        """The key of a merit evaluation at x (x's earlier one, if any, forgotten)."""
        raw = np.asarray(x, dtype=float).tobytes()
        self._keys.pop(raw, None)
        while len(self._keys) >= MERIT_MEMORY:
            self._keys.pop(next(iter(self._keys)))
        self._next += 1
        self._keys[raw] = self._next
        return self._next

    def get(self, x: np.ndarray) -> int | None:
        return self._keys.get(np.asarray(x, dtype=float).tobytes())
