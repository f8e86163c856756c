"""The body model's fast kernels against direct evaluations: attachment (Eq. 3), the fused attachment and
residuals (Eq. 4), forward kinematics."""

import numpy as np
import pytest

from tracking.body import BodyModel
from tracking.bvh import read_bvh
from tracking.model_files import MOCAP_DIR
from tracking.skeleton import forward_kinematics, generic_skeleton


@pytest.fixture(scope="module")
def walk():
    motion = read_bvh(MOCAP_DIR / "07" / "07_01.bvh")
    return motion, BodyModel(motion.skeleton)


def _scene(motion, body, rng, n=800):
    """A perturbed mocap pose anywhere in a 4 m room and a cloud of noisy skin points plus 15 % strays."""
    t = rng.integers(len(motion.rotations))
    g = motion.global_poses()[t].copy()
    g[:3] += rng.uniform(-2.0, 2.0, size=3)
    a = motion.rotations[t] + rng.normal(scale=0.1, size=motion.rotations[t].shape)
    skin, _ = body.sample_skin(g, a, n, rng)
    cloud = skin + rng.normal(scale=rng.choice([0.003, 0.02, 0.05]), size=skin.shape)
    strays = skin[: n // 6] + rng.normal(scale=0.2, size=(n // 6, 3))
    return g, a, np.vstack([cloud, strays])


def _reference_attach(body, g, a, x, max_distance_m):
    """Eq. 3 written out per primitive: argmin_b |f^b − C|, outlier beyond ``max_distance_m`` of every
    ellipsoid by the radial estimate |q_i| (1 − 1/|u_i|) (see :mod:`tracking.body`)."""
    rot, pos = forward_kinematics(body.skeleton, g, a)
    prims = body.primitives
    fields = body.part_fields(g, a, x)
    dist = np.full(len(x), np.inf)
    for i in range(len(prims.part)):
        j = prims.joint[i]
        q = ((x - pos[j]) @ rot[j] - prims.centres[i]) @ prims.axes[i]  # primitive frame, metres
        rho = np.linalg.norm(q / prims.radii[i], axis=1)
        radial = np.where(rho > 1e-9, np.linalg.norm(q, axis=1) * (1.0 - 1.0 / np.maximum(rho, 1e-9)),
                          -prims.radii[i].min())
        dist = np.minimum(dist, radial)
    part = np.argmin(np.abs(fields - body.level), axis=1)
    return np.where(dist > max_distance_m, -1, part), fields


@pytest.mark.parametrize("seed", range(6))
def test_attach_agrees_with_direct_evaluation(walk, seed):
    motion, body = walk
    rng = np.random.default_rng(seed)
    g, a, x = _scene(motion, body, rng)
    max_distance_m = [0.05, 0.1, 0.2][seed % 3]
    att = body.attach(g, a, x, max_distance_m=max_distance_m)
    ref, fields = _reference_attach(body, g, a, x, max_distance_m)
    assert 0 < np.count_nonzero(ref < 0) < len(x)
    same = att == ref
    assert same.mean() >= 0.999
    r = body.residuals(g, a, x, att)
    keep = same[att >= 0]
    np.testing.assert_allclose(r[keep], fields[same & (att >= 0), att[same & (att >= 0)]] - body.level,
                               rtol=0, atol=1e-9)


@pytest.mark.parametrize("seed", range(6))
def test_attach_and_residuals_equals_the_two_calls(walk, seed):
    motion, body = walk
    rng = np.random.default_rng(100 + seed)
    g, a, x = _scene(motion, body, rng)
    max_distance_m = [0.05, 0.1, 0.2][seed % 3]
    att, r = body.attach_and_residuals(g, a, x, max_distance_m=max_distance_m)
    np.testing.assert_array_equal(att, body.attach(g, a, x, max_distance_m=max_distance_m))
    assert r.shape == (np.count_nonzero(att >= 0),)
    # the attachment's fields are float32 (BodyModel._attach_points): ~1e-4 of C, a few micrometres
    np.testing.assert_allclose(r, body.residuals(g, a, x, att), rtol=0, atol=5e-4)


def test_attach_chunks_and_edge_cases():
    body = BodyModel(generic_skeleton())
    rng = np.random.default_rng(9)
    g, a = np.zeros(6), rng.uniform(-0.3, 0.3, size=(body.skeleton.n_joints, 3))
    x, _ = body.sample_skin(g, a, 700, rng)
    x += rng.normal(scale=0.03, size=x.shape)
    rot, pos, _, _ = body._kinematics(g, a)
    whole = body._attach_points(x, rot, pos, 0.1)
    for chunk in (1, 64, 699):
        part, f = body._attach_points(x, rot, pos, 0.1, chunk=chunk)
        np.testing.assert_array_equal(part, whole[0])
        np.testing.assert_allclose(f, whole[1], rtol=0, atol=5e-4)  # float32 products blocked differently
    att, r = body.attach_and_residuals(g, a, np.zeros((0, 3)))
    assert att.shape == (0,) and r.shape == (0,)
    far = np.full((3, 3), 50.0, dtype=np.float32)  # every exponent underflows
    att, r = body.attach_and_residuals(g, a, far)
    assert np.all(att == -1) and r.shape == (0,)
    att, r = body.attach_and_residuals(g, a, far, max_distance_m=1e3)  # too far for any field, not an outlier
    assert np.all(att >= 0)
    np.testing.assert_allclose(r, -body.level, atol=1e-12)


def _axis_rotation(axis: int, angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    i, j = (axis + 1) % 3, (axis + 2) % 3  # cyclic, so R_y[0, 2] = +sin
    r = np.eye(3)
    r[i, i], r[i, j], r[j, i], r[j, j] = c, -s, s, c
    return r


@pytest.mark.parametrize("which", ["cmu", "generic"])
def test_kinematics_match_direct_products(walk, which):
    body = walk[1] if which == "cmu" else BodyModel(generic_skeleton(1.6))
    sk = body.skeleton
    rng = np.random.default_rng(11)
    for _ in range(4):
        g = np.concatenate([rng.normal(scale=3.0, size=3), rng.uniform(-np.pi, np.pi, size=3)])
        a = rng.uniform(-np.pi, np.pi, size=(sk.n_joints, 3))
        rot, pos, (rz, rzy), (e0, e01) = body._kinematics_uncached(g, a)
        rot_ref, pos_ref = forward_kinematics(sk, g, a)
        needed = body._needed_joints
        np.testing.assert_allclose(rot[needed], rot_ref[needed], rtol=0, atol=1e-12)
        np.testing.assert_allclose(pos[needed], pos_ref[needed], rtol=0, atol=1e-12)
        assert not rot[np.setdiff1d(np.arange(sk.n_joints), needed)].any()
        np.testing.assert_allclose(rz, _axis_rotation(2, g[5]), rtol=0, atol=1e-15)
        np.testing.assert_allclose(rzy, rz @ _axis_rotation(1, g[4]), rtol=0, atol=1e-15)
        np.testing.assert_allclose(rzy @ _axis_rotation(0, g[3]), rot[0], rtol=0, atol=1e-15)
        for j in range(sk.n_joints):
            axes = ["XYZ".index(c) for c in sk.orders[j]]
            ref0 = _axis_rotation(axes[0], a[j, 0])
            np.testing.assert_allclose(e0[j], ref0, rtol=0, atol=1e-15)
            np.testing.assert_allclose(e01[j], ref0 @ _axis_rotation(axes[1], a[j, 1]), rtol=0, atol=1e-15)



def test_prefetched_kinematics_equal_one_pose_at_a_time(walk):
    motion, body = walk
    rng = np.random.default_rng(12)
    g = np.concatenate([rng.normal(scale=2.0, size=(5, 3)), rng.uniform(-np.pi, np.pi, size=(5, 3))], axis=1)
    a = rng.uniform(-np.pi, np.pi, size=(5, body.skeleton.n_joints, 3))
    fresh = BodyModel(motion.skeleton)
    fresh.prefetch_kinematics(g, a)
    assert len(fresh._fk_cache) == 5
    for t in range(5):
        one = body._kinematics_uncached(g[t], a[t])
        many = fresh._kinematics(g[t], a[t])
        for x, y in zip((one[0], one[1], *one[2], *one[3]), (many[0], many[1], *many[2], *many[3]), strict=True):
            np.testing.assert_allclose(y, x, rtol=0, atol=1e-12)

def test_jacobian_blocks_agree_with_small_calls(walk):
    """J_dofs is masked in row blocks (BodyModel._masked_dof_jacobian): a call on ~2600 points (several blocks)
    equals the stacked results of 100-point calls (one block each), rows being independent."""
    motion, body = walk
    rng = np.random.default_rng(21)
    g, a, x = _scene(motion, body, rng, n=2200)
    att = body.attach(g, a, x)
    dofs = [(j, s) for j in range(body.skeleton.n_joints) for s in range(3)]
    r, jg, jd = body.residuals_and_jacobian(g, a, x, att, dofs)
    assert len(x) > 2 * (2**18 // (6 * len(dofs)))  # more than two blocks
    parts = [body.residuals_and_jacobian(g, a, x[i:i + 100], att[i:i + 100], dofs) for i in range(0, len(x), 100)]
    np.testing.assert_array_equal(r, np.concatenate([p[0] for p in parts]))
    np.testing.assert_allclose(jg, np.vstack([p[1] for p in parts]), rtol=0, atol=1e-12)
    np.testing.assert_allclose(jd, np.vstack([p[2] for p in parts]), rtol=0, atol=1e-12)
    assert np.count_nonzero(jd) < 0.6 * jd.size  # the mask zeroes the DOFs that do not move a part


def test_attached_costs_equal_one_frame_at_a_time(walk):
    motion, body = walk
    rng = np.random.default_rng(13)
    scenes = [_scene(motion, body, rng, n=300) for _ in range(4)]
    g = np.array([s[0] for s in scenes])
    a = np.array([s[1] for s in scenes])
    clouds = [s[2] for s in scenes]
    clouds[2] = clouds[2][:0]
    costs, attachments = body.attached_costs(g, a, clouds, 0.1)
    for t in range(4):
        cost, att = body.attached_cost(g[t], a[t], clouds[t], 0.1)
        np.testing.assert_array_equal(attachments[t], att)
        assert costs[t] == pytest.approx(cost, rel=1e-12, abs=1e-15)


def test_rigidly_attached_cost_equals_attached_cost(walk):
    motion, body = walk
    rng = np.random.default_rng(14)
    g, a, x = _scene(motion, body, rng, n=400)
    for _ in range(3):
        g_t = g + np.concatenate([rng.normal(scale=0.05, size=3), rng.normal(scale=0.2, size=3)])
        cost, att = body.attached_cost(g_t, a, x, 0.1)
        cost_r, att_r = body.rigidly_attached_cost(g_t, a, x, 0.1)
        assert np.mean(att_r == att) > 0.998  # float32 fields: near-ties may go either way
        assert cost_r == pytest.approx(cost, rel=1e-5)


def test_attached_cost_table_equals_one_call_each(walk):
    motion, body = walk
    rng = np.random.default_rng(15)
    scenes = [_scene(motion, body, rng, n=200) for _ in range(3)]
    g = np.array([s[0] for s in scenes])
    clouds = [s[2] for s in scenes]
    clouds[1] = clouds[1][:0]
    angles = np.array([s[1] for s in scenes] + [motion.rotations[5]])
    table = body.attached_cost_table(g, angles, clouds, 0.2)
    assert table.shape == (3, 4)
    for t in range(3):
        for k in range(4):
            assert table[t, k] == pytest.approx(body.attached_cost(g[t], angles[k], clouds[t], 0.2)[0],
                                                rel=1e-5, abs=1e-12)
