"""The deterministic tracker on clouds sampled from a posed body (no stereo): accuracy against truth.

The truth is a CMU clip resampled to 14 Hz (paper §4.1's frame rate) and dressed in the soft-object body
with the subject's own skeleton; the tracker starts from the generic skeleton and knows nothing else.
Points are sampled on the half of the skin that faces a sensor, with 1 cm noise, like a stereo cloud.
"""

import body_clouds
import numpy as np
import pytest

from tracking.metrics import evaluate
from tracking.motion_model import load_motion_model
from tracking.tracker import TrackerOptions, track_sequence

VIEWPOINT = np.array([2.0, -3.5, 1.3])


@pytest.fixture(scope="module")
def walk():
    return body_clouds.sampled_walk(16, VIEWPOINT, n=2500)


def test_tracks_a_walk_within_tolerance(walk):
    clouds, truth, names, phase = walk
    track = track_sequence(clouds, 14.0, load_motion_model("multi"),
                           TrackerOptions(style="variable", viewpoint=tuple(VIEWPOINT)))
    ev = evaluate(track.joint_positions, track.skeleton.names, truth, names)
    assert ev.mpjpe_lower < 0.025, ev.summary_line()   # 13.0 mm, 4.1° when written (session 2)
    assert ev.swaps == 0
    assert np.rad2deg(ev.knee_rmse) < 6.0, ev.summary_line()
    # the phase is recovered modulo whole cycles: 0.04 cycles on average, never half a cycle off (a swap)
    d = np.angle(np.exp(2j * np.pi * (np.mod(track.phases, 1) - phase))) / (2 * np.pi)
    assert np.mean(np.abs(d)) < 0.04 and np.max(np.abs(d)) < 0.2, np.round(d, 2)
    assert all(a == "walk" for a in track.activity)
    assert max(track.iterations.values()) <= 15
    assert track.settings["initialisation"]["heading_from"] == "the direction of travel"
    # these clouds' noise does not depend on the skin's obliquity: the range bias found is a few mm at most
    bias = track.settings["range_bias_found"]
    assert bias is not None and max(abs(v) for v in bias["offset_mm"]) < 5.0, bias


def test_walking_in_place_heading_searched():
    # a treadmill: the track's direction says nothing, so the heading comes from the body's fit; the
    # person faces 2.2 rad (126°) from the tracker's zero heading, between the search's 30° samples
    yaw = 2.2 - np.pi / 2   # the clip walks along +X, i.e. heading π/2
    clouds, truth, names, phase = body_clouds.sampled_walk(12, VIEWPOINT, n=2500, treadmill=True, yaw=yaw)
    hips = truth[:, list(names).index("Hips"), :2]
    assert np.ptp(hips, axis=0).max() < 0.15   # in place
    track = track_sequence(clouds, 14.0, load_motion_model("multi"), TrackerOptions(viewpoint=tuple(VIEWPOINT)))
    assert track.settings["initialisation"]["heading_from"] == "searched: the person stays in place"
    heading_error = np.angle(np.exp(1j * (track.global_poses[:, 5] - 2.2)))
    assert np.max(np.abs(heading_error)) < np.radians(15), np.degrees(heading_error)
    ev = evaluate(track.joint_positions, track.skeleton.names, truth, names)
    assert ev.mpjpe_lower < 0.03 and ev.swaps == 0, ev.summary_line()
    assert all(a == "walk" for a in track.activity)


