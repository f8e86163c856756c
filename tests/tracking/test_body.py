"""The soft-object body: field (Eq. 2), attachment (Eq. 3), Eq. 4 and its analytic Jacobian, the skin mesh."""

import numpy as np
import pytest

from stereo.errors import InputError
from tracking.body import PART_NAMES, BodyModel, BodyShape, _thin_matmul, robust_weights
from tracking.bvh import read_bvh
from tracking.model_files import MOCAP_DIR
from tracking.rotations import euler_to_matrix, matrix_to_euler
from tracking.skeleton import dof_axes, forward_kinematics, generic_skeleton, global_rotation


@pytest.fixture(scope="module")
def walk():
    motion = read_bvh(MOCAP_DIR / "07" / "07_01.bvh")
    body = BodyModel(motion.skeleton)
    g, a = motion.global_poses()[60], motion.rotations[60]
    mesh = body.skin_mesh(g, a)
    points, part = body.sample_skin(g, a, 3000, np.random.default_rng(0))
    return body, g, a, mesh, points, part


def _random_pose(sk, rng):
    g = np.concatenate([rng.normal(scale=0.5, size=3), rng.uniform(-0.6, 0.6, size=3)])
    return g, rng.uniform(-0.5, 0.5, size=(sk.n_joints, 3))


def test_parts_and_layout():
    body = BodyModel(generic_skeleton())
    assert body.part_names == PART_NAMES and len(PART_NAMES) == 16
    assert body.part_joint.shape == (16,)
    assert set(np.unique(body.primitives.part)) == set(range(16))
    np.testing.assert_allclose(np.linalg.det(body.primitives.axes), 1.0, atol=1e-12)


