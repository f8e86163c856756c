"""Tests of `strider batch` (app.batch, app.batch_records): captures, completeness markers, the summary, and
real loopback Dask clusters — four small synthetic captures plus a broken one, a rerun that skips, a worker
killed mid-capture, a capture whose worker always dies, and the workers' BLAS threads."""

from __future__ import annotations

import csv
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from dataclasses import replace
from pathlib import Path

import pytest

from app.batch import BatchJob, open_client, run_batch
from app.batch_records import MARKER, completed_result, find_captures, settings_digest
from app.cli import main
from app.pipeline import TrackJob
from stereo.errors import InputError
from tracking.model_files import MOCAP_DIR
from tracking.tracker import TrackerOptions

GOOD = ("a_walk", "b_walk", "c_walk", "d_walk")
TRACK = TrackJob(input_dir=Path(), output_dir=Path(), options=TrackerOptions(max_points=500, max_iterations=8),
                 video=False, quiet=True)
OUTPUTS = ("joints.csv", "angles.csv", "track.json", "poses.bvh", MARKER)


# ----------------------------------------------------------------------------------------------- fixtures
@pytest.fixture(scope="module")
def captures(tmp_path_factory) -> Path:
    """CAPTURES_DIR: four 6-frame 320×240 synthetic walks (two clips, four seeds), a capture without its cam2
    folder, and a folder that is not a capture."""
    root = tmp_path_factory.mktemp("captures")
    clips = (MOCAP_DIR / "07" / "07_01.bvh", MOCAP_DIR / "02" / "02_01.bvh")
    jobs = [subprocess.Popen([sys.executable, "-m", "app.cli", "synth", str(clips[i % 2]), "-o", str(root / name),
                              "--frames", "6", "--size", "320x240", "--seed", str(i + 1), "--quiet"])
            for i, name in enumerate(GOOD)]
    assert all(job.wait(timeout=300) == 0 for job in jobs)
    shutil.copytree(root / GOOD[0], root / "broken")
    shutil.rmtree(root / "broken" / "cam2")
    (root / "notes").mkdir()
    (root / "notes" / "readme.txt").write_text("not a capture")
    return root


def subset(captures: Path, tmp_path: Path, names: tuple[str, ...]) -> Path:
    root = tmp_path / "captures"
    for name in names:
        shutil.copytree(captures / name, root / name)
    return root


def read_summary(results: Path) -> dict[str, dict[str, str]]:
    with open(results / "summary.csv", newline="") as f:
        return {row["capture"]: row for row in csv.DictReader(f)}


def hidden_leftovers(results: Path) -> list[str]:
    return sorted(p.name for p in results.iterdir() if p.name.startswith(".") and p.name != ".strider-batch.lock")


def run_in_thread(job: BatchJob) -> tuple[threading.Thread, dict]:
    box: dict = {}

    def target() -> None:
        try:
            box["results"] = run_batch(job)
        except BaseException as e:  # noqa: BLE001 — handed to the test's thread
            box["error"] = e

    thread = threading.Thread(target=target, daemon=True)
    thread.start()
    return thread, box


def kill_attempts(results: Path, name: str, worker_pids: set[int], thread: threading.Thread, *, limit: int,
                  timeout_s: float = 240.0) -> list[int]:
    """SIGKILL the worker processing ``name`` as soon as it starts (its temporary folder names its pid), up to
    ``limit`` times, while ``thread`` runs. Returns the killed pids."""
    killed: list[int] = []
    deadline = time.monotonic() + timeout_s
    while thread.is_alive() and len(killed) < limit and time.monotonic() < deadline:
        for tmp in results.glob(f".{name}.partial-*"):
            pid = int(tmp.name.rsplit("-", 1)[1])
            if pid not in killed:
                assert killed or pid in worker_pids, f"{pid} is not one of the workers {worker_pids}"
                os.kill(pid, signal.SIGKILL)
                killed.append(pid)
        time.sleep(0.02)
    return killed


# ----------------------------------------------------------------------------------------------- captures
def test_find_captures_lists_subfolders_with_a_rig_and_their_truth(captures):
    found = find_captures(captures)
    assert [c.name for c in found] == ["a_walk", "b_walk", "broken", "c_walk", "d_walk"]
    assert all(c.input_dir.is_absolute() and c.truth_dir == c.input_dir / "truth" for c in found)


def test_find_captures_rejects_a_missing_folder(tmp_path):
    with pytest.raises(InputError, match="no such captures folder"):
        find_captures(tmp_path / "nothing")


def test_find_captures_rejects_a_folder_without_captures(tmp_path):
    (tmp_path / "empty").mkdir()
    with pytest.raises(InputError, match="no captures found"):
        find_captures(tmp_path)


def test_find_captures_rejects_a_single_capture(captures):
    with pytest.raises(InputError, match="is itself a capture"):
        find_captures(captures / "a_walk")


