"""Accuracy measures of a track against ground truth: MPJPE, hip/knee flexion, leg swaps.

All inputs are joint positions (T, J, 3) in metres, world frame (Z up), with CMU joint names.
Flexion angles are measured geometrically from the 3-D joints (so they do not depend on how a skeleton
spreads a hinge over its Euler channels — the CMU knees spread flexion over all three):

- knee flexion: the angle between the thigh (hip → knee) and the shank (knee → ankle); 0 = straight.
- hip flexion: the thigh's angle in the pelvis's sagittal plane from straight down, positive forwards.
  Pelvis frame: lateral l = RightUpLeg → LeftUpLeg, up u = Hips → Spine (orthogonalised), forward f = l × u.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

LOWER_BODY = ("LeftUpLeg", "RightUpLeg", "LeftLeg", "RightLeg", "LeftFoot", "RightFoot")
MAIN_JOINTS = (
    "Hips", "LeftUpLeg", "LeftLeg", "LeftFoot", "LeftToeBase", "RightUpLeg", "RightLeg", "RightFoot",
    "RightToeBase", "LowerBack", "Spine", "Spine1", "Neck", "Neck1", "Head", "LeftShoulder", "LeftArm",
    "LeftForeArm", "LeftHand", "RightShoulder", "RightArm", "RightForeArm", "RightHand",
)


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-12)


def select(positions: np.ndarray, names: tuple[str, ...] | list[str], wanted: tuple[str, ...]) -> np.ndarray:
    """(T, J, 3) positions of joints ``names`` → (T, len(wanted), 3) in the order of ``wanted``."""
    index = {n: i for i, n in enumerate(names)}
    return positions[:, [index[w] for w in wanted], :]


def knee_flexion(positions: np.ndarray, names, side: str) -> np.ndarray:
    """Knee flexion (T,) radians of ``side`` ("Left" or "Right")."""
    hip, knee, ankle = np.moveaxis(select(positions, names, (f"{side}UpLeg", f"{side}Leg", f"{side}Foot")), 1, 0)
    thigh, shank = _unit(knee - hip), _unit(ankle - knee)
    return np.arccos(np.clip(np.sum(thigh * shank, axis=-1), -1.0, 1.0))


def hip_flexion(positions: np.ndarray, names, side: str) -> np.ndarray:
    """Hip flexion (T,) radians of ``side``: thigh angle in the pelvis's sagittal plane, + forwards."""
    p = select(positions, names, ("Hips", "LeftUpLeg", "RightUpLeg", "Spine", f"{side}UpLeg", f"{side}Leg"))
    hips, lhip, rhip, spine, hip, knee = np.moveaxis(p, 1, 0)
    lateral = _unit(lhip - rhip)
    up = spine - hips
    up = _unit(up - np.sum(up * lateral, axis=-1, keepdims=True) * lateral)
    forward = np.cross(lateral, up)
    thigh = knee - hip
    return np.arctan2(np.sum(thigh * forward, axis=-1), -np.sum(thigh * up, axis=-1))


def mpjpe(pred: np.ndarray, truth: np.ndarray) -> float:
    """Mean per-joint position error (metres) over frames and joints; NaN rows are ignored."""
    d = np.linalg.norm(pred - truth, axis=-1)
    return float(np.nanmean(d))


def leg_swaps(pred: np.ndarray, truth: np.ndarray, names, *, margin_m: float = 0.05) -> np.ndarray:
    """(T,) bool: frames whose knees and ankles fit the truth better with left and right exchanged.

    A frame counts as swapped when the swapped assignment's mean error is lower than the direct one by
    more than ``margin_m`` (legs crossing at mid-stance, where both are equally good, do not count).
    """
    left = ("LeftLeg", "LeftFoot")
    right = ("RightLeg", "RightFoot")
    p_l, p_r = select(pred, names, left), select(pred, names, right)
    t_l, t_r = select(truth, names, left), select(truth, names, right)
    direct = 0.5 * (np.linalg.norm(p_l - t_l, axis=-1).mean(-1) + np.linalg.norm(p_r - t_r, axis=-1).mean(-1))
    swapped = 0.5 * (np.linalg.norm(p_l - t_r, axis=-1).mean(-1) + np.linalg.norm(p_r - t_l, axis=-1).mean(-1))
    return swapped + margin_m < direct


@dataclass(frozen=True)
class Evaluation:
    """Accuracy of one track. Lengths in metres, angles in radians; frames: the number compared."""

    frames: int
    mpjpe_lower: float
    mpjpe_all: float
    knee_rmse: float
    hip_rmse: float
    swaps: int
    per_frame_lower: np.ndarray

    def summary_line(self) -> str:
        return (f"MPJPE-lower {self.mpjpe_lower * 1000:.1f} mm  knee-RMSE {np.rad2deg(self.knee_rmse):.2f} deg  "
                f"swaps {self.swaps}")


def evaluate(pred: np.ndarray, pred_names, truth: np.ndarray, truth_names,
             frames: np.ndarray | None = None) -> Evaluation:
    """Compare predicted and true joints (T, J, 3); ``frames`` selects the frames compared (default all)."""
    names = tuple(n for n in MAIN_JOINTS if n in pred_names and n in truth_names)
    p = select(pred, pred_names, names)
    t = select(truth, truth_names, names)
    if frames is not None:
        p, t = p[frames], t[frames]
    lower = [names.index(n) for n in LOWER_BODY]
    knee_err = np.concatenate([knee_flexion(p, names, s) - knee_flexion(t, names, s) for s in ("Left", "Right")])
    hip_err = np.concatenate([hip_flexion(p, names, s) - hip_flexion(t, names, s) for s in ("Left", "Right")])
    return Evaluation(
        frames=len(p),
        mpjpe_lower=mpjpe(p[:, lower], t[:, lower]),
        mpjpe_all=mpjpe(p, t),
        knee_rmse=float(np.sqrt(np.nanmean(knee_err**2))),
        hip_rmse=float(np.sqrt(np.nanmean(hip_err**2))),
        swaps=int(np.count_nonzero(leg_swaps(p, t, names))),
        per_frame_lower=np.linalg.norm(p[:, lower] - t[:, lower], axis=-1).mean(axis=1),
    )
