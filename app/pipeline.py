"""End to end: an input folder (issue-4 layout) → stereo clouds → tracked poses → an output folder.

:func:`run_track` only calls the stages: read frames one at a time (streaming, stereo.frames), turn each
triple into a person cloud (stereo.pipeline), track the sequence (tracking.tracker), export (app.export)
and render the video (app.render, when available). The output folder is built under a temporary name
beside its final place and renamed when complete, so an interrupted run leaves nothing under OUT.
"""

from __future__ import annotations

import logging
import sys
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from app.atomic import OutputFolder
from app.progress import Progress, StageProgress
from stereo.errors import InputError
from stereo.rig import Rig
from tracking.motion_model import MotionModel, load_motion_model
from tracking.tracker import Track, TrackerOptions, track_sequence

log = logging.getLogger(__name__)
UPRIGHT_WARNING_DEG = 60.0  # cameras' image-up this far from +Z: the rig's world is not Z up (stereo.rig)


@dataclass(frozen=True)
class TrackJob:
    """What `strider track` was asked to do."""

    input_dir: Path
    output_dir: Path
    model: str = "multi"
    options: TrackerOptions = field(default_factory=TrackerOptions)
    method: str = "deterministic"          # or "particle", "annealed"
    particles: int = 500
    layers: int = 5
    video: bool = True
    video_view: str = "grid"
    save_clouds: bool = False
    overwrite: bool = False
    quiet: bool = False


def compute_clouds(input_dir: Path, *, quiet: bool = False, clouds_dir: Path | None = None,
                   max_points: int | None = None, seed: int = 0) -> tuple[list[np.ndarray], Rig, dict]:
    """Stereo for every frame of ``input_dir`` → (clouds (T × (N_t, 3) float32, world m), rig, summary).

    With ``max_points``, each cloud is cut as it is produced to the seeded random subset the tracker would
    take (:func:`tracking.tracker.subsample` with the same ``seed``: same points, same results), so that the
    clouds kept for the whole sequence cost at most ``max_points`` points a frame. ``clouds_dir`` PLYs and the
    summary's point counts are of the full clouds. The summary's ``frames_at_image_border`` lists the frames
    where the person's foreground reaches the edge of camera 0's image (partly out of view; their clouds are
    incomplete, see :attr:`stereo.cloud.Cloud.at_border`); ``background_median_frames`` is 0 when camera 0's
    background image was given, else how many frames its estimate (a per-pixel median) was taken from;
    ``person_disparity_px`` is the disparity f·B/Z of the person over the rig's widest pair (Z the median
    distance of the clouds' points from camera 0, median over the frames; None with nobody found): under
    :data:`LOW_DISPARITY_PX` the depth noise swamps the limbs (robustness benchmark: 6 m, a 90° lens or
    320×240 images, 8–9 px, gave 46–58 mm against 15–23 mm at 16–47 px); ``person_range_noise_m`` the range
    noise σ expected at that distance (:func:`stereo.triangulate.person_range_noise`), which the tracker's
    field follows (:func:`with_stereo_findings`); ``outline_rays`` per frame the unit world directions
    (K_t, 3) from camera 0's centre through the outline of the person's foreground
    (:func:`stereo.segment.foreground_outline`), which the tracker's batch fits keep grazing the skin — the
    one entry that is not JSON (:func:`json_summary` leaves it out).
    """
    from stereo.cloud import write_cloud_ply
    from stereo.frames import iter_frames, open_input_folder
    from stereo.pipeline import StereoProcessor
    from stereo.rig import upright_deviation_deg
    from stereo.segment import sample_indices
    from stereo.triangulate import person_range_noise

    folder = open_input_folder(input_dir)
    tilt = upright_deviation_deg(folder.rig)
    if tilt > UPRIGHT_WARNING_DEG:
        log.warning("%s: the cameras' image-up points %.0f° away from the world's +Z; the world must be Z up "
                    "(metres, the floor at z = 0), or the person will not be found upright",
                    folder.rig.source or input_dir, tilt)
    processor = StereoProcessor.for_folder(folder)
    given = folder.background_paths is not None and folder.rig.cameras[0].name in folder.background_paths
    median_frames = 0 if given else len(sample_indices(folder.n_frames, processor.config.background_frames))
    focal_baseline = processor.focal_baseline
    centre = folder.rig.cameras[0].center_world.astype(np.float32)
    distances: list[float] = []
    clouds: list[np.ndarray] = []
    counts: list[int] = []
    at_border: list[int] = []
    rng = np.random.default_rng(seed)
    stage_ms: dict[str, list[float]] = {}
    camera = folder.rig.cameras[0]
    outline_rays: list[np.ndarray] = []
    with Progress("stereo", folder.n_frames, quiet=quiet) as progress:
        for index, images in iter_frames(folder):
            cloud = processor.process(images, frame=index)
            points = np.asarray(cloud.points, dtype=np.float32).reshape(-1, 3)
            counts.append(len(points))
            if cloud.at_border:
                at_border.append(index)
            if len(points):
                distances.append(float(np.median(np.linalg.norm(points - centre, axis=1))))
            if max_points is not None and len(points) > max_points:  # as tracking.tracker.subsample
                points = points[np.sort(rng.choice(len(points), max_points, replace=False))]
            clouds.append(points)
            outline_rays.append(camera.pixel_rays(cloud.outline_px))
            for k, v in cloud.timings_ms.items():
                stage_ms.setdefault(k, []).append(v)
            if clouds_dir is not None:
                write_cloud_ply(clouds_dir / f"{index:06d}.ply", cloud)
            progress.step(note=f"{len(cloud.points)} points")
    distance = float(np.median(distances)) if distances else None
    summary = {"points_per_frame": counts, "frames_at_image_border": at_border,
               "background_median_frames": median_frames,
               "person_disparity_px": focal_baseline / distance if distance else None,
               "person_range_noise_m": person_range_noise(distance, focal_baseline) if distance else None,
               "ms_per_frame": {k: float(np.mean(v)) for k, v in stage_ms.items()},
               "outline_rays": outline_rays}
    processor.close()
    return clouds, folder.rig, summary


