"""Cost of the objective of Eq. 4 (residuals alone) against residuals + analytic Jacobian, per frame.

Run: .venv/bin/python -P benchmarks/objective.py [--repeat R] [--frames T]

One frame of CMU clip 07_01 (walking), the default body, N points sampled on the skin plus 1 cm of noise,
attached once (Eq. 3). F = ``BodyModel.residuals``; F+J = ``BodyModel.residuals_and_jacobian`` (and
F+JᵀJ moments = ``BodyModel.normal_statistics``, what the tracker's normal equations use) with all
the DOFs that move a body part: the 6 of the global pose and the 3 Euler angles of each of the 22 joints
that carry a part or are an ancestor of one (66), 72 in all. Both calls include forward kinematics.
Attachment (Eq. 3) of 1500 of those points: ``attach`` alone, ``attach`` then ``residuals`` (two calls) and
the fused ``attach_and_residuals``; and uncached forward kinematics (``BodyModel._kinematics_uncached``) of
one pose. The calls on one pose reuse its cached kinematics, as the tracker's do.
Frames (``--frames T``, default 28, the sample walk's count): T perturbed poses of the clip, each with 3 000 (and
1 000) skin points plus 1 cm of noise, evaluated as a sequence problem does at each x — the merit's attachment
with costs (``attached_costs`` on ``FramePoints``), the residuals (``residuals_frames``) and the part moments
of the normal equations (``normal_statistics_frames``), each batched over all frames against one call per
frame (``attached_cost``, ``residuals``, ``normal_statistics`` in a loop); and the phase search's cost table
(``attached_cost_table``, 24 angle sets × T frames × 200 points) against one ``_attach_points`` per pair.
Line of sight: the three batched calls at 3 000 points with every point measured along its ray from a
camera 4 m in front of the first pose (``sight``, tracking/body.py "Residual along the line of sight")
against f − C, in the same process.
Each figure is the best of R batches of calls (a batch lasts about 0.1 s), in milliseconds per call.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

from tracking.body import BodyModel, FramePoints
from tracking.bvh import read_bvh
from tracking.model_files import MOCAP_DIR


def per_call_ms(fn, repeat: int, batch_s: float = 0.1) -> float:
    """Best over ``repeat`` batches (each about ``batch_s`` seconds) of the mean time of one call, in ms.
    Also the timer of ``benchmarks/compare.py``."""
    t0 = time.perf_counter()
    fn()
    calls = max(1, int(batch_s / max(time.perf_counter() - t0, 1e-6)))
    best = np.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        for _ in range(calls):
            fn()
        best = min(best, (time.perf_counter() - t0) / calls)
    return 1e3 * best


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeat", type=int, default=7, help="batches per figure (best is kept)")
    parser.add_argument("--frames", type=int, default=28, help="frames of the batched figures")
    args = parser.parse_args()
    # glibc serves a block above its mmap threshold with fresh pages (page faults on every call) and raises
    # that threshold when such a block is freed, so timings of MB-sized temporaries depend on what the
    # process freed before. Freeing one 30 MB block first gives every figure the steady state of a
    # long-running process, whatever the order of the measurements.
    del_me = np.ones(30 << 17)
    del del_me
    motion = read_bvh(MOCAP_DIR / "07" / "07_01.bvh")
    body = BodyModel(motion.skeleton)
    g, a = motion.global_poses()[60], motion.rotations[60]
    rng = np.random.default_rng(0)
    points, _ = body.sample_skin(g, a, 20_000, rng)
    points = points + rng.normal(scale=0.01, size=points.shape)
    dofs = body.relevant_dofs()
    threads = os.environ.get("OPENBLAS_NUM_THREADS", "unset")
    print(f"body: {len(body.part_names)} parts, {len(body.primitives.part)} primitives; "
          f"DOFs: 6 global + {len(dofs)} joint angles; OPENBLAS_NUM_THREADS={threads}")
    for n in (1000, 2000, 5000, 20_000):
        x = points[rng.permutation(len(points))[:n]]
        att = body.attach(g, a, x)
        f_ms = per_call_ms(lambda x=x, att=att: body.residuals(g, a, x, att), args.repeat)
        fj_ms = per_call_ms(lambda x=x, att=att: body.residuals_and_jacobian(g, a, x, att, dofs), args.repeat)
        ns_ms = per_call_ms(lambda x=x, att=att: body.normal_statistics(g, a, x, att, dofs), args.repeat)
        print(f"objective {n} points: F {f_ms:.3f} ms, F+J {fj_ms:.3f} ms, ratio {fj_ms / f_ms:.2f}, "
              f"F+JᵀJ moments {ns_ms:.3f} ms  ({np.count_nonzero(att >= 0)} attached)")
    x = points[rng.permutation(len(points))[:1500]]
    att_ms = per_call_ms(lambda: body.attach(g, a, x), args.repeat)
    two_ms = per_call_ms(lambda: body.residuals(g, a, x, body.attach(g, a, x)), args.repeat)
    line = f"attach 1500 points: {att_ms:.3f} ms, attach then residuals {two_ms:.3f} ms"
    if hasattr(body, "attach_and_residuals"):
        fused_ms = per_call_ms(lambda: body.attach_and_residuals(g, a, x), args.repeat)
        line += f", attach_and_residuals {fused_ms:.3f} ms"
    print(line)
    frames_figures(motion, body, args.frames, args.repeat)
    kin_ms = per_call_ms(lambda: body._kinematics_uncached(g, a), args.repeat)
    print(f"kinematics (uncached): {1e3 * kin_ms:.1f} µs")
    t0 = time.perf_counter()
    mesh = body.skin_mesh(g, a, voxel_m=0.01)
    print(f"skin mesh at 1 cm: {1e3 * (time.perf_counter() - t0):.0f} ms "
          f"({len(mesh.vertices)} vertices, {len(mesh.triangles)} triangles)")


def frames_line(body: BodyModel, g: np.ndarray, a: np.ndarray, clouds: list[np.ndarray], dofs: list,
                repeat: int) -> list[tuple[float, float]]:
    """(one call per frame, batched) ms of the merit, the residuals and the part moments over these frames."""
    n_frames = len(clouds)
    frames = FramePoints.of(clouds)
    body.prefetch_kinematics(g, a)
    attachment = body.attach_frames(g, a, frames)
    att = frames.split(attachment)
    pairs = ((lambda: body.attached_costs(g, a, frames, 0.1),
              lambda: [body.attached_cost(g[t], a[t], clouds[t], 0.1) for t in range(n_frames)]),
             (lambda: body.residuals_frames(g, a, frames, attachment),
              lambda: [body.residuals(g[t], a[t], clouds[t], att[t]) for t in range(n_frames)]),
             (lambda: body.normal_statistics_frames(g, a, frames, attachment, dofs),
              lambda: [body.normal_statistics(g[t], a[t], clouds[t], att[t], dofs) for t in range(n_frames)]))
    return [(per_call_ms(loop, repeat), per_call_ms(batched, repeat)) for batched, loop in pairs]


def sight_figures(body: BodyModel, g: np.ndarray, a: np.ndarray, clouds: list[np.ndarray], dofs: list,
                  repeat: int) -> None:
    """The batched merit, residuals and part moments with the residual along the line of sight against f − C
    (module docstring, "Line of sight"), ms per call and their ratio."""
    frames = FramePoints.of(clouds)
    sight = (g[0, :3] + np.array([0.0, -4.0, 0.3]), np.ones(len(frames.points), dtype=bool))
    body.prefetch_kinematics(g, a)
    plain = body.attach_frames(g, a, frames)
    inside = body.attach_frames(g, a, frames, prefer_inside=True)
    pairs = ((lambda: body.attached_costs(g, a, frames, 0.1), lambda: body.attached_costs(g, a, frames, 0.1, sight)),
             (lambda: body.residuals_frames(g, a, frames, plain),
              lambda: body.residuals_frames(g, a, frames, inside, sight)),
             (lambda: body.normal_statistics_frames(g, a, frames, plain, dofs),
              lambda: body.normal_statistics_frames(g, a, frames, inside, dofs, sight)))
    figures = [(per_call_ms(normal, repeat), per_call_ms(along, repeat)) for normal, along in pairs]
    print(f"{len(clouds)} frames × {len(clouds[0])} points along the line of sight (f − C → sight, ms): "
          + ", ".join(f"{name} {one:.2f} → {many:.2f} ({many / one:.2f}×)"
                      for name, (one, many) in zip(("merit", "residuals", "F+JᵀJ moments"), figures, strict=True)))


def frames_figures(motion, body: BodyModel, n_frames: int, repeat: int) -> None:
    """The T-frame figures (module docstring, "Frames"): batched against one call per frame, ms per call."""
    rng = np.random.default_rng(1)
    pick = rng.integers(len(motion.rotations), size=n_frames)
    g = motion.global_poses()[pick] + np.concatenate([rng.normal(scale=0.02, size=(n_frames, 3)),
                                                      rng.normal(scale=0.05, size=(n_frames, 3))], axis=1)
    a = motion.rotations[pick] + rng.normal(scale=0.05, size=motion.rotations[pick].shape)
    full = []
    for t in range(n_frames):
        points, _ = body.sample_skin(g[t], a[t], 3000, rng)
        full.append(points + rng.normal(scale=0.01, size=points.shape))
    dofs = body.relevant_dofs()
    for n in (1000, 3000):
        figures = frames_line(body, g, a, [c[:n] for c in full], dofs, repeat)
        print(f"{n_frames} frames × {n} points (per frame → batched, ms): "
              + ", ".join(f"{name} {one:.2f} → {many:.2f}"
                          for name, (one, many) in zip(("merit", "residuals", "F+JᵀJ moments"), figures, strict=True)))
    sight_figures(body, g, a, full, dofs, repeat)
    small = [c[:200] for c in full]
    angles = motion.rotations[np.linspace(0, len(motion.rotations) - 1, 24).astype(int)]
    rot, pos, _, _ = body._kinematics_many(np.zeros((len(angles), 6)), angles)
    coef, weights, root, centres = body._attach_form(rot, pos, 0.2)

    def table_loop():
        for t in range(n_frames):
            for k in range(len(angles)):
                body._attach_points(small[t], None, None, 0.2, form=(coef[k], weights, root[k], centres[k]))

    print(f"phase table {n_frames} frames × {len(angles)} angle sets × 200 points: "
          f"one attachment per pair {per_call_ms(table_loop, repeat):.1f} ms, "
          f"attached_cost_table {per_call_ms(lambda: body.attached_cost_table(g, angles, small, 0.2), repeat):.1f} ms")


if __name__ == "__main__":
    main()
