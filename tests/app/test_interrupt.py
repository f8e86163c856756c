"""An interrupted `strider track` leaves no partial output under a final name: OUT is absent, or the previous
complete OUT is intact. Real processes are stopped with SIGINT (Ctrl-C), SIGTERM and SIGKILL at three moments —
during stereo, during tracking, while the video is rendered — and a full disk is simulated in-process.

A SIGKILLed run cannot clean up: it leaves its hidden ``.OUT.partial-PID`` folder, which the next run to the same
OUT removes (app.pipeline.OutputFolder).
"""

from __future__ import annotations

import errno
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from sample_input import cut_sample

from app.cli import main
from app.pipeline import OutputFolder

ROOT = Path(__file__).resolve().parents[2]
FRAMES = 8
FAST = ["--iterations", "2", "--max-points", "200", "--style", "steady"]  # reach the video quickly


@pytest.fixture(scope="module")
def small_input(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("interrupt") / "walk8"
    return cut_sample(root, FRAMES)


def previous_out(out: Path) -> dict[str, bytes]:
    """A stand-in for a complete earlier OUT; returns its contents for comparison."""
    out.mkdir()
    files = {"joints.csv": b"frame,time_s,joint,x,y,z\n0,0.0,Hips,0,0,1\n", "track.json": b'{"previous": true}\n',
             "video.mp4": b"\x00\x00\x00\x18ftypmp42 previous"}
    for name, data in files.items():
        (out / name).write_bytes(data)
    return files


class Run:
    """`strider track` in a subprocess, its stderr read line by line on a thread."""

    def __init__(self, input_dir: Path, out: Path, *extra: str) -> None:
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        # a run started in the background by a shell (`make test &`) ignores SIGINT, and so would its children:
        # the child gets the default disposition (a handler here is reset to it at exec), as from a terminal
        ignored = signal.getsignal(signal.SIGINT) == signal.SIG_IGN
        if ignored:
            signal.signal(signal.SIGINT, signal.default_int_handler)
        try:
            self.proc = subprocess.Popen([sys.executable, "-m", "app.cli", "track", str(input_dir), "-o", str(out),
                                          *extra], cwd=ROOT, env=env, stdout=subprocess.DEVNULL,
                                         stderr=subprocess.PIPE, text=True)
        finally:
            if ignored:
                signal.signal(signal.SIGINT, signal.SIG_IGN)
        self.lines: list[str] = []
        self._cond = threading.Condition()
        self._thread = threading.Thread(target=self._read, daemon=True)
        self._thread.start()

    def _read(self) -> None:
        for line in self.proc.stderr:
            with self._cond:
                self.lines.append(line.rstrip("\n"))
                self._cond.notify_all()
        with self._cond:
            self.lines.append("<eof>")
            self._cond.notify_all()

    def wait_for(self, predicate, timeout: float = 600.0) -> str:  # generous: the machine may be busy
        deadline = time.monotonic() + timeout
        with self._cond:
            while True:
                for line in self.lines:
                    if predicate(line):
                        return line
                    if line == "<eof>":
                        raise AssertionError(f"the run ended first: {self.lines}")
                left = deadline - time.monotonic()
                if left <= 0:
                    raise AssertionError(f"timed out; stderr so far: {self.lines}")
                self._cond.wait(left)

    def stop(self, sig: int) -> int:
        self.proc.send_signal(sig)
        code = self.proc.wait(timeout=60)
        self._thread.join(timeout=10)
        return code


def progress(stage: str, at_least: int, final: bool = False):
    def match(line: str) -> bool:
        words = line.strip().split()
        if len(words) < 2 or words[0] != stage or "/" not in words[1]:
            return False
        done, total = (int(v) for v in words[1].split("/"))
        return (line.strip().endswith(" s") and "in" in words) if final else at_least <= done < total
    return match


def leftovers(parent: Path, out: Path) -> list[str]:
    return sorted(p.name for p in parent.iterdir() if p.name.startswith(f".{out.name}."))


def test_ctrl_c_during_stereo_leaves_nothing(small_input: Path, tmp_path: Path):
    out = tmp_path / "out"
    run = Run(small_input, out, "--no-video")
    # the first progress line (stereo prints at most every 0.2 s, and an idle machine does 8 frames in
    # ~0.3 s, so "2/8" may never be printed); if stereo is over when the signal lands, tracking takes it
    run.wait_for(progress("stereo", 1))
    code = run.stop(signal.SIGINT)
    assert code == 130, run.lines
    assert "strider: interrupted" in run.lines, run.lines
    assert not out.exists()
    assert leftovers(tmp_path, out) == []


def test_sigkill_during_tracking_keeps_the_previous_out(small_input: Path, tmp_path: Path):
    out = tmp_path / "out"
    before = previous_out(out)
    run = Run(small_input, out, "--no-video", "--overwrite")
    run.wait_for(progress("stereo", FRAMES, final=True))
    time.sleep(0.5)  # into the tracker
    assert run.stop(signal.SIGKILL) == -signal.SIGKILL
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    stale = leftovers(tmp_path, out)
    assert len(stale) == 1 and stale[0].startswith(".out.partial-"), stale  # hidden, never under a final name
    # the next run to the same OUT sweeps the dead run's folder away
    OutputFolder(out, overwrite=True).abort()
    assert leftovers(tmp_path, out) == []
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before


def test_sigterm_during_tracking_cleans_up(small_input: Path, tmp_path: Path):
    """SIGTERM (kill, timeout, a scheduler) unwinds like Ctrl-C: exit 143 and nothing left."""
    out = tmp_path / "out"
    run = Run(small_input, out, "--no-video")
    run.wait_for(progress("stereo", FRAMES, final=True))
    time.sleep(0.5)
    assert run.stop(signal.SIGTERM) == 143, run.lines
    assert "strider: terminated" in run.lines, run.lines
    assert not out.exists() and leftovers(tmp_path, out) == []


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGKILL])
def test_interrupted_video_keeps_the_previous_out(small_input: Path, tmp_path: Path, sig):
    out = tmp_path / "out"
    before = previous_out(out)
    run = Run(small_input, out, "--overwrite", "--view", "cam0", *FAST)
    run.wait_for(progress("render", 1))  # joints.csv, poses.bvh, track.json are written; video.mp4 is not
    code = run.stop(sig)
    assert code == (130 if sig == signal.SIGINT else -signal.SIGKILL), run.lines
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    if sig == signal.SIGINT:
        assert leftovers(tmp_path, out) == []