def json_summary(summary: dict) -> dict:
    """:func:`compute_clouds`' summary as written to track.json: the outline rays replaced by their count
    per frame."""
    out = {k: v for k, v in summary.items() if k != "outline_rays"}
    if "outline_rays" in summary:
        out["outline_rays_per_frame"] = [len(r) for r in summary["outline_rays"]]
    return out


LOW_DISPARITY_PX = 10.0  # below it `strider track` warns that the stereo depth is too coarse for the limbs


def check_person_found(clouds: list[np.ndarray], min_points: int, input_dir: Path) -> None:
    """InputError (one line naming the folder) unless some frame's cloud has ``min_points`` points or more:
    with nobody found in any frame there is nothing to track, and the tracker would fail with a traceback."""
    largest = max((len(c) for c in clouds), default=0)
    if largest < min_points:
        raise InputError(f"{input_dir}: no person found in any of the {len(clouds)} frames (largest cloud "
                         f"{largest} points, the tracker needs {min_points}): is the person in camera 0's "
                         f"view, and are the background/ images of this scene, without them?")


def tracker_input(clouds: list[np.ndarray]) -> list[np.ndarray]:
    """The clouds as the tracker holds them: float64 (N, 3), converted in place one at a time.

    tracking.tracker.subsample copies float32 clouds to float64 but keeps float64 ones as they are, so this
    keeps the sequence in memory once rather than twice (the list is also what the video is drawn from).
    """
    for i, c in enumerate(clouds):
        clouds[i] = np.asarray(c, dtype=np.float64).reshape(-1, 3)
    return clouds


