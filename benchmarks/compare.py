"""The cost comparison of §4.4, measured: the deterministic tracker against CONDENSATION and the annealed
particle filter (tracking/particle.py) on the same stereo sequences, all with the same objective Eq. 4.

Run: .venv/bin/python benchmarks/compare.py [--quick] [--cache DIR] [--no-write]
     [--condensation 100,300,...] [--annealed 20,60,...] [--layers K]

Sequences: sample_data/walk and sample_data/run, and two ``strider synth`` sequences of other shipped
clips (CMU 08_03, a walk of subject 08; CMU 16_35, a run of subject 16) generated into a temporary
folder (or ``--cache DIR``, which also keeps the clouds for reruns). Each sequence's stereo clouds are
computed once (``app.pipeline.compute_clouds``); every method then tracks the same clouds with the same
``TrackerOptions`` (viewpoint = camera 0's centre, 1 500 points per frame, seed 0). Errors are against
truth/joints.csv: lower-body MPJPE (hips, knees, ankles) and knee-flexion RMSE (tracking.metrics).

Counting evaluations. ``BodyModel.attach`` (Eq. 3), ``residuals`` (Eq. 4 with the attachment held) and
``residuals_and_jacobian`` are wrapped at class level, so every call of every method is recorded with
its point count — initialisation (shared by all methods), the Levenberg–Marquardt steps, the
particles and the final residuals of ``assemble_track`` alike. One **evaluation** is what a particle
costs: Eq. 4 over one frame's 1 500 points with its attachment (attach + residuals). Other calls count
by their measured cost relative to that, from a linear model a + b·n per kind fitted to timings at
n = 300 and 1 500 points on a real frame of the walk (so the LM's residuals-only trial step counts about
0.15, a Jacobian over G or over the 48 model DOFs its own ratio, the initialisation's 300-point searches
their share). The ratios are printed with the results. Wall time is per tracking run (stereo excluded),
on the shared 2-core machine; the load average is printed too.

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
from tracking.body import BodyModel  # noqa: E402
from tracking.metrics import evaluate  # noqa: E402
from tracking.motion_model import MotionModel, load_motion_model  # noqa: E402
from tracking.particle import track_annealed, track_condensation  # noqa: E402
from tracking.problem import model_dofs  # noqa: E402
from tracking.tracker import Track, TrackerOptions, track_sequence  # noqa: E402

README = ROOT / "benchmarks" / "README.md"
PLOT = ROOT / "docs" / "img" / "compare.png"
BEGIN, END = "<!-- compare:begin -->", "<!-- compare:end -->"
SYNTH = (  # name, clip, extra strider synth arguments
    ("synth 08_03 walk", "tracking/data/mocap/08/08_03.bvh", ["--seed", "4", "--heading", "-45", "--distance", "4"]),
    ("synth 16_35 run", "tracking/data/mocap/16/16_35.bvh", ["--seed", "5", "--heading", "-20", "--distance", "5"]),
)
KINDS = ("attach", "F", "F+J(G)", "F+J(θ)")


# ------------------------------------------------------------------ counting
class CallLog:
    """While active, records (kind, points) of every BodyModel.attach / residuals / residuals_and_jacobian."""

    def __init__(self) -> None:
        self.calls: list[tuple[int, int]] = []
        self._saved: dict[str, object] = {}

    def __enter__(self) -> CallLog:
        log = self.calls
        attach, residuals, jac = BodyModel.attach, BodyModel.residuals, BodyModel.residuals_and_jacobian

        def attach_w(body, g, a, points, **kw):
            log.append((0, len(points)))
            return attach(body, g, a, points, **kw)

        def residuals_w(body, g, a, points, attachment, weights=None):
            log.append((1, int(np.count_nonzero(np.asarray(attachment) >= 0))))
            return residuals(body, g, a, points, attachment, weights)

        def jac_w(body, g, a, points, attachment, dofs, weights=None):
            log.append((3 if len(dofs) else 2, int(np.count_nonzero(np.asarray(attachment) >= 0))))
            return jac(body, g, a, points, attachment, dofs, weights)

        self._saved = {"attach": attach, "residuals": residuals, "residuals_and_jacobian": jac}
        BodyModel.attach, BodyModel.residuals, BodyModel.residuals_and_jacobian = attach_w, residuals_w, jac_w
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
    """ms per call = a + b·n for each kind (4,), and the cost of one evaluation (attach + F at 1 500)."""

    a: np.ndarray
    b: np.ndarray
    unit_ms: float

    def ratio(self, kind: int, n: int = 1500) -> float:
        return float((self.a[kind] + self.b[kind] * n) / self.unit_ms)


def _best_ms(fn, repeat: int = 7) -> float:
    t0 = time.perf_counter()
    fn()
    calls = max(1, int(0.05 / max(time.perf_counter() - t0, 1e-6)))
    best = np.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        for _ in range(calls):
            fn()
        best = min(best, (time.perf_counter() - t0) / calls)
    return 1e3 * best


def measure_costs(track: Track, clouds: list[np.ndarray], model: MotionModel, frame: int) -> CostModel:
    """Time the four kinds at 300 and 1 500 points on ``frame`` of a tracked sequence (its own pose)."""
    body = BodyModel(track.skeleton)
    g, a = track.global_poses[frame], track.joint_angles[frame]
    points = np.asarray(clouds[frame], dtype=float)
    rng = np.random.default_rng(0)
    dofs = model_dofs(model, body.skeleton)
    ms = np.zeros((2, len(KINDS)))
    sizes = (300, 1500)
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

    npz = cache / (name.replace(" ", "_") + ".npz")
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


def sequences(cache: Path, frames: int | None, synth_frames: int) -> list[Sequence]:
    from app.cli import main as strider

    out = [_load_sequence("walk", ROOT / "sample_data" / "walk", cache, frames),
           _load_sequence("run", ROOT / "sample_data" / "run", cache, frames)]
    for name, clip, extra in SYNTH:
        folder = cache / name.replace(" ", "_")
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
    method: str            # "deterministic", "condensation", "annealed"
    setting: str           # "", "P", "PxK"
    sequence: str
    mpjpe_mm: float
    knee_deg: float
    swaps: int
    evaluations: float
    counts: tuple[int, ...]
    seconds: float


def run_method(method: str, particles: int, layers: int, seq: Sequence, model: MotionModel,
               cost: CostModel | None) -> tuple[Run, Track, CallLog]:
    options = TrackerOptions(viewpoint=seq.viewpoint, seed=0)
    with CallLog() as log:
        clock = time.perf_counter()
        if method == "deterministic":
            track = track_sequence(seq.clouds, seq.fps, model, options)
        elif method == "condensation":
            track = track_condensation(seq.clouds, seq.fps, model, options, particles=particles)
        else:
            track = track_annealed(seq.clouds, seq.fps, model, options, particles=particles, layers=layers)
        seconds = time.perf_counter() - clock
    ev = evaluate(track.joint_positions, track.skeleton.names, seq.truth, seq.truth_names)
    setting = "" if method == "deterministic" else (f"{particles}" if method == "condensation"
                                                    else f"{particles}x{layers}")
    run = Run(method, setting, seq.name, 1e3 * ev.mpjpe_lower, float(np.rad2deg(ev.knee_rmse)), ev.swaps,
              log.evaluations(cost) if cost is not None else np.nan, tuple(int(c) for c in log.counts()), seconds)
    return run, track, log


@dataclass(frozen=True)
class Summary:
    method: str
    setting: str
    mpjpe_mm: float
    knee_deg: float
    swaps: int
    evaluations: float
    seconds: float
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
                           tuple(r.mpjpe_mm for r in sel)))
    return out


def cost_ratio_line(summary: list[Summary]) -> str:
    det = next(s for s in summary if s.method == "deterministic")
    filters = [s for s in summary if s.method != "deterministic"]
    e_ratio = np.array([s.evaluations / det.evaluations for s in filters])
    w_ratio = np.array([s.seconds / det.seconds for s in filters])
    matched = np.array([s.mpjpe_mm <= det.mpjpe_mm for s in filters]) & (w_ratio <= 100)
    m = det.mpjpe_mm
    if np.any(matched):
        return (f"cost-ratio evaluations {e_ratio[matched].min():.1f}  time {w_ratio[matched].min():.1f}  "
                f"at matched error {m:.1f} mm")
    n_e = min(e_ratio.max(), 100.0) if w_ratio.max() <= 100 else e_ratio[w_ratio <= 100].max(initial=0.0)
    n_w = min(w_ratio.max(), 100.0)
    return f"cost-ratio evaluations never within {n_e:.0f}×  time never within {n_w:.0f}×  at matched error {m:.1f} mm"


# ------------------------------------------------------------------ output
def _label(s: Summary) -> str:
    if s.method == "deterministic":
        return "deterministic (variable style)"
    return f"{s.method} {s.setting}" + (" particles" if s.method == "condensation" else " particles × layers")


def summary_table(summary: list[Summary], names: list[str]) -> str:
    det = next(s for s in summary if s.method == "deterministic")
    head = ("| method | evaluations | × det | time (s) | × det | lower-body MPJPE (mm) | knee RMSE (°) | swaps | "
            + " | ".join(f"{n} (mm)" for n in names) + " |")
    rule = "|---|" + "---:|" * (7 + len(names))
    rows = [head, rule]
    for s in summary:
        rows.append(f"| {_label(s)} | {s.evaluations:,.0f} | {s.evaluations / det.evaluations:.1f} | "
                    f"{s.seconds:.0f} | {s.seconds / det.seconds:.1f} | {s.mpjpe_mm:.1f} | {s.knee_deg:.1f} | "
                    f"{s.swaps} | " + " | ".join(f"{v:.1f}" for v in s.per_sequence_mm) + " |")
    return "\n".join(rows)


def plot(summary: list[Summary], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    det = next(s for s in summary if s.method == "deterministic")
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2), sharey=True)
    for ax, key, label in ((axes[0], "seconds", "wall time over the sequences (s, log)"),
                           (axes[1], "evaluations", "evaluations of Eq. 4 over the sequences (log)")):
        for method, style in (("condensation", "o-"), ("annealed", "s-")):
            ss = [s for s in summary if s.method == method]
            if not ss:
                continue
            xs = [getattr(s, key) for s in ss]
            ax.plot(xs, [s.mpjpe_mm for s in ss], style, label=f"{method}")
            for s, x in zip(ss, xs, strict=True):
                ax.annotate(s.setting, (x, s.mpjpe_mm), textcoords="offset points", xytext=(4, 4), fontsize=8)
        ax.plot([getattr(det, key)], [det.mpjpe_mm], "k*", markersize=14, label="deterministic")
        ax.axhline(det.mpjpe_mm, color="k", lw=0.8, ls="--")
        ax.set_xscale("log")
        ax.set_xlabel(label)
        ax.grid(True, which="both", alpha=0.3)
    axes[0].set_ylabel("lower-body MPJPE, mean over sequences (mm)")
    axes[0].legend()
    fig.suptitle("Deterministic tracker vs particle filters on the same clouds and objective (Eq. 4)")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.partial{path.suffix}")
    fig.savefig(tmp, dpi=110)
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


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="smoke run: 8 frames per sequence, small counts")
    parser.add_argument("--cache", type=Path, help="folder kept between runs (synth sequences, clouds)")
    parser.add_argument("--no-write", action="store_true", help="print only (no README block, no plot)")
    parser.add_argument("--condensation", type=_ints, help="CONDENSATION particle counts (comma-separated)")
    parser.add_argument("--annealed", type=_ints, help="annealed-filter particle counts (comma-separated)")
    parser.add_argument("--layers", type=int, default=5, help="annealing layers (default 5)")
    args = parser.parse_args()
    quick = args.quick
    cond = args.condensation or ([30, 100] if quick else [100, 300, 1000, 3000])
    ann = args.annealed or ([10, 30] if quick else [20, 60, 200, 600])
    layers = 3 if quick and args.layers == 5 else args.layers
    started = time.perf_counter()
    load_start = os.getloadavg()[0]
    with contextlib.ExitStack() as stack:
        cache = args.cache or Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="strider-compare-")))
        cache.mkdir(parents=True, exist_ok=True)
        seqs = sequences(cache, 8 if quick else None, 8 if quick else 20)
    names = [s.name for s in seqs]
    model = load_motion_model("multi")
    print(f"sequences: {', '.join(f'{s.name} ({len(s.clouds)} frames)' for s in seqs)}", flush=True)
    runs: list[Run] = []
    cost: CostModel | None = None
    for seq in seqs:
        run, track, log = run_method("deterministic", 0, 0, seq, model, None)
        if cost is None:
            cost = measure_costs(track, seq.clouds, model, len(seq.clouds) // 2)
            print("cost per call relative to one evaluation (attach + F, 1 500 points; "
                  f"{cost.unit_ms:.2f} ms): " + ", ".join(f"{k} {cost.ratio(i):.2f}" for i, k in enumerate(KINDS)),
                  flush=True)
        runs.append(replace(run, evaluations=log.evaluations(cost)))
        jobs = [("condensation", p, 1) for p in cond] + [("annealed", p, layers) for p in ann]
        for method, p, k in jobs:
            runs.append(run_method(method, p, k, seq, model, cost)[0])
        for r in runs[-1 - len(jobs):]:
            print(f"  {seq.name:18s} {r.method:13s} {r.setting:>8s}  MPJPE-lower {r.mpjpe_mm:6.1f} mm  "
                  f"knee {r.knee_deg:5.1f}°  swaps {r.swaps:2d}  evaluations {r.evaluations:9.0f}  "
                  f"calls {'/'.join(map(str, r.counts))}  {r.seconds:7.1f} s", flush=True)
    summary = summarise(runs, names)
    table = summary_table(summary, names)
    line = cost_ratio_line(summary)
    elapsed = time.perf_counter() - started
    load = (load_start, os.getloadavg()[0])
    print()
    print(table)
    print(f"\nwhole run {elapsed / 60:.1f} min; load average {load[0]:.1f} at the start, {load[1]:.1f} at the end")
    if not quick and not args.no_write:
        assert cost is not None
        stamp = datetime.date.today().isoformat()
        ratios = ", ".join(f"{k} {cost.ratio(i):.2f}" for i, k in enumerate(KINDS))
        block = (f"Latest full run ({stamp}; {elapsed / 60:.0f} min in all; load average {load[0]:.1f} → "
                 f"{load[1]:.1f}). Sequences: " + ", ".join(f"{s.name} ({len(s.clouds)} frames)" for s in seqs)
                 + f". Cost per call in evaluations (one = attach + F at 1 500 points, {cost.unit_ms:.2f} ms): "
                 f"{ratios}. Errors are means over the sequences, evaluations and times sums.\n\n{table}\n\n"
                 f"![error against cost](../docs/img/compare.png)\n\n```\n{line}\n```")
        write_readme(block)
        plot(summary, PLOT)
        print(f"wrote {README.relative_to(ROOT)} and {PLOT.relative_to(ROOT)}")
    print(line)


if __name__ == "__main__":
    main()
