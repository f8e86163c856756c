"""Forward kinematics and the world axes of each DOF (the chain rule used by Eq. 4's Jacobian)."""

import numpy as np

from tracking.skeleton import dof_axes, forward_kinematics, generic_skeleton


def test_dof_axes_give_joint_velocities():
    rng = np.random.default_rng(1)
    sk = generic_skeleton(1.6)
    g = np.concatenate([rng.normal(size=3), rng.uniform(-0.5, 0.5, size=3)])
    angles = rng.uniform(-0.6, 0.6, size=(sk.n_joints, 3))
    dofs = [(-1, 0), (-1, 1), (-1, 2)] + [(j, s) for j in range(1, sk.n_joints) for s in range(3)]
    ax = dof_axes(sk, g, angles, dofs)
    rots, pos = forward_kinematics(sk, g, angles)
    target = sk.index("LeftFoot")
    # a point rigidly attached to LeftFoot's frame
    local = np.array([0.03, -0.02, 0.05])
    point = pos[target] + rots[target] @ local
    h = 1e-6
    for k, (j, s) in enumerate(dofs):
        gp, gm, ap, am = g.copy(), g.copy(), angles.copy(), angles.copy()
        if j < 0:
            gp[3 + s] += h
            gm[3 + s] -= h
        else:
            ap[j, s] += h
            am[j, s] -= h
        rp, pp = forward_kinematics(sk, gp, ap)
        rm, pm = forward_kinematics(sk, gm, am)
        fd = ((pp[target] + rp[target] @ local) - (pm[target] + rm[target] @ local)) / (2 * h)
        analytic = np.cross(ax.axes[k], point - ax.centres[k]) if ax.affects[k, target] else np.zeros(3)
        np.testing.assert_allclose(analytic, fd, atol=1e-7, err_msg=str((j, s)))


def test_generic_skeleton_scales_to_height():
    assert abs(generic_skeleton(1.8).rest_height() - 1.8) < 1e-9
    sk = generic_skeleton()
    assert "LeftUpLeg" in sk.names and sk.parents[0] == -1


def test_translation_moves_every_joint():
    sk = generic_skeleton()
    angles = np.zeros((sk.n_joints, 3))
    _, p0 = forward_kinematics(sk, np.zeros(6), angles)
    _, p1 = forward_kinematics(sk, np.array([1.0, 2.0, 3.0, 0, 0, 0]), angles)
    np.testing.assert_allclose(p1 - p0, np.broadcast_to([1.0, 2.0, 3.0], p0.shape))
