"""The residual along the line of sight (tracking.body, "Residual along the line of sight"): its value against
a crossing found by bisection, its analytic derivatives against finite differences, and the attachment of
points inside a part (``prefer_inside``)."""

import numpy as np
import pytest

from tracking.body import RAY_MIN_COSINE, RAY_SATURATION, BodyModel, FramePoints, fit_sight_bias
from tracking.bvh import read_bvh
from tracking.frame_terms import moment_normal
from tracking.model_files import MOCAP_DIR


@pytest.fixture(scope="module")
def posed():
    motion = read_bvh(MOCAP_DIR / "07" / "07_01.bvh")
    body = BodyModel(motion.skeleton)
    g = motion.global_poses()[[10, 40]].copy()
    a = motion.rotations[[10, 40]].copy()
    origin = g[0, :3] + np.array([0.3, -4.0, 0.2])   # a camera 4 m in front of the walker
    return body, g, a, origin


def _facing_skin(body, g, a, origin, n, rng):
    """Skin samples of one pose (n, 3), their parts, and their unit rays from ``origin``, kept where the skin's
    normal faces the origin within 60° (well clear of grazing)."""
    pts, part = body.sample_skin(g, a, 4 * n, rng)
    _, grad = body.field_and_gradient(g, a, pts, part)
    ray = pts - origin
    ray /= np.linalg.norm(ray, axis=1, keepdims=True)
    cosine = np.sum(grad * ray, axis=1) / np.linalg.norm(grad, axis=1)   # ∇f points inwards
    keep = np.flatnonzero(cosine > 0.5)[:n]
    return pts[keep], part[keep], ray[keep]


def _crossing(body, g, a, origin, ray, part, rho):
    """Where each ray enters its part's skin f^b = C near range rho, by bisection (n,)."""
    lo, hi = rho - 0.03, rho + 0.015
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        f, _ = body.field_and_gradient(g, a, origin + mid[:, None] * ray, part)
        inside = f > body.level
        hi, lo = np.where(inside, mid, hi), np.where(inside, lo, mid)
    return 0.5 * (lo + hi)


def _skin_along_rays(posed, n, seed):
    """Rays from the camera through n skin samples of the first pose that face it: their unit directions (n, 3),
    the ranges t_skin (n,) where they enter the skin, their parts' primitive columns and the pose's field table."""
    body, g, a, origin = posed
    pts, part, ray = _facing_skin(body, g[0], a[0], origin, n, np.random.default_rng(seed))
    t_skin = _crossing(body, g[0], a[0], origin, ray, part, np.linalg.norm(pts - origin, axis=1))
    rot, pos, _, _ = body._kinematics_frames(g[:1], a[:1])
    return ray, t_skin, body._prim_columns(part), body._field_table(rot, pos)


def test_residual_is_the_range_behind_the_skin(posed):
    body, g, a, origin = posed
    ray, t_skin, idx, table = _skin_along_rays(posed, 300, 5)
    k = body.shape.field_sharpness_per_m
    sat = RAY_SATURATION / k
    for depth in (-0.04, -0.01, 0.0, 0.005, 0.03):   # metres behind the skin along the ray
        x = origin + (t_skin + depth)[:, None] * ray
        hit, r, _ = body._ray_terms(x, idx, table, origin, gradient=False)
        assert hit.mean() > 0.95
        expected = body.level * k * sat * np.tanh(depth / sat)
        # all but a few rays (which enter the skin elsewhere first, where the bisection's bracket does not look)
        assert np.mean(np.abs(r[hit] - expected) < 1e-3 * body.level * k * sat) > 0.98


def test_residual_is_odd_and_bounded(posed):
    # noise along the ray pulls neither way: a point δ in front weighs as one δ behind
    body, g, a, origin = posed
    ray, t_skin, idx, table = _skin_along_rays(posed, 200, 6)
    front = body._ray_terms(origin + (t_skin - 0.02)[:, None] * ray, idx, table, origin, gradient=False)
    behind = body._ray_terms(origin + (t_skin + 0.02)[:, None] * ray, idx, table, origin, gradient=False)
    both = front[0] & behind[0]
    assert both.mean() > 0.9
    np.testing.assert_allclose(front[1][both], -behind[1][both], atol=1e-3)
    deep = body._ray_terms(origin + (t_skin + 1.0)[:, None] * ray, idx, table, origin, gradient=False)[1]
    assert np.all(np.abs(deep) <= body.level * RAY_SATURATION * (1 + 1e-12))


