"""LAN on Checkers (thesis §3.6.4): does it learn the division of labour?

    python -m bench.lan_checkers [--seeds 0 1 2] [--algorithms lan iql] [--workers 2] [--overrides ...]

Each seed trains ``trainers/lan_smac_like.py env=checkers preset=checkers`` (64 boards, ε over
600k frames, 2 updates per episode, 1.2M frames; ``--overrides`` on top), then the saved model plays one
greedy episode (the task is deterministic). The episode is replayed to attribute every eaten item to the
agent standing on its cell, and the report gives, per run: the team return, the episode length, the apples and
lemons each agent ate, the step at which the last item was eaten (the rest of the episode is
spent without eating), the final board, and (in the JSON) each agent's moves and every eaten item
with its step.

The optimum (Fig. 3.6): agent 2 (+1 / −1) clears the lemons that stand between agent 1 (+10 /
−10) and the apples, agent 1 eats all 9 apples. Since every apple's grid neighbours are lemons,
agent 1 needs a lemon-free connection through the board: at least 3 lemons must be cleared (the
middle row's lemons at columns 0, 2 and 4 touch all 9 apples), so no episode returns more than
``90 − 3 − 0.01 · steps``; the exact optimum (``CheckersEnv.OPTIMAL_RETURN``, a Dijkstra search in
``tests/test_checkers.py``) is 86.63 with three lemons cleared. A run shows the division of labour
when agent 1 eats 9 apples and no lemon and agent 2 eats no apple. Writes
``bench/results/lan_checkers.json`` and ``.md`` (``--output``); the runs of other seeds or algorithms already
there are kept, so seeds can be added by later calls with the same ``--overrides``.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import torch
from tensordict import TensorDictBase
from torchrl.envs.utils import ExplorationType, set_exploration_type

from bench.lan_learning import REPO, RESULTS, load_greedy_policy, seed_command
from bench.report import write_text_atomic
from bench.trainer_runs import exit_if_failed, merged_runs, run_jobs
from torchrl_statebelief import keys
from torchrl_statebelief.envs import CheckersEnv

APPLES = 9
MIN_CLEARED_LEMONS = 3
MOVE_LETTERS = ".NSEW"
"""One letter per action (``CheckersEnv`` order: stop, north, south, east, west)."""


def _decode(state: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, list[tuple[int, int]]]:
    """Apple grid, lemon grid and the two agents' cells of one ``"state"`` vector."""
    H, W = CheckersEnv.HEIGHT, CheckersEnv.WIDTH
    apples = state[: H * W].reshape(H, W).bool()
    lemons = state[H * W : 2 * H * W].reshape(H, W).bool()
    positions = state[2 * H * W :].reshape(2, 2)
    cells = [(round(row.item() * (H - 1)), round(col.item() * (W - 1))) for row, col in positions]
    return apples, lemons, cells


def replay(episode: TensorDictBase) -> dict:
    """Who ate what in one greedy episode ``[T]`` of a single board."""
    eaten = {"agent1_apples": 0, "agent1_lemons": 0, "agent2_apples": 0, "agent2_lemons": 0}
    done = episode["next", keys.DONE].reshape(-1)
    steps = int(done.nonzero()[0].item()) + 1 if done.any() else episode.shape[0]
    timeline, last_item_step = [], 0
    for t in range(steps):
        apples, lemons, _ = _decode(episode[keys.STATE][t])
        next_apples, next_lemons, cells = _decode(episode["next", keys.STATE][t])
        for agent, (row, col) in enumerate(cells, start=1):
            for item, before, after in (("apple", apples, next_apples), ("lemon", lemons, next_lemons)):
                if before[row, col] and not after[row, col]:
                    eaten[f"agent{agent}_{item}s"] += 1
                    timeline.append(f"{t + 1}:{agent}{item[0].upper()}({row},{col})")
                    last_item_step = t + 1
    actions = episode[keys.AGENT_ACTION][:steps].reshape(steps, CheckersEnv.N_AGENTS)
    moves = {
        f"agent{agent}_moves": "".join(MOVE_LETTERS[a] for a in actions[:, agent - 1].tolist())
        for agent in (1, 2)
    }
    final_apples, final_lemons, cells = _decode(episode["next", keys.STATE][steps - 1])
    board = []
    for row in range(CheckersEnv.HEIGHT):
        line = ""
        for col in range(CheckersEnv.WIDTH):
            agent = [str(i) for i, cell in enumerate(cells, start=1) if cell == (row, col)]
            line += (
                agent[0]
                if agent
                else "A"
                if final_apples[row, col]
                else "L"
                if final_lemons[row, col]
                else "."
            )
        board.append(line)
    team_return = episode["next", keys.REWARD].reshape(-1)[:steps].sum().item()
    divided = eaten["agent1_apples"] == APPLES and eaten["agent1_lemons"] == 0 and eaten["agent2_apples"] == 0
    return {
        "return": team_return,
        "steps": steps,
        **eaten,
        "final_board": board,
        "division_of_labour": divided,
        "return_upper_bound": APPLES * 10 - MIN_CLEARED_LEMONS - CheckersEnv.STEP_COST * steps,
        "items_eaten": timeline,
        "last_item_step": last_item_step,
        **moves,
    }


