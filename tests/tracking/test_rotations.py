"""Rotations against scipy.spatial.transform.Rotation and analytic identities."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from tracking import rotations as rot

ORDERS = ["XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX"]


@pytest.fixture
def rng():
    return np.random.default_rng(7)


@pytest.mark.parametrize("order", ORDERS)
def test_euler_to_matrix_matches_scipy(order, rng):
    angles = rng.uniform(-np.pi, np.pi, size=(50, 3))
    ours = rot.euler_to_matrix(angles, order)
    theirs = Rotation.from_euler(order, angles).as_matrix()
    np.testing.assert_allclose(ours, theirs, atol=1e-12)


@pytest.mark.parametrize("order", ORDERS)
def test_matrix_to_euler_round_trip(order, rng):
    angles = rng.uniform(-np.pi, np.pi, size=(50, 3))
    angles[:, 1] = rng.uniform(-1.5, 1.5, size=50)
    back = rot.matrix_to_euler(rot.euler_to_matrix(angles, order), order)
    np.testing.assert_allclose(back, Rotation.from_matrix(rot.euler_to_matrix(angles, order)).as_euler(order),
                               atol=1e-9)
    np.testing.assert_allclose(rot.euler_to_matrix(back, order), rot.euler_to_matrix(angles, order), atol=1e-12)


@pytest.mark.parametrize("order", ORDERS)
def test_euler_derivatives_match_finite_differences(order, rng):
    angles = rng.uniform(-np.pi, np.pi, size=(5, 3))
    d = rot.euler_to_matrix_derivatives(angles, order)
    h = 1e-6
    for k in range(3):
        step = np.zeros(3)
        step[k] = h
        fd = (rot.euler_to_matrix(angles + step, order) - rot.euler_to_matrix(angles - step, order)) / (2 * h)
        np.testing.assert_allclose(d[:, k], fd, atol=1e-8)


def test_quaternions_match_scipy(rng):
    r = Rotation.random(100, random_state=3)
    q_scipy = r.as_quat()  # x, y, z, w
    q = rot.matrix_to_quaternion(r.as_matrix())
    q_ref = np.concatenate([q_scipy[:, 3:], q_scipy[:, :3]], axis=1)
    q_ref = np.where(q_ref[:, :1] < 0, -q_ref, q_ref)
    np.testing.assert_allclose(q, q_ref, atol=1e-12)
    np.testing.assert_allclose(rot.quaternion_to_matrix(q), r.as_matrix(), atol=1e-12)


def test_rotvec_matches_scipy(rng):
    r = Rotation.random(100, random_state=4)
    v = r.as_rotvec()
    np.testing.assert_allclose(rot.rotvec_to_matrix(v), r.as_matrix(), atol=1e-12)
    np.testing.assert_allclose(rot.matrix_to_rotvec(r.as_matrix()), v, atol=1e-9)
    np.testing.assert_allclose(rot.quaternion_to_rotvec(rot.rotvec_to_quaternion(v)), v, atol=1e-12)
    np.testing.assert_allclose(rot.rotvec_to_matrix(np.zeros(3)), np.eye(3))


def test_quaternion_product_is_matrix_product(rng):
    a, b = Rotation.random(2, random_state=5).as_matrix()
    qa, qb = rot.matrix_to_quaternion(a), rot.matrix_to_quaternion(b)
    np.testing.assert_allclose(rot.quaternion_to_matrix(rot.quaternion_multiply(qa, qb)), a @ b, atol=1e-12)
    np.testing.assert_allclose(rot.quaternion_multiply(qa, rot.quaternion_conjugate(qa)), [1, 0, 0, 0],
                               atol=1e-12)


def test_slerp_matches_scipy_and_stays_on_the_arc(rng):
    from scipy.spatial.transform import Slerp

    r = Rotation.random(2, random_state=6)
    t = np.linspace(0, 1, 11)
    ours = rot.slerp(rot.matrix_to_quaternion(r[0].as_matrix()), rot.matrix_to_quaternion(r[1].as_matrix()), t)
    theirs = Slerp([0, 1], r)(t).as_matrix()
    np.testing.assert_allclose(rot.quaternion_to_matrix(ours), theirs, atol=1e-10)
    np.testing.assert_allclose(np.linalg.norm(ours, axis=1), 1.0, atol=1e-12)
    # constant angular speed: equal angles between consecutive samples
    steps = 2 * np.arccos(np.clip(np.abs(np.sum(ours[1:] * ours[:-1], axis=1)), -1, 1))
    np.testing.assert_allclose(steps, steps[0], atol=1e-9)


def test_bad_order_rejected():
    with pytest.raises(ValueError):
        rot.euler_to_matrix(np.zeros(3), "XXY")
