"""Writing a bench's results: ``<output>.json`` and the markdown beside it (``<output>.md``)."""

from __future__ import annotations

import json
import os
import platform
from pathlib import Path
from typing import Any

from torchrl_statebelief.experiment.run_summary import write_text_atomic


def machine_description() -> str:
    """The machine line of a bench report, e.g. ``"x86_64, 2 cores, torch threads 1"`` (one thread)."""
    return f"{platform.machine()}, {os.cpu_count()} cores, torch threads 1"


def write_report(output: Path, report: dict[str, Any], markdown_lines: list[str]) -> str:
    """Writes ``report`` to ``output`` (JSON), the lines to ``output`` with ``.md``; returns the markdown."""
    write_text_atomic(output, json.dumps(report, indent=2))
    markdown = "\n".join(markdown_lines) + "\n"
    write_text_atomic(output.with_suffix(".md"), markdown)
    return markdown
