"""LAN's learning on MicroBattle: greedy win rate over seeds, and Table 3.3-style parameter counts.

    python -m bench.lan_learning                         # the default run (LAN, 3m) for seeds 0 1 2
    python -m bench.lan_learning --seeds 0 1 2 3 4 --overrides algorithm=qmix
    python -m bench.lan_learning --params-only           # only the parameter table
    python -m bench.lan_learning --name 5m_vs_6m --algorithms lan iql vdn qmix --workers 2 \
        --overrides env.map=5m_vs_6m collector.total_frames=500000 time_limit_minutes=null

Each seed runs ``trainers/lan_smac_like.py`` exactly as a user would (``seed=<s>`` plus
``--overrides``) in its own run directory under ``--runs``; a seed whose run directory already
holds ``final_model.pt`` is not run again, so seeds can be run separately (in the background) and
aggregated afterwards; a seed with a checkpoint but no final model resumes from it, and one that its
``time_limit_minutes=`` stopped continues when the call gives a longer limit (:mod:`bench.trainer_runs`).
Finished seeds are kept in the JSON: a later call (another session, whose ``runs/`` is empty) for other seeds
of an experiment with the same overrides adds its seeds to the ones recorded. With
``--algorithms`` every algorithm runs the same overrides (experiments ``<name>_<algorithm>``) and a
comparison table is written; ``--workers`` runs that many trainings at once (one CPU thread each).
Reported: the final greedy win rate (the run's last 32-episode evaluation)
and its median and quartiles over seeds, the median curve over evaluation steps, the wall time
of each run, and a larger final evaluation (``--final-episodes`` greedy episodes of the saved model).

The parameter table counts LAN's centralized value against the QMIX mixer for every MicroBattle map
(and, as a check of the architecture, for SMAC's own 5m_vs_6m and 27m_vs_30m sizes, where the
thesis reports 56k / 32k and 111k / 283k). Writes ``bench/results/lan_learning.json`` and ``.md``.
"""

from __future__ import annotations

import argparse
import bisect
import json
import statistics
import sys
from pathlib import Path

import torch

from bench.report import write_text_atomic
from bench.trainer_runs import (
    REPO,
    compared_overrides,
    defining_overrides,
    exit_if_failed,
    merged_runs,
    recorded_run_dir,
    run_jobs,
    trainer_command,
)
from torchrl_statebelief.modules.lan import make_greedy_policy
from torchrl_statebelief.recipes import lan as recipe

TRAINER = REPO / "trainers" / "lan_smac_like.py"
RESULTS = Path(__file__).parent / "results"
WIN_TARGET = 0.9

# [Thesis Table 3.3]'s maps with SMAC's map parameters [SMAC code, smac_maps.py]: agents, enemies, races
# (P: Protoss units carry shields), unit-type bits; and the thesis's counts (x1000) of LAN / QPLEX / QMIX.
SMAC_MAPS = {
    "2s3z": (5, 5, "P", "P", 2, (62, 50, 36)),
    "3s5z": (8, 8, "P", "P", 2, (74, 90, 60)),
    "1c3s5z": (9, 9, "P", "P", 3, (83, 113, 73)),
    "5m_vs_6m": (5, 6, "T", "T", 0, (56, 43, 32)),
    "10m_vs_11m": (10, 11, "T", "T", 0, (68, 106, 70)),
    "27m_vs_30m": (27, 30, "T", "T", 0, (111, 709, 283)),
    "3s5z_vs_3s6z": (8, 9, "P", "P", 2, (76, 95, 63)),
    "MMM2": (10, 12, "T", "T", 3, (86, 136, 85)),
    "2s_vs_1sc": (2, 1, "P", "Z", 0, (46, 18, 12)),
    "3s_vs_5z": (3, 5, "P", "P", 0, (54, 31, 22)),
    "6h_vs_8z": (6, 8, "Z", "P", 0, (61, 59, 42)),
    "bane_vs_bane": (24, 24, "Z", "Z", 2, (125, 555, 241)),
    "2c_vs_64zg": (2, 64, "P", "Z", 0, (119, 116, 72)),
    "corridor": (6, 24, "P", "Z", 0, (79, 109, 69)),
}


