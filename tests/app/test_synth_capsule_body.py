"""Tests of the capsule body (`strider synth --body-model capsules`): a closed skin around the skeleton that
is not the tracker's soft body, part labels, floor contact, determinism and the option's wiring."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from app.synth import SynthOptions, synthesize
from app.synth_capsule_body import CapsuleBody, round_cone_distance, smooth_min, solid_distance
from app.synth_truth import load_truth
from stereo.errors import InputError
from tracking.body import BodyModel, BodyShape
from tracking.body_shape import PART_NAMES
from tracking.bvh import read_bvh
from tracking.model_files import MOCAP_DIR
from tracking.skeleton import forward_kinematics

WALK = MOCAP_DIR / "08" / "08_02.bvh"
LIMB_BONES = [(f"{s}{a}", f"{s}{b}") for s in ("Left", "Right")
              for a, b in (("UpLeg", "Leg"), ("Leg", "Foot"), ("Arm", "ForeArm"), ("ForeArm", "Hand"))]
TRUNK_BONES = [("Hips", "Spine"), ("Spine", "Spine1"), ("Spine1", "Neck1"), ("Neck1", "Head"),
               ("LeftFoot", "LeftToeBase"), ("RightFoot", "RightToeBase")]


@pytest.fixture(scope="module")
def walk():
    return read_bvh(WALK)


@pytest.fixture(scope="module")
def rest_skins(walk):
    sk = walk.skeleton
    g, a = np.zeros(6), np.zeros((sk.n_joints, 3))
    return CapsuleBody(sk).skin_mesh(g, a, voxel_m=0.01), BodyModel(sk, BodyShape.default()).skin_mesh(g, a)


def test_distances_against_analytic_shapes():
    p = np.array([[0.0, 0.0, 0.0], [0.0, 0.3, 0.5], [0.0, 0.0, 1.5], [0.0, 0.0, -0.4]])
    a, b = np.array([[0.0, 0.0, 0.0]]), np.array([[0.0, 0.0, 1.0]])
    d = round_cone_distance(p, a, b, np.array([0.2]), np.array([0.2]))[:, 0]   # a plain capsule
    np.testing.assert_allclose(d, [-0.2, 0.1, 0.3, 0.2], atol=1e-12)
    cone = round_cone_distance(np.array([[0.0, 0.0, -0.5], [0.0, 0.0, 1.5]]), a, b, np.array([0.3]),
                               np.array([0.1]))[:, 0]
    np.testing.assert_allclose(cone, [0.2, 0.4], atol=1e-12)   # beyond the ends: the end spheres
    box = solid_distance(np.array([[0.5, 0.0, 0.0], [0.0, 0.0, 0.0], [0.4, 0.4, 0.0]]), np.zeros((1, 3)),
                         np.eye(3)[None], np.array([[0.3, 0.3, 0.3]]), np.array([0.1]), np.array([True]))[:, 0]
    np.testing.assert_allclose(box, [0.2, -0.3, np.hypot(0.2, 0.2) - 0.1], atol=1e-12)
    ell = solid_distance(np.array([[0.0, 0.0, 0.3]]), np.zeros((1, 3)), np.eye(3)[None],
                         np.array([[0.1, 0.2, 0.25]]), np.array([0.0]), np.array([False]))[:, 0]
    np.testing.assert_allclose(ell, [0.05], atol=1e-12)
    np.testing.assert_allclose(smooth_min(np.array([0.0, 0.0]), np.array([0.0, 1.0]), 0.02), [-0.005, 0.0])


def test_skin_is_closed_and_encloses_every_bone(walk, rest_skins):
    skin, _ = rest_skins
    mesh = skin.to_open3d()
    # closed: every edge in exactly two triangles, one piece (marching cubes leaves a few slivers that Open3D's
    # is_watertight counts as self-intersections, so that check is not used)
    assert mesh.is_edge_manifold(allow_boundary_edges=False) and mesh.is_vertex_manifold()
    counts = np.asarray(mesh.cluster_connected_triangles()[1])
    assert counts.max() >= 0.999 * counts.sum()
    body = CapsuleBody(walk.skeleton)
    f = 40
    g, a = walk.global_poses()[f], walk.rotations[f]
    _, pos = forward_kinematics(walk.skeleton, g, a)
    ix = walk.skeleton.index
    mids = np.array([0.5 * (pos[ix(u)] + pos[ix(v)]) for u, v in LIMB_BONES + TRUNK_BONES])
    assert np.all(body.signed_distance(g, a, mids) < -0.015)
    # and the posed mesh agrees: a ray from each midpoint crosses the skin an odd number of times
    import open3d as o3d

    posed = body.skin_mesh(g, a, voxel_m=0.01)
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(posed.to_open3d()))
    occupancy = scene.compute_occupancy(o3d.core.Tensor(mids.astype(np.float32))).numpy()
    assert np.all(occupancy == 1)
    # outward unit normals along the distance's gradient, triangles counter-clockwise seen from outside
    h = 1e-4
    v = posed.vertices
    grad = np.stack([body.signed_distance(g, a, v + h * e) - body.signed_distance(g, a, v - h * e)
                     for e in np.eye(3)], axis=1)
    cos = np.einsum("vk,vk->v", grad / np.linalg.norm(grad, axis=1, keepdims=True), posed.normals)
    assert np.median(cos) > 0.99 and np.percentile(cos, 1) > 0.8
    tri = posed.vertices[posed.triangles]
    face_n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    assert np.mean(np.einsum("tk,tk->t", face_n, posed.normals[posed.triangles].sum(axis=1)) > 0) > 0.99


def test_surface_is_not_the_soft_body(rest_skins):
    import open3d as o3d

    skin, soft = rest_skins
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(soft.to_open3d()))
    gap = scene.compute_distance(o3d.core.Tensor(skin.vertices.astype(np.float32))).numpy()
    assert gap.mean() >= 0.005, gap.mean()
    assert abs(np.ptp(skin.vertices[:, 2]) - np.ptp(soft.vertices[:, 2])) < 0.15  # still the same person's size


def test_part_labels_cover_every_part_and_lie_near_their_bones(walk, rest_skins):
    skin, _ = rest_skins
    counts = np.bincount(skin.vertex_part, minlength=len(PART_NAMES))
    assert len(counts) == len(PART_NAMES) and np.all(counts > 50), dict(zip(PART_NAMES, counts, strict=True))
    body = CapsuleBody(walk.skeleton)
    local_r = np.linalg.norm(skin.vertex_local, axis=1)
    assert np.all(local_r < 0.45)  # vertex_local is in the part's own bone frame (textures ride on it)
    left, right = PART_NAMES.index("left_thigh"), PART_NAMES.index("right_thigh")
    x = skin.vertices[:, 0]
    assert np.median(x[skin.vertex_part == left]) > 0 > np.median(x[skin.vertex_part == right])
    assert body.part_names == PART_NAMES


def test_soles_are_the_lowest_points_of_the_feet(walk):
    body = CapsuleBody(walk.skeleton)
    frames = [0, 30, 60]
    soles = body.sole_heights(walk.global_poses()[frames], walk.rotations[frames])
    for f, sole in zip(frames, soles, strict=True):
        skin = body.skin_mesh(walk.global_poses()[f], walk.rotations[f], voxel_m=0.008)
        feet = np.isin(skin.vertex_part, [PART_NAMES.index("left_foot"), PART_NAMES.index("right_foot")])
        assert abs(skin.vertices[feet, 2].min() - sole) < 0.004
        assert skin.vertices[:, 2].min() >= sole - 0.004


@pytest.fixture(scope="module")
def tiny(tmp_path_factory) -> tuple[Path, Path]:
    root = tmp_path_factory.mktemp("capsules")
    opts = dict(clip=WALK, frames=2, start_s=0.6, width=160, height=120, voxel_m=0.02, body_model="capsules",
                quiet=True)
    synthesize(SynthOptions(output=root / "a", **opts))
    synthesize(SynthOptions(output=root / "b", **opts))
    return root / "a", root / "b"


def test_same_options_same_bytes_and_truth_names_the_body(tiny):
    a, b = tiny
    files = sorted(p.relative_to(a) for p in a.rglob("*") if p.is_file())
    assert len(files) >= 10
    for rel in files:
        assert (a / rel).read_bytes() == (b / rel).read_bytes(), rel
    body = json.loads((a / "truth" / "body.json").read_text())
    assert body["body_model"] == "capsules" and "shape" not in body
    assert json.loads((a / "truth" / "meta.json").read_text())["body_model"] == "capsules"


def test_truth_rebuilds_the_capsule_skin(tiny):
    """load_truth (stereo evaluation, contact sheets) gives the skin that was rendered, not the soft body's."""
    truth = load_truth(tiny[0])
    motion = truth.motion
    expected = CapsuleBody(motion.skeleton).skin_mesh(motion.global_poses()[1], motion.rotations[1], voxel_m=0.02)
    skin = truth.skin(1)
    np.testing.assert_allclose(skin.vertices, expected.vertices)


