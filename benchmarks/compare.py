"""The cost comparison of §4.4, measured: the deterministic tracker against CONDENSATION and the annealed
particle filter (tracking/particle.py) on the same stereo sequences, all with the same objective Eq. 4.

Run: .venv/bin/python benchmarks/compare.py [--quick] [--cache DIR] [--no-write]
     [--condensation 100,300,...] [--annealed 20,60,...] [--layers K]

Sequences: sample_data/walk and sample_data/run, and two ``strider synth`` sequences of other shipped
clips (CMU 08_03, a walk of subject 08; CMU 16_35, a run of subject 16) generated into a temporary
folder (or ``--cache DIR``, which also keeps the clouds for reruns). Each sequence's stereo clouds are
computed once (``app.pipeline.compute_clouds``); every method then tracks the same clouds with the same
``TrackerOptions`` (viewpoint = camera 0's centre, its default ``UNIT_POINTS`` points a frame, seed 0, in
one process: ``workers=0``).
Errors are against truth/joints.csv: lower-body MPJPE (hips, knees, ankles) and knee-flexion RMSE
(tracking.metrics). Beside the tracker as shipped, one row runs it on the motion model alone (``fit_proportions=False``,
``refine_stiffness=0``): the state CONDENSATION searches, (G_t, μ_t, α), on the generic skeleton.

Counting evaluations. ``BodyModel.attach`` (Eq. 3), ``residuals`` (Eq. 4 with the attachment held) and
``residuals_and_jacobian`` are wrapped at class level — and the tracker's batched entry points
(``attach_and_residuals``, ``attached_costs``, ``attach_frames``, ``rigidly_attached_cost``,
``attached_cost_table`` as one attach per frame and pose, ``normal_statistics`` and
``normal_statistics_frames`` and ``residuals_and_jacobian_frames`` as one F+J per frame, ``residuals_frames``,
``sight_offsets_frames`` and ``sight_residuals_frames`` as one residuals per frame) — so every
call of every method is recorded with its point count — initialisation (shared by all methods), the
Levenberg–Marquardt steps, the particles and the final residuals of ``assemble_track`` alike. One
**evaluation** is what a particle costs: Eq. 4 over one frame's ``UNIT_POINTS`` points with its attachment
(attach + residuals). Other calls count by their measured cost relative to that, from a linear model a + b·n
per kind fitted to timings at n = 300 and ``UNIT_POINTS`` points on a real frame of the walk (so the LM's
residuals-only trial step counts about 0.15, a Jacobian over G or over the 48 model DOFs its own ratio, the
initialisation's 300-point searches their share). The ratios are printed with the results. Wall time is per
tracking run (stereo excluded), on the shared 2-core machine; the load average is printed too.

Output: a table per sequence and a summary on stdout; with the full run (not ``--quick``, not
``--no-write``) the summary replaces the block between ``<!-- compare:begin -->`` and
``<!-- compare:end -->`` in benchmarks/README.md and the plot goes to docs/img/compare.png. The last line
is ``cost-ratio evaluations E  time W  at matched error M mm``: how many times more evaluations and
wall time than the deterministic tracker the cheapest filter setting needed (each currency on its own)
for its mean lower-body MPJPE over the sequences to reach the tracker's M; ``never within N×`` when no
setting did, N the largest ratio tried (at most 100: beyond 100 times the tracker's time counts as never).
"""

from __future__ import annotations

import argparse
import contextlib
import datetime
import importlib.util
import json
import os
import sys
import tempfile
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from app.export import read_joints_csv  # noqa: E402
from tracking.body import BodyModel, FramePoints  # noqa: E402
from tracking.metrics import evaluate  # noqa: E402
from tracking.motion_model import MotionModel, load_motion_model  # noqa: E402
from tracking.particle import track_annealed, track_condensation  # noqa: E402
from tracking.problem import model_dofs  # noqa: E402
from tracking.tracker import Track, TrackerOptions, track_sequence  # noqa: E402

