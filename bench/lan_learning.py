"""LAN's learning on MicroBattle: greedy win rate over seeds, and Table 3.3-style parameter counts.

    python bench/lan_learning.py                         # the default run (LAN, 3m) for seeds 0 1 2
    python bench/lan_learning.py --seeds 0 1 2 3 4 --overrides algorithm=qmix
    python bench/lan_learning.py --params-only           # only the parameter table

Each seed runs ``trainers/lan_smac_like.py`` exactly as a user would (``seed=<s>`` plus
``--overrides``) in its own run directory under ``--runs``; a seed whose run directory already
holds ``final_model.pt`` is not run again, so seeds can be run separately (in the background) and
aggregated afterwards. Reported: the final greedy win rate (the run's last 32-episode evaluation)
and its median and quartiles over seeds, the median curve over evaluation steps, the wall time
of each run, and a larger final evaluation (``--final-episodes`` greedy episodes of the saved model).

The parameter table counts LAN's centralized value against the QMIX mixer for every MicroBattle map
(and, as a check of the architecture, for SMAC's own 5m_vs_6m and 27m_vs_30m sizes, where the
thesis reports 56k / 32k and 111k / 283k). Writes ``bench/results/lan_learning.json`` and ``.md``.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

import torch

REPO = Path(__file__).resolve().parents[1]
TRAINER = REPO / "trainers" / "lan_smac_like.py"
RESULTS = Path(__file__).parent / "results"
WIN_TARGET = 0.9

# SMAC's sizes (SC2 4.6.2, PyMARL defaults): obs, state without / with last actions, actions, agents.
SMAC_SIZES = {
    "5m_vs_6m": {"obs": 55, "state": 38, "state_last_action": 98, "actions": 12, "agents": 5, "thesis": (56, 32)},
    "27m_vs_30m": {"obs": 285, "state": 198, "state_last_action": 1170, "actions": 36, "agents": 27,
                   "thesis": (111, 283)},
}


def _quartiles(values: list[float]) -> tuple[float, float, float]:
    if len(values) == 1:
        return values[0], values[0], values[0]
    q1, median, q3 = statistics.quantiles(values, n=4, method="inclusive")
    return q1, median, q3


def _load_trainer():
    spec = importlib.util.spec_from_file_location("lan_smac_like_bench", TRAINER)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


def _run_seed(seed: int, run_dir: Path, overrides: list[str]) -> float | None:
    if (run_dir / "final_model.pt").is_file():
        return None
    command = [sys.executable, str(TRAINER), f"seed={seed}", f"hydra.run.dir={run_dir}", *overrides]
    start = time.perf_counter()
    subprocess.run(command, check=True, env={**os.environ, "CI": "true"}, cwd=REPO)
    return time.perf_counter() - start


def _final_evaluation(trainer, run_dir: Path, episodes: int) -> dict[str, float]:
    """Greedy evaluation of a finished run's saved model on ``episodes`` fresh battles."""
    from omegaconf import OmegaConf

    from torchrl_statebelief.experiment.evaluation import evaluate_greedy

    cfg = OmegaConf.load(run_dir / "logs" / "config.yaml")
    base = trainer.make_base_env(cfg, num_envs=min(episodes, 64), seed=int(cfg.seed) + 123_456)
    info = trainer.env_info(base)
    agent = trainer.make_agent_network(cfg, info)
    loss = trainer.make_loss(cfg, agent, info)
    loss.load_state_dict(torch.load(run_dir / "final_model.pt"))
    env = trainer.transformed(base, agent)
    value_key = ("agents", "advantage") if cfg.algorithm == "lan" else ("agents", "action_value")
    policy, _ = trainer.make_greedy_policy(agent, env.full_action_spec, n_actions=info.n_actions, value_key=value_key)
    return evaluate_greedy(env, policy, num_episodes=episodes)


