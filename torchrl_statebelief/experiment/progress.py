"""Progress: a tqdm bar on a terminal; off a terminal (CI, nohup, cluster jobs) a line every few seconds."""

from __future__ import annotations

import os
import sys
import time
from collections.abc import Callable
from typing import Any, TextIO

from tqdm.auto import tqdm

__all__ = ["ProgressLines", "is_quiet", "progress_bar"]

_FALSE_VALUES = ("", "0", "false", "no", "off")


def is_quiet() -> bool:
    """Whether progress bars should be hidden: ``CI`` is set, or stderr is not a TTY."""
    if os.environ.get("CI", "").strip().lower() not in _FALSE_VALUES:
        return True
    return not sys.stderr.isatty()


def progress_bar(
    total: int | None = None, *, desc: str | None = None, disable: bool | None = None, **kwargs: Any
) -> tqdm:
    """Returns a ``tqdm`` bar over ``total`` steps, hidden where :func:`is_quiet` says so.

    Args:
        total: number of steps, or ``None`` for an open-ended bar.

    Keyword Args:
        desc: label shown before the bar.
        disable: force the bar off (``True``) or on (``False``); ``None`` decides by
            :func:`is_quiet`.
        **kwargs: passed to ``tqdm`` (``unit``, ``initial``, ...).

    Examples:
        >>> with progress_bar(100, desc="frames", disable=True) as bar:
        ...     for _ in range(10):
        ...         _ = bar.update(1)
        >>> bar.disable
        True
    """
    if disable is None:
        disable = is_quiet()
    return tqdm(total=total, desc=desc, disable=disable, dynamic_ncols=True, **kwargs)


def _duration(seconds: float) -> str:
    seconds = int(round(seconds))
    hours, rest = divmod(seconds, 3600)
    minutes, seconds = divmod(rest, 60)
    return f"{hours}h{minutes:02d}m" if hours else f"{minutes}m{seconds:02d}s"


class ProgressLines:
    """One progress line every ``interval_s`` seconds, for output that is not a terminal.

    Where a tqdm bar is hidden (:func:`is_quiet`), a redirected log would show nothing until the end;
    this prints ``desc: done/total unit (percent), rate, the given fields, ETA`` instead.

    Args:
        total: the number of steps of the run.

    Keyword Args:
        desc: the line's label.
        unit: what is counted. Defaults to ``"frames"``.
        interval_s: seconds between two lines; ``0`` prints at every :meth:`update`. Defaults to 30.
        initial: the steps already done when the clock starts (a resumed run's frames).
        stream: where the lines go. Defaults to ``sys.stderr``.
        clock: the time source, in seconds. Defaults to ``time.monotonic``.

    Examples:
        >>> import io
        >>> now = [0.0]
        >>> out = io.StringIO()
        >>> lines = ProgressLines(1000, desc="lan 3m", interval_s=30, stream=out, clock=lambda: now[0])
        >>> lines.update(100, win=0.5) is None  # not due yet
        True
        >>> now[0] = 40.0
        >>> lines.update(400, ret="3.20", win="0.50")
        'lan 3m: 400/1,000 frames (40.0%), 10 frames/s, ret 3.20, win 0.50, ETA 1m00s'
    """

    def __init__(
        self,
        total: int,
        *,
        desc: str = "",
        unit: str = "frames",
        interval_s: float = 30.0,
        initial: int = 0,
        stream: TextIO | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        if not interval_s >= 0:
            raise ValueError(
                f"progress.interval_s must be a non-negative number of seconds, got {interval_s!r}."
            )
        self.total, self.desc, self.unit, self.interval_s = int(total), desc, unit, float(interval_s)
        self.stream, self.clock = stream, clock
        self._initial, self._start = int(initial), clock()
        self._last = self._start

    def update(self, done: int, **fields: Any) -> str | None:
        """Prints and returns a line if ``interval_s`` passed since the last one, with ``fields`` as given."""
        now = self.clock()
        if now - self._last < self.interval_s:
            return None
        self._last = now
        rate = (done - self._initial) / max(now - self._start, 1e-9)
        parts = [f"{done:,}/{self.total:,} {self.unit} ({100 * done / max(self.total, 1):.1f}%)"]
        parts.append(f"{rate:,.0f} {self.unit}/s")
        parts += [f"{name} {value}" for name, value in fields.items()]
        if rate > 0:
            parts.append(f"ETA {_duration(max(self.total - done, 0) / rate)}")
        line = f"{self.desc}: " + ", ".join(parts) if self.desc else ", ".join(parts)
        print(line, file=self.stream if self.stream is not None else sys.stderr, flush=True)
        return line
