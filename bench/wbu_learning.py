"""WBU against R-A2C on POPGym / POMinAtar over seeds: final return (mean ± standard error), throughput, belief loss.

    python bench/wbu_learning.py                                   # RepeatPrevious, WBU and R-A2C, seeds 0 1 2,
                                                                   #   the default preset (~17 min a run here)
    python bench/wbu_learning.py --envs repeat_previous position_only_cartpole noisy_position_only_cartpole \\
        --seeds 0 1 2 --name wbu_paper --overrides preset=paper    # the authors' 1M steps
    python bench/wbu_learning.py --seeds 3 4 --envs repeat_previous --name wbu_paper --overrides preset=paper  # more
    python bench/wbu_learning.py --aggregate-only --name wbu_paper --overrides preset=paper  # tables from the records
    python bench/wbu_learning.py --overrides preset=smoke --runs /tmp/wbu_runs --output /tmp/wbu_out  # wiring check

Each (env, algorithm, seed) runs ``trainers/wbu_popgym.py env=<env> algorithm=<algorithm> seed=<seed>
<overrides>`` exactly as a user would, in its own run directory
``<runs>/<name>/<env>/<algorithm>/seed<seed>``. A run whose directory holds ``final_model.pt`` is not
run again; one with a ``checkpoint.pt`` but no final model (cut off: a killed session, a crash)
resumes from it. A run that its ``time_limit_minutes=`` stopped keeps its checkpoint, and a call
whose overrides give a longer limit continues it (the limit counts the run's whole training time,
over resumes; ``bench/trainer_runs.py``), so a 1M-step run can span sessions whose ``runs/`` survives. Seeds can be run
separately (one per session, in the background) and the tables rebuilt at any time from whatever
finished. Runs go one at a time unless ``--workers``.

Run directories are scratch (``runs/`` is not versioned, and a fresh checkout has none), so every
finished run is also kept as a small record, ``<records>/<name>/<env>/<algorithm>/seed<seed>.json``
(its summary, the bench's ``--overrides`` and the curves below; ``--records`` defaults to
``<output>/records``, i.e. ``bench/results/records``, which is versioned): the tables are built from
the records, so seeds finished in different sessions or on different machines add up. A seed with a
record and no run directory is not run again. Records of one experiment made with other overrides
(``time_limit_minutes=`` aside) are refused, and so is a call whose ``<name>.json`` reports seeds
that have no record (a result made before the records existed): it stops before training instead
of dropping them later.

Reported per env and algorithm, over the finished seeds: the final greedy return (the trainer's
last ``eval/return``) and the final training return (mean of the last ``final_episodes`` collected
episodes of the stochastic policy), each as mean ± standard error (sample std / √n); the steps
run; the training throughput (env steps/s, whole run); for WBU the belief loss (``belief/belief_kl``)
at the start and end of training (means over the first and last 10 % of its logged points). Curves
(mean ± s.e. over seeds) go to ``<output>/<name>.png``; numbers to ``<output>/<name>.json`` and
``.md``. The authors' final returns (FACTS.md, read off their plots) are listed beside.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import statistics
from pathlib import Path

from report import write_text_atomic
from trainer_runs import compared_overrides, run_jobs, trainer_command

REPO = Path(__file__).resolve().parents[1]
TRAINER = REPO / "trainers" / "wbu_popgym.py"
RESULTS = Path(__file__).parent / "results"
ENVS = ("repeat_previous", "position_only_cartpole", "noisy_position_only_cartpole", "space_invaders",
        "noisy_space_invaders")
ALGORITHMS = ("wbu", "r_a2c")
# FACTS.md, read off the authors' plot (WBU / R-A2C final mean return; 1M steps, 2M on SpaceInvaders).
AUTHORS = {
    "repeat_previous": {"wbu": 0.85, "r_a2c": -0.35},
    "position_only_cartpole": {"wbu": 0.85, "r_a2c": 0.88},
    "noisy_position_only_cartpole": {"wbu": 0.6, "r_a2c": 0.6},
    "space_invaders": {"wbu": 15.5, "r_a2c": 14.0},
    "noisy_space_invaders": {"wbu": 11.0, "r_a2c": 11.5},
}
BELIEF_CURVE = "belief/belief_kl"
RECORDED_CURVES = ("eval/return", "train/episode_return", BELIEF_CURVE)


def run_dir_for(runs: Path, name: str, env: str, algorithm: str, seed: int) -> Path:
    """Where one seed's run lives."""
    return runs / name / env / algorithm / f"seed{seed}"


