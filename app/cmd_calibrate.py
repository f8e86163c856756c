"""`strider calibrate BOARD_DIR -o rig.yaml --board SPEC`: the rig from synchronised images of a board.

BOARD_DIR holds one folder per camera (``<camera name>/*.png|jpg``, the same number of images in each,
matched by sorted file name; camera 0 is the first name in sorted order unless ``--cameras`` says otherwise).
Folders named ``background`` or ``truth`` and hidden ones are not cameras. The maths is in
:mod:`stereo.calibrate` and :mod:`stereo.board`; this module reads the folder, reports, and writes.
"""

from __future__ import annotations

import argparse
from pathlib import Path

NOT_CAMERAS = ("background", "truth")
HIGH_RMS_PX = 0.5  # a good calibration reprojects its corners to a few tenths of a pixel


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "calibrate", help="calibrate the rig (intrinsics, extrinsics) from images of a ChArUco board or chessboard",
        description="Detect the board's corners in every image (sub-pixel), calibrate each camera (k1 k2 p1 p2 k3), "
        "place cameras 1, 2, … relative to camera 0 from the views they share, refine everything jointly "
        "(bundle adjustment over every view), and write rig.yaml. Prints per camera the views used, the RMS "
        "reprojection error and its worst views, and the baselines.",
    )
    p.add_argument("board_dir", type=Path, metavar="BOARD_DIR", help="folder of <camera name>/ image folders")
    p.add_argument("-o", "--output", type=Path, required=True, metavar="RIG.yaml", help="the rig file to write")
    p.add_argument("--board", required=True, metavar="SPEC",
                   help="charuco:COLSxROWS:SQUARE_M:MARKER_M[:DICT] (squares, metres; DICT default DICT_4X4_50) "
                   "or chessboard:COLSxROWS:SQUARE_M")
    p.add_argument("--floor", type=int, default=None, metavar="IMAGE_INDEX",
                   help="the board lies on the floor in this image (0-based): it defines Z = 0, Z up; default: "
                   "camera 0's frame turned so that its y axis points down the world's Z")
    p.add_argument("--fps", type=float, default=14.0, help="frame rate written into rig.yaml (default 14)")
    p.add_argument("--cameras", default=None, metavar="A,B,C",
                   help="camera folders in rig order (default: every image folder, sorted by name)")
    p.add_argument("--min-views", type=int, default=5, metavar="N",
                   help="images in which each camera must find the board (default 5)")
    p.add_argument("--easymocap", type=Path, default=None, metavar="DIR", help="also write DIR/intri.yml, extri.yml")
    p.add_argument("--colmap", type=Path, default=None, metavar="DIR", help="also write a COLMAP text model in DIR")
    p.add_argument("--overwrite", action="store_true", help="replace existing output files")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress output")
    p.set_defaults(func=run)


def camera_folders(board_dir: Path, names: str | None) -> list[tuple[str, tuple[Path, ...]]]:
    """(camera name, sorted image paths) per camera folder of ``board_dir``; InputError naming the folder."""
    from stereo.errors import InputError
    from stereo.frames import list_images as images

    if not board_dir.is_dir():
        raise InputError(f"{board_dir}: no such folder of board images")

    if names is not None:
        wanted = [n.strip() for n in names.split(",") if n.strip()]
        missing = [n for n in wanted if not (board_dir / n).is_dir()]
        if missing:
            raise InputError(f"--cameras: no folder {board_dir / missing[0]}")
        folders = [board_dir / n for n in wanted]
    else:
        folders = sorted((q for q in board_dir.iterdir() if q.is_dir() and not q.name.startswith(".")
                          and q.name not in NOT_CAMERAS and images(q)), key=lambda q: q.name)
    cameras = [(f.name, images(f)) for f in folders]
    if len(cameras) < 2:
        raise InputError(f"{board_dir}: expected at least 2 camera folders of images, found {len(cameras)}")
    counts = {name: len(paths) for name, paths in cameras}
    if len(set(counts.values())) != 1:
        listing = ", ".join(f"{n}: {c}" for n, c in counts.items())
        raise InputError(f"{board_dir}: cameras must have the same number of images (synchronised), found {listing}")
    return cameras


def detect_all(cameras, spec, *, quiet: bool, min_views: int = 5):
    """Detections per camera per image and each camera's (width, height); InputError naming a bad image, or
    a camera that found the board too rarely (as soon as its folder is done)."""
    import cv2
    import numpy as np

    from app.progress import Progress
    from stereo.board import CornerDetector
    from stereo.calibrate import check_views
    from stereo.errors import InputError

    detector = CornerDetector(spec)
    detections, sizes = [], []
    with Progress("detect", total=sum(len(p) for _, p in cameras), quiet=quiet) as progress:
        for name, paths in cameras:
            found, size = [], None
            for path in paths:
                image = cv2.imdecode(np.fromfile(path, dtype=np.uint8), cv2.IMREAD_GRAYSCALE)
                if image is None:
                    raise InputError(f"{path}: not a readable image")
                here = (image.shape[1], image.shape[0])
                if size is not None and here != size:
                    raise InputError(f"{path}: image is {here[0]}×{here[1]} but camera {name}'s first image is "
                                     f"{size[0]}×{size[1]}")
                size = here
                found.append(detector.detect(image))
                progress.step()
            check_views(name, found, spec, min_views=min_views)
            detections.append(found)
            sizes.append(size)
    return detections, sizes


