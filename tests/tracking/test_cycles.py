"""Gait cycles: slerp resampling, mirroring, heel strikes and the cycles of the shipped CMU clips."""

from functools import lru_cache

import numpy as np
import pytest

from tracking.bvh import read_bvh
from tracking.cycles import (
    DEFAULT_SAMPLES,
    all_cycles,
    captured_segments,
    clip_cycles,
    cycles_from_clips,
    mirror_motion,
    resample_cycle,
    resample_quaternions,
)
from tracking.model_files import MOCAP_DIR, shipped_clips
from tracking.motion_model import LOCOMOTION_JOINTS
from tracking.rotations import euler_to_matrix, euler_to_quaternion, quaternion_to_matrix, rotvec_to_quaternion
from tracking.skeleton import forward_kinematics


@lru_cache(maxsize=1)
def shipped():
    """Cycles of every shipped clip (computed once per test module)."""
    return cycles_from_clips(shipped_clips())


def _random_quaternions(rng, shape):
    q = rng.normal(size=shape + (4,))
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def test_resampling_at_own_sample_count_reproduces_the_frames():
    rng = np.random.default_rng(0)
    # a smooth random track of 5 joints over 41 frames (frame 40 = next cycle's first frame)
    rv = np.cumsum(rng.normal(scale=0.05, size=(41, 5, 3)), axis=0)
    q = rotvec_to_quaternion(rv)
    out = resample_quaternions(q, 0.0, 40.0, 40)
    np.testing.assert_allclose(np.abs(np.sum(out * q[:40], axis=-1)), 1.0, atol=1e-12)


def test_resample_cycle_of_a_real_clip_at_its_own_frame_count():
    motion = read_bvh(MOCAP_DIR / "07" / "07_01.bvh")
    start, end = 60, 190
    angles = resample_cycle(motion, float(start), float(end), end - start)
    raw = motion.rotations[start:end]
    sk = motion.skeleton
    for j, order in enumerate(sk.orders):  # every joint: the same rotations
        np.testing.assert_allclose(euler_to_matrix(angles[:, j], order), euler_to_matrix(raw[:, j], order),
                                   atol=1e-9)
    model_joints = [sk.index(n) for n in LOCOMOTION_JOINTS]  # the model's joints: the same angles
    np.testing.assert_allclose(angles[:, model_joints], raw[:, model_joints], atol=1e-9)


def test_resampled_quaternions_are_unit_and_on_the_great_arc():
    rng = np.random.default_rng(1)
    q0 = _random_quaternions(rng, (50,))
    q1 = _random_quaternions(rng, (50,))
    track = np.stack([q0, q1])  # (2, 50, 4): one interval per "joint"
    out = resample_quaternions(track, 0.0, 1.0, 16)  # (16, 50, 4) at t = k/16
    np.testing.assert_allclose(np.linalg.norm(out, axis=-1), 1.0, atol=1e-12)
    q1s = np.where(np.sum(q0 * q1, axis=-1, keepdims=True) < 0, -q1, q1)  # the shorter arc's end
    omega = np.arccos(np.clip(np.sum(q0 * q1s, axis=-1), -1, 1))
    t = np.arange(16) / 16
    for j in range(50):
        basis, _ = np.linalg.qr(np.stack([q0[j], q1s[j]], axis=1))  # the arc's plane
        residual = out[:, j] - (out[:, j] @ basis) @ basis.T
        np.testing.assert_allclose(residual, 0.0, atol=1e-12)
        # constant angular speed along the arc: angle from q0 is t·Ω
        np.testing.assert_allclose(np.arccos(np.clip(out[:, j] @ q0[j], -1, 1)), t * omega[j], atol=1e-7)


def test_resample_rejects_an_interval_outside_the_frames():
    q = np.tile([1.0, 0, 0, 0], (10, 2, 1))
    with pytest.raises(ValueError):
        resample_quaternions(q, 0.0, 9.5, 8)


def test_mirror_reflects_the_body_and_swaps_sides():
    motion = read_bvh(MOCAP_DIR / "02" / "02_01.bvh").subset(slice(1, 40))
    mirrored = mirror_motion(motion)
    sk = motion.skeleton
    _, p = forward_kinematics(sk, motion.global_poses(), motion.rotations)
    _, pm = forward_kinematics(mirrored.skeleton, mirrored.global_poses(), mirrored.rotations)
    twin = [sk.index(n.replace("Left", "#").replace("Right", "Left").replace("#", "Right")
                     .replace("LHip", "#").replace("RHip", "LHip").replace("#", "RHip")
                     .replace("LThumb", "#").replace("RThumb", "LThumb").replace("#", "RThumb"))
            for n in sk.names]
    np.testing.assert_allclose(pm, p[:, twin] * [-1.0, 1.0, 1.0], atol=1e-9)
    back = mirror_motion(mirrored)
    np.testing.assert_allclose(back.rotations, motion.rotations)
    np.testing.assert_allclose(back.skeleton.offsets, sk.offsets)


