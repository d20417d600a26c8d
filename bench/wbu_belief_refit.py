"""How fast does WBU's belief updater learn its memory on a fixed latent model? A refit from a checkpoint.

    python bench/wbu_belief_refit.py runs/wbu_learning_straight_through/repeat_previous/wbu/seed0 \\
        --learning-rates 1e-4 1e-3 3e-3 --belief-samples 1 8 --updates 4000

Loads a RepeatPrevious WBU run (``checkpoint.pt`` or ``final_model.pt``, as ``bench/wbu_belief_probe.py``),
keeps its WAE-MDP frozen, and for each learning rate and number ``M`` of samples of ``b̄_{t+1}`` in the KL
(``BeliefLoss(num_belief_samples=M)``; the authors' code draws 64) restarts from the run's belief updater with a fresh Adam
(the transition regularizer's critic at the run's ``wae.lr_max``) and takes ``--updates`` steps of the run's
``BeliefLoss`` — the trainer's belief step without the A2C part — each on a fresh batch of ``[envs, steps]``
uniform-random-action transitions collected by a TorchRL ``Collector`` through ``BeliefTransform`` (on-policy
for the updater; the actions do not change RepeatPrevious's cards). Every ``--measure-every`` updates it
measures the belief's suit accuracy by the card's age (``wbu_belief_probe.suit_accuracy_by_age``: majority of
``--samples`` hard belief samples, decoded, on a fixed evaluation rollout; chance 0.25). The action of
RepeatPrevious(2, 8) needs the oldest card, so a return above random needs the last column. Writes
``bench/results/wbu_belief_refit.{json,md}``.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import torch
from torchrl.collectors import Collector
from torchrl.envs.utils import RandomPolicy

sys.path.insert(0, str(Path(__file__).resolve().parent))
from report import machine_description, write_report  # noqa: E402
from wae_mdp_fit import load_trainer  # noqa: E402
from wbu_belief_probe import dealt_rows, load_run, suit_accuracy_by_age  # noqa: E402

from torchrl_statebelief.objectives import BeliefLoss  # noqa: E402

RESULTS = Path(__file__).parent / "results"


def belief_memory(trainer, cfg, agent, *, steps: int, envs: int, samples: int, seed: int) -> list[float]:
    """The belief's suit accuracy by card age on a fresh ``[envs, steps]`` random-action rollout."""
    env = trainer.transformed(trainer.make_base_env(cfg, num_envs=envs, seed=seed), agent)
    wae = agent.wae_loss.wae_mdp
    with torch.no_grad(), torch.random.fork_rng():
        torch.manual_seed(seed)
        td = env.rollout(steps, break_when_any_done=False)
        bits = agent.updater.belief(td["next", "sub_belief"]).sample_hard((samples,))
        believed = wae.decode_state(wae.with_reset_bit(bits, 0.0))
    return suit_accuracy_by_age(believed, td["next", "state"], dealt_rows(td["is_init"]))


