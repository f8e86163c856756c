"""Tests of `strider synth`: motion resampling and blending, the rig, the renderer's geometry, the truth files,
determinism and the output folder's atomicity."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from app.cli import main
from app.synth import SynthOptions, synthesize
from app.synth_motion import blend_weights, load_clip, place_motion, shape_path, synth_motion
from app.synth_scene import body_labels, camera_rays, digiclops_rig
from app.synth_texture import body_albedo, value_noise
from app.synth_truth import load_truth, read_joints_csv
from stereo.errors import InputError
from stereo.frames import open_input_folder, read_frame
from stereo.rig import read_rig_yaml, write_rig_yaml
from tracking.bvh import read_bvh
from tracking.model_files import MOCAP_DIR
from tracking.skeleton import forward_kinematics

WALK = MOCAP_DIR / "02" / "02_01.bvh"
RUN = MOCAP_DIR / "02" / "02_03.bvh"


# ----------------------------------------------------------------------------------------------- fixtures
@pytest.fixture(scope="module")
def full_walk(tmp_path_factory) -> Path:
    """Two full-size (640×480) frames of a walk, the truth checks' sequence."""
    out = tmp_path_factory.mktemp("synth") / "walk"
    synthesize(SynthOptions(clip=WALK, output=out, frames=2, start_s=1.0, quiet=True))
    return out


@pytest.fixture(scope="module")
def small_blend(tmp_path_factory) -> Path:
    """A small walk → run transition (160×120)."""
    out = tmp_path_factory.mktemp("synth") / "blend"
    synthesize(SynthOptions(clip=WALK, output=out, frames=8, start_s=0.5, blend=RUN, blend_at=2, blend_frames=3,
                            width=160, height=120, voxel_m=0.02, quiet=True))
    return out


# ----------------------------------------------------------------------------------------------- motion
def test_resampling_at_the_clip_rate_reproduces_its_frames():
    clip = load_clip(WALK)
    seq = synth_motion(clip, fps=clip.motion.fps, frames=30, start_s=0.0)
    np.testing.assert_allclose(seq.motion.root_positions, clip.motion.root_positions[:30], atol=1e-12)
    _, p_seq = forward_kinematics(clip.motion.skeleton, seq.motion.global_poses(), seq.motion.rotations)
    _, p_clip = forward_kinematics(clip.motion.skeleton, clip.motion.global_poses()[:30], clip.motion.rotations[:30])
    np.testing.assert_allclose(p_seq, p_clip, atol=1e-9)


def test_clip_skips_reference_and_zero_frames_and_finds_alternating_heel_strikes():
    raw = read_bvh(MOCAP_DIR / "07" / "07_12.bvh")
    clip = load_clip(MOCAP_DIR / "07" / "07_12.bvh")
    assert clip.skipped == 2 and clip.motion.n_frames == raw.n_frames - 2  # reference pose + one zero frame
    assert clip.events_s.size >= 4
    steps = np.diff(clip.events_phase)
    assert np.all(steps == 0.5)  # left and right strikes alternate
    assert 0.8 < 1 / clip.phase_rate(1.0) < 1.3  # a (brisk) walking cycle lasts about a second


def test_blend_is_phase_matched_and_labels_the_activity():
    walk, run = load_clip(WALK), load_clip(RUN)
    seq = synth_motion(walk, fps=14, frames=18, other=run, blend_at=8, blend_frames=4)
    w = seq.weights
    assert np.all(w[:8] == 0) and np.all(w[12:] == 1) and np.all(np.diff(w) >= 0)
    assert seq.activity[:9] == ("walk",) * 9 and seq.activity[-7:] == ("run",) * 7
    # at every blended frame both clips sit at the same point of their gait cycles
    for i in range(8, 12):
        pa = walk.phase(seq.clip_times_s[i, 0]) % 1.0
        pb = run.phase(seq.clip_times_s[i, 1]) % 1.0
        assert min(abs(pa - pb), 1 - abs(pa - pb)) < 1e-6
    speed = np.linalg.norm(np.diff(seq.motion.root_positions[:, :2], axis=0), axis=1) * 14
    assert speed[:6].mean() < 1.6 < 2.0 < speed[-6:].mean()  # walking, then running
    assert np.all(np.abs(np.diff(speed)) < 0.8)  # speed changes gradually (m/s per frame)


def test_blend_weights_rise_smoothly():
    w = blend_weights(10, 3, 4)
    assert np.all(w[:3] == 0) and np.all(w[7:] == 1)
    assert np.all(np.diff(w[2:8]) > 0)