def test_full_disk_while_writing_leaves_nothing(small_input: Path, tmp_path: Path, monkeypatch, capfd):
    """ENOSPC while the exports are written: the half-written files go with the temporary folder."""
    import numpy as np

    import app.pipeline as pipeline

    def fake_clouds(input_dir, **kwargs):
        # a point cloud in every frame (a capture with nobody in it is refused before tracking)
        from stereo.frames import open_input_folder

        return [np.zeros((200, 3), np.float32)] * FRAMES, open_input_folder(input_dir).rig, {}

    def fake_write(folder, track, model, extra):
        (folder / "joints.csv").write_text("frame,time_s,joint,x,y,z\n0,0.0,Hi")
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(folder / "angles.csv"))

    monkeypatch.setattr(pipeline, "compute_clouds", fake_clouds)
    monkeypatch.setattr(pipeline, "track_clouds", lambda clouds, fps, model, job: object())
    monkeypatch.setattr(pipeline, "write_outputs", fake_write)
    out = tmp_path / "out"
    with pytest.raises(OSError, match="No space left"):
        main(["track", str(small_input), "-o", str(out), "--no-video", "-q"])
    assert not out.exists() and leftovers(tmp_path, out) == []


def test_ctrl_c_in_process_leaves_nothing(small_input: Path, tmp_path: Path, monkeypatch, capfd):
    import app.pipeline as pipeline

    def interrupted(input_dir, *, clouds_dir=None, **kwargs):
        (clouds_dir / "000000.ply").write_text("ply\n")
        raise KeyboardInterrupt

    monkeypatch.setattr(pipeline, "compute_clouds", interrupted)
    out = tmp_path / "out"
    assert main(["track", str(small_input), "-o", str(out), "--save-clouds", "-q"]) == 130
    assert capfd.readouterr().err.strip() == "strider: interrupted"
    assert not out.exists() and leftovers(tmp_path, out) == []


def test_stale_parked_out_is_put_back(tmp_path: Path):
    """A run killed between the two renames of commit() leaves OUT parked as .OUT.old-PID: it comes back."""
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    parked = tmp_path / f".out.old-{dead.pid}"
    parked.mkdir()
    (parked / "joints.csv").write_text("previous\n")
    (tmp_path / f".out.partial-{dead.pid}").mkdir()
    with pytest.raises(Exception, match="output folder exists"):
        OutputFolder(tmp_path / "out", overwrite=False)
    assert (tmp_path / "out" / "joints.csv").read_text() == "previous\n"
    assert leftovers(tmp_path, tmp_path / "out") == []
