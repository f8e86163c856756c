"""`strider batch`: one `strider track` per capture, run as tasks on a Dask distributed cluster, resumable.

A *capture* is a subfolder of CAPTURES_DIR holding a ``rig.yaml`` (the input-folder contract). Each one
becomes one Dask task (:func:`process_capture`), which runs :func:`app.pipeline.run_track` on the worker
and, when ``CAPTURE/truth/joints.csv`` exists, evaluates the track against it. Its results are built under
a hidden temporary name in RESULTS_DIR (``.<capture>.partial-<pid>``, :class:`app.pipeline.OutputFolder`)
and renamed to ``RESULTS_DIR/<capture>/`` only when complete, with ``batch.json`` — the completeness
marker — written last, just before the rename. A worker killed mid-capture therefore leaves no folder
under a final name.

Completeness (app.batch_records): ``RESULTS_DIR/<capture>/batch.json`` exists, records the same input fingerprint (the
capture's files: relative names, sizes and modification times) and the same settings digest (every
TrackJob setting that changes the results), and every file it lists still exists. A rerun skips such
captures and processes the rest (failed, missing, stale or changed ones).

Failures: an :class:`~stereo.errors.InputError` inside a task is caught there and recorded as a failed
capture with its one-line reason (no retry: the input will not change). Any other exception is retried
``retries`` times by Dask (``submit(retries=…)``) and then recorded as failed (type and message; the
traceback is logged). A worker process that dies (killed, or over its memory limit) is restarted by its
nanny and the scheduler reruns its capture elsewhere; after ``retries + 1`` deaths the scheduler gives up
(``distributed.scheduler.allowed-failures``, raising ``KilledWorker``) and the capture is recorded failed.

Threads: the local cluster has one Dask thread per worker process and sets OMP/OpenBLAS/MKL thread counts
in the workers' environment before they start (``distributed.nanny.pre-spawn-environ``); each task also
limits BLAS/OpenMP (threadpoolctl) and OpenCV to ``threads`` so that workers of a foreign cluster behave
the same. N workers then use N cores, not N × cores.
"""

from __future__ import annotations

import contextlib
import logging
import math
import os
import re
import socket
import time
import uuid
from collections.abc import Callable, Iterator
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from app.batch_records import (
    SUMMARY,
    Capture,
    CaptureResult,
    completed_result,
    find_captures,
    one_line,
    remove_partials,
    settings_digest,
    write_marker,
    write_summary,
)
from app.pipeline import OutputFolder, TrackJob
from app.progress import Progress
from stereo.errors import InputError

log = logging.getLogger(__name__)

_SCHEDULER_ADDRESS = re.compile(r"^(tcp|tls)://[^\s/:]+:\d{1,5}$")


@dataclass(frozen=True)
class BatchJob:
    """What `strider batch` was asked to do. ``track``'s input_dir and output_dir are set per capture."""

    captures_dir: Path
    results_dir: Path
    track: TrackJob
    workers: int = 2                       # local cluster size (ignored with ``scheduler``)
    scheduler: str | None = None           # address of an existing Dask scheduler, tcp://host:port
    retries: int = 2                       # extra attempts after an error or a dead worker
    threads: int = 1                       # BLAS / OpenMP / OpenCV threads per worker
    connect_timeout_s: float = 10.0
    quiet: bool = False


# ------------------------------------------------------------------------------------ the task (a worker)

def process_capture(capture: Capture, results_dir: Path, job: TrackJob, settings: str, threads: int = 1
                    ) -> CaptureResult:
    """Track one capture into ``results_dir/<capture>/`` atomically (runs on a Dask worker).

    Returns a done result, or a failed one for an InputError; other exceptions propagate (Dask retries).
    """
    from app.cmd_eval import evaluate_folders
    from app.pipeline import run_track

    start = time.perf_counter()
    worker = f"{socket.gethostname()}:{os.getpid()}"
    out = None
    try:
        _malloc_tuning()
        with _thread_limits(threads):
            out = OutputFolder(Path(results_dir) / capture.name, overwrite=True)
            track = run_track(replace(job, input_dir=capture.input_dir, output_dir=out.tmp, overwrite=True,
                                      quiet=True))
            mpjpe = knee = None
            reason = ""
            if capture.truth_dir is not None:
                try:
                    ev = evaluate_folders(out.tmp, capture.truth_dir)
                    mpjpe, knee = ev.mpjpe_lower * 1000.0, math.degrees(ev.knee_rmse)
                except InputError as e:
                    reason = one_line(f"truth not used: {e}")
            residual = track.residual_rms[np.isfinite(track.residual_rms)]
            result = CaptureResult(
                capture=capture.name, status="done", frames=track.n_frames,
                frames_flagged=sum(1 for f in track.flags if f), seconds=time.perf_counter() - start,
                residual_mm=float(residual.mean() * 1000.0) if residual.size else None,
                mpjpe_lower_mm=mpjpe, knee_rmse_deg=knee, peak_rss_mb=_peak_rss_mb(), worker=worker,
                reason=reason)
            write_marker(out.tmp, capture, job, settings, result)
            out.commit()
            return result
    except InputError as e:
        if out is not None:
            out.abort()
        return CaptureResult(capture=capture.name, status="failed", seconds=time.perf_counter() - start,
                             worker=worker, reason=one_line(str(e)))
    except BaseException:
        if out is not None:
            out.abort()
        raise