def smac_sizes(name: str) -> dict[str, int]:
    """SMAC's observation, state and action sizes of a map with its default options (all health observed,
    last actions in the state, not in the observation) [SMAC code, starcraft2.py: get_obs_size,
    get_state_size]; ``unit`` is one ally's block of the state (QPLEX's ``unit_dim``)."""
    agents, enemies, ally_race, enemy_race, type_bits, _ = SMAC_MAPS[name]
    ally_shield, enemy_shield = int(ally_race == "P"), int(enemy_race == "P")
    actions = 6 + enemies  # no-op, stop, 4 moves, one attack (or heal) per enemy slot
    enemy_obs = 4 + type_bits + 1 + enemy_shield  # available, distance, dx, dy, types, health, shield
    ally_obs = 4 + type_bits + 1 + ally_shield  # visible, distance, dx, dy, types, health, shield
    own_obs = type_bits + 1 + ally_shield
    unit = 4 + ally_shield + type_bits  # health, cooldown, x, y, shield, types
    state = agents * unit + enemies * (3 + enemy_shield + type_bits)
    return {
        "agents": agents,
        "actions": actions,
        "obs": 4 + enemies * enemy_obs + (agents - 1) * ally_obs + own_obs,
        "state": state,
        "state_last_action": state + agents * actions,
        "unit": unit,
    }


def _quartiles(values: list[float]) -> tuple[float, float, float]:
    if len(values) == 1:
        return values[0], values[0], values[0]
    q1, median, q3 = statistics.quantiles(values, n=4, method="inclusive")
    return q1, median, q3


def seed_command(seed: int, run_dir: Path, overrides: list[str]) -> list[str] | None:
    """The trainer command for one seed (``None``: nothing left to run; see :mod:`bench.trainer_runs`)."""
    return trainer_command(TRAINER, run_dir, [f"seed={seed}"], overrides)


def load_greedy_policy(run_dir: Path, *, num_envs: int, seed_offset: int = 123_456):
    """A finished run's saved model as a greedy policy, on fresh envs seeded apart from training.

    Returns ``(env, policy, cfg)``, built by :mod:`torchrl_statebelief.recipes.lan` from the run's config.
    """
    from omegaconf import OmegaConf

    cfg = OmegaConf.load(run_dir / "logs" / "config.yaml")
    base = recipe.make_base_env(cfg, num_envs=num_envs, seed=int(cfg.seed) + seed_offset)
    info = recipe.env_info(base)
    agent = recipe.make_agent_network(cfg, info)
    loss = recipe.make_loss(cfg, agent, info)
    loss.load_state_dict(torch.load(run_dir / "final_model.pt"))
    env = recipe.transformed(base, agent)
    policy, _ = make_greedy_policy(
        agent, env.full_action_spec, n_actions=info.n_actions, value_key=recipe.agent_value_key(cfg)
    )
    return env, policy, cfg


def _final_evaluation(run_dir: Path, episodes: int) -> dict[str, float]:
    """Greedy evaluation of a finished run's saved model on ``episodes`` fresh battles."""
    from torchrl_statebelief.experiment.evaluation import evaluate_greedy

    env, policy, _ = load_greedy_policy(run_dir, num_envs=min(episodes, 64))
    return evaluate_greedy(env, policy, num_episodes=episodes)


def _parameter_rows() -> list[dict]:
    from torchrl_statebelief.envs.microbattle import MicroBattleEnv, available_maps
    from torchrl_statebelief.modules.lan import CentralizedValue, count_parameters
    from torchrl_statebelief.objectives.value_decomposition import make_mixer

    def counts(agents, obs, actions, state, state_last_action, unit) -> dict[str, int]:
        """The centralized components as the trainer builds them (``make_mixer``)."""
        qplex = make_mixer("qplex", agents, state_last_action, n_actions=actions, agent_features=unit)
        return {
            "lan_value": count_parameters(CentralizedValue(64, obs, actions, agents, state)),
            "qplex": count_parameters(qplex),
            "qmix_pymarl": count_parameters(make_mixer("qmix", agents, state_last_action, hypernet_embed=64)),
            "qmix_torchrl": count_parameters(make_mixer("qmix", agents, state_last_action)),
        }

    rows = []
    for name in SMAC_MAPS:
        size = smac_sizes(name)
        sizes = {key: size[key] for key in ("agents", "obs", "actions", "state", "state_last_action")}
        rows.append(
            {
                "map": f"SMAC {name}",
                **sizes,
                "state_with_last_action": size["state_last_action"],
                **counts(**sizes, unit=size["unit"]),
                "thesis_k": dict(zip(("lan", "qplex", "qmix"), SMAC_MAPS[name][-1], strict=True)),
            }
        )
    for name in available_maps():
        bare = MicroBattleEnv(name, num_envs=1, seed=0, state_last_action=False)
        full = MicroBattleEnv(name, num_envs=1, seed=0, state_last_action=True)
        n, o, a = bare.n_agents, bare.obs_dim, bare.n_actions
        rows.append(
            {
                "map": name,
                "agents": n,
                "obs": o,
                "state": bare.state_dim,
                "state_with_last_action": full.state_dim,
                "actions": a,
                **counts(n, o, a, bare.state_dim, full.state_dim, full.agent_state_index),
            }
        )
    return rows