def test_settings_digest_follows_the_results_not_the_folders():
    base = settings_digest(TRACK)
    assert settings_digest(replace(TRACK, input_dir=Path("x"), output_dir=Path("y"), quiet=False)) == base
    assert settings_digest(replace(TRACK, options=replace(TRACK.options, workers=3))) == base  # same results
    assert settings_digest(replace(TRACK, options=replace(TRACK.options, max_iterations=9))) != base
    assert settings_digest(replace(TRACK, video=True)) != base


# ------------------------------------------------------------------------------------ clusters, end to end
@pytest.mark.slow
def test_batch_on_a_local_cluster_tracks_every_capture_records_failures_and_resumes(captures, tmp_path):
    results = tmp_path / "results"
    job = BatchJob(captures_dir=captures, results_dir=results, track=TRACK, workers=2, retries=1, quiet=True)
    seen = []
    first = run_batch(job, on_result=seen.append)
    assert [r.capture for r in first] == ["a_walk", "b_walk", "broken", "c_walk", "d_walk"]
    assert sorted(r.capture for r in seen) == sorted(r.capture for r in first)
    rows = read_summary(results)
    assert list(rows) == ["a_walk", "b_walk", "broken", "c_walk", "d_walk"]
    for name in GOOD:
        row = rows[name]
        assert row["status"] == "done", row
        assert int(row["frames"]) == 6 and 0 <= int(row["frames_flagged"]) <= 6
        assert float(row["seconds"]) > 0 and 0 < float(row["residual_mm"]) < 100
        assert 0 < float(row["mpjpe_lower_mm"]) < 500 and 0 <= float(row["knee_rmse_deg"]) < 90
        assert 0 < float(row["peak_rss_mb"]) < 4000 and row["reason"] == ""
        assert all((results / name / f).is_file() for f in OUTPUTS)
        assert not (results / name / "video.mp4").exists()  # video is off by default in batch
    workers = {rows[name]["worker"] for name in GOOD}
    assert len(workers) == 2, workers  # both workers took captures
    broken = rows["broken"]
    assert broken["status"] == "failed" and "cam2" in broken["reason"] and "missing camera folder" in broken["reason"]
    assert "\n" not in broken["reason"]
    assert not (results / "broken").exists() and not (results / "notes").exists()
    assert hidden_leftovers(results) == []

    markers = {name: (results / name / MARKER).stat().st_mtime_ns for name in GOOD}
    second = run_batch(job)
    assert {r.capture: r.status for r in second} == {**dict.fromkeys(GOOD, "skipped"), "broken": "failed"}
    rows2 = read_summary(results)
    for name in GOOD:
        assert rows2[name]["status"] == "skipped"
        assert {k: v for k, v in rows2[name].items() if k != "status"} == \
               {k: v for k, v in rows[name].items() if k != "status"}
        assert (results / name / MARKER).stat().st_mtime_ns == markers[name]  # not redone

    # Completeness: a changed setting, a deleted output or a touched input makes a capture incomplete again.
    found = {c.name: c for c in find_captures(captures)}
    digest = settings_digest(TRACK)
    assert completed_result(results / "a_walk", found["a_walk"], digest).status == "skipped"
    assert completed_result(results / "a_walk", found["a_walk"], settings_digest(replace(TRACK, video=True))) is None
    (results / "b_walk" / "poses.bvh").unlink()
    assert completed_result(results / "b_walk", found["b_walk"], digest) is None
    image = next((captures / "c_walk" / "cam0").iterdir())
    os.utime(image, ns=(image.stat().st_atime_ns, image.stat().st_mtime_ns + 1_000_000_000))
    assert completed_result(results / "c_walk", {c.name: c for c in find_captures(captures)}["c_walk"], digest) is None


@pytest.mark.slow
def test_a_worker_killed_mid_capture_leaves_nothing_and_another_worker_finishes_it(captures, tmp_path):
    root = subset(captures, tmp_path, ("a_walk", "b_walk"))
    results = tmp_path / "results"
    cluster_job = BatchJob(captures_dir=root, results_dir=results, track=TRACK, workers=2, retries=2, quiet=True)
    with open_client(cluster_job) as client:
        worker_pids = set(client.run(os.getpid).values())
        assert len(worker_pids) == 2
        job = replace(cluster_job, scheduler=client.scheduler.address)  # the --scheduler path
        thread, box = run_in_thread(job)
        killed = kill_attempts(results, "a_walk", worker_pids, thread, limit=1)
        assert len(killed) == 1 and killed[0] in worker_pids
        assert not (results / "a_walk").exists()  # nothing under the final name while it is redone
        thread.join(timeout=240)
        assert not thread.is_alive() and "error" not in box, box
        new_pids = set(client.run(os.getpid).values())
    assert killed[0] not in new_pids and len(new_pids) == 2  # the nanny replaced the dead worker
    rows = read_summary(results)
    assert {name: row["status"] for name, row in rows.items()} == dict.fromkeys(("a_walk", "b_walk"), "done")
    assert int(rows["a_walk"]["worker"].rsplit(":", 1)[1]) != killed[0]
    assert all((results / "a_walk" / f).is_file() for f in OUTPUTS)
    assert hidden_leftovers(results) == []


