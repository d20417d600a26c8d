"""Many runs' CSV logs aggregated into the protocol's tables and figures.

    python -m torchrl_statebelief.experiment.aggregate RUN_DIRS... --out DIR [--metric eval/win_rate]
        [--task-key env.map [KEY ...]] [--algorithm-key algorithm] [--seed-key seed] [--bootstrap 2000]

``RUN_DIRS`` are run directories or directories above them (a sweep's directory): every directory holding
a ``run_config.yaml`` below them is a run, named by the config values at ``--task-key`` (several keys:
their values joined by ``/``), ``--algorithm-key`` and ``--seed-key``. A run with a ``summary.json`` is
finished; its final score is the last logged value of ``--metric`` in its CSV logs (the last greedy
evaluation), or, for ``--metric summary:<key>``, that key of its ``summary.json`` (e.g.
``summary:return_mean`` of a planning run). Per task × algorithm the report gives the median, the
interquartile range and the number of finished runs over started ones (a partial sweep shows its ``n``
per cell), the number of tasks on which each algorithm has the best median (ties count for each;
[Thesis Fig. 3.5]), and each algorithm's interquartile mean (IQM) over all its finished runs with a 95 %
stratified-bootstrap interval (runs resampled within each task, [rliable]). Writes ``aggregate.md``,
``aggregate.json`` and ``curves.png`` (per task, each algorithm's mean curve with a 95 % bootstrap band over
its runs) into ``--out``.

Examples:
    >>> import numpy as np
    >>> interquartile_mean(np.array([0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 100.0]))
    3.5
    >>> low, high = stratified_bootstrap_interval({"3m": [0.9, 1.0, 0.8], "8m": [0.2, 0.4]}, reps=500)
    >>> bool(0.2 <= low <= high <= 1.0)
    True
"""

from __future__ import annotations

import argparse
import json
import math
import os
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
from omegaconf import OmegaConf

from torchrl_statebelief.experiment.loggers import CSV_SUBDIR, read_scalars
from torchrl_statebelief.experiment.resume import RUN_CONFIG_FILENAME
from torchrl_statebelief.experiment.run_summary import SUMMARY_FILENAME

__all__ = [
    "RunRecord",
    "aggregate_runs",
    "find_runs",
    "interquartile_mean",
    "load_run",
    "main",
    "stratified_bootstrap_interval",
    "write_report",
]


@dataclass(frozen=True)
class RunRecord:
    """One run of a sweep: who it is, whether it finished, and its curve of the aggregated metric."""

    run_dir: str
    task: str
    algorithm: str
    seed: str
    finished: bool
    curve: tuple[tuple[int, float], ...]

    @property
    def final(self) -> float | None:
        """The last logged value of the metric (``None`` before the first evaluation)."""
        return self.curve[-1][1] if self.curve else None


def find_runs(paths: Iterable[str | os.PathLike[str]]) -> list[Path]:
    """Every run directory (one holding ``run_config.yaml``) at or below ``paths``, sorted.

    Raises:
        FileNotFoundError: a path does not exist, or no run lies below any of them.
    """
    runs: set[Path] = set()
    for path in map(Path, paths):
        if not path.exists():
            raise FileNotFoundError(f"aggregate: {str(path)!r} does not exist.")
        runs.update(config.parent for config in path.rglob(RUN_CONFIG_FILENAME))
    if not runs:
        raise FileNotFoundError(
            f"aggregate: no run directory (one holding {RUN_CONFIG_FILENAME}) below "
            f"{[str(p) for p in paths]}."
        )
    return sorted(runs)


SUMMARY_METRIC = "summary:"
"""Prefix of a ``--metric`` read from each run's ``summary.json`` instead of its CSV logs."""


