"""A contact sheet of one frame of a sequence folder: the three views laid out like the L-shaped rig, plus
the true body-part image of camera 0 (for a folder written by ``strider synth``).

    python -m app.synth_sheet sample_data/walk 14 docs/img/contact_sheet.png

Layout: camera 2 (above) top left, camera 0 (reference) bottom left, camera 1 (beside) bottom right, the
part-id image top right (black where there is no body). Tiles are scaled by ``scale``.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

import cv2
import numpy as np

from app.synth_truth import load_truth
from stereo.frames import open_input_folder, read_frame


def _label(tile: np.ndarray, text: str) -> np.ndarray:
    out = tile.copy()
    cv2.putText(out, text, (8, 22), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (0, 0, 0), 3, cv2.LINE_AA)
    cv2.putText(out, text, (8, 22), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (255, 255, 255), 1, cv2.LINE_AA)
    return out


def part_image(part: np.ndarray) -> np.ndarray:
    """(H, W) part ids (−1 off body) → (H, W, 3) uint8 colours, one per part."""
    rng = np.random.default_rng(7)
    colours = rng.integers(60, 256, size=(int(part.max()) + 2 if part.size else 1, 3)).astype(np.uint8)
    out = np.zeros(part.shape + (3,), dtype=np.uint8)
    on = part >= 0
    out[on] = colours[part[on]]
    return out


def contact_sheet(folder: str | os.PathLike[str], frame: int, *, scale: float = 0.75) -> np.ndarray:
    """BGR contact sheet (H, W, 3) uint8 of ``frame`` of a sequence folder (module docstring)."""
    seq = open_input_folder(folder)
    images = read_frame(seq, frame)  # BGR, as OpenCV reads them
    names = seq.rig.names
    cam0 = seq.rig.cameras[0]
    truth_dir = Path(folder) / "truth"
    if (truth_dir / "poses.bvh").is_file() and (truth_dir / "body.json").is_file():
        labels = load_truth(folder).labels(frame, cam0)
        corner = _label(part_image(labels.part), "truth: body parts (cam0)")
    else:
        corner = _label(np.zeros_like(images[names[0]]), "no truth")
    tiles = [_label(images[n], n) for n in names[:3]]
    if len(tiles) < 3:
        tiles.append(np.zeros_like(tiles[0]))
    size = (int(round(cam0.width * scale)), int(round(cam0.height * scale)))
    tiles = [cv2.resize(t, size, interpolation=cv2.INTER_AREA) for t in tiles]
    corner = cv2.resize(corner, size, interpolation=cv2.INTER_NEAREST)
    top = np.hstack([tiles[2], corner])
    bottom = np.hstack([tiles[0], tiles[1]])
    return np.vstack([top, bottom])


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m app.synth_sheet", description=__doc__.splitlines()[0])
    parser.add_argument("folder", type=Path)
    parser.add_argument("frame", type=int)
    parser.add_argument("output", type=Path, help="PNG file")
    parser.add_argument("--scale", type=float, default=0.75)
    args = parser.parse_args(argv)
    sheet = contact_sheet(args.folder, args.frame, scale=args.scale)
    args.output.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(args.output), sheet, [cv2.IMWRITE_PNG_COMPRESSION, 9])
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
