"""Where the tracked body sits along the cameras' line of sight, against the truth: stereo and ray-cast clouds.

    .venv/bin/python -P benchmarks/depth_bias.py [--sequences walk run | all] [--sigmas 0 0.02 0.04 stereo]
        [--no-readme]

For each synthetic sequence (sample_data/ folders written by ``strider synth``, with their truth/, or any of
``benchmarks/tracking.py``'s; ``all``: every one of those, rendered and cached there as that script does):

1. **The stereo clouds' range error**: each point of every third frame against the true skin along its ray
   from camera 0 (``stereo_bias``: median and mean of the offset, positive = behind the skin, seen from the
   camera; the spread as IQR/1.35; the correlation of two points' offsets 2 cm and 4 cm apart: stereo's
   range errors come in patches, not point by point; and the median and spread by the skin's obliquity to
   the ray, printed).
2. **Tracking the stereo clouds** as ``strider track`` does (variable style, the findings of the stereo
   applied): lower-body MPJPE, knee RMSE, and the mean offset along the line of sight of the hips, knees
   and ankles (``ray_offset``: negative = the tracked joints are nearer the camera than the true ones).
3. **Tracking clouds ray-cast onto the true skin** from camera 0 (every second pixel, at most 3 000 points
   a frame, the visible surface only), first exact, then with independent Gaussian noise of σ metres along
   each ray (the tracker told σ as ``range_noise_m``, as the stereo's estimate tells it; ``stereo``: the σ
   the stereo stage reports for the sequence, ``person_range_noise_m``): how much of the error is the range
   noise itself, and whether the fit stays centred in it. These runs are told the rest of what the stereo
   stage found as the stereo run is (camera 0's outline rays, the frames at the image edge:
   :func:`app.pipeline.with_stereo_findings`), so only the points differ.

Prints one line per (sequence, clouds), with the knees' mean signed flexion error (left / right), and writes
the table into benchmarks/README.md between the markers ``<!-- depth-bias-table -->`` (``<!-- depth-bias-all-table
-->`` for ``--sequences all``).
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import open3d as o3d
from scipy.spatial import cKDTree

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from app.export import read_joints_csv  # noqa: E402
from app.pipeline import compute_clouds, with_stereo_findings  # noqa: E402
from app.synth_scene import body_scene, camera_rays  # noqa: E402
from app.synth_truth import load_truth  # noqa: E402
from benchmarks.readme_table import write_table  # noqa: E402
from benchmarks.tracking import sequences  # noqa: E402
from tracking.body_mesh import SkinMesh  # noqa: E402
from tracking.metrics import evaluate, knee_flexion  # noqa: E402
from tracking.motion_model import load_motion_model  # noqa: E402
from tracking.tracker import TrackerOptions, track_sequence  # noqa: E402

LOWER = ("LeftUpLeg", "RightUpLeg", "LeftLeg", "RightLeg", "LeftFoot", "RightFoot")
MARKER = "<!-- depth-bias-table -->"
MARKER_ALL = "<!-- depth-bias-all-table -->"


def _scene(mesh: SkinMesh) -> o3d.t.geometry.RaycastingScene:
    return body_scene(mesh.vertices, mesh.triangles)


def _hits(scene: o3d.t.geometry.RaycastingScene, origin: np.ndarray, directions: np.ndarray) -> np.ndarray:
    """Distance (n,) along each unit ray from ``origin`` to the mesh (inf where it misses)."""
    return _hits_and_cosines(scene, origin, directions)[0]


def _hits_and_cosines(scene: o3d.t.geometry.RaycastingScene, origin: np.ndarray, directions: np.ndarray
                      ) -> tuple[np.ndarray, np.ndarray]:
    """Distance (n,) along each unit ray from ``origin`` to the mesh (inf where it misses) and |cos| (n,) of
    the angle between the ray and the hit triangle's normal (1: the skin faces the camera, 0: grazing)."""
    rays = np.concatenate([np.broadcast_to(origin, directions.shape), directions], axis=1).astype(np.float32)
    answer = scene.cast_rays(o3d.core.Tensor(rays))
    normals = answer["primitive_normals"].numpy().astype(float)
    return answer["t_hit"].numpy().astype(float), np.abs(np.sum(normals * directions, axis=1))


# |cos| bins of the skin's obliquity to the line of sight for stereo_bias
OBLIQUITY_BINS = (0.0, 0.3, 0.6, 0.8, 1.0)


