"""Progress lines: one per stage of the tracker, each ending with its count and time; nothing when quiet."""

import io

from app.progress import StageProgress


def test_stage_progress_closes_each_stage_with_its_count():
    stream = io.StringIO()
    with StageProgress("track", stream=stream) as progress:
        for t in range(5):
            progress("global pose", t + 1, 5)
        progress("refinement", 0, 3)
        progress("refinement", 3, 3)
    lines = [line.strip() for line in stream.getvalue().replace("\r", "\n").splitlines() if " in " in line]
    assert [line.split(" in ")[0] for line in lines] == ["track global pose 5/5", "track refinement 3/3"]


def test_stage_progress_is_silent_when_quiet():
    stream = io.StringIO()
    with StageProgress("track", quiet=True, stream=stream) as progress:
        progress("global pose", 1, 1)
    assert stream.getvalue() == ""