def _malloc_tuning() -> None:
    """Undo the glibc side effect of Dask's default worker environment, where it is in force.

    Setting MALLOC_TRIM_THRESHOLD_ (Dask's default ``distributed.nanny.pre-spawn-environ``) also freezes
    glibc's mmap threshold at 128 KiB, so every large numpy temporary of the tracker is a fresh mmap, page
    faults and an munmap: tracking ran 2–3× slower in such a worker than in `strider track`. A fixed 32 MiB
    mmap threshold (glibc's own dynamic ceiling) brings it back to the same speed.
    """
    if "MALLOC_TRIM_THRESHOLD_" not in os.environ:
        return
    import ctypes

    with contextlib.suppress(OSError, AttributeError):  # not glibc: nothing to undo
        ctypes.CDLL(None).mallopt(-3, 32 * 1024 * 1024)  # M_MMAP_THRESHOLD


def _peak_rss_mb() -> float:
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # Linux: kB


@contextlib.contextmanager
def _thread_limits(threads: int) -> Iterator[None]:
    """BLAS / OpenMP (threadpoolctl) and OpenCV limited to ``threads`` inside the block."""
    import cv2
    from threadpoolctl import threadpool_limits

    before = cv2.getNumThreads()
    cv2.setNumThreads(threads)
    try:
        with threadpool_limits(limits=threads):
            yield
    finally:
        cv2.setNumThreads(before)


# ------------------------------------------------------------------------------------------- the driver

def run_batch(job: BatchJob, *, on_result: Callable[[CaptureResult], None] | None = None
              ) -> tuple[CaptureResult, ...]:
    """Process every capture not yet complete on the cluster; keep RESULTS_DIR/summary.csv up to date.

    Returns one result per capture, in name order. ``on_result`` is called as each capture finishes.
    """
    if job.scheduler is not None and not _SCHEDULER_ADDRESS.match(job.scheduler):
        raise InputError(f"--scheduler: expected an address like tcp://host:8786, found {job.scheduler!r}")
    if job.workers < 1 or job.retries < 0 or job.threads < 1:
        raise InputError(f"--workers/--threads must be at least 1 and --retries at least 0, found "
                         f"{job.workers}/{job.threads}/{job.retries}")
    captures = find_captures(job.captures_dir)
    results_dir = Path(job.results_dir).resolve()
    if results_dir.exists() and not results_dir.is_dir():
        raise InputError(f"{results_dir}: exists and is not a folder")
    _check_layout(results_dir, Path(job.captures_dir).resolve(), captures)
    results_dir.mkdir(parents=True, exist_ok=True)
    settings = settings_digest(job.track)
    results: dict[str, CaptureResult] = {}

    def summarise() -> None:
        write_summary(results_dir / SUMMARY, [results[c.name] for c in captures])

    with _results_lock(results_dir):
        todo = []
        for capture in captures:
            done = completed_result(results_dir / capture.name, capture, settings)
            if done is None:
                todo.append(capture)
            results[capture.name] = done or CaptureResult(capture=capture.name, status="pending")
        summarise()
        if todo:
            with open_client(job) as client:
                for result in _run_tasks(client, todo, results_dir, job, settings):
                    results[result.capture] = result
                    summarise()
                    if on_result is not None:
                        on_result(result)
        remove_partials(results_dir, [c.name for c in captures])
        summarise()
    return tuple(results[c.name] for c in captures)


def _check_layout(results_dir: Path, captures_dir: Path, captures: tuple[Capture, ...]) -> None:
    """Results outside the captures, and no capture's results folder may be or hold an input (it is replaced
    when the capture is redone)."""
    for capture in captures:
        if results_dir.is_relative_to(capture.input_dir):
            raise InputError(f"{results_dir}: is inside the capture {capture.input_dir}; choose a RESULTS_DIR "
                             "outside the captures")
        out = results_dir / capture.name
        for inp in (captures_dir, capture.input_dir):
            if inp == out or inp.is_relative_to(out):
                raise InputError(f"{results_dir}: results of {capture.name!r} would replace the input "
                                 f"{inp}; choose a RESULTS_DIR outside CAPTURES_DIR's captures")