def _parameter_rows() -> list[dict]:
    from torchrl.modules.models.multiagent import QMixer

    from torchrl_statebelief.envs.microbattle import MicroBattleEnv, available_maps
    from torchrl_statebelief.modules.lan import CentralizedValue, count_parameters

    def pymarl_qmix(state: int, agents: int, embed: int = 32, hyper: int = 64) -> int:
        """PyMARL's QMIX mixer with 2-layer hyper-networks (hypernet_embed 64), the thesis's QMIX."""
        w1 = state * hyper + hyper + hyper * embed * agents + embed * agents
        w_final = state * hyper + hyper + hyper * embed + embed
        return w1 + w_final + (state * embed + embed) + (state * embed + embed + embed + 1)

    rows = []
    for name, size in SMAC_SIZES.items():
        lan = count_parameters(CentralizedValue(64, size["obs"], size["actions"], size["agents"], size["state"]))
        rows.append({"map": f"SMAC {name}", "agents": size["agents"], "obs": size["obs"], "state": size["state"],
                     "state_with_last_action": size["state_last_action"], "actions": size["actions"],
                     "lan_value": lan,
                     "qmix_pymarl": pymarl_qmix(size["state_last_action"], size["agents"]),
                     "qmix_torchrl": count_parameters(QMixer((size["state_last_action"],), 32, size["agents"], "cpu")),
                     "thesis_lan_k": size["thesis"][0], "thesis_qmix_k": size["thesis"][1]})
    for name in available_maps():
        bare = MicroBattleEnv(name, num_envs=1, seed=0, state_last_action=False)
        full = MicroBattleEnv(name, num_envs=1, seed=0, state_last_action=True)
        n, o, a = bare.n_agents, bare.obs_dim, bare.n_actions
        rows.append({"map": name, "agents": n, "obs": o, "state": bare.state_dim,
                     "state_with_last_action": full.state_dim, "actions": a,
                     "lan_value": count_parameters(CentralizedValue(64, o, a, n, bare.state_dim)),
                     "qmix_pymarl": pymarl_qmix(full.state_dim, n),
                     "qmix_torchrl": count_parameters(QMixer((full.state_dim,), 32, n, "cpu"))})
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--overrides", nargs="*", default=[], help="trainer overrides, e.g. algorithm=qmix env.map=8m")
    parser.add_argument("--runs", type=Path, default=REPO / "runs" / "bench_lan_learning")
    parser.add_argument("--name", default=None, help="label of this experiment (default: from the overrides)")
    parser.add_argument("--final-episodes", type=int, default=128)
    parser.add_argument("--params-only", action="store_true")
    parser.add_argument("--output", type=Path, default=RESULTS / "lan_learning.json")
    args = parser.parse_args()

    from torchrl_statebelief.experiment import read_scalars

    result: dict = {"command": "python bench/lan_learning.py " + " ".join(sys.argv[1:])}
    if args.output.is_file():  # keep other experiments' entries
        result = {**json.loads(args.output.read_text()), "command": result["command"]}
    result["parameters"] = _parameter_rows()
    if not args.params_only:
        trainer = _load_trainer()
        torch.set_num_threads(1)
        name = args.name or ("default" if not args.overrides else "_".join(args.overrides).replace("=", "-"))
        seeds = []
        for seed in args.seeds:
            run_dir = args.runs / name / f"seed{seed}"
            wall = _run_seed(seed, run_dir, args.overrides)
            curves = read_scalars(run_dir / "logs")
            config = (run_dir / "logs" / "config.yaml").read_text()
            elapsed = curves["time/elapsed_s"][-1][1]
            final = _final_evaluation(trainer, run_dir, args.final_episodes)
            seeds.append({"seed": seed, "run_dir": str(run_dir), "wall_s_this_invocation": wall,
                          "train_elapsed_s": elapsed, "frames": curves["eval/win_rate"][-1][0],
                          "final_win_rate_32": curves["eval/win_rate"][-1][1],
                          "best_win_rate_32": max(value for _, value in curves["eval/win_rate"]),
                          f"final_win_rate_{args.final_episodes}": final.get("win_rate"),
                          "final_return": final["return"], "curve": curves["eval/win_rate"],
                          "config_excerpt": [line for line in config.splitlines() if "total_frames" in line]})
        finals = [row["final_win_rate_32"] for row in seeds]
        larger = [row[f"final_win_rate_{args.final_episodes}"] for row in seeds]
        steps = sorted({step for row in seeds for step, _ in row["curve"]})
        median_curve = []
        for step in steps:
            values = [value for row in seeds for s, value in row["curve"] if s == step]
            if len(values) == len(seeds):
                median_curve.append((step, *_quartiles(values)))
        result.setdefault("experiments", {})[name] = {
            "overrides": args.overrides,
            "seeds": seeds,
            "final_win_rate_32": dict(zip(("q1", "median", "q3"), _quartiles(finals))),
            f"final_win_rate_{args.final_episodes}": dict(zip(("q1", "median", "q3"), _quartiles(larger))),
            "median_curve": median_curve,
            "max_train_elapsed_s": max(row["train_elapsed_s"] for row in seeds),
            "target": WIN_TARGET,
            "target_met": _quartiles(finals)[1] >= WIN_TARGET,
        }
    args.output.parent.mkdir(parents=True, exist_ok=True)
    args.output.write_text(json.dumps(result, indent=2) + "\n")
    markdown = _markdown(result, args.final_episodes)
    args.output.with_suffix(".md").write_text(markdown)
    print(markdown)


