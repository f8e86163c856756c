"""Write a benchmark's table into benchmarks/README.md between its two markers (or append a section)."""

from __future__ import annotations

from pathlib import Path

README = Path(__file__).resolve().parent / "README.md"


def write_table(marker: str, text: str, heading: str, readme: Path = README) -> None:
    """Replace what lies between the two ``marker`` lines of ``readme`` with ``text``; without them, append
    ``heading`` (a Markdown block: title, command) and the marked table at the end."""
    body = readme.read_text() if readme.exists() else ""
    block = f"{marker}\n{text}\n{marker}"
    if body.count(marker) >= 2:
        start = body.index(marker)
        end = body.index(marker, start + len(marker)) + len(marker)
        body = body[:start] + block + body[end:]
    else:
        body += f"\n{heading}\n\n{block}\n"
    readme.write_text(body)