def _seed_row(seed: int, run_dir: Path, final_episodes: int) -> dict:
    """One finished seed: its curves, final evaluations and training time (in the JSON for later merges)."""
    from torchrl_statebelief.experiment import read_scalars

    curves = read_scalars(run_dir / "logs")
    config = (run_dir / "logs" / "config.yaml").read_text()
    final = _final_evaluation(run_dir, final_episodes)
    return {
        "seed": seed,
        "run_dir": recorded_run_dir(run_dir),
        "train_elapsed_s": curves["time/elapsed_s"][-1][1],
        "frames": curves["eval/win_rate"][-1][0],
        "final_win_rate_32": curves["eval/win_rate"][-1][1],
        "best_win_rate_32": max(value for _, value in curves["eval/win_rate"]),
        f"final_win_rate_{final_episodes}": final.get("win_rate"),
        "final_return": final["return"],
        "curve": curves["eval/win_rate"],
        "return_curve": curves["eval/return"],
        "config_excerpt": [line for line in config.splitlines() if "total_frames" in line],
    }


def merged_seeds(previous: dict | None, overrides: list[str], rows: list[dict]) -> list[dict]:
    """``rows`` plus the seeds an earlier call recorded for the same experiment, by seed.

    Run directories do not outlive a session, so seeds finished earlier survive only in the JSON; a seed
    run again replaces its old row.

    Raises:
        ValueError: the earlier seeds were made with other overrides (in any order, ``time_limit_minutes=``
            aside), or their large final evaluation used another number of episodes than ``rows``.
    """
    if not previous:
        return sorted(rows, key=lambda row: row["seed"])
    keys_now = {key for row in rows for key in row if key.startswith("final_win_rate_")}
    keys_then = {key for row in previous["seeds"] for key in row if key.startswith("final_win_rate_")}
    if rows and keys_now != keys_then:
        raise ValueError(
            f"the experiment's recorded seeds report {sorted(keys_then)}, these runs {sorted(keys_now)}: use "
            "the same --final-episodes."
        )
    return merged_runs(
        previous["seeds"],
        previous.get("overrides", []),
        rows,
        overrides,
        key=("seed",),
        fix="pass --name to record these runs as another experiment.",
    )


def merged_comparison(previous: dict | None, name: str, algorithms: list[str], overrides: list[str]) -> dict:
    """The comparison ``name`` of ``algorithms`` under ``overrides``, keeping the algorithms an earlier call
    compared with the same overrides (in any order): a call for two of them (one more seed) keeps the
    others."""
    known = (
        previous["experiments"]
        if previous and compared_overrides(previous["overrides"]) == compared_overrides(overrides)
        else {}
    )
    return {
        "overrides": list(overrides),
        "experiments": {**known, **{algorithm: f"{name}_{algorithm}" for algorithm in algorithms}},
    }


def _summarise(name: str, overrides: list[str], seeds: list[dict], final_episodes: int) -> dict:
    finals = [row["final_win_rate_32"] for row in seeds]
    larger = [row[f"final_win_rate_{final_episodes}"] for row in seeds]
    steps = sorted({step for row in seeds for step, _ in row["curve"]})
    median_curve = []
    for step in steps:
        values = [value for row in seeds for s, value in row["curve"] if s == step]
        if len(values) == len(seeds):
            median_curve.append((step, *_quartiles(values)))
    experiment = {
        "overrides": overrides,
        "seeds": seeds,
        "final_win_rate_32": dict(zip(("q1", "median", "q3"), _quartiles(finals), strict=True)),
        f"final_win_rate_{final_episodes}": dict(
            zip(("q1", "median", "q3"), _quartiles(larger), strict=True)
        ),
        "median_curve": median_curve,
        "max_train_elapsed_s": max(row["train_elapsed_s"] for row in seeds),
    }
    if name == "default":
        experiment.update(target=WIN_TARGET, target_met=_quartiles(finals)[1] >= WIN_TARGET)
    return experiment