def track_clouds(clouds: list[np.ndarray], fps: float, model: MotionModel, job: TrackJob) -> Track:
    """The tracking method asked for, on clouds (the deterministic tracker shows each stage's progress)."""
    if job.method == "deterministic":
        with StageProgress("track", quiet=job.quiet) as progress:
            return track_sequence(clouds, fps, model, job.options, progress=progress)
    from tracking.particle import track_annealed, track_condensation

    if job.method == "particle":
        return track_condensation(clouds, fps, model, job.options, particles=job.particles)
    if job.method == "annealed":
        return track_annealed(clouds, fps, model, job.options, particles=job.particles, layers=job.layers)
    raise InputError(f"--method: unknown tracking method {job.method!r} (deterministic, particle, annealed)")


PARTIAL_VIEW_WEIGHT = 0.1   # the weight of a frame's points when the person is partly out of camera 0's view


def with_stereo_findings(options: TrackerOptions, t_count: int, summary: dict) -> TrackerOptions:
    """``options`` told what stereo found (:func:`compute_clouds`' summary): the frames partly out of view
    weighed down (:func:`weigh_partial_views`), the person's range noise (``range_noise_m``, unless set),
    which softens the body's field for noisy clouds (:func:`tracking.tracker.field_sharpness_for`), and
    camera 0's outline rays (``outline_rays``, unless set; only with ``viewpoint``, camera 0's centre)."""
    options = weigh_partial_views(options, t_count, summary.get("frames_at_image_border", []))
    noise = summary.get("person_range_noise_m")
    if options.range_noise_m is None and noise is not None:
        options = replace(options, range_noise_m=float(noise))
    rays = summary.get("outline_rays")
    if options.outline_rays is None and options.viewpoint is not None and rays is not None and len(rays) == t_count:
        options = replace(options, outline_rays=tuple(rays))  # checked by tracking.tracker.outlines_of
    return options


def weigh_partial_views(options: TrackerOptions, t_count: int, frames_at_border) -> TrackerOptions:
    """``options`` with ``frame_weights`` ``PARTIAL_VIEW_WEIGHT`` on the frames where the person reaches the
    edge of camera 0's image (unless weights are already set): their clouds miss part of the body, which
    pulls the fit towards the part that is seen, so the batch fit and the refinement lean on the motion
    model and the neighbouring frames there. ``benchmarks/robustness.py``'s walk into view: those frames
    61.1 → 29.4 mm (in view 18.0 → 18.6), the 09_07 run's 59.2 → 24.2 mm."""
    border = {int(t) for t in frames_at_border}
    if not border or options.frame_weights is not None:
        return options
    return replace(options, frame_weights=tuple(PARTIAL_VIEW_WEIGHT if t in border else 1.0
                                                for t in range(t_count)))


def flag_partial_views(track: Track, frames_at_border) -> Track:
    """The track with the flag "partly_out_of_view" on the frames where stereo found the person at the edge
    of camera 0's image (their clouds miss part of the body, so their poses are less certain: 61–67 mm
    against 17–22 mm in view in ``benchmarks/robustness.py``)."""
    border = set(int(t) for t in frames_at_border)
    if not border:
        return track
    flags = tuple(f + ("partly_out_of_view",) if t in border else f for t, f in enumerate(track.flags))
    return replace(track, flags=flags)


def write_outputs(folder: Path, track: Track, model: MotionModel, extra: dict) -> None:
    """joints.csv, angles.csv, track.json and poses.bvh into ``folder``."""
    from app.export import write_angles_csv, write_joints_csv, write_poses_bvh, write_track_json

    write_joints_csv(folder / "joints.csv", track)
    write_angles_csv(folder / "angles.csv", track, model.dof_joints)
    write_poses_bvh(folder / "poses.bvh", track)
    write_track_json(folder / "track.json", track, extra)


