"""Progress on the terminal: items done, rate and ETA, on one rewritten stderr line; silent when quiet."""

from __future__ import annotations

import sys
import time


class Progress:
    """``with Progress("stereo", total=T) as p: ... p.step()`` prints ``stereo 12/40 (3.1/s, ETA 9 s)``."""

    def __init__(self, label: str, total: int, *, quiet: bool = False, stream=None) -> None:
        self.label = label
        self.total = max(int(total), 0)
        self.quiet = quiet
        self.stream = stream or sys.stderr
        self.done = 0
        self.start = time.perf_counter()
        self._last = 0.0

    def __enter__(self) -> Progress:
        return self

    def __exit__(self, *exc: object) -> None:
        if not self.quiet:
            self._print(final=True)

    def step(self, n: int = 1, note: str = "") -> None:
        self.done += n
        now = time.perf_counter()
        if not self.quiet and (now - self._last > 0.2 or self.done >= self.total):
            self._last = now
            self._print(note=note)

    def _print(self, final: bool = False, note: str = "") -> None:
        elapsed = time.perf_counter() - self.start
        rate = self.done / elapsed if elapsed > 0 else 0.0
        if final:
            text = f"{self.label} {self.done}/{self.total} in {elapsed:.1f} s"
        else:
            eta = (self.total - self.done) / rate if rate > 0 else float("nan")
            text = f"{self.label} {self.done}/{self.total} ({rate:.1f}/s, ETA {eta:.0f} s) {note}"
        end = "\n" if final else "\r"
        if self.stream.isatty() or final:
            self.stream.write(f"\r{text:<70}{end}")
        elif self.done == self.total or self.done % max(1, self.total // 10) == 0:
            self.stream.write(text + "\n")
        self.stream.flush()


class StageProgress:
    """A callback ``(stage, done, total)`` for :func:`tracking.tracker.track_sequence`: one :class:`Progress`
    line per stage (``track global pose 12/40 …``), each closed with its time when the next stage starts."""

    def __init__(self, label: str, *, quiet: bool = False, stream=None) -> None:
        self.label, self.quiet, self.stream = label, quiet, stream
        self.current: Progress | None = None
        self.stage: str | None = None

    def __call__(self, stage: str, done: int, total: int) -> None:
        if stage != self.stage:
            self.close()
            self.stage = stage
            self.current = Progress(f"{self.label} {stage}", total, quiet=self.quiet, stream=self.stream)
        assert self.current is not None
        if done > self.current.done:
            self.current.step(done - self.current.done)

    def close(self) -> None:
        if self.current is not None:
            self.current.__exit__(None, None, None)
        self.current, self.stage = None, None

    def __enter__(self) -> StageProgress:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
