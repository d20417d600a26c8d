"""Import cost of the package, each measured in fresh interpreters.

    python -m bench.import_time [--repeats 7]

Prints a table and writes ``bench/results/import_time.json``.
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import subprocess
import sys
from pathlib import Path

MODULES = ("torchrl_statebelief", "torchrl_statebelief.experiment", "torchrl")
OPTIONAL = ("popgym", "minatar", "mpe2", "jaxmarl", "jax", "smac", "wandb")


def _measure(module: str) -> dict:
    code = (
        f"import json, sys, time; start = time.perf_counter(); import {module}; elapsed = "
        f"time.perf_counter() - start; loaded = [m for m in {OPTIONAL!r} if m in sys.modules]; "
        "print(json.dumps({'seconds': elapsed, 'optional_loaded': loaded}))"
    )
    output = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    return json.loads(output.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--output", type=Path, default=Path(__file__).parent / "results" / "import_time.json")
    args = parser.parse_args()

    rows = []
    for module in MODULES:
        samples = [_measure(module) for _ in range(args.repeats)]
        seconds = [sample["seconds"] for sample in samples]
        rows.append(
            {
                "module": module,
                "median_s": statistics.median(seconds),
                "max_s": max(seconds),
                "optional_loaded": sorted({name for sample in samples for name in sample["optional_loaded"]}),
            }
        )
    print(f"{'import':34s} {'median s':>9s} {'max s':>7s}  optional packages loaded")
    for row in rows:
        print(
            f"{row['module']:34s} {row['median_s']:9.3f} {row['max_s']:7.3f}  "
            f"{row['optional_loaded'] or 'none'}"
        )
    args.output.parent.mkdir(parents=True, exist_ok=True)
    report = {
        "repeats": args.repeats,
        "python": platform.python_version(),
        "machine": f"{platform.machine()}, {__import__('os').cpu_count()} cores",
        "results": rows,
    }
    args.output.write_text(json.dumps(report, indent=2) + "\n")


if __name__ == "__main__":
    main()
