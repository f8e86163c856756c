"""The motion of a synthetic sequence: a mocap clip resampled to the camera rate, blended, placed in the room.

Steps (all pure functions of their arguments)
---------------------------------------------
1. :func:`load_clip` reads a BVH clip, keeps the captured frames only (frame 0 of a CMU file is the
   converter's reference pose; some files then start with frames whose channels are all zero), turns it
   about the vertical so that it travels along +X from the origin (its *canonical* placement), converts
   every joint's Euler angles to quaternions and finds the heel strikes of both feet
   (:func:`tracking.cycles.heel_strikes`). The gait phase μ is 0 at a left heel strike, 0.5 at the right
   one and 1 at the next left one, piecewise linear in time between strikes (extrapolated at the ends).
2. :func:`synth_motion` samples the clip at ``start_s + i / fps``: slerp (Shoemake 1985) of each joint's
   quaternion between the two mocap frames around the sample time, the root position linearly. With a
   second clip it makes a transition over K frames starting at output frame S: the blend weight w rises
   as a smoothstep from 0 to 1 over the frames S .. S+K−1 (w = 0 before, 1 after). The second clip is
   phase-matched: it is entered at the first of its own times whose phase has the same fraction as the
   first clip's phase at frame S−1 (so its left heel strikes coincide with the first clip's), and during
   the blend both clips are driven by one common phase whose rate blends their own cadences
   (dμ/dt = (1−w) dμ_A/dt + w dμ_B/dt). The pose is the per-joint slerp of the two poses by w, the root
   height the w-blend of the heights, and the root's horizontal step the w-blend of the two clips' steps
   over the frame (so speed and stride length change smoothly).
3. :func:`shape_path` (optional) bends the canonical track into an arc that turns by ``turn_deg`` over the
   sequence (each frame's step and the body's heading turned by the same growing angle), or keeps the
   person in place as on a treadmill (the root's mean forward velocity removed; sway and bounce stay).
4. :func:`place_motion` turns and shifts the canonical motion so that the person crosses in front of
   camera 0: the track's overall direction becomes ``cos h · right + sin h · forward`` (right and forward
   are camera 0's horizontal image-right and viewing directions; h = ``heading_deg``; 0 walks across the
   view from left to right, a negative h comes diagonally towards the camera) and the track's mid-point
   (half-way between the first and last root positions) lies ``distance_m`` metres in front of camera 0
   along its horizontal viewing direction. Heights are left as captured (the floor is z = 0).

Frames and units: world Z up, metres, seconds, radians; quaternions scalar-first (w, x, y, z).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from stereo.errors import InputError
from stereo.rig import Camera
from tracking.bvh import Motion, read_bvh
from tracking.cycles import heel_strikes
from tracking.model_files import shipped_clips
from tracking.rotations import (
    axis_rotation,
    euler_to_matrix,
    euler_to_quaternion,
    quaternion_multiply,
    quaternion_to_euler,
    slerp,
    unwrap_euler,
)
from tracking.skeleton import require_cmu_joints


@dataclass(frozen=True)
class Clip:
    """A captured clip ready for sampling, in its canonical placement (travelling along +X from the origin).

    motion: the captured frames only (``skipped`` frames dropped at the start of the file).
    quaternions: (F, J, 4) each joint's local rotation; row 0 is the root's orientation in the world.
    events_s: (E,) heel-strike times, seconds from the first captured frame, sorted.
    events_phase: (E,) the gait phase μ at each event (left strikes integer, right strikes half-integer).
    activity: label of the clip (``walk``, ``run`` or ``unknown``).
    """

    path: str
    motion: Motion
    quaternions: np.ndarray
    events_s: np.ndarray
    events_phase: np.ndarray
    activity: str
    skipped: int

    @property
    def duration_s(self) -> float:
        return (self.motion.n_frames - 1) * self.motion.frame_time_s

    @property
    def has_phase(self) -> bool:
        return self.events_s.size >= 2

    def phase(self, t_s: float) -> float:
        """Gait phase μ at clip time ``t_s`` (seconds); piecewise linear, extrapolated at both ends."""
        return _piecewise(t_s, self.events_s, self.events_phase)

    def time(self, phase: float) -> float:
        """Inverse of :meth:`phase`: the clip time (seconds) at phase μ."""
        return _piecewise(phase, self.events_phase, self.events_s)

    def phase_rate(self, phase: float) -> float:
        """dμ/dt (cycles per second) at phase μ."""
        k = int(np.clip(np.searchsorted(self.events_phase, phase) - 1, 0, self.events_s.size - 2))
        return float((self.events_phase[k + 1] - self.events_phase[k]) /
                     (self.events_s[k + 1] - self.events_s[k]))

    def sample(self, times_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Root positions (N, 3) m (linear) and joint quaternions (N, J, 4) (slerp) at clip times (N,) s."""
        t = np.asarray(times_s, dtype=float) / self.motion.frame_time_s
        i0 = np.clip(np.floor(t).astype(int), 0, self.motion.n_frames - 2)
        a = np.clip(t - i0, 0.0, 1.0)
        root = self.motion.root_positions
        pos = root[i0] * (1 - a)[:, None] + root[i0 + 1] * a[:, None]
        q = slerp(self.quaternions[i0], self.quaternions[i0 + 1], a[:, None])
        return pos, q