def test_normal_equations_match_finite_differences(posed):
    body, g, a, origin = posed
    rng = np.random.default_rng(3)
    clouds = []
    for t in range(2):
        skin, _ = body.sample_skin(g[t], a[t], 800, rng)
        ray = skin - origin
        ray /= np.linalg.norm(ray, axis=1, keepdims=True)
        clouds.append(skin + ray * rng.normal(scale=0.03, size=(len(skin), 1)))
    frames = FramePoints.of(clouds)
    along = np.ones(len(frames.points), dtype=bool)
    along[::5] = False   # some points keep f − C (outline points do)
    # a range bias by obliquity (tracking.body.fit_sight_bias): the oblique skin's points measured from the
    # skin moved back by up to 2 cm, each point's offset found with its attachment and held with it
    body = body.with_sight_bias((np.array([0.35, 0.6, 0.95]), np.array([0.02, 0.008, 0.0])))
    offsets = np.empty(len(frames.points))
    costs, attachments = body.attached_costs(g, a, frames, 0.1, (origin, along), offsets)  # as a merit attaches
    att = np.concatenate(attachments)
    np.testing.assert_array_equal(offsets, body.sight_offsets_frames(g, a, frames, att, (origin, along)))
    assert np.all(offsets[~along] == 0.0) and np.all((offsets >= 0.0) & (offsets <= 0.02))
    assert np.mean(offsets > 0.005) > 0.1   # skin seen obliquely is moved back
    rays = (origin, along, offsets)
    dofs = body.relevant_dofs()
    r, twists, moments, weighted = body.normal_statistics_frames(g, a, frames, att, dofs, rays)
    np.testing.assert_array_equal(r, body.residuals_frames(g, a, frames, att, rays))
    _, jtr = moment_normal(twists, moments, weighted)

    def half_cost(gg, aa):
        rr = body.residuals_frames(gg, aa, frames, att, rays)
        return 0.5 * rr @ rr

    eps = 1e-6
    for k in range(6):
        step = np.zeros_like(g)
        step[0, k] = eps
        fd = (half_cost(g + step, a) - half_cost(g - step, a)) / (2 * eps)
        assert fd == pytest.approx(jtr[0, k], rel=2e-3, abs=1e-3)
    for j, (joint, axis) in enumerate(dofs[:10]):
        step = np.zeros_like(a)
        step[1, joint, axis] = eps
        fd = (half_cost(g, a + step) - half_cost(g, a - step)) / (2 * eps)
        assert fd == pytest.approx(jtr[1, 6 + j], rel=2e-3, abs=1e-3)
    # the merit's costs are the same residuals, against the same offsets (outliers charged C²)
    per_frame = np.bincount(frames.frame[att >= 0], weights=r * r, minlength=2)
    outliers = np.bincount(frames.frame[att < 0], minlength=2) * body.level ** 2
    np.testing.assert_allclose(costs, (per_frame + outliers) / frames.counts, rtol=1e-5)


