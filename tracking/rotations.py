"""Rotations: Euler angles (any Tait–Bryan order) with derivatives, quaternions, slerp, exp/log maps.

Conventions
-----------
- Quaternions are scalar-first ``(w, x, y, z)``, unit length, arrays of shape ``(..., 4)``.
- Rotation matrices act on column vectors, shape ``(..., 3, 3)``.
- An Euler ``order`` such as ``"ZYX"`` lists the axes as BVH channels do: the rotation is
  ``R = R_Z(a0) @ R_Y(a1) @ R_X(a2)`` (intrinsic rotations, applied in the listed order). This is
  SciPy's upper-case (intrinsic) convention.
- Angles in radians.

Slerp follows Shoemake, *Animating rotation with quaternion curves* (SIGGRAPH 1985), the interpolation
the paper uses to normalise gait cycles (§3.2).
"""

from __future__ import annotations

import numpy as np

_AXIS_INDEX = {"X": 0, "Y": 1, "Z": 2}


def _check_order(order: str) -> tuple[int, int, int]:
    order = order.upper()
    if len(order) != 3 or sorted(order) != ["X", "Y", "Z"]:
        raise ValueError(f"Euler order must be a permutation of XYZ, got {order!r}")
    return tuple(_AXIS_INDEX[c] for c in order)  # type: ignore[return-value]


def axis_rotation(axis: int, angle: np.ndarray) -> np.ndarray:
    """Rotation about coordinate axis ``axis`` (0 = x, 1 = y, 2 = z).

    angle: (...,) radians → (..., 3, 3).
    """
    angle = np.asarray(angle, dtype=float)
    c, s = np.cos(angle), np.sin(angle)
    out = np.zeros(angle.shape + (3, 3))
    i, j = (axis + 1) % 3, (axis + 2) % 3
    out[..., axis, axis] = 1.0
    out[..., i, i] = c
    out[..., j, j] = c
    out[..., i, j] = -s
    out[..., j, i] = s
    return out


def _axis_rotation_derivative(axis: int, angle: np.ndarray) -> np.ndarray:
    """d/dangle of :func:`axis_rotation`: (...,) → (..., 3, 3)."""
    c, s = np.cos(angle), np.sin(angle)
    out = np.zeros(np.shape(angle) + (3, 3))
    i, j = (axis + 1) % 3, (axis + 2) % 3
    out[..., i, i] = -s
    out[..., j, j] = -s
    out[..., i, j] = -c
    out[..., j, i] = c
    return out


def euler_to_matrix(angles: np.ndarray, order: str = "ZYX") -> np.ndarray:
    """Euler angles → rotation matrix. angles: (..., 3) radians, in ``order`` → (..., 3, 3)."""
    axes = _check_order(order)
    angles = np.asarray(angles, dtype=float)
    r0 = axis_rotation(axes[0], angles[..., 0])
    r1 = axis_rotation(axes[1], angles[..., 1])
    r2 = axis_rotation(axes[2], angles[..., 2])
    return r0 @ r1 @ r2


def euler_to_matrix_derivatives(angles: np.ndarray, order: str = "ZYX") -> np.ndarray:
    """Partial derivatives of :func:`euler_to_matrix`.

    angles: (..., 3) → (..., 3, 3, 3) where ``out[..., k, :, :] = dR / d angles[..., k]``.
    """
    axes = _check_order(order)
    angles = np.asarray(angles, dtype=float)
    r = [axis_rotation(axes[k], angles[..., k]) for k in range(3)]
    d = [_axis_rotation_derivative(axes[k], angles[..., k]) for k in range(3)]
    return np.stack([d[0] @ r[1] @ r[2], r[0] @ d[1] @ r[2], r[0] @ r[1] @ d[2]], axis=-3)


def matrix_to_euler(matrix: np.ndarray, order: str = "ZYX") -> np.ndarray:
    """Rotation matrix → Euler angles (..., 3) in ``order``; the middle angle lies in [−π/2, π/2].

    For ``R = R_i(a) R_j(b) R_k(c)`` with parity e (+1 for cyclic orders XYZ, YZX, ZXY):
    ``b = asin(e R[i,k])``, ``a = atan2(−e R[j,k], R[k,k])``, ``c = atan2(−e R[i,j], R[i,i])``.
    """
    i, j, k = _check_order(order)
    m = np.asarray(matrix, dtype=float)
    e = 1.0 if (j - i) % 3 == 1 else -1.0
    b = np.arcsin(np.clip(e * m[..., i, k], -1.0, 1.0))
    a = np.arctan2(-e * m[..., j, k], m[..., k, k])
    c = np.arctan2(-e * m[..., i, j], m[..., i, i])
    return np.stack([a, b, c], axis=-1)