@dataclass(frozen=True)
class SynthMotion:
    """The motion of one synthetic sequence at the output frame rate.

    motion: the sequence as a clip (its skeleton, root positions (N, 3) m and angles (N, J, 3) rad).
    weights: (N,) blend weight of the second clip (0 everywhere without one).
    clip_times_s: (N, 2) the time sampled in each clip, seconds from its first captured frame (NaN where
        the clip does not contribute).
    phase: (N,) gait phase μ modulo 1 (0 at a left heel strike); NaN when the clip has too few strikes.
    activity: (N,) per-frame label, the first clip's while w < 0.5, the second's after.
    """

    motion: Motion
    weights: np.ndarray
    clip_times_s: np.ndarray
    phase: np.ndarray
    activity: tuple[str, ...]


@dataclass(frozen=True)
class Placement:
    """How the canonical motion was put in the room: ``p_world = R_z(yaw_rad) p + shift_m``."""

    yaw_rad: float
    shift_m: np.ndarray
    target_m: np.ndarray


def _piecewise(x: float, xs: np.ndarray, ys: np.ndarray) -> float:
    """Piecewise-linear y(x) through (xs, ys), extended linearly beyond both ends."""
    if x <= xs[0]:
        k = 0
    elif x >= xs[-1]:
        k = xs.size - 2
    else:
        return float(np.interp(x, xs, ys))
    return float(ys[k] + (x - xs[k]) * (ys[k + 1] - ys[k]) / (xs[k + 1] - xs[k]))


def _activity_of(path: Path) -> str:
    for clip_path, activity in shipped_clips():
        if clip_path.name == path.name:
            return activity
    return "unknown"


def joint_quaternions(motion: Motion) -> np.ndarray:
    """(F, J, 4) quaternions of every joint's Euler angles (``skeleton.orders``)."""
    orders = np.array(motion.skeleton.orders)
    out = np.empty(motion.rotations.shape[:2] + (4,))
    for order in set(motion.skeleton.orders):
        sel = np.flatnonzero(orders == order)
        out[:, sel] = euler_to_quaternion(motion.rotations[:, sel], order)
    return out


def quaternions_to_angles(quaternions: np.ndarray, orders: tuple[str, ...], reference: np.ndarray) -> np.ndarray:
    """(N, J, 4) quaternions → (N, J, 3) Euler angles in ``orders``, unwrapped along N near ``reference`` (J, 3)."""
    orders_arr = np.array(orders)
    out = np.empty(quaternions.shape[:2] + (3,))
    for order in set(orders):
        sel = np.flatnonzero(orders_arr == order)
        out[:, sel] = quaternion_to_euler(quaternions[:, sel], order)
    return unwrap_euler(out, reference)


def _yaw_quaternion(yaw: float) -> np.ndarray:
    return np.array([math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)])


