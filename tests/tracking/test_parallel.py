"""tracking.parallel: blocks of frames in worker processes give the results of one process."""

import os

import numpy as np
import pytest

from tracking.errors import InputError
from tracking.parallel import FramePool, LocalOnly, join_blocks, split_frames


def _block_sums(frames: slice, data: list[np.ndarray], scale: float) -> tuple[np.ndarray, list[int]]:
    return np.array([scale * float(d.sum()) for d in data[frames]]), [os.getpid()] * (frames.stop - frames.start)


def _fail_on(frames: slice, bad: int) -> list[int]:
    if frames.start <= bad < frames.stop:
        raise InputError(f"frame {bad}: bad")
    return list(range(frames.start, frames.stop))


def test_split_frames_contiguous_and_balanced():
    weights = [3000, 3000, 100, 100, 3000, 3000, 3000, 0]
    for parts in (1, 2, 3, 8, 20):
        blocks = split_frames(weights, parts)
        assert blocks[0].start == 0 and blocks[-1].stop == len(weights)
        assert all(a.stop == b.start for a, b in zip(blocks, blocks[1:], strict=False))
        assert all(b.stop > b.start for b in blocks) and len(blocks) <= parts
    halves = split_frames(weights, 2)
    totals = [sum(weights[b]) for b in halves]
    assert len(halves) == 2 and max(totals) <= 0.6 * sum(weights)
    assert split_frames([], 2) == []


def test_workers_give_the_same_results_in_frame_order():
    rng = np.random.default_rng(0)
    data = [rng.normal(size=(int(n), 3)) for n in rng.integers(0, 50, size=13)]
    with FramePool(workers=0) as serial, FramePool(workers=1) as pool:
        if pool.workers == 0:
            pytest.skip("no fork on this platform")
        sizes = [len(d) for d in data]
        expected = join_blocks(serial.run_blocks(_block_sums, split_frames(sizes, serial.parts), data, 2.0))
        handle = pool.share(data)
        got = join_blocks(pool.run_blocks(_block_sums, split_frames(sizes, pool.parts), handle, 2.0))
        np.testing.assert_array_equal(got[0], expected[0])
        assert len(set(got[1])) == 2 and os.getpid() in got[1]  # one block ran in a worker
        # more blocks than processes: run in turns, still in order
        blocks = [slice(i, i + 1) for i in range(len(data))]
        got = join_blocks(pool.run_blocks(_block_sums, blocks, handle, 2.0))
        np.testing.assert_array_equal(got[0], expected[0])


def test_worker_errors_come_back_and_leave_the_pool_usable():
    with FramePool(workers=1) as pool:
        if pool.workers == 0:
            pytest.skip("no fork on this platform")
        with pytest.raises(InputError, match="frame 9: bad"):  # raised in the worker's block
            pool.run_blocks(_fail_on, split_frames([1] * 10, pool.parts), 9)
        with pytest.raises(InputError, match="frame 0: bad"):  # raised here while the worker answered
            pool.run_blocks(_fail_on, split_frames([1] * 10, pool.parts), 0)
        assert join_blocks(pool.run_blocks(_fail_on, split_frames([1] * 10, pool.parts), -1)) == list(range(10))


def _where(frames: slice, local) -> list[bool]:
    return [local is not None] * (frames.stop - frames.start)


def test_local_only_arguments_stay_here():
    with FramePool(workers=1) as pool:
        if pool.workers == 0:
            pytest.skip("no fork on this platform")
        got = join_blocks(pool.run_blocks(_where, [slice(0, 2), slice(2, 3)], LocalOnly(print)))
        assert got == [True, True, False]


def _exited(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] in ("Z", "X")
    except FileNotFoundError:
        return True


@pytest.mark.skipif(not os.path.isdir("/proc"), reason="reads /proc")
def test_workers_exit_when_their_caller_is_killed():
    # a caller killed outright (SIGKILL: no clean-up runs) must not leave its workers waiting for ever
    import subprocess
    import sys
    import time

    script = ("import sys, time\n"
              "from tracking.parallel import FramePool, join_blocks\n"
              "from tests.tracking.test_parallel import _fail_on\n"
              "pool = FramePool(workers=1)\n"
              "join_blocks(pool.run_blocks(_fail_on, [slice(0, 1), slice(1, 2)], -1))\n"
              "print(' '.join(str(p.pid) for p in pool._processes), flush=True)\n"
              "time.sleep(60)\n")
    proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True,
                            cwd=os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))))
    pids = [int(p) for p in proc.stdout.readline().split()]
    assert pids
    proc.kill()
    proc.wait()
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline and not all(_exited(p) for p in pids):
        time.sleep(0.1)
    assert all(_exited(p) for p in pids), pids