def test_isolated_primitive_level_set_is_its_ellipsoid():
    body = BodyModel(generic_skeleton())
    b = PART_NAMES.index("pelvis")
    (i,) = np.flatnonzero(body.primitives.part == b)  # the pelvis is one ellipsoid
    rng = np.random.default_rng(3)
    g, a = _random_pose(body.skeleton, rng)
    rot, pos = forward_kinematics(body.skeleton, g, a)
    j = body.part_joint[b]
    d = rng.normal(size=(200, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    local = body.primitives.centres[i] + (body.primitives.axes[i] @ (d * body.primitives.radii[i]).T).T
    world = pos[j] + local @ rot[j].T
    np.testing.assert_allclose(body.part_fields(g, a, world)[:, b], body.level, rtol=1e-12)
    inside = pos[j] + (body.primitives.centres[i] + 0.5 * (local - body.primitives.centres[i])) @ rot[j].T
    assert np.all(body.part_fields(g, a, inside)[:, b] > body.level)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_jacobian_matches_central_differences(seed):
    sk = generic_skeleton(1.75)
    body = BodyModel(sk)
    rng = np.random.default_rng(seed)
    g, a = _random_pose(sk, rng)
    points, _ = body.sample_skin(g, a, 300, rng)
    points += rng.normal(scale=0.015, size=points.shape)
    att = body.attach(g, a, points)
    assert (att >= 0).mean() > 0.9
    dofs = [(j, s) for j in range(sk.n_joints) for s in range(3)]
    r, jg, jd = body.residuals_and_jacobian(g, a, points, att, dofs)
    np.testing.assert_allclose(r, body.residuals(g, a, points, att))
    h = 1e-6
    for k in range(6):
        gp, gm = g.copy(), g.copy()
        gp[k] += h
        gm[k] -= h
        fd = (body.residuals(gp, a, points, att) - body.residuals(gm, a, points, att)) / (2 * h)
        assert np.abs(jg[:, k] - fd).max() < 1e-5 * np.abs(fd).max(), k
    for k, (j, s) in enumerate(dofs):
        ap, am = a.copy(), a.copy()
        ap[j, s] += h
        am[j, s] -= h
        fd = (body.residuals(g, ap, points, att) - body.residuals(g, am, points, att)) / (2 * h)
        scale = np.abs(fd).max()
        if scale < 1e-9:  # the root's own angles, fingers, toes: no part moves
            assert np.abs(jd[:, k]).max() < 1e-9, (j, s)
        else:
            assert np.abs(jd[:, k] - fd).max() < 1e-5 * scale, (sk.names[j], s)


def test_kinematics_agree_with_skeleton_module():
    sk = generic_skeleton()
    body = BodyModel(sk)
    rng = np.random.default_rng(4)
    g, a = _random_pose(sk, rng)
    rot, pos, factors, partial = body._kinematics(g, a)
    rot_ref, pos_ref = forward_kinematics(sk, g, a)
    needed = body._needed_joints
    np.testing.assert_allclose(rot[needed], rot_ref[needed], atol=1e-13)
    np.testing.assert_allclose(pos[needed], pos_ref[needed], atol=1e-13)
    dofs = body.relevant_dofs()
    twists = body._dof_twists(rot[None], pos[None], tuple(f[None] for f in factors), tuple(e[None] for e in partial),
                              np.array(dofs))[0]  # T = 1 pose
    ref = dof_axes(sk, g, a, [(-1, 0), (-1, 1), (-1, 2)] + dofs, rot_ref, pos_ref)
    np.testing.assert_allclose(-twists[3:].T, ref.axes, atol=1e-13)
    np.testing.assert_allclose(twists[:3].T, np.cross(ref.axes, ref.centres), atol=1e-12)


def test_skin_samples_lie_on_the_level_set_and_attach_to_their_part(walk):
    body, g, a, _, points, part = walk
    fields = body.part_fields(g, a, points)
    assert np.abs(fields[np.arange(len(points)), part] - body.level).max() < 1e-6
    att = body.attach(g, a, points)
    assert (att == part).mean() >= 0.95
    assert set(np.unique(part)) == set(range(len(PART_NAMES)))


def test_skin_mesh_vertices_normals_and_local_coordinates(walk):
    body, g, a, mesh, _, _ = walk
    v, n = mesh.vertices, mesh.normals
    assert v.shape == n.shape == mesh.vertex_local.shape and mesh.triangles.shape[1] == 3
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0)
    f = body.part_fields(g, a, v)[np.arange(len(v)), mesh.vertex_part]
    err = np.abs(f - body.level)  # marching-cubes interpolation error; |∇f| ≈ 60 /m, so 0.06 ≈ 1 mm
    assert np.percentile(err, 99) < 0.06 and err.max() < 0.3
    out = body.part_fields(g, a, v + 0.01 * n)[np.arange(len(v)), mesh.vertex_part]
    inn = body.part_fields(g, a, v - 0.01 * n)[np.arange(len(v)), mesh.vertex_part]
    assert np.mean(out < f) > 0.99 and np.mean(inn > f) > 0.99
    tri = v[mesh.triangles]
    face_n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    assert np.mean(np.einsum("tk,tk->t", face_n, n[mesh.triangles].sum(axis=1)) > 0) > 0.99
    rot, pos = body.bone_frames(g, a)
    b = mesh.vertex_part
    np.testing.assert_allclose(pos[b] + np.einsum("vab,vb->va", rot[b], mesh.vertex_local), v, atol=1e-12)
    assert 1.2 < mesh.area() < 2.2  # m², an adult of about 1.6 m
    assert mesh.to_open3d().has_vertex_normals()


def test_points_far_from_the_body_are_outliers(walk):
    from scipy.spatial import cKDTree

    body, g, a, mesh, points, _ = walk
    tree = cKDTree(mesh.vertices)
    normals = mesh.normals[tree.query(points)[1]]
    far = points + 0.3 * normals
    far = far[tree.query(far)[0] > 0.3 - 0.005]  # 0.3 m from all of the skin, not just its own part
    assert len(far) > 300
    assert np.all(body.attach(g, a, far) == -1)
    near = points + 0.05 * normals
    assert np.mean(body.attach(g, a, near) >= 0) > 0.95


def test_rigid_move_leaves_objective_unchanged(walk):
    body, g, a, _, points, part = walk
    rng = np.random.default_rng(6)
    noisy = points + rng.normal(scale=0.02, size=points.shape)
    att = body.attach(g, a, noisy)
    rot = euler_to_matrix(rng.uniform(-np.pi, np.pi, size=3), "ZYX")
    shift = rng.normal(size=3)
    root = g[:3] + body.skeleton.offsets[0]
    moved = np.concatenate([rot @ root + shift - body.skeleton.offsets[0],
                            matrix_to_euler(rot @ global_rotation(g), "ZYX")[::-1]])
    moved_points = noisy @ rot.T + shift
    np.testing.assert_array_equal(body.attach(moved, a, moved_points), att)
    f0 = body.objective(g, a, noisy, att)
    assert f0 > 0
    assert abs(body.objective(moved, a, moved_points, att) - f0) < 1e-9 * f0


def test_weights_scale_residuals_and_jacobian(walk):
    body, g, a, _, points, part = walk
    x = points[:50] + 0.01
    att = part[:50].copy()
    att[::7] = -1
    w = np.linspace(0.5, 1.5, 50)
    dofs = body.relevant_dofs()
    r, jg, jd = body.residuals_and_jacobian(g, a, x, att, dofs)
    rw, jgw, jdw = body.residuals_and_jacobian(g, a, x, att, dofs, weights=w)
    wa = w[att >= 0]
    np.testing.assert_allclose(rw, r * wa)
    np.testing.assert_allclose(jgw, jg * wa[:, None])
    np.testing.assert_allclose(jdw, jd * wa[:, None])
    np.testing.assert_allclose(body.residuals(g, a, x, att, weights=wa), rw)
    assert body.residuals_and_jacobian(g, a, x, att, [])[2].shape == (len(r), 0)
    rw = robust_weights(np.array([0.0, 1.0, 10.0]), 1.0)
    np.testing.assert_allclose(rw, [1.0, 0.5, 1 / 101])
    np.testing.assert_allclose(robust_weights(np.array([0.5, 4.0]), 1.0, "huber"), [1.0, 0.5])


def test_one_shape_dresses_any_size():
    small, large = BodyModel(generic_skeleton(1.5)), BodyModel(generic_skeleton(1.8))
    zero_g, zero_a = np.zeros(6), np.zeros((small.skeleton.n_joints, 3))
    a_small = small.skin_mesh(zero_g, zero_a, voxel_m=0.02).area()
    a_large = large.skin_mesh(zero_g, zero_a, voxel_m=0.02).area()
    assert abs(a_large / a_small - (1.8 / 1.5) ** 2) < 0.05


def test_body_shape_round_trip_and_errors():
    shape = BodyShape.default()
    assert BodyShape.from_dict(shape.to_dict()) == shape
    assert BodyShape.from_dict({"thigh_radius": 0.25}).thigh_radius == 0.25
    with pytest.raises(InputError, match="unknown parameter"):
        BodyShape.from_dict({"tail_length": 1.0})
    with pytest.raises(InputError, match="positive"):
        BodyShape.from_dict({"thigh_radius": -1})
    with pytest.raises(InputError, match="number"):
        BodyShape.from_dict({"thigh_radius": "thick"})


def test_input_errors():
    body = BodyModel(generic_skeleton())
    g, a = np.zeros(6), np.zeros((body.skeleton.n_joints, 3))
    with pytest.raises(InputError, match="global_pose"):
        body.part_fields(np.zeros(5), a, np.zeros((1, 3)))
    with pytest.raises(InputError, match="joint_angles"):
        body.part_fields(g, a[:3], np.zeros((1, 3)))
    with pytest.raises(InputError, match="points"):
        body.attach(g, a, np.zeros((4, 2)))
    with pytest.raises(InputError, match="attachment"):
        body.residuals(g, a, np.zeros((3, 3)), np.array([0, 99, 1]))
    with pytest.raises(InputError, match="integer"):
        body.residuals(g, a, np.zeros((3, 3)), np.array([0.0, 1.0, 1.0]))
    with pytest.raises(InputError, match="dofs"):
        body.residuals_and_jacobian(g, a, np.zeros((1, 3)), np.array([0]), [(1, 5)])
    with pytest.raises(InputError, match="max_distance_m"):
        body.attach(g, a, np.zeros((1, 3)), max_distance_m=0.0)


def test_blocked_products_and_empty_inputs():
    rng = np.random.default_rng(7)
    a, b = rng.normal(size=(5000, 6)), rng.normal(size=(6, 70))
    np.testing.assert_allclose(_thin_matmul(a, b), a @ b, atol=1e-12)
    body = BodyModel(generic_skeleton())
    g, angles = np.zeros(6), np.zeros((body.skeleton.n_joints, 3))
    none = np.zeros((0, 3))
    assert body.attach(g, angles, none).shape == (0,)
    r, jg, jd = body.residuals_and_jacobian(g, angles, none, np.zeros(0, dtype=int), body.relevant_dofs())
    assert r.shape == (0,) and jg.shape == (0, 6) and jd.shape == (0, len(body.relevant_dofs()))
    far = np.full((4, 3), 10.0, dtype=np.float32)
    att = body.attach(g, angles, far)
    assert np.all(att == -1) and body.objective(g, angles, far, att) == 0.0


def test_closest_on_rays_finds_where_the_field_peaks_along_each_ray(walk):
    # brute force: the largest primitive exponent −a_i(|u_i|² − 1) sampled every millimetre along the ray
    body, g, a, mesh, points, _ = walk
    rng = np.random.default_rng(5)
    origin = np.array([3.0, -2.0, 1.2])
    aim = points[rng.choice(len(points), 30)] + rng.normal(scale=0.05, size=(30, 3))
    rays = (aim - origin) / np.linalg.norm(aim - origin, axis=1, keepdims=True)
    found = body.closest_on_rays(g[None], a[None], origin, rays, np.zeros(30, dtype=int))
    np.testing.assert_allclose(np.cross(found - origin, rays), 0.0, atol=1e-9)   # on its ray
    rot, pos, _, _ = body._kinematics(g, a)
    s, so = body._prim_transforms(rot, pos)
    reach = np.arange(0.1, 8.0, 0.001)
    for ray, point in zip(rays, found, strict=True):
        u = np.einsum("pij,nj->npi", s[:-1], origin + reach[:, None] * ray) - so[:-1]
        exponent = (-body._a[:-1] * (np.einsum("npi,npi->np", u, u) - 1.0)).max(axis=1)
        assert abs(reach[np.argmax(exponent)] - np.linalg.norm(point - origin)) < 0.002
