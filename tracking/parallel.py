"""Per-frame work of a sequence split between this process and forked worker processes (beyond the paper).

The tracker's evaluations are sums over frames (Eq. 7: Σ_t F_t), and each frame's term needs only its own
G_t, Θ_t, cloud and attachment. :class:`FramePool` runs a function over contiguous blocks of frames, the
first block here and the others in worker processes at the same time, and joins the per-frame results in
frame order, so the result is the one a single process computes, whatever the number of workers.

Threads do not help here: every call is a few dozen numpy operations on arrays of a few thousand points,
and between them the interpreter holds the GIL (measured on 28 frames × 3 000 points: a merit took 11 ms
in one thread, 18 ms in two, one call per frame; 11.7 and 10.0 ms with the frame-batched kernels).

Large objects a function needs on every call (the clouds) are shared once (:meth:`FramePool.share`): before
the workers start they inherit them, without a copy; a :class:`Shared` handle crosses a pipe as its key
alone. State that lives with a block of frames is made where the block runs and stays there
(:meth:`FramePool.build`: a resident object per process, named by one handle; :meth:`FramePool.release`
drops it, so the workers' stores do not grow with the chunks of a long sequence). Workers are forked (on
Linux) when the pool first needs them, so they start with the modules already imported; elsewhere, or with
``workers`` 0, everything runs here. A worker that fails raises its error here.

Where it pays: the recursive global pose (two halves of the sequence side by side: 0.33 → 0.20 s on the
sample walk once the worker runs), the phase search's cost tables, and the batch fits' and refinement's
evaluations (merit, residual sums, normal equations: :mod:`tracking.frame_terms`, each block's points and
attachment resident in its process, only per-frame arrays — costs, Σr², n_t, (q, q) blocks — crossing the
pipe; batch + refinement stages on the sample walk 1.7 → 1.1 s, benchmarks/README.md). An earlier version
that sent the attachments and brought back the part moments on every call (~1 MB) lost more than it saved
(the sample walk 82 → 72 ms a frame, but the 09_05 run 87 → 102 and the sample run 76 → 93).
"""

from __future__ import annotations

import itertools
import multiprocessing as mp
import os
import sys
import traceback
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np


@dataclass(frozen=True)
class Shared:
    """A handle to an object sent to every worker by :meth:`FramePool.share` (or made in each process by
    :meth:`FramePool.build`); the value here too. Pickled (sent to a worker) as its key alone: the worker has
    the value already."""

    key: int
    value: Any

    def __reduce__(self):
        return Shared, (self.key, None)


def _nothing() -> None:
    return None


@dataclass(frozen=True)
class LocalOnly:
    """An argument for the block run in this process only (e.g. a progress callback, which could not reach
    the caller from a worker): the workers receive None."""

    value: Any

    def __reduce__(self):
        return _nothing, ()


class WorkerError(RuntimeError):
    """A worker raised or died; the message carries its traceback."""


def default_workers() -> int:
    """Worker processes besides this one: the cores this process may use, less one."""
    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        cores = os.cpu_count() or 1
    return max(cores - 1, 0)


def _resolve(value: Any, store: dict[int, Any]) -> Any:
    if isinstance(value, Shared):
        return store[value.key]
    return value.value if isinstance(value, LocalOnly) else value


def _worker_loop(connection, store: dict[int, Any], inherited: list) -> None:
    """A worker: holds the shared objects (``store``: those inherited at the fork), runs calls on frame
    blocks until told to stop, or until the caller is gone (its end of the pipe closes: ``inherited``, the
    caller's ends copied by the fork, are closed here first, else the pipe would never close). Ctrl-C is
    the caller's to handle: a worker ignores it."""
    import signal

    from threadpoolctl import threadpool_limits

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    for end in inherited:
        end.close()

    with threadpool_limits(limits=1, user_api="blas"):
        while True:
            try:
                message = connection.recv()
            except EOFError:
                return
            kind = message[0]
            if kind == "stop":
                return
            if kind == "share":
                store[message[1]] = message[2]
                continue
            if kind == "release":
                store.pop(message[1], None)
                continue
            if kind == "keys":
                connection.send(("ok", sorted(store)))
                continue
            _, function, frames, args = message[:4]
            try:
                result = function(frames, *(_resolve(a, store) for a in args))
                if kind == "build":  # a resident object: kept here under its key, only "ok" goes back
                    store[message[4]] = result
                    result = None
                connection.send(("ok", result))
            except Exception as exc:  # noqa: BLE001 — everything goes back to the caller
                try:
                    connection.send(("error", (exc, traceback.format_exc())))
                except Exception:  # noqa: BLE001 — an exception that cannot be pickled
                    connection.send(("error", (None, traceback.format_exc())))