@pytest.mark.parametrize("first, second", [("09/09_02.bvh", "08/08_05.bvh"), ("08/08_05.bvh", "09/09_02.bvh")])
def test_transitions_switch_activity_where_the_truth_does(first, second):
    # run → walk and walk → run with the multi model: the activity read from α changes once, within ±2
    # frames of the truth's (the blend's midpoint)
    clouds, truth, names, activity = body_clouds.sampled_transition(first, second, 18, 7, VIEWPOINT, n=1500)
    track = track_sequence(clouds, 14.0, load_motion_model("multi"), TrackerOptions(viewpoint=tuple(VIEWPOINT)))
    switches = [t for t in range(1, len(activity)) if track.activity[t] != track.activity[t - 1]]
    true_switch = next(t for t in range(1, len(activity)) if activity[t] != activity[t - 1])
    assert len(switches) == 1 and abs(switches[0] - true_switch) <= 2, (track.activity, true_switch)
    assert track.activity[0] == activity[0] and track.activity[-1] == activity[-1]
    ev = evaluate(track.joint_positions, track.skeleton.names, truth, names)
    assert ev.mpjpe_lower < 0.04 and ev.swaps == 0, ev.summary_line()


def test_no_model_baseline_is_worse(walk):
    clouds, truth, names, _ = walk
    model = load_motion_model("multi")
    options = TrackerOptions(viewpoint=tuple(VIEWPOINT))
    base = track_sequence(clouds, 14.0, model, TrackerOptions(use_motion_model=False, viewpoint=tuple(VIEWPOINT)))
    ev_base = evaluate(base.joint_positions, base.skeleton.names, truth, names)
    full = track_sequence(clouds, 14.0, model, options)
    ev_full = evaluate(full.joint_positions, full.skeleton.names, truth, names)
    assert ev_base.mpjpe_lower > 1.3 * ev_full.mpjpe_lower, (ev_base.summary_line(), ev_full.summary_line())


def test_lost_frames_are_flagged_and_bridged(walk):
    clouds, truth, names, _ = walk
    holed = [c if not 6 <= t < 9 else c[:0] for t, c in enumerate(clouds)]
    track = track_sequence(holed, 14.0, load_motion_model("multi"), TrackerOptions(viewpoint=tuple(VIEWPOINT)))
    assert [t for t, f in enumerate(track.flags) if "lost" in f] == [6, 7, 8]
    ev_after = evaluate(track.joint_positions, track.skeleton.names, truth, names, frames=np.arange(10, 16))
    assert ev_after.mpjpe_lower < 0.05, ev_after.summary_line()


def test_frame_weights_must_be_one_positive_weight_per_frame():
    from stereo.errors import InputError
    from tracking.tracker import _frame_weights

    options = TrackerOptions(frame_weights=(1.0, 0.1, 1.0))
    np.testing.assert_allclose(_frame_weights(options, 3, slice(1, 3)), [0.1, 1.0])
    assert _frame_weights(TrackerOptions(), 3, slice(0, 3)) is None
    for bad in ((1.0, 1.0), (1.0, 0.0, 1.0)):
        with pytest.raises(InputError, match="frame_weights"):
            _frame_weights(TrackerOptions(frame_weights=bad), 3, slice(0, 3))


def test_range_weights_fall_with_the_square_of_the_range():
    # stereo's range noise grows as r²: a frame twice as far weighs a quarter as much; the weights keep a mean
    # of 1 over the frames found, lost or empty frames keep 1, and given frame weights are multiplied in
    from tracking.tracker import _with_range_weights, range_weights

    viewpoint = np.zeros(3)
    rng = np.random.default_rng(0)
    clouds = [rng.normal(0.0, 0.1, (200, 3)) + [0.0, r, 0.0] for r in (2.0, 4.0, 3.0, 4.0)] + [np.zeros((0, 3))]
    lost = np.array([False, False, True, False, False])
    w = range_weights(clouds, lost, viewpoint, 2.0)
    assert w[2] == 1.0 and w[4] == 1.0
    assert abs(w[0] / w[1] - 4.0) < 0.05 and abs(w[1] / w[3] - 1.0) < 0.01
    assert abs(w[[0, 1, 3]].mean() - 1.0) < 1e-12
    np.testing.assert_array_equal(range_weights(clouds, lost, viewpoint, 0.0), 1.0)
    given = TrackerOptions(viewpoint=(0.0, 0.0, 0.0), frame_weights=(0.1, 1.0, 1.0, 1.0, 1.0))
    np.testing.assert_allclose(_with_range_weights(given, clouds, lost).frame_weights, [0.1, 1.0, 1.0, 1.0, 1.0] * w)
    # without the sensor's position there is no range to weigh by
    assert _with_range_weights(TrackerOptions(), clouds, lost).frame_weights is None
    # a walk from 10 m to 1.5 m: the weights stay within a span of 16 (1/4 to 4 of their mean, before the
    # mean is restored), the nearest frame still the heaviest
    walk = [rng.normal(0.0, 0.1, (200, 3)) + [0.0, r, 0.0] for r in np.linspace(10.0, 1.5, 12)]
    w = range_weights(walk, np.zeros(12, dtype=bool), viewpoint, 2.0)
    assert abs(w.mean() - 1.0) < 1e-12 and w.max() / w.min() <= 16.0 + 1e-9
    assert np.all(np.diff(w) >= 0) and w[-1] > w[-2]