@pytest.mark.slow
def test_a_capture_that_always_kills_its_worker_fails_after_the_retries(captures, tmp_path):
    root = subset(captures, tmp_path, ("a_walk", "b_walk"))
    results = tmp_path / "results"
    cluster_job = BatchJob(captures_dir=root, results_dir=results, track=TRACK, workers=2, retries=1, quiet=True)
    with open_client(cluster_job) as client:
        worker_pids = set(client.run(os.getpid).values())
        thread, box = run_in_thread(replace(cluster_job, scheduler=client.scheduler.address))
        killed = kill_attempts(results, "a_walk", worker_pids, thread, limit=3)
        thread.join(timeout=240)
        assert not thread.is_alive() and "error" not in box, box
    assert len(killed) == 2  # retries=1: two attempts, both killed, then the scheduler gives up
    rows = read_summary(results)
    assert rows["a_walk"]["status"] == "failed" and "died on each of 2 attempts" in rows["a_walk"]["reason"]
    assert rows["b_walk"]["status"] == "done"
    assert not (results / "a_walk").exists() and hidden_leftovers(results) == []


def _thread_report() -> dict:
    import numpy  # noqa: F401  (loads BLAS)
    from threadpoolctl import threadpool_info

    from app.batch import _thread_limits

    with _thread_limits(1):
        import cv2

        cv_threads = cv2.getNumThreads()
    return {"env": {k: os.environ.get(k) for k in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")},
            "malloc_trim": os.environ.get("MALLOC_TRIM_THRESHOLD_"),
            "blas": [p["num_threads"] for p in threadpool_info() if p["user_api"] == "blas"], "cv": cv_threads}


@pytest.mark.slow
def test_local_cluster_workers_use_one_blas_thread_each(tmp_path):
    job = BatchJob(captures_dir=tmp_path, results_dir=tmp_path, track=TRACK, workers=2, quiet=True)
    with open_client(job) as client:
        workers = list(client.nthreads())
        assert client.nthreads() == dict.fromkeys(workers, 1)  # one Dask thread per worker process
        reports = {w: client.submit(_thread_report, workers=[w], pure=False).result() for w in workers}  # tasks
        scheduler_host = client.scheduler.address
    assert scheduler_host.startswith("tcp://127.0.0.1:")
    for report in reports.values():
        assert report["env"] == dict.fromkeys(report["env"], "1")
        assert report["blas"] and set(report["blas"]) == {1}
        assert report["cv"] == 1
        assert report["malloc_trim"] is None  # Dask's default would slow numpy down (app.batch._malloc_tuning)


# ----------------------------------------------------------------------------------------------- the CLI
@pytest.mark.parametrize("args, message", [
    (["{tmp}/missing", "-o", "{tmp}/out"], "no such captures folder"),
    (["{tmp}", "-o", "{tmp}/out"], "no captures found"),
    (["{captures}", "-o", "{tmp}/out", "--scheduler", "localhost"], "--scheduler: expected an address"),
    (["{captures}", "-o", "{tmp}/out", "--scheduler", "tcp://127.0.0.1:9", "--connect-timeout", "1"],
     "--scheduler: cannot reach a Dask scheduler at tcp://127.0.0.1:9"),
    (["{captures}", "-o", "{tmp}/out", "--workers", "0"], "--workers: must be at least 1"),
    (["{captures}", "-o", "{captures}"], "would replace the input"),
    (["{captures}", "-o", "{captures}/broken/out"], "is inside the capture"),
    (["{captures}", "-o", "{tmp}/out", "--model", "{tmp}/none.npz"], "none.npz"),
])
def test_cli_bad_input_is_one_line_and_exit_2(args, message, tmp_path, captures, capsys):
    root = tmp_path / "caps"
    if "{captures}" in " ".join(args):
        shutil.copytree(captures / "broken", root / "broken")
    argv = ["batch", *(a.format(tmp=tmp_path, captures=root) for a in args)]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("strider: error: ") and "\n" not in err and message in err, err
    assert not (tmp_path / "out" / "broken").exists()
    if root.exists():
        assert (root / "broken" / "rig.yaml").is_file() and (root / "broken" / "cam0").is_dir()  # input untouched


def test_one_batch_at_a_time_per_results_folder(captures, tmp_path):
    from app.batch import _results_lock

    root = subset(captures, tmp_path, ("broken",))
    results = tmp_path / "results"
    results.mkdir()
    job = BatchJob(captures_dir=root, results_dir=results, track=TRACK, quiet=True)
    with _results_lock(results), pytest.raises(InputError, match="another strider batch is writing here"):
        run_batch(job)
