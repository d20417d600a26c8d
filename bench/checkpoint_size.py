"""Size and write time of a LAN training checkpoint, against the full replay-buffer storage it used to hold.

    python -m bench.checkpoint_size [--map 3m] [--frames 20000 200000]

Collects ``frames`` frames with the trainer's parts (``recipes.lan.build`` on the default config,
ε = 1 as at the start of a run, no updates) into the 5000-episode buffer, then times
``save_checkpoint`` of what the trainer saves (networks, optimizer, buffer, ε, counters) and, for the
ratio, the same with TorchRL's full replay-buffer state (every one of the 5000 storage rows, as
checkpoints held before the buffer saved its stored episodes only). Writes
``bench/results/checkpoint_size.{json,md}``.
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
from torchrl_statebelief.experiment import save_checkpoint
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


def _measure(map_name: str, checkpoints: list[int]) -> list[dict]:
    with initialize_config_dir(config_dir=str(CONFIG_DIR), version_base="1.3"):
        cfg = compose("lan_smac_like", overrides=[f"env.map={map_name}"])
    torch.manual_seed(0)
    parts = lan.build(cfg)
    collector = Collector(
        parts.env, parts.policy, frames_per_batch=int(cfg.collector.frames_per_batch), total_frames=-1
    )
    rows, frames, pending = [], 0, sorted(checkpoints)
    with tempfile.TemporaryDirectory() as tmp:
        for batch in collector:
            frames += batch.numel()
            parts.buffer.extend(parts.assembler.extend(batch))
            if frames < pending[0]:
                continue
            state = parts.checkpoint_state()
            seconds, size = _timed_size(Path(tmp) / "now.pt", **state, counters={"frames": frames})
            state["buffer"] = _FullBuffer(parts.buffer)
            full_seconds, full_size = _timed_size(Path(tmp) / "full.pt", **state, counters={"frames": frames})
            rows.append(
                {
                    "frames": frames,
                    "episodes_stored": len(parts.buffer),
                    "size_mb": size / 1e6,
                    "write_s": seconds,
                    "full_storage_size_mb": full_size / 1e6,
                    "full_storage_write_s": full_seconds,
                }
            )
            print(rows[-1])
            pending.pop(0)
            if not pending:
                break
    collector.shutdown()
    return rows


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--map", default="3m")
    parser.add_argument("--frames", type=int, nargs="+", default=[20_000, 200_000])
    parser.add_argument("--output", type=Path, default=OUTPUT)
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    rows = _measure(args.map, args.frames)
    lines = [
        "# LAN checkpoint size and write time",
        "",
        f"`python -m bench.checkpoint_size --map {args.map} --frames {' '.join(map(str, args.frames))}`;",
        f"MicroBattle {args.map}, default config (5000-episode buffer), ε = 1 collection;",
        f"{machine_description()}.",
        "*full storage*: the same checkpoint with all 5000 buffer rows (what checkpoints held before).",
        "",
        "| frames | episodes stored | size (MB) | write (s) | full storage (MB) | full storage write (s) "
        "| size ratio |",
        "|---|---|---|---|---|---|---|",
    ]
    for row in rows:
        lines.append(
            f"| {row['frames']:,} | {row['episodes_stored']:,} | {row['size_mb']:.1f} "
            f"| {row['write_s']:.2f} | "
            f"{row['full_storage_size_mb']:.1f} | {row['full_storage_write_s']:.2f} | "
            f"{row['size_mb'] / row['full_storage_size_mb']:.2f} |"
        )
    report = {
        "command": f"python -m bench.checkpoint_size --map {args.map}",
        "machine": machine_description(),
        "rows": rows,
    }
    print(write_report(args.output, report, lines))


if __name__ == "__main__":
    main()