def _markdown(result: dict, final_episodes: int) -> str:
    lines = ["# LAN learning on MicroBattle", "", f"Last command: `{result['command']}`", ""]
    for name, experiment in result.get("experiments", {}).items():
        q = experiment["final_win_rate_32"]
        lines += [
            f"## `{name}` (trainer overrides: `{' '.join(experiment['overrides']) or 'none'}`)",
            "",
            f"Final greedy win rate (last 32-episode evaluation) over {len(experiment['seeds'])} seeds: "
            f"median **{q['median']:.3f}** (q1 {q['q1']:.3f}, q3 {q['q3']:.3f}); target ≥ {experiment['target']}: "
            f"{'met' if experiment['target_met'] else 'NOT met'}. Longest run: "
            f"{experiment['max_train_elapsed_s'] / 60:.1f} min.",
            "",
            f"| seed | frames | final win (32 ep.) | best win (32 ep.) | final win ({final_episodes} ep., saved model) "
            "| train time (min) |",
            "|---|---|---|---|---|---|",
        ]
        for row in experiment["seeds"]:
            lines.append(f"| {row['seed']} | {row['frames']} | {row['final_win_rate_32']:.3f} | "
                         f"{row['best_win_rate_32']:.3f} | {row[f'final_win_rate_{final_episodes}']:.3f} | "
                         f"{row['train_elapsed_s'] / 60:.1f} |")
        lines += ["", "Median (q1–q3) greedy win rate during training:", "", "| frames | median | q1 | q3 |",
                  "|---|---|---|---|"]
        curve = experiment["median_curve"]
        stride = max(1, len(curve) // 12)
        for step, q1, median, q3 in curve[::stride] + ([curve[-1]] if (len(curve) - 1) % stride else []):
            lines.append(f"| {step} | {median:.3f} | {q1:.3f} | {q3:.3f} |")
        lines.append("")
    lines += [
        "## Parameters of the centralized component (Table 3.3 style)",
        "",
        "LAN's `CentralizedValue` (state without last actions, as the thesis's counts imply) vs the QMIX mixer "
        "(state with last actions; PyMARL's 2-layer hyper-networks as in the thesis, and TorchRL's 1-layer "
        "`QMixer` used by the trainer). The SMAC rows use SMAC's sizes and match the thesis's Table 3.3.",
        "",
        "| map | agents | obs | state | actions | LAN value | QMIX (PyMARL) | QMIX (TorchRL QMixer) | thesis LAN / QMIX |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for row in result["parameters"]:
        thesis = f"{row['thesis_lan_k']}k / {row['thesis_qmix_k']}k" if "thesis_lan_k" in row else ""
        lines.append(f"| {row['map']} | {row['agents']} | {row['obs']} | {row['state']} ({row['state_with_last_action']}) "
                     f"| {row['actions']} | {row['lan_value'] / 1000:.1f}k | {row['qmix_pymarl'] / 1000:.1f}k | "
                     f"{row['qmix_torchrl'] / 1000:.1f}k | {thesis} |")
    lines.append("")
    return "\n".join(lines)


if __name__ == "__main__":
    main()