def test_workers_change_nothing(walk):
    # the per-frame work shared out between processes (tracking.parallel) gives the one-process result
    clouds, _, _, _ = walk
    clouds = [c[:600] for c in clouds[:8]]
    tracks = [track_sequence(clouds, 14.0, load_motion_model("multi"),
                             TrackerOptions(viewpoint=tuple(VIEWPOINT), max_iterations=4, workers=w))
              for w in (0, 1)]
    np.testing.assert_array_equal(tracks[0].global_poses, tracks[1].global_poses)
    np.testing.assert_array_equal(tracks[0].joint_angles, tracks[1].joint_angles)
    assert tracks[0].activity == tracks[1].activity


def test_workers_change_nothing_chunk_by_chunk(walk):
    # the batch fits and the refinement in overlapping chunks, each chunk's frame terms resident in the
    # worker for that chunk only (tracking.frame_terms): still the one-process result
    clouds, _, _, _ = walk
    clouds = [c[:400] for c in clouds[:9]]
    tracks = [track_sequence(clouds, 14.0, load_motion_model("multi"),
                             TrackerOptions(viewpoint=tuple(VIEWPOINT), max_iterations=3, workers=w,
                                            chunk_frames=5, chunk_overlap=2))
              for w in (0, 1)]
    np.testing.assert_array_equal(tracks[0].global_poses, tracks[1].global_poses)
    np.testing.assert_array_equal(tracks[0].joint_angles, tracks[1].joint_angles)


def test_field_sharpness_follows_the_range_noise():
    from tracking.body import BodyShape
    from tracking.tracker import MIN_SHARPNESS_PER_M, NOISE_SHARPNESS, field_sharpness_for

    own = BodyShape().field_sharpness_per_m
    assert field_sharpness_for(None) == own and field_sharpness_for(0.01) == own   # clean clouds: the shape's
    assert field_sharpness_for(0.043) == pytest.approx(NOISE_SHARPNESS / 0.043)     # 1/sharpness ≈ 0.76 σ
    assert field_sharpness_for(0.5) == MIN_SHARPNESS_PER_M                          # and no softer than this
    noises = np.linspace(0.005, 0.2, 40)
    assert np.all(np.diff([field_sharpness_for(s) for s in noises]) <= 0)
    assert field_sharpness_for(0.01, BodyShape(field_sharpness_per_m=40.0)) == 40.0


def _ray_noise(clouds, sigma_m, seed, sideways_m=0.0):
    """The clouds with N(0, σ²) noise along each point's ray from VIEWPOINT (and isotropic ``sideways_m``),
    drawn frame after frame from one generator: the same noise for the same seed."""
    rng = np.random.default_rng(seed)
    noisy = []
    for c in clouds:
        ray = (c - VIEWPOINT) / np.linalg.norm(c - VIEWPOINT, axis=1, keepdims=True)
        moved = c + ray * rng.normal(scale=sigma_m, size=(len(c), 1))
        noisy.append(moved + rng.normal(scale=sideways_m, size=c.shape) if sideways_m else moved)
    return noisy


