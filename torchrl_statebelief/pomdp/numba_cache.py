"""Keeps numba's on-disk cache honest for kernels that call kernels of other files.

numba's ``cache=True`` checks only the file that holds a compiled function: a kernel that calls
(and so inlines) a kernel of another file is not recompiled when that other file changes, and a
stale machine-code copy would run. :func:`discard_stale_caches` hashes the sources of a group of
kernel modules and, when the hash differs from the one recorded at the last check, deletes the
group's cached kernels so that numba compiles them afresh. Call it before the group's first
compilation (the planners do, when they import their kernels).

Examples:
    >>> import sys, tempfile
    >>> from pathlib import Path
    >>> root = Path(tempfile.mkdtemp())
    >>> (root / "kernels_demo").mkdir()
    >>> for name in ("__init__", "caller", "callee"):
    ...     _ = (root / "kernels_demo" / f"{name}.py").write_text("")
    >>> sys.path.insert(0, str(root))
    >>> group = (["kernels_demo.caller"], ["kernels_demo.callee"])
    >>> discard_stale_caches(group[0], depends_on=group[1])  # nothing cached yet
    False
    >>> _ = (root / "kernels_demo" / "__pycache__" / "caller.f-1.py311.nbi").write_text("")
    >>> discard_stale_caches(group[0], depends_on=group[1])  # the group is unchanged: kept
    False
    >>> _ = (root / "kernels_demo" / "callee.py").write_text("x = 1")
    >>> discard_stale_caches(group[0], depends_on=group[1])  # the callee changed: discarded
    True
    >>> sys.path.remove(str(root))
"""

from __future__ import annotations

import hashlib
import importlib.util
from collections.abc import Sequence
from pathlib import Path

__all__ = ["discard_stale_caches"]


def _source(module: str) -> Path:
    spec = importlib.util.find_spec(module)
    if spec is None or spec.origin is None:
        raise ModuleNotFoundError(f"{module!r}: no such module to check numba's cache of.")
    return Path(spec.origin)


def discard_stale_caches(modules: Sequence[str], *, depends_on: Sequence[str]) -> bool:
    """Deletes the cached kernels of ``modules`` if their sources or those of ``depends_on`` changed.

    Only the cache numba keeps beside the sources (``__pycache__/<module>.*.nbi`` / ``.nbc``, where it
    writes when the source tree is writable, as in a development checkout) is checked; without write
    access nothing is done.

    Args:
        modules: the kernel modules (dotted names) whose caches go when anything in the group changed.
        depends_on: modules the kernels call into, hashed with them; their own caches are left to numba.

    Returns:
        Whether cached kernels were deleted.
    """
    sources = [_source(name) for name in (*modules, *depends_on)]
    digest = hashlib.sha256(b"".join(path.read_bytes() for path in sources)).hexdigest()
    cache_dir = sources[0].parent / "__pycache__"
    stamp = cache_dir / f"{sources[0].stem}.group.sha256"
    try:
        if stamp.read_text() == digest:
            return False
    except OSError:
        pass
    deleted = False
    try:
        for path in sources[: len(modules)]:
            for cached in [*cache_dir.glob(f"{path.stem}.*.nbi"), *cache_dir.glob(f"{path.stem}.*.nbc")]:
                cached.unlink()
                deleted = True
        cache_dir.mkdir(exist_ok=True)
        stamp.write_text(digest)
    except OSError:  # a read-only install: numba keeps its cache elsewhere, if anywhere
        return deleted
    return deleted
