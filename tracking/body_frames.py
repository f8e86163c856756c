"""Many frames' points at once, for the frame-batched methods of :class:`tracking.body.BodyModel`.

:class:`FramePoints` holds the clouds of T frames as one array; :class:`_Blocks` lays out consecutive
segments of points (a frame's, or a (frame, angle set) pair's) in whole blocks, so that one stacked matmul
applies each segment's own matrix (its pose's attachment form, Eq. 3) to all blocks at once, with the same
per-point arithmetic as a call for one segment (every BLAS call spans at least four points).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from stereo.errors import InputError


@dataclass(frozen=True)
class FramePoints:
    """The clouds of T frames as one array, for the frame-batched methods of :class:`BodyModel`: ``points``
    (N, 3) metres, world frame, float64, frame t's N_t = counts[t] points after those of the frames before.
    Build with :meth:`of`."""

    points: np.ndarray
    counts: np.ndarray

    @staticmethod
    def of(clouds: list[np.ndarray]) -> FramePoints:
        """T clouds (N_t, 3) → one FramePoints (a frame may have no points)."""
        counts = np.array([len(c) for c in clouds], dtype=np.intp)
        points = (np.concatenate([np.asarray(c, dtype=float).reshape(-1, 3) for c in clouds]) if len(clouds)
                  else np.zeros((0, 3)))
        if points.ndim != 2 or points.shape[1] != 3:
            raise InputError(f"clouds: expected (N_t, 3) arrays, found {points.shape}")
        return FramePoints(points, counts)

    @cached_property
    def starts(self) -> np.ndarray:
        """(T,) the first row of each frame."""
        return np.cumsum(self.counts) - self.counts

    @cached_property
    def frame(self) -> np.ndarray:
        """(N,) the frame of each point."""
        return np.repeat(np.arange(len(self.counts)), self.counts)

    def split(self, values: np.ndarray) -> list[np.ndarray]:
        """values (N, …) → T views (N_t, …), one per frame."""
        return np.split(values, self.starts[1:])


def quadratic_features(y: np.ndarray, out: np.ndarray) -> np.ndarray:
    """φ(Y) (10, n) of :meth:`tracking.body.BodyModel._attach_form` for y (3, n), written into ``out`` (10, n)
    (row 9 must hold 1): (y₀², y₁², y₂², y₀y₁, y₀y₂, y₁y₂, y₀, y₁, y₂, 1)."""
    np.multiply(y, y, out=out[:3])
    np.multiply(y[0], y[1:], out=out[3:5])
    np.multiply(y[1], y[2], out=out[5])
    out[6:9] = y
    return out


def _segment_groups(counts: np.ndarray, budget: int) -> list[tuple[int, int]]:
    """Consecutive groups [s0, s1) of the segments of sizes ``counts`` (S,), each of at most ``budget`` points
    or one segment: the passes of the frame-batched kernels (temporaries bounded whatever T)."""
    ends = np.cumsum(counts)
    groups, start = [], 0
    while start < len(counts):
        base = ends[start] - counts[start]
        stop = max(start + 1, int(np.searchsorted(ends, base + budget, side="right")))
        groups.append((start, stop))
        start = stop
    return groups


def _segment_rows(counts: np.ndarray, segments: np.ndarray) -> np.ndarray:
    """The rows (n,) of the given segments (ascending) of an array holding consecutive segments of sizes
    ``counts`` (S,)."""
    starts = np.cumsum(counts) - counts
    c = counts[segments]
    return np.arange(int(c.sum())) + np.repeat(starts[segments] - (np.cumsum(c) - c), c)


class _Blocks:
    """A layout of S consecutive segments of points (sizes ``counts`` (S,)) in whole blocks of ``block``
    points (each segment padded to a multiple of ``block``), so that one stacked matmul applies each
    segment's own matrix to its blocks: ``segment`` (n_blocks,) the segment of each block, ``pos`` (N,) each
    point's column in the padded layout (``size`` columns; for one segment pos = arange(N), not stored)."""

    def __init__(self, counts: np.ndarray, block: int) -> None:
        self.block = block
        self.single = len(counts) == 1
        if self.single:
            self.n_points = int(counts[0])
            self.n_blocks = -(-self.n_points // block)
            self.size = self.n_blocks * block
            return
        counts = np.asarray(counts, dtype=np.intp)
        n_blocks = -(-counts // block)
        self.counts = counts
        self.n_points = int(counts.sum())
        self.n_blocks = int(n_blocks.sum())
        self.size = self.n_blocks * block
        self.segment = np.repeat(np.arange(len(counts)), n_blocks)
        first = (np.cumsum(n_blocks) - n_blocks) * block
        self.pos = np.arange(self.n_points) + np.repeat(first - (np.cumsum(counts) - counts), counts)

    def gather(self, values: np.ndarray) -> np.ndarray:
        """values (…, size) → (…, N), the points in their segments' order."""
        return values[..., :self.n_points] if self.single else values[..., self.pos]

    def relative_points(self, x: np.ndarray, root: np.ndarray, real) -> np.ndarray:
        """(3, size) of dtype ``real``: X − p_root,s (float64, then rounded) of each point x (N, 3) of segment s
        (root (S, 3)); the padding holds some point's values (never read)."""
        yt = np.empty((3, self.size), dtype=real)
        if self.single:
            np.subtract(x.T, root[0][:, None], out=yt[:, :self.n_points], casting="same_kind")
            yt[:, self.n_points:] = 0.0
            return yt
        source = np.zeros(self.size, dtype=np.intp)  # the point of each column (the padding: point 0)
        source[self.pos] = np.arange(self.n_points)
        xt = np.take(np.ascontiguousarray(x.T), source, axis=1)  # (3, size): a row gather, 3× faster than (N, 3)
        np.subtract(xt.reshape(3, self.n_blocks, self.block), root[self.segment].T[:, :, None],
                    out=yt.reshape(3, self.n_blocks, self.block), casting="same_kind")
        return yt

    def subset(self, points: np.ndarray, block: int) -> _Blocks:
        """The layout of the points of ascending indices ``points`` (into N), by the same segments."""
        if self.single:
            return _Blocks((len(points),), block)
        segment_of_point = np.repeat(np.arange(len(self.counts)), self.counts)
        return _Blocks(np.bincount(segment_of_point[points], minlength=len(self.counts)), block)

    def columns_of(self, y: np.ndarray, parent: _Blocks, points: np.ndarray) -> np.ndarray:
        """The (3, size) layout of the points ``points`` (ascending indices into N) of y (3, parent.size), one
        gather (the padding repeats some point of the parent)."""
        cols = points if parent.single else parent.pos[points]
        source = np.empty(self.size, dtype=np.intp)
        if self.single:
            source[:self.n_points] = cols
            source[self.n_points:] = cols[0]
        else:
            source.fill(cols[0])
            source[self.pos] = cols
        return y[:, source]

    def products(self, mats: np.ndarray, y: np.ndarray, per: int):
        """For each chunk of ``per`` blocks: (start column, width m, M_s φ(Y) (R, m)), with φ the quadratic
        features of :func:`quadratic_features` of y (3, size) and M_s (R, 10) = mats[s] the matrix
        of each block's segment s (mats (S, R, 10))."""
        block, n_rows = self.block, mats.shape[1]
        width = min(per * block, self.size)
        phi = np.empty((10, width), dtype=y.dtype)
        phi[9] = 1.0
        for b0 in range(0, self.n_blocks, per):
            nb = min(per, self.n_blocks - b0)
            i, m = b0 * block, nb * block
            ph = quadratic_features(y[:, i:i + m], phi[:, :m])
            if self.single:
                yield i, m, mats[0] @ ph
                continue
            seg = self.segment[b0:b0 + nb]
            if seg[0] == seg[-1]:
                yield i, m, mats[seg[0]] @ ph
                continue
            out = np.empty((n_rows, m), dtype=y.dtype)
            np.matmul(mats[seg], ph.reshape(10, nb, block).transpose(1, 0, 2),
                      out=out.reshape(n_rows, nb, block).transpose(1, 0, 2))
            yield i, m, out