@contextlib.contextmanager
def _results_lock(results_dir: Path) -> Iterator[None]:
    """One batch at a time per RESULTS_DIR (an advisory lock, released when the process ends)."""
    import fcntl

    with open(results_dir / ".strider-batch.lock", "w") as lock:
        try:
            fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError as e:
            raise InputError(f"{results_dir}: another strider batch is writing here") from e
        yield


@contextlib.contextmanager
def open_client(job: BatchJob) -> Iterator:
    """A Dask client: of the scheduler at ``job.scheduler``, or of a new loopback LocalCluster."""
    import dask
    from distributed import Client, LocalCluster

    if job.scheduler is not None:
        try:
            client = Client(job.scheduler, timeout=job.connect_timeout_s)
        except (OSError, TimeoutError, ValueError) as e:
            raise InputError(f"--scheduler: cannot reach a Dask scheduler at {job.scheduler} "
                             f"({one_line(str(e))})") from e
        with client:
            if not client.nthreads():
                log.warning("%s: no workers yet; the captures wait for some to join", job.scheduler)
            yield client
        return
    with dask.config.set(local_cluster_config(job.threads, job.retries)):
        cluster = LocalCluster(n_workers=job.workers, threads_per_worker=1, processes=True,
                               host="127.0.0.1", scheduler_port=0, dashboard_address=None,
                               scheduler_kwargs={"dashboard_address": "127.0.0.1:0"},  # HTTP: loopback, any port
                               env=blas_environment(job.threads),
                               silence_logs=logging.CRITICAL)  # failures are reported by the client
    with cluster, Client(cluster) as client:
        client.wait_for_workers(job.workers, timeout=60)
        yield client


def blas_environment(threads: int) -> dict[str, str]:
    """Thread counts for numpy's BLAS and OpenMP, to be set before a worker process imports numpy."""
    return {name: str(threads) for name in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")}


def local_cluster_config(threads: int, retries: int) -> dict:
    """Dask settings of the local cluster: BLAS threads before spawn, deaths allowed, one task per thread.

    The pre-spawn environment replaces Dask's default, which also sets MALLOC_TRIM_THRESHOLD_ (see
    :func:`_malloc_tuning` for why that slows the tracker down).
    """
    return {"distributed.nanny.pre-spawn-environ": blas_environment(threads),
            "distributed.scheduler.allowed-failures": retries,
            "distributed.scheduler.worker-saturation": 1.0}


def _run_tasks(client, todo: list[Capture], results_dir: Path, job: BatchJob, settings: str
               ) -> Iterator[CaptureResult]:
    """Submit the captures, at most one per worker thread in flight (a dead worker then costs one capture a
    strike, not a queue of them); yield each result as it comes; show done / failed / running."""
    from distributed import wait

    pending = list(reversed(todo))
    running: dict = {}
    counts = {"done": 0, "failed": 0}
    with Progress("batch", len(todo), quiet=job.quiet) as progress:
        while pending or running:
            slots = max(1, sum(client.nthreads().values()))
            while pending and len(running) < slots:
                capture = pending.pop()
                future = client.submit(process_capture, capture, results_dir, job.track, settings, job.threads,
                                       key=f"strider-batch-{capture.name}-{uuid.uuid4().hex[:8]}",
                                       retries=job.retries, pure=False)
                running[future] = capture
            try:
                finished = wait(list(running), timeout=1.0, return_when="FIRST_COMPLETED").done
            except TimeoutError:
                continue
            for future in finished:
                result = _outcome(future, running.pop(future))
                counts[result.status] += 1
                progress.step(note=f"{counts['done']} done, {counts['failed']} failed, {len(running)} running")
                yield result


def _outcome(future, capture: Capture) -> CaptureResult:
    from distributed import KilledWorker

    try:
        return future.result()
    except KilledWorker as e:
        reason = (f"the worker died on each of {e.allowed_failures + 1} attempts (killed, or over its memory "
                  f"limit); last worker {e.last_worker.address}")
    except Exception as e:  # a bug in one capture must not lose the others; the traceback goes to the log
        log.error("%s: %s", capture.name, e, exc_info=e)
        reason = one_line(f"{type(e).__name__}: {e}")
    finally:
        future.release()
    return CaptureResult(capture=capture.name, status="failed", reason=reason)
