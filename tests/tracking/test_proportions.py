"""Segment lengths and girths of a person recovered from clouds, the poses held or freed near given ones."""

import numpy as np
import pytest

from tracking.body import BodyModel, BodyShape
from tracking.proportions import GIRTHS, SEGMENT_GROUPS, fit_proportions, regirth, rescale, sole_heights
from tracking.skeleton import forward_kinematics, generic_skeleton


def _knee_bends(body, generic, t_count):
    """G (T, 6), Θ (T, J, 3): the body walking 1 m along x bending its left knee 0.1 → 0.9 rad, its lowest
    sole on the floor."""
    g = np.zeros((t_count, 6))
    g[:, 0] = np.linspace(0, 1, t_count)
    angles = np.zeros((t_count, generic.n_joints, 3))
    knee = generic.index("LeftLeg")
    angles[:, knee, generic.orders[knee].index("X")] = np.linspace(0.1, 0.9, t_count)
    g[:, 2] = -sole_heights(body, g, angles).min()
    return g, angles


def _longer_thigh(rng, shape, t_count=6):
    """A person 1.4 m tall with a thigh 8 % longer than the generic one's, in ``shape``, bending the left knee
    (:func:`_knee_bends`), and clouds of 1500 points sampled on the skin: (generic, true skeleton, G, Θ,
    clouds)."""
    generic = generic_skeleton(1.4)
    truth_scales = np.zeros(len(SEGMENT_GROUPS))
    truth_scales[list(SEGMENT_GROUPS).index("thigh")] = np.log(1.08)
    true_skeleton = rescale(generic, truth_scales)
    body = BodyModel(true_skeleton, shape)
    g, angles = _knee_bends(body, generic, t_count)
    clouds = [body.sample_skin(g[t], angles[t], 1500, rng)[0] for t in range(t_count)]
    return generic, true_skeleton, g, angles, clouds


def test_recovers_a_longer_thigh_and_thicker_limbs():
    names = list(SEGMENT_GROUPS)
    t_count = 6
    generic, true_skeleton, g, angles, clouds = _longer_thigh(np.random.default_rng(4),
                                                              regirth(BodyShape.default(), 0.0, np.log(1.15)))
    skeleton, shape, log_scales, dz = fit_proportions(generic, BodyShape.default(), clouds, g, angles,
                                                      frames=t_count, max_iterations=10)
    assert abs(np.exp(log_scales[names.index("thigh")]) - 1.08) < 0.03
    # the prior on thigh against shank (ratio_sigma) does not drag the shank along: it stays generic
    assert abs(np.exp(log_scales[names.index("shank")]) - 1.0) < 0.03
    assert abs(shape.thigh_radius / BodyShape.default().thigh_radius - 1.15) < 0.05
    _, p_fit = forward_kinematics(skeleton, g + [0, 0, dz[0], 0, 0, 0], angles)
    _, p_true = forward_kinematics(true_skeleton, g, angles)
    assert np.abs(p_fit - p_true).max() < 0.02


def test_recovers_thicker_thighs_alone():
    # a heavy person's thighs grow more than the other limbs: the thighs' own girth takes them, and the knees,
    # calves and arms stay generic
    t_count = 6
    true_shape = regirth(BodyShape.default(), 0.0, 0.0, np.log(1.25))
    generic, _, g, angles, clouds = _longer_thigh(np.random.default_rng(5), true_shape)
    _, shape, _, _ = fit_proportions(generic, BodyShape.default(), clouds, g, angles, frames=t_count,
                                     max_iterations=10)
    default = BodyShape.default()
    assert abs(shape.thigh_radius / default.thigh_radius - 1.25) < 0.05
    for name in ("calf_radius", "knee_radius", "upper_arm_radius"):
        assert abs(getattr(shape, name) / getattr(default, name) - 1.0) < 0.05


def test_outline_rays_join_the_proportions_fit():
    # the visible side only, with 3 cm of noise, and the outline rays (the silhouette seen from the sensor,
    # tracking.frame_terms): each ray's point rides its ray to where it passes the body being fitted, and the
    # fit still finds the limbs' girth
    import body_clouds

    from tracking.frame_terms import Outlines
    from tracking.proportions import ProportionTerms, _Rows

    rng = np.random.default_rng(6)
    generic = generic_skeleton(1.5)
    true_shape = regirth(BodyShape.default(), 0.0, np.log(1.15))
    body = BodyModel(generic, true_shape)
    viewpoint = np.array([0.5, -3.5, 1.2])
    t_count = 6
    g, angles = _knee_bends(body, generic, t_count)
    clouds = [body_clouds.visible_cloud(body, g[t], angles[t], rng, viewpoint, n=1500, noise_m=0.03)
              for t in range(t_count)]
    rays = Outlines(viewpoint, tuple(body_clouds.outline_rays(body, g[t], angles[t], viewpoint)
                                     for t in range(t_count)))
    _, shape, _, _ = fit_proportions(generic, BodyShape.default(), clouds, g, angles, frames=t_count,
                                     max_iterations=10, outlines=rays)
    assert abs(shape.thigh_radius / BodyShape.default().thigh_radius - 1.15) < 0.05   # 1.131 when written
    terms = ProportionTerms(generic, BodyShape.default(), clouds, g, angles, 0.1, _Rows(0.08, 0.03, 30.0, 2), rays)
    x = np.zeros(terms.n_groups + 1)
    x[len(SEGMENT_GROUPS) + GIRTHS.index("limbs")] = np.log(1.1)   # thicker limbs: the body the points meet
    terms.reattach(x)
    held = terms.points.points[terms._outline.rows]
    every = np.concatenate(rays.rays)
    frame = np.repeat(np.arange(t_count), [len(r) for r in rays.rays])
    np.testing.assert_allclose(np.cross(held - viewpoint, every), 0.0, atol=1e-9)
    fitted, posed, _ = terms._posed(x)
    np.testing.assert_allclose(held, fitted.closest_on_rays(posed, angles, viewpoint, every, frame))
    assert len(terms.residuals(x)) > sum(len(c) for c in clouds) * 0.9


