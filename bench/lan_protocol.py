"""LAN's protocol [Thesis §3.6.2–3.6.7] as far as this machine runs it: finished runs kept in the
repository and aggregated into the thesis's statistics.

    python trainers/lan_smac_like.py -m +experiment=lan_protocol env.map=5m_vs_6m algorithm=lan,qplex \
        seed=0 hydra.launcher.n_jobs=2                # a slice of a sweep (configs/experiment/)
    python -m bench.lan_protocol --collect runs/lan_smac_like/lan_*   # finished runs' records in
    python -m bench.lan_protocol                      # the report, from the records in the repository

The sweeps: ``lan_protocol`` and ``lan_protocol_smax`` (Fig. 3.5's comparison on 4 SMAC-like maps, MicroBattle
and SMAX), ``lan_spread`` (Fig. 3.8: partially observable Spread with 3, 6 and 9 agents) and ``lan_checkers``
(§3.6.4's credit-assignment probe). ``--collect`` copies what the report needs of every finished run below the
given directories (its ``run_config.yaml``, its ``summary.json`` and its evaluation CSVs
``logs/scalars/eval/``; no checkpoint, no replay) to ``bench/results/lan_protocol/<env>/<run>/``, so that runs
made in different sessions, on different machines, add up; collecting a run again replaces its record. Each
record notes the machine that ran it.

The report, ``bench/results/lan_protocol.md`` / ``.json`` and a curve PNG per protocol, is
:mod:`torchrl_statebelief.experiment.aggregate`'s over those records, the env, the map and the number of
agents naming the task: per task × algorithm the median final greedy score (the last evaluation: the win
rate on the battle maps, the return on Spread and Checkers), its interquartile range and ``n`` finished runs
(a partial sweep shows its ``n`` per cell), best-on-task counts, the IQM with a stratified-bootstrap
interval, the mean curves; plus the machines, the run-hours (each run one CPU thread) and the thesis's
figures beside them.
"""

from __future__ import annotations

import argparse
import json
import shutil
from dataclasses import asdict, dataclass, replace
from pathlib import Path

from bench.report import machine_description, write_report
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
TASK_KEYS = ["env.name", "env.map", "env.n_agents"]  # the keys a config lacks are left out of its task
EVAL_LOGS = Path("logs") / "scalars" / "eval"


@dataclass(frozen=True)
class Protocol:
    """One experiment family of the chapter: its envs, its metric and the thesis's figure."""

    title: str
    envs: tuple[str, ...]
    metric: str
    settings: str
    curves: str
    thesis: tuple[str, ...]


PROTOCOLS = {
    "smac_like": Protocol(
        "SMAC-like maps (Fig. 3.5)",
        ("microbattle", "smax"),
        "eval/win_rate",
        "`configs/experiment/lan_protocol.yaml` (MicroBattle) and `lan_protocol_smax.yaml` (SMAX)",
        "lan_protocol.png",
        (
            "Mean final win rate over its 14 SMAC maps (SC2 4.6.2, >= 10 seeds, 2M steps) [Thesis Fig. 3.5]: "
            "LAN 0.77, QPLEX 0.67, QMIX 0.60, IQL 0.30.",
            "3s5z_vs_3s6z: LAN ≈ 0.40; QPLEX < 0.10, the only other algorithm with wins [Thesis §3.6.3].",
            "3s_vs_5z: LAN and QPLEX 1.00; QMIX and VDN ≈ 0.85 [Thesis §3.6.3].",
            "2s3z: LAN on par with QPLEX and QMIX; IQL fails [Thesis §3.6.3].",
        ),
    ),
    "spread": Protocol(
        "Partially observable Spread with 3, 6, 9 agents (Fig. 3.8)",
        ("spread",),
        "eval/return",
        "`configs/experiment/lan_spread.yaml`",
        "lan_protocol.spread.png",
        (
            "Median return curves, 10 seeds, 2M steps [Thesis §3.6.7, Fig. 3.8]: with 3 agents LAN learns "
            "fastest and ends above QPLEX and QMIX, VDN poor, IQL fails; with 6 and 9 LAN converges fastest "
            "with comparable or better final returns (figure only, no table).",
        ),
    ),
    "checkers": Protocol(
        "Checkers, the credit-assignment probe (§3.6.4)",
        ("checkers",),
        "eval/return",
        "`configs/experiment/lan_checkers.yaml`",
        "lan_protocol.checkers.png",
        ("LAN learns the division of labour VDN learns, and QMIX fails to [Thesis §3.6.4, Fig. 3.6].",),
    ),
}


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
        summary.setdefault("machine", machine_description())
        (record / SUMMARY_FILENAME).write_text(json.dumps(summary, indent=2) + "\n")
        written.append(record)
    return written


def report(records: Path = RECORDS, out: Path = RESULTS, *, reps: int = 2000) -> dict:
    """Aggregates the records into ``<out>/lan_protocol.{md,json}`` and a curve PNG per protocol."""
    runs = find_runs([records])
    summaries = {run: json.loads((run / SUMMARY_FILENAME).read_text()) for run in runs}
    result = {
        "command": "python -m bench.lan_protocol",
        "machines": sorted({summary.get("machine", "unrecorded") for summary in summaries.values()}),
        "run_hours": sum(float(summary.get("elapsed_s", 0.0)) for summary in summaries.values()) / 3600,
        "runs_collected": len(runs),
        "protocols": {},
    }
    out.mkdir(parents=True, exist_ok=True)
    for name, protocol in PROTOCOLS.items():
        members = [run for run in runs if summaries[run].get("env") in protocol.envs]
        if not members:
            continue
        loaded = [  # named relative to the records: no local path in the results
            replace(
                load_run(
                    run,
                    metric=protocol.metric,
                    task_key=TASK_KEYS,
                    algorithm_key="algorithm",
                    seed_key="seed",
                ),
                run_dir=run.relative_to(records).as_posix(),
            )
            for run in members
        ]
        aggregated = aggregate_runs(loaded, reps=reps)
        aggregated.update(
            metric=protocol.metric,
            frames=sorted({int(summaries[run].get("frames", 0)) for run in members}),
            runs=[asdict(record) for record in loaded],
        )
        result["protocols"][name] = aggregated
        plot_curves(loaded, out / protocol.curves, metric=protocol.metric)
    write_report(out / "lan_protocol.json", result, _markdown(result))
    return result


def _markdown(result: dict) -> list[str]:
    lines = [
        "# LAN's protocol, the part run here",
        "",
        f"Made by `{result['command']}` from the run records of `bench/results/lan_protocol/`: "
        f"{result['runs_collected']} runs, {result['run_hours']:.1f} run-hours (one CPU thread each). "
        "Machines: " + "; ".join(result["machines"]) + ".",
        "",
    ]
    for name, aggregated in result["protocols"].items():
        protocol = PROTOCOLS[name]
        table = report_markdown(aggregated, protocol.metric).split("\n", 2)[2]  # without its title
        lines += [
            f"## {protocol.title}",
            "",
            f"Settings: {protocol.settings}; frames per run: {', '.join(map(str, aggregated['frames']))}. "
            f"Curves: `{protocol.curves}` (mean per task, 95 % bootstrap band over runs).",
            "",
            table.rstrip(),
            "",
            "The thesis beside it:",
            "",
            *[f"* {line}" for line in protocol.thesis],
            "",
        ]
    return lines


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