def seed_command(env: str, algorithm: str, seed: int, run_dir: Path, overrides: list[str]) -> list[str] | None:
    """The trainer command for one run (``None`` when there is nothing left to run; see :mod:`trainer_runs`)."""
    return trainer_command(TRAINER, run_dir, [f"env={env}", f"algorithm={algorithm}", f"seed={seed}"], overrides)


def mean_se(values: list[float]) -> tuple[float | None, float | None]:
    """Mean and standard error (sample std / √n; ``None`` for fewer than 2 values) of ``values``."""
    values = [v for v in values if v is not None and not math.isnan(v)]
    if not values:
        return None, None
    if len(values) == 1:
        return values[0], None
    return statistics.fmean(values), statistics.stdev(values) / math.sqrt(len(values))


def _curve_mean_se(curves: list[list[tuple[int, float]]], bins: int = 40) -> list[dict[str, float]]:
    """Mean ± s.e. over seeds on a common grid: each seed's points averaged in ``bins`` equal step bins.

    Seeds log at different steps (episodes end at different times), so their curves are binned
    first; a bin's point is its centre, with the seeds that logged in it.
    """
    curves = [curve for curve in curves if curve]
    if not curves:
        return []
    last = max(step for curve in curves for step, _ in curve)
    width = max(1.0, last / bins)
    per_bin: dict[int, list[float]] = {}
    for curve in curves:
        sums: dict[int, list[float]] = {}
        for step, value in curve:
            sums.setdefault(min(int(step / width), bins - 1), []).append(value)
        for index, values in sums.items():
            per_bin.setdefault(index, []).append(statistics.fmean(values))
    out = []
    for index in sorted(per_bin):
        mean, se = mean_se(per_bin[index])
        out.append({"step": round((index + 0.5) * width), "mean": mean, "se": se, "seeds": len(per_bin[index])})
    return out


