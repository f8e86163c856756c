"""PCA motion models: Eq. 5 selection, Eq. 6 evaluation, Eq. 9 derivatives, files, leave-one-subject-out."""

import time
from dataclasses import replace
from functools import lru_cache

import numpy as np
import pytest

from stereo.errors import InputError
from tracking.cycles import all_cycles, cycles_from_clips
from tracking.model_eval import accuracy, leave_one_subject_out, loso_table, pooled_rms_deg
from tracking.model_files import shipped_clips, shipped_model_path
from tracking.motion_model import (
    FORMAT_VERSION,
    LOCOMOTION_JOINTS,
    build_motion_model,
    cyclic_derivative,
    load_motion_model,
    motion_vectors,
    save_motion_model,
)
from tracking.skeleton import generic_skeleton


@lru_cache(maxsize=1)
def cycles():
    """Cycles of every shipped clip (computed once per test module)."""
    return tuple(all_cycles(cycles_from_clips(shipped_clips())))


@lru_cache(maxsize=1)
def multi():
    return build_motion_model(cycles(), sigma=0.9)


def _phases():
    rng = np.random.default_rng(0)
    samples = np.arange(64) / 64
    return np.concatenate([
        rng.uniform(-2.0, 3.0, size=40),            # any real phase
        samples[::7] + 1e-7, samples[::9] - 1e-7,   # just beside the samples
        [0.0, 1.0, -1e-7, 1e-7, 1 - 1e-7, 2.0],     # the wrap μ = 1 → 0
    ])


def test_eigen_selection_reaches_sigma_with_fewest_components():
    model = multi()
    explained = model.explained()
    m = model.n_components
    assert explained[m - 1] >= 0.9 > (explained[m - 2] if m > 1 else 0.0)
    assert np.all(np.diff(model.eigenvalues) <= 1e-9)
    assert model.eigenvalues.shape == (len(cycles()),)
    flat = model.components.reshape(m, -1)
    np.testing.assert_allclose(flat @ flat.T, np.eye(m), atol=1e-10)
    assert model.mean.shape == (64, 48) and model.components.shape == (m, 64, 48)
    assert model.dof_names[:3] == ("LeftUpLeg.X", "LeftUpLeg.Y", "LeftUpLeg.Z")
    assert set(model.dof_joints) == set(LOCOMOTION_JOINTS) and "LeftLeg.X" in model.dof_names


def test_stored_phase_derivatives_are_cyclic_central_differences():
    model = multi()
    n = model.samples
    manual = (np.roll(model.mean, -1, axis=0) - np.roll(model.mean, 1, axis=0)) * n / 2
    np.testing.assert_allclose(model.mean_dphase, manual)
    np.testing.assert_allclose(model.components_dphase, cyclic_derivative(model.components))


def test_theta_passes_through_the_samples_and_is_periodic():
    model = multi()
    alpha = model.cycle_coefficients[3]
    k = np.arange(model.samples)
    np.testing.assert_allclose(model.theta(k / model.samples, alpha), model.reconstruct(alpha), atol=1e-12)
    mu = np.random.default_rng(1).uniform(0, 1, 20)
    np.testing.assert_allclose(model.theta(mu + 3, alpha), model.theta(mu, alpha), atol=1e-9)
    np.testing.assert_allclose(model.theta(mu - 2, alpha), model.theta(mu, alpha), atol=1e-9)


def test_dtheta_dphase_matches_central_differences_also_across_the_wrap():
    model = multi()
    mu = _phases()
    h = 1e-7  # points 1e-7 beside a knot straddle it, where Θ is only C¹: the difference's error is O(h)
    for alpha in (model.cycle_coefficients[0], model.cycle_coefficients[-1], np.zeros(model.n_components)):
        fd = (model.theta(mu + h, alpha) - model.theta(mu - h, alpha)) / (2 * h)
        np.testing.assert_allclose(model.dtheta_dphase(mu, alpha), fd, atol=2e-5, rtol=1e-6)
    # one style per frame (T, m)
    per_frame = np.random.default_rng(2).normal(size=(mu.size, model.n_components))
    fd = (model.theta(mu + h, per_frame) - model.theta(mu - h, per_frame)) / (2 * h)
    np.testing.assert_allclose(model.dtheta_dphase(mu, per_frame), fd, atol=2e-5, rtol=1e-6)


def test_derivative_is_continuous_at_samples_and_wrap():
    model = multi()
    alpha = model.cycle_coefficients[10]
    knots = np.arange(model.samples + 1) / model.samples
    left = model.dtheta_dphase(knots - 1e-10, alpha)
    right = model.dtheta_dphase(knots + 1e-10, alpha)
    np.testing.assert_allclose(left, right, atol=1e-6)


def test_dtheta_dcoefficients_matches_central_differences():
    model = multi()
    mu = _phases()
    jac = model.dtheta_dcoefficients(mu)
    assert jac.shape == (mu.size, model.n_dofs, model.n_components)
    alpha = model.cycle_coefficients[5]
    h = 1e-4
    for i in range(model.n_components):
        e = np.zeros(model.n_components)
        e[i] = h
        fd = (model.theta(mu, alpha + e) - model.theta(mu, alpha - e)) / (2 * h)
        np.testing.assert_allclose(jac[:, :, i], fd, atol=1e-9)
    same = np.tile(alpha, (mu.size, 1))
    np.testing.assert_allclose(model.theta(mu, same), model.theta(mu, alpha), atol=1e-12)