def load_clip(path: str | Path, *, scale: float = 1.0, activity: str | None = None) -> Clip:
    """Read a BVH clip for synthesis (captured frames only, canonical placement, gait events).

    scale: every length (bones and root track) is multiplied by it (a taller or shorter person).
    activity: the clip's label; by default looked up by file name among the shipped CMU clips.
    Raises InputError for an unreadable clip or one with fewer than two captured frames.
    """
    path = Path(path)
    motion = read_bvh(path)
    require_cmu_joints(motion.skeleton, str(path))
    raw = np.concatenate([motion.root_positions, motion.rotations.reshape(motion.n_frames, -1)], axis=1)
    first = 1 if motion.n_frames > 1 else 0  # frame 0 is the converter's reference pose
    while first < motion.n_frames and not np.any(raw[first]):
        first += 1
    if motion.n_frames - first < 2:
        raise InputError(f"{path}: the clip has fewer than 2 captured frames")
    motion = motion.subset(slice(first, None))
    if scale != 1.0:
        motion = replace(motion, skeleton=motion.skeleton.scaled(scale), root_positions=motion.root_positions * scale)
    # canonical placement: travel along +X, starting at the horizontal origin
    travel = motion.root_positions[-1, :2] - motion.root_positions[0, :2]
    if np.linalg.norm(travel) > 0.3:
        yaw = -math.atan2(travel[1], travel[0])
    else:  # standing or on a treadmill: use the facing direction (CMU skeletons face −Y at rest)
        f = euler_to_matrix(motion.rotations[0, 0], motion.skeleton.orders[0]) @ np.array([0.0, -1.0, 0.0])
        yaw = -math.atan2(f[1], f[0])
    quats = joint_quaternions(motion)
    quats[:, 0] = quaternion_multiply(_yaw_quaternion(yaw), quats[:, 0])
    rz = axis_rotation(2, yaw)
    root = (motion.root_positions - [*motion.root_positions[0, :2], 0.0]) @ rz.T
    angles = motion.rotations.copy()
    angles[:, 0] = unwrap_euler(quaternion_to_euler(quats[:, 0], motion.skeleton.orders[0]))
    motion = replace(motion, root_positions=root, rotations=angles)
    frames = np.arange(motion.n_frames)
    strikes = heel_strikes(motion, frames)
    events = sorted([(float(f), 0) for f in strikes["left"]] + [(float(f), 1) for f in strikes["right"]])
    times, phases = [], []
    for f, foot in events:
        if not phases:
            ph = 0.0 if foot == 0 else 0.5
        else:
            ph = phases[-1] + (0.5 if foot != events[len(phases) - 1][1] else 1.0)
        times.append(f * motion.frame_time_s)
        phases.append(ph)
    return Clip(
        path=str(path), motion=motion, quaternions=quats, events_s=np.array(times), events_phase=np.array(phases),
        activity=activity or _activity_of(path), skipped=first,
    )


def blend_weights(n_frames: int, blend_at: int | None, blend_frames: int) -> np.ndarray:
    """(N,) smoothstep weights: 0 before ``blend_at``, rising over ``blend_frames`` frames, then 1."""
    w = np.zeros(n_frames)
    if blend_at is None:
        return w
    i = np.arange(n_frames)
    x = np.clip((i - blend_at + 1) / (blend_frames + 1), 0.0, 1.0)
    return x * x * (3 - 2 * x)


def _timeline(a: Clip, b: Clip | None, weights: np.ndarray, start_s: float, dt: float) -> tuple[np.ndarray,
                                                                                                  np.ndarray]:
    """Clip times (N, 2) seconds for each output frame (NaN where unused), see the module docstring."""
    n = weights.size
    times = np.full((n, 2), np.nan)
    times[0, 0] = start_s
    if b is None:
        times[:, 0] = start_s + dt * np.arange(n)
        return times, np.array([a.phase(t) for t in times[:, 0]]) if a.has_phase else np.full(n, np.nan)
    first_blend = int(np.argmax(weights > 0)) if np.any(weights > 0) else n
    phase = np.full(n, np.nan)
    phase[0] = a.phase(start_s)
    delta = 0.0
    for i in range(n):
        if i > 0:
            wbar = 0.5 * (weights[i] + weights[i - 1])
            if wbar == 0.0:
                times[i, 0] = times[i - 1, 0] + dt
                phase[i] = a.phase(times[i, 0])
            elif wbar == 1.0:
                times[i, 1] = times[i - 1, 1] + dt
                phase[i] = b.phase(times[i, 1]) - delta
            else:
                rate = (1 - wbar) * a.phase_rate(phase[i - 1]) + wbar * b.phase_rate(phase[i - 1] + delta)
                phase[i] = phase[i - 1] + rate * dt
        if i == max(first_blend - 1, 0):
            delta = float(math.ceil(b.phase(0.0) - phase[i] - 1e-9))
        if (weights[i] < 1.0 or (i > 0 and weights[i - 1] < 1.0)) and np.isnan(times[i, 0]):
            times[i, 0] = a.time(phase[i])
        if i >= first_blend - 1 and np.isnan(times[i, 1]):
            times[i, 1] = b.time(phase[i] + delta)
    return times, phase


