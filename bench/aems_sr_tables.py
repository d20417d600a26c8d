"""Regenerates the thesis's Tables 4.1 and 4.2: POMCP, AEMS and AEMS-SR on RobotDelivery and Tag.

    python -m bench.aems_sr_tables --episodes 0.1=20,0.5=4,1.0=2 --workers 2
    python -m bench.aems_sr_tables --domains tag --episodes 0.1=100,0.5=20,1.0=10 --merge  # Tag's rows anew
    python -m bench.aems_sr_tables --variants aems+,aems_sr+ --keep-refinements --merge    # Table 4.2 anew
    python -m bench.aems_sr_tables --domains robot_delivery_3 --budgets 0.1 --episodes 0.1=2 \
        --output runs/aems_sr_tables_check.json

RobotDelivery 3 / 5 / 7 with c = 0.1 and Tag with c = 1 (Tag's published protocol: the start
belief is uniform, no first observation); budgets 0.1 / 0.5 / 1 s per decision; blind lower and
FIB-SR upper bounds; Table 4.1 without and Table 4.2 with online bound refinement (POMCP has
no bounds: Table 4.1 only). Every planner meets the same episodes (episode i's initial state
and env samples depend on the seed and i only). Reports the discounted return ± standard
error, expansions per step, error reduction ± s.e. (AEMS and AEMS-SR) and the p99 decision
time, next to the thesis's numbers. Episodes are cut at 40 steps on Tag (the thesis's POMCP
figure, -17.43 = -Σ_{t<40} 0.95^t, is a 40-step episode that never tags) and at 300 on
RobotDelivery (γ^300 < 0.05; its episodes end at the exit, a cut at 40 steps cost AEMS-SR a
third of its return). Refinements live one episode (a fresh planner per episode) unless
``--keep-refinements``: then each worker process keeps one planner per cell for all its episodes,
in order, so that refinements carry over (with one worker, in episode order). ``--merge``
replaces the rows of this run's domains and variants in an existing output and keeps the others
(each run's settings are recorded with the rows it made). Writes
``bench/results/aems_sr_tables.{json,md}``.
"""

from __future__ import annotations

import os

os.environ.setdefault(
    "OPENBLAS_NUM_THREADS", "1"
)  # before NumPy loads: one core per search, no BLAS thread stalls

import argparse
import json
import platform
import time
from pathlib import Path

import torch

from bench.report import write_report
from torchrl_statebelief.planning.evaluation import (
    Evaluation,
    make_bounds,
    make_domain,
    run_episodes,
    summarize,
)

RESULTS = Path(__file__).parent / "results"

