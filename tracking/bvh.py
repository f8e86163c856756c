"""Read and write BVH motion files (any channel order, End Sites), converting to metres and Z up.

Conversion
----------
BVH files are Y up. Inside Strider the world is Z up, so a BVH vector ``(x, y, z)`` becomes
``(x, −z, y)`` (a +90° turn about X: ``C = [[1,0,0],[0,0,−1],[0,1,0]]``). A rotation R in the BVH
frame becomes ``C R Cᵀ``, which turns each rotation channel into a rotation about a world axis:
BVH X → world X, BVH Y → world Z, BVH Z → world −Y. A joint with channels "Zrotation Yrotation
Xrotation" therefore has the world Euler order ``"YZX"`` with its first angle negated. Lengths are
multiplied by ``unit_m`` (CMU: 1 unit = 0.056444 m, the default).

A joint with fewer than three rotation channels gets the missing axes appended to its order with
zero angles, so every joint carries three angles. Position channels are read on the root only.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from stereo.errors import InputError
from tracking.rotations import euler_to_matrix, matrix_to_euler
from tracking.skeleton import Skeleton

CMU_UNIT_M = (1.0 / 0.45) * 2.54 / 100.0  # 0.056444 m

# BVH axis letter → (world axis letter, sign)
_AXIS_TO_WORLD = {"X": ("X", 1.0), "Y": ("Z", 1.0), "Z": ("Y", -1.0)}
_POSITION_NAMES = ("Xposition", "Yposition", "Zposition")
_ROTATION_NAMES = ("Xrotation", "Yrotation", "Zrotation")


def bvh_to_world(v: np.ndarray) -> np.ndarray:
    """BVH (Y up) vectors (..., 3) → world (Z up): (x, y, z) → (x, −z, y)."""
    v = np.asarray(v, dtype=float)
    return np.stack([v[..., 0], -v[..., 2], v[..., 1]], axis=-1)


def world_to_bvh(v: np.ndarray) -> np.ndarray:
    """Inverse of :func:`bvh_to_world`: (x, y, z) → (x, z, −y)."""
    v = np.asarray(v, dtype=float)
    return np.stack([v[..., 0], v[..., 2], -v[..., 1]], axis=-1)


@dataclass(frozen=True)
class Motion:
    """A BVH clip in Strider's frame.

    skeleton: the kinematic tree (offsets in metres, Z up).
    root_positions: (F, 3) metres, world frame — the root's position channels (plus its offset).
    rotations: (F, J, 3) radians, joint j's angles in ``skeleton.orders[j]`` (world axes); the root's
        row holds its own rotation.
    frame_time_s: seconds between frames.
    channels: per joint, the BVH channel names as in the file (kept for writing back).
    """

    skeleton: Skeleton
    root_positions: np.ndarray
    rotations: np.ndarray
    frame_time_s: float
    channels: tuple[tuple[str, ...], ...]

    @property
    def n_frames(self) -> int:
        return int(self.rotations.shape[0])

    @property
    def fps(self) -> float:
        return 1.0 / self.frame_time_s

    def global_poses(self) -> np.ndarray:
        """(F, 6) global poses G = (tx, ty, tz, θx, θy, θz) of the root (see :mod:`tracking.skeleton`)."""
        root_r = euler_to_matrix(self.rotations[:, 0], self.skeleton.orders[0])
        zyx = matrix_to_euler(root_r, "ZYX")
        return np.concatenate([self.root_positions, zyx[:, ::-1]], axis=1)

    def subset(self, frames: np.ndarray | slice) -> Motion:
        """The clip restricted to ``frames`` (indices or a slice)."""
        return Motion(self.skeleton, self.root_positions[frames], self.rotations[frames], self.frame_time_s,
                      self.channels)


class _Tokens:
    """Whitespace tokens with their line numbers, for error messages."""

    def __init__(self, text: str, path: str) -> None:
        self.path = path
        self.pos = 0
        self.items: list[tuple[str, int]] = []
        self.lines = text.splitlines()
        for number, line in enumerate(self.lines, start=1):
            if line.strip().upper().startswith("MOTION"):
                self.items.append(("MOTION", number))
                self.motion_line = number
                return
            self.items.extend((tok, number) for tok in line.split())
        self.motion_line = 0

    def error(self, message: str, line: int | None = None) -> InputError:
        if line is None:
            line = self.items[min(self.pos, len(self.items) - 1)][1] if self.items else 1
        return InputError(f"{self.path}:{line}: {message}")

    def next(self) -> tuple[str, int]:
        if self.pos >= len(self.items):
            raise self.error("unexpected end of the HIERARCHY section")
        item = self.items[self.pos]
        self.pos += 1
        return item

    def expect(self, word: str) -> int:
        tok, line = self.next()
        if tok.upper() != word.upper():
            raise self.error(f"expected {word!r}, found {tok!r}", line)
        return line

    def number(self) -> float:
        tok, line = self.next()
        try:
            value = float(tok)
        except ValueError as e:
            raise self.error(f"expected a number, found {tok!r}", line) from e
        if not math.isfinite(value):
            raise self.error(f"non-finite number {tok!r}", line)
        return value


def read_bvh(path: str | os.PathLike[str], unit_m: float = CMU_UNIT_M) -> Motion:
    """Read a BVH file into a :class:`Motion` (metres, Z up, radians).

    Raises InputError, naming the file and line, for a missing file, a file with no MOTION section,
    a malformed hierarchy, a frame with the wrong number of values, a truncated or non-numeric frame.
    Frame 0 of a CMU file is the converter's reference pose: callers that want only captured motion
    drop it (see :mod:`tracking.cycles`).
    """
    path = str(path)
    try:
        text = Path(path).read_text(encoding="utf-8", errors="replace")
    except FileNotFoundError as e:
        raise InputError(f"{path}: no such BVH file") from e
    except OSError as e:
        raise InputError(f"{path}: cannot read BVH file ({e.strerror})") from e
    tokens = _Tokens(text, path)
    if not tokens.items or tokens.items[0][0].upper() != "HIERARCHY":
        raise tokens.error("not a BVH file: it does not start with HIERARCHY", 1)
    tokens.pos = 1
    names: list[str] = []
    parents: list[int] = []
    offsets: list[np.ndarray] = []
    channels: list[tuple[str, ...]] = []
    end_sites: dict[int, np.ndarray] = {}

    def parse_joint(parent: int) -> None:
        name_tok, _ = tokens.next()
        index = len(names)
        names.append(name_tok)
        parents.append(parent)
        tokens.expect("{")
        tokens.expect("OFFSET")
        offsets.append(np.array([tokens.number() for _ in range(3)]))
        line = tokens.expect("CHANNELS")
        count = tokens.number()
        if count != int(count) or not 0 <= count <= 6:
            raise tokens.error(f"bad channel count {count}", line)
        chans = tuple(tokens.next()[0] for _ in range(int(count)))
        for c in chans:
            if c not in _POSITION_NAMES + _ROTATION_NAMES:
                raise tokens.error(f"unknown channel {c!r} in joint {name_tok}", line)
            if chans.count(c) > 1:
                raise tokens.error(f"joint {name_tok} lists channel {c} twice", line)
        if parent >= 0 and any(c in _POSITION_NAMES for c in chans):
            raise tokens.error(f"position channels on non-root joint {name_tok} are not supported", line)
        channels.append(chans)
        while True:
            tok, tline = tokens.next()
            word = tok.upper()
            if word == "}":
                return
            if word == "JOINT":
                parse_joint(index)
            elif word == "END":
                tokens.expect("Site")
                tokens.expect("{")
                tokens.expect("OFFSET")
                end_sites[index] = np.array([tokens.number() for _ in range(3)])
                tokens.expect("}")
            else:
                raise tokens.error(f"expected JOINT, End Site or '}}', found {tok!r}", tline)

    tokens.expect("ROOT")
    parse_joint(-1)
    if tokens.motion_line == 0:
        raise InputError(f"{path}: no MOTION section")
    rest = tokens.lines[tokens.motion_line:]
    frames_value, frame_time = _motion_header(rest, path, tokens.motion_line)
    n_channels = sum(len(c) for c in channels)
    data_lines = [(tokens.motion_line + 3 + i, ln) for i, ln in enumerate(rest[2:]) if ln.strip()]
    if len(data_lines) < frames_value:
        last = data_lines[-1][0] if data_lines else tokens.motion_line + 2
        raise InputError(
            f"{path}:{last}: truncated: Frames says {frames_value}, found {len(data_lines)} frames"
        )
    values = np.empty((frames_value, n_channels))
    for f, (number, line) in enumerate(data_lines[:frames_value]):
        parts = line.split()
        if len(parts) != n_channels:
            raise InputError(f"{path}:{number}: frame {f} has {len(parts)} values, the hierarchy has "
                             f"{n_channels} channels")
        try:
            row = np.array([float(x) for x in parts])
        except ValueError as e:
            raise InputError(f"{path}:{number}: frame {f} has a non-numeric value") from e
        if not np.all(np.isfinite(row)):
            raise InputError(f"{path}:{number}: frame {f} has a NaN or infinite value")
        values[f] = row
    return _build_motion(names, parents, offsets, channels, end_sites, values, frame_time, unit_m)


def _motion_header(rest: list[str], path: str, motion_line: int) -> tuple[int, float]:
    if len(rest) < 2:
        raise InputError(f"{path}:{motion_line}: MOTION section lacks 'Frames:' and 'Frame Time:' lines")
    frames_line, time_line = rest[0].split(), rest[1].split()
    if len(frames_line) != 2 or frames_line[0].lower() != "frames:":
        raise InputError(f"{path}:{motion_line + 1}: expected 'Frames: N', found {rest[0].strip()!r}")
    try:
        n = int(frames_line[1])
    except ValueError as e:
        raise InputError(f"{path}:{motion_line + 1}: bad frame count {frames_line[1]!r}") from e
    if n < 1:
        raise InputError(f"{path}:{motion_line + 1}: the MOTION section has no frames")
    if len(time_line) != 3 or " ".join(time_line[:2]).lower() != "frame time:":
        raise InputError(f"{path}:{motion_line + 2}: expected 'Frame Time: T', found {rest[1].strip()!r}")
    try:
        dt = float(time_line[2])
    except ValueError as e:
        raise InputError(f"{path}:{motion_line + 2}: bad frame time {time_line[2]!r}") from e
    if not (math.isfinite(dt) and dt > 0):
        raise InputError(f"{path}:{motion_line + 2}: frame time must be positive, found {time_line[2]!r}")
    return n, dt


def _build_motion(names, parents, offsets, channels, end_sites, values, frame_time, unit_m) -> Motion:
    n_joints = len(names)
    n_frames = values.shape[0]
    orders: list[str] = []
    rotations = np.zeros((n_frames, n_joints, 3))
    root_positions = np.zeros((n_frames, 3))
    col = 0
    for j, chans in enumerate(channels):
        rot_axes = [c[0] for c in chans if c in _ROTATION_NAMES]
        world_axes = [_AXIS_TO_WORLD[a][0] for a in rot_axes]
        order = "".join(world_axes) + "".join(a for a in "XYZ" if a not in world_axes)
        orders.append(order)
        pos_bvh = np.zeros((n_frames, 3))
        slot = 0
        for c in chans:
            if c in _POSITION_NAMES:
                pos_bvh[:, "XYZ".index(c[0])] = values[:, col]
            else:
                rotations[:, j, slot] = np.deg2rad(values[:, col]) * _AXIS_TO_WORLD[c[0]][1]
                slot += 1
            col += 1
        if j == 0:
            root_positions = bvh_to_world(pos_bvh + offsets[0]) * unit_m
    end = np.full((n_joints, 3), np.nan)
    for j, off in end_sites.items():
        end[j] = bvh_to_world(off) * unit_m
    offsets_world = bvh_to_world(np.array(offsets)) * unit_m
    offsets_world[0] = 0.0  # the root's OFFSET is folded into root_positions
    skeleton = Skeleton(
        names=tuple(names),
        parents=np.array(parents, dtype=int),
        offsets=offsets_world,
        orders=tuple(orders),
        end_sites=end,
    )
    return Motion(skeleton, root_positions, rotations, float(frame_time), tuple(channels))


def write_bvh(path: str | os.PathLike[str], motion: Motion, unit_m: float = CMU_UNIT_M) -> None:
    """Write ``motion`` as a Y-up BVH file (atomically: a temporary name, then a rename).

    Channels are those of ``motion.channels``; joints with none get "Zrotation Yrotation Xrotation"
    (CMU's order) and the root additionally the three position channels.
    """
    sk = motion.skeleton
    children: dict[int, list[int]] = {j: [] for j in range(sk.n_joints)}
    for j in range(1, sk.n_joints):
        children[int(sk.parents[j])].append(j)
    channels = [c if c else (("Xposition", "Yposition", "Zposition") if j == 0 else ()) +
                ("Zrotation", "Yrotation", "Xrotation") for j, c in enumerate(motion.channels)]
    lines = ["HIERARCHY"]

    def fmt(v: np.ndarray) -> str:
        return " ".join(f"{x:.6f}" for x in v)

    def emit(j: int, depth: int) -> None:
        pad = "\t" * depth
        head = "ROOT" if j == 0 else "JOINT"
        lines.append(f"{pad}{head} {sk.names[j]}")
        lines.append(f"{pad}{{")
        lines.append(f"{pad}\tOFFSET {fmt(world_to_bvh(sk.offsets[j]) / unit_m)}")
        lines.append(f"{pad}\tCHANNELS {len(channels[j])} {' '.join(channels[j])}")
        for c in children[j]:
            emit(c, depth + 1)
        if not np.isnan(sk.end_sites[j, 0]):
            lines.append(f"{pad}\tEnd Site")
            lines.append(f"{pad}\t{{")
            lines.append(f"{pad}\t\tOFFSET {fmt(world_to_bvh(sk.end_sites[j]) / unit_m)}")
            lines.append(f"{pad}\t}}")
        lines.append(f"{pad}}}")

    emit(0, 0)
    columns = []
    for j, chans in enumerate(channels):
        rot = _angles_in_order(motion.rotations[:, j], sk.orders[j], chans)
        slot = 0
        for c in chans:
            if c in _POSITION_NAMES:
                pos = world_to_bvh(motion.root_positions) / unit_m - world_to_bvh(sk.offsets[0]) / unit_m
                columns.append(pos[:, "XYZ".index(c[0])])
            else:
                columns.append(np.rad2deg(rot[:, slot]) * _AXIS_TO_WORLD[c[0]][1])
                slot += 1
    data = np.stack(columns, axis=1) if columns else np.zeros((motion.n_frames, 0))
    lines.append("MOTION")
    lines.append(f"Frames: {motion.n_frames}")
    lines.append(f"Frame Time: {motion.frame_time_s:.7f}")
    body = "\n".join(" ".join(f"{x:.6f}" for x in row) for row in data)
    target = Path(path)
    tmp = target.with_name(target.name + ".partial")
    tmp.write_text("\n".join(lines) + "\n" + body + "\n", encoding="utf-8")
    os.replace(tmp, target)


def _angles_in_order(angles: np.ndarray, order: str, chans: tuple[str, ...]) -> np.ndarray:
    """Re-express (F, 3) angles given in ``order`` in the world order implied by the BVH ``chans``."""
    rot_axes = [_AXIS_TO_WORLD[c[0]][0] for c in chans if c in _ROTATION_NAMES]
    wanted = "".join(rot_axes) + "".join(a for a in "XYZ" if a not in rot_axes)
    if wanted == order:
        return angles
    return matrix_to_euler(euler_to_matrix(angles, order), wanted)
