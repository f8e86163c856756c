"""The skin of the soft-object body as a triangle mesh, and points sampled on it.

The skin is ∪_b {f^b = C} (paper §3.1), the boundary of the solid ∪_b {f^b ≥ C}. Marching cubes
(scikit-image, Lewiner) runs on φ = ln(max_b f^b / C) at level 0 over a voxel grid around the posed body;
the logarithm makes φ nearly linear across the skin, so linear interpolation between voxels is accurate.
Each part's field is only evaluated inside its own box (the world box of its primitives' ellipsoids grown
to the region where a primitive can still lift its part to C), elsewhere φ keeps a floor value.
Used through :meth:`tracking.body.BodyModel.skin_mesh` and :meth:`~tracking.body.BodyModel.sample_skin`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    import open3d

    from tracking.body import BodyModel

_FLOOR = -4.0  # φ where no part is evaluated (ln of 2 % of C)
_CEIL = 4.0


@dataclass(frozen=True)
class SkinMesh:
    """The skin as a triangle mesh.

    vertices: (V, 3) metres, world frame; triangles: (T, 3) int, counter-clockwise seen from outside;
    normals: (V, 3) unit outward (−∇f^b of the vertex's part); vertex_part: (V,) part index (Eq. 3);
    vertex_local: (V, 3) metres, each vertex in its part's bone frame (body-fixed: use it for textures).
    """

    vertices: np.ndarray
    triangles: np.ndarray
    normals: np.ndarray
    vertex_part: np.ndarray
    vertex_local: np.ndarray

    def area(self) -> float:
        """Total surface area in m²."""
        v = self.vertices[self.triangles]
        return float(0.5 * np.linalg.norm(np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0]), axis=1).sum())

    def to_open3d(self) -> open3d.geometry.TriangleMesh:
        """An Open3D triangle mesh with vertex normals."""
        import open3d as o3d

        mesh = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(self.vertices),
                                         o3d.utility.Vector3iVector(self.triangles.astype(np.int32)))
        mesh.vertex_normals = o3d.utility.Vector3dVector(self.normals)
        return mesh


def _part_boxes(body: BodyModel, rot: np.ndarray, pos: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World boxes (B, 3) low and high corners of each part's region of influence at the level C."""
    prims = body.primitives
    counts = np.bincount(prims.part, minlength=len(body.part_names))
    # f_i ≥ C / n_b  ⇔  |u|² ≤ 1 + ln(n_b) / a_i
    grow = np.sqrt(1.0 + np.log(counts[prims.part]) / body._a[:-1])
    rj = rot[prims.joint]
    world_axes = rj @ prims.axes  # (P, 3, 3) columns = primitive axes in the world
    half = np.sqrt(((world_axes * (prims.radii * grow[:, None])[:, None, :]) ** 2).sum(axis=2))
    centre = pos[prims.joint] + (rj @ prims.centres[:, :, None])[:, :, 0]
    lo = np.full((len(counts), 3), np.inf)
    hi = np.full((len(counts), 3), -np.inf)
    np.minimum.at(lo, prims.part, centre - half)
    np.maximum.at(hi, prims.part, centre + half)
    return lo, hi


def marching_cubes_skin(body: BodyModel, global_pose: np.ndarray, joint_angles: np.ndarray, rot: np.ndarray,
                        pos: np.ndarray, s: np.ndarray, so: np.ndarray, voxel_m: float) -> SkinMesh:
    """The posed skin (see module docstring). rot/pos: joint frames; s/so: primitive transforms."""
    from skimage.measure import marching_cubes

    lo, hi = _part_boxes(body, rot, pos)
    origin = lo.min(axis=0) - 2 * voxel_m
    shape = np.ceil((hi.max(axis=0) + 2 * voxel_m - origin) / voxel_m).astype(int) + 1
    phi = np.full(tuple(shape), _FLOOR)
    log_c = np.log(body.level)
    for b in range(len(body.part_names)):
        i0 = np.maximum(np.floor((lo[b] - origin) / voxel_m).astype(int), 0)
        i1 = np.minimum(np.ceil((hi[b] - origin) / voxel_m).astype(int) + 1, shape)
        axes = [origin[k] + voxel_m * np.arange(i0[k], i1[k]) for k in range(3)]
        field = np.zeros(tuple(i1 - i0))
        for i in body._slots[b]:
            if i == body._n_prim:
                continue
            u = (axes[0][:, None, None, None] * s[i][:, 0] + axes[1][None, :, None, None] * s[i][:, 1]
                 + axes[2][None, None, :, None] * s[i][:, 2] - so[i])
            field += body._b[i] * np.exp(-body._a[i] * (np.einsum("xyzk,xyzk->xyz", u, u) - 1.0))
        sub = phi[i0[0]:i1[0], i0[1]:i1[1], i0[2]:i1[2]]
        np.maximum(sub, np.clip(np.log(np.maximum(field, 1e-300)) - log_c, _FLOOR, _CEIL), out=sub)
    verts, faces, _, _ = marching_cubes(phi, level=0.0, spacing=(voxel_m,) * 3)
    verts = verts + origin
    fields = body.part_fields(global_pose, joint_angles, verts)
    part = np.argmin(np.abs(fields - body.level), axis=1)
    _, grad = body.field_and_gradient(global_pose, joint_angles, verts, part)
    normals = -grad / np.maximum(np.linalg.norm(grad, axis=1, keepdims=True), 1e-12)
    tri = verts[faces]
    face_n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    if np.einsum("tk,tk->", face_n, normals[faces].sum(axis=1)) < 0:
        faces = faces[:, ::-1]
    rb, pb = rot[body.part_joint[part]], pos[body.part_joint[part]]
    local = (rb.transpose(0, 2, 1) @ (verts - pb)[:, :, None])[:, :, 0]
    return SkinMesh(vertices=verts, triangles=np.ascontiguousarray(faces), normals=normals,
                    vertex_part=part, vertex_local=local)


def sample_mesh(body: BodyModel, global_pose: np.ndarray, joint_angles: np.ndarray, mesh: SkinMesh, n: int,
                rng: np.random.Generator, newton_steps: int = 6) -> tuple[np.ndarray, np.ndarray]:
    """n points (n, 3) area-uniform on ``mesh``, each pulled onto its part's level set f^b = C by Newton
    steps along ∇f^b, and their parts (n,) (chosen by Eq. 3 at the mesh sample)."""
    tri = mesh.vertices[mesh.triangles]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    pick = rng.choice(len(area), size=n, p=area / area.sum())
    r1, r2 = rng.random(n), rng.random(n)
    flip = r1 + r2 > 1
    r1, r2 = np.where(flip, 1 - r1, r1), np.where(flip, 1 - r2, r2)
    t = tri[pick]
    points = t[:, 0] + r1[:, None] * (t[:, 1] - t[:, 0]) + r2[:, None] * (t[:, 2] - t[:, 0])
    fields = body.part_fields(global_pose, joint_angles, points)
    part = np.argmin(np.abs(fields - body.level), axis=1)
    for _ in range(newton_steps):
        f, grad = body.field_and_gradient(global_pose, joint_angles, points, part)
        points = points - ((f - body.level) / np.maximum((grad * grad).sum(axis=1), 1e-12))[:, None] * grad
    return points, part