def load_run(
    run_dir: str | os.PathLike[str],
    *,
    metric: str,
    task_key: str | Sequence[str],
    algorithm_key: str,
    seed_key: str,
) -> RunRecord:
    """Reads a run's identity from its ``run_config.yaml`` and the ``metric`` curve from its CSV logs (or,
    for ``summary:<key>``, the one value of its ``summary.json``).

    A run is finished when it has a ``summary.json`` that does not say ``stopped_early`` (a run cut by its
    ``time_limit_minutes`` writes one too, and goes on when launched again). Of several task keys, those a
    run's config lacks are left out of its task name (``--task-key env.name env.noisy``: only the
    SpaceInvaders configs have ``noisy``).

    Raises:
        KeyError: the run's config has no value at the algorithm or seed key, or at any task key (the message
            names it).
    """
    run_dir = Path(run_dir)
    config = OmegaConf.load(run_dir / RUN_CONFIG_FILENAME)
    task_keys = [task_key] if isinstance(task_key, str) else list(task_key)
    values = {
        key: OmegaConf.select(config, key, default=None) for key in [*task_keys, algorithm_key, seed_key]
    }
    missing = [
        (role, key) for role, key in (("algorithm", algorithm_key), ("seed", seed_key)) if values[key] is None
    ]
    if all(values[key] is None for key in task_keys):
        missing.insert(0, ("task", task_keys[0]))
    if missing:
        role, key = missing[0]
        raise KeyError(
            f"aggregate: {str(run_dir / RUN_CONFIG_FILENAME)!r} has no {key!r} (the --{role}-key); "
            "pass the config key that names it."
        )
    summary_path = run_dir / SUMMARY_FILENAME
    summary = json.loads(summary_path.read_text()) if summary_path.is_file() else None
    if metric.startswith(SUMMARY_METRIC):
        value = (summary or {}).get(metric[len(SUMMARY_METRIC) :])
        curve = () if value is None else ((int(summary.get("frames", 0)), value),)
    else:
        logs = run_dir / CSV_SUBDIR
        curve = tuple(read_scalars(logs).get(metric, ())) if (logs / "scalars").is_dir() else ()
    return RunRecord(
        run_dir=str(run_dir),
        task="/".join(str(values[key]) for key in task_keys if values[key] is not None),
        algorithm=str(values[algorithm_key]),
        seed=str(values[seed_key]),
        finished=summary is not None and not summary.get("stopped_early", False),
        curve=tuple((int(step), float(value)) for step, value in curve),
    )


def interquartile_mean(values: np.ndarray) -> float:
    """The mean of the middle half: the lowest and highest ``int(n / 4)`` values cut (scipy's trim_mean)."""
    ordered = np.sort(np.asarray(values, dtype=float))
    cut = int(0.25 * ordered.size)
    return float(ordered[cut : ordered.size - cut].mean())


def stratified_bootstrap_interval(
    scores_by_task: Mapping[str, Sequence[float]],
    *,
    statistic: Callable[[np.ndarray], float] = interquartile_mean,
    reps: int = 2000,
    confidence: float = 0.95,
    seed: int = 0,
) -> tuple[float, float]:
    """Percentile interval of ``statistic`` over all runs, each resample drawing every task's runs with
    replacement within that task (rliable's stratified bootstrap [rliable]): every task keeps its weight."""
    rng = np.random.default_rng(seed)
    tasks = [np.asarray(scores, dtype=float) for scores in scores_by_task.values() if len(scores)]
    if not tasks:
        raise ValueError("stratified_bootstrap_interval needs at least one score.")
    draws = np.empty(reps)
    for i in range(reps):
        draws[i] = statistic(np.concatenate([task[rng.integers(0, task.size, task.size)] for task in tasks]))
    tail = 100 * (1 - confidence) / 2
    low, high = np.percentile(draws, [tail, 100 - tail])
    return float(low), float(high)


def _cell(records: list[RunRecord]) -> dict[str, Any]:
    finals = [r.final for r in records if r.finished and r.final is not None]
    cell: dict[str, Any] = {"n_finished": len(finals), "n_started": len(records), "finals": finals}
    if finals:
        q1, median, q3 = np.percentile(finals, [25, 50, 75])
        cell.update(median=float(median), q1=float(q1), q3=float(q3))
    return cell