def test_evaluation_is_fast_and_checks_shapes():
    model = multi()
    mu = np.linspace(0, 5, 2000)
    alpha = np.random.default_rng(3).normal(size=(2000, model.n_components))
    start = time.perf_counter()
    model.theta(mu, alpha)
    model.dtheta_dphase(mu, alpha)
    model.dtheta_dcoefficients(mu)
    assert time.perf_counter() - start < 0.5
    with pytest.raises(ValueError):
        model.theta(mu, np.zeros(model.n_components + 1))
    with pytest.raises(ValueError):
        model.project(np.zeros((10, model.n_dofs)))


def test_projection_inverts_reconstruction():
    model = multi()
    alpha = np.random.default_rng(4).normal(size=(7, model.n_components))
    np.testing.assert_allclose(model.project(model.reconstruct(alpha)), alpha, atol=1e-10)
    x = motion_vectors(cycles()[:3], model.dof_joints, model.dof_axes)
    np.testing.assert_allclose(model.project(x), model.cycle_coefficients[:3], atol=1e-10)


def test_joint_angles_fill_the_model_slots_only():
    model = multi()
    sk = generic_skeleton()
    theta = model.theta(np.array([0.1, 0.6]), model.cycle_coefficients[0])
    angles = model.joint_angles(theta, sk)
    assert angles.shape == (2, sk.n_joints, 3)
    knee = sk.index("LeftLeg")
    knee_x = theta[:, model.dof_names.index("LeftLeg.X")]
    np.testing.assert_allclose(angles[:, knee, sk.orders[knee].index("X")], knee_x)
    for name in ("Hips", "LHipJoint", "LeftHand", "LeftToeBase", "LThumb"):
        assert np.all(angles[:, sk.index(name)] == 0.0)
    np.testing.assert_allclose(np.abs(angles).sum(), np.abs(theta).sum())


def test_training_cycles_are_classified_by_activity():
    model = multi()
    found = model.classify(model.cycle_coefficients)
    assert np.mean(found == np.array(model.cycle_activity)) >= 0.95
    assert model.classify(model.cycle_coefficients[0]).shape == ()
    walk_only = build_motion_model([c for c in cycles() if c.activity == "walk"])
    assert set(walk_only.classify(walk_only.cycle_coefficients)) == {"walk"}


def test_save_load_round_trip(tmp_path):
    model = multi()
    path = tmp_path / "m.npz"
    save_motion_model(path, model)
    back = load_motion_model(str(path))
    assert back.dof_names == model.dof_names and back.activities == model.activities
    assert back.cycle_subject == model.cycle_subject and back.samples == model.samples
    np.testing.assert_array_equal(back.components, model.components)
    np.testing.assert_array_equal(back.cycle_coefficients, model.cycle_coefficients)
    assert list(tmp_path.iterdir()) == [path]  # no temporary file left


def test_wrong_version_and_non_models_raise_input_errors(tmp_path):
    old = tmp_path / "old.npz"
    save_motion_model(old, replace(multi(), format_version=FORMAT_VERSION + 1))
    with pytest.raises(InputError, match="old.npz.*version"):
        load_motion_model(old)
    junk = tmp_path / "junk.npz"
    junk.write_text("not a zip")
    with pytest.raises(InputError, match="junk.npz"):
        load_motion_model(junk)
    other = tmp_path / "other.npz"
    np.savez(other, a=np.zeros(3))
    with pytest.raises(InputError, match="other.npz.*not a Strider motion model"):
        load_motion_model(other)
    with pytest.raises(InputError, match="missing.npz"):
        load_motion_model(tmp_path / "missing.npz")


def test_shipped_models_load_and_are_small():
    # the walk and run models at the paper's σ = 0.9 (Eq. 5), the multi model at 0.965 (README "Motion models")
    expected = {"walk": (("walk",), 0.9), "run": (("run",), 0.9), "multi": (("walk", "run"), 0.965)}
    for name, (activities, sigma) in expected.items():
        model = load_motion_model(name)
        assert model.activities == activities
        assert shipped_model_path(name).stat().st_size < 2_000_000
        assert model.explained()[model.n_components - 1] >= model.sigma == sigma
        assert model.explained()[model.n_components - 2] < sigma  # the fewest components reaching σ
        assert model.samples == 64 and model.n_dofs == 48
    # the shipped multi model is what the README's rebuild command makes from the shipped clips; its leading
    # components are the σ = 0.9 model's (PCA is nested)
    shipped, rebuilt = load_motion_model("multi"), build_motion_model(cycles(), sigma=0.965)
    assert shipped.n_components == rebuilt.n_components == 12
    np.testing.assert_allclose(shipped.components, rebuilt.components, atol=1e-9)
    np.testing.assert_allclose(shipped.components[: multi().n_components], multi().components, atol=1e-9)


def test_leave_one_subject_out_beats_the_mean_motion():
    rows = leave_one_subject_out(cycles(), sigma=0.9)
    print("\n" + loso_table(rows, 0.9))
    per_subject = [r for r in rows if r.subject != "pooled"]
    assert {r.subject for r in per_subject} == {"02", "05", "07", "08", "09", "16"}
    for r in per_subject:
        assert r.own, (r.subject, r.activity)
        # each held-out subject: reconstruction below the error of Θ0 alone, own-activity and multi model
        assert pooled_rms_deg(r.own) < pooled_rms_deg(r.own, baseline=True), (r.subject, r.activity)
        assert pooled_rms_deg(r.multi) < pooled_rms_deg(r.multi, baseline=True), (r.subject, r.activity)
    pooled = next(r for r in rows if r.subject == "pooled" and r.activity == "all")
    assert pooled.ratio_own <= 0.8
    assert pooled.ratio_multi <= 0.8
    assert accuracy(pooled.multi) >= 0.9
    assert pooled.n_cycles == len(cycles())
