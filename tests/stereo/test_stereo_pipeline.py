"""The whole stereo stage on rendered scenes with known geometry: a plane at 3 m, a box before a wall."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import open3d as o3d
import pytest
from scipy.spatial import cKDTree
from stereo_scenes import box, plane, render, trinocular_rig

from stereo.cloud import read_cloud_ply, write_cloud_ply
from stereo.frames import open_input_folder
from stereo.pipeline import STAGES, StereoConfig, StereoProcessor, background_for_folder, iter_clouds
from stereo.rig import Rig, write_rig_yaml
from stereo.segment import CleanParams

DIST = (-0.05, 0.01, 0.0005, -0.0003, 0.0)
RAW = CleanParams(voxel_m=0.0, sor_neighbors=0, dbscan_eps_m=0.0, gate_m=100.0, floor_m=None)  # every point kept


def room():
    return [plane((0, 2.0, 1.5), (0, -1, 0), size=8), plane((0, 0, 0), (0, 0, 1), size=8)]


@pytest.fixture(scope="module")
def rig() -> Rig:
    return trinocular_rig(dist=DIST, jitter=0.005, seed=7)


@pytest.fixture(scope="module")
def box_scene(rig):
    bx = box((0.2, 0.0, 0.9), (0.4, 0.3, 1.2), yaw=0.5)
    images, ranges = render(rig, room() + [bx], noise_std=2.0, seed=0)
    background, _ = render(rig, room(), noise_std=2.0, seed=5)
    return bx, images, ranges, background


def distance_to(mesh: o3d.geometry.TriangleMesh, points: np.ndarray) -> np.ndarray:
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(mesh))
    return scene.compute_distance(o3d.core.Tensor(np.asarray(points, dtype=np.float32))).numpy()


def test_fronto_parallel_plane_at_3m(rig) -> None:
    images, _ = render(rig, [plane((0, 0, 1.0), (0, -1, 0))], noise_std=2.0, seed=1)
    with StereoProcessor(rig, StereoConfig(clean=RAW)) as proc:
        cloud = proc.process(images)
    err = np.abs(cloud.points[:, 1])  # the plane is y = 0, 3 m from the cameras
    assert len(cloud.points) > 0.85 * 640 * 480
    assert np.median(err) < 0.012 and np.percentile(err, 90) < 0.035
    assert abs(float(np.mean(cloud.points[:, 1]))) < 0.005  # no depth bias


def test_a_pair_turned_by_a_calibration_error_is_set_right_by_the_floor(rig, box_scene) -> None:
    """rig.yaml says camera 1 is turned 0.2° about its y axis from where it is (the images are the true rig's):
    the horizontal pair's disparities are off by f·tan(0.2°) ≈ 1.7 px. The offset read off the floor of the
    background matches it, the vertical pair's stays 0, and the box's cloud lies on its faces again."""
    from dataclasses import replace

    from stereo.floor_offset import floor_disparity_offset
    from stereo.pipeline import MIN_FLOOR_OFFSET_PX

    bx, images, _, background = box_scene
    with StereoProcessor(rig, StereoConfig(), background) as proc:
        assert proc.disparity_offsets == [0.0, 0.0]  # as calibrated: nothing to take out
        p0 = proc.pairs[0]
        grey = {name: proc._grey(name, background[name]) for name in ("cam0", "cam1")}
        own = floor_disparity_offset(p0, proc.params[0], proc.matchers[0], grey["cam0"], grey["cam1"])
        assert abs(own.constant) < 0.05 and abs(own.floor_z) < 0.005 and own.pixels > 10_000
    turn, _ = cv2.Rodrigues(np.radians([0.0, 0.2, 0.0]))
    c1 = rig.cameras[1]
    wrong = Rig((rig.cameras[0], replace(c1, R=turn @ c1.R, t=turn @ c1.t), rig.cameras[2]), rig.fps)
    with StereoProcessor(wrong, StereoConfig(), background) as proc:
        expected = proc.pairs[0].focal_px * np.tan(np.radians(0.2))
        assert abs(abs(proc.disparity_offsets[0]) - expected) < 0.15 and proc.disparity_offsets[1] == 0.0
        fixed = distance_to(bx, proc.process(images).points)
    with StereoProcessor(wrong, StereoConfig(floor_offset=False), background) as proc:
        left = distance_to(bx, proc.process(images).points)
    assert np.median(fixed) < 0.012 and (fixed < 0.03).mean() > 0.9
    assert np.median(left) > 2 * np.median(fixed)
    # a world whose floor is 3 cm below z = 0 is no turned camera: nothing taken out, the floor's height read
    higher = Rig(tuple(replace(c, t=c.t + c.R @ np.array([0.0, 0.0, 0.03])) for c in rig.cameras), rig.fps)
    with StereoProcessor(higher, StereoConfig(), background) as proc:
        assert proc.disparity_offsets == [0.0, 0.0]
        grey = {name: proc._grey(name, background[name]) for name in ("cam0", "cam1")}
        found = floor_disparity_offset(proc.pairs[0], proc.params[0], proc.matchers[0], grey["cam0"], grey["cam1"])
        assert -0.04 < found.floor_z < -0.015 and abs(found.fitted) < MIN_FLOOR_OFFSET_PX


def test_a_long_range_rig_searches_as_far_as_its_disparity_allows() -> None:
    """The search's far end: 8 m for a short baseline; where the widest pair sees 8 px for a long-range rig (a
    0.4 m baseline, f = 500 px: 25 m), so that a plane 10 m away is measured, and a given --max-depth holds."""
    short = trinocular_rig()
    with StereoProcessor(short, StereoConfig(clean=RAW)) as proc:
        assert proc.max_depth_m == 8.0  # f·B / 8 px = 6.25 m
    wide = trinocular_rig(baseline=0.4, centre=(0.0, -10.0, 1.2), target=(0.0, 0.0, 1.2))
    images, _ = render(wide, [plane((0, 0, 1.2), (0, -1, 0), size=12)], noise_std=2.0, seed=1)
    with StereoProcessor(wide, StereoConfig(clean=RAW)) as proc:
        assert proc.max_depth_m == pytest.approx(proc.pairs[0].focal_px * 0.4 / 8.0, rel=0.02)
        cloud = proc.process(images)
    err = np.abs(cloud.points[:, 1])  # the plane y = 0, 10 m from the cameras
    assert len(cloud.points) > 0.8 * 640 * 480 and np.median(err) < 0.05
    with StereoProcessor(wide, StereoConfig(clean=RAW, max_depth_m=8.0)) as proc:  # as before: 8 m whatever the rig
        short_search = proc.process(images).points
    assert np.median(np.abs(short_search[:, 1])) > 1.0  # the plane matched at wrong disparities, metres off


def test_box_cloud_lies_on_the_faces_and_covers_them(rig, box_scene) -> None:
    bx, images, ranges, background = box_scene
    with StereoProcessor(rig, StereoConfig(), background) as proc:
        cloud = proc.process(images, frame=4)
    assert cloud.frame == 4 and cloud.points.dtype == np.float32 and cloud.points.shape[1] == 3
    assert set(cloud.timings_ms) == set(STAGES) and all(v >= 0 for v in cloud.timings_ms.values())
    assert cloud.colors is not None and cloud.colors.shape == cloud.points.shape
    assert cloud.colors.min() >= 0 and cloud.colors.max() <= 1
    d = distance_to(bx, cloud.points)
    assert np.median(d) < 0.012 and (d < 0.03).mean() > 0.9
    # the box surface seen by camera 0, from the renderer's exact ranges
    cam = rig.cameras[0]
    v, u = np.nonzero(np.isfinite(ranges[cam.name]))
    px = np.stack([u, v], 1).astype(np.float64).reshape(-1, 1, 2)
    rays = cv2.undistortPoints(px, cam.K, cam.dist).reshape(-1, 2)
    dirs = np.concatenate([rays, np.ones((len(rays), 1))], 1)
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    surface = cam.center_world + (dirs @ cam.R) * ranges[cam.name][v, u][:, None]
    on_box = distance_to(bx, surface) < 1e-4
    visible = surface[on_box][::7]
    nearest = cKDTree(cloud.points).query(visible)[0]
    assert (nearest < 0.03).mean() > 0.85


def test_frame_without_person_gives_an_empty_cloud(rig, box_scene) -> None:
    *_, background = box_scene
    with StereoProcessor(rig, StereoConfig(), background) as proc:
        cloud = proc.process(background)
    assert cloud.points.shape == (0, 3)


def test_parallel_and_sequential_agree(rig, box_scene) -> None:
    _, images, _, background = box_scene
    with StereoProcessor(rig, StereoConfig(parallel=True), background) as a, \
            StereoProcessor(rig, StereoConfig(parallel=False), background) as b:
        np.testing.assert_array_equal(a.process(images).points, b.process(images).points)


def test_two_camera_rig(rig, box_scene) -> None:
    bx, images, _, background = box_scene
    rig2 = Rig(rig.cameras[:2], rig.fps)
    with StereoProcessor(rig2, StereoConfig(), background) as proc:
        cloud = proc.process({k: images[k] for k in rig2.names})
    assert cloud.timings_ms["sgbm_v"] == 0.0
    d = distance_to(bx, cloud.points)
    assert len(d) > 500 and np.median(d) < 0.02


def test_full_frame_and_roi_agree_on_the_person(rig, box_scene) -> None:
    bx, images, _, background = box_scene
    with StereoProcessor(rig, StereoConfig(use_roi=False), background) as full, \
            StereoProcessor(rig, StereoConfig(use_roi=True), background) as roi:
        a, b = full.process(images), roi.process(images)
    assert abs(len(a.points) - len(b.points)) < 0.05 * len(a.points)
    assert np.median(distance_to(bx, a.points)) < 0.012


def test_folder_with_learnt_background_and_ply_round_trip(tmp_path: Path) -> None:
    """No DIR/background: the median of the frames is the room, and the moving box is found in each frame."""
    small = trinocular_rig(f=250.0, size=(320, 240), dist=DIST)
    write_rig_yaml(tmp_path / "rig.yaml", small)
    boxes = [box((-0.9 + 0.45 * k, 0.0, 0.9), (0.4, 0.3, 1.2), yaw=0.3) for k in range(5)]
    for k, bx in enumerate(boxes):
        images, _ = render(small, room() + [bx], noise_std=1.0, seed=k)
        for name, img in images.items():
            (tmp_path / name).mkdir(exist_ok=True)
            cv2.imwrite(str(tmp_path / name / f"{k:06d}.png"), img)
    folder = open_input_folder(tmp_path)
    bg = background_for_folder(folder)
    assert list(bg) == ["cam0", "cam1", "cam2"] and all(b.shape == (240, 320, 3) for b in bg.values())  # the pairs' too
    clouds = list(iter_clouds(folder))
    assert [c.frame for c in clouds] == list(range(5))
    for cloud, bx in zip(clouds, boxes, strict=True):
        d = distance_to(bx, cloud.points)
        assert len(d) > 100 and np.median(d) < 0.03, cloud.frame
    write_cloud_ply(tmp_path / "c.ply", clouds[2])
    back = read_cloud_ply(tmp_path / "c.ply", frame=2)
    np.testing.assert_allclose(back.points, clouds[2].points, atol=1e-6)
    assert back.colors is not None and back.colors.shape == back.points.shape
    assert not list(tmp_path.glob(".*partial*"))


def test_partner_cameras_of_other_image_sizes_are_matched_at_camera_0s(rig) -> None:
    """A rig whose camera 1 has 1.5× camera 0's pixels and camera 2 0.75×: their images are resized to camera
    0's grid (K scaled alike, stereo.rig.resized_camera) and the box's cloud lies on its faces as with equal
    sizes."""
    from stereo.rig import resized_camera

    c0, c1, c2 = rig.cameras
    mixed = Rig((c0, resized_camera(c1, 960, 720), resized_camera(c2, 480, 360)), rig.fps)
    far = np.array([[0.3, 0.2, 1.1], [-0.4, 0.1, 0.7]])
    px = mixed.cameras[1].project(far)
    np.testing.assert_allclose(px, (c1.project(far) + 0.5) * 1.5 - 0.5, atol=1e-9)  # cv2.resize's pixel centres
    bx = box((0.2, 0.0, 0.9), (0.4, 0.3, 1.2), yaw=0.5)
    images, _ = render(mixed, room() + [bx], noise_std=2.0, seed=0)
    background, _ = render(mixed, room(), noise_std=2.0, seed=5)
    assert images["cam1"].shape == (720, 960, 3) and images["cam2"].shape == (360, 480, 3)
    with StereoProcessor(mixed, StereoConfig(), background) as proc:
        cloud = proc.process(images)
    d = distance_to(bx, cloud.points)
    assert len(d) > 500 and np.median(d) < 0.015 and (d < 0.03).mean() > 0.85


def test_a_person_partly_out_of_view_is_marked_at_border(rig, box_scene) -> None:
    # the robustness benchmark's walk into view: stereo now says which frames are cut by the image's edge
    # (the tracker fitted them at 61 mm against 17 mm in view, unflagged)
    _, images, _, background = box_scene
    half_width = 3.0 * 320 / 500  # camera 0's half field at the box's depth (f = 500 px, 640 wide)
    edge_box = box((-half_width, 0.0, 0.9), (0.4, 0.3, 1.2))
    edge_images, _ = render(rig, room() + [edge_box], noise_std=2.0, seed=0)
    with StereoProcessor(rig, StereoConfig(), background) as proc:
        inside, cut, empty = proc.process(images), proc.process(edge_images), proc.process(background)
    assert not inside.at_border and not empty.at_border
    assert cut.at_border and len(cut.points) > 0


def test_a_larger_rig_pairs_camera_0_with_its_nearest_cameras_facing_the_same_way() -> None:
    """Cameras 1–2 of a rig of three; of five, the two near camera 0 that look its way, not the first two
    (here one across the room facing back and one 2 m to the side)."""
    from dataclasses import replace

    from stereo.pipeline import stereo_partners
    from stereo.rig import look_at

    trio = trinocular_rig()
    assert [c.name for c in stereo_partners(trio)] == ["cam1", "cam2"]
    c0, c1, c2 = trio.cameras
    centre = np.array([0.0, 6.0, 1.2])  # across the room, looking back at camera 0
    r, _ = look_at(centre, np.array([0.0, 0.0, 1.0]))
    back = replace(c0, name="back", R=r, t=-r @ centre)
    side_centre = c0.center_world + np.array([2.0, 0.0, 0.0])
    side = replace(c0, name="side", t=-c0.R @ side_centre)
    five = Rig((c0, back, side, replace(c1, name="near1"), replace(c2, name="near2")), trio.fps)
    assert sorted(c.name for c in stereo_partners(five)) == ["near1", "near2"]
    with StereoProcessor(five, StereoConfig(clean=RAW)) as proc:
        assert {p.right for p in proc.pairs} == {"near1", "near2"}
