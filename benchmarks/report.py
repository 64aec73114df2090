"""One writer for generated sections of docs/benchmarks.md and docs/results.md."""

from __future__ import annotations

from pathlib import Path

DOCS = Path(__file__).resolve().parents[1] / "docs"


def write_section(doc: Path, tag: str, text: str) -> None:
    """Replace the block between `<!-- {tag}:begin -->` and `<!-- {tag}:end -->` (append it when absent)."""
    begin, end = f"<!-- {tag}:begin -->", f"<!-- {tag}:end -->"
    block = f"{begin}\n{text.rstrip()}\n{end}\n"
    old = doc.read_text() if doc.is_file() else ""
    if begin in old and end in old:
        new = old[: old.index(begin)] + block + old[old.index(end) + len(end) + 1:]
    else:
        new = old.rstrip() + "\n\n" + block if old else block
    doc.write_text(new)
