"""Gait cycles: cutting a mocap clip into cycles and normalising each one to N samples (paper §3.2).

Phase convention
----------------
A cycle runs from a LEFT heel strike (phase μ = 0) to the next left heel strike (μ = 1). Sample k of a
cycle resampled to N samples sits at μ = k/N, so sample N would be the next cycle's sample 0.

Pipeline (:func:`clip_cycles`)
------------------------------
1. Frames: frame 0 of a CMU file is the converter's reference pose, and some files then hold frames whose
   channels are all exactly zero (``07_12`` frame 1, ``09_10`` frames 1–4); both are skipped
   (:func:`captured_segments`). What is left is split into runs of consecutive captured frames.
2. Heel strikes (:func:`heel_strikes`): forward kinematics gives the ankles (``LeftFoot`` /
   ``RightFoot``) and the root. The walking direction d is the root's mean horizontal displacement. The
   signal ``s(t) = (ankle(t) − root(t)) · d`` — how far the foot is ahead of the pelvis — peaks at heel
   strike for walking and running alike (Zeni, Richards & Higginson, *Gait & Posture* 27, 2008). A peak
   must lie in the upper half of the signal's range, drop by a third of the range on at least one side
   within 0.4 s (one side, so that strikes near the clip's ends count), lie at least 0.4 s from the
   next, and have the foot in the lower half of its height range; it is refined to a fraction of a
   frame by a parabola. In walking the peak comes a few frames (≈0.03–0.06 s) before the foot comes to
   rest on the floor; the offset is consistent from cycle to cycle, which is what the model needs.
3. Cycles: each pair of consecutive heel strikes of one foot is a cycle if it holds exactly one heel
   strike of the other foot, between 30 % and 70 % of the way through, and lasts between 0.4 s and 2 s.
   The part-cycles before the first and after the last heel strike are reported as partial and not used.
4. Right-foot cycles are mirrored into left-foot ones (:func:`mirror_motion`): the sagittal plane is the
   world Y–Z plane (X lateral), so Left*/Right* joints swap and the angles about world Y and Z change sign.
   This doubles the data, which matters most for the short running clips.
5. Resampling (:func:`resample_quaternions`): each joint's rotation is interpolated by slerp (Shoemake
   1985) between the two frames around each of the N sample times, then turned back into the joint's
   Euler angles (``skeleton.orders``), unwrapped along the cycle so that every track is continuous and
   starts within π of the clip's own angle.

Sample count: :data:`DEFAULT_SAMPLES` = 64. At 120 Hz a walking cycle holds 105–190 frames and a running
cycle 89–96, so 64 samples keep every cycle at or below its own frame rate. With cubic Hermite
interpolation between the samples (:mod:`tracking.motion_model`) they reproduce the clips' own frames to
0.18° RMS over the model's DOFs (16 samples: 0.54°, 32: 0.29°, 128: 0.08°; what is left comes mostly
from isolated glitch frames), and a model file stays well under 1 MB.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from stereo.errors import InputError
from tracking.bvh import Motion, read_bvh
from tracking.rotations import euler_to_quaternion, quaternion_to_euler, slerp, unwrap_euler
from tracking.skeleton import Skeleton, forward_kinematics, require_cmu_joints

log = logging.getLogger(__name__)

DEFAULT_SAMPLES = 64
MIN_CYCLE_S = 0.4
MAX_CYCLE_S = 2.0
_PROMINENCE = 1.0 / 3.0


@dataclass(frozen=True)
class Cycle:
    """One gait cycle, left heel strike to left heel strike, resampled to N samples.

    angles: (N, J, 3) radians, every joint's Euler angles in ``orders`` (world axes, see
        :mod:`tracking.skeleton`); sample k is at phase μ = k/N. For a mirrored cycle these are the
        angles of the mirrored motion.
    joint_names, orders: (J,) the skeleton's joint names and Euler orders.
    clip: the clip's name (file stem, e.g. ``"07_01"``); subject: e.g. ``"07"``; activity: e.g. ``"walk"``.
    index: the cycle's number among the clip's cycles of the same foot, from 0.
    mirrored: True for a right-foot cycle mirrored into a left-foot one.
    start_frame, end_frame: fractional frame indices of the two heel strikes in the file (frame 0 is the
        file's first frame).
    duration_s: seconds; speed_mps: horizontal root speed over the cycle, m/s;
    leg_length_m: the subject's leg length, hip to ankle (thigh + shank), m.
    """

    angles: np.ndarray
    joint_names: tuple[str, ...]
    orders: tuple[str, ...]
    clip: str
    subject: str
    activity: str
    index: int
    mirrored: bool
    start_frame: float
    end_frame: float
    duration_s: float
    speed_mps: float
    leg_length_m: float

    @property
    def samples(self) -> int:
        return int(self.angles.shape[0])

    @property
    def label(self) -> str:
        """``L0``, ``L1``, … for left-foot cycles, ``R0``, … for mirrored right-foot ones."""
        return f"{'R' if self.mirrored else 'L'}{self.index}"


@dataclass(frozen=True)
class ClipCycles:
    """The cycles found in one clip and the partial cycles left out.

    partial: (start_frame, end_frame, foot) of each part-cycle at the clip's ends or around a gap.
    """

    clip: str
    path: str
    subject: str
    activity: str
    cycles: tuple[Cycle, ...]
    partial: tuple[tuple[float, float, str], ...] = field(default=())


def subject_of(path: str | Path) -> str:
    """The CMU subject of a clip: the part of the file stem before ``_`` (``07_01`` → ``07``), else the
    name of its folder."""
    path = Path(path)
    stem = path.stem
    return stem.split("_", 1)[0] if "_" in stem else path.parent.name


def captured_segments(motion: Motion, *, min_frames: int = 2) -> list[np.ndarray]:
    """Runs of consecutive captured frames: frame 0 and frames whose channels are all zero are left out.

    Returns a list of (F_i,) int arrays of frame indices, each at least ``min_frames`` long.
    """
    zero_root = np.all(motion.root_positions == motion.skeleton.offsets[0], axis=1)
    zero = zero_root & np.all(motion.rotations.reshape(motion.n_frames, -1) == 0.0, axis=1)
    good = ~zero
    good[0] = False
    idx = np.flatnonzero(good)
    if idx.size == 0:
        return []
    breaks = np.flatnonzero(np.diff(idx) > 1) + 1
    return [s for s in np.split(idx, breaks) if s.size >= min_frames]


def _mirror_map(names: Sequence[str]) -> np.ndarray:
    """(J,) index of each joint's mirror twin (Left* ↔ Right*, LHipJoint ↔ RHipJoint, LThumb ↔ RThumb)."""
    def twin(name: str) -> str:
        for a, b in (("Left", "Right"), ("Right", "Left")):
            if name.startswith(a):
                return b + name[len(a):]
        if len(name) > 1 and name[0] in "LR" and name[1].isupper():
            return ("R" if name[0] == "L" else "L") + name[1:]
        return name

    names = list(names)
    return np.array([names.index(twin(n)) if twin(n) in names else i for i, n in enumerate(names)])


def mirror_motion(motion: Motion) -> Motion:
    """Mirror a clip about the world Y–Z (sagittal) plane, x → −x.

    Left and right joints swap (their angles, offsets and end sites); every rotation R becomes M R M with
    M = diag(−1, 1, 1), i.e. the Euler angles about world Y and Z change sign and those about X stay.
    Raises ValueError if the tree is not left–right symmetric.
    """
    sk = motion.skeleton
    twin = _mirror_map(sk.names)
    parents = np.asarray(sk.parents)
    if np.any(np.where(parents[twin] >= 0, twin[np.maximum(parents, 0)] != parents[twin], parents[twin] != -1)):
        raise ValueError("the skeleton's left and right sides are not mirror images of each other")
    if any(sk.orders[j] != sk.orders[twin[j]] for j in range(sk.n_joints)):
        raise ValueError("mirror twins have different Euler orders")
    sign = np.array([[1.0 if axis == "X" else -1.0 for axis in order] for order in sk.orders])  # (J, 3)
    m = np.array([-1.0, 1.0, 1.0])
    skeleton = Skeleton(
        names=sk.names,
        parents=sk.parents,
        offsets=sk.offsets[twin] * m,
        orders=sk.orders,
        end_sites=sk.end_sites[twin] * m,
    )
    rotations = motion.rotations[:, twin, :] * sign
    return Motion(skeleton, motion.root_positions * m, rotations, motion.frame_time_s, motion.channels)


def leg_length_m(skeleton: Skeleton) -> float:
    """Hip-to-ankle length (thigh + shank) in metres, averaged over both legs."""
    lengths = []
    for side in ("Left", "Right"):
        knee = skeleton.index(f"{side}Leg")
        ankle = skeleton.index(f"{side}Foot")
        lengths.append(np.linalg.norm(skeleton.offsets[knee]) + np.linalg.norm(skeleton.offsets[ankle]))
    return float(np.mean(lengths))


def _refine_peak(signal: np.ndarray, i: int) -> float:
    """Sub-frame position of the local maximum at index ``i`` (parabola through i−1, i, i+1)."""
    a, b, c = signal[i - 1], signal[i], signal[i + 1]
    den = a - 2.0 * b + c
    if den >= 0.0:
        return float(i)
    return float(i + np.clip(0.5 * (a - c) / den, -0.5, 0.5))


def heel_strikes(motion: Motion, frames: np.ndarray, *, min_period_s: float = MIN_CYCLE_S) -> dict[str, np.ndarray]:
    """Heel strikes of both feet within a run of consecutive captured frames.

    frames: (F,) int, consecutive frame indices of ``motion``.
    Returns {"left": (H_l,), "right": (H_r,)} fractional frame indices (in the file's numbering), sorted.
    The signal is the foot's distance ahead of the root along the walking direction (module docstring).
    """
    from scipy.signal import find_peaks

    sk = motion.skeleton
    poses = motion.global_poses()[frames]
    _, positions = forward_kinematics(sk, poses, motion.rotations[frames])
    root = positions[:, 0]
    travel = root[-1, :2] - root[0, :2]
    if np.linalg.norm(travel) < 1e-3:
        return {"left": np.zeros(0), "right": np.zeros(0)}
    direction = travel / np.linalg.norm(travel)
    out = {}
    distance = max(1, int(round(min_period_s / motion.frame_time_s)))
    for side in ("left", "right"):
        ankle = positions[:, sk.index("LeftFoot" if side == "left" else "RightFoot")]
        ahead = (ankle[:, :2] - root[:, :2]) @ direction
        height = ankle[:, 2]
        span = float(np.ptp(ahead))
        if span < 1e-3:
            out[side] = np.zeros(0)
            continue
        # a heel strike stands above the signal's middle and drops by a third of its range on at least
        # one side within one minimum period (one side only, so that strikes near the clip ends count)
        peaks, _ = find_peaks(ahead, height=ahead.min() + 0.5 * span, distance=distance)
        low = height.min() + 0.5 * np.ptp(height)
        keep = []
        for p in peaks:
            before = ahead[max(0, p - distance):p + 1].min()
            after = ahead[p:p + distance + 1].min()
            if ahead[p] - min(before, after) >= _PROMINENCE * span and height[p] <= low:
                keep.append(p)
        peaks = keep
        out[side] = np.array([frames[0] + _refine_peak(ahead, p) for p in peaks])
    return out


def _interp_rows(values: np.ndarray, frames: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Linear interpolation of (F, D) ``values`` sampled at consecutive ``frames`` at fractional ``t``."""
    return np.stack([np.interp(t, frames, values[:, d]) for d in range(values.shape[1])], axis=1)


def resample_quaternions(quaternions: np.ndarray, start: float, end: float, samples: int) -> np.ndarray:
    """Slerp resampling of rotation tracks over [start, end).

    quaternions: (F, J, 4) unit quaternions (w, x, y, z), one per frame and joint (frame f at time f).
    start, end: fractional frame indices with 0 ≤ start < end ≤ F − 1.
    Returns (samples, J, 4) unit quaternions at times ``start + k (end − start) / samples``, k = 0…N−1,
    each on the shorter great arc between the two frames around it (Shoemake 1985).
    """
    q = np.asarray(quaternions, dtype=float)
    if not 0.0 <= start < end <= q.shape[0] - 1:
        raise ValueError(f"cycle [{start}, {end}) is outside the {q.shape[0]} frames")
    t = start + np.arange(samples) * (end - start) / samples
    i = np.minimum(np.floor(t).astype(int), q.shape[0] - 2)
    u = t - i
    return slerp(q[i], q[i + 1], np.broadcast_to(u[:, None], (samples, q.shape[1])))


def resample_cycle(motion: Motion, start: float, end: float, samples: int) -> np.ndarray:
    """A cycle's joint angles resampled by slerp: (samples, J, 3) radians in ``motion.skeleton.orders``.

    start, end: fractional frame indices of the cycle's heel strikes. Each track is unwrapped along the
    cycle and its first sample is put within π of the clip's own angle at ``start``.
    """
    sk = motion.skeleton
    first = int(np.floor(start))
    last = min(int(np.ceil(end)), motion.n_frames - 1)
    window = motion.rotations[first:last + 1]
    quats = _joint_quaternions(window, sk.orders)
    resampled = resample_quaternions(quats, start - first, end - first, samples)
    angles = np.empty((samples, sk.n_joints, 3))
    for order in set(sk.orders):
        sel = [j for j, o in enumerate(sk.orders) if o == order]
        angles[:, sel] = quaternion_to_euler(resampled[:, sel], order)
    return unwrap_euler(angles, reference=window[0])


def _joint_quaternions(rotations: np.ndarray, orders: Sequence[str]) -> np.ndarray:
    """(F, J, 3) Euler angles → (F, J, 4) quaternions, sign-continuous along F."""
    q = np.empty(rotations.shape[:2] + (4,))
    for order in set(orders):
        sel = [j for j, o in enumerate(orders) if o == order]
        q[:, sel] = euler_to_quaternion(rotations[:, sel], order)
    # keep consecutive frames on the same hemisphere (slerp also takes the short arc itself)
    for f in range(1, q.shape[0]):
        flip = np.sum(q[f] * q[f - 1], axis=-1) < 0
        q[f, flip] *= -1.0
    return q


def _cut(strikes_own: np.ndarray, strikes_other: np.ndarray, frame_time_s: float,
         frames: np.ndarray) -> tuple[list[tuple[float, float]], list[tuple[float, float]]]:
    """Consecutive heel strikes → (cycles, partials) as (start, end) fractional frames."""
    cycles, partial = [], []
    lo, hi = float(frames[0]), float(frames[-1])
    if strikes_own.size == 0:
        return [], [(lo, hi)]
    if strikes_own[0] > lo + 1:
        partial.append((lo, float(strikes_own[0])))
    for a, b in zip(strikes_own[:-1], strikes_own[1:], strict=True):
        dur = (b - a) * frame_time_s
        inside = strikes_other[(strikes_other > a) & (strikes_other < b)]
        ok = MIN_CYCLE_S <= dur <= MAX_CYCLE_S and inside.size == 1 and 0.3 <= (inside[0] - a) / (b - a) <= 0.7
        (cycles if ok else partial).append((float(a), float(b)))
    if strikes_own[-1] < hi - 1:
        partial.append((float(strikes_own[-1]), hi))
    return cycles, partial


def clip_cycles(motion: Motion, *, clip: str, subject: str, activity: str, path: str = "",
                samples: int = DEFAULT_SAMPLES, mirror: bool = True) -> ClipCycles:
    """Cut one clip into left-foot gait cycles (plus mirrored right-foot ones) of ``samples`` samples.

    See the module docstring for the method. Returns a :class:`ClipCycles` whose ``cycles`` are the
    left-foot cycles in time order, then the mirrored right-foot ones.
    """
    if samples < 4:
        raise ValueError(f"samples must be at least 4, got {samples}")
    legs = leg_length_m(motion.skeleton)
    mirrored_motion = mirror_motion(motion) if mirror else None
    found: list[Cycle] = []
    partial: list[tuple[float, float, str]] = []
    counters = {False: 0, True: 0}
    for frames in captured_segments(motion, min_frames=3):
        strikes = heel_strikes(motion, frames)
        sides = [("left", "right", False, motion)]
        if mirrored_motion is not None:
            sides.append(("right", "left", True, mirrored_motion))
        for own, other, is_mirror, source in sides:
            spans, parts = _cut(strikes[own], strikes[other], motion.frame_time_s, frames)
            partial.extend((a, b, own) for a, b in parts)
            for a, b in spans:
                root = _interp_rows(motion.root_positions[frames], frames, np.array([a, b]))
                duration = (b - a) * motion.frame_time_s
                found.append(Cycle(
                    angles=resample_cycle(source, a, b, samples),
                    joint_names=motion.skeleton.names,
                    orders=motion.skeleton.orders,
                    clip=clip, subject=subject, activity=activity,
                    index=counters[is_mirror], mirrored=is_mirror,
                    start_frame=a, end_frame=b, duration_s=duration,
                    speed_mps=float(np.linalg.norm(root[1, :2] - root[0, :2]) / duration),
                    leg_length_m=legs,
                ))
                counters[is_mirror] += 1
    found.sort(key=lambda c: (c.mirrored, c.start_frame))
    return ClipCycles(clip=clip, path=path, subject=subject, activity=activity, cycles=tuple(found),
                      partial=tuple(sorted(partial)))


def cycles_from_clips(clips: Sequence[tuple[str | Path, str]], *, samples: int = DEFAULT_SAMPLES,
                      mirror: bool = True) -> list[ClipCycles]:
    """Read and cut several clips: ``clips`` is a list of (BVH path, activity) pairs."""
    out = []
    for path, activity in clips:
        motion = read_bvh(path)
        require_cmu_joints(motion.skeleton, str(path))
        found = clip_cycles(motion, clip=Path(path).stem, subject=subject_of(path), activity=activity,
                            path=str(path), samples=samples, mirror=mirror)
        if not found.cycles:
            log.warning("%s: no complete gait cycle found", path)
        out.append(found)
    return out


def all_cycles(clips: Sequence[ClipCycles]) -> list[Cycle]:
    """The cycles of several clips, flattened in clip order."""
    return [c for clip in clips for c in clip.cycles]


def cycle_report(clips: Sequence[ClipCycles]) -> str:
    """One line per clip: cycles found (left + mirrored right), mean duration and speed, partials."""
    lines = []
    for clip in clips:
        n_l = sum(not c.mirrored for c in clip.cycles)
        n_r = sum(c.mirrored for c in clip.cycles)
        if clip.cycles:
            dur = np.mean([c.duration_s for c in clip.cycles])
            speed = np.mean([c.speed_mps for c in clip.cycles])
            stats = f"duration {dur:.2f} s  speed {speed:.2f} m/s"
        else:
            stats = "no complete cycle"
        lines.append(f"{clip.clip:8s} {clip.activity:5s} cycles {n_l}L+{n_r}R  {stats}  partial {len(clip.partial)}")
    return "\n".join(lines)


def check_samples(samples: int) -> int:
    """Validate a user-given sample count (InputError when below 8 or above 1024)."""
    if not 8 <= int(samples) <= 1024:
        raise InputError(f"--samples must be between 8 and 1024, found {samples}")
    return int(samples)