def aggregate_runs(records: Sequence[RunRecord], *, reps: int = 2000, seed: int = 0) -> dict[str, Any]:
    """The report's numbers: per task × algorithm cells, best-median counts, IQM with intervals."""
    tasks = sorted({r.task for r in records})
    algorithms = sorted({r.algorithm for r in records})
    cells = {
        task: {
            algorithm: _cell([r for r in records if r.task == task and r.algorithm == algorithm])
            for algorithm in algorithms
        }
        for task in tasks
    }
    best = dict.fromkeys(algorithms, 0)
    for task in tasks:
        medians = {a: c["median"] for a, c in cells[task].items() if "median" in c}
        if len(medians) == len(algorithms):  # compared only where every algorithm has finished runs
            top = max(medians.values())
            for algorithm, median in medians.items():
                best[algorithm] += int(math.isclose(median, top, rel_tol=0.0, abs_tol=1e-12))
    iqm = {}
    for algorithm in algorithms:
        by_task = {task: cells[task][algorithm]["finals"] for task in tasks}
        pooled = [score for scores in by_task.values() for score in scores]
        if pooled:
            iqm[algorithm] = {"iqm": interquartile_mean(np.array(pooled)), "n_runs": len(pooled)}
            if any(len(scores) > 1 for scores in by_task.values()):  # else every resample is the same
                low, high = stratified_bootstrap_interval(by_task, reps=reps, seed=seed)
                iqm[algorithm].update(low=low, high=high)
    unfinished = [
        {"run_dir": r.run_dir, "last_step": r.curve[-1][0] if r.curve else None}
        for r in records
        if not r.finished
    ]
    without_metric = [r.run_dir for r in records if r.finished and r.final is None]
    return {
        "tasks": tasks,
        "algorithms": algorithms,
        "cells": cells,
        "best_counts": best,
        "iqm": iqm,
        "unfinished": unfinished,
        "finished_without_metric": without_metric,
    }


def _band(records: list[RunRecord], steps: list[int], rng: np.random.Generator, reps: int) -> np.ndarray:
    """Per step: the mean over the runs that reached it of their last value at or before it, and its 95 %
    bootstrap interval."""
    rows = []
    for step in steps:
        values = np.array([v for v in (_value_at(r.curve, step) for r in records) if v is not None])
        if values.size == 0:
            rows.append((np.nan, np.nan, np.nan))
            continue
        means = values[rng.integers(0, values.size, (reps, values.size))].mean(axis=1)
        rows.append((values.mean(), *np.percentile(means, [2.5, 97.5])))
    return np.array(rows)


def _value_at(curve: Sequence[tuple[int, float]], step: int) -> float | None:
    """The run's last value at or before ``step``; ``None`` before its first value or after its last step (a
    run that stopped there does not stand still in the mean)."""
    if not curve or step > curve[-1][0]:
        return None
    before = [value for at, value in curve if at <= step]
    return before[-1] if before else None