def _read_result(path: Path, command: str) -> dict:
    """The results file's entries (every experiment's), with ``command`` as the last command."""
    return {**(json.loads(path.read_text()) if path.is_file() else {}), "command": command}


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument(
        "--overrides", nargs="*", default=[], help="trainer overrides, e.g. algorithm=qmix env.map=8m"
    )
    parser.add_argument(
        "--algorithms",
        nargs="*",
        default=None,
        help="run each of these algorithms with the same overrides and compare them",
    )
    parser.add_argument("--workers", type=int, default=1, help="trainings run at once")
    parser.add_argument("--keep-checkpoints", action="store_true", help="keep finished runs' checkpoint.pt")
    parser.add_argument("--runs", type=Path, default=REPO / "runs" / "bench_lan_learning")
    parser.add_argument("--name", default=None, help="label of this experiment (default: from the overrides)")
    parser.add_argument("--final-episodes", type=int, default=128)
    parser.add_argument("--params-only", action="store_true")
    parser.add_argument("--output", type=Path, default=RESULTS / "lan_learning.json")
    args = parser.parse_args()

    call = "python -m bench.lan_learning " + " ".join(sys.argv[1:])
    result = _read_result(args.output, call)
    if not args.params_only:
        torch.set_num_threads(1)
        name = args.name or ("default" if not args.overrides else "_".join(args.overrides).replace("=", "-"))
        experiments = {name: list(args.overrides)}
        if args.algorithms:
            experiments = {
                f"{name}_{algorithm}": [*args.overrides, f"algorithm={algorithm}"]
                for algorithm in args.algorithms
            }
        run_dirs = {
            label: {seed: args.runs / label / f"seed{seed}" for seed in args.seeds} for label in experiments
        }
        recorded = {
            label: {row["seed"] for row in result.get("experiments", {}).get(label, {}).get("seeds", [])}
            for label in experiments
        }
        for label in experiments:  # seeds finished in an earlier session: recorded, their run directory gone
            run_dirs[label] = {
                seed: run_dir
                for seed, run_dir in run_dirs[label].items()
                if run_dir.is_dir() or seed not in recorded[label]
            }
        jobs = []  # seed-major: a cut-off grid still has every algorithm on its first seeds
        for seed in args.seeds:
            for label, overrides in experiments.items():
                if seed not in run_dirs[label]:
                    print(f"recorded in an earlier session: {label} seed {seed}")
                    continue
                command = seed_command(seed, run_dirs[label][seed], overrides)
                if command is not None:
                    jobs.append((run_dirs[label][seed], command))
        exit_if_failed(run_jobs(jobs, workers=args.workers, keep_checkpoints=args.keep_checkpoints))
        rows = {
            label: [_seed_row(seed, run_dir, args.final_episodes) for seed, run_dir in dirs.items()]
            for label, dirs in run_dirs.items()
        }
        result = _read_result(
            args.output, call
        )  # read again: a call running beside this one may have written it
        for label, overrides in experiments.items():
            seeds = merged_seeds(result.get("experiments", {}).get(label), overrides, rows[label])
            result.setdefault("experiments", {})[label] = _summarise(
                label, overrides, seeds, args.final_episodes
            )
        if args.algorithms:
            comparisons = result.setdefault("comparisons", {})
            comparisons[name] = merged_comparison(
                comparisons.get(name), name, args.algorithms, args.overrides
            )
    result["parameters"] = _parameter_rows()
    write_text_atomic(args.output, json.dumps(result, indent=2) + "\n")
    markdown = _markdown(result, args.final_episodes)
    write_text_atomic(args.output.with_suffix(".md"), markdown)
    print(markdown)


def _last_at(curve: list[list[float]], step: int) -> float:
    """The value of ``curve`` (``[[frames, value], ...]``, frames ascending) at its last point at or before
    ``step``.

    Raises:
        ValueError: ``step`` comes before the curve's first point.
    """
    index = bisect.bisect_right([point[0] for point in curve], step)
    if index == 0:
        raise ValueError(
            f"no evaluation at or before frame {step} (the curve starts at frame {curve[0][0]})."
        )
    return curve[index - 1][1]


