"""Size and write time of LAN's periodic training checkpoints, against the buffer saved whole.

    python -m bench.checkpoint_size [--map 3m] [--frames 20000 200000] [--every 20000]

Collects frames with the trainer's parts (``recipes.lan.build`` on the default config, ε = 1 as at
the start of a run, no updates) into the 5000-episode buffer and writes what the trainer checkpoints
(networks, optimizer, buffer, ε, counters) every ``--every`` frames, the buffer saved incrementally
as the trainer saves it (``EpisodeReplayBuffer.save_incrementally``: a checkpoint adds the episodes
stored since the last one as a chunk file). At each of ``--frames`` it also times the same checkpoint
with the buffer saved whole (every stored episode, compressed) and with TorchRL's full replay-buffer
state (all 5000 storage rows, as checkpoints held before). Writes ``bench/results/checkpoint_size.{json,md}``.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import torch
from hydra import compose, initialize_config_dir
from torchrl.collectors import Collector

from bench.report import machine_description, write_report
from torchrl_statebelief.experiment import REPLAY_DIR, save_checkpoint
from torchrl_statebelief.recipes import CONFIG_DIR, lan

OUTPUT = Path(__file__).resolve().parent / "results" / "checkpoint_size.json"


class _FullBuffer:
    """The buffer's state as TorchRL's replay buffer gives it: all storage rows."""

    def __init__(self, buffer) -> None:
        self.buffer = buffer

    def state_dict(self) -> dict:
        return self.buffer.buffer.state_dict()


def _timed_size(path: Path, **state) -> tuple[float, int]:
    start = time.perf_counter()
    save_checkpoint(path, **state)
    return time.perf_counter() - start, path.stat().st_size


def _directory_bytes(directory: Path) -> int:
    return sum(path.stat().st_size for path in directory.glob("*") if path.is_file())


def _newest_chunk_bytes(directory: Path, before: set[str]) -> int:
    return sum(path.stat().st_size for path in directory.glob("chunk-*.pt") if path.name not in before)


def _compare_whole(parts, directory: Path, frames: int) -> dict:
    """The same checkpoint with the buffer saved whole (compressed) and with the full storage."""
    store, parts.buffer.store = parts.buffer.store, None
    try:
        state = parts.checkpoint_state()
        whole_s, whole = _timed_size(directory / "whole.pt", **state, counters={"frames": frames})
        state["buffer"] = _FullBuffer(parts.buffer)
        full_s, full = _timed_size(directory / "full.pt", **state, counters={"frames": frames})
    finally:
        parts.buffer.store = store
    return {
        "whole_mb": whole / 1e6,
        "whole_write_s": whole_s,
        "full_storage_mb": full / 1e6,
        "full_write_s": full_s,
    }


def _measure(map_name: str, report_at: list[int], every: int) -> list[dict]:
    with initialize_config_dir(config_dir=str(CONFIG_DIR), version_base="1.3"):
        cfg = compose("lan_smac_like", overrides=[f"env.map={map_name}"])
    torch.manual_seed(0)
    parts = lan.build(cfg)
    collector = Collector(
        parts.env, parts.policy, frames_per_batch=int(cfg.collector.frames_per_batch), total_frames=-1
    )
    parts.in_flight.attach(collector)
    rows, frames, next_checkpoint, pending = [], 0, every, sorted(report_at)
    with tempfile.TemporaryDirectory() as tmp:
        run_dir = Path(tmp)
        parts.buffer.save_incrementally(run_dir / REPLAY_DIR)
        for batch in collector:
            frames += batch.numel()
            parts.buffer.extend(parts.assembler.extend(batch))
            if frames < next_checkpoint:
                continue
            next_checkpoint += every
            before = {path.name for path in (run_dir / REPLAY_DIR).glob("chunk-*.pt")}
            seconds, size = _timed_size(
                run_dir / "checkpoint.pt", **parts.checkpoint_state(), counters={"frames": frames}
            )
            replay = _directory_bytes(run_dir / REPLAY_DIR)
            row = {
                "frames": frames,
                "episodes_stored": len(parts.buffer),
                "checkpoint_mb": size / 1e6,
                "chunk_written_mb": _newest_chunk_bytes(run_dir / REPLAY_DIR, before) / 1e6,
                "on_disk_mb": (size + replay) / 1e6,
                "write_s": seconds,
            }
            if pending and frames >= pending[0]:
                row.update(_compare_whole(parts, run_dir, frames))
                pending.pop(0)
            rows.append(row)
            print(row)
            if not pending:
                break
    collector.shutdown()
    return rows


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--map", default="3m")
    parser.add_argument("--frames", type=int, nargs="+", default=[20_000, 200_000])
    parser.add_argument("--every", type=int, default=20_000, help="frames between checkpoints")
    parser.add_argument("--output", type=Path, default=OUTPUT)
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    rows = _measure(args.map, args.frames, args.every)
    command = (
        f"python -m bench.checkpoint_size --map {args.map} --frames {' '.join(map(str, args.frames))} "
        f"--every {args.every}"
    )
    lines = [
        "# LAN checkpoint size and write time",
        "",
        f"`{command}`; MicroBattle {args.map}, default config (5000-episode buffer), ε = 1 collection,",
        f"a checkpoint every {args.every:,} frames; {machine_description()}.",
        "*checkpoint*: the file (networks, optimizer, ε, counters, the buffer's cursor and chunk list);",
        "*chunk*: the episodes stored since the last checkpoint, the file a checkpoint adds to `replay/`;",
        "*on disk*: the checkpoint plus its live chunks. *whole*: the same checkpoint with every stored",
        "episode in the file (compressed); *full storage*: with all 5000 storage rows (what checkpoints held",
        "before the buffer saved its episodes only).",
        "",
        "| frames | episodes stored | checkpoint (MB) | chunk (MB) | on disk (MB) | write (s) "
        "| whole (MB) | whole write (s) | full storage (MB) | full storage write (s) |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for row in rows:
        compared = (
            f"{row['whole_mb']:.1f} | {row['whole_write_s']:.2f} | {row['full_storage_mb']:.1f} | "
            f"{row['full_write_s']:.2f}"
            if "whole_mb" in row
            else " | | | "
        )
        lines.append(
            f"| {row['frames']:,} | {row['episodes_stored']:,} | {row['checkpoint_mb']:.2f} "
            f"| {row['chunk_written_mb']:.2f} | {row['on_disk_mb']:.1f} | {row['write_s']:.2f} | {compared} |"
        )
    report = {
        "command": command,
        "machine": machine_description(),
        "rows": rows,
    }
    print(write_report(args.output, report, lines))


if __name__ == "__main__":
    main()