README = ROOT / "benchmarks" / "README.md"
UNIT_POINTS = TrackerOptions.max_points   # one evaluation: attach + F over this many points of one frame
PLOT = ROOT / "docs" / "img" / "compare.png"
BEGIN, END = "<!-- compare:begin -->", "<!-- compare:end -->"
SYNTH = (  # name, clip, frames (16_35 supplies at most 19 at 14 Hz), extra strider synth arguments
    ("synth 08_03 walk", "tracking/data/mocap/08/08_03.bvh", 20,
     ["--seed", "4", "--heading", "-45", "--distance", "4"]),
    ("synth 16_35 run", "tracking/data/mocap/16/16_35.bvh", 18,
     ["--seed", "5", "--heading", "-20", "--distance", "5"]),
)
KINDS = ("attach", "F", "F+J(G)", "F+J(θ)")


# ------------------------------------------------------------------ counting
class CallLog:
    """While active, records (kind, points) of every call of BodyModel's Eq. 3/Eq. 4 entry points (kinds:
    attach, residuals, F+J over G, F+J over the DOFs; the batched entry points as the calls they replace)."""

    def __init__(self) -> None:
        self.calls: list[tuple[int, int]] = []
        self._saved: dict[str, object] = {}

    def __enter__(self) -> CallLog:
        log = self.calls
        saved = {name: getattr(BodyModel, name) for name in (
            "attach", "residuals", "residuals_and_jacobian", "attach_and_residuals", "attached_costs",
            "rigidly_attached_cost", "attached_cost_table", "normal_statistics", "attach_frames", "residuals_frames",
            "normal_statistics_frames", "residuals_and_jacobian_frames", "sight_offsets_frames",
            "sight_residuals_frames")}

        def attach_w(body, g, a, points, **kw):
            log.append((0, len(points)))
            return saved["attach"](body, g, a, points, **kw)

        def residuals_w(body, g, a, points, attachment, weights=None):
            log.append((1, int(np.count_nonzero(np.asarray(attachment) >= 0))))
            return saved["residuals"](body, g, a, points, attachment, weights)

        def jac_w(body, g, a, points, attachment, dofs, weights=None):
            log.append((3 if len(dofs) else 2, int(np.count_nonzero(np.asarray(attachment) >= 0))))
            return saved["residuals_and_jacobian"](body, g, a, points, attachment, dofs, weights)

        # the tracker's other entry points, each counted as the calls it stands for: an attachment with its
        # residuals costs one attach (the residuals come from the same field), the normal equations from
        # part moments one F+J of the same DOFs (they cost less: the count is on the tracker's side)
        def attach_and_residuals_w(body, g, a, points, **kw):
            log.append((0, len(points)))
            return saved["attach_and_residuals"](body, g, a, points, **kw)

        def attached_costs_w(body, g, a, clouds, max_distance_m, *args, **kw):
            log.extend((0, int(n)) for n in (clouds.counts if isinstance(clouds, FramePoints) else map(len, clouds)))
            return saved["attached_costs"](body, g, a, clouds, max_distance_m, *args, **kw)

        def rigidly_w(body, g, a, points, max_distance_m):
            log.append((0, len(points)))
            return saved["rigidly_attached_cost"](body, g, a, points, max_distance_m)

        def table_w(body, g, a, clouds, max_distance_m):
            log.extend((0, len(c)) for c in clouds for _ in range(len(a)))
            return saved["attached_cost_table"](body, g, a, clouds, max_distance_m)

        def normal_w(body, g, a, points, attachment, dofs, *args, **kw):
            log.append((3 if len(dofs) else 2, int(np.count_nonzero(np.asarray(attachment) >= 0))))
            return saved["normal_statistics"](body, g, a, points, attachment, dofs, *args, **kw)

        # the frame-batched entry points, each counted as the one-frame calls it stands for
        def attach_frames_w(body, g, a, frames, **kw):
            log.extend((0, int(n)) for n in frames.counts)
            return saved["attach_frames"](body, g, a, frames, **kw)

        def attached_per_frame(frames, attachment):
            return np.bincount(frames.frame[np.asarray(attachment) >= 0], minlength=len(frames.counts))

        def per_frame(name, jacobian):
            """``name`` (arguments G, Θ, frames, attachment, …) counted as one call a frame over its attached
            points: residuals, or with ``jacobian`` an F+J over G alone or with joint DOFs (the next argument)."""
            def wrapper(body, g, a, frames, attachment, *args, **kw):
                kind = (3 if len(args[0]) else 2) if jacobian else 1
                log.extend((kind, int(n)) for n in attached_per_frame(frames, attachment))
                return saved[name](body, g, a, frames, attachment, *args, **kw)
            return wrapper

        self._saved = saved
        for name, fn in (("attach", attach_w), ("residuals", residuals_w), ("residuals_and_jacobian", jac_w),
                         ("attach_and_residuals", attach_and_residuals_w), ("attached_costs", attached_costs_w),
                         ("rigidly_attached_cost", rigidly_w), ("attached_cost_table", table_w),
                         ("normal_statistics", normal_w), ("attach_frames", attach_frames_w),
                         # the skin along the points' lines of sight (the residual along the line of sight): one
                         # field evaluation of the attached points, counted as residuals
                         *((name, per_frame(name, jacobian)) for name, jacobian in (
                             ("residuals_frames", False), ("normal_statistics_frames", True),
                             ("residuals_and_jacobian_frames", True), ("sight_offsets_frames", False),
                             ("sight_residuals_frames", False)))):
            setattr(BodyModel, name, fn)
        return self

    def __exit__(self, *exc) -> None:
        for name, fn in self._saved.items():
            setattr(BodyModel, name, fn)

    def counts(self) -> np.ndarray:
        """Calls of each kind (4,)."""
        kinds = np.array([k for k, _ in self.calls], dtype=int)
        return np.bincount(kinds, minlength=len(KINDS))

    def evaluations(self, cost: CostModel) -> float:
        """Σ over calls of cost(kind, points) / cost of one evaluation."""
        if not self.calls:
            return 0.0
        kinds, points = np.array(self.calls).T
        return float(np.sum(cost.a[kinds] + cost.b[kinds] * points) / cost.unit_ms)