def test_noisy_clouds_track_better_with_the_field_softened(walk):
    # 6 cm of range noise along the sensor's rays (a 10 cm baseline at about 6 m): told the noise, the tracker
    # softens the field (tracking.tracker.field_sharpness_for) and is centred in the noise, not pulled by the
    # few points inside the skin. The residual f − C, whose fall-off the softening sets (the residual along the
    # line of sight has its own test below; here it gives 27.0 mm / 2.23° told and 32.7 mm / 2.15° untold with
    # the 12-component multi model of session 16; 27.0 / 2.70 and 30.5 / 4.62 with the 5-component one, and
    # 27.5 / 2.94 and 30.5 / 6.66 before session 10's looser prior on the root's rotation). With 12 components
    # the untold knee no longer fails, so the knee is held to a bound and the gain is the MPJPE's
    clouds, truth, names, _ = walk
    noisy = _ray_noise(clouds, 0.06, seed=3)
    results = {}
    for noise in (None, 0.06):
        track = track_sequence(noisy, 14.0, load_motion_model("multi"),
                               TrackerOptions(viewpoint=tuple(VIEWPOINT), range_noise_m=noise,
                                              residual_along_sight=False))
        results[noise] = evaluate(track.joint_positions, track.skeleton.names, truth, names)
        assert track.settings["field_sharpness_per_m"] == pytest.approx(60.0 if noise is None else 25.0)
    told, untold = results[0.06], results[None]
    # when written (session 5): 30.6 mm / 6.45° with the shape's field, 28.6 mm / 2.93° softened
    assert told.mpjpe_lower < min(0.031, untold.mpjpe_lower - 0.004), (told.summary_line(), untold.summary_line())
    assert np.rad2deg(told.knee_rmse) < 3.0, (told.summary_line(), untold.summary_line())


def test_outline_rays_hold_the_noisy_walk(walk):
    # the noisy walk above (6 cm along the rays, the field softened), now with the rays through the outline of
    # its silhouette seen from the sensor (tracking.frame_terms): sharp sideways where the range is not
    clouds, truth, names, _ = walk
    noisy = _ray_noise(clouds, 0.06, seed=3, sideways_m=0.02)  # stereo's windows blur the range sideways too
    rays = body_clouds.sampled_walk_outlines(len(clouds), VIEWPOINT)
    assert all(100 < len(r) <= 400 for r in rays)
    results = {}
    for outlined in (False, True):
        options = TrackerOptions(viewpoint=tuple(VIEWPOINT), range_noise_m=0.06,
                                 outline_rays=rays if outlined else None)
        track = track_sequence(noisy, 14.0, load_motion_model("multi"), options)
        results[outlined] = evaluate(track.joint_positions, track.skeleton.names, truth, names)
        assert track.settings["outline_rays_per_frame"] == ([len(r) for r in rays] if outlined else None)
    # when written (session 6): 29.7 mm / 2.03° with the outline rays, 31.8 mm / 2.99° without; with the
    # residual along the line of sight (session 7): 20.9 mm / 2.54° with, 28.1 mm / 4.49° without
    assert results[True].mpjpe_lower < results[False].mpjpe_lower - 0.001, (results[True].summary_line(),
                                                                             results[False].summary_line())
    assert np.rad2deg(results[True].knee_rmse) < np.rad2deg(results[False].knee_rmse) - 0.5


def _offset_along_sight(track, truth, names):
    """The lower joints' mean offset (m) from the truth along the line of sight from VIEWPOINT (< 0: nearer)."""
    lower = ["LeftUpLeg", "RightUpLeg", "LeftLeg", "RightLeg", "LeftFoot", "RightFoot"]
    got = track.joint_positions[:, [list(track.skeleton.names).index(j) for j in lower]]
    true = truth[:, [list(names).index(j) for j in lower]]
    sight = (true - VIEWPOINT) / np.linalg.norm(true - VIEWPOINT, axis=2, keepdims=True)
    return float(np.mean(np.sum((got - true) * sight, axis=2)))


