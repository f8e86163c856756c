"""The soft-object body's shape: parts, their ellipsoidal primitives, and the girth parameters that size them.

Paper §3.1 (after Plänkers & Fua): the body is divided into B parts; part b holds n_b ellipsoidal
primitives rigidly attached to one bone of the skeleton. This module only *lays out* the primitives
(centre, axes, radii in the bone's frame); the field, Eq. 2–4 and their derivatives live in
:mod:`tracking.body`.

Sizing
------
Every length comes from the skeleton's rest pose (bone lengths = offsets of child joints) times a
dimensionless girth parameter of :class:`BodyShape`, so one shape dresses any CMU subject (and a
generic skeleton scaled to any height). Limb girths are fractions of their own bone's length; trunk girths
are fractions of the hip-joint separation, the shoulder-joint separation or the spine length
``S = |Hips → Neck1|``. The defaults are anthropometric averages (e.g. thigh radius ≈ 0.21 × thigh length).

Frames
------
At the rest pose (zero global pose, zero joint angles) every joint frame is world-aligned (Z up, the
subject facing −Y, left = +X), so a primitive's bone-frame centre is its rest-pose world centre minus the
joint's rest position, and its axes are its rest-pose world axes. The primitive frame has its first axis
along the bone (the long axis); ``axes`` maps primitive coordinates to bone coordinates.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields

import numpy as np

from stereo.errors import InputError
from tracking.skeleton import Skeleton, forward_kinematics

PART_NAMES: tuple[str, ...] = (
    "pelvis", "abdomen", "chest", "head",
    "left_upper_arm", "left_forearm", "left_hand",
    "right_upper_arm", "right_forearm", "right_hand",
    "left_thigh", "left_shin", "left_foot",
    "right_thigh", "right_shin", "right_foot",
)

# The skeleton joint each part rides on (CMU names).
PART_JOINT_NAMES: dict[str, str] = {
    "pelvis": "Hips", "abdomen": "Spine", "chest": "Spine1", "head": "Head",
    "left_upper_arm": "LeftArm", "left_forearm": "LeftForeArm", "left_hand": "LeftHand",
    "right_upper_arm": "RightArm", "right_forearm": "RightForeArm", "right_hand": "RightHand",
    "left_thigh": "LeftUpLeg", "left_shin": "LeftLeg", "left_foot": "LeftFoot",
    "right_thigh": "RightUpLeg", "right_shin": "RightLeg", "right_foot": "RightFoot",
}


@dataclass(frozen=True)
class BodyShape:
    """Girth parameters of the soft-object body (dimensionless ratios unless the name ends in ``_per_m``).

    Trunk (W_hip = hip-joint separation, W_sh = shoulder-joint separation, S = spine length Hips→Neck1):
    ``pelvis_width``·W_hip and ``pelvis_depth``·S are the pelvis's full width and depth, ``pelvis_height``·S
    its full height; likewise ``waist_*`` (abdomen), ``chest_*`` (chest, ×W_sh and ×S), ``shoulder_width``
    (the shoulder girdle, ×W_sh), ``neck_radius``·S, ``head_width/depth/height``·S (full sizes).
    Limbs (fractions of their own bone's length L): ``*_radius`` are cross-section radii; ``hand_length``,
    ``hand_width``, ``hand_thickness`` are full sizes as fractions of the forearm length; ``foot_width``,
    ``foot_height`` (ankle to sole) and ``heel_length`` (behind the ankle) are fractions of the foot
    length (ankle → toe tip).
    ``field_sharpness_per_m`` (1/m): the field's gradient at the skin, |∇f| ≈ C·sharpness, which sets
    a_i (see :mod:`tracking.body`).
    """

    pelvis_width: float = 1.70
    pelvis_depth: float = 0.64
    pelvis_height: float = 0.80
    waist_width: float = 0.78
    waist_depth: float = 0.60
    chest_width: float = 0.90
    chest_depth: float = 0.66
    shoulder_width: float = 1.16
    neck_radius: float = 0.17
    head_width: float = 0.47
    head_depth: float = 0.60
    head_height: float = 0.70
    deltoid_radius: float = 0.19
    upper_arm_radius: float = 0.155
    forearm_radius: float = 0.22
    wrist_radius: float = 0.15
    hand_length: float = 0.95
    hand_width: float = 0.30
    hand_thickness: float = 0.16
    thigh_radius: float = 0.21
    knee_radius: float = 0.125
    calf_radius: float = 0.128
    ankle_radius: float = 0.075
    foot_width: float = 0.42
    foot_height: float = 0.32
    heel_length: float = 0.28
    field_sharpness_per_m: float = 60.0

    @classmethod
    def default(cls) -> BodyShape:
        """The anthropometric defaults."""
        return cls()

    def to_dict(self) -> dict[str, float]:
        """A JSON-ready dict of every parameter."""
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict) -> BodyShape:
        """Inverse of :meth:`to_dict`; missing keys take their defaults. InputError on unknown keys or
        values that are not positive finite numbers."""
        if not isinstance(data, dict):
            raise InputError(f"body shape: expected a mapping of parameters, found {type(data).__name__}")
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise InputError(f"body shape: unknown parameter(s) {', '.join(unknown)}; expected some of "
                             f"{', '.join(sorted(known))}")
        values = {}
        for key, value in data.items():
            try:
                v = float(value)
            except (TypeError, ValueError) as e:
                raise InputError(f"body shape: {key} must be a number, found {value!r}") from e
            if not (np.isfinite(v) and v > 0):
                raise InputError(f"body shape: {key} must be positive and finite, found {value!r}")
            values[key] = v
        return cls(**values)


@dataclass(frozen=True)
class Primitives:
    """The ellipsoidal primitives of a body, flattened over parts (P primitives).

    part: (P,) part index; joint: (P,) skeleton joint the primitive rides on (= its part's joint);
    centres: (P, 3) metres, bone frame; axes: (P, 3, 3) columns = primitive axes in the bone frame
    (first = long axis); radii: (P, 3) metres, along those axes.
    """

    part: np.ndarray
    joint: np.ndarray
    centres: np.ndarray
    axes: np.ndarray
    radii: np.ndarray


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a × b of two 3-vectors (np.cross costs ten times more on single vectors; the proportions fit builds
    a body per finite difference)."""
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


def _frame(long_axis: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """Orthonormal columns (long, second, third): second = reference made orthogonal to long."""
    u = long_axis / np.linalg.norm(long_axis)
    v = reference - np.dot(reference, u) * u
    if np.linalg.norm(v) < 1e-6:  # reference parallel to the bone: any perpendicular will do
        v = _cross(u, np.array([1.0, 0.0, 0.0]) if abs(u[0]) < 0.9 else np.array([0.0, 1.0, 0.0]))
    v = v / np.linalg.norm(v)
    return np.stack([u, v, _cross(u, v)], axis=1)


def build_primitives(skeleton: Skeleton, shape: BodyShape) -> Primitives:
    """Lay out every part's primitives for ``skeleton`` (CMU joint names) with girths from ``shape``.

    InputError if the skeleton lacks a joint the body needs.
    """
    needed = set(PART_JOINT_NAMES.values()) | {"Neck1", "LeftToeBase", "RightToeBase", "LeftHandIndex1",
                                                "RightHandIndex1"}
    missing = sorted(n for n in needed if n not in skeleton.names)
    if missing:
        raise InputError(f"skeleton: the body model needs CMU joints; missing {', '.join(missing)}")
    _, rest = forward_kinematics(skeleton, np.zeros(6), np.zeros((skeleton.n_joints, 3)))
    pos = {name: rest[j] for j, name in enumerate(skeleton.names)}

    def toe_tip(side: str) -> np.ndarray:
        j = skeleton.index(f"{side}ToeBase")
        end = skeleton.end_sites[j]
        return pos[f"{side}ToeBase"] + (0.0 if np.isnan(end[0]) else end)

    s = shape
    x, y, z = np.eye(3)
    spine = float(np.linalg.norm(pos["Neck1"] - pos["Hips"]))
    hip_sep = float(np.linalg.norm(pos["LeftUpLeg"] - pos["RightUpLeg"]))
    sh_sep = float(np.linalg.norm(pos["LeftArm"] - pos["RightArm"]))
    up = pos["Neck1"] - pos["Hips"]
    up = up / np.linalg.norm(up)
    hips, neck = pos["Hips"], pos["Neck1"]
    hip_mid = 0.5 * (pos["LeftUpLeg"] + pos["RightUpLeg"])
    sh_mid = 0.5 * (pos["LeftArm"] + pos["RightArm"])
    # (part, centre world rest (3,), axes (3,3), radii (3,))
    specs: list[tuple[str, np.ndarray, np.ndarray, np.ndarray]] = []

    def add(part: str, centre, axes, radii) -> None:
        specs.append((part, np.asarray(centre, float), np.asarray(axes, float), np.asarray(radii, float)))

    # Trunk: long axis up the spine, second axis lateral (x).
    trunk = _frame(up, x)
    pelvis_c = hips + 0.6 * np.dot(hip_mid - hips, up) * up + 0.03 * spine * y
    add("pelvis", pelvis_c, trunk, [0.5 * s.pelvis_height * spine, 0.5 * s.pelvis_width * hip_sep,
                                    0.5 * s.pelvis_depth * spine])
    spine1_p = pos["Spine1"]
    add("abdomen", hips + 0.3 * spine * up + 0.02 * spine * y, trunk,
        [0.46 * spine, 0.5 * s.waist_width * sh_sep, 0.5 * s.waist_depth * spine])
    chest_c = spine1_p + 0.05 * spine * up + 0.02 * spine * y
    add("chest", chest_c, trunk, [0.34 * spine, 0.5 * s.chest_width * sh_sep, 0.5 * s.chest_depth * spine])
    add("chest", sh_mid + 0.02 * spine * up + 0.04 * spine * y, _frame(x, up),
        [0.5 * s.shoulder_width * sh_sep, 0.2 * spine, 0.3 * spine])
    # Head: skull above the Head joint, neck along Neck1 → Head.
    head_p = pos["Head"]
    hj = skeleton.index("Head")
    head_end = skeleton.end_sites[hj] if not np.isnan(skeleton.end_sites[hj][0]) else 0.3 * spine * up
    head_top = head_p + head_end
    head_axis = head_top - neck
    add("head", head_p + 0.45 * head_end - 0.06 * spine * y, _frame(head_axis, x),
        [0.5 * s.head_height * spine, 0.5 * s.head_width * spine, 0.5 * s.head_depth * spine])
    add("head", 0.5 * (neck + head_p), _frame(head_p - neck, x),
        [0.75 * np.linalg.norm(head_p - neck), s.neck_radius * spine, s.neck_radius * spine])

    for side, lr in (("Left", "left"), ("Right", "right")):
        # Arms: long axis along the bone, second axis front/back (y).
        arm, fore, hand = pos[f"{side}Arm"], pos[f"{side}ForeArm"], pos[f"{side}Hand"]
        la, lf = np.linalg.norm(fore - arm), np.linalg.norm(hand - fore)
        fa = _frame(fore - arm, y)
        add(f"{lr}_upper_arm", arm + 0.12 * (fore - arm), fa,
            [0.24 * la, s.deltoid_radius * la, 0.95 * s.deltoid_radius * la])
        add(f"{lr}_upper_arm", arm + 0.55 * (fore - arm), fa,
            [0.52 * la, s.upper_arm_radius * la, s.upper_arm_radius * la])
        ff = _frame(hand - fore, y)
        add(f"{lr}_forearm", fore + 0.3 * (hand - fore), ff,
            [0.42 * lf, s.forearm_radius * lf, 0.92 * s.forearm_radius * lf])
        add(f"{lr}_forearm", fore + 0.78 * (hand - fore), ff,
            [0.3 * lf, s.wrist_radius * lf, 0.75 * s.wrist_radius * lf])
        hand_dir = pos[f"{side}HandIndex1"] - hand
        if np.linalg.norm(hand_dir) < 1e-6:
            hand_dir = hand - fore
        hand_dir = hand_dir / np.linalg.norm(hand_dir)
        add(f"{lr}_hand", hand + 0.42 * s.hand_length * lf * hand_dir, _frame(hand_dir, y),
            [0.5 * s.hand_length * lf, 0.5 * s.hand_width * lf, 0.5 * s.hand_thickness * lf])
        # Legs: long axis along the bone, second axis lateral (x).
        hip, knee, ankle = pos[f"{side}UpLeg"], pos[f"{side}Leg"], pos[f"{side}Foot"]
        lt, ls = np.linalg.norm(knee - hip), np.linalg.norm(ankle - knee)
        ft = _frame(knee - hip, x)
        add(f"{lr}_thigh", hip + 0.32 * (knee - hip), ft,
            [0.40 * lt, s.thigh_radius * lt, 1.02 * s.thigh_radius * lt])
        add(f"{lr}_thigh", hip + 0.76 * (knee - hip), ft,
            [0.30 * lt, s.knee_radius * lt, 1.05 * s.knee_radius * lt])
        fs = _frame(ankle - knee, x)
        add(f"{lr}_shin", knee + 0.3 * (ankle - knee) + 0.15 * s.calf_radius * ls * y, fs,
            [0.38 * ls, s.calf_radius * ls, 1.05 * s.calf_radius * ls])
        add(f"{lr}_shin", knee + 0.76 * (ankle - knee), fs,
            [0.30 * ls, s.ankle_radius * ls, 1.1 * s.ankle_radius * ls])
        # Foot: heel behind the ankle to the toe tip, sole foot_height below the ankle.
        tip = toe_tip(side)
        lfoot = float(np.linalg.norm(tip - ankle))
        forward = tip - ankle
        forward = forward - np.dot(forward, z) * z
        forward = forward / np.linalg.norm(forward)
        heel = ankle - s.heel_length * lfoot * forward
        sole_drop = s.foot_height * lfoot
        length = np.dot(tip - heel, forward)
        centre = heel + 0.5 * length * forward - 0.45 * sole_drop * z
        add(f"{lr}_foot", centre, _frame(forward, x),
            [0.5 * length, 0.5 * s.foot_width * lfoot, 0.5 * sole_drop])
        add(f"{lr}_foot", ankle + 0.15 * s.heel_length * lfoot * forward - 0.35 * sole_drop * z,
            _frame(z, x), [0.6 * sole_drop, 0.36 * s.foot_width * lfoot, 0.45 * s.foot_width * lfoot])

    order = {name: b for b, name in enumerate(PART_NAMES)}
    specs.sort(key=lambda t: order[t[0]])
    part = np.array([order[t[0]] for t in specs])
    joint = np.array([skeleton.index(PART_JOINT_NAMES[t[0]]) for t in specs])
    centres = np.stack([t[1] for t in specs]) - rest[joint]
    return Primitives(part=part, joint=joint, centres=centres, axes=np.stack([t[2] for t in specs]),
                      radii=np.stack([t[3] for t in specs]))