def test_too_many_frames_or_bad_blend_are_input_errors():
    walk, run = load_clip(WALK), load_clip(RUN)
    with pytest.raises(InputError, match="--frames"):
        synth_motion(walk, fps=14, frames=500)
    with pytest.raises(InputError, match="--start"):
        synth_motion(walk, fps=14, start_s=99.0)
    with pytest.raises(InputError, match="--frames"):
        synth_motion(walk, fps=14, frames=60, other=run, blend_at=5, blend_frames=3)
    with pytest.raises(InputError, match="--blend-at"):
        synth_motion(walk, fps=14, frames=10, other=run, blend_at=9, blend_frames=4)


def test_placement_crosses_in_front_of_camera_0_at_the_distance():
    rig = digiclops_rig()
    seq = synth_motion(load_clip(WALK), fps=14, frames=20)
    for heading in (0.0, -30.0, 45.0):
        placed, placement = place_motion(seq.motion, rig.cameras[0], distance_m=4.0, heading_deg=heading)
        root = placed.root_positions
        mid = 0.5 * (root[0] + root[-1])
        np.testing.assert_allclose(mid[:2], [0.0, 4.0], atol=1e-9)  # camera 0 looks along +Y from x = 0
        travel = root[-1, :2] - root[0, :2]
        angle = np.degrees(np.arctan2(travel[1], travel[0]))
        assert abs(angle - heading) < 1e-6
        np.testing.assert_allclose(root[:, 2], seq.motion.root_positions[:, 2])  # heights kept
        # the body faces where it walks (CMU skeletons face −Y at rest)
        rot, _ = forward_kinematics(placed.skeleton, placed.global_poses(), placed.rotations)
        facing = (rot[:, 0] @ np.array([0.0, -1.0, 0.0]))[:, :2].mean(axis=0)
        assert np.dot(facing / np.linalg.norm(facing), travel / np.linalg.norm(travel)) > 0.9


def _turn_deg(a, b):
    """Signed angle (degrees, positive to the left) from 2-D direction a to b."""
    return np.degrees(np.arctan2(a[0] * b[1] - a[1] * b[0], a @ b))


def _facing(motion):
    """(T, 2) horizontal facing direction of the body (CMU skeletons face −Y at rest)."""
    rot, _ = forward_kinematics(motion.skeleton, motion.global_poses(), motion.rotations)
    return (rot[:, 0] @ np.array([0.0, -1.0, 0.0]))[:, :2]


def test_treadmill_keeps_the_body_in_place_and_a_turn_bends_the_track():
    seq = synth_motion(load_clip(WALK), fps=14, frames=28)
    straight = seq.motion
    assert np.ptp(straight.root_positions[:, 0]) > 1.5           # the clip walks about 2 m along +X
    mill = shape_path(straight, treadmill=True)
    assert np.ptp(mill.root_positions[:, :2], axis=0).max() < 0.12   # sway only
    np.testing.assert_allclose(mill.root_positions[:, 2], straight.root_positions[:, 2])
    np.testing.assert_allclose(mill.rotations, straight.rotations)
    arc = shape_path(straight, turn_deg=90.0)
    steps = np.diff(arc.root_positions[:, :2], axis=0)
    first, last = steps[:4].sum(axis=0), steps[-4:].sum(axis=0)
    turn = _turn_deg(first, last)
    assert 70 < turn < 100, turn                                   # the course turned left by about 90°
    np.testing.assert_allclose(np.linalg.norm(steps, axis=1),
                               np.linalg.norm(np.diff(straight.root_positions[:, :2], axis=0), axis=1), atol=1e-9)
    def body_turn(motion):
        return _turn_deg(_facing(motion)[0], _facing(motion)[-1])

    # the body turns with it (the pelvis's own swing of a few degrees cancels against the straight walk)
    assert body_turn(arc) - body_turn(straight) == pytest.approx(90.0, abs=1e-6)
    rig = digiclops_rig()
    placed, _ = place_motion(mill, rig.cameras[0], distance_m=4.0, heading_deg=30.0)
    facing = _facing(placed).mean(axis=0)
    assert np.degrees(np.arctan2(facing[1], facing[0])) == pytest.approx(30.0, abs=5)   # --heading: faces it


