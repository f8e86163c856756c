"""Atomic outputs: write under a temporary name in the same folder, then rename over the final name.

An interrupted run (Ctrl-C, full disk, crash) never leaves a half-written file under a final name.
"""

from __future__ import annotations

import contextlib
import os
import shutil
from collections.abc import Iterator
from pathlib import Path

from stereo.errors import InputError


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


class OutputFolder:
    """A folder filled under a temporary name and renamed to its final name by :meth:`commit`."""

    def __init__(self, final: Path, *, overwrite: bool) -> None:
        self.final = Path(final)
        self._clean_stale()
        if self.final.exists() and not overwrite:
            raise InputError(f"{self.final}: output folder exists (use --overwrite to replace it)")
        if self.final.exists() and not self.final.is_dir():
            raise InputError(f"{self.final}: exists and is not a folder")
        self.final.parent.mkdir(parents=True, exist_ok=True)
        self.tmp = self.final.with_name(f".{self.final.name}.partial-{os.getpid()}")
        if self.tmp.exists():
            shutil.rmtree(self.tmp)
        self.tmp.mkdir()

    def _clean_stale(self) -> None:
        """Remove what killed runs (SIGKILL, power loss) left beside OUT: their partial folders, and their
        previous OUT parked during :meth:`commit` (put back if OUT itself is missing)."""
        for kind in ("partial", "old"):
            for stale in self.final.parent.glob(f".{self.final.name}.{kind}-*"):
                pid = stale.name.rsplit("-", 1)[1]
                if not pid.isdigit() or _process_alive(int(pid)):
                    continue
                if kind == "old" and not self.final.exists():
                    os.replace(stale, self.final)
                else:
                    shutil.rmtree(stale, ignore_errors=True)

    def commit(self) -> None:
        old = None
        if self.final.exists():
            old = self.final.with_name(f".{self.final.name}.old-{os.getpid()}")
            os.replace(self.final, old)
        os.replace(self.tmp, self.final)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)

    def abort(self) -> None:
        shutil.rmtree(self.tmp, ignore_errors=True)


def _process_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True
