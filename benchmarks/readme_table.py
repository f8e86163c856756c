"""Write a benchmark's table into benchmarks/README.md between its two markers (or append a section)."""

from __future__ import annotations

import os
from pathlib import Path

README = Path(__file__).resolve().parent / "README.md"


def write_table(marker: str, text: str, heading: str, readme: Path = README) -> None:
    """Replace what lies between the two ``marker`` lines of ``readme`` with ``text``; without them, append
    ``heading`` (a Markdown block: title, command) and the marked table at the end. Written to a temporary
    name, then renamed: an interrupted run leaves the README as it was."""
    body = readme.read_text() if readme.exists() else ""
    block = f"{marker}\n{text}\n{marker}"
    if body.count(marker) >= 2:
        start = body.index(marker)
        end = body.index(marker, start + len(marker)) + len(marker)
        body = body[:start] + block + body[end:]
    else:
        body = body.rstrip("\n") + f"\n\n{heading}\n\n{block}\n"
    tmp = readme.with_name(f".{readme.name}.partial")
    tmp.write_text(body)
    os.replace(tmp, readme)