# ----------------------------------------------------------------------------------------------- rig, rays
def test_digiclops_rig_is_an_l_and_round_trips(tmp_path):
    rig = digiclops_rig(baseline_m=0.12, camera_height_m=1.4)
    c0, c1, c2 = (cam.center_world for cam in rig.cameras)
    r0 = rig.cameras[0].R
    np.testing.assert_allclose(r0 @ (c1 - c0), [0.12, 0.0, 0.0], atol=1e-12)  # beside, to the right
    np.testing.assert_allclose(r0 @ (c2 - c0), [0.0, -0.12, 0.0], atol=1e-12)  # above
    assert c0[2] == pytest.approx(1.4)
    assert r0[2, 2] < 0  # tilted slightly down
    fov = 2 * np.degrees(np.arctan(320 / rig.cameras[0].K[0, 0]))
    assert 55 < fov < 65
    write_rig_yaml(tmp_path / "rig.yaml", rig)
    back = read_rig_yaml(tmp_path / "rig.yaml")
    assert back.names == rig.names and back.fps == rig.fps
    for a, b in zip(rig.cameras, back.cameras, strict=True):
        assert (a.width, a.height) == (b.width, b.height)
        for field in ("K", "dist", "R", "t"):
            np.testing.assert_allclose(getattr(b, field), getattr(a, field), rtol=0, atol=1e-12)


def test_rays_go_through_their_distorted_pixels():
    cam = digiclops_rig(width=160, height=120).cameras[1]
    rays = camera_rays(cam)
    points = cam.center_world + 3.0 * rays.reshape(-1, 3).astype(np.float64)
    px = cam.project(points)
    u, v = np.meshgrid(np.arange(160), np.arange(120))
    np.testing.assert_allclose(px, np.stack([u.ravel(), v.ravel()], axis=1), atol=2e-3)
    np.testing.assert_allclose(cam.world_to_camera(points)[:, 2], 3.0, atol=1e-5)  # t is the depth


# ----------------------------------------------------------------------------------------------- textures
def test_value_noise_is_deterministic_and_bounded():
    rng = np.random.default_rng(0)
    pts = rng.uniform(-1, 1, (2000, 3))
    a = value_noise(pts, 0.05, 3)
    assert np.array_equal(a, value_noise(pts, 0.05, 3))
    assert 0 <= a.min() and a.max() <= 1 and a.std() > 0.1
    assert not np.array_equal(a, value_noise(pts, 0.05, 4))
    # the looked-up lattice (small boxes) and the hashed lattice (large boxes) agree
    far = np.concatenate([pts, [[500.0, 500.0, 500.0]]])
    np.testing.assert_allclose(value_noise(far, 0.05, 3)[:-1], a, atol=1e-15)


def test_body_texture_is_fixed_to_the_parts():
    rng = np.random.default_rng(1)
    local = rng.uniform(-0.1, 0.1, (500, 3))
    part = rng.integers(0, 3, 500)
    names = ("pelvis", "chest", "head")
    a = body_albedo(local, part, names, seed=5)
    np.testing.assert_array_equal(a[::2], body_albedo(local[::2], part[::2], names, seed=5))  # per vertex
    assert np.all((a >= 0) & (a <= 1))
    # contrast at the pixel scale: neighbours 1.5 cm apart differ clearly
    pts = np.stack([np.linspace(0, 0.3, 400), np.zeros(400), np.zeros(400)], axis=1)
    lum = body_albedo(pts, np.zeros(400, int), names, seed=5).mean(axis=1)
    assert np.std(lum) / np.mean(lum) > 0.25
    # --texture-contrast scales the pattern's swing about its middle shade, down to one plain colour
    faint = body_albedo(pts, np.zeros(400, int), names, seed=5, contrast=0.1).mean(axis=1)
    assert 0.05 < np.std(faint) / np.std(lum) < 0.15
    assert np.ptp(body_albedo(pts, np.zeros(400, int), names, seed=5, contrast=0.0), axis=0).max() < 1e-12


# ----------------------------------------------------------------------------------------------- full size
def test_full_size_folder_follows_the_contract(full_walk):
    folder = open_input_folder(full_walk)
    assert folder.n_frames == 2 and folder.rig.names == ("cam0", "cam1", "cam2")
    frame = read_frame(folder, 1)
    assert all(img.shape == (480, 640, 3) for img in frame.values())
    for name in folder.rig.names:
        assert (full_walk / "background" / f"{name}.png").is_file()
    names, joints = read_joints_csv(full_walk / "truth" / "joints.csv")
    motion = read_bvh(full_walk / "truth" / "poses.bvh")
    assert names == motion.skeleton.names and joints.shape == (2, 31, 3)
    _, fk = forward_kinematics(motion.skeleton, motion.global_poses(), motion.rotations)
    np.testing.assert_allclose(joints, fk, atol=1e-6)  # joints.csv is FK of poses.bvh
    meta = json.loads((full_walk / "truth" / "meta.json").read_text())
    assert meta["fps"] == 14 and meta["frames"] == 2 and meta["activity"] == ["walk", "walk"]
    assert meta["clip"]["path"].endswith("02_01.bvh") and meta["seed"] == 0
    exposure = frame["cam0"].mean()
    assert 30 < exposure < 110  # a dark image (§4.1)


