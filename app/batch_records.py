"""The bookkeeping of `strider batch` (app.batch): captures, completeness markers, summary.csv.

- :func:`find_captures`: the subfolders of CAPTURES_DIR holding a rig.yaml, each with its input fingerprint
  (the relative names, sizes and modification times of its files).
- :func:`settings_digest`: a digest of every TrackJob setting that changes the results.
- ``RESULTS_DIR/<capture>/batch.json`` (:func:`write_marker`, written last, just before the folder is renamed
  into place) records both, the list of files and the capture's result. :func:`completed_result` reads it
  back: the capture is complete when the fingerprint and the digest match and every listed file exists.
- :func:`write_summary`: ``summary.csv``, one row per capture, rewritten atomically.
"""

from __future__ import annotations

import csv
import dataclasses
import hashlib
import io
import json
import logging
import shutil
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from app.atomic import write_text_atomic
from app.pipeline import TrackJob
from stereo.errors import InputError

log = logging.getLogger(__name__)

MARKER = "batch.json"
SUMMARY = "summary.csv"
SUMMARY_COLUMNS = ("capture", "status", "frames", "frames_flagged", "seconds", "residual_mm",
                   "mpjpe_lower_mm", "knee_rmse_deg", "peak_rss_mb", "worker", "reason")


@dataclass(frozen=True)
class Capture:
    """One input folder of the batch: ``input_dir`` (absolute), its truth folder if any, its fingerprint."""

    name: str
    input_dir: Path
    truth_dir: Path | None
    fingerprint: str


@dataclass(frozen=True)
class CaptureResult:
    """One row of summary.csv. status: done / failed / skipped (done by an earlier run) / pending."""

    capture: str
    status: str
    frames: int | None = None
    frames_flagged: int | None = None
    seconds: float | None = None          # wall time of the capture's task on its worker
    residual_mm: float | None = None      # mean over frames of the RMS point-to-skin distance
    mpjpe_lower_mm: float | None = None   # against CAPTURE/truth/joints.csv, when it exists
    knee_rmse_deg: float | None = None
    peak_rss_mb: float | None = None      # the worker process's peak resident memory so far (≥ this capture's)
    worker: str = ""                      # host:pid of the worker process that did it
    reason: str = ""                      # one line, why it failed (or why truth could not be used)


# ---------------------------------------------------------------------------------------------- captures

def find_captures(captures_dir: Path) -> tuple[Capture, ...]:
    """The subfolders of ``captures_dir`` holding a rig.yaml, by name. InputError when there are none."""
    root = Path(captures_dir)
    if not root.is_dir():
        raise InputError(f"{root}: no such captures folder")
    if (root / "rig.yaml").is_file():
        raise InputError(f"{root}: is itself a capture (has rig.yaml); pass the folder that holds the captures")
    captures = []
    for sub in sorted(p for p in root.iterdir() if p.is_dir() and not p.name.startswith(".")):
        if not (sub / "rig.yaml").is_file():
            log.info("%s: no rig.yaml, not a capture", sub)
            continue
        truth = sub / "truth"
        captures.append(Capture(name=sub.name, input_dir=sub.resolve(),
                                truth_dir=truth.resolve() if (truth / "joints.csv").is_file() else None,
                                fingerprint=input_fingerprint(sub)))
    if not captures:
        raise InputError(f"{root}: no captures found (expected subfolders holding a rig.yaml)")
    return tuple(captures)


def input_fingerprint(folder: Path) -> str:
    """sha256 of the sorted (relative name, size, mtime in ns) of every non-hidden file under ``folder``."""
    digest = hashlib.sha256()
    for path in sorted(folder.rglob("*")):
        rel = path.relative_to(folder)
        if path.is_file() and not any(part.startswith(".") for part in rel.parts):
            st = path.stat()
            digest.update(f"{rel.as_posix()}\0{st.st_size}\0{st.st_mtime_ns}\n".encode())
    return digest.hexdigest()


def settings_record(job: TrackJob) -> dict:
    """Every setting of ``job`` that changes the results (not its folders, overwrite or quiet, nor the tracker's
    worker processes), as JSON."""
    skip = {"input_dir", "output_dir", "overwrite", "quiet"}
    record = {f.name: _canonical(getattr(job, f.name)) for f in dataclasses.fields(job) if f.name not in skip}
    if isinstance(record.get("options"), dict):
        record["options"].pop("workers", None)
    return record


def settings_digest(job: TrackJob) -> str:
    return hashlib.sha256(json.dumps(settings_record(job), sort_keys=True).encode()).hexdigest()


def _canonical(value):
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: _canonical(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, np.ndarray):
        return {"shape": list(value.shape), "sha256": hashlib.sha256(np.ascontiguousarray(value).tobytes()).hexdigest()}
    if isinstance(value, list | tuple):
        return [_canonical(v) for v in value]
    if isinstance(value, dict):
        return {str(k): _canonical(v) for k, v in value.items()}
    if isinstance(value, np.generic):
        return value.item()
    if value is None or isinstance(value, bool | int | float | str):
        return value
    return str(value)


def write_marker(folder: Path, capture: Capture, job: TrackJob, settings: str, result: CaptureResult) -> None:
    files = sorted(p.relative_to(folder).as_posix() for p in folder.rglob("*") if p.is_file())
    doc = {"format": "strider-batch", "version": 1, "capture": capture.name, "input": str(capture.input_dir),
           "input_fingerprint": capture.fingerprint, "settings_digest": settings,
           "settings": settings_record(job), "files": files, "result": dataclasses.asdict(result),
           "finished": time.strftime("%Y-%m-%dT%H:%M:%S%z")}
    write_text_atomic(folder / MARKER, json.dumps(doc, indent=1))


def completed_result(folder: Path, capture: Capture, settings: str) -> CaptureResult | None:
    """The recorded result if ``folder`` holds complete results of ``capture`` with ``settings``, else None."""
    try:
        doc = json.loads((folder / MARKER).read_text(encoding="utf-8"))
        if (doc.get("format") != "strider-batch" or doc.get("input_fingerprint") != capture.fingerprint
                or doc.get("settings_digest") != settings):
            return None
        if not all((folder / name).is_file() for name in doc["files"]):
            return None
        recorded = {k: v for k, v in doc["result"].items() if k in {f.name for f in dataclasses.fields(CaptureResult)}}
        return replace(CaptureResult(**recorded), status="skipped")
    except (OSError, ValueError, KeyError, TypeError):
        return None


# ------------------------------------------------------------------------------------- summary and cleanup

def write_summary(path: Path, results: list[CaptureResult]) -> None:
    """summary.csv, one row per capture (columns SUMMARY_COLUMNS; empty cells where not applicable)."""
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(SUMMARY_COLUMNS)
    for r in results:
        row = dataclasses.asdict(r)
        writer.writerow([_cell(row[c], c) for c in SUMMARY_COLUMNS])
    write_text_atomic(path, buf.getvalue())


def _cell(value, column: str) -> str:
    if value is None:
        return ""
    if isinstance(value, float):
        return f"{value:.{2 if column == 'knee_rmse_deg' else 1}f}"
    return str(value)


def remove_partials(results_dir: Path, names: list[str]) -> None:
    """Delete what dead workers left under hidden temporary names (``.<capture>.partial-*`` and the like)."""
    for name in names:
        for pattern in (f".{name}.partial-*", f"..{name}.partial-*", f".{name}.old-*"):
            for leftover in results_dir.glob(pattern):
                shutil.rmtree(leftover, ignore_errors=True)


def one_line(text: str) -> str:
    return " ".join(text.split())