def refit(trainer, run_dir: Path, *, learning_rate: float, belief_samples: int, updates: int, measure_every: int,
          envs: int, steps_per_batch: int | None, eval_steps: int, samples: int, seed: int) -> dict:
    """One setting: the curve of the belief's memory over ``updates`` belief-loss steps."""
    cfg, agent, base, frames = load_run(trainer, run_dir, envs=envs, seed=seed)
    steps_per_batch = int(cfg.collector.steps_per_batch) if steps_per_batch is None else steps_per_batch
    if cfg.env.name != "RepeatPrevious":
        raise ValueError(f"{run_dir}: env {cfg.env.name!r}; the refit measures RepeatPrevious's card memory.")
    agent.wae_loss.wae_mdp.eval()
    loss = agent.belief_loss
    loss.num_belief_samples = belief_samples
    optimizer = torch.optim.Adam(loss.minimizer_parameters(), lr=learning_rate)
    critic_optimizer = torch.optim.Adam(loss.maximizer_parameters(), lr=float(cfg.wae.lr_max)) \
        if loss.maximizer_parameters() else None
    measure = dict(trainer=trainer, cfg=cfg, agent=agent, steps=eval_steps, envs=16, samples=samples, seed=seed + 1)
    curve = [{"updates": 0, "by_age": belief_memory(**measure)}]
    torch.manual_seed(seed)
    env = trainer.transformed(base, agent)
    collector = Collector(env, RandomPolicy(env.action_spec), frames_per_batch=envs * steps_per_batch, total_frames=-1)
    start = time.perf_counter()
    kl = []
    for update, batch in enumerate(collector, 1):
        out = loss(batch)
        objective = BeliefLoss.minimizer_objective(out) + out.get("loss_critic")
        optimizer.zero_grad(set_to_none=True)
        if critic_optimizer is not None:
            critic_optimizer.zero_grad(set_to_none=True)
        objective.backward()
        optimizer.step()
        if critic_optimizer is not None:
            critic_optimizer.step()
        kl.append(float(out.get("belief_kl")))
        if update % measure_every == 0 or update == updates:
            curve.append({"updates": update, "belief_kl": sum(kl) / len(kl), "by_age": belief_memory(**measure)})
            kl = []
            print(f"lr {learning_rate:g} M {belief_samples} update {update}: {[round(v, 2) for v in curve[-1]['by_age']]}", flush=True)
        if update >= updates:
            break
    collector.shutdown()
    return {"run": str(run_dir), "frames": frames, "learning_rate": learning_rate, "belief_samples": belief_samples,
            "steps_per_batch": steps_per_batch,
            "seconds": round(time.perf_counter() - start, 1), "curve": curve}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("run_dir", type=Path)
    parser.add_argument("--learning-rates", type=float, nargs="+", default=[1e-4, 1e-3])
    parser.add_argument("--belief-samples", type=int, nargs="+", default=[1])
    parser.add_argument("--updates", type=int, default=4000)
    parser.add_argument("--measure-every", type=int, default=1000)
    parser.add_argument("--envs", type=int, default=16)
    parser.add_argument("--steps-per-batch", type=int, default=None, help="default: the run's collector.steps_per_batch")
    parser.add_argument("--eval-steps", type=int, default=200)
    parser.add_argument("--samples", type=int, default=16)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--output", type=Path, default=RESULTS / "wbu_belief_refit")
    args = parser.parse_args()
    torch.set_num_threads(1)
    trainer = load_trainer()
    load_before = os.getloadavg()[0]
    rows = [refit(trainer, args.run_dir, learning_rate=lr, belief_samples=m, updates=args.updates,
                  measure_every=args.measure_every, envs=args.envs, steps_per_batch=args.steps_per_batch,
                  eval_steps=args.eval_steps, samples=args.samples, seed=args.seed)
            for lr in args.learning_rates for m in args.belief_samples]
    report = {"machine": machine_description(), "load_average": [load_before, os.getloadavg()[0]],
              "settings": {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()}, "rows": rows}
    ages = len(rows[0]["curve"][0]["by_age"])
    command = " ".join(["python bench/wbu_belief_refit.py", str(args.run_dir), "--learning-rates",
                        *(f"{lr:g}" for lr in args.learning_rates), "--belief-samples",
                        *(str(m) for m in args.belief_samples), "--updates", str(args.updates), "--measure-every",
                        str(args.measure_every), "--envs", str(args.envs), "--steps-per-batch",
                        str(rows[0]["steps_per_batch"]), "--eval-steps", str(args.eval_steps), "--samples",
                        str(args.samples), "--seed", str(args.seed)])
    lines = ["# WBU belief refit: the belief's memory against the updater's learning rate and the KL's samples", "",
             f"`{command}` — {report['machine']}, "
             f"load average {load_before:.2f} before and {report['load_average'][1]:.2f} after. The run's WAE-MDP "
             f"frozen (checkpoint at {rows[0]['frames']:,} frames); each row restarts from the run's belief updater "
             f"with a fresh Adam and takes belief-loss steps (the normalising term on every step) on batches of "
             f"{args.envs} envs × {rows[0]['steps_per_batch']} random-action steps. Suit accuracy by the card's age "
             f"(0: the observation; chance 0.25), {args.samples} hard belief samples, {args.eval_steps}-step "
             "evaluation rollout of 16 envs.", "",
             "| learning rate | M | updates | belief KL (mean since last row) | "
             + " | ".join(f"age {age}" for age in range(ages)) + " |",
             "|---|---|---|---|" + "---|" * ages]
    for row in rows:
        for point in row["curve"]:
            kl = f"{point['belief_kl']:.1f}" if "belief_kl" in point else ""
            lines.append(f"| {row['learning_rate']:g} | {row['belief_samples']} | {point['updates']:,} | {kl} | "
                         + " | ".join(f"{v:.2f}" for v in point["by_age"]) + " |")
    lines += ["", "Time per row: " + ", ".join(f"lr {row['learning_rate']:g} M {row['belief_samples']} {row['seconds']:.0f} s" for row in rows) + "."]
    write_report(args.output.with_suffix(".json"), report, lines)
    print(f"wrote {args.output.with_suffix('.md')}")


if __name__ == "__main__":
    main()