def test_truth_joints_land_on_body_pixels(full_walk):
    truth = load_truth(full_walk)
    rig = read_rig_yaml(full_walk / "rig.yaml")
    cam = rig.cameras[0]
    _, joints = read_joints_csv(full_walk / "truth" / "joints.csv")
    image = cv2.imread(str(full_walk / "cam0" / "000001.jpg")).astype(float)
    background = cv2.imread(str(full_walk / "background" / "cam0.png")).astype(float)
    for f in range(2):
        labels = truth.labels(f, cam)
        px = np.rint(cam.project(joints[f])).astype(int)
        inside = (px[:, 0] >= 0) & (px[:, 0] < 640) & (px[:, 1] >= 0) & (px[:, 1] < 480)
        assert inside.all()
        on_body = labels.mask[px[:, 1], px[:, 0]]
        assert on_body.mean() >= 0.95
        assert len(np.unique(labels.part[labels.mask])) >= 12  # most parts are seen (an arm may be hidden)
    # the images show the body where the labels say: far from the background there, close to it elsewhere
    diff = np.abs(image - background).sum(axis=2)
    assert np.median(diff[labels.mask]) > 4 * np.median(diff[~labels.mask])


def test_body_pixel_depth_agrees_with_the_posed_skin(full_walk):
    truth = load_truth(full_walk)
    rig = read_rig_yaml(full_walk / "rig.yaml")
    for cam in rig.cameras:
        labels = body_labels(cam, truth.skin(1))
        rows, cols = np.nonzero(labels.mask)
        rays = camera_rays(cam)[rows, cols].astype(np.float64)
        points = cam.center_world + labels.depth_m[rows, cols, None].astype(np.float64) * rays
        # the point lies on the true skin (field level set of its part), and projects back onto its pixel
        part = labels.part[rows, cols].astype(int)
        f, grad = truth.model.field_and_gradient(truth.motion.global_poses()[1], truth.motion.rotations[1],
                                                 points, part)
        distance = np.abs(f - truth.model.level) / np.linalg.norm(grad, axis=1)
        assert np.median(distance) < 0.002 and np.percentile(distance, 95) < 0.006
        px = cam.project(points)
        np.testing.assert_allclose(px, np.stack([cols, rows], axis=1), atol=0.01)
        depth_m = cam.world_to_camera(points)[:, 2]
        assert 2.0 < np.median(depth_m) < 5.0


# ----------------------------------------------------------------------------------------------- determinism
def _files(folder: Path) -> dict[str, bytes]:
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def test_same_seed_same_bytes_other_seed_other_noise(tmp_path):
    small = dict(clip=WALK, frames=2, width=160, height=120, voxel_m=0.02, quiet=True)
    synthesize(SynthOptions(output=tmp_path / "a", seed=3, **small))
    synthesize(SynthOptions(output=tmp_path / "b", seed=3, **small))
    synthesize(SynthOptions(output=tmp_path / "c", seed=4, texture_seed=3, **small))
    a, b, c = _files(tmp_path / "a"), _files(tmp_path / "b"), _files(tmp_path / "c")
    assert a == b
    assert a["truth/joints.csv"] == c["truth/joints.csv"] and a["truth/poses.bvh"] == c["truth/poses.bvh"]
    assert a["cam0/000000.jpg"] != c["cam0/000000.jpg"]
    assert not list(tmp_path.glob(".*"))  # no temporary folders left behind


def test_transition_truth(small_blend):
    meta = json.loads((small_blend / "truth" / "meta.json").read_text())
    assert meta["blend"]["path"].endswith("02_03.bvh") and meta["blend"]["at_frame"] == 2
    assert meta["activity"][:3] == ["walk"] * 3 and meta["activity"][-3:] == ["run"] * 3
    assert meta["blend_weight"][0] == 0 and meta["blend_weight"][-1] == 1
    assert len(list((small_blend / "cam2").iterdir())) == 8


