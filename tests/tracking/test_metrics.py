"""Accuracy measures against analytic truth."""

import numpy as np

from tracking.metrics import evaluate, hip_flexion, knee_flexion, leg_swaps, mpjpe
from tracking.skeleton import forward_kinematics, generic_skeleton

NAMES = ("Hips", "LeftUpLeg", "RightUpLeg", "Spine", "LeftLeg", "LeftFoot", "RightLeg", "RightFoot")


def _leg(hip_flex: float, knee_flex: float) -> np.ndarray:
    """Joints (1, 8, 3) of a pelvis facing −Y (left = +X, up = +Z) with the left leg flexed in the sagittal
    plane: thigh hip_flex forwards from straight down, shank knee_flex further back from the thigh."""
    forward, up = np.array([0.0, -1.0, 0.0]), np.array([0.0, 0.0, 1.0])
    hips = np.array([0.0, 0.0, 1.0])
    lhip, rhip = hips + [0.1, 0, 0], hips - [0.1, 0, 0]
    thigh = np.sin(hip_flex) * forward - np.cos(hip_flex) * up
    shank_angle = hip_flex - knee_flex
    shank = np.sin(shank_angle) * forward - np.cos(shank_angle) * up
    lknee = lhip + 0.45 * thigh
    lankle = lknee + 0.42 * shank
    pos = [hips, lhip, rhip, hips + 0.2 * up, lknee, lankle, rhip - [0, 0, 0.45], rhip - [0, 0, 0.87]]
    return np.array(pos)[None]


def test_flexion_angles_of_a_known_pose():
    for hip, knee in ((0.0, 0.0), (0.4, 0.7), (-0.3, 0.2)):
        pos = _leg(hip, knee)
        assert abs(knee_flexion(pos, NAMES, "Left")[0] - knee) < 1e-9
        assert abs(hip_flexion(pos, NAMES, "Left")[0] - hip) < 1e-9
    assert abs(knee_flexion(_leg(0.2, 0.3), NAMES, "Right")[0]) < 1e-9


def test_mpjpe_and_swaps():
    sk = generic_skeleton(1.5)
    _, pos = forward_kinematics(sk, np.zeros(6), np.zeros((sk.n_joints, 3)))
    pos = pos[None]
    pos[0, sk.index("LeftFoot")] += [0.0, -0.3, 0.0]   # one foot forward, so the legs differ
    shifted = pos + np.array([0.01, 0.0, 0.0])
    assert abs(mpjpe(shifted, pos) - 0.01) < 1e-12
    names = sk.names
    swapped = pos.copy()
    for a, b in (("LeftLeg", "RightLeg"), ("LeftFoot", "RightFoot")):
        i, j = names.index(a), names.index(b)
        swapped[:, [i, j]] = swapped[:, [j, i]]
    assert leg_swaps(swapped, pos, names).tolist() == [True]
    assert leg_swaps(pos, pos, names).tolist() == [False]
    ev = evaluate(shifted, names, pos, names)
    assert abs(ev.mpjpe_lower - 0.01) < 1e-9 and ev.swaps == 0 and ev.knee_rmse < 1e-9