# Thesis Tables 4.1 / 4.2 (4,000 episodes per cell): return, expansions per step, error reduction (%).
THESIS = {
    ("robot_delivery_3", 0.1): {
        "pomcp": 0.97,
        "aems": (0.98, 55, 3.8),
        "aems_sr": (1.38, 2525, 24.1),
        "aems+": (0.98, 54, 3.8),
        "aems_sr+": (2.33, 2170, 72.6),
    },
    ("robot_delivery_3", 0.5): {
        "pomcp": 0.97,
        "aems": (0.98, 111, 4.4),
        "aems_sr": (2.49, 11150, 42.4),
        "aems+": (0.98, 111, 4.4),
        "aems_sr+": (2.11, 8106, 77.2),
    },
    ("robot_delivery_3", 1.0): {
        "pomcp": 0.97,
        "aems": (0.98, 152, 4.6),
        "aems_sr": (2.50, 20035, 43.7),
        "aems+": (0.98, 151, 5.7),
        "aems_sr+": (2.03, 13279, 79.2),
    },
    ("robot_delivery_5", 0.1): {
        "pomcp": 0.95,
        "aems": (0.96, 29, 3.2),
        "aems_sr": (1.00, 1292, 7.6),
        "aems+": (0.96, 29, 3.2),
        "aems_sr+": (2.17, 1252, 52.2),
    },
    ("robot_delivery_5", 0.5): {
        "pomcp": 0.95,
        "aems": (0.96, 59, 3.7),
        "aems_sr": (1.01, 6668, 8.6),
        "aems+": (0.96, 59, 3.7),
        "aems_sr+": (2.25, 5853, 64.8),
    },
    ("robot_delivery_5", 1.0): {
        "pomcp": 0.95,
        "aems": (0.96, 80, 4.0),
        "aems_sr": (1.45, 13347, 32.3),
        "aems+": (0.96, 80, 4.0),
        "aems_sr+": (2.21, 10581, 67.4),
    },
    ("robot_delivery_7", 0.1): {
        "pomcp": 0.93,
        "aems": (0.93, 17, 2.5),
        "aems_sr": (0.93, 696, 6.2),
        "aems+": (0.94, 17, 2.5),
        "aems_sr+": (1.84, 713, 41.1),
    },
    ("robot_delivery_7", 0.5): {
        "pomcp": 0.93,
        "aems": (0.94, 37, 3.4),
        "aems_sr": (0.94, 4024, 6.9),
        "aems+": (0.94, 37, 3.4),
        "aems_sr+": (2.14, 3729, 53.2),
    },
    ("robot_delivery_7", 1.0): {
        "pomcp": 0.93,
        "aems": (0.94, 51, 3.6),
        "aems_sr": (0.94, 8071, 7.1),
        "aems+": (0.94, 52, 3.6),
        "aems_sr+": (2.16, 7227, 56.5),
    },
    ("tag", 0.1): {
        "pomcp": -17.43,
        "aems": (-6.30, 20, 54.7),
        "aems_sr": (-4.66, 67, 58.8),
        "aems+": (-6.11, 20, 60.8),
        "aems_sr+": (-4.83, 68, 70.6),
    },
    ("tag", 0.5): {
        "pomcp": -17.45,
        "aems": (-5.35, 56, 67.8),
        "aems_sr": (-4.56, 566, 64.2),
        "aems+": (-5.41, 55, 73.7),
        "aems_sr+": (-4.26, 571, 80.8),
    },
    ("tag", 1.0): {
        "pomcp": -17.47,
        "aems": (-5.35, 79, 69.6),
        "aems_sr": (-4.50, 1124, 64.9),
        "aems+": (-5.23, 78, 74.6),
        "aems_sr+": (-4.53, 1144, 82.2),
    },
}
VARIANTS = [
    ("pomcp", "pomcp", False),
    ("aems", "aems", False),
    ("aems_sr", "aems_sr", False),
    ("aems+", "aems", True),
    ("aems_sr+", "aems_sr", True),
]
LABELS = {
    "pomcp": "POMCP",
    "aems": "AEMS",
    "aems_sr": "AEMS-SR",
    "aems+": "AEMS (refined)",
    "aems_sr+": "AEMS-SR (refined)",
}


def _parse_episodes(text: str) -> dict[float, int]:
    pairs = (item.split("=") for item in text.split(","))
    return {float(budget): int(count) for budget, count in pairs}


def _parse_max_steps(text: str) -> dict[str, int]:
    pairs = (item.split("=") for item in text.split(","))
    return {family: int(steps) for family, steps in pairs}


def _cell(row: dict) -> tuple[str, float, str]:
    return row["domain"], float(row["budget"]), row["variant"]


def _run_cells(run: dict) -> set[tuple[str, float, str]]:
    return {
        (d, float(b), v) for d in run["domains"] for b in run["episodes_per_budget"] for v in run["variants"]
    }


def _family(domain: str) -> str:
    return "tag" if domain == "tag" else "robot_delivery"


def _domain(name: str):
    if name == "tag":
        return make_domain("tag")
    return make_domain("robot_delivery", n_corridors=int(name.rsplit("_", 1)[1]))


def _fmt(mean: float, se: float, digits: int = 2) -> str:
    return f"{mean:.{digits}f}" if se != se else f"{mean:.{digits}f}±{se:.{digits}f}"


def _arguments() -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--domains", default="robot_delivery_3,robot_delivery_5,robot_delivery_7,tag")
    parser.add_argument("--budgets", default="0.1,0.5,1.0")
    parser.add_argument(
        "--episodes", default="0.1=3,0.5=1,1.0=1", help="episodes per budget, e.g. 0.1=20,0.5=5"
    )
    parser.add_argument(
        "--max-steps",
        default="robot_delivery=300,tag=40",
        help="steps before an episode is cut, per domain family",
    )
    parser.add_argument(
        "--variants",
        default=",".join(v for v, _, _ in VARIANTS),
        help="which columns to run: pomcp, aems, aems_sr, aems+ (refined), aems_sr+ (refined)",
    )
    parser.add_argument(
        "--keep-refinements",
        action="store_true",
        help="refined variants keep their planner (and refinements) across episodes",
    )
    parser.add_argument(
        "--merge",
        action="store_true",
        help="replace this run's domains' rows in --output, keep the other domains' rows",
    )
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--output", type=Path, default=RESULTS / "aems_sr_tables.json")
    args = parser.parse_args()
    args.budgets = [float(b) for b in args.budgets.split(",")]
    args.episodes = _parse_episodes(args.episodes)
    args.max_steps = _parse_max_steps(args.max_steps)
    args.domains = args.domains.split(",")
    args.variants = args.variants.split(",")
    unknown = set(args.variants) - {v for v, _, _ in VARIANTS}
    if unknown:
        parser.error(f"unknown --variants {sorted(unknown)}: choose from {[v for v, _, _ in VARIANTS]}.")
    missing = {_family(domain) for domain in args.domains} - set(args.max_steps)
    if missing:
        parser.error(f"--max-steps has no entry for {sorted(missing)} (e.g. robot_delivery=300,tag=40).")
    return args