def test_shadows_darken_the_room_under_a_lamp_and_only_there(tmp_path):
    """With ``shadows`` and a lamp above the walk, the floor around the feet is darker than without; the rest of
    the room, the body and the background images are the same; the person's cloud (stereo) holds no patch of
    that floor."""
    small = dict(clip=WALK, frames=2, start_s=1.0, width=320, height=240, voxel_m=0.02, light_m=(0.0, 3.5, 3.0),
                 quiet=True)
    synthesize(SynthOptions(output=tmp_path / "lit", **small))
    synthesize(SynthOptions(output=tmp_path / "shadow", shadows=True, **small))
    assert json.loads((tmp_path / "shadow" / "truth" / "meta.json").read_text())["room"]["shadows"] is True
    for name in ("cam0.png", "cam1.png", "cam2.png"):
        assert (tmp_path / "lit" / "background" / name).read_bytes() == (tmp_path / "shadow" / "background" /
                                                                         name).read_bytes()
    lit = cv2.imread(str(tmp_path / "lit" / "cam0" / "000000.jpg")).astype(float).mean(axis=2)
    dark = cv2.imread(str(tmp_path / "shadow" / "cam0" / "000000.jpg")).astype(float).mean(axis=2)
    body = load_truth(tmp_path / "shadow").labels(0, read_rig_yaml(tmp_path / "shadow" / "rig.yaml").cameras[0]).mask
    darker = (dark < 0.7 * lit) & ~body
    assert darker.sum() > 300  # the shadow: hundreds of pixels at 320×240
    rows = np.nonzero(darker)[0]
    feet_row = np.nonzero(body)[0].max()
    assert np.median(np.abs(rows - feet_row)) < 0.1 * lit.shape[0]  # on the floor around the feet
    same = ~darker & ~body
    assert np.mean(np.abs(dark[same] - lit[same]) < 6) > 0.99  # elsewhere only JPEG and noise differ
    from app.pipeline import compute_clouds

    clouds, _, _ = compute_clouds(tmp_path / "shadow", quiet=True)
    assert all(np.mean(c[:, 2] < 0.02) < 0.03 for c in clouds)


def test_motion_blur_sweeps_the_body_over_the_open_shutter(tmp_path):
    """--motion-blur: the instants are centred on the frame's time and clamped to the sequence; a bone carried
    to the frame's own instant stays put; a blurred run covers more of the image than a sharp one, and its
    background is untouched."""
    from app.synth_blur import carried_skin, joint_frames, joint_frames_at, part_joints, shutter_instants
    from tracking.body import BodyModel
    from tracking.rotations import quaternion_to_matrix

    np.testing.assert_allclose(shutter_instants(5, 10, 0.5, 4), 5 + 0.5 * np.array([-0.375, -0.125, 0.125, 0.375]))
    assert shutter_instants(0, 10, 0.5, 4).min() == 0.0 and shutter_instants(9, 10, 0.5, 4).max() == 9.0
    motion = read_bvh(RUN)
    body = BodyModel(motion.skeleton)
    poses = motion.global_poses()[20:23]
    r, q, p = joint_frames(motion.skeleton, poses, motion.rotations[20:23])
    skin = body.skin_mesh(poses[1], motion.rotations[21], voxel_m=0.03)
    carriers = part_joints(motion.skeleton, body.part_names)
    np.testing.assert_allclose(quaternion_to_matrix(q), r, atol=1e-9)
    here = (r[1], p[1])
    same = carried_skin(skin, carriers, here, joint_frames_at(q, p, 1.0))
    np.testing.assert_allclose(same.vertices, skin.vertices, atol=1e-9)
    later = carried_skin(skin, carriers, here, joint_frames_at(q, p, 2.0))  # the next frame's bones
    np.testing.assert_allclose(np.linalg.norm(later.normals, axis=1), 1.0, atol=1e-9)
    moved = np.linalg.norm(later.vertices - skin.vertices, axis=1)
    assert 0.005 < np.median(moved) < 0.1  # a run between two 120 Hz mocap frames: about 2 cm
    small = dict(clip=RUN, frames=3, start_s=1.0, width=200, height=150, voxel_m=0.02, quiet=True)
    synthesize(SynthOptions(output=tmp_path / "sharp", **small))
    synthesize(SynthOptions(output=tmp_path / "blur", motion_blur=0.5, **small))
    assert json.loads((tmp_path / "blur" / "truth" / "meta.json").read_text())["motion_blur"] == 0.5
    bg = cv2.imread(str(tmp_path / "blur" / "background" / "cam0.png")).astype(float)
    sharp, blur = (cv2.imread(str(tmp_path / name / "cam0" / "000001.jpg")).astype(float) for name in ("sharp", "blur"))
    body = np.abs(sharp - bg).max(axis=2) > 25
    near = cv2.dilate(body.astype(np.uint8), np.ones((41, 41), np.uint8)).astype(bool)
    change = np.abs(blur - sharp).max(axis=2)
    assert np.mean(change[near] > 10) > 0.03  # the smear, around the body (about half the body's area)
    assert np.mean(change[~near] > 10) < 0.001  # the room as it was