def skew(v: np.ndarray) -> np.ndarray:
    """Cross-product matrix: (..., 3) → (..., 3, 3) with ``skew(v) @ u == cross(v, u)``."""
    v = np.asarray(v, dtype=float)
    out = np.zeros(v.shape[:-1] + (3, 3))
    out[..., 0, 1], out[..., 0, 2] = -v[..., 2], v[..., 1]
    out[..., 1, 0], out[..., 1, 2] = v[..., 2], -v[..., 0]
    out[..., 2, 0], out[..., 2, 1] = -v[..., 1], v[..., 0]
    return out


def rotvec_to_matrix(rotvec: np.ndarray) -> np.ndarray:
    """Exponential map (Rodrigues): rotation vector (..., 3) radians → (..., 3, 3)."""
    rotvec = np.asarray(rotvec, dtype=float)
    theta = np.linalg.norm(rotvec, axis=-1)[..., None, None]
    k = skew(rotvec)
    small = theta < 1e-8
    safe = np.where(small, 1.0, theta)
    a = np.where(small, 1.0 - theta**2 / 6.0, np.sin(safe) / safe)
    b = np.where(small, 0.5 - theta**2 / 24.0, (1.0 - np.cos(safe)) / safe**2)
    return np.eye(3) + a * k + b * (k @ k)


def matrix_to_rotvec(matrix: np.ndarray) -> np.ndarray:
    """Logarithm map: (..., 3, 3) → rotation vector (..., 3) with norm in [0, π]."""
    return quaternion_to_rotvec(matrix_to_quaternion(matrix))


def quaternion_to_rotvec(q: np.ndarray) -> np.ndarray:
    """Unit quaternion (..., 4) → rotation vector (..., 3), angle in [0, π]."""
    q = np.asarray(q, dtype=float)
    q = np.where(q[..., :1] < 0, -q, q)
    w = np.clip(q[..., 0], -1.0, 1.0)
    xyz = q[..., 1:]
    s = np.linalg.norm(xyz, axis=-1)
    angle = 2.0 * np.arctan2(s, w)
    small = s < 1e-12
    scale = np.where(small, 2.0 / np.maximum(w, 1e-12), angle / np.where(small, 1.0, s))
    return xyz * scale[..., None]


def rotvec_to_quaternion(rotvec: np.ndarray) -> np.ndarray:
    """Rotation vector (..., 3) → unit quaternion (..., 4)."""
    rotvec = np.asarray(rotvec, dtype=float)
    theta = np.linalg.norm(rotvec, axis=-1)
    half = 0.5 * theta
    small = theta < 1e-8
    k = np.where(small, 0.5 - theta**2 / 48.0, np.sin(half) / np.where(small, 1.0, theta))
    return np.concatenate([np.cos(half)[..., None], rotvec * k[..., None]], axis=-1)