def report_lines(cal, spec, n_images: int, floor: int | None) -> list[str]:
    """The human-readable summary of a :class:`~stereo.calibrate.Calibration`."""
    lines = [f"board {spec.text()}: {len(cal.rig.cameras)} cameras × {n_images} images; joint refinement over "
             f"{len(cal.board_views)} board poses, {cal.iterations} iterations, RMS {cal.rms_px:.3f} px"]
    for cam, rep in zip(cal.rig.cameras, cal.reports, strict=True):
        worst = ", ".join(f"{v} ({e:.2f} px)" for v, e in rep.worst_views())
        lines.append(f"  {cam.name}: {len(rep.views)} views, RMS {rep.rms_px:.3f} px (calibrateCamera alone "
                     f"{rep.initial_rms_px:.3f}); worst views {worst}")
        d = cam.dist
        K = cam.K
        lines.append(f"       f=({K[0, 0]:.2f}, {K[1, 1]:.2f}) px  c=({K[0, 2]:.2f}, {K[1, 2]:.2f}) px  "
                     f"k1={d[0]:+.4f} k2={d[1]:+.4f} p1={d[2]:+.5f} p2={d[3]:+.5f} k3={d[4]:+.4f}")
    high = [rep.name for rep in cal.reports if rep.rms_px > HIGH_RMS_PX]
    if high:
        lines.append(f"warning: RMS above {HIGH_RMS_PX} px for {', '.join(high)}: check the board spec (square and "
                     "marker lengths), focus, motion blur and the worst views")
    ref = cal.rig.cameras[0].name
    lines.append("baselines: " + ", ".join(f"{ref}–{c.name} {b:.4f} m" for c, b in
                                           zip(cal.rig.cameras[1:], cal.baselines_m[1:], strict=True)))
    if floor is None:
        lines.append(f"world frame: {ref}'s frame turned so that its y axis points down Z (origin at {ref}; "
                     "the floor is not known: use --floor for Z = 0 on the floor)")
    else:
        lines.append(f"world frame: the board on the floor in image {floor} (Z = 0, Z up; origin at its corner); "
                     f"{ref} at height {cal.rig.cameras[0].center_world[2]:.3f} m")
    return lines


def run(args: argparse.Namespace) -> int:
    from stereo.board import parse_board
    from stereo.calibrate import CalibrationOptions, calibrate_rig
    from stereo.errors import InputError
    from stereo.rig import write_rig_yaml
    from stereo.rig_formats import write_rig

    spec = parse_board(args.board)
    if not (args.fps > 0 and args.fps < 1e4):
        raise InputError(f"--fps: expected a positive frame rate, found {args.fps}")
    if args.min_views < 3:
        raise InputError(f"--min-views: expected at least 3, found {args.min_views}")
    targets = [args.output]
    targets += [] if args.easymocap is None else [args.easymocap / "intri.yml", args.easymocap / "extri.yml"]
    targets += [] if args.colmap is None else [args.colmap / "cameras.txt"]
    existing = [t for t in targets if t.exists()]
    if existing and not args.overwrite:
        raise InputError(f"{existing[0]}: exists (use --overwrite to replace it)")
    if args.output.parent != Path("") and not args.output.parent.is_dir():
        raise InputError(f"{args.output.parent}: no such folder for -o")
    cameras = camera_folders(args.board_dir, args.cameras)
    n_images = len(cameras[0][1])
    if args.floor is not None and not 0 <= args.floor < n_images:
        raise InputError(f"--floor: image index {args.floor} out of range 0..{n_images - 1}")
    detections, sizes = detect_all(cameras, spec, quiet=args.quiet, min_views=args.min_views)
    names = [name for name, _ in cameras]
    opts = CalibrationOptions(fps=args.fps, floor_view=args.floor, min_views=args.min_views)
    cal = calibrate_rig(detections, spec, sizes, names, opts)
    for line in report_lines(cal, spec, n_images, args.floor):
        print(line)
    write_rig_yaml(args.output, cal.rig)
    written = [str(args.output)]
    for folder, fmt in ((args.easymocap, "easymocap"), (args.colmap, "colmap")):
        if folder is not None:
            write_rig(folder, cal.rig, fmt)
            written.append(f"{folder} ({fmt})")
    print("wrote " + ", ".join(written))
    return 0