def run_track(job: TrackJob) -> Track:
    """`strider track`: images → clouds → poses → files (+ video), atomically. Returns the track."""
    if not Path(job.input_dir).is_dir():
        raise InputError(f"{job.input_dir}: no such input folder")
    model = load_motion_model(job.model)
    out = OutputFolder(job.output_dir, overwrite=job.overwrite)
    try:
        clock = time.perf_counter()
        clouds_dir = out.tmp / "clouds" if job.save_clouds else None
        if clouds_dir is not None:
            clouds_dir.mkdir()
        clouds, rig, stereo_summary = compute_clouds(job.input_dir, quiet=job.quiet, clouds_dir=clouds_dir,
                                                     max_points=job.options.max_points, seed=job.options.seed)
        check_person_found(clouds, job.options.min_points, job.input_dir)
        fps = rig.fps
        stereo_s = time.perf_counter() - clock
        clock = time.perf_counter()
        if job.options.viewpoint is None:
            job = replace(job, options=replace(job.options, viewpoint=tuple(rig.cameras[0].center_world)))
        job = replace(job, options=with_stereo_findings(job.options, len(clouds), stereo_summary))
        track = flag_partial_views(track_clouds(tracker_input(clouds), fps, model, job),
                                   stereo_summary.get("frames_at_image_border", []))
        tracking_s = time.perf_counter() - clock
        extra = {"input": str(job.input_dir), "model": job.model, "fps": fps,
                 "timings_stage_s": {"stereo": stereo_s, "tracking": tracking_s},
                 "stereo": json_summary(stereo_summary)}
        write_outputs(out.tmp, track, model, extra)
        if job.video:
            from app.render import RendererUnavailable, render_video

            try:
                render_video(out.tmp, out.tmp / "video.mp4", input_dir=job.input_dir, view=job.video_view,
                             quiet=job.quiet, track=track, clouds=clouds, fps=fps)
            except RendererUnavailable as e:
                # a finished track is worth keeping: warn and go on as with --no-video
                log.warning("no video: %s", e)
                print(f"strider: warning: no video ({e})", file=sys.stderr)
        out.commit()
    except BaseException:
        out.abort()
        raise
    if not job.quiet:
        print(run_summary(track, stereo_s + tracking_s, job.output_dir, stereo=stereo_summary))
    return track


def run_summary(track: Track, seconds: float, output_dir: Path, *, stereo: dict | None = None) -> str:
    """The closing lines of `strider track`: frames, flagged frames by kind, time, where the files are.

    stereo: :func:`compute_clouds`'s summary, for the frames where the person is at the edge of camera 0's
    image (partly out of view) and whether the background was estimated from the frames."""
    stereo = stereo or {}
    at_border = list(stereo.get("frames_at_image_border", []))
    lost = [t for t, f in enumerate(track.flags) if "lost" in f]
    diverged = [t for t, f in enumerate(track.flags) if "diverged" in f]
    lines = [f"tracked {track.n_frames} frames in {seconds:.1f} s → {output_dir}"]
    if lost:
        lines.append(f"  {len(lost)} frames lost (person not found): {_ranges(lost)}")
    if diverged:
        lines.append(f"  {len(diverged)} frames with a poor fit (residual or inliers beyond threshold): "
                     f"{_ranges(diverged)}")
    if at_border:
        lines.append(f"  {len(at_border)} frames with the person partly out of view (at the edge of the image; "
                     f"their points weigh a tenth in the fit, their poses are less certain): {_ranges(at_border)}")
    disparity = stereo.get("person_disparity_px")
    if disparity is not None and disparity < LOW_DISPARITY_PX:
        lines.append(f"  the person's stereo disparity is only {disparity:.1f} px (under {LOW_DISPARITY_PX:.0f}): "
                     f"depth too coarse for the limbs, expect large errors; move the cameras closer, widen the "
                     f"baseline or use a longer lens or larger images")
    if stereo.get("background_median_frames"):
        lines.append(f"  no background image of camera 0: the empty scene is the median of "
                     f"{stereo['background_median_frames']} frames (a person who stays in one place is partly "
                     f"missed; add background/<camera>.png, a shot of the empty scene)")
    return "\n".join(lines)


def _ranges(frames: list[int]) -> str:
    """[3, 4, 5, 9] → "3–5, 9"."""
    out, start = [], frames[0]
    for a, b in zip(frames, frames[1:] + [None], strict=True):
        if b != a + 1:
            out.append(f"{start}" if start == a else f"{start}–{a}")
            start = b
    return ", ".join(out)
