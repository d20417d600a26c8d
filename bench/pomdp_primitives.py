"""Speed of the POMDP primitives the planners stand on: offline bounds and one node expansion.

    python -m bench.pomdp_primitives [--expansions 5000]

Bound computation (to tolerance 1e-6) on Tag and RobotDelivery-3/5/7, and the expansion
primitive ``TabularPOMDP.expand`` (every action's and observation's posterior and
probability) on Tag from a belief with support 28 (the uniform belief after one move and
observation). Target: ≤ 0.25 ms per expansion on one core. Prints a table and writes
``bench/results/pomdp_primitives.json``.
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path

import torch

from bench.report import machine_description
from torchrl_statebelief.planning import blind, fib, fib_sr, qmdp, qmdp_sr
from torchrl_statebelief.pomdp.domains import robot_delivery, tag

EXPANSION_TARGET_MS = 0.25


def _time_bounds(name, pomdp, cost):
    rows = []
    belief = pomdp.initial_belief.numpy()
    for label, build in [
        ("blind", lambda: blind(pomdp)),
        ("qmdp", lambda: qmdp(pomdp)),
        ("qmdp_sr", lambda: qmdp_sr(pomdp)),
        ("fib", lambda: fib(pomdp)),
        (f"fib_sr(c={cost})", lambda: fib_sr(pomdp, cost)),
    ]:
        start = time.perf_counter()
        bound = build()
        elapsed = time.perf_counter() - start
        rows.append(
            {
                "domain": name,
                "states": pomdp.num_states,
                "bound": label,
                "seconds": elapsed,
                "iterations": bound.iterations,
                "value_at_b0": bound.value(belief),
            }
        )
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--expansions", type=int, default=5000)
    parser.add_argument(
        "--output", type=Path, default=Path(__file__).parent / "results" / "pomdp_primitives.json"
    )
    args = parser.parse_args()
    torch.set_num_threads(1)

    domains = [("tag", tag(), 1.0)] + [(f"robot_delivery_{n}", robot_delivery(n), 0.1) for n in (3, 5, 7)]
    bound_rows = [row for name, pomdp, cost in domains for row in _time_bounds(name, pomdp, cost)]

    pomdp = domains[0][1]
    belief, _ = pomdp.belief_update(pomdp.initial_belief, 0, 5)
    belief = belief.numpy()
    for _ in range(200):
        pomdp.expand(belief)
    start = time.perf_counter()
    for _ in range(args.expansions):
        expansion = pomdp.expand(belief)
    expansion_ms = (time.perf_counter() - start) / args.expansions * 1e3

    print(f"{'domain':18s} {'S':>4s} {'bound':14s} {'seconds':>8s} {'iters':>6s} {'V(b0)':>9s}")
    for row in bound_rows:
        print(
            f"{row['domain']:18s} {row['states']:4d} {row['bound']:14s} {row['seconds']:8.3f} "
            f"{row['iterations']:6d} {row['value_at_b0']:9.4f}"
        )
    support = int((belief > 0).sum())
    verdict = "meets" if expansion_ms <= EXPANSION_TARGET_MS else "MISSES"
    print(
        f"\nTag expansion (support {support}, {expansion.states.size} reachable states, "
        f"{pomdp.num_actions}x{pomdp.num_observations} successors): {expansion_ms:.3f} ms ({verdict} the "
        f"{EXPANSION_TARGET_MS} ms target)"
    )

    report = {
        "machine": machine_description(),
        "python": platform.python_version(),
        "torch": torch.__version__,
        "bounds": bound_rows,
        "expansion": {
            "domain": "tag",
            "support": support,
            "reachable_states": int(expansion.states.size),
            "milliseconds": expansion_ms,
            "repeats": args.expansions,
            "target_ms": EXPANSION_TARGET_MS,
        },
    }
    args.output.parent.mkdir(parents=True, exist_ok=True)
    args.output.write_text(json.dumps(report, indent=2) + "\n")


if __name__ == "__main__":
    main()
