"""What one collected batch of WBU training costs: the trainer's own update functions, timed on its config.

    python bench/wbu_iteration_speed.py                          # this checkout
    python bench/wbu_iteration_speed.py --compare /tmp/old_tree  # and another checkout of the repo, interleaved

Builds the agent of ``trainers/wbu_popgym.py`` for ``env=<--env>`` (the full sizes of that env's config),
fills a replay buffer with random-action transitions and collects one ``[envs, steps_per_batch]`` batch
through ``BeliefTransform``, then times (median of ``--repeats`` calls after warm-up, one torch thread):

* ``wae_iteration`` with the model frozen (a critic-only iteration: ``n_critic - 1`` of every ``n_critic``),
* ``wae_iteration`` when the model steps,
* ``a2c_update`` (the belief loss and A2C, one backward, their optimizer steps), without and with the belief
  KL's normalising term (the trainer computes it on every ``belief.normalizer_every``-th update),

and the training time per collected batch they imply, ``updates_per_iteration`` WAE iterations in the
``n_critic`` proportion plus one belief + A2C update in the normaliser's proportion (collection itself, a few ms, excluded), with the env
steps per second that gives. With ``--compare DIR`` the same measurements run, alternating, in a
subprocess per checkout (``DIR`` first on ``PYTHONPATH``, its own trainer), so both see the same load.
Writes ``bench/results/wbu_iteration_speed.{json,md}``.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def measure(repo: Path, env_name: str, repeats: int) -> dict:
    """The timings of ``repo``'s trainer (run in this process: ``repo`` must be the imported package's)."""
    import torch
    from hydra import compose, initialize_config_dir
    from torchrl.collectors import Collector
    from torchrl.data import LazyTensorStorage, ReplayBuffer
    from torchrl.envs.utils import RandomPolicy

    sys.path.insert(0, str(REPO / "bench"))
    from script_loader import load_script
    from wbu_speed import _timed

    torch.set_num_threads(1)
    torch.manual_seed(0)
    trainer = load_script(repo / "trainers" / "wbu_popgym.py", "wbu_popgym_timed")
    with initialize_config_dir(config_dir=str(repo / "configs"), version_base=None):
        cfg = compose(config_name="wbu_popgym", overrides=[f"env={env_name}"])
    envs, steps = int(cfg.env.num_envs), int(cfg.collector.steps_per_batch)
    base = trainer.make_base_env(cfg, num_envs=envs, seed=0)
    agent = trainer.build_agent(cfg, base)
    env = trainer.transformed(base, agent)
    collector = Collector(env, RandomPolicy(env.action_spec), frames_per_batch=envs * steps, total_frames=-1)
    buffer = ReplayBuffer(storage=LazyTensorStorage(4096), batch_size=int(cfg.wae.batch_size))
    batch = None
    for count, collected in enumerate(collector):
        buffer.extend(collected.select(*trainer.WAE_BUFFER_KEYS).reshape(-1))
        batch = collected
        if len(buffer) >= 2048 or count > 500:
            break
    collector.shutdown()
    clip = cfg.wae.get("max_grad_norm")
    n_critic = int(cfg.wae.n_critic)
    calls = {
        "wae_critic_only_ms": lambda: trainer.wae_iteration(agent, buffer, 0, max_grad_norm=clip),
        "wae_model_step_ms": lambda: trainer.wae_iteration(agent, buffer, n_critic - 1, max_grad_norm=clip),
        "belief_a2c_update_ms": lambda: trainer.a2c_update(agent, batch, max_grad_norm=float(cfg.a2c.max_grad_norm)),
    }
    # the trainer computes the belief KL's normalising term on every belief.normalizer_every-th update only
    normalizer_every = int(cfg.belief.normalizer_every) if bool(cfg.belief.normalizing_term) else 0
    if normalizer_every:
        calls["belief_a2c_update_with_normalizer_ms"] = calls["belief_a2c_update_ms"]
    row = {}
    for name, call in calls.items():
        agent.belief_loss.normalizing_term = name == "belief_a2c_update_with_normalizer_ms"
        row[name] = _timed(call, repeats)["median_ms"]
    row.update({"wae_iterations_per_batch": int(cfg.wae.updates_per_iteration), "n_critic": n_critic,
                "normalizer_every": normalizer_every, "frames_per_batch": envs * steps})
    row.update(per_batch(row, row))
    return row


def per_batch(timings: dict, schedule: dict) -> dict:
    """The training time per collected batch: the WAE iterations in the ``n_critic`` proportion, one belief + A2C
    update with the normalising term in its proportion; and the env steps per second that implies."""
    n_critic = schedule["n_critic"]
    wae_ms = schedule["wae_iterations_per_batch"] * (
        (n_critic - 1) * timings["wae_critic_only_ms"] + timings["wae_model_step_ms"]) / n_critic
    belief_ms = timings["belief_a2c_update_ms"]
    if schedule["normalizer_every"]:
        belief_ms += (timings["belief_a2c_update_with_normalizer_ms"] - belief_ms) / schedule["normalizer_every"]
    ms = wae_ms + belief_ms
    return {"per_batch_ms": ms, "env_steps_per_s": 1e3 * schedule["frames_per_batch"] / ms}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", default="repeat_previous")
    parser.add_argument("--repeats", type=int, default=20)
    parser.add_argument("--rounds", type=int, default=2, help="alternating rounds per checkout with --compare")
    parser.add_argument("--compare", type=Path, default=None, help="another checkout of this repo to time too")
    parser.add_argument("--worker", type=Path, default=None, help=argparse.SUPPRESS)
    parser.add_argument("--output", type=Path, default=REPO / "bench" / "results" / "wbu_iteration_speed")
    args = parser.parse_args()
    if args.worker is not None:  # a subprocess: one measurement of one checkout, as JSON on stdout
        print("ROW " + json.dumps(measure(args.worker, args.env, args.repeats)))
        return

    sys.path.insert(0, str(REPO / "bench"))
    from report import machine_description, write_report

    checkouts = [("this checkout", REPO)] + ([("--compare " + str(args.compare), args.compare.resolve())]
                                              if args.compare else [])
    load_before = os.getloadavg()[0]
    samples: dict[str, list[dict]] = {label: [] for label, _ in checkouts}
    for _ in range(args.rounds if args.compare else 1):
        for label, repo in checkouts:
            paths = [str(repo), *filter(None, os.environ.get("PYTHONPATH", "").split(os.pathsep))]
            environment = {**os.environ, "PYTHONPATH": os.pathsep.join(paths)}
            result = subprocess.run(
                [sys.executable, __file__, "--worker", str(repo), "--env", args.env, "--repeats", str(args.repeats)],
                capture_output=True, text=True, env=environment, check=True,
            )
            line = next(line for line in result.stdout.splitlines() if line.startswith("ROW "))
            samples[label].append(json.loads(line[4:]))
    rows = []
    for label, repo in checkouts:
        commit = subprocess.run(["git", "-C", str(repo), "rev-parse", "--short", "HEAD"], capture_output=True,
                                text=True).stdout.strip()
        merged = {key: statistics.median(s[key] for s in samples[label]) for key in samples[label][0]}
        merged.update(per_batch(merged, samples[label][0]))  # from the merged medians, so the columns add up
        rows.append({"checkout": label, "commit": commit, "rounds": len(samples[label]), **merged})
    report = {"machine": machine_description(), "env": args.env, "repeats": args.repeats,
              "load_average": [load_before, os.getloadavg()[0]], "rows": rows}
    lines = ["# WBU training cost per collected batch (the trainer's update functions)", "",
             f"`python bench/wbu_iteration_speed.py --env {args.env} --repeats {args.repeats}"
             + (f" --compare {args.compare} --rounds {args.rounds}" if args.compare else "")
             + f"` — {report['machine']}, load average "
             f"{load_before:.2f} before and {report['load_average'][1]:.2f} after; median of {args.repeats} calls "
             "per round, median over rounds (checkouts alternating).", "",
             "| checkout | commit | WAE critic-only iteration (ms) | WAE model-step iteration (ms) | belief + A2C update (ms) "
             "| per collected batch (ms) | env steps/s implied |",
             "|---|---|---|---|---|---|---|"]
    for row in rows:
        lines.append(f"| {row['checkout']} | `{row['commit']}` | {row['wae_critic_only_ms']:.1f} | "
                     f"{row['wae_model_step_ms']:.1f} | {row['belief_a2c_update_ms']:.1f} | {row['per_batch_ms']:.0f} | "
                     f"{row['env_steps_per_s']:.0f} |")
    write_report(args.output.with_suffix(".json"), report, lines)
    print("\n".join(lines))


if __name__ == "__main__":
    main()