def test_free_poses_undo_poses_adapted_to_other_lengths():
    # the poses handed to the fit are off as a fit with other lengths leaves them (the left knee bent 0.15 rad
    # too far, the hips 0.08 rad back, the root 2 cm forward): held, they pull the thigh's length off; freed
    # near them (free_poses), the fit finds the true lengths and poses together
    names = list(SEGMENT_GROUPS)
    t_count = 6
    generic, _, g, angles, clouds = _longer_thigh(np.random.default_rng(8), BodyShape.default())
    held_g, held = g.copy(), angles.copy()
    knee, hip = generic.index("LeftLeg"), generic.index("LeftUpLeg")
    held[:, knee, generic.orders[knee].index("X")] += 0.15
    held[:, hip, generic.orders[hip].index("X")] -= 0.08
    held_g[:, 0] += 0.02
    errors = {}
    for case, (free, pose_g, pose) in {"true poses": (False, g, angles), "held": (False, held_g, held),
                                       "freed": (True, held_g, held)}.items():
        _, _, log_scales, _ = fit_proportions(generic, BodyShape.default(), clouds, pose_g, pose, frames=t_count,
                                              max_iterations=10, free_poses=free)
        errors[case] = abs(np.exp(log_scales[names.index("thigh")]) - 1.08)
    # when written: true poses 0.026 (the thigh-to-shank prior holds it back), held 0.054, freed 0.025
    assert errors["freed"] < errors["true poses"] + 0.01
    assert errors["freed"] < 0.6 * errors["held"]


@pytest.mark.parametrize(("with_hinges", "with_sight"), [(False, False), (True, False), (True, True)])
def test_free_pose_jacobian_matches_a_difference_per_unknown(with_hinges, with_sight):
    # the pose columns (the points' rows analytic, the floor's and the hinges' by differences, one DOF type at a
    # time for every frame at once) are spread over the frames by the rows' frames (ProportionTerms.jacobian):
    # they equal stepping each unknown on its own, also with the knees' hinge rows (tracking.hinges), each of
    # its own frame
    from tracking.hinges import model_hinges
    from tracking.motion_model import load_motion_model
    from tracking.proportions import ProportionTerms, _Rows

    t_count = 3
    generic, _, g, angles, clouds = _longer_thigh(np.random.default_rng(3), BodyShape.default(), t_count)
    hinges = model_hinges(load_motion_model("multi"), generic) if with_hinges else ()
    # with_sight: the points' residuals along their lines of sight from a camera 4 m in front
    sight = g[0, :3] + np.array([0.5, -4.0, 0.3]) if with_sight else None
    terms = ProportionTerms(generic, BodyShape.default(), clouds, g, angles, 0.1, _Rows(0.08, 0.03, 10.0, 1),
                            free_poses=True, hinges=hinges, sight_origin=sight)
    assert len(terms.residuals(np.zeros(terms.n_unknowns))) == (
        len(ProportionTerms(generic, BodyShape.default(), clouds, g, angles, 0.1, _Rows(0.08, 0.03, 10.0, 1),
                            free_poses=True).residuals(np.zeros(terms.n_unknowns))) + 3 * t_count * len(hinges))
    x = np.random.default_rng(5).normal(0.0, 0.02, terms.n_unknowns)
    terms.reattach(x)
    r = terms.residuals(x)
    row_frame = terms._row_frame.copy()
    step = 1e-6
    jac = terms.jacobian(terms.columns(x, slice(0, terms.n_column_groups), step), row_frame).toarray()
    assert jac.shape == (len(r), terms.n_unknowns)
    plain = np.empty_like(jac)
    for i in range(terms.n_unknowns):  # the shape's columns are forward differences, the poses' analytic
        xp, xm = x.copy(), x.copy()
        xp[i] += step
        xm[i] -= step if i >= terms.n_shape else 0.0
        plain[:, i] = (terms.residuals(xp) - terms.residuals(xm)) / (xp[i] - xm[i])
    off = np.abs(jac - plain) > 1e-5 * np.abs(plain).max()
    # along the sight, a ray that grazes its part is not smooth where its crossing jumps: a row or two there
    assert off.sum() == 0 if not with_sight else np.flatnonzero(off.any(axis=1)).size <= 2
    # a frame's pose columns touch its own rows and its prior rows alone
    pose = jac[:, terms.n_shape:].reshape(len(r), terms.n_types, t_count)
    frame_rows = row_frame >= 0
    for t in range(t_count):
        assert not np.any(pose[frame_rows & (row_frame != t)][:, :, t])
