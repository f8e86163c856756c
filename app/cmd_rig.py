"""`strider rig convert IN OUT` and `strider rig show IN`: rig files between rig.yaml, EasyMocap and COLMAP.

Formats (stereo.rig_formats): ``rig.yaml`` (or an input folder holding one); EasyMocap ``intri.yml`` +
``extri.yml`` (their folder or either file); a COLMAP text model folder (``cameras.txt``, ``images.txt``,
``rigs.txt``, ``frames.txt``). The output format comes from OUT's name (``*.yaml``, ``intri.yml``) or --to.
"""

from __future__ import annotations

import argparse
from pathlib import Path


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("rig", help="convert or inspect rig (camera calibration) files",
                       description="Convert rig files between rig.yaml, EasyMocap and COLMAP text, or show one.")
    rig_sub = p.add_subparsers(dest="rig_command", metavar="ACTION")
    c = rig_sub.add_parser("convert", help="convert IN to OUT (formats: yaml, easymocap, colmap)",
                           description="Read a rig in any supported format and write it in another. Values "
                           "survive a round trip exactly (rotations to ~1e-15).")
    c.add_argument("input", type=Path, metavar="IN", help="rig.yaml, an input folder, intri.yml/extri.yml or "
                   "their folder, or a COLMAP text model folder")
    c.add_argument("output", type=Path, metavar="OUT", help="output file (.yaml) or folder")
    c.add_argument("--to", choices=("yaml", "easymocap", "colmap"), help="output format (default: from OUT's name)")
    c.add_argument("--fps", type=float, help="frame rate, when IN has none (EasyMocap, foreign COLMAP models)")
    c.add_argument("--size", metavar="WxH", help="image size, when IN has none (EasyMocap), e.g. 640x480")
    c.add_argument("--overwrite", action="store_true", help="replace OUT if it exists")
    c.set_defaults(func=run_convert)
    s = rig_sub.add_parser("show", help="print the cameras of a rig file")
    s.add_argument("input", type=Path, metavar="IN", help="a rig in any supported format")
    s.add_argument("--fps", type=float, help="frame rate, when IN has none")
    s.add_argument("--size", metavar="WxH", help="image size, when IN has none")
    s.set_defaults(func=run_show)
    p.set_defaults(func=lambda args: (p.print_help(), 2)[1])


def _size(text: str | None) -> tuple[int, int] | None:
    from stereo.errors import InputError

    if text is None:
        return None
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError as e:
        raise InputError(f"--size: expected WIDTHxHEIGHT (e.g. 640x480), found '{text}'") from e
    if w <= 0 or h <= 0:
        raise InputError(f"--size: width and height must be positive, found '{text}'")
    return w, h


def _fps(value: float | None) -> float | None:
    from stereo.errors import InputError

    if value is not None and not value > 0:
        raise InputError(f"--fps: must be positive, found {value}")
    return value


def run_convert(args: argparse.Namespace) -> int:
    from stereo.errors import InputError
    from stereo.rig_formats import output_format, read_rig, write_rig

    fmt = output_format(args.output, args.to)
    out = Path(args.output)
    targets = {"yaml": [out], "easymocap": [out / "intri.yml", out / "extri.yml"],
               "colmap": [out / "cameras.txt", out / "images.txt"]}[fmt]
    if fmt != "yaml" and out.name in ("intri.yml", "extri.yml", "cameras.txt", "images.txt"):
        targets = [out.parent / t.name for t in targets]
    if not args.overwrite and any(t.exists() for t in targets):
        raise InputError(f"{out}: output rig exists (use --overwrite to replace it)")
    rig = read_rig(args.input, fps=_fps(args.fps), size=_size(args.size))
    write_rig(out, rig, fmt)
    print(f"wrote {len(rig.cameras)} cameras ({', '.join(rig.names)}) as {fmt} to {out}")
    return 0


def run_show(args: argparse.Namespace) -> int:
    import numpy as np

    from stereo.rig_formats import read_rig

    rig = read_rig(args.input, fps=_fps(args.fps), size=_size(args.size))
    print(f"{args.input}: {len(rig.cameras)} cameras, {rig.fps:g} fps")
    ref = rig.cameras[0]
    for cam in rig.cameras:
        c = cam.center_world
        base = np.linalg.norm(c - ref.center_world)
        print(f"  {cam.name}: {cam.width}×{cam.height}  f=({cam.K[0, 0]:.1f}, {cam.K[1, 1]:.1f}) px  "
              f"c=({cam.K[0, 2]:.1f}, {cam.K[1, 2]:.1f})  k1={cam.dist[0]:+.4f}  centre=({c[0]:+.3f}, {c[1]:+.3f}, "
              f"{c[2]:+.3f}) m  baseline to {ref.name}: {base * 100:.1f} cm")
    return 0