def _start_end(curve: list[tuple[int, float]]) -> tuple[float, float] | None:
    if len(curve) < 2:
        return None
    k = max(1, len(curve) // 10)
    values = [value for _, value in curve]
    return statistics.fmean(values[:k]), statistics.fmean(values[-k:])


def record_path(records: Path, name: str, env: str, algorithm: str, seed: int) -> Path:
    """Where one finished run's record lives."""
    return records / name / env / algorithm / f"seed{seed}.json"


def record_finished_runs(runs: Path, records: Path, name: str, overrides: list[str]) -> list[Path]:
    """Writes the record of every finished run under ``<runs>/<name>`` that has none (or an older one); returns them.

    A record is ``{"summary": <the run's summary.json>, "overrides": overrides, "curves": {metric: [[step,
    value], ...]}}`` for :data:`RECORDED_CURVES` (empty where the run logged no CSV), written atomically.
    """
    from torchrl_statebelief.experiment import read_scalars

    written = []
    for run_dir in sorted((runs / name).glob("*/*/seed*")) if (runs / name).is_dir() else []:
        seed = run_dir.name[4:]
        if not (seed.isdigit() and (run_dir / "summary.json").is_file() and (run_dir / "final_model.pt").is_file()):
            continue
        summary = json.loads((run_dir / "summary.json").read_text())
        path = record_path(records, name, run_dir.parts[-3], run_dir.parts[-2], int(seed))
        if path.is_file() and json.loads(path.read_text())["summary"] == summary:
            continue  # recorded already, with the overrides it was run with
        scalars = read_scalars(run_dir / "logs") if (run_dir / "logs" / "scalars").is_dir() else {}
        record = {"summary": summary, "overrides": list(overrides),
                  "curves": {metric: [list(point) for point in scalars.get(metric, [])] for metric in RECORDED_CURVES}}
        written.append(write_text_atomic(path, json.dumps(record) + "\n"))
    return written


def with_recorded_runs(records: Path, name: str, envs: list[str], algorithms: list[str], seeds: list[int]) -> tuple:
    """The requested envs, algorithms and seeds plus every one with a record under ``<records>/<name>``.

    The tables describe the experiment ``name``: a later call for one more env or seed adds to them instead
    of replacing them with its own runs only.
    """
    found = [path for path in (records / name).glob("*/*/seed*.json")] if (records / name).is_dir() else []
    found = [path for path in found if path.stem[4:].isdigit()]

    def union(requested: list, extra: set) -> list:
        return list(dict.fromkeys([*requested, *sorted(extra)]))

    return (union(list(envs), {path.parts[-3] for path in found}),
            union(list(algorithms), {path.parts[-2] for path in found}),
            union(list(seeds), {int(path.stem[4:]) for path in found}))


def aggregate(records: Path, name: str, envs: list[str], algorithms: list[str], seeds: list[int],
              overrides: list[str]) -> dict:
    """Collects every recorded run's summary and curves into the result dict (``rows`` and ``curves``).

    Raises:
        SystemExit: a record was made with other ``overrides`` (:func:`compared_overrides`).
    """
    rows, curves = [], {}
    for env in envs:
        for algorithm in algorithms:
            finished = []
            for seed in seeds:
                path = record_path(records, name, env, algorithm, seed)
                if path.is_file():
                    record = json.loads(path.read_text())
                    if compared_overrides(record.get("overrides", [])) != compared_overrides(overrides):
                        raise SystemExit(f"{path} was made with --overrides {' '.join(record.get('overrides', []))}, "
                                         f"not {' '.join(overrides)}: use the record's overrides or another --name.")
                    finished.append((seed, record))
            if not finished:
                continue
            scalars = [{metric: [tuple(point) for point in points] for metric, points in record["curves"].items()}
                       for _, record in finished]
            summaries = [record["summary"] for _, record in finished]
            eval_mean, eval_se = mean_se([s.get("final_return") for s in summaries])
            train_mean, train_se = mean_se([s.get("final_train_return") for s in summaries])
            row = {
                "env": env,
                "algorithm": algorithm,
                "seeds": [seed for seed, _ in finished],
                "frames": [s["frames"] for s in summaries],
                "stopped_early": [s["stopped_early"] for s in summaries],
                "final_eval_return": {"mean": eval_mean, "se": eval_se,
                                      "per_seed": [s.get("final_return") for s in summaries]},
                "final_train_return": {"mean": train_mean, "se": train_se,
                                       "per_seed": [s.get("final_train_return") for s in summaries]},
                "frames_per_s": statistics.fmean(s["frames_per_s"] for s in summaries),
                "elapsed_s": [s["elapsed_s"] for s in summaries],
                "authors_final_return": AUTHORS.get(env, {}).get(algorithm),
            }
            belief = [sc.get(BELIEF_CURVE, []) for sc in scalars]
            ends = [_start_end(curve) for curve in belief if curve]
            ends = [e for e in ends if e is not None]
            if ends:
                row["belief_kl_start"] = statistics.fmean(start for start, _ in ends)
                row["belief_kl_end"] = statistics.fmean(end for _, end in ends)
            rows.append(row)
            curves[f"{env}/{algorithm}"] = {
                "eval/return": _curve_mean_se([sc.get("eval/return", []) for sc in scalars]),
                "train/episode_return": _curve_mean_se([sc.get("train/episode_return", []) for sc in scalars]),
                BELIEF_CURVE: _curve_mean_se([curve for curve in belief if curve]),
            }
    return {"rows": rows, "curves": curves}


def dropped_runs(previous: dict, result: dict) -> list[str]:
    """``env/algorithm/seed`` of every run in a previous result that ``result`` no longer reports."""
    def runs_of(res: dict) -> set[str]:
        return {f"{row['env']}/{row['algorithm']}/{seed}" for row in res.get("rows", []) for seed in row["seeds"]}

    return sorted(runs_of(previous) - runs_of(result))


def _fmt(mean: float | None, se: float | None, digits: int = 3) -> str:
    if mean is None:
        return "—"
    return f"{mean:.{digits}f}" + ("" if se is None else f" ± {se:.{digits}f}")


def markdown(result: dict, command: str, records: Path) -> str:
    """The results table as markdown; ``records`` is the directory the runs' records are kept in."""
    record = record_path(records, result["name"], "<env>", "<algorithm>", "<s>")
    if record.is_relative_to(REPO):
        record = record.relative_to(REPO)
    lines = [
        f"# WBU vs R-A2C: `{result['name']}`",
        "",
        f"Last command: `{command}`. Runs recorded by earlier commands of this experiment are kept (each record,",
        f"`{record}`, holds the overrides it ran with).",
        "",
        "Final returns are mean ± standard error over the seeds listed (sample std / √n). *Eval*: the last",
        "greedy evaluation of the run; *train*: the mean of the last `final_episodes` collected episodes",
        "(stochastic policy). Steps: env steps per seed. Authors: FACTS.md, read off their plots at 1M steps",
        "(2M on SpaceInvaders).",
        "",
        "| env | algorithm | seeds | steps | final return (eval) | final return (train) | authors | env steps/s | belief KL start → end |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for row in result["rows"]:
        steps = sorted(set(row["frames"]))
        belief = (f"{row['belief_kl_start']:.3g} → {row['belief_kl_end']:.3g}" if "belief_kl_start" in row else "—")
        early = " (time limit)" if any(row["stopped_early"]) else ""
        lines.append(
            f"| {row['env']} | {row['algorithm']} | {', '.join(map(str, row['seeds']))} | "
            f"{'/'.join(f'{s:,}' for s in steps)}{early} | "
            f"{_fmt(row['final_eval_return']['mean'], row['final_eval_return']['se'])} | "
            f"{_fmt(row['final_train_return']['mean'], row['final_train_return']['se'])} | "
            f"{'—' if row['authors_final_return'] is None else row['authors_final_return']} | "
            f"{row['frames_per_s']:.0f} | {belief} |"
        )
    machine = result.get("machine", {})
    lines += ["", f"Machine: {machine.get('platform', '?')}, {machine.get('cpus', '?')} CPUs, "
              f"load average at the end {machine.get('load_average', '?')}; one torch thread per run."]
    return "\n".join(lines) + "\n"


def plot(result: dict, path: Path) -> Path | None:
    """Return curves (eval and train) and WBU's belief KL, mean ± s.e. over seeds, one column per env."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    envs = sorted({key.split("/")[0] for key in result["curves"]})
    if not envs:
        return None
    metrics = ["eval/return", "train/episode_return", BELIEF_CURVE]
    fig, axes = plt.subplots(len(metrics), len(envs), figsize=(4.5 * len(envs), 3 * len(metrics)), squeeze=False)
    for col, env in enumerate(envs):
        for row, metric in enumerate(metrics):
            ax = axes[row][col]
            for key, curves in result["curves"].items():
                if not key.startswith(env + "/") or not curves.get(metric):
                    continue
                points = curves[metric]
                steps = [p["step"] for p in points]
                mean = [p["mean"] for p in points]
                se = [p["se"] or 0.0 for p in points]
                ax.plot(steps, mean, label=key.split("/")[1])
                ax.fill_between(steps, [m - s for m, s in zip(mean, se)], [m + s for m, s in zip(mean, se)], alpha=0.25)
            ax.set_title(f"{env}: {metric}", fontsize=9)
            ax.set_xlabel("environment steps", fontsize=8)
            if ax.get_legend_handles_labels()[0]:
                ax.legend(fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--envs", nargs="+", default=["repeat_previous"], choices=ENVS)
    parser.add_argument("--algorithms", nargs="+", default=list(ALGORITHMS), choices=ALGORITHMS)
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    parser.add_argument("--overrides", nargs="*", default=[], help="trainer overrides, e.g. preset=paper")
    parser.add_argument("--name", default=None, help="experiment name (default: wbu_learning[_<preset>])")
    parser.add_argument("--runs", type=Path, default=REPO / "runs", help="parent of the run directories")
    parser.add_argument("--output", type=Path, default=RESULTS, help="where the JSON, markdown and PNG go")
    parser.add_argument("--records", type=Path, default=None,
                        help="where the finished runs' records go (default <output>/records; the tables are built "
                             "from them)")
    parser.add_argument("--workers", type=int, default=1)
    parser.add_argument("--aggregate-only", action="store_true", help="run nothing, rebuild the tables")
    parser.add_argument("--keep-checkpoints", action="store_true")
    args = parser.parse_args(argv)
    preset = next((o.split("=", 1)[1] for o in args.overrides if o.startswith("preset=")), None)
    name = args.name or ("wbu_learning" if preset in (None, "default") else f"wbu_learning_{preset}")

    records = args.records or args.output / "records"
    record_finished_runs(args.runs, records, name, args.overrides)
    previous_path = args.output / f"{name}.json"
    if previous_path.is_file():
        recorded = aggregate(records, name, *with_recorded_runs(records, name, [], [], []), args.overrides)
        dropped = dropped_runs(json.loads(previous_path.read_text()), recorded)
        if dropped:
            raise SystemExit(f"{previous_path} reports runs that have no record under {records / name}: "
                             f"{', '.join(dropped)}. Rebuilding it would drop them; use another --name (or delete "
                             f"the file on purpose).")
    if not args.aggregate_only:
        jobs = []
        for env in args.envs:
            for algorithm in args.algorithms:
                for seed in args.seeds:
                    run_dir = run_dir_for(args.runs, name, env, algorithm, seed)
                    record = record_path(records, name, env, algorithm, seed)
                    command = seed_command(env, algorithm, seed, run_dir, list(args.overrides))
                    if record.is_file() and not run_dir.is_dir():
                        print(f"finished in an earlier session: {record}")
                    elif command is None:
                        print(f"finished already: {run_dir}")
                    else:
                        jobs.append((run_dir, command))
        failed = run_jobs(jobs, workers=args.workers, keep_checkpoints=args.keep_checkpoints)
    else:
        failed = []

    record_finished_runs(args.runs, records, name, args.overrides)
    result = aggregate(records, name, *with_recorded_runs(records, name, args.envs, args.algorithms, args.seeds),
                       args.overrides)
    command = "python bench/wbu_learning.py " + " ".join(
        [f"--envs {' '.join(args.envs)}", f"--seeds {' '.join(map(str, args.seeds))}"]
        + ([f"--algorithms {' '.join(args.algorithms)}"] if list(args.algorithms) != list(ALGORITHMS) else [])
        + ([f"--overrides {' '.join(args.overrides)}"] if args.overrides else [])
    )
    result.update({
        "name": name,
        "command": command,
        "overrides": list(args.overrides),
        "machine": {"platform": platform.platform(), "cpus": os.cpu_count(),
                    "load_average": [round(x, 2) for x in os.getloadavg()]},
    })
    write_text_atomic(args.output / f"{name}.json", json.dumps(result, indent=2) + "\n")
    text = markdown(result, command, records)
    write_text_atomic(args.output / f"{name}.md", text)
    figure = plot(result, args.output / f"{name}.png")
    print(text)
    print(f"wrote {args.output / (name + '.json')}, {args.output / (name + '.md')}" + (f", {figure}" if figure else ""))
    if failed:
        raise SystemExit(f"{len(failed)} run(s) failed (rerun the same command to resume them): "
                         + ", ".join(map(str, failed)))
    return result


if __name__ == "__main__":
    main()
