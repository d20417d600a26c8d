"""Writing a bench's results: ``<output>.json`` and the markdown beside it (``<output>.md``)."""

from __future__ import annotations

import json
import os
import platform
from pathlib import Path
from typing import Any


def machine_description() -> str:
    """The machine line of a bench report, e.g. ``"x86_64, 2 cores, torch threads 1"`` (benches run one thread)."""
    return f"{platform.machine()}, {os.cpu_count()} cores, torch threads 1"


def write_text_atomic(path: Path, text: str) -> Path:
    """Writes ``text`` to ``path`` through a temporary file beside it and ``os.replace``: a reader (or a crash)
    sees the old file or the new one, never half of one. Parent directories are created."""
    path.parent.mkdir(parents=True, exist_ok=True)
    partial = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    try:
        partial.write_text(text)
        os.replace(partial, path)
    finally:
        partial.unlink(missing_ok=True)
    return path


def write_report(output: Path, report: dict[str, Any], markdown_lines: list[str]) -> str:
    """Writes ``report`` to ``output`` (JSON) and the lines to ``output`` with ``.md``; returns the markdown."""
    write_text_atomic(output, json.dumps(report, indent=2))
    markdown = "\n".join(markdown_lines) + "\n"
    write_text_atomic(output.with_suffix(".md"), markdown)
    return markdown