def plot_curves(
    records: Sequence[RunRecord], path: Path, *, metric: str, reps: int = 500, seed: int = 0
) -> Path:
    """One panel per task: each algorithm's mean curve over its runs with a 95 % bootstrap band."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rng = np.random.default_rng(seed)
    tasks = sorted({r.task for r in records})
    figure, axes = plt.subplots(1, len(tasks), figsize=(4.5 * len(tasks), 3.5), squeeze=False)
    for axis, task in zip(axes[0], tasks, strict=True):
        for algorithm in sorted({r.algorithm for r in records if r.task == task}):
            runs = [r for r in records if r.task == task and r.algorithm == algorithm and r.curve]
            if not runs:
                continue
            steps = sorted({step for r in runs for step, _ in r.curve})
            band = _band(runs, steps, rng, reps)
            line = axis.plot(steps, band[:, 0], label=f"{algorithm} (n={len(runs)})")[0]
            axis.fill_between(steps, band[:, 1], band[:, 2], color=line.get_color(), alpha=0.2)
        axis.set_title(task)
        axis.set_xlabel("environment steps")
        axis.set_ylabel(metric)
        axis.grid(alpha=0.3)
        axis.legend(fontsize="small")
    figure.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(path, dpi=120)
    plt.close(figure)
    return path


def report_markdown(report: dict[str, Any], metric: str) -> str:
    """The report of :func:`aggregate_runs` as markdown (the ``aggregate.md`` of :func:`write_report`)."""
    algorithms = report["algorithms"]
    lines = [
        "# Aggregate",
        "",
        f"Final `{metric}` (the last evaluation of each finished run): median (q1–q3), n finished / started.",
        "",
        "| task | " + " | ".join(algorithms) + " |",
        "|---|" + "---|" * len(algorithms),
    ]
    for task in report["tasks"]:
        cells = []
        for algorithm in algorithms:
            cell = report["cells"][task][algorithm]
            n = f"n={cell['n_finished']}/{cell['n_started']}"
            cells.append(
                f"{cell['median']:.3f} ({cell['q1']:.3f}–{cell['q3']:.3f}), {n}" if "median" in cell else n
            )
        lines.append(f"| {task} | " + " | ".join(cells) + " |")
    lines += [
        "",
        "Tasks on which each algorithm has the best median (ties count for each; only tasks where every",
        "algorithm has finished runs):",
        "",
    ]
    lines += [f"* {algorithm}: {report['best_counts'][algorithm]}" for algorithm in algorithms]
    lines += [
        "",
        "Interquartile mean over all finished runs, 95 % stratified-bootstrap interval (scores pooled across",
        "tasks as they are: meaningful when they share a scale, e.g. win rates):",
        "",
        "| algorithm | IQM | 95 % interval | runs |",
        "|---|---|---|---|",
    ]
    for algorithm, row in report["iqm"].items():
        interval = f"{row['low']:.3f}–{row['high']:.3f}" if "low" in row else "n/a (one run per task)"
        lines.append(f"| {algorithm} | {row['iqm']:.3f} | {interval} | {row['n_runs']} |")
    if report["finished_without_metric"]:
        lines += ["", f"Finished runs without `{metric}` (check --metric):", ""]
        lines += [f"* `{run}`" for run in report["finished_without_metric"]]
    if report["unfinished"]:
        lines += ["", "Unfinished runs (running, interrupted, failed, or stopped by their time limit):", ""]
        lines += [
            f"* `{run['run_dir']}` (last evaluation at {run['last_step']})" for run in report["unfinished"]
        ]
    return "\n".join(lines) + "\n"


def write_report(
    records: Sequence[RunRecord], out: str | os.PathLike[str], *, metric: str, reps: int = 2000
) -> dict[str, Any]:
    """Writes ``aggregate.md``, ``aggregate.json`` (with every run) and ``curves.png`` into ``out``."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    report = aggregate_runs(records, reps=reps)
    report["metric"] = metric
    report["runs"] = [asdict(r) for r in records]
    (out / "aggregate.json").write_text(json.dumps(report, indent=2) + "\n")
    (out / "aggregate.md").write_text(report_markdown(report, metric))
    plot_curves(records, out / "curves.png", metric=metric)
    return report


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    """The command line (see the module docstring)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run_dirs", nargs="+", help="run directories or directories above them")
    parser.add_argument("--out", required=True, help="where aggregate.md / .json and curves.png go")
    parser.add_argument("--metric", default="eval/win_rate")
    parser.add_argument("--task-key", nargs="+", default=["env.map"], help="config key(s) naming the task")
    parser.add_argument("--algorithm-key", default="algorithm")
    parser.add_argument("--seed-key", default="seed")
    parser.add_argument("--bootstrap", type=int, default=2000, help="bootstrap resamples of the IQM interval")
    args = parser.parse_args(argv)
    keys = {"task_key": args.task_key, "algorithm_key": args.algorithm_key, "seed_key": args.seed_key}
    records = [load_run(run, metric=args.metric, **keys) for run in find_runs(args.run_dirs)]
    if not any(record.curve for record in records):
        raise KeyError(
            f"aggregate: none of the {len(records)} runs logged {args.metric!r}; pass --metric (e.g. "
            "eval/return, or summary:<key> for a value of summary.json)."
        )
    report = write_report(records, args.out, metric=args.metric, reps=args.bootstrap)
    print(report_markdown(report, args.metric))
    return report


if __name__ == "__main__":
    main()
