"""Robustness sweep: the end-to-end pipeline on captures unlike sample_data/ (other rigs, people, imaging).

    .venv/bin/python -P benchmarks/robustness.py [--quick] [--only NAME,...] [--no-stereo-eval] [--no-readme]
                                                 [--model walk|run|multi|PATH]

Every variation is a ``strider synth`` sequence (cached under ``benchmarks/.cache/robust-<name>``, rendered
only when missing), most of them the reference walk (CMU 07_03, 24 frames at 14 fps, 3.5 m, heading −30°)
with one thing changed: frame rate, image size, field of view, heading, body height and girths, the
capsule body, baseline, camera height, a rig file of another layout, sensor noise, JPEG quality, exposure,
textures and their contrast, distance, the body's cast shadow, motion blur; runs of three other clips; and edge inputs —
the person walking into view, a folder without ``background/``, a background shot at another exposure than
the frames. Each is run as
`strider track` runs it (in-process, like benchmarks/tracking.py): ``app.pipeline.compute_clouds``, then
``tracking.tracker.track_sequence`` with the CLI's default options (camera 0's centre as the viewpoint,
the shipped multi model), then ``tracking.metrics.evaluate`` against ``truth/joints.csv``.

One row per variation: lower-body MPJPE (mm), knee-flexion RMSE (deg), leg swaps, frames flagged (lost or
diverged) against frames where the truth has the person partly out of camera 0's view, tracking ms per
frame (wall, stereo excluded), the share of frames whose activity label is right, the stereo cloud's
median distance to the true skin and its coverage (app.stereo_eval, which runs stereo a second time;
``--no-stereo-eval`` skips it), and a note of what went wrong. Writes the table into benchmarks/README.md
between the markers ``<!-- robustness-table -->`` (full runs only).

Run scripts by path with ``-P``: a third-party site package named ``benchmarks`` shadows this folder.
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import time
import traceback
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from app.export import read_joints_csv  # noqa: E402
from app.pipeline import compute_clouds, tracker_input, with_stereo_findings  # noqa: E402
from benchmarks.readme_table import write_table  # noqa: E402
from stereo.rig import Camera, Rig, look_at, read_rig_yaml, write_rig_yaml  # noqa: E402
from tracking.metrics import evaluate  # noqa: E402
from tracking.motion_model import load_motion_model  # noqa: E402
from tracking.tracker import TrackerOptions, track_sequence  # noqa: E402

CACHE = ROOT / "benchmarks" / ".cache"
MOCAP = "tracking/data/mocap"
WALK = f"{MOCAP}/07/07_03.bvh"
REFERENCE = [WALK, "--frames", "24", "--seed", "41"]
FAIL_MM = 45.0


@dataclass(frozen=True)
class Variation:
    """A sequence to render and track. args: ``strider synth`` arguments (without -o); derive: a name of a
    change made to the rendered folder afterwards (:func:`derive`); rig: a rig file to build first
    (:func:`build_rig`), passed as ``--rig-yaml``; shape: BodyShape parameters, written to a JSON file passed
    as ``--body-shape``."""

    name: str
    args: tuple[str, ...]
    derive: str = ""
    rig: str = ""
    shape: dict | None = None


def _walk(*extra: str) -> tuple[str, ...]:
    return (*REFERENCE, *extra)


VARIATIONS = (
    Variation("reference", _walk()),
    Variation("fps-30", (WALK, "--frames", "30", "--seed", "41", "--fps", "30")),
    Variation("fps-7.5", (WALK, "--frames", "20", "--seed", "41", "--fps", "7.5")),
    Variation("size-1280x960", _walk("--size", "1280x960")),
    Variation("hfov-40", _walk("--hfov", "40", "--distance", "4.5")),
    Variation("hfov-90", _walk("--hfov", "90")),
    Variation("heading-toward", _walk("--heading", "-85")),
    Variation("heading-away", _walk("--heading", "80")),
    Variation("heading-across", _walk("--heading", "0")),
    Variation("height-1.25", _walk("--height", "1.25")),
    Variation("height-1.95", _walk("--height", "1.95")),
    Variation("shape-heavy", _walk(), shape=dict({
        "pelvis_width": 2.0, "pelvis_depth": 0.85, "waist_width": 1.05, "waist_depth": 0.9, "chest_width": 1.1,
        "chest_depth": 0.9, "thigh_radius": 0.28, "calf_radius": 0.16, "upper_arm_radius": 0.2,
        "forearm_radius": 0.26})),
    Variation("shape-thin", _walk(), shape=dict({
        "pelvis_width": 1.45, "pelvis_depth": 0.5, "waist_width": 0.6, "waist_depth": 0.45, "chest_width": 0.75,
        "chest_depth": 0.52, "thigh_radius": 0.16, "calf_radius": 0.1, "knee_radius": 0.1,
        "upper_arm_radius": 0.12, "forearm_radius": 0.17})),
    Variation("capsules", _walk("--body-model", "capsules")),
    Variation("baseline-0.3", _walk("--baseline", "0.3")),
    Variation("camera-low-0.5", _walk("--camera-height", "0.5")),
    Variation("camera-high-2.6", _walk("--camera-height", "2.6")),
    Variation("rig-mirrored", _walk(), rig="mirrored"),
    Variation("rig-toed-in", _walk(), rig="toed-in"),
    Variation("noise-3", _walk("--noise", "3")),
    Variation("jpeg-40", _walk("--jpeg-quality", "40")),
    Variation("exposure-dark-0.5", _walk("--exposure", "0.5")),
    Variation("exposure-bright-2.5", _walk("--exposure", "2.5")),
    Variation("texture-seed-9", _walk("--texture-seed", "9")),
    Variation("near-2.5m", _walk("--distance", "2.5")),
    Variation("far-6m", _walk("--distance", "6")),
    # a rig built for range: 0.3 m baselines behind 40° lenses, the walk 9 m away (29 px of disparity)
    Variation("far-9m-long-range-rig", _walk("--distance", "9", "--baseline", "0.3", "--hfov", "40")),
    Variation("run-09_07", (f"{MOCAP}/09/09_07.bvh", "--seed", "42", "--frames", "16")),
    Variation("run-02_03", (f"{MOCAP}/02/02_03.bvh", "--seed", "43", "--frames", "20", "--heading", "-60")),
    Variation("run-16_35", (f"{MOCAP}/16/16_35.bvh", "--seed", "44", "--frames", "18", "--heading", "10",
                            "--distance", "4.5")),
    Variation("walk-08_06-enters", (f"{MOCAP}/08/08_06.bvh", "--seed", "45", "--frames", "30", "--heading", "0",
                                    "--distance", "3")),
    Variation("size-320x240", _walk("--size", "320x240")),
    Variation("rig-linear", _walk(), rig="linear"),
    Variation("rig-mixed-sizes", _walk(), rig="mixed-sizes"),
    Variation("rig-portrait", _walk(), rig="portrait"),
    Variation("no-background", _walk(), derive="no-background"),
    Variation("background-exposure", _walk(), derive="background-exposure"),
    Variation("turn-45", _walk("--turn", "45")),
    Variation("turn-90", _walk("--turn", "90")),
    Variation("treadmill", _walk("--treadmill", "--heading", "-60")),
    Variation("treadmill-no-background", _walk("--treadmill", "--heading", "-60"), derive="no-background"),
    Variation("exposure-flicker", _walk(), derive="exposure-flicker"),
    Variation("grey-images", _walk(), derive="grey-images"),
    Variation("two-cameras", _walk(), derive="two-cameras"),
    Variation("calibration-0.1", _walk(), derive="calibration-0.1"),
    # the body's cast shadow on the room (a renderer that traces shadows, a real scene): from the default light
    # behind the rig, and from a lamp 3 m above the middle of the walk, whose shadow lies around the feet
    Variation("shadows", _walk("--shadows")),
    Variation("shadows-overhead", _walk("--shadows", "--light", "0,3.5,3")),
    Variation("shadows-overhead-no-background", _walk("--shadows", "--light", "0,3.5,3"), derive="no-background"),
    # garments with little texture (renders with plain materials): the pattern's contrast at 0.3 and 0.1
    Variation("texture-contrast-0.3", _walk("--texture-contrast", "0.3")),
    Variation("texture-contrast-0.1", _walk("--texture-contrast", "0.1")),
    # the shutter open for half the frame interval (1/28 s at 14 fps; the walk), a quarter (the run)
    Variation("motion-blur-0.5", _walk("--motion-blur", "0.5")),
    Variation("run-09_07-motion-blur-0.25", (f"{MOCAP}/09/09_07.bvh", "--seed", "42", "--frames", "16",
                                             "--motion-blur", "0.25")),
)
QUICK = ("reference", "heading-toward", "no-background")


def build_rig(kind: str, path: Path) -> None:
    """Write a rig of another layout than synth's built-in one (its cameras, 25 fps) to ``path``.

    ``mirrored``: 752×480, 70° field of view, camera 1 to the *left* of camera 0 and camera 2 *below* it
    (12 cm baselines), camera 0 at (1.2, −0.6, 1.7) m looking 25° off the world's Y axis, rolled 4°, with
    stronger barrel distortion. ``toed-in``: a general trinocular layout — camera 1 25 cm to the right and
    turned 4° inwards, camera 2 18 cm above and 6 cm to the side, pitched 3° down. ``linear``: three cameras in
    a row (camera 1 12 cm and camera 2 24 cm to the right of camera 0), no vertical baseline at all.
    ``portrait``: synth's rig with every camera turned a quarter on its axis (480×640 images, the person
    filling more of their height; camera 1 now above camera 0 in the images, camera 2 beside it).
    ``mixed-sizes``: the L of synth's rig (10 cm baselines, 60° lenses) with cameras of three sensors: camera 0
    640×480, camera 1 960×720, camera 2 480×360 (stereo resizes the partners' images to camera 0's).
    """
    import cv2

    if kind == "portrait":
        from app.synth_scene import digiclops_rig

        quarter, _ = cv2.Rodrigues(np.array([0.0, 0.0, np.radians(90.0)]))
        cameras = []
        for c in digiclops_rig().cameras:
            k = np.array([[c.K[1, 1], 0.0, c.K[1, 2]], [0.0, c.K[0, 0], c.K[0, 2]], [0.0, 0.0, 1.0]])
            cameras.append(Camera(name=c.name, width=c.height, height=c.width, K=k, dist=c.dist.copy(),
                                  R=quarter @ c.R, t=quarter @ c.t))
        write_rig_yaml(path, Rig(tuple(cameras), 25.0))
        return
    if kind == "mirrored":
        w, h, hfov, base = 752, 480, 70.0, 0.12
        centre0 = np.array([1.2, -0.6, 1.7])
        target = centre0 + np.array([np.sin(np.radians(-25)) * 3.5, np.cos(np.radians(-25)) * 3.5, -0.8])
        R0, _ = look_at(centre0, target)
        roll, _ = cv2.Rodrigues(np.array([0.0, 0.0, np.radians(4.0)]))
        R0 = roll @ R0
        offsets = [np.zeros(3), -base * R0[0], base * R0[1]]
        turns = [np.zeros(3)] * 3
        dist = np.array([-0.18, 0.05, 0.0, 0.0, 0.0])
    elif kind == "toed-in":
        w, h, hfov = 640, 480, 60.0
        centre0 = np.array([0.0, 0.0, 1.4])
        R0, _ = look_at(centre0, np.array([0.0, 3.5, 0.9]))
        offsets = [np.zeros(3), 0.25 * R0[0], -0.18 * R0[1] + 0.06 * R0[0]]
        turns = [np.zeros(3), np.array([0.0, np.radians(-4.0), 0.0]), np.array([np.radians(3.0), 0.0, 0.0])]
        dist = np.array([-0.08, 0.02, 0.0, 0.0, 0.0])
    elif kind == "mixed-sizes":
        w, h, hfov = 640, 480, 60.0
        centre0 = np.array([0.0, 0.0, 1.3])
        R0, _ = look_at(centre0, np.array([0.0, 3.5, 0.9]))
        offsets = [np.zeros(3), 0.10 * R0[0], -0.10 * R0[1]]
        turns = [np.zeros(3)] * 3
        dist = np.array([-0.08, 0.02, 0.0, 0.0, 0.0])
    elif kind == "linear":
        w, h, hfov = 640, 480, 60.0
        centre0 = np.array([0.0, 0.0, 1.3])
        R0, _ = look_at(centre0, np.array([0.0, 3.5, 0.9]))
        offsets = [np.zeros(3), 0.12 * R0[0], 0.24 * R0[0]]
        turns = [np.zeros(3)] * 3
        dist = np.array([-0.08, 0.02, 0.0, 0.0, 0.0])
    else:
        raise ValueError(kind)
    scales = (1.0, 1.5, 0.75) if kind == "mixed-sizes" else (1.0, 1.0, 1.0)
    cameras = []
    for k, (offset, turn, scale) in enumerate(zip(offsets, turns, scales, strict=True)):
        wk, hk = round(w * scale), round(h * scale)
        f = 0.5 * wk / np.tan(np.radians(hfov) / 2)
        K = np.array([[f, 0.0, (wk - 1) / 2], [0.0, f, (hk - 1) / 2], [0.0, 0.0, 1.0]])
        tweak, _ = cv2.Rodrigues(turn)
        R = tweak @ R0
        centre = centre0 + offset
        cameras.append(Camera(name=f"cam{k}", width=wk, height=hk, K=K, dist=dist.copy(), R=R, t=-R @ centre))
    write_rig_yaml(path, Rig(tuple(cameras), 25.0))


def derive(kind: str, source: Path, target: Path) -> None:
    """A copy of the rendered folder ``source`` changed as ``kind`` says, written to ``target``.

    ``no-background``: ``background/`` deleted (the stereo stage takes a median of the frames).
    ``background-exposure``: the background images re-rendered 25 % brighter than the frames (the lighting or
    the camera's auto-exposure changed between the empty shot and the capture). ``exposure-flicker``: every
    image scaled by its own gain in 0.85–1.15 (unsynchronised auto-exposure; JPEG quality 92 again).
    ``grey-images``: every image and background converted to one grey channel (a monochrome rig).
    ``two-cameras``: camera 2 removed from the rig and the folder (a binocular rig: the horizontal pair only).
    ``calibration-0.1``: rig.yaml says camera 1 is turned 0.1° about its y axis from where it filmed (a rig
    calibrated a little wrong, or knocked since: 1 px of disparity).
    """
    tmp = target.with_name(target.name + ".tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    shutil.copytree(source, tmp)
    if kind == "no-background":
        shutil.rmtree(tmp / "background")
    elif kind == "background-exposure":
        brighter = target.with_name(target.name + ".bright")
        meta = json.loads((source / "truth/meta.json").read_text())
        exposure = meta["render"]["exposure"] * 1.25
        synth([*REFERENCE, "--exposure", f"{exposure:g}"], brighter)  # the room depends on the walk
        shutil.rmtree(tmp / "background")
        shutil.copytree(brighter / "background", tmp / "background")
        shutil.rmtree(brighter)
    elif kind == "calibration-0.1":
        import cv2

        rig = read_rig_yaml(tmp / "rig.yaml")
        turn, _ = cv2.Rodrigues(np.radians([0.0, 0.1, 0.0]))
        c1 = rig.cameras[1]
        moved = replace(c1, R=turn @ c1.R, t=turn @ c1.t)  # the same centre, the axes turned
        write_rig_yaml(tmp / "rig.yaml", Rig((rig.cameras[0], moved, *rig.cameras[2:]), rig.fps))
    elif kind == "two-cameras":
        rig = read_rig_yaml(tmp / "rig.yaml")
        write_rig_yaml(tmp / "rig.yaml", Rig(rig.cameras[:2], rig.fps))
        shutil.rmtree(tmp / rig.cameras[2].name)
        (tmp / "background" / f"{rig.cameras[2].name}.png").unlink()
    elif kind in ("exposure-flicker", "grey-images"):
        import cv2

        rng = np.random.default_rng(7)
        images = sorted(p for p in tmp.glob("*/*") if p.suffix in (".jpg", ".png") and p.parent.name != "truth")
        for path in images:
            img = cv2.imread(str(path))
            if kind == "grey-images":
                img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
            elif path.parent.name != "background":
                img = np.clip(img * rng.uniform(0.85, 1.15), 0, 255).round().astype(np.uint8)
            cv2.imwrite(str(path), img, [cv2.IMWRITE_JPEG_QUALITY, 92] if path.suffix == ".jpg" else [])
    else:
        raise ValueError(kind)
    tmp.rename(target)


def synth(args, target: Path) -> None:
    subprocess.run([str(ROOT / ".venv/bin/strider"), "synth", *args, "-o", str(target), "--overwrite", "--quiet"],
                   check=True, cwd=ROOT)


def prepare(v: Variation) -> Path:
    """The variation's input folder (rendered, or built from a rendered one, when not cached)."""
    target = CACHE / f"robust-{v.name}"
    if (target / "rig.yaml").exists():
        return target
    CACHE.mkdir(parents=True, exist_ok=True)
    args = list(v.args)
    if v.rig:
        rig_path = CACHE / f"robust-rig-{v.rig}.yaml"
        build_rig(v.rig, rig_path)
        args += ["--rig-yaml", str(rig_path)]
    if v.shape:
        shape_path = CACHE / f"robust-shape-{v.name}.json"
        shape_path.write_text(json.dumps(v.shape, indent=1) + "\n")
        args += ["--body-shape", str(shape_path)]
    if v.derive:
        base = CACHE / "robust-reference" if tuple(args) == REFERENCE else CACHE / f"robust-{v.name}.src"
        if not (base / "rig.yaml").exists():
            synth(args, base)
        derive(v.derive, base, target)
        if base.name.endswith(".src"):
            shutil.rmtree(base)
    else:
        synth(args, target)
    return target


@dataclass
class Row:
    name: str
    mpjpe_mm: float = float("nan")
    knee_deg: float = float("nan")
    swaps: int = -1
    flagged: int = 0
    out_of_view: int = 0
    frames: int = 0
    ms_per_frame: float = float("nan")
    activity_ok: float = float("nan")
    cloud_median_mm: float = float("nan")
    coverage: float = float("nan")
    min_points: int = 0
    disparity_px: float = float("nan")
    note: str = ""

    def line(self) -> str:
        return (f"{self.name:22s} MPJPE-lower {self.mpjpe_mm:6.1f} mm  knee-RMSE {self.knee_deg:5.2f} deg  "
                f"swaps {self.swaps:2d}  flagged {self.flagged:2d}/{self.frames:2d} (out of view {self.out_of_view:2d})"
                f"  {self.ms_per_frame:6.0f} ms/frame  activity {self.activity_ok:4.0%}  "
                f"cloud {self.cloud_median_mm:5.1f} mm cov {self.coverage:4.0%} disparity {self.disparity_px:4.1f} px  "
                f"{self.note}")

    def markdown(self) -> str:
        return (f"| {self.name} | {self.mpjpe_mm:.1f} | {self.knee_deg:.2f} | {self.swaps} "
                f"| {self.flagged}/{self.frames} | {self.out_of_view} | {self.ms_per_frame:.0f} "
                f"| {self.activity_ok:.0%} | {self.cloud_median_mm:.1f} | {self.coverage:.0%} "
                f"| {self.disparity_px:.1f} | {self.note} |")


def run(v: Variation, model, stereo_eval: bool) -> Row:
    row = Row(v.name)
    try:
        folder = prepare(v)
    except subprocess.CalledProcessError as e:
        row.note = f"synth failed ({e.returncode})"
        return row
    meta = json.loads((folder / "truth/meta.json").read_text())
    in_view = np.asarray(meta.get("in_view", []), dtype=float)
    row.out_of_view = int(np.sum(in_view < 1.0))
    options = TrackerOptions()
    try:
        clouds, rig, summary = compute_clouds(folder, quiet=True, max_points=options.max_points, seed=options.seed)
        row.frames = len(clouds)
        row.min_points = int(min(summary["points_per_frame"]))
        row.disparity_px = summary.get("person_disparity_px") or float("nan")
        options = with_stereo_findings(replace(options, viewpoint=tuple(rig.cameras[0].center_world)), len(clouds),
                                       summary)   # as strider track does
        clock = time.perf_counter()
        track = track_sequence(tracker_input(clouds), rig.fps, model, options)
        row.ms_per_frame = (time.perf_counter() - clock) * 1000 / len(clouds)
    except Exception as e:  # a crash is a finding: report it in the row
        traceback.print_exc()
        row.note = f"crash: {type(e).__name__}: {str(e).splitlines()[0][:80]}"
        return row
    truth_names, _, truth = read_joints_csv(folder / "truth/joints.csv")
    ev = evaluate(track.joint_positions, track.skeleton.names, truth, truth_names)
    row.mpjpe_mm, row.knee_deg, row.swaps = ev.mpjpe_lower * 1000, float(np.rad2deg(ev.knee_rmse)), ev.swaps
    flagged = np.array([bool(f) for f in track.flags])
    row.flagged = int(flagged.sum())
    true_activity = meta.get("activity") or [meta["clip"]["activity"]] * len(track.activity)
    row.activity_ok = float(np.mean([a == b for a, b in zip(track.activity, true_activity, strict=False)]))
    notes = []
    if stereo_eval:
        from app.stereo_eval import evaluate_folder

        acc = evaluate_folder(folder)
        row.cloud_median_mm, row.coverage = acc.median_mm, acc.coverage_3cm
        if acc.median_mm > 20:
            notes.append("poor cloud")
        elif acc.coverage_3cm < 0.85:
            notes.append("incomplete cloud")
    if row.mpjpe_mm > FAIL_MM:
        notes.append(f"> {FAIL_MM:.0f} mm")
    if row.swaps:
        notes.append("legs swapped")
    if row.activity_ok < 0.5:
        notes.append("wrong activity")
    if row.out_of_view:
        part = in_view < 1.0
        full = ~part
        err = ev.per_frame_lower * 1000
        border = np.zeros(len(part), bool)
        border[summary.get("frames_at_image_border", [])] = True
        notes.append(f"partly out of view {row.out_of_view} fr: {np.mean(err[part]):.0f} mm there, "
                     f"{np.mean(err[full]):.0f} mm in view; tracker flagged {int(flagged[part].sum())} of them, "
                     f"stereo marked {int((border & part).sum())} at the image edge (+{int((border & full).sum())})")
    elif row.flagged:
        notes.append(f"{row.flagged} frames flagged")
    if row.min_points < 500:
        notes.append(f"min {row.min_points} points")
    row.note = "; ".join(notes) or "ok"
    return row


def write_readme(rows: list[Row], command: str) -> None:
    table = ["| variation | MPJPE-lower (mm) | knee RMSE (°) | swaps | flagged/frames | partly out of view | "
             "ms/frame | activity right | cloud median (mm) | cloud coverage | disparity (px) | note |",
             "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|"]
    table += [r.markdown() for r in rows]
    write_table("<!-- robustness-table -->", f"`{command}`\n\n" + "\n".join(table), SECTION.rstrip("\n"))


SECTION = """## Robustness (the pipeline on captures unlike sample_data/)

```
.venv/bin/python -P benchmarks/robustness.py            # all variations (renders missing ones first; ~9 min cached)
.venv/bin/python -P benchmarks/robustness.py --quick    # reference, heading towards the camera, no background/
.venv/bin/python -P benchmarks/robustness.py --only far-6m,turn-90   # named rows (--list names them)
```

Each row is one `strider synth` sequence (cached under `benchmarks/.cache/robust-*`): the reference walk
(CMU 07_03, 24 frames at 14 fps, 3.5 m, heading −30°, the built-in rig) with one thing changed — rate, image
size, lens, heading, body, rig (including two rig files of other layouts built by the script, three cameras in
a row and a two-camera rig), imaging, distance, path — runs of three other clips, and edge inputs (a person
walking into view, no `background/`, a background shot 25 % brighter than the frames, per-image exposure
flicker, monochrome images). Stereo, then the tracker with `strider track`'s defaults, then `strider eval`'s
metrics. *Flagged* counts frames the tracker marked lost or diverged; *partly out of view* the frames where
the truth has joints outside camera 0's image. *Cloud median* is the stereo cloud's median distance to the
true skin and *coverage* the visible skin with a cloud point within 3 cm (`python -m app.stereo_eval`);
*disparity* is f·B/Z of the person over the widest pair (`compute_clouds`' `person_disparity_px`).
"""


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help=f"only {', '.join(QUICK)}")
    parser.add_argument("--only", help="comma-separated variation names")
    parser.add_argument("--no-stereo-eval", action="store_true", help="skip the cloud-to-skin accuracy columns")
    parser.add_argument("--no-readme", action="store_true", help="do not rewrite benchmarks/README.md")
    parser.add_argument("--list", action="store_true", help="list the variations and exit")
    parser.add_argument("--model", default="multi", help="motion model: walk, run, multi (default) or a .npz path")
    args = parser.parse_args()
    chosen = list(VARIATIONS)
    if args.list:
        for v in chosen:
            print(v.name, " ".join(v.args), v.rig and f"rig {v.rig}", v.derive)
        return 0
    if args.quick:
        chosen = [v for v in chosen if v.name in QUICK]
    if args.only:
        names = args.only.split(",")
        unknown = set(names) - {v.name for v in VARIATIONS}
        if unknown:
            parser.error(f"unknown variations: {', '.join(sorted(unknown))}")
        chosen = [v for v in chosen if v.name in names]
    model = load_motion_model(args.model)
    rows = []
    start = time.perf_counter()
    for v in chosen:
        row = run(v, model, not args.no_stereo_eval)
        rows.append(row)
        print(row.line(), flush=True)
    bad = [r for r in rows if not r.mpjpe_mm <= FAIL_MM or r.swaps or r.note.startswith("crash")]
    print(f"{len(rows)} variations in {time.perf_counter() - start:.0f} s; {len(bad)} fail "
          f"(> {FAIL_MM:.0f} mm, swaps or crash): {', '.join(r.name for r in bad) or 'none'}")
    if not args.no_readme and not args.quick and not args.only and args.model == "multi":
        write_readme(rows, "python -P benchmarks/robustness.py")
    return 0


if __name__ == "__main__":
    sys.exit(main())
