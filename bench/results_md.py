"""Replace one ``<!-- section: NAME -->`` block of ``bench/RESULTS.md`` in place (atomic write)."""

from __future__ import annotations

import re
from pathlib import Path

from yolobanana.atomic import write_text

RESULTS = Path(__file__).resolve().parent / "RESULTS.md"


def write_section(name: str, body: str, path: Path = RESULTS) -> None:
    """Put ``body`` (markdown, starting with its ``## `` heading) between the markers of ``name``."""
    text = path.read_text() if path.exists() else "# Benchmark results\n"
    start, end = f"<!-- section: {name} -->", f"<!-- /section: {name} -->"
    block = f"{start}\n{body.strip()}\n{end}"
    pattern = re.compile(re.escape(start) + r".*?" + re.escape(end), re.S)
    text = pattern.sub(lambda _: block, text) if pattern.search(text) else text.rstrip() + "\n\n" + block + "\n"
    write_text(path, text)