def quaternion_to_matrix(q: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z) (..., 4) → rotation matrix (..., 3, 3)."""
    q = np.asarray(q, dtype=float)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    out = np.empty(q.shape[:-1] + (3, 3))
    out[..., 0, 0] = 1 - 2 * (y * y + z * z)
    out[..., 0, 1] = 2 * (x * y - w * z)
    out[..., 0, 2] = 2 * (x * z + w * y)
    out[..., 1, 0] = 2 * (x * y + w * z)
    out[..., 1, 1] = 1 - 2 * (x * x + z * z)
    out[..., 1, 2] = 2 * (y * z - w * x)
    out[..., 2, 0] = 2 * (x * z - w * y)
    out[..., 2, 1] = 2 * (y * z + w * x)
    out[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return out


def matrix_to_quaternion(matrix: np.ndarray) -> np.ndarray:
    """Rotation matrix (..., 3, 3) → unit quaternion (..., 4) with w ≥ 0 (Shepperd's method)."""
    m = np.asarray(matrix, dtype=float)
    trace = m[..., 0, 0] + m[..., 1, 1] + m[..., 2, 2]
    diag = np.stack([m[..., 0, 0], m[..., 1, 1], m[..., 2, 2]], axis=-1)
    # four candidate (unnormalised) quaternions; take the one with the largest pivot
    cand = np.empty(m.shape[:-2] + (4, 4))
    cand[..., 0, :] = np.stack(
        [1 + trace, m[..., 2, 1] - m[..., 1, 2], m[..., 0, 2] - m[..., 2, 0], m[..., 1, 0] - m[..., 0, 1]],
        axis=-1,
    )
    cand[..., 1, :] = np.stack(
        [m[..., 2, 1] - m[..., 1, 2], 1 + 2 * diag[..., 0] - trace, m[..., 0, 1] + m[..., 1, 0],
         m[..., 0, 2] + m[..., 2, 0]],
        axis=-1,
    )
    cand[..., 2, :] = np.stack(
        [m[..., 0, 2] - m[..., 2, 0], m[..., 0, 1] + m[..., 1, 0], 1 + 2 * diag[..., 1] - trace,
         m[..., 1, 2] + m[..., 2, 1]],
        axis=-1,
    )
    cand[..., 3, :] = np.stack(
        [m[..., 1, 0] - m[..., 0, 1], m[..., 0, 2] + m[..., 2, 0], m[..., 1, 2] + m[..., 2, 1],
         1 + 2 * diag[..., 2] - trace],
        axis=-1,
    )
    pivots = np.concatenate([trace[..., None], diag], axis=-1)
    best = np.argmax(pivots, axis=-1)
    q = np.take_along_axis(cand, best[..., None, None], axis=-2)[..., 0, :]
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    return np.where(q[..., :1] < 0, -q, q)


def euler_to_quaternion(angles: np.ndarray, order: str = "ZYX") -> np.ndarray:
    """Euler angles (..., 3) → unit quaternion (..., 4)."""
    return matrix_to_quaternion(euler_to_matrix(angles, order))


def quaternion_to_euler(q: np.ndarray, order: str = "ZYX") -> np.ndarray:
    """Unit quaternion (..., 4) → Euler angles (..., 3)."""
    return matrix_to_euler(quaternion_to_matrix(q), order)


def quaternion_multiply(q1: np.ndarray, q2: np.ndarray) -> np.ndarray:
    """Hamilton product q1 ⊗ q2 (the rotation q2 followed by q1): (..., 4) × (..., 4) → (..., 4)."""
    w1, x1, y1, z1 = np.moveaxis(np.asarray(q1, dtype=float), -1, 0)
    w2, x2, y2, z2 = np.moveaxis(np.asarray(q2, dtype=float), -1, 0)
    return np.stack(
        [
            w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
            w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
            w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
        ],
        axis=-1,
    )


def quaternion_conjugate(q: np.ndarray) -> np.ndarray:
    """Inverse of a unit quaternion: (..., 4) → (..., 4)."""
    q = np.asarray(q, dtype=float)
    return q * np.array([1.0, -1.0, -1.0, -1.0])


def slerp(q0: np.ndarray, q1: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Spherical linear interpolation (Shoemake 1985) along the shorter great arc.

    q0, q1: (..., 4) unit quaternions; t: (...,) in [0, 1] (broadcast) → (..., 4) unit quaternions.
    """
    q0 = np.asarray(q0, dtype=float)
    q1 = np.asarray(q1, dtype=float)
    t = np.asarray(t, dtype=float)[..., None]
    dot = np.sum(q0 * q1, axis=-1, keepdims=True)
    q1 = np.where(dot < 0, -q1, q1)
    dot = np.abs(dot)
    omega = np.arccos(np.clip(dot, -1.0, 1.0))
    sin_omega = np.sin(omega)
    near = sin_omega < 1e-9
    safe = np.where(near, 1.0, sin_omega)
    w0 = np.where(near, 1.0 - t, np.sin((1.0 - t) * omega) / safe)
    w1 = np.where(near, t, np.sin(t * omega) / safe)
    out = w0 * q0 + w1 * q1
    return out / np.linalg.norm(out, axis=-1, keepdims=True)


def unwrap_euler(angles: np.ndarray, reference: np.ndarray | None = None) -> np.ndarray:
    """Unwrap Euler angle tracks along axis 0 so consecutive samples differ by less than π.

    angles: (T, ...) radians. With ``reference`` (...,), the first sample is shifted by multiples of 2π
    to lie within π of it.
    """
    out = np.unwrap(np.asarray(angles, dtype=float), axis=0)
    if reference is not None:
        shift = np.round((np.asarray(reference) - out[0]) / (2 * np.pi)) * 2 * np.pi
        out = out + shift
    return out
