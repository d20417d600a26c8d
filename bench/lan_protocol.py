"""LAN's protocol [Thesis §3.6.2, Fig. 3.5] as far as this machine runs it: finished runs kept in the
repository and aggregated into the thesis's statistics.

    python trainers/lan_smac_like.py -m +experiment=lan_protocol env.map=5m_vs_6m algorithm=lan,qplex \
        seed=0 hydra.launcher.n_jobs=2                # a slice of the sweep (configs/experiment/)
    python -m bench.lan_protocol --collect runs/lan_smac_like/lan_protocol*   # finished runs' records in
    python -m bench.lan_protocol                      # the report, from the records in the repository

``--collect`` copies what the report needs of every finished run below the given directories (its
``run_config.yaml``, its ``summary.json`` and its evaluation CSVs ``logs/scalars/eval/``; no checkpoint, no
replay) to ``bench/results/lan_protocol/<env>/<run>/``, so that runs made in different sessions, on different
machines, add up; collecting a run again replaces its record. Each record notes the machine that ran it.

The report, ``bench/results/lan_protocol.md`` / ``.json`` / ``.png``, is
:mod:`torchrl_statebelief.experiment.aggregate`'s over those records with the env and the map as the task:
per task × algorithm the median final greedy win rate (the last 32-episode evaluation), its interquartile
range and ``n`` finished runs (a partial sweep shows its ``n`` per cell), best-on-map counts, the IQM with a
stratified-bootstrap interval, the mean curves; plus the machines, the run-hours (each run one CPU thread)
and the thesis's figures beside them.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
from dataclasses import asdict, replace
from pathlib import Path

from torchrl_statebelief.experiment.aggregate import (
    aggregate_runs,
    find_runs,
    load_run,
    plot_curves,
    report_markdown,
)
from torchrl_statebelief.experiment.resume import RUN_CONFIG_FILENAME
from torchrl_statebelief.experiment.run_summary import SUMMARY_FILENAME

RESULTS = Path(__file__).parent / "results"
RECORDS = RESULTS / "lan_protocol"
METRIC = "eval/win_rate"
TASK_KEYS = ("env.name", "env.map")
EVAL_LOGS = Path("logs") / "scalars" / "eval"

# [Thesis Fig. 3.5, §3.6.3]: mean final win rate over the 14 SMAC maps, >= 10 seeds, 2M steps (SC2 4.6.2).
THESIS_MEAN_WIN_RATE = {"lan": 0.77, "qplex": 0.67, "qmix": 0.60, "iql": 0.30}
# [Thesis §3.6.3]: final win rates the text gives for maps of this protocol.
THESIS_MAP_NOTES = {
    "3s5z_vs_3s6z": "LAN ≈ 0.40; QPLEX < 0.10, the only other algorithm with wins",
    "3s_vs_5z": "LAN and QPLEX 1.00; QMIX and VDN ≈ 0.85",
    "2s3z": "LAN on par with QPLEX and QMIX; IQL fails",
}


def machine() -> str:
    """This machine in words (no host name)."""
    return f"{platform.machine()}, {os.cpu_count()} CPUs, Python {platform.python_version()}"


def collect(sweep_dirs: list[Path], records: Path = RECORDS) -> list[Path]:
    """Copies every finished run's config, summary and evaluation logs below ``sweep_dirs`` into ``records``.

    Returns:
        The records written.
    """
    written = []
    for run_dir in find_runs(sweep_dirs):
        summary_path = run_dir / SUMMARY_FILENAME
        if not summary_path.is_file():
            continue
        summary = json.loads(summary_path.read_text())
        if summary.get("stopped_early", False):
            continue
        record = records / str(summary.get("env", "env")) / run_dir.name
        if record.exists():
            shutil.rmtree(record)
        shutil.copytree(run_dir / EVAL_LOGS, record / EVAL_LOGS)
        shutil.copy2(run_dir / RUN_CONFIG_FILENAME, record / RUN_CONFIG_FILENAME)
        summary["run_dir"] = record.relative_to(records).as_posix()  # no local path in the repository
        summary.setdefault("machine", machine())
        (record / SUMMARY_FILENAME).write_text(json.dumps(summary, indent=2) + "\n")
        written.append(record)
    return written


def report(records: Path = RECORDS, out: Path = RESULTS, *, reps: int = 2000) -> dict:
    """Aggregates the records into ``<out>/lan_protocol.{md,json,png}``; returns the report."""
    runs = find_runs([records])
    loaded = [  # named relative to the records: no local path in the results
        replace(
            load_run(
                run, metric=METRIC, task_key=list(TASK_KEYS), algorithm_key="algorithm", seed_key="seed"
            ),
            run_dir=run.relative_to(records).as_posix(),
        )
        for run in runs
    ]
    summaries = [json.loads((run / SUMMARY_FILENAME).read_text()) for run in runs]
    result = aggregate_runs(loaded, reps=reps)
    result.update(
        command="python -m bench.lan_protocol",
        metric=METRIC,
        machines=sorted({summary.get("machine", "unrecorded") for summary in summaries}),
        run_hours=sum(float(summary.get("elapsed_s", 0.0)) for summary in summaries) / 3600,
        frames=sorted({int(summary.get("frames", 0)) for summary in summaries}),
        runs=[asdict(record) for record in loaded],
    )
    out.mkdir(parents=True, exist_ok=True)
    (out / "lan_protocol.json").write_text(json.dumps(result, indent=2) + "\n")
    plot_curves(loaded, out / "lan_protocol.png", metric=METRIC)
    (out / "lan_protocol.md").write_text(_markdown(result))
    return result


def _markdown(result: dict) -> str:
    aggregate = report_markdown(result, METRIC).split("\n", 2)[2]  # without its title
    thesis = ", ".join(f"{name} {value:.2f}" for name, value in THESIS_MEAN_WIN_RATE.items())
    lines = [
        "# LAN's protocol (Fig. 3.5), the part run here",
        "",
        f"Made by `{result['command']}` from the run records.",
        "",
        f"{len(result['runs'])} runs collected (`bench/results/lan_protocol/`), "
        f"{result['run_hours']:.1f} run-hours "
        f"(one CPU thread each), frames per run: {', '.join(map(str, result['frames']))}. Machines: "
        + "; ".join(result["machines"])
        + ". Settings: `configs/experiment/lan_protocol.yaml` (MicroBattle) and `lan_protocol_smax.yaml`.",
        "",
        aggregate.rstrip(),
        "",
        "## The thesis beside it",
        "",
        "Mean final win rate over its 14 SMAC maps (SC2 4.6.2, >= 10 seeds, 2M steps) [Thesis Fig. 3.5]: "
        f"{thesis}.",
        "Per map, where its text gives numbers [Thesis §3.6.3]:",
        "",
        *[f"* {name}: {note}." for name, note in THESIS_MAP_NOTES.items()],
        "",
        "Curves: `lan_protocol.png` (mean greedy win rate per task, 95 % bootstrap band over runs).",
        "",
    ]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument(
        "--collect", nargs="*", type=Path, default=[], help="sweep directories to collect from"
    )
    parser.add_argument("--records", type=Path, default=RECORDS, help="where the run records are kept")
    parser.add_argument("--output", type=Path, default=RESULTS, help="where lan_protocol.{md,json,png} go")
    parser.add_argument("--bootstrap", type=int, default=2000)
    args = parser.parse_args(argv)
    for record in collect(args.collect, args.records) if args.collect else []:
        print(f"collected {record}")
    result = report(args.records, args.output, reps=args.bootstrap)
    print((args.output / "lan_protocol.md").read_text())
    return result


if __name__ == "__main__":
    main()
