"""Rig files in other tools' formats: EasyMocap (``intri.yml`` + ``extri.yml``) and COLMAP text models.

``rig.yaml`` (:mod:`stereo.rig`) is Strider's contract; this module reads and writes the two formats people
bring from elsewhere, and converts between all three (``strider rig convert``). Every reader validates the
result with :func:`stereo.rig.validate_rig`, so a bad file raises :class:`~stereo.errors.InputError`
naming the file and the field.

The formats themselves live in :mod:`stereo.rig_easymocap` and :mod:`stereo.rig_colmap`; this module
detects them, dispatches, and converts (``strider rig convert``).
"""

from __future__ import annotations

import os
from pathlib import Path

from stereo.errors import InputError
from stereo.rig import Rig, read_rig_yaml, write_rig_yaml
from stereo.rig_colmap import read_colmap, write_colmap
from stereo.rig_easymocap import read_easymocap, write_easymocap

__all__ = ["FORMATS", "convert_rig", "detect_format", "output_format", "read_colmap", "read_easymocap", "read_rig",
           "write_colmap", "write_easymocap", "write_rig"]

FORMATS = ("yaml", "easymocap", "colmap")


# ----------------------------------------------------------------------------------------------- detection
def detect_format(path: str | os.PathLike[str]) -> str:
    """The format of an existing rig file or folder: ``"yaml"``, ``"easymocap"`` or ``"colmap"``.

    A folder holding ``rig.yaml`` (an input folder) is ``yaml``; one holding ``cameras.txt`` is COLMAP;
    one holding ``intri.yml`` is EasyMocap. A file named ``intri.yml``/``extri.yml`` is EasyMocap,
    ``cameras.txt``/``images.txt`` COLMAP, any other ``.yaml``/``.yml`` file ``rig.yaml``.
    """
    p = Path(path)
    if p.is_dir():
        if (p / "rig.yaml").is_file():
            return "yaml"
        if (p / "cameras.txt").is_file():
            return "colmap"
        if (p / "intri.yml").is_file() or (p / "extri.yml").is_file():
            return "easymocap"
        raise InputError(f"{p}: no rig.yaml, cameras.txt (COLMAP) or intri.yml/extri.yml (EasyMocap) in folder")
    if not p.exists():
        raise InputError(f"{p}: no such rig file or folder")
    return _format_from_name(p) or _fail_format(p)


def _format_from_name(p: Path) -> str | None:
    if p.name in ("intri.yml", "extri.yml"):
        return "easymocap"
    if p.name in ("cameras.txt", "images.txt"):
        return "colmap"
    if p.suffix.lower() in (".yaml", ".yml"):
        return "yaml"
    return None


def _fail_format(p: Path) -> str:
    raise InputError(f"{p}: cannot tell the rig format from the name (expected a .yaml file, intri.yml/"
                     "extri.yml or a folder)")


def output_format(path: str | os.PathLike[str], to: str | None = None) -> str:
    """The format to write at ``path``: ``to`` if given, else from the name (a new folder needs ``to``)."""
    if to is not None:
        if to not in FORMATS:
            raise InputError(f"--to: expected one of {', '.join(FORMATS)}, found '{to}'")
        return to
    p = Path(path)
    fmt = _format_from_name(p)
    if fmt is None and p.is_dir():
        try:
            fmt = detect_format(p)
        except InputError:
            fmt = None
    if fmt is None:
        raise InputError(f"{p}: cannot tell the output rig format from the name; pass --to "
                         f"{'|'.join(FORMATS)}")
    return fmt


def read_rig(path: str | os.PathLike[str], *, fps: float | None = None,
             size: tuple[int, int] | None = None) -> Rig:
    """Read a rig in any supported format (see :func:`detect_format`).

    ``fps`` and ``size`` (width, height in pixels) fill in values a format may lack (EasyMocap, COLMAP);
    ``fps`` also overrides the file's frame rate.
    """
    p = Path(path)
    fmt = detect_format(p)
    if fmt == "yaml":
        rig = read_rig_yaml(p / "rig.yaml" if p.is_dir() else p)
        if fps is not None:
            rig = Rig(rig.cameras, float(fps), source=rig.source)
        return rig
    if fmt == "easymocap":
        return read_easymocap(p, fps=fps, size=size)
    return read_colmap(p if p.is_dir() else p.parent, fps=fps)


def write_rig(path: str | os.PathLike[str], rig: Rig, fmt: str) -> None:
    """Write ``rig`` at ``path`` in ``fmt`` (a file for ``yaml``, a folder for the others)."""
    p = Path(path)
    if fmt == "yaml":
        write_rig_yaml(p, rig)
    elif fmt == "easymocap":
        write_easymocap(p.parent if p.name in ("intri.yml", "extri.yml") else p, rig)
    elif fmt == "colmap":
        write_colmap(p.parent if p.name in ("cameras.txt", "images.txt") else p, rig)
    else:
        raise InputError(f"unknown rig format '{fmt}' (expected one of {', '.join(FORMATS)})")


def convert_rig(src: str | os.PathLike[str], dst: str | os.PathLike[str], *, to: str | None = None,
                fps: float | None = None, size: tuple[int, int] | None = None) -> Rig:
    """Read ``src`` (any format), write it at ``dst`` (format ``to`` or from the name); return the rig."""
    rig = read_rig(src, fps=fps, size=size)
    write_rig(dst, rig, output_format(dst, to))
    return rig