def _evaluations(
    args: argparse.Namespace,
) -> tuple[dict[str, Evaluation], list[tuple[str, int]], dict[str, float]]:
    """One ``Evaluation`` per (domain, budget, variant) cell, its episodes as jobs (longest first), and the
    seconds each domain's bounds took."""
    evaluations: dict[str, Evaluation] = {}
    jobs: list[tuple[str, int]] = []
    bound_seconds: dict[str, float] = {}
    for domain in args.domains:
        pomdp, cost = _domain(domain)
        start = time.perf_counter()
        bounds = make_bounds(pomdp, cost, upper="fib_sr")
        bound_seconds[domain] = time.perf_counter() - start
        for budget in args.budgets:
            for variant, planner, refine in VARIANTS:
                if variant not in args.variants:
                    continue
                key = f"{domain}|{budget}|{variant}"
                evaluations[key] = Evaluation(
                    pomdp,
                    cost,
                    planner,
                    None if planner == "pomcp" else bounds,
                    budget,
                    improve_bounds=refine,
                    seed=args.seed,
                    max_steps=args.max_steps[_family(domain)],
                    keep_refinements=refine and args.keep_refinements,
                )
                jobs += [(key, index) for index in range(args.episodes[budget])]
    # the longest jobs first, so that the workers finish together
    jobs.sort(key=lambda job: -evaluations[job[0]].time_budget)
    return evaluations, jobs, bound_seconds


def _merged(previous: dict, report_json: dict) -> dict:
    """``report_json``'s rows and run with the rows (and what is left of the runs) of ``previous`` that it
    does not replace."""
    rows, run = report_json["rows"], report_json["runs"][-1]
    replaced = {_cell(r) for r in rows}
    kept_rows = [r for r in previous["rows"] if _cell(r) not in replaced]
    kept_runs = []
    for previous_run in previous["runs"]:  # a run's line lists what is left of its cells
        cells = {c for c in map(_cell, kept_rows) if c in _run_cells(previous_run)}
        if cells:
            remaining = [d for d in previous_run["domains"] if any(c[0] == d for c in cells)]
            families = set(map(_family, remaining))
            kept_runs.append(
                {
                    **previous_run,
                    "domains": remaining,
                    "variants": [v for v in previous_run["variants"] if any(c[2] == v for c in cells)],
                    "episodes_per_budget": {
                        b: n
                        for b, n in previous_run["episodes_per_budget"].items()
                        if any(c[1] == float(b) for c in cells)
                    },
                    "max_steps": {f: n for f, n in previous_run["max_steps"].items() if f in families},
                }
            )
    return {"runs": kept_runs + [run], "rows": kept_rows + rows}


def main() -> None:
    args = _arguments()
    torch.set_num_threads(1)
    evaluations, jobs, bound_seconds = _evaluations(args)
    load_before = os.getloadavg()
    started = time.perf_counter()
    done = [0]

    def report(job, stats) -> None:
        done[0] += 1
        print(
            f"[{done[0]}/{len(jobs)}] {job[0]} #{job[1]}: return {stats.discounted_return:.3f}, "
            f"{stats.steps} steps, {stats.expansions:.0f} expansions/step",
            flush=True,
        )

    results = run_episodes(evaluations, jobs, workers=args.workers, on_episode=report)
    wall = time.perf_counter() - started
    rows = []
    for key in evaluations:
        domain, budget, variant = key.split("|")
        stats = [results[key, index] for index in range(args.episodes[float(budget)])]
        rows.append(
            {
                "domain": domain,
                "budget": float(budget),
                "variant": variant,
                **summarize(stats),
                "thesis": THESIS.get((domain, float(budget)), {}).get(variant),
            }
        )
    run = {
        "domains": args.domains,
        "variants": args.variants,
        "keep_refinements": args.keep_refinements,
        "machine": f"{platform.machine()}, {os.cpu_count()} cores shared with other jobs, torch threads 1",
        "python": platform.python_version(),
        "workers": args.workers,
        "episodes_per_budget": args.episodes,
        "max_steps": {family: args.max_steps[family] for family in dict.fromkeys(map(_family, args.domains))},
        "seed": args.seed,
        "wall_seconds": wall,
        "load_average_before": load_before,
        "load_average_after": os.getloadavg(),
        "bound_seconds": bound_seconds,
    }
    report_json = {"runs": [run], "rows": rows}
    if args.merge and args.output.exists():
        previous = json.loads(args.output.read_text())
        if "runs" not in previous:
            raise SystemExit(
                f"{args.output} predates --merge (no 'runs' entry): regenerate it without --merge."
            )
        report_json = _merged(previous, report_json)
    print(write_report(args.output, report_json, _markdown(report_json)))


