"""``strider model``: build, inspect, plot, score and cross-validate PCA motion models (paper §3.2).

Activity of a clip, for ``build``, ``score`` and ``loso``: ``--walk CLIPS…`` / ``--run CLIPS…`` name it
directly; otherwise the label file (``--labels FILE``, lines ``CLIP ACTIVITY``, paths relative to the
file; default: the shipped ``tracking/data/mocap/labels.txt``) gives it; a clip in neither is taken as
``walk``. A folder given as a clip stands for every ``.bvh`` file below it. With no clips at all, every
clip of the label file is used.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from stereo.errors import InputError

ACTIVITY_HELP = (
    "Activity of each clip: --walk CLIPS... / --run CLIPS... name it directly; otherwise the label file "
    "(--labels FILE: lines 'CLIP ACTIVITY', '#' comments, paths relative to the file; default: the shipped "
    "tracking/data/mocap/labels.txt) gives it; a clip in neither counts as walk. A folder stands for every "
    ".bvh file below it; with no clips at all, every clip of the label file is used. Models 'walk', 'run' "
    "and 'multi' are the shipped ones."
)


def register(subparsers) -> None:
    p = subparsers.add_parser("model", help="build, inspect, plot and score PCA motion models",
                              description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="model_command", metavar="ACTION")

    def clip_args(q: argparse.ArgumentParser) -> None:
        q.add_argument("clips", nargs="*", metavar="CLIPS", help="BVH clips or folders of clips")
        q.add_argument("--labels", metavar="FILE", help="label file: lines 'CLIP ACTIVITY'")
        q.add_argument("--walk", nargs="+", metavar="CLIP", default=[], help="clips of walking")
        q.add_argument("--run", nargs="+", metavar="CLIP", default=[], help="clips of running")
        q.add_argument("--only", metavar="ACTIVITY", help="keep only the clips of this activity (e.g. walk)")
        q.add_argument("--no-mirror", action="store_true",
                       help="do not mirror right-foot cycles into left-foot ones")

    b = sub.add_parser("build", help="cut clips into gait cycles and build a model (PCA, Eq. 5)",
                       description="Cut mocap clips into gait cycles (left heel strike to left heel strike), "
                       "resample each to N samples by slerp and build a PCA motion model. " + ACTIVITY_HELP)
    clip_args(b)
    b.add_argument("-o", "--output", required=True, metavar="MODEL.npz", help="model file to write")
    b.add_argument("--sigma", type=float, default=0.9, help="fraction of the database to keep (Eq. 5; 0.9)")
    b.add_argument("--samples", type=int, default=None, help="samples per cycle (default 64)")
    b.add_argument("-q", "--quiet", action="store_true", help="do not print the cycles found per clip")
    b.set_defaults(func=run_build)

    i = sub.add_parser("info", help="components kept, the σ table, cycles per subject and activity")
    i.add_argument("model", metavar="MODEL", help="model file, or walk / run / multi")
    i.add_argument("--dofs", action="store_true", help="also list the degrees of freedom")
    i.set_defaults(func=run_info)

    pl = sub.add_parser("plot", help="PNGs of Fig. 1b (coefficients), 1c (σ) and 4 (knee eigenvectors)")
    pl.add_argument("model", metavar="MODEL", help="model file, or walk / run / multi")
    pl.add_argument("-o", "--output", required=True, metavar="DIR", help="folder for the PNGs")
    pl.set_defaults(func=run_plot)

    s = sub.add_parser("score", help="project clips' cycles on a model: activity found, RMS error",
                       description="Cut clips into cycles, project each on the model and print one line per "
                       "cycle (clip, cycle, activity found, RMS reconstruction error in degrees), then "
                       "'cycles N  activity-accuracy A  rms D deg'. " + ACTIVITY_HELP)
    clip_args(s)
    s.add_argument("--model", default="multi", metavar="MODEL", help="model file, or walk / run / multi "
                   "(default multi)")
    s.set_defaults(func=run_score)

    lo = sub.add_parser("loso", help="leave-one-subject-out table: reconstruction RMS and activity accuracy",
                        description="For each subject, build walking, running and multi-activity models from "
                        "the other subjects and score the subject's cycles. " + ACTIVITY_HELP)
    clip_args(lo)
    lo.add_argument("--sigma", type=float, default=0.9, help="fraction of the database to keep (0.9)")
    lo.set_defaults(func=run_loso)

    p.set_defaults(func=lambda args: (p.print_help(), 2)[1])


def _expand(clip: str) -> list[Path]:
    path = Path(clip)
    if path.is_dir():
        found = sorted(path.rglob("*.bvh"))
        if not found:
            raise InputError(f"{clip}: folder holds no .bvh clip")
        return [f.resolve() for f in found]
    if not path.exists():
        raise InputError(f"{clip}: no such clip")
    return [path.resolve()]


def labelled_clips(args: argparse.Namespace) -> list[tuple[Path, str]]:
    """The (clip path, activity) pairs the arguments name (module docstring)."""
    from tracking.model_files import MOCAP_LABELS, read_labels

    labels_file = Path(args.labels) if args.labels else MOCAP_LABELS
    labels = {p: a for p, a in read_labels(labels_file)}
    explicit: dict[Path, str] = {}
    for activity, clips in (("walk", args.walk), ("run", args.run)):
        for c in clips:
            for p in _expand(c):
                explicit[p] = activity
    out: dict[Path, str] = {}
    if not args.clips and not explicit:
        if not labels:
            raise InputError(f"{labels_file}: the label file lists no clip")
        for p, a in labels.items():
            if not p.exists():
                raise InputError(f"{labels_file}: clip {p} does not exist")
            out[p] = a
        return _only(list(out.items()), args)
    for c in args.clips:
        for p in _expand(c):
            out[p] = explicit.get(p, labels.get(p, "walk"))
    out.update(explicit)
    return _only(list(out.items()), args)


def _only(pairs: list[tuple[Path, str]], args: argparse.Namespace) -> list[tuple[Path, str]]:
    if not getattr(args, "only", None):
        return pairs
    kept = [(p, a) for p, a in pairs if a == args.only]
    if not kept:
        raise InputError(f"--only {args.only}: no clip has that activity")
    return kept


def _cycles(args: argparse.Namespace, samples: int):
    from tracking.cycles import cycles_from_clips

    return cycles_from_clips(labelled_clips(args), samples=samples, mirror=not args.no_mirror)


def run_build(args: argparse.Namespace) -> int:
    from tracking.cycles import DEFAULT_SAMPLES, all_cycles, check_samples, cycle_report
    from tracking.motion_model import build_motion_model, save_motion_model

    samples = check_samples(args.samples) if args.samples is not None else DEFAULT_SAMPLES
    if not 0.0 < args.sigma <= 1.0:
        raise InputError(f"--sigma must be in (0, 1], found {args.sigma}")
    out = Path(args.output)
    if not out.parent.is_dir():
        raise InputError(f"{out.parent}: output folder does not exist")
    clips = _cycles(args, samples)
    if not args.quiet:
        print(cycle_report(clips))
    cycles = all_cycles(clips)
    model = build_motion_model(cycles, sigma=args.sigma)
    save_motion_model(out, model)
    subjects = sorted(set(model.cycle_subject))
    print(f"wrote {out}: {model.n_components} components (sigma {model.explained()[model.n_components - 1]:.3f}"
          f" >= {args.sigma:g}) from {model.n_cycles} cycles of {len(subjects)} subjects, "
          f"activities {', '.join(model.activities)}")
    return 0


def run_info(args: argparse.Namespace) -> int:
    import numpy as np

    from tracking.model_files import resolve_model
    from tracking.motion_model import load_motion_model

    model = load_motion_model(args.model)
    explained = model.explained()
    print(f"model {resolve_model(args.model)}  format {model.format_version}")
    joints = list(dict.fromkeys(model.dof_joints))
    print(f"dofs {model.n_dofs} ({len(joints)} joints)  samples {model.samples} per cycle  "
          f"activities {', '.join(model.activities)}")
    print(f"components {model.n_components} of {len(model.eigenvalues)} at sigma {model.sigma:g} "
          f"(reached {explained[model.n_components - 1]:.3f})")
    print("sigma by number of components:")
    shown = min(len(explained), max(10, model.n_components))
    for m in range(shown):
        mark = "  <- kept" if m + 1 == model.n_components else ""
        print(f"  {m + 1:3d}  {explained[m]:.3f}  (eigenvalue {model.eigenvalues[m]:.4g} rad^2){mark}")
    print("cycles per subject and activity (duration s, speed m/s, means):")
    subj = np.array(model.cycle_subject)
    act = np.array(model.cycle_activity)
    for s in sorted(set(model.cycle_subject)):
        for a in model.activities:
            sel = (subj == s) & (act == a)
            if sel.any():
                print(f"  subject {s:4s} {a:5s} {int(sel.sum()):4d} cycles  duration "
                      f"{model.cycle_duration_s[sel].mean():.2f}  speed {model.cycle_speed_mps[sel].mean():.2f}  "
                      f"leg {model.cycle_leg_length_m[sel].mean():.3f} m")
    print(f"  total {model.n_cycles} cycles from {len(set(model.cycle_clip))} clips")
    if args.dofs:
        print("dofs: " + " ".join(model.dof_names))
    return 0


def run_plot(args: argparse.Namespace) -> int:
    from app import model_plots
    from tracking.model_files import resolve_model
    from tracking.motion_model import load_motion_model

    model = load_motion_model(args.model)
    folder = Path(args.output)
    folder.mkdir(parents=True, exist_ok=True)
    stem = resolve_model(args.model).stem
    for path in model_plots.plot_all(model, folder, stem):
        print(f"wrote {path}")
    return 0


def run_score(args: argparse.Namespace) -> int:
    from tracking.cycles import all_cycles
    from tracking.model_eval import accuracy, pooled_rms_deg, score_cycles
    from tracking.motion_model import load_motion_model

    model = load_motion_model(args.model)
    clips = _cycles(args, model.samples)
    cycles = all_cycles(clips)
    if not cycles:
        raise InputError("no complete gait cycle in the clips given")
    scores = score_cycles(model, cycles)
    for s in scores:
        print(f"{s.clip}  {s.label}  {s.found}  {s.rms_deg:.2f} deg")
    print(f"cycles {len(scores)}  activity-accuracy {accuracy(scores):.3f}  rms {pooled_rms_deg(scores):.2f} deg")
    return 0


def run_loso(args: argparse.Namespace) -> int:
    from tracking.cycles import DEFAULT_SAMPLES, all_cycles
    from tracking.model_eval import leave_one_subject_out, loso_table

    if not 0.0 < args.sigma <= 1.0:
        raise InputError(f"--sigma must be in (0, 1], found {args.sigma}")
    cycles = all_cycles(_cycles(args, DEFAULT_SAMPLES))
    if len({c.subject for c in cycles}) < 2:
        raise InputError("leave-one-subject-out needs cycles of at least two subjects")
    rows = leave_one_subject_out(cycles, sigma=args.sigma)
    print(loso_table(rows, args.sigma))
    sys.stdout.flush()
    return 0
