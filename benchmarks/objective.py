"""Cost of the objective of Eq. 4 (residuals alone) against residuals + analytic Jacobian, per frame.

Run: .venv/bin/python benchmarks/objective.py [--repeat R]

One frame of CMU clip 07_01 (walking), the default body, N points sampled on the skin plus 1 cm of noise,
attached once (Eq. 3). F = ``BodyModel.residuals``; F+J = ``BodyModel.residuals_and_jacobian`` (and
F+JᵀJ moments = ``BodyModel.normal_statistics``, what the tracker's normal equations use) with all
the DOFs that move a body part: the 6 of the global pose and the 3 Euler angles of each of the 22 joints
that carry a part or are an ancestor of one (66), 72 in all. Both calls include forward kinematics.
Attachment (Eq. 3) of 1500 of those points: ``attach`` alone, ``attach`` then ``residuals`` (two calls) and
the fused ``attach_and_residuals``; and uncached forward kinematics (``BodyModel._kinematics_uncached``) of
one pose. The calls on one pose reuse its cached kinematics, as the tracker's do.
Each figure is the best of R batches of calls (a batch lasts about 0.1 s), in milliseconds per call.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

from tracking.body import BodyModel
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
    kin_ms = per_call_ms(lambda: body._kinematics_uncached(g, a), args.repeat)
    print(f"kinematics (uncached): {1e3 * kin_ms:.1f} µs")
    t0 = time.perf_counter()
    mesh = body.skin_mesh(g, a, voxel_m=0.01)
    print(f"skin mesh at 1 cm: {1e3 * (time.perf_counter() - t0):.0f} ms "
          f"({len(mesh.vertices)} vertices, {len(mesh.triangles)} triangles)")


if __name__ == "__main__":
    main()