def _run_line(run: dict) -> str:
    workers = f"{run['workers']} worker process{'es' if run['workers'] != 1 else ''}"
    variants = ", ".join(LABELS[v] for v in run["variants"])
    kept = "; refinements kept across episodes" if run.get("keep_refinements") else ""
    return (
        f"* {', '.join(run['domains'])} — {variants}{kept}: {run['machine']}; {workers}; load average "
        f"{run['load_average_before'][0]:.2f} before, {run['load_average_after'][0]:.2f} after; "
        f"{run['wall_seconds'] / 60:.1f} min wall. Episodes per cell by budget: "
        + ", ".join(f"{b} s: {n}" for b, n in run["episodes_per_budget"].items())
        + " (the thesis: 4,000); episodes cut at "
        + ", ".join(f"{steps} steps ({family})" for family, steps in run["max_steps"].items())
        + f"; seed {run['seed']}."
    )


def _markdown(report: dict) -> list[str]:
    rows = {(r["domain"], r["budget"], r["variant"]): r for r in report["rows"]}
    domains = list(dict.fromkeys(r["domain"] for r in report["rows"]))
    budgets = sorted({r["budget"] for r in report["rows"]})
    lines = [
        "# AEMS-SR tables (thesis Tables 4.1 and 4.2), regenerated",
        "",
        "`python -m bench.aems_sr_tables`, one run per group of domains:",
        "",
        *(_run_line(run) for run in report["runs"]),
        "",
        "Cells: ours, then (thesis).",
        "",
    ]
    for title, variants in (
        ("Table 4.1 — offline bounds (FIB-SR upper), no refinement", ["pomcp", "aems", "aems_sr"]),
        ("Table 4.2 — online bound refinement", ["aems+", "aems_sr+"]),
    ):
        lines += [
            f"## {title}",
            "",
            "| domain | T (s) | "
            + " | ".join(f"return {LABELS[v]}" for v in variants)
            + " | "
            + " | ".join(f"NE {LABELS[v]}" for v in variants if v != "pomcp")
            + " | "
            + " | ".join(f"ER % {LABELS[v]}" for v in variants if v != "pomcp")
            + " | p99 decision (ms) |",
            "|"
            + "---|"
            * (3 + 3 * len([v for v in variants if v != "pomcp"]) + (1 if "pomcp" in variants else 0)),
        ]
        for domain in domains:
            for budget in budgets:
                cells = [rows.get((domain, budget, v)) for v in variants]
                if any(c is None for c in cells):
                    continue
                returns, expansions, reductions = [], [], []
                for variant, row in zip(variants, cells, strict=True):
                    thesis = row["thesis"]
                    paper_return = thesis if isinstance(thesis, float) else (thesis[0] if thesis else None)
                    returns.append(f"{_fmt(row['return_mean'], row['return_se'])} ({paper_return})")
                    if variant != "pomcp":
                        expansions.append(
                            f"{row['expansions_per_step']:.0f} ({thesis[1] if thesis else '–'})"
                        )
                        reductions.append(
                            f"{_fmt(100 * row['error_reduction_mean'], 100 * row['error_reduction_se'], 1)} "
                            f"({thesis[2] if thesis else '–'})"
                        )
                p99 = max(1e3 * c["decision_time_p99"] for c in cells)
                lines.append(
                    f"| {domain} | {budget} | "
                    + " | ".join(returns + expansions + reductions)
                    + f" | {p99:.0f} |"
                )
        lines.append("")
    return lines


if __name__ == "__main__":
    main()
