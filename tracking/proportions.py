"""The person's proportions: segment-length factors of the skeleton fitted to the whole sequence.

Beyond the paper (which used a body model fitted beforehand): the generic skeleton scaled to the stature
gets every bone length wrong by a few per cent, which costs centimetres of joint error. With the poses of
a first batch fit held, we fit s = (log-scales of segment groups, a common vertical offset of the root)
to Eq. 7 by Levenberg–Marquardt. The few (≤ 7) shape parameters each change the whole skeleton, so their
Jacobian columns are taken by central differences of the exact residuals (7 × 2 evaluations of Eq. 7
per iteration, cheap next to the pose fit; the pose Jacobians stay analytic). A Gaussian prior on the
log-scales (σ = 0.08, i.e. ±8 %) keeps unobserved segments at the generic proportions.

Groups (left and right alike): pelvis width (hip joints), thigh (hip → knee), shank (knee → ankle),
trunk (spine, neck, head), upper arm and forearm.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from tracking.body import BodyModel
from tracking.skeleton import Skeleton
from tracking.solver import levenberg_marquardt

SEGMENT_GROUPS: dict[str, tuple[str, ...]] = {
    "pelvis": ("LeftUpLeg", "RightUpLeg"),
    "thigh": ("LeftLeg", "RightLeg"),
    "shank": ("LeftFoot", "RightFoot"),
    "trunk": ("Spine", "Spine1", "Neck1", "Head"),
    "upper_arm": ("LeftForeArm", "RightForeArm"),
    "forearm": ("LeftHand", "RightHand"),
}


def rescale(skeleton: Skeleton, log_scales: np.ndarray) -> Skeleton:
    """The skeleton with each group's bone offsets (the offsets of the listed child joints) scaled."""
    offsets = skeleton.offsets.copy()
    for (_, joints), s in zip(SEGMENT_GROUPS.items(), log_scales, strict=True):
        for name in joints:
            if name in skeleton.names:
                offsets[skeleton.index(name)] *= np.exp(s)
    return replace(skeleton, offsets=offsets)


def fit_proportions(skeleton: Skeleton, shape, clouds: list[np.ndarray], global_poses: np.ndarray,
                    joint_angles: np.ndarray, *, max_distance_m: float = 0.1, prior_sigma: float = 0.08,
                    max_iterations: int = 6, frames: int = 12) -> tuple[Skeleton, np.ndarray, np.ndarray]:
    """Fit segment log-scales and a root height offset with the poses held.

    clouds: T × (N_t, 3); global_poses (T, 6); joint_angles (T, J, 3).
    Returns (skeleton, log-scales (groups,), vertical offset (m)). Uses at most ``frames`` evenly spread
    frames that have points.
    """
    usable = [t for t in range(len(clouds)) if len(clouds[t]) > 0]
    if not usable:
        return skeleton, np.zeros(len(SEGMENT_GROUPS)), np.zeros(1)
    pick = np.array(usable)[np.unique(np.linspace(0, len(usable) - 1, min(frames, len(usable))).astype(int))]
    n_groups = len(SEGMENT_GROUPS)
    attachments: list[np.ndarray] = []

    def unpack(x):
        g = global_poses[pick].copy()
        g[:, 2] += x[n_groups]
        return BodyModel(rescale(skeleton, x[:n_groups]), shape), g

    def reattach(x):
        body, g = unpack(x)
        attachments[:] = [body.attach(g[k], joint_angles[t], clouds[t], max_distance_m=max_distance_m)
                          for k, t in enumerate(pick)]

    def residuals(x):
        body, g = unpack(x)
        parts = [body.residuals(g[k], joint_angles[t], clouds[t], attachments[k]) / np.sqrt(
            max(len(attachments[k][attachments[k] >= 0]), 1)) for k, t in enumerate(pick)]
        parts.append(x[:n_groups] / prior_sigma * 0.1)
        return np.concatenate(parts)

    def residuals_and_jacobian(x):
        r = residuals(x)
        jac = np.empty((len(r), len(x)))
        for i in range(len(x)):
            h = 1e-4 if i < n_groups else 1e-4
            xp, xm = x.copy(), x.copy()
            xp[i] += h
            xm[i] -= h
            jac[:, i] = (residuals(xp) - residuals(xm)) / (2 * h)
        return r, jac

    x0 = np.zeros(n_groups + 1)
    reattach(x0)
    result = levenberg_marquardt(residuals, residuals_and_jacobian, x0, max_iterations=max_iterations,
                                 on_accept=reattach)
    x = result.x
    return rescale(skeleton, x[:n_groups]), x[:n_groups], x[n_groups:]