def stereo_bias(truth, clouds: list[np.ndarray], origin: np.ndarray) -> dict[str, object]:
    """The range offset of the stereo points from the true skin along their rays (metres; frames 0, 3, 6 …;
    points whose ray misses the skin or lies more than 0.15 m off are left out); also by the skin's obliquity
    to the ray (``by_obliquity``: per bin of :data:`OBLIQUITY_BINS`, the share of points, the median offset
    and the spread)."""
    offsets, cosines, corr2, corr4 = [], [], [], []
    for t in range(0, len(clouds), 3):
        points = clouds[t]
        if len(points) < 10:
            continue
        ray = points - origin
        dist = np.linalg.norm(ray, axis=1)
        hit, cosine = _hits_and_cosines(_scene(truth.skin(t)), origin, ray / dist[:, None])
        ok = np.isfinite(hit) & (np.abs(dist - hit) < 0.15)
        off, where = (dist - hit)[ok], points[ok]
        offsets.append(off)
        cosines.append(cosine[ok])
        tree = cKDTree(where)
        for radius, out in ((0.02, corr2), (0.04, corr4)):
            pairs = tree.query_pairs(radius, output_type="ndarray")
            if len(pairs) > 10:
                out.append(np.corrcoef(off[pairs[:, 0]], off[pairs[:, 1]])[0, 1])
    off, cosine = np.concatenate(offsets), np.concatenate(cosines)
    q75, q25 = np.percentile(off, [75, 25])
    bins = []
    for lo, hi in zip(OBLIQUITY_BINS[:-1], OBLIQUITY_BINS[1:], strict=True):
        sel = off[(cosine >= lo) & ((cosine < hi) | (hi == OBLIQUITY_BINS[-1]))]
        if len(sel) >= 20:
            b75, b25 = np.percentile(sel, [75, 25])
            bins.append((lo, hi, len(sel) / len(off), float(np.median(sel)), float((b75 - b25) / 1.35)))
    return {"median": float(np.median(off)), "mean": float(off.mean()), "spread": float((q75 - q25) / 1.35),
            "corr_2cm": float(np.mean(corr2)), "corr_4cm": float(np.mean(corr4)), "by_obliquity": bins}


def ray_cast_clouds(truth, camera, sigma: float, seed: int = 0, step: int = 2,
                    max_points: int = 3000) -> list[np.ndarray]:
    """The true skin's visible surface seen from ``camera`` (every ``step``-th pixel), each point moved along
    its ray by N(0, σ²)."""
    origin = camera.center_world
    directions = camera_rays(camera)[::step, ::step].reshape(-1, 3).astype(float)
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    rng = np.random.default_rng(seed)
    out = []
    for t in range(truth.motion.n_frames):
        hit = _hits(_scene(truth.skin(t)), origin, directions)
        ok = np.isfinite(hit)
        dist = hit[ok] + (rng.normal(0.0, sigma, int(ok.sum())) if sigma > 0 else 0.0)
        points = origin + directions[ok] * dist[:, None]
        if len(points) > max_points:
            points = points[rng.choice(len(points), max_points, replace=False)]
        out.append(points)
    return out


def track_and_measure(clouds, fps, model, options, truth_names, truth_joints, origin) -> dict[str, float]:
    """Track the clouds; lower-body MPJPE, knee RMSE and the lower joints' mean offset along the line of sight."""
    track = track_sequence(clouds, fps, model, options)
    ev = evaluate(track.joint_positions, track.skeleton.names, truth_joints, truth_names)
    names = list(track.skeleton.names)
    tracked = np.stack([track.joint_positions[:, names.index(j)] for j in LOWER], axis=1)
    true = np.stack([truth_joints[:, list(truth_names).index(j)] for j in LOWER], axis=1)
    sight = true - origin
    sight /= np.linalg.norm(sight, axis=2, keepdims=True)
    knee_bias = [float(np.rad2deg(np.nanmean(knee_flexion(track.joint_positions, names, side)
                                             - knee_flexion(truth_joints, list(truth_names), side))))
                 for side in ("Left", "Right")]
    return {"mpjpe": ev.mpjpe_lower, "knee": float(np.rad2deg(ev.knee_rmse)),
            "ray_offset": float(np.mean(np.sum((tracked - true) * sight, axis=2))), "knee_bias": knee_bias}


def _sigma(text: str) -> float | str:
    """A ``--sigmas`` entry: metres, or "stereo" (the σ the stereo stage reports)."""
    if text == "stereo":
        return text
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a σ in metres or 'stereo', found {text!r}") from None