def test_reference_and_zero_frames_are_skipped():
    assert captured_segments(read_bvh(MOCAP_DIR / "09" / "09_10.bvh"))[0][0] == 5
    assert captured_segments(read_bvh(MOCAP_DIR / "07" / "07_12.bvh"))[0][0] == 2
    assert captured_segments(read_bvh(MOCAP_DIR / "07" / "07_01.bvh"))[0][0] == 1


def test_short_and_truncated_clips_give_partial_cycles_only():
    motion = read_bvh(MOCAP_DIR / "07" / "07_01.bvh")
    tiny = clip_cycles(motion.subset(slice(0, 4)), clip="t", subject="07", activity="walk")
    assert tiny.cycles == ()
    half = clip_cycles(motion.subset(slice(0, 150)), clip="h", subject="07", activity="walk")
    assert len(half.cycles) <= 1 and len(half.partial) >= 2
    for c in half.cycles:
        assert 0.8 < c.duration_s < 1.5


def test_shipped_clips_give_enough_consistent_cycles():
    clips = shipped()
    cycles = all_cycles(clips)
    walk = [c for c in cycles if c.activity == "walk"]
    run = [c for c in cycles if c.activity == "run"]
    assert len(walk) >= 75 and len(run) >= 14
    assert sum(bool(c.cycles) for c in clips) >= len(clips) - 1
    assert any(c.mirrored for c in run) and any(not c.mirrored for c in run)
    swing_peaks = 0
    for c in cycles:
        assert c.angles.shape == (DEFAULT_SAMPLES, 31, 3)
        assert np.all(np.isfinite(c.angles))
        lo, hi = (0.8, 1.7) if c.activity == "walk" else (0.65, 0.9)
        assert lo < c.duration_s < hi, (c.clip, c.label, c.duration_s)
        vlo, vhi = (0.7, 2.1) if c.activity == "walk" else (2.4, 3.8)
        assert vlo < c.speed_mps < vhi, (c.clip, c.label, c.speed_mps)
        assert 0.7 < c.leg_length_m < 0.95
        # phase convention: the left knee is nearly straight at heel strike, most flexed in swing
        knee = np.rad2deg(c.angles[:, c.joint_names.index("LeftLeg"), 2])
        assert knee[0] < 45, (c.clip, c.label)
        swing_peaks += 0.55 <= np.argmax(knee) / DEFAULT_SAMPLES <= 0.9
        # tracks are continuous (no 2π jumps between samples)
        assert np.max(np.abs(np.diff(c.angles, axis=0))) < np.pi
    # all but the deep-knee "exaggerated stride" walks (08_07, 08_11) peak in swing
    assert swing_peaks >= len(cycles) - 3


def test_model_joints_are_the_live_channels():
    motions = [read_bvh(p) for p, _ in shipped_clips()]
    names = motions[0].skeleton.names
    data = [m.rotations[captured_segments(m)[0]] for m in motions]
    std = np.rad2deg(np.concatenate(data).std(axis=0))  # (J, 3)
    jump = np.rad2deg(np.max([np.abs(np.diff(d, axis=0)).max(axis=0) for d in data], axis=0))  # (J, 3)
    for j, n in enumerate(names):
        if n in LOCOMOTION_JOINTS:
            assert std[j].min() > 0.5, n  # every kept channel moves
        elif j > 0:
            assert std[j].max() < 1.0 or jump[j].max() > 15.0, n  # left out: dead or noisy


def test_quaternion_signs_do_not_matter():
    rng = np.random.default_rng(3)
    q = _random_quaternions(rng, (2, 3))
    flipped = q.copy()
    flipped[1] *= -1
    a = resample_quaternions(q, 0.0, 1.0, 5)
    b = resample_quaternions(flipped, 0.0, 1.0, 5)
    np.testing.assert_allclose(quaternion_to_matrix(a), quaternion_to_matrix(b), atol=1e-12)
    assert euler_to_quaternion(np.zeros(3), "YZX")[0] == 1.0
