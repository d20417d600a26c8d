"""Reads what an offline W&B run wrote, without network: the run file's history and config.

wandb 0.2x+ writes offline runs as ``run-<id>.wandb``: a 7-byte header (``:W&B``, a
2-byte magic, a version byte) followed by LevelDB-log records (32 KiB blocks; each
record chunk has a CRC32, a 2-byte length and a type: 1 full, 2 first, 3 middle, 4 last)
whose payloads are ``wandb.proto.wandb_internal_pb2.Record`` messages.
"""

from __future__ import annotations

import json
import struct
import time
from pathlib import Path
from typing import Any

from wandb.proto import wandb_internal_pb2

_HEADER_SIZE = 7
_BLOCK_SIZE = 32 * 1024
_CHUNK_HEADER = 7
_FULL, _FIRST, _MIDDLE, _LAST = 1, 2, 3, 4


def _payloads(data: bytes) -> list[bytes]:
    if data[:4] != b":W&B":
        raise ValueError("not a W&B run file")
    payloads, pending, offset = [], b"", _HEADER_SIZE
    while offset + _CHUNK_HEADER <= len(data):
        space = _BLOCK_SIZE - offset % _BLOCK_SIZE
        if space < _CHUNK_HEADER:
            offset += space
            continue
        _, length, kind = struct.unpack("<IHB", data[offset : offset + _CHUNK_HEADER])
        offset += _CHUNK_HEADER
        chunk = data[offset : offset + length]
        offset += length
        if kind == _FULL:
            payloads.append(chunk)
        elif kind == _FIRST:
            pending = chunk
        elif kind == _MIDDLE:
            pending += chunk
        elif kind == _LAST:
            payloads.append(pending + chunk)
        else:
            break
    return payloads


def _records(run_file: Path, timeout: float) -> list[Any]:
    """The run file's records, waiting until its "exit" record is on disk.

    ``run.finish()`` can return before wandb-core has flushed the transaction log (seen under
    load on 2 cores: a file holding only its 7-byte header right after ``finish``).
    """
    deadline = time.monotonic() + timeout
    while True:
        records = []
        for payload in _payloads(run_file.read_bytes()):
            record = wandb_internal_pb2.Record()
            record.ParseFromString(payload)
            records.append(record)
        if (
            any(record.WhichOneof("record_type") == "exit" for record in records)
            or time.monotonic() > deadline
        ):
            return records
        time.sleep(0.1)


def read_offline_run(run_dir: Path, *, timeout: float = 30.0) -> dict[str, Any]:
    """History rows, config and run id of the offline run under ``run_dir/wandb``."""
    (run_file,) = sorted(Path(run_dir).glob("wandb/offline-run-*/run-*.wandb"))
    history, config, run_id = [], {}, None
    for record in _records(run_file, timeout):
        kind = record.WhichOneof("record_type")
        if kind == "history":
            history.append(
                {
                    item.key or "/".join(item.nested_key): json.loads(item.value_json)
                    for item in record.history.item
                }
            )
        elif kind == "config":
            for item in record.config.update:
                config[item.key or "/".join(item.nested_key)] = json.loads(item.value_json)
        elif kind == "run":
            run_id = record.run.run_id
            for item in record.run.config.update:
                config[item.key or "/".join(item.nested_key)] = json.loads(item.value_json)
    return {"history": history, "config": config, "run_id": run_id}