def _max_frames(a: Clip, b: Clip | None, times: np.ndarray, weights: np.ndarray) -> int:
    """Number of leading frames whose clip times (where used) lie inside their clips."""
    eps = 1e-9
    for i in range(times.shape[0]):
        if not np.isnan(times[i, 0]) and not (-eps <= times[i, 0] <= a.duration_s + eps):
            return i
        if b is not None and not np.isnan(times[i, 1]) and not (-eps <= times[i, 1] <= b.duration_s + eps):
            return i
    return times.shape[0]


def synth_motion(a: Clip, *, fps: float, frames: int | None = None, start_s: float = 0.0, other: Clip | None = None,
                 blend_at: int | None = None, blend_frames: int = 6) -> SynthMotion:
    """Resample (and optionally blend) canonical clips at ``fps``; see the module docstring.

    frames: output frame count; None takes as many as the clip(s) allow. start_s: seconds into ``a``.
    Raises InputError naming the argument when the clip(s) cannot supply the frames asked for.
    """
    if not 0 <= start_s < a.duration_s:
        raise InputError(f"--start: must lie in [0, {a.duration_s:.2f}) s for {a.path}, found {start_s:g}")
    if other is not None:
        if blend_at is None or blend_at < 0:
            raise InputError(f"--blend-at: a frame index ≥ 0 is required with --blend, found {blend_at}")
        if blend_frames < 1:
            raise InputError(f"--blend-frames: must be ≥ 1, found {blend_frames}")
        for clip in (a, other):
            if not clip.has_phase:
                raise InputError(f"{clip.path}: fewer than two heel strikes found, cannot match the gait phase")
    dt = 1.0 / fps
    budget = int(math.ceil((a.duration_s + (other.duration_s if other else 0.0)) * fps)) + 2
    n_try = budget if frames is None else max(frames, 1)
    weights = blend_weights(n_try, blend_at if other else None, blend_frames)
    times, phase = _timeline(a, other, weights, start_s, dt)
    available = _max_frames(a, other, times, weights)
    if frames is None:
        frames = available
    elif frames > available:
        what = f"{a.path} after --start {start_s:g} s" if other is None else f"{a.path} and {other.path}"
        raise InputError(f"--frames: {what} can supply at most {available} frames at {fps:g} fps, asked for {frames}")
    if other is not None and blend_at + blend_frames > frames:
        raise InputError(f"--blend-at: the blend (frames {blend_at}..{blend_at + blend_frames - 1}) must end "
                         f"within the {frames} frames")
    if frames < 1:
        raise InputError(f"--frames: the clip {a.path} supplies no frame after --start {start_s:g} s")
    weights, times, phase = weights[:frames], times[:frames], phase[:frames]
    root, quats = _blend_poses(a, other, weights, times)
    reference = a.motion.rotations[0].copy()
    reference[0] = quaternions_to_angles(quats[:1, :1], a.motion.skeleton.orders[:1], reference[:1])[0, 0]
    angles = quaternions_to_angles(quats, a.motion.skeleton.orders, reference)
    motion = Motion(a.motion.skeleton, root, angles, dt, a.motion.channels)
    labels = tuple(a.activity if w < 0.5 or other is None else other.activity for w in weights)
    return SynthMotion(motion=motion, weights=weights, clip_times_s=times, phase=np.mod(phase, 1.0), activity=labels)


