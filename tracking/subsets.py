"""Seeded random point subsets of a sequence's clouds (the tracker's stages each use their own size)."""

from __future__ import annotations

import numpy as np


def subsample(clouds: list[np.ndarray], max_points: int, seed: int, frames: np.ndarray | None = None
              ) -> list[np.ndarray]:
    """A seeded random subset of at most ``max_points`` points per frame. Each frame's subset depends only
    on ``seed`` and its frame number (``frames``, one per cloud; default 0, 1, …), so a block of frames
    gets the subsets it would get within the whole sequence (:mod:`tracking.parallel`)."""
    numbers = np.arange(len(clouds)) if frames is None else np.asarray(frames)
    out = []
    for c, t in zip(clouds, numbers, strict=True):
        c = np.asarray(c, dtype=float).reshape(-1, 3)
        if len(c) > max_points:
            rng = np.random.default_rng((seed, int(t)))
            c = c[np.sort(rng.choice(len(c), max_points, replace=False))]
        out.append(c)
    return out
