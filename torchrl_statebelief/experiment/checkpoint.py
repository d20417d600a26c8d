"""Atomic checkpoints that restore a run exactly: modules, optimizers, buffers, counters, RNGs.

A checkpoint is one ``torch.save`` file. Every keyword given to :func:`save_checkpoint` is
stored under its name: objects with ``state_dict()`` (``nn.Module``, optimizers, LR
schedulers, TorchRL replay buffers with their contents, loggers, collectors) are stored as
their state dict, ``torch.Generator`` and ``numpy.random.Generator`` objects as their state,
anything else (step counters, lists of returns) as it is. The global RNG states of
``random``, ``numpy`` and ``torch`` (and CUDA when it was initialised) are always saved.

Replay buffers are saved with their contents, so a resumed run samples the same batches
as an uninterrupted one; nothing is re-collected.
"""

from __future__ import annotations

import os
import pickle
import random
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch

__all__ = ["CheckpointError", "load_checkpoint", "save_checkpoint", "write_atomically"]

_FORMAT_VERSION = 1
_RNG_ENTRY = "rng"
_STATE_ENTRY = "state"


class CheckpointError(RuntimeError):
    """A checkpoint file could not be read or does not match what the caller restores into."""


def save_checkpoint(path: str | os.PathLike[str], /, **state: Any) -> Path:
    """Atomically writes a checkpoint holding ``state`` and the global RNG states.

    The file is written to a temporary file in the same directory, synced to disk,
    then moved over ``path`` with ``os.replace``: a crash mid-write leaves the previous
    checkpoint at ``path`` untouched.

    Args:
        path: destination file. Parent directories are created.
        **state: what to save, by name. Objects with ``state_dict()`` are saved as
            their state dict, random generators as their state, other values as they are.
            An object with a ``checkpoint_committed()`` method is told once the file is in place.

    Returns:
        The path written.

    Examples:
        >>> import tempfile, torch
        >>> net = torch.nn.Linear(2, 1)
        >>> opt = torch.optim.Adam(net.parameters())
        >>> path = save_checkpoint(tempfile.mkdtemp() + "/ckpt.pt", net=net, optim=opt, step=10)
        >>> load_checkpoint(path, net=net, optim=opt)["step"]
        10
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    payload = {
        "format_version": _FORMAT_VERSION,
        _STATE_ENTRY: {name: _capture(value) for name, value in state.items()},
        _RNG_ENTRY: global_rng_state(),
    }
    write_atomically(path, payload)
    for value in state.values():  # e.g. a buffer saved in chunks deletes those no checkpoint lists now
        committed = getattr(value, "checkpoint_committed", None)
        if callable(committed):
            committed()
    return path


def write_atomically(path: str | os.PathLike[str], payload: Any) -> None:
    """``torch.save(payload)`` to ``path`` through a synced temporary and ``os.replace``.

    A crash or a full disk mid-write leaves the previous file at ``path`` untouched; the temporaries
    of writers that were killed are removed by the next write.
    """
    path = Path(path)
    _remove_stale_temporaries(path)
    tmp_path = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    try:
        with open(tmp_path, "wb") as file:
            torch.save(payload, file)
            file.flush()
            os.fsync(file.fileno())
        os.replace(tmp_path, path)
    finally:
        tmp_path.unlink(missing_ok=True)
    _fsync_directory(path.parent)


def load_checkpoint(
    path: str | os.PathLike[str],
    /,
    *,
    restore_rng: bool = True,
    allow_pickle: bool = False,
    **targets: Any,
) -> dict[str, Any]:
    """Reads a checkpoint, loads it into ``targets`` and restores the global RNG states.

    Args:
        path: a file written by :func:`save_checkpoint`.

    Keyword Args:
        restore_rng: restore the global ``random``, ``numpy`` and ``torch`` RNG states
            saved with the checkpoint. Defaults to ``True``.
        allow_pickle: allow arbitrary pickled Python objects in the file
            (``torch.load(weights_only=False)``). Only for files you trust.
            Defaults to ``False``: tensors, numbers, strings and containers of them.
        **targets: objects to restore in place, by the name they were saved under:
            ``load_state_dict`` is called on stateful objects, ``set_state`` on
            ``torch.Generator`` and the state is assigned for ``numpy.random.Generator``.
            A target with a true ``optional_in_checkpoint`` attribute may be missing from the
            file (one written before it was saved): it is left as it is.

    Returns:
        Every saved entry by name (state dicts for stateful objects, values otherwise).

    Raises:
        FileNotFoundError: ``path`` does not exist.
        CheckpointError: the file is truncated or corrupt, was not written by
            :func:`save_checkpoint`, or lacks an entry named in ``targets``.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"No checkpoint at {str(path)!r}.")
    payload = _read(path, allow_pickle=allow_pickle)
    saved = payload[_STATE_ENTRY]
    missing = sorted(
        name
        for name in set(targets) - set(saved)
        if not getattr(targets[name], "optional_in_checkpoint", False)
    )
    if missing:
        raise CheckpointError(f"Checkpoint {str(path)!r} has no entry {missing}; it holds {sorted(saved)}.")
    for name, target in targets.items():
        if name not in saved:
            continue
        _restore(target, saved[name], name=name, path=path)
    if restore_rng:
        set_global_rng_state(payload[_RNG_ENTRY])
    return dict(saved)


