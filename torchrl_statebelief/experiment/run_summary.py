"""A run's ``summary.json``: what a finished (or time-limited) training reports, and spent resumes.

Every trainer ends by writing its summary with :func:`write_run_summary`. A later ``resume=`` of a run whose
frame budget or time limit is spent gets that summary back from :func:`spent_run_summary` and returns it
instead of evaluating and saving again, so the run directory (checkpoint, final model, logs) stays as the
training left it.

Examples:
    >>> import tempfile
    >>> from pathlib import Path
    >>> run_dir = Path(tempfile.mkdtemp())
    >>> _ = write_run_summary(run_dir, {"frames": 1000, "final_return": 0.5})
    >>> spent_run_summary(run_dir, frames=1000, total_frames=1000, elapsed_s=60.0, time_limit_minutes=None)
    {'frames': 1000, 'final_return': 0.5}
    >>> kwargs = {"total_frames": 2000, "elapsed_s": 60.0, "time_limit_minutes": None}
    >>> spent_run_summary(run_dir, frames=1000, **kwargs) is None
    True
"""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path
from typing import Any

__all__ = ["SUMMARY_FILENAME", "spent_run_summary", "write_run_summary", "write_text_atomic"]

SUMMARY_FILENAME = "summary.json"
"""Name of the summary file trainers write in their run directory."""


def write_run_summary(run_dir: str | os.PathLike[str], summary: dict[str, Any]) -> Path:
    """Writes ``summary`` as ``<run_dir>/summary.json`` through a temporary file and ``os.replace``.

    A reader, or a crash, sees the previous summary or the new one, never half of one.
    """
    return write_text_atomic(Path(run_dir) / SUMMARY_FILENAME, json.dumps(summary, indent=2) + "\n")


def write_text_atomic(path: str | os.PathLike[str], text: str) -> Path:
    """Writes ``text`` to ``path`` through a temporary file beside it and ``os.replace``.

    A reader (or a crash) sees the old file or the new one, never half of one. Parent directories are created.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    partial = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    try:
        partial.write_text(text)
        os.replace(partial, path)
    finally:
        partial.unlink(missing_ok=True)
    return path


def spent_run_summary(
    run_dir: str | os.PathLike[str],
    *,
    frames: int,
    total_frames: int,
    elapsed_s: float,
    time_limit_minutes: float | None,
) -> dict[str, Any] | None:
    """The saved summary of a run with nothing left to train, else ``None``.

    A run has nothing left when its ``frames`` reached ``total_frames`` or its training time ``elapsed_s``
    reached ``time_limit_minutes`` (the limit bounds the run's total training time over every resume), and it
    wrote a summary when it stopped. A run killed before its summary was written resumes as usual.

    Args:
        run_dir: the run directory.

    Keyword Args:
        frames: frames the run has collected (the checkpoint's counter).
        total_frames: the frame budget of this resume.
        elapsed_s: training time of the run so far, in seconds.
        time_limit_minutes: the time limit of this resume; ``None`` for none.
    """
    path = Path(run_dir) / SUMMARY_FILENAME
    spent = frames >= total_frames or (
        time_limit_minutes is not None and elapsed_s >= 60.0 * time_limit_minutes
    )
    if not (spent and path.is_file()):
        return None
    print(
        f"{run_dir}: nothing to resume ({frames} frames, {elapsed_s / 60:.1f} min trained; "
        f"total_frames={total_frames}, time_limit_minutes={time_limit_minutes}).",
        file=sys.stderr,
    )
    return json.loads(path.read_text())
