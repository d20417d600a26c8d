"""A tqdm progress bar that stays quiet in CI and when output is not a terminal."""

from __future__ import annotations

import os
import sys
from typing import Any

from tqdm.auto import tqdm

__all__ = ["is_quiet", "progress_bar"]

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