def _median_curves(seeds: list[dict], steps: list[int]) -> dict[int, tuple[float, float]]:
    """``{step: (median win rate, median return)}`` over seeds, each seed's at its last evaluation at or
    before the step (evaluations of resumed runs fall on frames a batch apart)."""
    return {
        step: (
            statistics.median(_last_at(row["curve"], step) for row in seeds),
            statistics.median(_last_at(row["return_curve"], step) for row in seeds),
        )
        for step in steps
    }


def _thinned(items: list, rows: int) -> list:
    """About ``rows`` evenly spaced items of ``items``, always with its last one (the tables' curve rows)."""
    stride = max(1, len(items) // rows)
    return items[::stride] + ([items[-1]] if (len(items) - 1) % stride else [])


def _comparison_steps(seeds: list[dict]) -> list[int]:
    """About ten evaluation frames up to the shortest run's last one, and that last one."""
    end = min(row["curve"][-1][0] for row in seeds)
    return _thinned(sorted({point[0] for row in seeds for point in row["curve"] if point[0] <= end}), 10)


def _train_minutes_range(seeds: list[dict]) -> str:
    """``"12.4–35.5"``: the fastest and slowest seed's training time in minutes (one number for one seed)."""
    fastest, slowest = (
        f"{extreme(row['train_elapsed_s'] for row in seeds) / 60:.1f}" for extreme in (min, max)
    )
    return fastest if fastest == slowest else f"{fastest}–{slowest}"


def _comparison_lines(name: str, comparison: dict, experiments: dict, final_episodes: int) -> list[str]:
    """The section of one comparison: final win rates per algorithm, then their median curves."""
    defining = " ".join(defining_overrides(comparison["overrides"])) or "none"
    lines = [
        f"## Comparison `{name}` (overrides: `{defining}`)",
        "",
        "Same trainer, hyper-parameters and budget for every algorithm; final greedy win rate over seeds "
        f"(last 32-episode evaluation, and {final_episodes} episodes of the saved model).",
        "",
        f"| algorithm | seeds | frames | final win, median (q1–q3) | final win {final_episodes} ep., median "
        f"(q1–q3) | best win (median) | final return {final_episodes} ep., median (q1–q3) | train time, "
        "fastest–slowest seed (min) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for algorithm, label in comparison["experiments"].items():
        experiment = experiments[label]
        q, large = experiment["final_win_rate_32"], experiment[f"final_win_rate_{final_episodes}"]
        best = statistics.median(row["best_win_rate_32"] for row in experiment["seeds"])
        frames = min(row["frames"] for row in experiment["seeds"])
        r1, r2, r3 = _quartiles([row["final_return"] for row in experiment["seeds"]])
        lines.append(
            f"| {algorithm} | {len(experiment['seeds'])} | {frames} | {q['median']:.3f} "
            f"({q['q1']:.3f}–{q['q3']:.3f}) | {large['median']:.3f} ({large['q1']:.3f}–{large['q3']:.3f}) | "
            f"{best:.3f} | {r2:.2f} ({r1:.2f}–{r3:.2f}) | {_train_minutes_range(experiment['seeds'])} |"
        )
    lines += [
        "",
        "Median over seeds of the 32-episode greedy evaluations during training (win rate / return):",
        "",
        "| frames | " + " | ".join(comparison["experiments"]) + " |",
        "|---|" + "---|" * len(comparison["experiments"]),
    ]
    seeds = [row for label in comparison["experiments"].values() for row in experiments[label]["seeds"]]
    steps = _comparison_steps(seeds)
    medians = {
        algorithm: _median_curves(experiments[label]["seeds"], steps)
        for algorithm, label in comparison["experiments"].items()
    }
    for step in steps:
        cells = [f"{medians[a][step][0]:.2f} / {medians[a][step][1]:.1f}" for a in comparison["experiments"]]
        lines.append(f"| {step} | " + " | ".join(cells) + " |")
    return [*lines, ""]


def _experiment_lines(name: str, experiment: dict, final_episodes: int) -> list[str]:
    """The section of one experiment: its seeds' final win rates and its median curve."""
    q = experiment["final_win_rate_32"]
    target = (
        f"; target ≥ {experiment['target']}: {'met' if experiment['target_met'] else 'NOT met'}"
        if "target" in experiment
        else ""
    )
    lines = [
        f"## `{name}` (trainer overrides: `{' '.join(experiment['overrides']) or 'none'}`)",
        "",
        f"Final greedy win rate (last 32-episode evaluation) over {len(experiment['seeds'])} seeds: median "
        f"**{q['median']:.3f}** (q1 {q['q1']:.3f}, q3 {q['q3']:.3f}){target}. Longest run: "
        f"{experiment['max_train_elapsed_s'] / 60:.1f} min.",
        "",
        f"| seed | frames | final win (32 ep.) | best win (32 ep.) | final win ({final_episodes} ep., saved "
        "model) | train time (min) |",
        "|---|---|---|---|---|---|",
    ]
    for row in experiment["seeds"]:
        lines.append(
            f"| {row['seed']} | {row['frames']} | {row['final_win_rate_32']:.3f} | "
            f"{row['best_win_rate_32']:.3f} | {row[f'final_win_rate_{final_episodes}']:.3f} | "
            f"{row['train_elapsed_s'] / 60:.1f} |"
        )
    lines += ["", "Median (q1–q3) greedy win rate during training:", "", "| frames | median | q1 | q3 |"]
    lines.append("|---|---|---|---|")
    for step, q1, median, q3 in _thinned(experiment["median_curve"], 12):
        lines.append(f"| {step} | {median:.3f} | {q1:.3f} | {q3:.3f} |")
    return [*lines, ""]


def _parameter_lines(parameters: list[dict]) -> list[str]:
    """[Thesis Table 3.3]: parameter counts of LAN's centralized value and the QPLEX and QMIX mixers."""
    lines = [
        "## Parameters of the centralized component (Table 3.3)",
        "",
        "Counted from the modules: LAN's `CentralizedValue` (state without last actions, as the thesis's "
        "counts imply), the `QPLEXMixer` of `algorithm=qplex` (the authors' SMAC settings) and the QMIX "
        "mixer (state with last actions; `HypernetQMixer`, PyMARL's 2-layer hyper-networks as in the thesis "
        "and the protocol experiments, and TorchRL's 1-layer `QMixer`, the trainer's default). The SMAC "
        "rows use SMAC's sizes of the map (`smac_sizes`); the thesis's counts are in thousands (its growth "
        "factors divide the rounded counts).",
        "",
        "| map | agents | obs | state (with last actions) | actions | LAN value | QPLEX | QMIX (PyMARL) | "
        "QMIX (TorchRL QMixer) | thesis LAN / QPLEX / QMIX |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for row in parameters:
        thesis = " / ".join(f"{k}k" for k in row["thesis_k"].values()) if "thesis_k" in row else ""
        lines.append(
            f"| {row['map']} | {row['agents']} | {row['obs']} | {row['state']} "
            f"({row['state_with_last_action']}) | {row['actions']} | {row['lan_value'] / 1000:.1f}k | "
            f"{row['qplex'] / 1000:.1f}k | {row['qmix_pymarl'] / 1000:.1f}k | "
            f"{row['qmix_torchrl'] / 1000:.1f}k | {thesis} |"
        )
    by_map = {row["map"]: row for row in parameters}
    if not {"SMAC 5m_vs_6m", "SMAC 27m_vs_30m"} <= by_map.keys():
        return [*lines, ""]
    small, large = by_map["SMAC 5m_vs_6m"], by_map["SMAC 27m_vs_30m"]
    growth = {key: large[key] / small[key] for key in ("lan_value", "qplex", "qmix_pymarl", "qmix_torchrl")}
    lines += [
        "",
        f"From SMAC 5m_vs_6m to 27m_vs_30m ({large['agents'] / small['agents']:.1f}x the agents) LAN's "
        f"value grows {growth['lan_value']:.1f}x, QPLEX's mixer {growth['qplex']:.1f}x, QMIX's "
        f"{growth['qmix_pymarl']:.1f}x (TorchRL's 1-layer QMixer {growth['qmix_torchrl']:.1f}x); the thesis: "
        "2, 16.5 and 8.8 [Thesis §3.6.3].",
    ]
    return [*lines, ""]


def _markdown(result: dict, final_episodes: int) -> str:
    lines = ["# LAN learning on MicroBattle", "", f"Last command: `{result['command']}`", ""]
    for name, comparison in result.get("comparisons", {}).items():
        lines += _comparison_lines(name, comparison, result["experiments"], final_episodes)
    for name, experiment in result.get("experiments", {}).items():
        lines += _experiment_lines(name, experiment, final_episodes)
    return "\n".join([*lines, *_parameter_lines(result["parameters"])])


if __name__ == "__main__":
    main()
