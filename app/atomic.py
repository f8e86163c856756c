"""Atomic outputs: write under a temporary name in the same folder, then rename over the final name.

An interrupted run (Ctrl-C, full disk, crash) never leaves a half-written file under a final name.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator
from pathlib import Path


@contextlib.contextmanager
def atomic_path(final: str | os.PathLike[str]) -> Iterator[Path]:
    """Yield a temporary path beside ``final``; on success rename it to ``final``, on error delete it.

    The temporary name keeps the file's suffix (``video.partial.mp4``) so format-sniffing writers work.
    """
    final = Path(final)
    tmp = final.with_name(f".{final.stem}.partial{final.suffix}")
    try:
        yield tmp
        os.replace(tmp, final)
    finally:
        if tmp.exists():
            tmp.unlink()


def write_text_atomic(final: str | os.PathLike[str], text: str) -> None:
    """Write ``text`` to ``final`` atomically."""
    with atomic_path(final) as tmp:
        tmp.write_text(text, encoding="utf-8")