def test_point_jacobian_of_frames_matches_finite_differences(posed):
    # residuals_and_jacobian_frames: every point's row with respect to its own frame's G_t and joint angles,
    # the points along their lines of sight and those of f − C alike, against central differences of
    # residuals_frames (the attachment held); with one frame and f − C, the one-frame residuals_and_jacobian
    body, g, a, origin = posed
    rng = np.random.default_rng(11)
    clouds = []
    for t in range(2):
        skin, _ = body.sample_skin(g[t], a[t], 400, rng)
        clouds.append(skin + rng.normal(scale=0.01, size=skin.shape))
    frames = FramePoints.of(clouds)
    along = np.ones(len(frames.points), dtype=bool)
    along[::4] = False
    sight = (origin, along)
    att = body.attach_frames(g, a, frames, prefer_inside=True)
    dofs = body.relevant_dofs()[:12]
    r, j_global, j_dofs = body.residuals_and_jacobian_frames(g, a, frames, att, dofs, sight)
    np.testing.assert_array_equal(r, body.residuals_frames(g, a, frames, att, sight))
    assert j_global.shape == (len(r), 6) and j_dofs.shape == (len(r), len(dofs))
    row_frame = frames.frame[att >= 0]
    eps = 1e-6
    for t in range(2):
        for k in range(6):
            step = np.zeros_like(g)
            step[t, k] = eps
            fd = (body.residuals_frames(g + step, a, frames, att, sight)
                  - body.residuals_frames(g - step, a, frames, att, sight)) / (2 * eps)
            np.testing.assert_allclose(j_global[row_frame == t, k], fd[row_frame == t], rtol=0,
                                       atol=2e-4 * np.abs(fd).max())
            assert not fd[row_frame != t].any()   # a frame's pose moves its own points alone
        for k, (joint, slot) in enumerate(dofs):
            step = np.zeros_like(a)
            step[t, joint, slot] = eps
            fd = (body.residuals_frames(g, a + step, frames, att, sight)
                  - body.residuals_frames(g, a - step, frames, att, sight)) / (2 * eps)
            np.testing.assert_allclose(j_dofs[row_frame == t, k], fd[row_frame == t], rtol=0,
                                       atol=2e-4 * max(np.abs(fd).max(), 1e-9))
    one = FramePoints.of(clouds[:1])
    att0 = att[:len(clouds[0])]
    r1, jg1, jd1 = body.residuals_and_jacobian_frames(g[:1], a[:1], one, att0, dofs)
    r0, jg0, jd0 = body.residuals_and_jacobian(g[0], a[0], clouds[0], att0, dofs)
    np.testing.assert_allclose(r1, r0, rtol=0, atol=1e-12)
    np.testing.assert_allclose(jg1, jg0, rtol=0, atol=1e-9 * np.abs(jg0).max())
    np.testing.assert_allclose(jd1, jd0, rtol=0, atol=1e-9 * np.abs(jd0).max())


def test_points_inside_a_part_stay_on_it(posed):
    # Eq. 3 hands a point deep inside a thigh to some part whose field is near zero (|0 − C| < |f − C|);
    # prefer_inside keeps it on the thigh, and outside the body both rules agree
    body, g, a, _ = posed
    rng = np.random.default_rng(8)
    pts, part = body.sample_skin(g[0], a[0], 3000, rng)
    thigh = body.part_names.index("left_thigh")
    f, grad = body.field_and_gradient(g[0], a[0], pts, part)
    normal = grad / np.linalg.norm(grad, axis=1, keepdims=True)   # inwards
    on_thigh = part == thigh
    deep = pts[on_thigh] + 0.03 * normal[on_thigh]
    frames = FramePoints.of([deep])
    inside = body.attach_frames(g[:1], a[:1], frames, prefer_inside=True)
    nearest = body.attach_frames(g[:1], a[:1], frames)
    assert np.mean(inside == thigh) > 0.95
    assert np.mean(nearest == thigh) < 0.5
    outside = FramePoints.of([pts - 0.02 * normal])
    np.testing.assert_array_equal(body.attach_frames(g[:1], a[:1], outside, prefer_inside=True),
                                  body.attach_frames(g[:1], a[:1], outside))


def test_the_fallback_residual_is_bounded_like_the_ray_residual(posed):
    # rays that miss or graze their part keep f − C, bounded by the same tanh (BodyModel._bounded)
    body, g, a, origin = posed
    assert 0.0 < RAY_MIN_COSINE < 1.0
    pts, part = body.sample_skin(g[0], a[0], 4000, np.random.default_rng(9))
    _, grad = body.field_and_gradient(g[0], a[0], pts, part)
    ray = (pts - origin) / np.linalg.norm(pts - origin, axis=1, keepdims=True)
    cosine = np.sum(grad * ray, axis=1) / np.linalg.norm(grad, axis=1)
    grazing = (cosine > 0.0) & (cosine < 0.5 * RAY_MIN_COSINE)   # seen edge-on, where the ray's depth is ill-posed
    rot, pos, _, _ = body._kinematics_frames(g[:1], a[:1])
    hit, _, _ = body._ray_terms(pts[grazing], body._prim_columns(part[grazing]), body._field_table(rot, pos),
                                origin, gradient=False)
    assert grazing.sum() > 20 and hit.mean() < 0.1
    bounded, factor = body._bounded(np.array([-0.5, 0.0, 3.0, 50.0]))
    assert bounded[1] == 0.0 and np.all(np.abs(bounded) <= body.level * RAY_SATURATION)
    scale = body.level * RAY_SATURATION
    np.testing.assert_allclose(bounded, scale * np.tanh(np.array([-0.5, 0.0, 3.0, 50.0]) / scale))
    assert factor[1] == 1.0 and factor[3] < 1e-6