@dataclass(frozen=True)
class CostModel:
    """ms per call = a + b·n for each kind (4,), and the cost of one evaluation (attach + F at UNIT_POINTS)."""

    a: np.ndarray
    b: np.ndarray
    unit_ms: float

    def ratio(self, kind: int, n: int = UNIT_POINTS) -> float:
        return float((self.a[kind] + self.b[kind] * n) / self.unit_ms)


def _load_objective_benchmark():
    """benchmarks/objective.py as a module, by path (a site package named ``benchmarks`` shadows ours)."""
    spec = importlib.util.spec_from_file_location("strider_benchmark_objective", ROOT / "benchmarks" / "objective.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


_per_call_ms = _load_objective_benchmark().per_call_ms


def _best_ms(fn) -> float:
    """ms per call: the best of 7 batches of about 0.05 s (``per_call_ms`` of benchmarks/objective.py)."""
    return _per_call_ms(fn, 7, batch_s=0.05)


def measure_costs(track: Track, clouds: list[np.ndarray], model: MotionModel, frame: int) -> CostModel:
    """Time the four kinds at 300 and UNIT_POINTS points on ``frame`` of a tracked sequence (its own pose)."""
    body = BodyModel(track.skeleton)
    g, a = track.global_poses[frame], track.joint_angles[frame]
    points = np.asarray(clouds[frame], dtype=float)
    rng = np.random.default_rng(0)
    dofs = model_dofs(model, body.skeleton)
    ms = np.zeros((2, len(KINDS)))
    sizes = (300, UNIT_POINTS)
    for i, n in enumerate(sizes):
        x = points[rng.choice(len(points), min(n, len(points)), replace=False)]
        att = body.attach(g, a, x)
        ms[i] = [_best_ms(lambda x=x: body.attach(g, a, x)),
                 _best_ms(lambda x=x, att=att: body.residuals(g, a, x, att)),
                 _best_ms(lambda x=x, att=att: body.residuals_and_jacobian(g, a, x, att, [])),
                 _best_ms(lambda x=x, att=att: body.residuals_and_jacobian(g, a, x, att, dofs))]
    b = (ms[1] - ms[0]) / (sizes[1] - sizes[0])
    b = np.maximum(b, 0.0)
    a = np.maximum(ms[1] - b * sizes[1], 0.0)
    return CostModel(a=a, b=b, unit_ms=float(ms[1, 0] + ms[1, 1]))


# ------------------------------------------------------------------ data
@dataclass(frozen=True)
class Sequence:
    name: str
    clouds: list[np.ndarray]
    fps: float
    viewpoint: tuple[float, float, float]
    truth: np.ndarray
    truth_names: tuple[str, ...]


def _load_sequence(name: str, folder: Path, cache: Path, frames: int | None) -> Sequence:
    """Clouds of ``folder`` (stereo once, cached as .npz in ``cache``) and its truth, first ``frames``."""
    from app.pipeline import compute_clouds

    npz = cache / (folder.name + ".npz")
    if npz.exists():
        data = np.load(npz)
        clouds = [data[f"cloud_{i}"] for i in range(int(data["count"]))]
        fps, viewpoint = float(data["fps"]), tuple(float(v) for v in data["viewpoint"])
    else:
        clock = time.perf_counter()
        clouds, rig, _ = compute_clouds(folder, quiet=True)
        fps, viewpoint = float(rig.fps), tuple(float(v) for v in rig.cameras[0].center_world)
        np.savez(npz, count=len(clouds), fps=fps, viewpoint=viewpoint,
                 **{f"cloud_{i}": c for i, c in enumerate(clouds)})
        print(f"  stereo {name}: {len(clouds)} frames in {time.perf_counter() - clock:.0f} s", flush=True)
    names, _, truth = read_joints_csv(folder / "truth" / "joints.csv")
    t = len(clouds) if frames is None else min(frames, len(clouds))
    return Sequence(name, clouds[:t], fps, viewpoint, truth[:t], names)


def sequences(cache: Path, frames: int | None) -> list[Sequence]:
    from app.cli import main as strider

    out = [_load_sequence("walk", ROOT / "sample_data" / "walk", cache, frames),
           _load_sequence("run", ROOT / "sample_data" / "run", cache, frames)]
    for name, clip, synth_frames, extra in SYNTH:
        synth_frames = synth_frames if frames is None else min(frames, synth_frames)
        folder = cache / f"{name.replace(' ', '_')}_{synth_frames}f"
        if not (folder / "truth" / "joints.csv").exists():
            clock = time.perf_counter()
            code = strider(["synth", str(ROOT / clip), "-o", str(folder), "--frames", str(synth_frames),
                            "--quiet", "--overwrite", *extra])
            if code:
                raise SystemExit(f"strider synth {clip} failed ({code})")
            print(f"  synth {name}: {time.perf_counter() - clock:.0f} s", flush=True)
        out.append(_load_sequence(name, folder, cache, frames))
    return out


# ------------------------------------------------------------------ runs
@dataclass(frozen=True)
class Run:
    method: str            # "deterministic", "deterministic-mm" (motion model only), "condensation", "annealed"
    setting: str           # "", "P", "PxK"
    sequence: str
    mpjpe_mm: float
    knee_deg: float
    swaps: int
    evaluations: float
    counts: tuple[int, ...]
    seconds: float         # wall
    cpu_seconds: float     # this process's CPU time (less sensitive to the other jobs)


def run_method(method: str, particles: int, layers: int, seq: Sequence, model: MotionModel,
               cost: CostModel | None) -> tuple[Run, Track, CallLog]:
    # in this process alone (workers=0): the calls made in worker processes would not reach the log, and the
    # filters run on one core too (the tracker's poses do not depend on it, tracking.parallel)
    options = TrackerOptions(viewpoint=seq.viewpoint, seed=0, workers=0)
    with CallLog() as log:
        clock, cpu = time.perf_counter(), time.process_time()
        if method == "deterministic":
            track = track_sequence(seq.clouds, seq.fps, model, options)
        elif method == "deterministic-mm":
            track = track_sequence(seq.clouds, seq.fps, model,
                                   replace(options, fit_proportions=False, refine_stiffness=0.0))
        elif method == "condensation":
            track = track_condensation(seq.clouds, seq.fps, model, options, particles=particles)
        else:
            track = track_annealed(seq.clouds, seq.fps, model, options, particles=particles, layers=layers)
        seconds, cpu = time.perf_counter() - clock, time.process_time() - cpu
    ev = evaluate(track.joint_positions, track.skeleton.names, seq.truth, seq.truth_names)
    setting = "" if method.startswith("deterministic") else (f"{particles}" if method == "condensation"
                                                    else f"{particles}x{layers}")
    run = Run(method, setting, seq.name, 1e3 * ev.mpjpe_lower, float(np.rad2deg(ev.knee_rmse)), ev.swaps,
              log.evaluations(cost) if cost is not None else np.nan, tuple(int(c) for c in log.counts()),
              seconds, cpu)
    return run, track, log


@dataclass(frozen=True)
class Summary:
    """One method and setting over all sequences: mean errors, summed costs."""

    method: str
    setting: str
    mpjpe_mm: float
    knee_deg: float
    swaps: int
    evaluations: float
    seconds: float
    cpu_seconds: float
    per_sequence_mm: tuple[float, ...]


def summarise(runs: list[Run], names: list[str]) -> list[Summary]:
    keys = list(dict.fromkeys((r.method, r.setting) for r in runs))
    out = []
    for method, setting in keys:
        rs = {r.sequence: r for r in runs if (r.method, r.setting) == (method, setting)}
        sel = [rs[n] for n in names]
        out.append(Summary(method, setting, float(np.mean([r.mpjpe_mm for r in sel])),
                           float(np.mean([r.knee_deg for r in sel])), sum(r.swaps for r in sel),
                           float(sum(r.evaluations for r in sel)), float(sum(r.seconds for r in sel)),
                           float(sum(r.cpu_seconds for r in sel)), tuple(r.mpjpe_mm for r in sel)))
    return out


def _times(x: float) -> str:
    return f"{x:.0f}×" if x >= 10 else f"{x:.1f}×"


def _match(det, filters) -> tuple[float, float, float, float] | None:
    """(evaluation ratio, time ratio) of the cheapest filters at or below det's error, each currency on its
    own, within 100× det's time; else None. Also returns the largest ratios tried (for 'never within')."""
    e_ratio = np.array([f.evaluations / det.evaluations for f in filters])
    w_ratio = np.array([f.seconds / det.seconds for f in filters])
    within = w_ratio <= 100.0
    matched = within & np.array([f.mpjpe_mm <= det.mpjpe_mm for f in filters])
    n_w = min(float(w_ratio.max()), 100.0)
    n_e = float(e_ratio[within].max()) if np.any(within) else float(e_ratio.min())
    if np.any(matched):
        return float(e_ratio[matched].min()), float(w_ratio[matched].min()), n_e, n_w
    return np.nan, np.nan, n_e, n_w


def cost_ratio_line(summary: list[Summary]) -> str:
    """The last line (module docstring), on the errors averaged over the sequences."""
    det = next(s for s in summary if s.method == "deterministic")
    e, w, n_e, n_w = _match(det, [s for s in summary if s.method in FILTERS])
    if np.isfinite(e):
        return f"cost-ratio evaluations {e:.1f}  time {w:.1f}  at matched error {det.mpjpe_mm:.1f} mm"
    return (f"cost-ratio evaluations never within {_times(n_e)}  time never within {_times(n_w)}  "
            f"at matched error {det.mpjpe_mm:.1f} mm")


def per_sequence_lines(runs: list[Run], names: list[str]) -> list[str]:
    """The same match sequence by sequence, naming the cheapest setting (by evaluations) and the best."""
    lines = []
    for name in names:
        rs = [r for r in runs if r.sequence == name]
        det = next(r for r in rs if r.method == "deterministic")
        filters = [r for r in rs if r.method in FILTERS]
        e, w, n_e, n_w = _match(det, filters)
        best = min(filters, key=lambda r: r.mpjpe_mm)
        if np.isfinite(e):
            ok = [r for r in filters if r.mpjpe_mm <= det.mpjpe_mm and r.seconds <= 100 * det.seconds]
            cheapest = min(ok, key=lambda r: r.evaluations)
            text = (f"evaluations {e:.1f}  time {w:.1f} (cheapest: {cheapest.method} {cheapest.setting}, "
                    f"{cheapest.mpjpe_mm:.1f} mm)")
        else:
            text = (f"never within {_times(n_e)} evaluations, {_times(n_w)} time (best: {best.method} "
                    f"{best.setting}, {best.mpjpe_mm:.1f} mm)")
        lines.append(f"{name}: deterministic {det.mpjpe_mm:.1f} mm; filters {text}")
    return lines


# ------------------------------------------------------------------ output
def _label(s: Summary) -> str:
    if s.method == "deterministic":
        return "deterministic (variable style)"
    if s.method == "deterministic-mm":
        return "deterministic, motion model only (no proportions, no refinement)"
    return f"{s.method} {s.setting}" + (" particles" if s.method == "condensation" else " particles × layers")


def summary_table(summary: list[Summary], names: list[str]) -> str:
    det = next(s for s in summary if s.method == "deterministic")
    head = ("| method | evaluations | × det | wall (s) | × det | CPU (s) | lower-body MPJPE (mm) | knee RMSE (°) | "
            "swaps | " + " | ".join(f"{n} (mm)" for n in names) + " |")
    rule = "|---|" + "---:|" * (8 + len(names))
    rows = [head, rule]
    for s in summary:
        rows.append(f"| {_label(s)} | {s.evaluations:,.0f} | {s.evaluations / det.evaluations:.1f} | "
                    f"{s.seconds:.0f} | {s.seconds / det.seconds:.1f} | {s.cpu_seconds:.0f} | {s.mpjpe_mm:.1f} | "
                    f"{s.knee_deg:.1f} | {s.swaps} | " + " | ".join(f"{v:.1f}" for v in s.per_sequence_mm) + " |")
    return "\n".join(rows)


STYLE = {"condensation": ("o-", "tab:blue"), "annealed": ("s-", "tab:orange")}
FILTERS = tuple(STYLE)


def _panel(ax, points: dict[str, list[tuple[float, float, str]]], det: tuple[float, float],
           det_mm: tuple[float, float] | None, title: str, annotate: bool) -> None:
    from matplotlib.ticker import LogLocator, NullFormatter

    for method, pts in points.items():
        style, colour = STYLE[method]
        ax.plot([p[0] for p in pts], [p[1] for p in pts], style, color=colour, label=method, ms=5)
        if annotate:
            for x, y, setting in pts:
                ax.annotate(setting, (x, y), textcoords="offset points", xytext=(3, 4), fontsize=7)
    ax.plot([det[0]], [det[1]], "k*", markersize=13, label="deterministic")
    if det_mm is not None:
        ax.plot([det_mm[0]], [det_mm[1]], "*", color="0.55", markersize=10, label="deterministic, motion model only")
    ax.axhline(det[1], color="k", lw=0.8, ls="--")
    ax.set_xscale("log")
    ax.set_yscale("log")
    for axis in (ax.xaxis, ax.yaxis):
        axis.set_minor_locator(LogLocator(subs="all"))
        axis.set_minor_formatter(NullFormatter())
    low, high = ax.get_ylim()
    ticks = [t for t in (20, 30, 40, 50, 70, 100, 150, 200, 300) if low <= t <= high]
    ax.set_yticks(ticks, [str(t) for t in ticks])
    ax.set_title(title, fontsize=10)
    ax.grid(True, which="major", alpha=0.4)
    ax.grid(True, which="minor", alpha=0.12)


def plot(runs: list[Run], summary: list[Summary], names: list[str], path: Path) -> None:
    """Top: mean error against summed wall time and evaluations; bottom: each sequence against its time."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig = plt.figure(figsize=(13, 7.6))
    grid = fig.add_gridspec(2, len(names))
    det = next(s for s in summary if s.method == "deterministic")
    half = len(names) // 2
    for k, (key, label) in enumerate((("seconds", "wall time, all sequences (s)"),
                                      ("evaluations", "evaluations of Eq. 4, all sequences"))):
        ax = fig.add_subplot(grid[0, k * half:(k + 1) * half])
        pts = {m: [(getattr(s, key), s.mpjpe_mm, s.setting) for s in summary if s.method == m] for m in STYLE}
        mm = next((s for s in summary if s.method == "deterministic-mm"), None)
        _panel(ax, pts, (getattr(det, key), det.mpjpe_mm), None if mm is None else (getattr(mm, key), mm.mpjpe_mm),
               f"mean over the {len(names)} sequences", True)
        ax.set_xlabel(label)
        ax.set_ylabel("lower-body MPJPE (mm)")
        if k == 0:
            ax.legend(fontsize=8)
    for j, name in enumerate(names):
        ax = fig.add_subplot(grid[1, j])
        rs = [r for r in runs if r.sequence == name]
        d = next(r for r in rs if r.method == "deterministic")
        pts = {m: [(r.seconds, r.mpjpe_mm, r.setting) for r in rs if r.method == m] for m in STYLE}
        dm = next((r for r in rs if r.method == "deterministic-mm"), None)
        _panel(ax, pts, (d.seconds, d.mpjpe_mm), None if dm is None else (dm.seconds, dm.mpjpe_mm), name, False)
        ax.set_xlabel("wall time (s)")
        if j == 0:
            ax.set_ylabel("lower-body MPJPE (mm)")
    fig.suptitle("Deterministic tracker against particle filters: same clouds, same objective (Eq. 4), "
                 "same initialisation", fontsize=11)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.partial{path.suffix}")
    fig.savefig(tmp, dpi=100)
    plt.close(fig)
    os.replace(tmp, path)


def write_readme(block: str) -> None:
    """Replace the text between the markers in benchmarks/README.md (append a section if they are absent)."""
    text = README.read_text(encoding="utf-8")
    if BEGIN in text and END in text:
        head, rest = text.split(BEGIN, 1)
        _, tail = rest.split(END, 1)
        text = f"{head}{BEGIN}\n{block}\n{END}{tail}"
    else:
        text = text.rstrip("\n") + f"\n\n## Particle-filter baselines (§4.4)\n\n{BEGIN}\n{block}\n{END}\n"
    tmp = README.with_name(f".{README.name}.partial")
    tmp.write_text(text, encoding="utf-8")
    os.replace(tmp, README)


def _ints(text: str) -> list[int]:
    return [int(v) for v in text.split(",") if v.strip()]


def report(runs: list[Run], meta: dict, *, write: bool) -> None:
    """Print the table and the lines; with ``write``, the README block and the plot too."""
    names = meta["sequences"]
    summary = summarise(runs, names)
    table = summary_table(summary, names)
    per_sequence = per_sequence_lines(runs, names)
    line = cost_ratio_line(summary)
    print()
    print(table)
    print()
    print("\n".join(per_sequence))
    print(f"\nwhole run {meta['minutes']:.1f} min; load average {meta['load'][0]:.1f} at the start, "
          f"{meta['load'][1]:.1f} at the end")
    if write:
        block = (f"Latest full run ({meta['date']}; {meta['minutes']:.0f} min in all; load average "
                 f"{meta['load'][0]:.1f} → {meta['load'][1]:.1f}). Sequences: "
                 + ", ".join(f"{n} ({f} frames)" for n, f in zip(names, meta["frames"], strict=True))
                 + f". Cost per call in evaluations (one = attach + F at {UNIT_POINTS} points, "
                 f"{meta['unit_ms']:.2f} ms): "
                 f"{meta['ratios']}. Errors are means over the sequences; evaluations and times are sums.\n\n"
                 f"{table}\n\nSequence by sequence (the same rule):\n\n"
                 + "\n".join(f"- {t}" for t in per_sequence)
                 + f"\n\n![error against cost](../docs/img/compare.png)\n\n```\n{line}\n```")
        write_readme(block)
        plot(runs, summary, names, PLOT)
        print(f"wrote {README.relative_to(ROOT)} and {PLOT.relative_to(ROOT)}")
    print(line)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="smoke run: 8 frames per sequence, small counts")
    parser.add_argument("--cache", type=Path, help="folder kept between runs (synth sequences, clouds, results)")
    parser.add_argument("--no-write", action="store_true", help="print only (no README block, no plot)")
    parser.add_argument("--replot", type=Path, metavar="JSON",
                        help="only report the results saved by an earlier run (CACHE/compare_runs.json)")
    parser.add_argument("--condensation", type=_ints, help="CONDENSATION particle counts (comma-separated)")
    parser.add_argument("--annealed", type=_ints, help="annealed-filter particle counts (comma-separated)")
    parser.add_argument("--layers", type=int, default=5, help="annealing layers (default 5)")
    args = parser.parse_args()
    write = not args.quick and not args.no_write
    if args.replot is not None:
        saved = json.loads(args.replot.read_text())
        report([Run(**{**r, "counts": tuple(r["counts"])}) for r in saved["runs"]], saved["meta"], write=write)
        return
    quick = args.quick
    cond = args.condensation or ([30, 100] if quick else [100, 300, 1000, 3000])
    ann = args.annealed or ([10, 30] if quick else [20, 60, 200, 600])
    layers = 3 if quick and args.layers == 5 else args.layers
    started = time.perf_counter()
    load_start = os.getloadavg()[0]
    with contextlib.ExitStack() as stack:
        cache = args.cache or Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="strider-compare-")))
        cache.mkdir(parents=True, exist_ok=True)
        seqs = sequences(cache, 8 if quick else None)
    model = load_motion_model("multi")
    print(f"sequences: {', '.join(f'{s.name} ({len(s.clouds)} frames)' for s in seqs)}", flush=True)
    runs: list[Run] = []
    cost: CostModel | None = None
    for seq in seqs:
        run, track, log = run_method("deterministic", 0, 0, seq, model, None)
        if cost is None:
            cost = measure_costs(track, seq.clouds, model, len(seq.clouds) // 2)
            print(f"cost per call relative to one evaluation (attach + F, {UNIT_POINTS} points; "
                  f"{cost.unit_ms:.2f} ms): " + ", ".join(f"{k} {cost.ratio(i):.2f}" for i, k in enumerate(KINDS)),
                  flush=True)
        runs.append(replace(run, evaluations=log.evaluations(cost)))
        jobs = ([("deterministic-mm", 0, 0)] + [("condensation", p, 1) for p in cond]
                + [("annealed", p, layers) for p in ann])
        for method, p, k in jobs:
            runs.append(run_method(method, p, k, seq, model, cost)[0])
        for r in runs[-1 - len(jobs):]:
            print(f"  {seq.name:18s} {r.method:13s} {r.setting:>8s}  MPJPE-lower {r.mpjpe_mm:6.1f} mm  "
                  f"knee {r.knee_deg:5.1f}°  swaps {r.swaps:2d}  evaluations {r.evaluations:9.0f}  "
                  f"calls {'/'.join(map(str, r.counts))}  {r.seconds:7.1f} s  CPU {r.cpu_seconds:7.1f} s", flush=True)
    assert cost is not None
    meta = {"sequences": [s.name for s in seqs], "frames": [len(s.clouds) for s in seqs],
            "date": datetime.date.today().isoformat(), "minutes": (time.perf_counter() - started) / 60,
            "load": (load_start, os.getloadavg()[0]), "unit_ms": cost.unit_ms,
            "ratios": ", ".join(f"{k} {cost.ratio(i):.2f}" for i, k in enumerate(KINDS))}
    if args.cache is not None:
        (args.cache / "compare_runs.json").write_text(
            json.dumps({"meta": meta, "runs": [r.__dict__ for r in runs]}, indent=1))
    report(runs, meta, write=write)


if __name__ == "__main__":
    main()
