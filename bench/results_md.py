"""Replace one ``<!-- section: NAME -->`` block of ``bench/RESULTS.md`` in place (atomic write)."""

from __future__ import annotations

import re
from pathlib import Path

from yolobanana.atomic import write_text

RESULTS = Path(__file__).resolve().parent / "RESULTS.md"


def command_line(script: str, argv: list[str] | None = None) -> str:
    """How a benchmark was run, for its section's ``Command:``: ``python bench/SCRIPT`` with the
    arguments it was given (``sys.argv`` unless ``argv``), behind ``nice -n N`` when it ran niced."""
    import os
    import shlex
    import sys

    args = sys.argv[1:] if argv is None else argv
    nice = os.nice(0)
    return f"{f'nice -n {nice} ' if nice else ''}python bench/{script}" + "".join(f" {shlex.quote(a)}" for a in args)


def write_section(name: str, body: str, path: Path = RESULTS) -> None:
    """Put ``body`` (markdown, starting with its ``## `` heading) between the markers of ``name``."""
    text = path.read_text() if path.exists() else "# Benchmark results\n"
    start, end = f"<!-- section: {name} -->", f"<!-- /section: {name} -->"
    block = f"{start}\n{body.strip()}\n{end}"
    pattern = re.compile(re.escape(start) + r".*?" + re.escape(end), re.S)
    text = pattern.sub(lambda _: block, text) if pattern.search(text) else text.rstrip() + "\n\n" + block + "\n"
    write_text(path, text)


def run_and_write(parser, run, write: bool) -> int:
    """A ``bench/`` wrapper's end: ``run()`` a package benchmark (:class:`~yolobanana.benchmarks.common.
    BenchResult`), its refused options as ``parser``'s usage error (exit 2) and a missing extra as one
    line (exit 3); print its markdown and, when ``write``, put it in its section of RESULTS.md."""
    import sys

    from yolobanana.errors import InputError, MissingExtraError

    try:
        result = run()
    except InputError as exc:
        parser.error(str(exc))
    except MissingExtraError as exc:
        parser.exit(3, f"{parser.prog}: error: {exc}\n")
    print(result.markdown)
    if write:
        write_section(result.section, result.markdown)
        print(f"wrote the {result.section} section of bench/RESULTS.md", file=sys.stderr)
    return 0

