"""Online bound refinement (§4.6.4) kept for one episode or across episodes: AEMS-SR's returns.

    python -m bench.aems_sr_refinement                                   # RobotDelivery-5, 0.1 s, 20 episodes
    python -m bench.aems_sr_refinement --corridors 3 --budget 0.5 --episodes 8

Runs the same episodes (seed 0, episodes 0..n-1, cut at 300 steps) twice with AEMS-SR and
``improve_bounds=True``: with a fresh planner per episode, as ``bench.aems_sr_tables`` does
(refinements live one episode), and with one planner for all of them in order (refinements carry
over, as the thesis says they can "over successive time steps and episodes"). Writes
``bench/results/aems_sr_refinement.{json,md}``.
"""

from __future__ import annotations

import os

os.environ.setdefault(
    "OPENBLAS_NUM_THREADS", "1"
)  # before NumPy loads: one core per search, no BLAS thread stalls

import argparse
import platform
import time
from pathlib import Path

import torch

from bench.report import write_report
from torchrl_statebelief.planning.evaluation import (
    make_bounds,
    make_domain,
    make_planner,
    run_episode,
    summarize,
)

RESULTS = Path(__file__).parent / "results"


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--corridors", type=int, default=5)
    parser.add_argument("--budget", type=float, default=0.1)
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--max-steps", type=int, default=300)
    parser.add_argument("--output", type=Path, default=RESULTS / "aems_sr_refinement.json")
    args = parser.parse_args()
    torch.set_num_threads(1)
    pomdp, cost = make_domain("robot_delivery", n_corridors=args.corridors)
    bounds = make_bounds(pomdp, cost)

    def planner():
        return make_planner(
            "aems_sr", pomdp, cost, bounds=bounds, time_budget=args.budget, improve_bounds=True
        )

    load_before, started = os.getloadavg(), time.perf_counter()
    rows = {}
    for mode in ("per_episode", "across_episodes"):
        shared = planner()
        stats = [
            run_episode(
                pomdp,
                cost,
                planner() if mode == "per_episode" else shared,
                seed=0,
                episode=i,
                max_steps=args.max_steps,
            )
            for i in range(args.episodes)
        ]
        rows[mode] = summarize(stats)
        print(mode, {k: round(v, 3) for k, v in rows[mode].items()}, flush=True)
    report = {
        "machine": f"{platform.machine()}, {os.cpu_count()} cores shared with other jobs, torch threads 1",
        "domain": f"robot_delivery_{args.corridors}",
        "budget": args.budget,
        "episodes": args.episodes,
        "max_steps": args.max_steps,
        "load_average_before": load_before,
        "load_average_after": os.getloadavg(),
        "wall_seconds": time.perf_counter() - started,
        "rows": rows,
    }
    lines = [
        "# AEMS-SR: refinements per episode or across episodes",
        "",
        f"`python -m bench.aems_sr_refinement --corridors {args.corridors} --budget {args.budget} "
        f"--episodes {args.episodes}` — {report['machine']}; load average {load_before[0]:.2f} before, "
        f"{report['load_average_after'][0]:.2f} after; {report['wall_seconds'] / 60:.1f} min; episodes cut "
        f"at {args.max_steps} steps.",
        "",
        "| refinements | return | steps | requests | ended before the cut | expansions / step | ER % |",
        "|---|---|---|---|---|---|---|",
    ]
    for mode, row in rows.items():
        lines.append(
            f"| {mode.replace('_', ' ')} | {row['return_mean']:.2f} ± {row['return_se']:.2f} | "
            f"{row['steps_mean']:.0f} | {row['requests_mean']:.1f} | {row['terminated_fraction']:.2f} | "
            f"{row['expansions_per_step']:.0f} | {100 * row['error_reduction_mean']:.1f} |"
        )
    print(write_report(args.output, report, lines))


if __name__ == "__main__":
    main()