def test_the_range_bias_is_found_from_the_residuals_and_moves_the_skin_back(posed):
    # fit_sight_bias: the median residual by obliquity, less the frontal one; None without enough points
    rng = np.random.default_rng(11)
    cosines = rng.uniform(0.3, 1.0, 20000)
    true_bias = 0.03 * (1.0 - cosines)            # oblique skin ranged too far, up to 2 cm
    deltas = 0.004 + true_bias + rng.normal(0.0, 0.03, len(cosines))   # a common offset: the body's position
    knots, values = fit_sight_bias(deltas, cosines)
    assert len(knots) == 7 and values[-1] == 0.0
    np.testing.assert_allclose(values, 0.03 * (1.0 - knots) - 0.03 * (1.0 - knots[-1]), atol=2.5e-3)
    assert fit_sight_bias(deltas[:300], cosines[:300]) is None
    # the residual is measured from the skin moved back by the bias at the crossing's obliquity
    body, g, a, origin = posed
    ray, t_skin, idx, table = _skin_along_rays(posed, 300, 5)
    biased = body.with_sight_bias((np.array([0.3, 1.0]), np.array([0.02, 0.0])))
    k = body.shape.field_sharpness_per_m
    sat = RAY_SATURATION / k
    x = origin + (t_skin + 0.01)[:, None] * ray    # 1 cm behind the skin
    cosine, offsets = np.empty(len(x)), np.empty(len(x))
    hit, r, _ = biased._ray_terms(x, idx, table, origin, False, cosine_out=cosine, offsets_out=offsets)
    np.testing.assert_allclose(offsets[hit], np.interp(cosine[hit], [0.3, 1.0], [0.02, 0.0]))
    expected = body.level * k * sat * np.tanh((0.01 - offsets[hit]) / sat)
    assert np.mean(np.abs(r[hit] - expected) < 1e-3 * body.level * k * sat) > 0.98
    # held offsets replace the bias; none, the skin itself
    held = biased._ray_terms(x, idx, table, origin, False, offsets=np.zeros(len(x)))[1]
    np.testing.assert_array_equal(held, body._ray_terms(x, idx, table, origin, False)[1])


def test_the_tracker_finds_a_range_bias_put_into_the_clouds(posed):
    # skin seen from a camera, each point moved along its ray by 25 mm·(1 − cos) (oblique skin ranged too far,
    # as stereo does) and by 1 cm of noise: sight_bias_of finds that bias from the residuals at the true poses,
    # and finds none in the same clouds without it
    from tracking.tracker import TrackerOptions, sight_bias_of

    body, g, a, origin = posed
    rng = np.random.default_rng(12)
    for injected, expect in ((0.025, True), (0.0, False)):
        clouds = []
        for t in range(2):
            pts, part, ray = _facing_skin(body, g[t], a[t], origin, 3000, rng)
            _, grad = body.field_and_gradient(g[t], a[t], pts, part)
            cosine = np.sum(grad * ray, axis=1) / np.linalg.norm(grad, axis=1)
            shift = injected * (1.0 - cosine) + rng.normal(0.0, 0.01, len(pts))
            clouds.append(pts + shift[:, None] * ray)
        bias = sight_bias_of(body, clouds, g, a, np.zeros(2, dtype=bool), origin, TrackerOptions())
        knots, values = bias
        truth = injected * (1.0 - knots) - injected * (1.0 - knots[-1])
        np.testing.assert_allclose(values, truth, atol=2.5e-3)
        assert (values[0] > 0.005) == expect   # the first bin: skin at cos ≈ 0.55 (_facing_skin keeps > 0.5)