def test_residual_along_sight_is_not_pulled_towards_the_sensor(walk):
    # 4 cm of independent range noise along the sensor's rays: with f − C the fitted legs sit nearer the sensor
    # (tracking.body, "Residual along the line of sight"); measured along each point's ray they do not
    clouds, truth, names, _ = walk
    noisy = _ray_noise(clouds, 0.04, seed=4)
    results, offsets = {}, {}
    for along in (False, True):
        options = TrackerOptions(viewpoint=tuple(VIEWPOINT), range_noise_m=0.04, residual_along_sight=along)
        track = track_sequence(noisy, 14.0, load_motion_model("multi"), options)
        results[along] = evaluate(track.joint_positions, track.skeleton.names, truth, names)
        offsets[along] = _offset_along_sight(track, truth, names)
        assert track.settings["residual_along_sight"] is along
    # when written (session 7): f − C 21.9 mm / 2.40°, the legs 19.4 mm nearer the sensor; along the line of
    # sight 15.2 mm / 2.86°, 0.7 mm nearer (the knee, under 3° both ways, is not what this test holds)
    summary = {k: (v.summary_line(), round(offsets[k] * 1000, 1)) for k, v in results.items()}
    assert offsets[False] < -0.008, summary
    assert abs(offsets[True]) < abs(offsets[False]) - 0.005, summary
    assert results[True].mpjpe_lower < results[False].mpjpe_lower, summary


def test_residual_along_sight_needs_the_viewpoint():
    from tracking.tracker import sight_origin_of

    assert sight_origin_of(TrackerOptions()) is None   # no viewpoint: f − C
    np.testing.assert_array_equal(sight_origin_of(TrackerOptions(viewpoint=(0.5, -3.0, 1.2))), [0.5, -3.0, 1.2])
    assert sight_origin_of(TrackerOptions(viewpoint=(0.5, -3.0, 1.2), residual_along_sight=False)) is None


def test_outline_rays_need_a_viewpoint_and_one_set_per_frame():
    from stereo.errors import InputError
    from tracking.tracker import outlines_of

    rays = (np.array([[0.0, 1.0, 0.0]]), np.array([[0.0, 2.0, 0.0], [1.0, 0.0, 0.0]]))
    held = outlines_of(TrackerOptions(viewpoint=(0.0, 0.0, 1.0), outline_rays=rays), 2)
    np.testing.assert_allclose(held.rays[1], [[0.0, 1.0, 0.0], [1.0, 0.0, 0.0]])   # unit directions
    assert outlines_of(TrackerOptions(), 2) is None
    with pytest.raises(InputError, match="viewpoint"):
        outlines_of(TrackerOptions(outline_rays=rays), 2)
    with pytest.raises(InputError, match="expected 3 frames"):
        outlines_of(TrackerOptions(viewpoint=(0.0, 0.0, 1.0), outline_rays=rays), 3)
    with pytest.raises(InputError, match="frame 1"):
        outlines_of(TrackerOptions(viewpoint=(0.0, 0.0, 1.0), outline_rays=(rays[0], np.array([np.nan] * 3))), 2)


def test_frame_range_noise_grows_with_the_square_of_the_range():
    # the stereo's σ is given at the person's median distance; a frame 1.5× as far is 2.25× as noisy, lost or
    # empty frames keep σ
    from tracking.tracker import frame_range_noise

    rng = np.random.default_rng(1)
    clouds = [rng.normal(0.0, 0.05, (300, 3)) + [0.0, r, 0.0] for r in (4.0, 6.0, 4.0, 5.0, 3.0)] + [np.zeros((0, 3))]
    lost = np.array([False, False, False, False, True, False])
    noise = frame_range_noise(clouds, lost, np.zeros(3), 0.03)
    ranges = np.array([np.median(np.linalg.norm(c, axis=1)) for c in clouds[:4]])
    np.testing.assert_allclose(noise[:4], 0.03 * (ranges / np.median(ranges)) ** 2)
    assert noise[1] / noise[0] == pytest.approx(2.25, rel=0.02)
    assert noise[4] == noise[5] == 0.03