def _read(path: Path, *, allow_pickle: bool) -> dict[str, Any]:
    try:
        payload = torch.load(path, map_location="cpu", weights_only=not allow_pickle)
    except pickle.UnpicklingError as error:
        if allow_pickle:
            raise CheckpointError(f"Checkpoint {str(path)!r} is corrupt: {error}") from error
        raise CheckpointError(
            f"Checkpoint {str(path)!r} holds Python objects that a weights-only load refuses "
            f"({error}). If you trust this file, call load_checkpoint(path, allow_pickle=True)."
        ) from error
    except Exception as error:
        raise CheckpointError(
            f"Checkpoint {str(path)!r} is truncated or corrupt and cannot be read: {error}"
        ) from error
    if not isinstance(payload, Mapping) or payload.get("format_version") != _FORMAT_VERSION:
        raise CheckpointError(
            f"{str(path)!r} was not written by torchrl_statebelief.experiment.save_checkpoint."
        )
    return payload


def _capture(value: Any) -> Any:
    if isinstance(value, torch.Generator):
        return value.get_state()
    if isinstance(value, np.random.Generator):
        return value.bit_generator.state
    state_dict = getattr(value, "state_dict", None)
    if callable(state_dict):
        return state_dict()
    return value


def _restore(target: Any, saved: Any, *, name: str, path: Path) -> None:
    if isinstance(target, torch.Generator):
        target.set_state(saved)
    elif isinstance(target, np.random.Generator):
        target.bit_generator.state = saved
    elif callable(getattr(target, "load_state_dict", None)):
        target.load_state_dict(saved)
    else:
        raise CheckpointError(
            f"Cannot restore entry {name!r} of {str(path)!r} into a {type(target).__name__}: "
            "targets need load_state_dict() or must be random generators. Read plain values "
            "from the returned dict instead."
        )


def global_rng_state() -> dict[str, Any]:
    algorithm, keys, position, has_gauss, cached_gaussian = np.random.get_state()
    state: dict[str, Any] = {
        "python": random.getstate(),
        "numpy": {
            "algorithm": algorithm,
            "keys": torch.from_numpy(keys.astype(np.int64)),
            "position": int(position),
            "has_gauss": int(has_gauss),
            "cached_gaussian": float(cached_gaussian),
        },
        "torch": torch.get_rng_state(),
    }
    if torch.cuda.is_available() and torch.cuda.is_initialized():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def set_global_rng_state(state: Mapping[str, Any]) -> None:
    version, internal, gauss = state["python"]
    random.setstate((version, tuple(internal), gauss))
    numpy_state = state["numpy"]
    np.random.set_state(
        (
            numpy_state["algorithm"],
            numpy_state["keys"].numpy().astype(np.uint32),
            numpy_state["position"],
            numpy_state["has_gauss"],
            numpy_state["cached_gaussian"],
        )
    )
    torch.set_rng_state(state["torch"])
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


def _remove_stale_temporaries(path: Path) -> None:
    """Deletes the half-written temporaries of ``path`` left by processes that were killed while writing."""
    for temporary in path.parent.glob(f".{path.name}.tmp-*"):
        pid = temporary.name.rsplit("-", 1)[-1]
        if not pid.isdigit() or int(pid) == os.getpid():
            continue
        try:
            os.kill(int(pid), 0)
        except ProcessLookupError:  # the writer is gone: its file was never completed
            temporary.unlink(missing_ok=True)
        except OSError:  # alive, or not ours to probe: leave it
            continue


def _fsync_directory(directory: Path) -> None:
    if os.name != "posix":
        return
    descriptor = os.open(directory, os.O_RDONLY)
    try:
        os.fsync(descriptor)
    finally:
        os.close(descriptor)