def _greedy_episode(run_dir: Path) -> dict:
    env, policy, cfg = load_greedy_policy(run_dir, num_envs=1)
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        episode = env.rollout(int(cfg.env.max_steps), policy, break_when_any_done=True)
    return replay(episode[0])


def merged_rows(previous: dict | None, rows: list[dict], overrides: list[str]) -> list[dict]:
    """This call's rows with the earlier ones of the same experiment in ``previous`` (the output file's
    result), a row of this call replacing an earlier one of its (algorithm, seed); sorted by algorithm, then
    seed.

    Raises:
        ValueError: ``previous`` was made with other ``--overrides`` (``time_limit_minutes=`` aside).
    """
    previous = previous or {"runs": [], "overrides": []}
    return merged_runs(
        previous["runs"],
        previous["overrides"],
        rows,
        overrides,
        key=("algorithm", "seed"),
        fix="give this experiment its own --output.",
    )


def _previous(output: Path) -> dict | None:
    return json.loads(output.read_text()) if output.is_file() else None


def _markdown(result: dict) -> str:
    rows = result["runs"]
    lines = [
        "# LAN on Checkers (division of labour, thesis §3.6.4)",
        "",
        f"Last command: `{result['command']}`",
        "",
        "One greedy episode of each run's saved model (the task is deterministic). Agent 1 scores ±10 per "
        "apple / lemon, agent 2 ±1; the team reward is the sum minus 0.01 per step. Upper bound on the "
        f"return: {APPLES * 10} − {MIN_CLEARED_LEMONS} (lemons that must be cleared) − 0.01 · steps; the "
        f"exact optimum (exhaustive search) is {CheckersEnv.OPTIMAL_RETURN} in {CheckersEnv.OPTIMAL_STEPS} "
        "steps.",
        "",
        "| algorithm | seed | frames | return | bound | steps | agent 1 apples / lemons | agent 2 apples / "
        "lemons | last item at step | division of labour | train min |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for row in rows:
        lines.append(
            f"| {row['algorithm']} | {row['seed']} | {row['frames']} | {row['return']:.2f} | "
            f"{row['return_upper_bound']:.2f} | {row['steps']} | {row['agent1_apples']} / "
            f"{row['agent1_lemons']} | {row['agent2_apples']} / {row['agent2_lemons']} | "
            f"{row.get('last_item_step', '—')} | {'yes' if row['division_of_labour'] else 'no'} | "
            f"{row['train_elapsed_s'] / 60:.1f} |"
        )
    lines += ["", "Final boards (`1`, `2`: the agents; `A` apple, `L` lemon, `.` empty):", ""]
    for row in rows:
        lines += [f"{row['algorithm']} seed {row['seed']}:", "", "```", *row["final_board"], "```", ""]
        if "agent1_moves" in row:  # rows recorded before the moves were
            lines += [
                "moves (`.` stop, `N` `S` `E` `W`): agent 1 `"
                + row["agent1_moves"]
                + "`, agent 2 `"
                + row["agent2_moves"]
                + "`",
                "",
            ]
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--algorithms", nargs="+", default=["lan"])
    parser.add_argument("--workers", type=int, default=1)
    parser.add_argument("--overrides", nargs="*", default=[])
    parser.add_argument("--runs", type=Path, default=REPO / "runs" / "bench_lan_checkers")
    parser.add_argument("--output", type=Path, default=RESULTS / "lan_checkers.json")
    args = parser.parse_args()
    torch.set_num_threads(1)
    try:  # refuse a mismatched output file before training
        merged_rows(_previous(args.output), [], args.overrides)
    except ValueError as error:
        raise SystemExit(f"{args.output}: {error}") from None

    overrides = {
        algorithm: ["env=checkers", "preset=checkers", f"algorithm={algorithm}", *args.overrides]
        for algorithm in args.algorithms
    }
    run_dirs = {
        (algorithm, seed): args.runs / algorithm / f"seed{seed}"
        for algorithm in args.algorithms
        for seed in args.seeds
    }
    jobs = []
    for (algorithm, seed), run_dir in run_dirs.items():
        command = seed_command(seed, run_dir, overrides[algorithm])
        if command is not None:
            jobs.append((run_dir, command))
    exit_if_failed(run_jobs(jobs, workers=args.workers, keep_checkpoints=False))

    from torchrl_statebelief.experiment import read_scalars

    rows = []
    for (algorithm, seed), run_dir in run_dirs.items():
        curves = read_scalars(run_dir / "logs")
        rows.append(
            {
                "algorithm": algorithm,
                "seed": seed,
                "frames": curves["eval/return"][-1][0],
                "train_elapsed_s": curves["time/elapsed_s"][-1][1],
                "eval_return_curve": curves["eval/return"],
                **_greedy_episode(run_dir),
            }
        )
    rows = merged_rows(
        _previous(args.output), rows, args.overrides
    )  # again: a call beside this one may have written
    result = {
        "command": "python -m bench.lan_checkers " + " ".join(sys.argv[1:]),
        "overrides": args.overrides,
        "runs": rows,
    }
    args.output.parent.mkdir(parents=True, exist_ok=True)
    write_text_atomic(args.output, json.dumps(result, indent=2) + "\n")
    markdown = _markdown(result)
    write_text_atomic(args.output.with_suffix(".md"), markdown)
    print(markdown)


if __name__ == "__main__":
    main()
