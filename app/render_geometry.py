"""Meshes for rendering, as array functions: ellipsoids placed from one template, the skeleton as balls and
rods, the fitted skin of :mod:`tracking.body` (:class:`SkinSource`), and a floor grid.

All coordinates are world metres (Z up); colours are RGB in [0, 1]. Left parts are drawn warmer / redder
than right ones so a left–right swap of the legs is visible at a glance.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from tracking.skeleton import Skeleton, forward_kinematics

log = logging.getLogger(__name__)

BACKGROUND = (0.97, 0.97, 0.96)
GRID_COLOUR = (0.55, 0.57, 0.6)
CLOUD_COLOUR = (0.16, 0.45, 0.86)
# Lit colours (Open3D's legacy lights brighten a lit surface by up to ~1.3× and add a specular highlight).
SKIN_COLOURS = {"left": (0.74, 0.40, 0.20), "right": (0.68, 0.54, 0.34), "centre": (0.72, 0.48, 0.32)}
BONE_COLOURS = {"left": (0.72, 0.06, 0.06), "right": (0.06, 0.48, 0.12), "centre": (0.18, 0.18, 0.2)}
JOINT_COLOUR = (0.75, 0.66, 0.08)   # yellow: visible on light backdrops and dark images alike



@dataclass(frozen=True)
class Mesh:
    """A triangle mesh: vertices (V, 3) world m, triangles (F, 3) int, normals (V, 3), colours (V, 3) in [0, 1]."""

    vertices: np.ndarray
    triangles: np.ndarray
    normals: np.ndarray
    colours: np.ndarray


def side_of(name: str) -> str:
    """"left", "right" or "centre" from a CMU joint or body-part name."""
    low = name.lower()
    if low.startswith(("left", "l")) and not low.startswith("lower"):
        return "left"
    if low.startswith(("right", "r")):
        return "right"
    return "centre"


# ---------------------------------------------------------------------------------------------- geometry
def _sphere_template(n_lat: int = 7, n_lon: int = 12) -> tuple[np.ndarray, np.ndarray]:
    """Unit sphere: vertices (V, 3) (= normals) and triangles (F, 3)."""
    lat = np.linspace(0, np.pi, n_lat + 1)[1:-1]
    lon = np.linspace(0, 2 * np.pi, n_lon, endpoint=False)
    la, lo = np.meshgrid(lat, lon, indexing="ij")
    ring = np.stack([np.sin(la) * np.cos(lo), np.sin(la) * np.sin(lo), np.cos(la)], -1).reshape(-1, 3)
    v = np.vstack([[0, 0, 1], ring, [0, 0, -1]])
    idx = 1 + np.arange((n_lat - 1) * n_lon).reshape(n_lat - 1, n_lon)
    nxt = np.roll(idx, -1, axis=1)
    tris = [np.stack([np.zeros(n_lon, int), idx[0], nxt[0]], 1)]
    tris += [np.stack([idx[:-1], idx[1:], nxt[1:]], -1).reshape(-1, 3),
             np.stack([idx[:-1], nxt[1:], nxt[:-1]], -1).reshape(-1, 3)]
    tris.append(np.stack([np.full(n_lon, len(v) - 1), nxt[-1], idx[-1]], 1))
    return v, np.vstack(tris)


_SPHERE = _sphere_template()


def _segment_rotations(starts: np.ndarray, ends: np.ndarray) -> np.ndarray:
    """(B, 3, 3) rotations taking +z to the direction start → end (any roll)."""
    d = ends - starts
    z = d / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-12)
    helper = np.where(np.abs(z[:, [2]]) < 0.9, [[0.0, 0.0, 1.0]], [[1.0, 0.0, 0.0]])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x, axis=1, keepdims=True)
    return np.stack([x, np.cross(z, x), z], axis=2)


def ellipsoids(centres: np.ndarray, rotations: np.ndarray, radii: np.ndarray, colours: np.ndarray) -> Mesh:
    """B ellipsoids as one mesh. centres (B, 3) m; rotations (B, 3, 3) body→world; radii (B, 3) m along the
    body axes; colours (B, 3). Vectorised: one template sphere placed B times."""
    tv, tf = _SPHERE
    b = len(centres)
    local = tv[None] * radii[:, None, :]                                    # (B, V, 3)
    verts = np.einsum("bij,bvj->bvi", rotations, local) + centres[:, None, :]
    normals = np.einsum("bij,bvj->bvi", rotations, tv[None] / radii[:, None, :])
    normals /= np.linalg.norm(normals, axis=2, keepdims=True)
    tris = tf[None] + (np.arange(b) * len(tv))[:, None, None]
    cols = np.repeat(np.asarray(colours, float)[:, None, :], len(tv), axis=1)
    return Mesh(verts.reshape(-1, 3), tris.reshape(-1, 3), normals.reshape(-1, 3), cols.reshape(-1, 3))


def concat_meshes(*meshes: Mesh) -> Mesh:
    """One mesh holding all of ``meshes`` (triangle indices shifted)."""
    offsets = np.cumsum([0] + [len(m.vertices) for m in meshes[:-1]])
    return Mesh(np.vstack([m.vertices for m in meshes]),
                np.vstack([m.triangles + o for m, o in zip(meshes, offsets, strict=True)]),
                np.vstack([m.normals for m in meshes]), np.vstack([m.colours for m in meshes]))


def bones_of(parents: np.ndarray, rest_offsets: np.ndarray, min_length_m: float = 1e-3) -> np.ndarray:
    """(B, 2) (parent, child) joint indices of the bones longer than ``min_length_m`` at rest."""
    child = np.flatnonzero((parents >= 0) & (np.linalg.norm(rest_offsets, axis=1) > min_length_m))
    return np.stack([parents[child], child], axis=1)


def skeleton_mesh(joints: np.ndarray, bones: np.ndarray, names: tuple[str, ...], *, joint_radius_m: float = 0.022,
                  bone_radius_m: float = 0.011) -> Mesh:
    """Joints (J, 3) world m as balls and bones (B, 2) as thin rods, coloured left / right / centre."""
    a, b = joints[bones[:, 0]], joints[bones[:, 1]]
    half = np.linalg.norm(b - a, axis=1) / 2
    r = bone_radius_m
    rods = ellipsoids((a + b) / 2, _segment_rotations(a, b),
                      np.stack([np.full_like(half, r), np.full_like(half, r), half + r], 1),
                      np.array([BONE_COLOURS[side_of(names[c])] for c in bones[:, 1]]))
    used = np.unique(bones)
    balls = ellipsoids(joints[used], np.broadcast_to(np.eye(3), (len(used), 3, 3)),
                       np.full((len(used), 3), joint_radius_m), np.tile(JOINT_COLOUR, (len(used), 1)))
    return concat_meshes(rods, balls)


class SkinSource:
    """The fitted skin of :mod:`tracking.body`, frame by frame, as a coloured :class:`Mesh`.

    Marching cubes at ``voxel_m`` costs tens of milliseconds a frame, so the exact iso-surface is rebuilt
    every ``refresh_frames`` frames (1 = every frame) and in between the last one is carried rigidly by its
    parts' bones: each vertex keeps its bone-frame coordinates (``SkinMesh.vertex_local``). That is exact
    away from the joints and off by under a centimetre near them for a frame or two of walking.
    """

    def __init__(self, skeleton: Skeleton, *, voxel_m: float = 0.02, refresh_frames: int = 1) -> None:
        from tracking.body import BodyModel

        self.skeleton = skeleton
        self.voxel_m = voxel_m
        self.refresh_frames = max(int(refresh_frames), 1)
        self.model = BodyModel(skeleton)
        self.part_colours = np.array([SKIN_COLOURS[side_of(n)] for n in self.model.part_names])
        self._ref: tuple[int, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None = None

    def mesh(self, t: int, global_pose: np.ndarray, joint_angles: np.ndarray) -> Mesh:
        """Skin of frame t: global_pose (6,) (m, rad), joint_angles (J, 3) rad → mesh in world m."""
        if self._ref is not None and 0 < t - self._ref[0] < self.refresh_frames:
            _, joint, local, local_normals, triangles, colours = self._ref
            rot, pos = forward_kinematics(self.skeleton, global_pose, joint_angles)
            r = rot[joint]                                                     # (V, 3, 3)
            verts = np.einsum("vij,vj->vi", r, local) + pos[joint]
            return Mesh(verts, triangles, np.einsum("vij,vj->vi", r, local_normals), colours)
        skin = self.model.skin_mesh(global_pose, joint_angles, voxel_m=self.voxel_m)
        part = np.asarray(skin.vertex_part, dtype=int)
        colours = self.part_colours[part]
        if self.refresh_frames > 1:
            rot, _ = forward_kinematics(self.skeleton, global_pose, joint_angles)
            joint = self.model.part_joint[part]
            local_normals = np.einsum("vji,vj->vi", rot[joint], skin.normals)  # Rᵀ n
            self._ref = (t, joint, np.asarray(skin.vertex_local), local_normals, skin.triangles, colours)
        return Mesh(np.asarray(skin.vertices), np.asarray(skin.triangles), np.asarray(skin.normals), colours)


def floor_grid(x_range: tuple[float, float], y_range: tuple[float, float], step_m: float) -> tuple[np.ndarray,
                                                                                                   np.ndarray]:
    """Lines of a floor grid at z = 0 covering the ranges (m): points (P, 3) and lines (L, 2)."""
    xs = np.arange(np.floor(x_range[0] / step_m), np.ceil(x_range[1] / step_m) + 1) * step_m
    ys = np.arange(np.floor(y_range[0] / step_m), np.ceil(y_range[1] / step_m) + 1) * step_m
    a = np.concatenate([np.stack([xs, np.full_like(xs, ys[0])], 1), np.stack([np.full_like(ys, xs[0]), ys], 1)])
    b = np.concatenate([np.stack([xs, np.full_like(xs, ys[-1])], 1), np.stack([np.full_like(ys, xs[-1]), ys], 1)])
    pts = np.vstack([np.column_stack([a, np.zeros(len(a))]), np.column_stack([b, np.zeros(len(b))])])
    return pts, np.stack([np.arange(len(a)), len(a) + np.arange(len(a))], 1)