def _folders(names: list[str], parser: argparse.ArgumentParser) -> dict[str, Path]:
    """``--sequences`` → {name: folder}, every name checked before any is tracked: a folder under sample_data/,
    else one of benchmarks/tracking.py's sequences (rendered and cached there only when one is asked for);
    ["all"]: all of those."""
    local = {n: ROOT / "sample_data" / n for n in names if (ROOT / "sample_data" / n).is_dir()}
    if names != ["all"] and len(local) == len(names):
        return local
    known = sequences(False)
    if names == ["all"]:
        return known
    for name in names:
        if name not in local and name not in known:
            parser.error(f"--sequences: unknown sequence {name!r}; expected one of {', '.join(known)} or 'all'")
    return {n: local.get(n) or known[n] for n in names}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sequences", nargs="+", default=["walk", "run"],
                        help="folders under sample_data/ or benchmarks/tracking.py's sequences; 'all': all of those")
    parser.add_argument("--sigmas", nargs="+", type=_sigma, default=[0.0, 0.02, 0.04],
                        help="range noise σ (m) added to the ray-cast clouds, or 'stereo': the stereo's own")
    parser.add_argument("--no-readme", action="store_true", help="do not rewrite benchmarks/README.md")
    args = parser.parse_args()
    model = load_motion_model("multi")
    rows = []
    every = args.sequences == ["all"]
    folders = _folders(args.sequences, parser)
    for name, folder in folders.items():
        truth = load_truth(folder)
        truth_names, _, truth_joints = read_joints_csv(folder / "truth/joints.csv")
        clouds, rig, report = compute_clouds(folder, quiet=True)
        camera = rig.cameras[0]
        origin = camera.center_world
        bias = stereo_bias(truth, clouds, origin)
        print(f"{name}: stereo range offset median {bias['median'] * 1000:+.1f} mm, mean {bias['mean'] * 1000:+.1f}, "
              f"spread {bias['spread'] * 1000:.1f} mm, correlation {bias['corr_2cm']:.2f} at 2 cm, "
              f"{bias['corr_4cm']:.2f} at 4 cm", flush=True)
        for lo, hi, share, median, spread in bias["by_obliquity"]:
            print(f"    skin at |cos| {lo:.1f}–{hi:.1f} to the ray: {share * 100:4.1f} % of the points, median offset "
                  f"{median * 1000:+5.1f} mm, spread {spread * 1000:4.1f} mm", flush=True)
        found = with_stereo_findings(replace(TrackerOptions(style="variable"), viewpoint=tuple(origin)),
                                     len(clouds), report)
        inputs = [("stereo", clouds, found)]
        for sigma in args.sigmas:
            own = sigma == "stereo"
            sigma = float(report.get("person_range_noise_m") or 0.0) if own else sigma
            label = ("ray-cast, exact" if sigma == 0 else f"ray-cast, σ {sigma * 100:.3g} cm"
                     + (" (the stereo's)" if own else ""))
            inputs.append((label, ray_cast_clouds(truth, camera, sigma),
                           replace(found, range_noise_m=sigma if sigma > 0 else None)))
        for label, used, options in inputs:
            m = track_and_measure(used, rig.fps, model, options, truth_names, truth_joints, origin)
            rows.append((name, label, m, bias if label == "stereo" else None))
            print(f"{name:6s} {label:18s} MPJPE-lower {m['mpjpe'] * 1000:6.1f} mm  knee-RMSE {m['knee']:5.2f} deg  "
                  f"offset along the sight {m['ray_offset'] * 1000:+6.1f} mm  knee bias L {m['knee_bias'][0]:+.2f} "
                  f"R {m['knee_bias'][1]:+.2f} deg", flush=True)
    table = ["| sequence | clouds | MPJPE-lower (mm) | knee RMSE (°) | knee bias L / R (°) | lower joints along the "
             "sight (mm) | clouds' range offset: median / spread (mm) |", "|---|---|---:|---:|---|---:|---|"]
    for name, label, m, bias in rows:
        cloud = f"{bias['median'] * 1000:+.1f} / {bias['spread'] * 1000:.0f}" if bias else ""
        table.append(f"| {name} | {label} | {m['mpjpe'] * 1000:.1f} | {m['knee']:.2f} | "
                     f"{m['knee_bias'][0]:+.1f} / {m['knee_bias'][1]:+.1f} | {m['ray_offset'] * 1000:+.0f} | {cloud} |")
    text = "\n".join(table)
    print(text)
    if not args.no_readme:
        write_table(MARKER_ALL if every else MARKER, text,
                    "## Depth bias\n\n`.venv/bin/python -P benchmarks/depth_bias.py`")
    return 0


if __name__ == "__main__":
    sys.exit(main())
