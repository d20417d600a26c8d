"""Incremental checkpoints of a replay buffer: each checkpoint writes only the rows new since the last.

A :class:`ChunkStore` keeps a storage's rows in chunk files (``chunk-000007.pt``: the slots written
between two checkpoints and their rows, zlib-compressed) in a directory beside the checkpoint, and
a small manifest (the chunks that still hold a live row, in write order) in the checkpoint itself.
Loading replays the manifest's chunks in order, so a slot gets the rows of the last chunk that wrote
it. A chunk is written atomically before the checkpoint that lists it, and deleted only after a
checkpoint that no longer lists it is in place: a kill or a full disk at any moment leaves the last
good checkpoint with every chunk it lists.

Example:
    >>> import tempfile, torch
    >>> from tensordict import TensorDict
    >>> from torchrl.data import LazyTensorStorage
    >>> storage = LazyTensorStorage(4)
    >>> storage.set(torch.arange(3), TensorDict({"obs": torch.arange(3.0)}, [3]))
    >>> store = ChunkStore(tempfile.mkdtemp())
    >>> store.write(torch.arange(3), storage.get(torch.arange(3)))
    >>> manifest = store.manifest()
    >>> store.committed()
    >>> restored = TensorDict({"obs": torch.zeros(4)}, [4])
    >>> store.load(manifest, restored)
    >>> restored["obs"].tolist()
    [0.0, 1.0, 2.0, 0.0]
"""

from __future__ import annotations

import os
import re
import zlib
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDict, TensorDictBase

from torchrl_statebelief.experiment.checkpoint import write_atomically

__all__ = ["ChunkStore", "compressed", "decompressed"]

_CHUNK = re.compile(r"chunk-(\d{6,})\.pt")


def compressed(rows: torch.Tensor) -> dict[str, Any]:
    """``rows`` as zlib-compressed bytes with their dtype and shape (what a ``weights_only`` load accepts)."""
    data = rows.contiguous().cpu().numpy().tobytes()
    return {"zlib": zlib.compress(data, 1), "dtype": rows.dtype, "shape": tuple(rows.shape)}


def decompressed(rows: torch.Tensor | dict[str, Any]) -> torch.Tensor:
    """The tensor of :func:`compressed` (a tensor, as older checkpoints store them, is returned as it is)."""
    if isinstance(rows, torch.Tensor):
        return rows
    data = bytearray(zlib.decompress(rows["zlib"]))
    if not data:
        return torch.zeros(rows["shape"], dtype=rows["dtype"])
    return torch.frombuffer(data, dtype=rows["dtype"]).reshape(rows["shape"])


class ChunkStore:
    """The chunk files of one storage in ``directory`` (created on the first write).

    Args:
        directory: where the chunks go, e.g. ``<run dir>/replay``.
    """

    def __init__(self, directory: str | os.PathLike[str]) -> None:
        self.directory = Path(directory)
        self._chunks: list[dict[str, Any]] = []  # {"name", "slots"} in write order
        self._next_id = 0

    def write(self, slots: torch.Tensor, rows: TensorDictBase) -> None:
        """Writes ``rows`` (the storage's rows at ``slots``, at least one) as the next chunk."""
        slots = slots.reshape(-1).to(torch.int64).cpu()
        if slots.numel() == 0 or rows.shape[:1] != slots.shape:
            raise ValueError(f"ChunkStore.write: {slots.numel()} slots but {rows.shape[0]} rows.")
        name = f"chunk-{self._next_id:06d}.pt"
        keys = list(rows.keys(True, True))
        payload = {"slots": slots, "keys": keys, "rows": [compressed(rows.get(key)) for key in keys]}
        self.directory.mkdir(parents=True, exist_ok=True)
        write_atomically(self.directory / name, payload)
        self._next_id += 1
        self._chunks.append({"name": name, "slots": slots})
        self._drop_superseded()

    def manifest(self) -> dict[str, Any]:
        """The live chunks (each still holds a row no later chunk rewrote), for the checkpoint."""
        return {
            "chunks": [{"name": c["name"], "slots": c["slots"].clone()} for c in self._chunks],
            "next_id": self._next_id,
        }

    def committed(self) -> None:
        """A checkpoint holding :meth:`manifest` is in place: deletes the chunk files it does not list."""
        listed = {chunk["name"] for chunk in self._chunks}
        if not self.directory.is_dir():
            return
        for path in self.directory.iterdir():
            if _CHUNK.fullmatch(path.name) and path.name not in listed:
                path.unlink(missing_ok=True)

    def load(self, manifest: dict[str, Any], rows_out: TensorDictBase) -> None:
        """Writes the manifest's chunks into ``rows_out`` (the storage's rows, ``[capacity]``) in order and
        adopts the manifest.

        Raises:
            FileNotFoundError: a listed chunk is missing (the directory is not the checkpoint's).
        """
        for chunk in manifest["chunks"]:
            path = self.directory / chunk["name"]
            if not path.is_file():
                raise FileNotFoundError(
                    f"ChunkStore.load: the checkpoint lists {chunk['name']} but {str(self.directory)!r} "
                    "lacks it; keep the replay directory beside the checkpoint it was written with."
                )
            payload = torch.load(path, weights_only=True)
            rows = TensorDict(
                {
                    key: decompressed(value)
                    for key, value in zip(payload["keys"], payload["rows"], strict=True)
                },
                batch_size=payload["slots"].shape,
            )
            rows_out[payload["slots"]] = rows
        self._chunks = [{"name": c["name"], "slots": c["slots"].clone()} for c in manifest["chunks"]]
        self._next_id = int(manifest["next_id"])
        self.committed()  # chunks of a checkpoint that never landed

    def _drop_superseded(self) -> None:
        if not self._chunks:
            return
        size = max(int(chunk["slots"].max()) for chunk in self._chunks) + 1
        owner = torch.full((size,), -1, dtype=torch.int64)
        for position, chunk in enumerate(self._chunks):
            owner[chunk["slots"]] = position
        live = set(owner[owner >= 0].tolist())
        self._chunks = [chunk for position, chunk in enumerate(self._chunks) if position in live]