def split_frames(weights: Sequence[float], parts: int) -> list[slice]:
    """Contiguous blocks of frames, at most ``parts`` of them, with about equal total ``weights`` (e.g. points
    per frame); empty blocks are dropped."""
    w = np.maximum(np.asarray(weights, dtype=float), 0.0) + 1e-9
    n = len(w)
    if n == 0:
        return []
    parts = max(1, min(parts, n))
    prefix = np.cumsum(w)[:-1]  # the weight before each possible cut (after frame i, i < n − 1)
    targets = np.arange(1, parts) * w.sum() / parts
    edges = np.abs(prefix[None, :] - targets[:, None]).argmin(axis=1) + 1 if n > 1 else np.zeros(0, dtype=int)
    edges = np.unique(np.clip(np.concatenate([[0], edges, [n]]), 0, n))
    return [slice(int(a), int(b)) for a, b in itertools.pairwise(edges) if b > a]


class FramePool:
    """Runs ``function(frames: slice, *args)`` over blocks of a sequence's frames in parallel (module
    docstring). Use as a context manager, or call :meth:`close`.

    workers: worker processes besides this one (``None``: :func:`default_workers`; 0: all here)."""

    def __init__(self, workers: int | None = None) -> None:
        self.workers = default_workers() if workers is None else max(int(workers), 0)
        if self.workers and (not sys.platform.startswith("linux") or mp.current_process().daemon):
            # fork only on Linux (macOS's system libraries are not fork-safe), and not in a daemonic process
            # (e.g. a Dask worker), which may not have children
            self.workers = 0
        self._connections: list = []
        self._processes: list = []
        self._keys = itertools.count()
        self._shared: dict[int, Any] = {}
        self._by_id: dict[int, Shared] = {}  # id of a shared object → its handle (the object is kept alive)

    def __enter__(self) -> FramePool:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def parts(self) -> int:
        """How many blocks a call is split into (this process and the workers)."""
        return self.workers + 1

    def _start(self) -> None:
        if self._processes or not self.workers:
            return
        context = mp.get_context("fork")
        for _ in range(self.workers):
            mine, theirs = context.Pipe()
            # the objects shared so far are in the forked child's memory already: none is copied or pickled
            inherited = [mine, *self._connections]
            process = context.Process(target=_worker_loop, args=(theirs, dict(self._shared), inherited), daemon=True)
            process.start()
            theirs.close()
            self._connections.append(mine)
            self._processes.append(process)

    def share(self, value: Any) -> Shared:
        """Make ``value`` available to the workers, and return its handle. Before the first call that needs
        the workers they are not forked yet, and inherit it without a copy (share large inputs early);
        afterwards it is sent to them once. Afterwards this very object among the arguments of
        :meth:`run_blocks` is passed as its handle, not sent again."""
        handle = Shared(next(self._keys), value)
        self._shared[handle.key] = value
        self._by_id[id(value)] = handle
        for connection in self._connections:
            connection.send(("share", handle.key, value))
        return handle

    def is_shared(self, value: Any) -> bool:
        """Whether this very object was shared (:meth:`share`): as an argument it is sent as its handle."""
        return id(value) in self._by_id

    def build(self, factory: Callable[..., Any], blocks: Sequence[slice], *args: Any) -> Shared:
        """A resident object per block: ``factory(block, *args)`` (arguments as in :meth:`run_blocks`) made
        in the process that runs the block (the first here, the others in the workers, one block each) and
        kept there; only the handle comes back. Passed to :meth:`run_blocks` with the same ``blocks``, the
        handle names each process's own object (e.g. :class:`tracking.frame_terms.FrameTerms`: a block's
        points and attachment, which then never cross a pipe). :meth:`release` it when done."""
        blocks = list(blocks)
        if len(blocks) > self.parts:
            raise ValueError(f"build: {len(blocks)} blocks for {self.parts} processes")
        key = next(self._keys)
        if len(blocks) > 1:
            self._start()
        sent_args = tuple(self._by_id.get(id(a), a) for a in args)
        for connection, block in zip(self._connections, blocks[1:], strict=False):
            connection.send(("build", factory, block, sent_args, key))
        sent = self._connections[:max(len(blocks) - 1, 0)]
        answers: list[tuple[str, Any]] | None = None
        try:
            here = factory(blocks[0], *(_resolve(a, self._shared) for a in args)) if blocks else None
            answers = [self._receive(connection) for connection in sent]
            self._raise_first(answers)
        except BaseException:
            if answers is None:  # raised here: the workers' answers are read all the same
                answers = [self._receive(connection) for connection in sent]
            self.release(Shared(key, None))  # nothing half-built is left in a worker
            raise
        self._shared[key] = here
        return Shared(key, here)

    def release(self, handle: Shared) -> None:
        """Forget a shared or resident object, here and in the workers (their stores do not grow with the
        problems built and released)."""
        value = self._shared.pop(handle.key, None)
        known = self._by_id.get(id(value))
        if known is not None and known.key == handle.key:
            del self._by_id[id(value)]
        for connection in self._connections:
            try:
                connection.send(("release", handle.key))
            except OSError:
                pass

    def worker_keys(self) -> list[list[int]]:
        """The keys each worker holds (shared and resident objects), for tests."""
        for connection in self._connections:
            connection.send(("keys",))
        return [value for _, value in (self._receive(connection) for connection in self._connections)]

    def run_blocks(self, function: Callable[..., Any], blocks: Sequence[slice], *args: Any) -> list[Any]:
        """``function(block, *args)`` for every block, :class:`Shared` handles among ``args`` replaced by
        their values (:class:`LocalOnly` ones by theirs here, by None in the workers); the results in block
        order. The first block runs here, the others in the workers (in turns when there are more blocks
        than processes). ``function`` must be a module-level function (it is sent by name)."""
        blocks = list(blocks)
        results: list[Any] = []
        if not self.workers or len(blocks) <= 1:
            return [function(block, *(_resolve(a, self._shared) for a in args)) for block in blocks]
        self._start()
        sent_args = tuple(self._by_id.get(id(a), a) for a in args)  # shared objects go as their handles
        for first in range(0, len(blocks), self.parts):
            turn = blocks[first:first + self.parts]
            sent = []
            for connection, block in zip(self._connections, turn[1:], strict=False):
                connection.send(("call", function, block, sent_args))
                sent.append(connection)
            try:
                results.append(function(turn[0], *(_resolve(a, self._shared) for a in args)))
            finally:  # the workers' answers are read even when this block raised, so none is left in a pipe
                answers = [self._receive(connection) for connection in sent]
            self._raise_first(answers)
            results.extend(value for _, value in answers)
        return results

    @staticmethod
    def _raise_first(answers: list[tuple[str, Any]]) -> None:
        errors = [value for status, value in answers if status != "ok"]
        if errors:  # the worker's own exception (e.g. an InputError), its traceback as the cause
            exc, text = errors[0]
            raise (exc if exc is not None else WorkerError(text)) from WorkerError(text)

    @staticmethod
    def _receive(connection) -> tuple[str, Any]:
        try:
            return connection.recv()
        except (EOFError, OSError) as exc:
            return "error", (None, f"worker died: {exc!r}")

    def close(self) -> None:
        """Stop the workers."""
        for connection in self._connections:
            try:
                connection.send(("stop",))
                connection.close()
            except OSError:
                pass
        for process in self._processes:
            process.join(timeout=2.0)
            if process.is_alive():
                process.terminate()
        self._connections, self._processes = [], []


def join_blocks(results: list[Any]) -> Any:
    """Per-block results joined in frame order: arrays concatenated along axis 0, lists and tuples of lists
    concatenated, tuples joined element by element."""
    first = results[0]
    if isinstance(first, np.ndarray):
        return np.concatenate(results, axis=0)
    if isinstance(first, list):
        return [item for block in results for item in block]
    if isinstance(first, tuple):
        return tuple(join_blocks([r[i] for r in results]) for i in range(len(first)))
    raise TypeError(f"cannot join results of type {type(first).__name__}")