def test_stance_frame_touches_the_floor(tmp_path):
    out = tmp_path / "walk"
    synthesize(SynthOptions(clip=WALK, output=out, frames=12, start_s=0.5, width=64, height=48, voxel_m=0.05,
                            body_model="capsules", quiet=True))
    motion = read_bvh(out / "truth" / "poses.bvh")
    body = CapsuleBody(motion.skeleton)
    soles = body.sole_heights(motion.global_poses(), motion.rotations)
    f = int(np.argmin(soles))  # a stance frame
    skin = body.skin_mesh(motion.global_poses()[f], motion.rotations[f], voxel_m=0.006)
    assert abs(skin.vertices[:, 2].min()) < 0.005
    assert np.all(soles > -0.01)  # never sinks into the floor by more than the stance spread


def test_body_shape_is_refused_with_capsules(tmp_path):
    shape = tmp_path / "shape.json"
    shape.write_text("{}")
    with pytest.raises(InputError, match="--body-shape"):
        synthesize(SynthOptions(clip=WALK, output=tmp_path / "x", body_shape=shape, body_model="capsules"))
    with pytest.raises(InputError, match="--body-model"):
        synthesize(SynthOptions(clip=WALK, output=tmp_path / "x", body_model="blobs"))
    assert not (tmp_path / "x").exists()
