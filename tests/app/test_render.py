"""Off-screen rendering and video export (app.render, app.render_geometry, app.render_input, app.video).

The scene tests need an OpenGL context (EGL/Mesa, `make setup`); they skip, saying why, when none starts.
Poses come from a CMU walk (tracking/data/mocap/07/07_01.bvh), so no tracker is involved.
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from app.render import (
    RendererUnavailable,
    RenderStyle,
    SceneRenderer,
    VideoFrames,
    follow_targets,
    render_intrinsics,
    render_video,
    walking_direction,
)
from app.render_geometry import bones_of, ellipsoids, floor_grid
from app.render_input import poses_sequence, read_output_folder, resized_camera
from app.video import VideoWriter
from stereo.errors import InputError
from stereo.rig import Camera, Rig, look_at, write_rig_yaml
from tracking.bvh import Motion, read_bvh, write_bvh
from tracking.tracker import Track

CLIP = Path(__file__).resolve().parents[2] / "tracking" / "data" / "mocap" / "07" / "07_01.bvh"
# Joints inside the body (not the zero-length hip/shoulder/neck helpers, fingers or toe tips).
INNER_JOINTS = ("Hips", "LeftUpLeg", "LeftLeg", "RightUpLeg", "RightLeg", "Spine", "Spine1", "Neck1", "Head",
                "LeftArm", "LeftForeArm", "RightArm", "RightForeArm", "LeftFoot", "RightFoot")


@pytest.fixture(scope="module")
def clip() -> Motion:
    """Eight frames of a CMU walk at 30 fps (every 4th frame of the 120 fps clip)."""
    return read_bvh(CLIP).subset(np.arange(100, 132, 4))


@pytest.fixture(scope="module")
def renderer_works() -> None:
    try:
        SceneRenderer(32, 32, grid_x=(0, 1), grid_y=(0, 1)).close()
    except RendererUnavailable as e:
        pytest.skip(f"no off-screen OpenGL renderer can start here: {e}")


def front_camera0(motion: Motion, width: int = 320, height: int = 240, *, dist=(0.0,) * 5) -> Camera:
    """A camera 3.5 m in front of the walker's mid-clip position, with an off-centre principal point and
    non-square pixels (so the render-and-warp path of the legacy viewer is exercised)."""
    centre = motion.root_positions.mean(axis=0)
    R, t = look_at(centre + np.array([0.6, -3.5, 0.4]), centre)
    K = np.array([[1.1 * height, 0, 0.56 * width], [0, 1.05 * height, 0.45 * height], [0, 0, 1.0]])
    return Camera("cam0", width, height, K, np.asarray(dist, float), R, t)


def make_track(motion: Motion) -> Track:
    """A Track holding the clip's poses (the tracker's other outputs filled with plausible constants)."""
    n = motion.n_frames
    seq = poses_sequence(motion.skeleton, np.arange(n) / 30.0, motion.global_poses(), motion.rotations)
    return Track(skeleton=motion.skeleton, times_s=seq.times_s, global_poses=seq.global_poses,
                 phases=np.linspace(0.1, 0.9, n), coefficients=np.zeros((n, 3)), activity=("walk",) * n,
                 joint_angles=motion.rotations, joint_positions=seq.joints, residual_rms=np.full(n, 0.05),
                 points_used=np.full(n, 1500), points_attached=np.full(n, 1400), flags=((),) * n,
                 method="synthetic", iterations={}, timings_s={}, settings={})


# ----------------------------------------------------------------------------------- pure array functions
def test_ellipsoids_lie_on_their_surfaces_with_unit_outward_normals():
    rng = np.random.default_rng(0)
    centres = rng.normal(size=(4, 3))
    q, _ = np.linalg.qr(rng.normal(size=(4, 3, 3)))
    rot = q * np.sign(np.linalg.det(q))[:, None, None]
    radii = rng.uniform(0.05, 0.3, size=(4, 3))
    mesh = ellipsoids(centres, rot, radii, np.ones((4, 3)))
    nv = len(mesh.vertices) // 4
    local = np.einsum("bji,bvj->bvi", rot, mesh.vertices.reshape(4, nv, 3) - centres[:, None]) / radii[:, None]
    np.testing.assert_allclose(np.linalg.norm(local, axis=2), 1.0, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(mesh.normals, axis=1), 1.0, atol=1e-12)
    assert np.all(np.sum(mesh.normals.reshape(4, nv, 3) * (mesh.vertices.reshape(4, nv, 3) - centres[:, None]),
                         axis=2) > 0)
    assert mesh.triangles.max() == len(mesh.vertices) - 1


def test_floor_grid_spans_the_ranges_at_ground_level():
    pts, lines = floor_grid((-1.2, 0.9), (0.0, 2.0), 0.5)
    assert np.all(pts[:, 2] == 0)
    assert pts[:, 0].min() == -1.5 and pts[:, 0].max() == 1.0 and pts[:, 1].max() == 2.0
    assert lines.shape == (6 + 5, 2)


def test_bones_skip_zero_length_helpers(clip):
    bones = bones_of(clip.skeleton.parents, clip.skeleton.offsets)
    names = clip.skeleton.names
    assert ("LeftUpLeg", "LeftLeg") in {(names[a], names[b]) for a, b in bones}
    assert "LHipJoint" not in {names[b] for _, b in bones}


def test_render_intrinsics_map_the_centred_render_onto_the_camera():
    cam = Camera("c", 320, 240, np.array([[300.0, 0, 170], [0, 280, 110], [0, 0, 1]]), np.zeros(5),
                 np.eye(3), np.zeros(3))
    f, affine = render_intrinsics(cam)
    rng = np.random.default_rng(1)
    pts = np.column_stack([rng.uniform(-0.4, 0.4, (20, 2)), rng.uniform(1, 3, 20)])
    centred = Camera("r", 320, 240, np.array([[f, 0, 159.5], [0, f, 119.5], [0, 0, 1]]), np.zeros(5),
                     np.eye(3), np.zeros(3))
    mapped = centred.project(pts) @ affine[:, :2].T + affine[:, 2]
    np.testing.assert_allclose(mapped, cam.project(pts), atol=1e-9)
    corners = (np.array([[-0.5, -0.5], [319.5, 239.5]]) - affine[:, 2]) / np.diag(affine[:, :2])
    assert corners.min() >= -0.5 - 1e-9 and corners[:, 0].max() <= 319.5 + 1e-9  # nothing cropped
    f_centred, identity = render_intrinsics(centred)
    assert f_centred == pytest.approx(f)
    np.testing.assert_allclose(identity, [[1, 0, 0], [0, 1, 0]], atol=1e-12)


def test_resized_camera_scales_projections():
    cam = Camera("c", 640, 480, np.array([[500.0, 0, 330], [0, 505, 250], [0, 0, 1]]), np.zeros(5), np.eye(3),
                 np.zeros(3))
    small = resized_camera(cam, 320, 240)
    p = np.array([[0.2, -0.1, 2.0]])
    np.testing.assert_allclose((small.project(p) + 0.5) * 2 - 0.5, cam.project(p), atol=1e-9)


def test_views_follow_the_walk(clip):
    g = clip.global_poses()
    d = walking_direction(g)
    travel = g[-1, :2] - g[0, :2]
    assert np.dot(d, travel / np.linalg.norm(travel)) > 0.999
    targets = follow_targets(g[:, :3], fps=30.0, window_s=0.0)
    np.testing.assert_allclose(targets[:, :2], g[:, :2])
    assert np.ptp(targets[:, 2]) == 0


# ----------------------------------------------------------------------------------------------- rendering
def test_rendered_frame_has_body_pixels_where_the_joints_project(clip, renderer_works):
    cam = front_camera0(clip)
    seq = poses_sequence(clip.skeleton, np.arange(clip.n_frames) / 30.0, clip.global_poses(), clip.rotations,
                         camera0=cam)
    names = clip.skeleton.names
    inner = [names.index(n) for n in INNER_JOINTS]
    background = np.array([64, 64, 64])
    skin_only = RenderStyle(show_cloud=False, show_skeleton=False, show_grid=False)
    with VideoFrames(seq, "cam0", (320, 240), skin_only) as frames:
        for t in (0, clip.n_frames - 1):
            image = frames.render(t).astype(int)
            assert image.shape == (240, 320, 3)
            uv = np.round(cam.project(seq.joints[t, inner], distort=False)).astype(int)
            assert np.all((uv >= 0) & (uv < [320, 240]))
            px = image[uv[:, 1], uv[:, 0]]
            warm = px[:, 0] - px[:, 2] > 25  # skin is warm (R ≫ B); the grey backdrop has R = B
            assert warm.all(), [n for n, ok in zip(INNER_JOINTS, warm, strict=True) if not ok]
            far = np.abs(image - background).sum(axis=2) > 30
            assert 0.01 < far.mean() < 0.4  # the body covers part of the image, not all of it
    with VideoFrames(seq, "cam0", (320, 240)) as frames:
        image = frames.render(0).astype(int)
        uv = np.round(cam.project(seq.joints[0, inner], distort=False)).astype(int)
        assert np.all(np.abs(image[uv[:, 1], uv[:, 0]] - background).sum(axis=1) > 60)


def test_cam0_view_undistorts_and_blends_over_the_image(clip, renderer_works, tmp_path):
    cam = front_camera0(clip, 320, 240, dist=[-0.25, 0.05, 0, 0, 0])
    ray_cam = np.linalg.solve(cam.K, [40.0, 200.0, 1.0])  # a point near the bottom-left corner, 3.5 m away
    marker_world = cam.R.T @ (3.5 * ray_cam - cam.t)
    distorted, ideal = cam.project(marker_world[None])[0], cam.project(marker_world[None], distort=False)[0]
    assert np.linalg.norm(distorted - ideal) > 6  # the lens moves it visibly
    image = np.zeros((240, 320, 3), np.uint8)
    image[:] = (200, 40, 10)  # BGR: blue
    cv2.circle(image, tuple(int(v) for v in np.round(distorted)), 3, (255, 255, 255), -1)
    cv2.imwrite(str(tmp_path / "000.png"), image)
    seq = poses_sequence(clip.skeleton, np.arange(1) / 30.0, clip.global_poses()[:1], clip.rotations[:1],
                         camera0=cam, images0=(tmp_path / "000.png",))
    with VideoFrames(seq, "cam0", (320, 240), RenderStyle(show_grid=False, show_skeleton=False)) as frames:
        out = frames.render(0).astype(int)
    hips = np.round(cam.project(seq.joints[0, :1], distort=False)).astype(int)[0]
    assert out[hips[1], hips[0], 0] > 100  # the body (warm, blended) over the blue image (R = 10)
    u, v = np.round(ideal).astype(int)
    assert out[v, u].min() > 200  # the white marker, where the undistorted camera sees it
    assert out[120, 20, 2] > 150 and out[120, 20, 0] < 30  # the image itself, in RGB order


def test_grid_view_has_three_views_and_a_caption_panel(clip, renderer_works):
    seq = poses_sequence(clip.skeleton, np.arange(clip.n_frames) / 30.0, clip.global_poses(), clip.rotations,
                         camera0=front_camera0(clip), clouds=tuple(np.zeros((0, 3)) for _ in range(clip.n_frames)))
    with VideoFrames(seq, "grid", (320, 240), RenderStyle(skin_refresh_frames=3)) as frames:
        image = frames.render(1)
    assert image.shape == (240, 320, 3)
    cells = [image[:120, :160], image[:120, 160:], image[120:, :160], image[120:, 160:]]
    assert all(np.ptp(c.reshape(-1, 3), axis=0).max() > 50 for c in cells)


def test_view_and_input_errors_are_input_errors(clip, tmp_path):
    seq = poses_sequence(clip.skeleton, np.arange(clip.n_frames) / 30.0, clip.global_poses(), clip.rotations)
    with pytest.raises(InputError, match="--view"):
        VideoFrames(seq, "front")
    with pytest.raises(InputError, match="cam0"):
        VideoFrames(seq, "cam0")
    with pytest.raises(InputError, match="poses.bvh"):
        read_output_folder(tmp_path)
    with pytest.raises(InputError, match="even"):
        VideoWriter(tmp_path / "v.mp4", fps=30, size=(321, 240))
    with pytest.raises(InputError, match="fps"):
        VideoWriter(tmp_path / "v.mp4", fps=0, size=(320, 240))


# ------------------------------------------------------------------------------------------------- video
def read_video(path: Path) -> tuple[list[np.ndarray], dict]:
    import imageio.v2 as imageio

    with imageio.get_reader(path, "ffmpeg") as reader:
        return [np.asarray(f) for f in reader], reader.get_meta_data()


def test_video_writer_round_trip(tmp_path):
    path = tmp_path / "v.mp4"
    with VideoWriter(path, fps=25, size=(96, 64), png_dir=tmp_path / "png") as video:
        for k in range(7):
            video.write(np.full((64, 96, 3), 30 * k, np.uint8))
    frames, meta = read_video(path)
    assert len(frames) == 7 and frames[0].shape == (64, 96, 3)
    assert meta["codec"] == "h264" and meta["pix_fmt"].startswith("yuv420p")
    assert abs(int(frames[3].mean()) - 90) < 4
    assert len(list((tmp_path / "png").glob("frame_*.png"))) == 7
    assert [p.name for p in tmp_path.iterdir() if p.suffix == ".mp4"] == ["v.mp4"]  # no temporary left


def test_video_writer_leaves_nothing_when_interrupted(tmp_path):
    with pytest.raises(KeyboardInterrupt), VideoWriter(tmp_path / "v.mp4", fps=25, size=(32, 32)) as video:
        video.write(np.zeros((32, 32, 3), np.uint8))
        raise KeyboardInterrupt
    assert list(tmp_path.iterdir()) == []


def test_render_video_from_an_output_folder(clip, renderer_works, tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    write_bvh(out / "poses.bvh", clip)
    inp = tmp_path / "input"
    inp.mkdir()
    cam = front_camera0(clip)
    other = Camera("cam1", cam.width, cam.height, cam.K, cam.dist, cam.R, cam.t + [0.3, 0, 0])
    write_rig_yaml(inp / "rig.yaml", Rig((cam, other), fps=30.0))
    for name in ("cam0", "cam1"):
        (inp / name).mkdir()
        for k in range(clip.n_frames):
            cv2.imwrite(str(inp / name / f"{k:04d}.png"), np.full((240, 320, 3), 90, np.uint8))
    (out / "track.json").write_text(json.dumps({"fps": 30.0, "input": str(inp)}))
    n = render_video(out, out / "video.mp4", view="grid", quiet=True, size=(320, 240), png_dir=tmp_path / "png")
    frames, meta = read_video(out / "video.mp4")
    assert n == clip.n_frames == len(frames)
    assert frames[0].shape == (240, 320, 3) and meta["fps"] == pytest.approx(30.0)
    assert len(list((tmp_path / "png").glob("*.png"))) == n


def test_render_video_from_a_track_and_the_cli(clip, renderer_works, tmp_path):
    from app.cli import main

    track = make_track(clip)
    clouds = [np.random.default_rng(k).normal([0.5, 0.7, 1.0], 0.2, (500, 3)) for k in range(clip.n_frames)]
    n = render_video(tmp_path, tmp_path / "a.mp4", view="side", quiet=True, track=track, clouds=clouds,
                     size=(160, 120))
    frames, _ = read_video(tmp_path / "a.mp4")
    assert n == len(frames) == clip.n_frames and frames[0].shape == (120, 160, 3)
    write_bvh(tmp_path / "poses.bvh", clip)
    assert main(["render", str(tmp_path), "-o", str(tmp_path / "b.mp4"), "--view", "top", "--size", "160x120",
                 "--fps", "10", "--quiet"]) == 0
    frames, meta = read_video(tmp_path / "b.mp4")
    assert len(frames) == clip.n_frames and meta["fps"] == pytest.approx(10.0)
    assert main(["render", str(tmp_path), "--view", "cam0", "--quiet"]) == 2  # no input folder: one-line error


def test_no_opengl_context_is_a_clear_error(monkeypatch):
    import open3d as o3d

    class NoWindow:
        def create_window(self, **_):
            return False

        def destroy_window(self):
            pass

    monkeypatch.setattr(o3d.visualization, "Visualizer", NoWindow)
    with pytest.raises(RendererUnavailable, match="libegl1"):
        SceneRenderer(32, 32, grid_x=(0, 1), grid_y=(0, 1))
    assert issubclass(RendererUnavailable, InputError)  # the CLI prints it as one line, exit 2