def _blend_poses(a: Clip, b: Clip | None, weights: np.ndarray, times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Root positions (N, 3) and joint quaternions (N, J, 4) of the blended sequence."""
    n = weights.size
    root_a, q_a = a.sample(np.nan_to_num(times[:, 0]))
    if b is None or not np.any(weights > 0):
        return root_a, q_a
    root_b, q_b = b.sample(np.nan_to_num(times[:, 1]))
    ratio = a.motion.skeleton.rest_height() / b.motion.skeleton.rest_height()  # another subject's proportions
    root_b = root_b * ratio
    quats = slerp(q_a, q_b, weights[:, None])
    quats = np.where((weights == 0)[:, None, None], q_a, np.where((weights == 1)[:, None, None], q_b, quats))
    root = np.empty((n, 3))
    root[0, :2] = root_a[0, :2] if weights[0] < 1 else root_b[0, :2]
    for i in range(1, n):
        wbar = 0.5 * (weights[i] + weights[i - 1])
        step = np.zeros(2)
        if wbar < 1:
            step += (1 - wbar) * (root_a[i, :2] - root_a[i - 1, :2])
        if wbar > 0:
            step += wbar * (root_b[i, :2] - root_b[i - 1, :2])
        root[i, :2] = root[i - 1, :2] + step
    root[:, 2] = (1 - weights) * root_a[:, 2] + weights * root_b[:, 2]
    return root, quats


def shape_path(motion: Motion, *, turn_deg: float = 0.0, treadmill: bool = False) -> Motion:
    """Bend a canonical motion's track into an arc turning by ``turn_deg`` (degrees, positive to the left)
    over the sequence, and/or remove its mean horizontal velocity (``treadmill``); module docstring, step 3."""
    n = motion.n_frames
    root = motion.root_positions.copy()
    rotations = motion.rotations.copy()
    if turn_deg and n > 1:
        yaw = np.radians(turn_deg) * np.arange(n) / (n - 1)
        steps = np.diff(root[:, :2], axis=0)
        c, s = np.cos(yaw[1:]), np.sin(yaw[1:])
        turned = np.stack([c * steps[:, 0] - s * steps[:, 1], s * steps[:, 0] + c * steps[:, 1]], axis=1)
        root[1:, :2] = root[0, :2] + np.cumsum(turned, axis=0)
        order = motion.skeleton.orders[0]
        q_root = euler_to_quaternion(rotations[:, 0], order)
        q_yaw = np.stack([np.cos(yaw / 2), np.zeros(n), np.zeros(n), np.sin(yaw / 2)], axis=1)
        rotations[:, 0] = unwrap_euler(quaternion_to_euler(quaternion_multiply(q_yaw, q_root), order),
                                       rotations[0, 0])
    if treadmill and n > 1:
        t = np.arange(n) * motion.frame_time_s
        a = np.vstack([t, np.ones(n)]).T
        velocity = np.linalg.lstsq(a, root[:, :2], rcond=None)[0][0]
        root[:, :2] -= t[:, None] * velocity
    return replace(motion, root_positions=root, rotations=rotations)


def camera_ground_axes(camera: Camera) -> tuple[np.ndarray, np.ndarray]:
    """Camera's horizontal viewing direction and image-right direction on the floor, (3,) unit vectors each.

    Raises InputError when the camera looks (nearly) straight up or down.
    """
    forward = camera.R[2].copy()
    forward[2] = 0.0
    norm = np.linalg.norm(forward)
    if norm < math.sin(math.radians(10)):
        raise InputError(f"camera {camera.name}: its optical axis is within 10° of vertical; a walk cannot be placed")
    forward /= norm
    right = np.cross(forward, [0.0, 0.0, 1.0])
    return forward, right


def place_motion(motion: Motion, camera: Camera, *, distance_m: float, heading_deg: float) -> tuple[Motion,
                                                                                                     Placement]:
    """Turn and shift a canonical motion so the person crosses in front of ``camera`` (module docstring, step 3)."""
    forward, right = camera_ground_axes(camera)
    h = math.radians(heading_deg)
    direction = math.cos(h) * right + math.sin(h) * forward
    root = motion.root_positions
    travel = root[-1, :2] - root[0, :2]
    # in place (a treadmill): the canonical motion faces +X
    current = math.atan2(travel[1], travel[0]) if np.linalg.norm(travel) > 0.3 else 0.0
    yaw = math.atan2(direction[1], direction[0]) - current
    rz = axis_rotation(2, yaw)
    centre = camera.center_world
    target = np.array([*(centre[:2] + distance_m * forward[:2]), 0.0])
    mid = 0.5 * (root[0] + root[-1]) @ rz.T
    shift = np.array([target[0] - mid[0], target[1] - mid[1], 0.0])
    root_world = root @ rz.T + shift
    sk = motion.skeleton
    q_root = euler_to_quaternion(motion.rotations[:, 0], sk.orders[0])
    q_root = quaternion_multiply(_yaw_quaternion(yaw), q_root)
    angles = motion.rotations.copy()
    angles[:, 0] = unwrap_euler(quaternion_to_euler(q_root, sk.orders[0]), motion.rotations[0, 0])
    placed = replace(motion, root_positions=root_world, rotations=angles)
    return placed, Placement(yaw_rad=float(yaw), shift_m=shift, target_m=target)