def test_render_through_a_given_rig_and_body(tmp_path):
    rig = digiclops_rig(fps=10.0, width=120, height=90, baseline_m=0.2, camera_height_m=1.6)
    write_rig_yaml(tmp_path / "mine.yaml", rig)
    (tmp_path / "shape.json").write_text(json.dumps({"thigh_radius": 0.25, "chest_depth": 0.75}))
    out = tmp_path / "seq"
    synthesize(SynthOptions(clip=WALK, output=out, frames=2, rig_yaml=tmp_path / "mine.yaml", height_m=1.85,
                            body_shape=tmp_path / "shape.json", voxel_m=0.02, quiet=True))
    back = read_rig_yaml(out / "rig.yaml")
    assert back.fps == 10.0 and back.names == rig.names
    for a, b in zip(rig.cameras, back.cameras, strict=True):
        np.testing.assert_allclose(b.K, a.K)
        np.testing.assert_allclose(b.t, a.t)
    assert cv2.imread(str(out / "cam2" / "000001.jpg")).shape == (90, 120, 3)
    body = json.loads((out / "truth" / "body.json").read_text())
    assert body["height_m"] == pytest.approx(1.85, abs=0.02)
    assert body["shape"]["thigh_radius"] == 0.25 and body["shape"]["chest_depth"] == 0.75
    assert load_truth(out).model.shape.thigh_radius == 0.25
    (tmp_path / "bad.json").write_text(json.dumps({"thigh_girth": 1.0}))
    with pytest.raises(InputError, match="bad.json"):
        synthesize(SynthOptions(clip=WALK, output=tmp_path / "bad", frames=1, body_shape=tmp_path / "bad.json"))
    meta = json.loads((out / "truth" / "meta.json").read_text())
    assert meta["fps"] == 10.0 and meta["time_s"] == [0.0, 0.1]


# ----------------------------------------------------------------------------------------------- command line
def test_cli_refuses_an_existing_folder_and_bad_options(tmp_path, capsys):
    out = tmp_path / "seq"
    out.mkdir()
    assert main(["synth", str(WALK), "-o", str(out), "--frames", "1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "already exists" in err[0] and "--overwrite" in err[0]
    assert main(["synth", str(WALK), "-o", str(tmp_path / "x"), "--distance", "-1"]) == 2
    assert "--distance" in capsys.readouterr().err
    assert main(["synth", str(WALK), "-o", str(tmp_path / "x"), "--seed", "-1"]) == 2
    assert "--seed" in capsys.readouterr().err
    assert main(["synth", str(tmp_path / "none.bvh"), "-o", str(tmp_path / "y")]) == 2
    assert "no such BVH file" in capsys.readouterr().err
    assert main(["synth", str(WALK), "-o", str(tmp_path / "z"), "--blend-at", "3"]) == 2
    assert "--blend-at" in capsys.readouterr().err
    assert not (tmp_path / "x").exists() and not (tmp_path / "z").exists()


def test_cli_overwrites_and_an_interrupted_run_leaves_nothing(tmp_path, capsys, monkeypatch):
    out = tmp_path / "seq"
    args = ["synth", str(WALK), "-o", str(out), "--frames", "1", "--size", "96x72", "--voxel", "0.02", "--quiet"]
    assert main(args) == 0
    before = (out / "cam0" / "000000.jpg").read_bytes()
    import app.synth as synth

    def boom(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(synth, "render_frame", boom)
    assert main([*args, "--overwrite", "--seed", "9"]) == 130
    assert (out / "cam0" / "000000.jpg").read_bytes() == before  # the old folder is untouched
    assert sorted(p.name for p in tmp_path.iterdir()) == ["seq"]  # and no partial folder remains
    monkeypatch.undo()
    assert main([*args, "--overwrite", "--seed", "9"]) == 0
    assert (out / "cam0" / "000000.jpg").read_bytes() != before
