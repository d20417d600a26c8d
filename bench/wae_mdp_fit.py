"""Does the WAE-MDP encode the state? An offline fit on random-policy data, per loss balance.

    python bench/wae_mdp_fit.py                                   # RepeatPrevious, the grid below
    python bench/wae_mdp_fit.py --env position_only_cartpole --iterations 2000
    python bench/wae_mdp_fit.py --settings "wae.reconstruction_coef=300" "wae.steady_state_coef=0"

WBU's belief can only be as good as the WAE-MDP's latent space: if the encoder ignores the state,
or P̄ ignores its context, no belief over latent states helps the policy. This fits the trainer's
WAE-MDP (``build_agent`` of ``trainers/wbu_popgym.py``, the env's config) on ``--frames``
transitions of the uniform random policy, ``--iterations`` WAE-MDP iterations (the critics every
iteration, the model every ``wae.n_critic``-th: the env config's unless ``--n-critic``), once per
``--settings`` entry (space-separated Hydra overrides; ``""`` is the env's config as is), and
measures on a held-out batch (at the end, and every ``--measure-every`` iterations; measuring draws
no random numbers from the fit's stream, so it does not change the fit):

* the state and observation reconstruction errors (``‖s − Ψ^S(z)‖₂`` summed over ``s`` and ``s'``,
  as ``WAEMDPLoss`` logs them), the two Wasserstein estimates, ``latent_bits_used`` (hard bits that
  vary over the batch; 0 = a collapsed encoder), the share of encoder logits saturated beyond
  ``|2x/λ| > 10`` and the codes' softness (mean distance of ``sigmoid(2x/λ)`` to {0, 1}, 0.5 at most);
* the latent MDP on binary codes, as the belief sees it: the state error of one decoded hard code
  ``‖s − Ψ^S(φ_hard(s, o))‖₂`` (RepeatPrevious: ≈ 2.45 is the mean-state guess) and P̄'s bit error
  against ``φ_hard(s', o')``;
* P̄'s prediction, decoded: ``‖s' − Ψ^S(z̃')‖₂`` for ``z̃' ~ P̄(· | z, a)`` from the relaxed codes P̄ is
  trained on, against the encoder's own ``‖s' − Ψ^S(z')‖₂`` and against P̄ given a shuffled context
  (another transition's ``z``): a P̄ that models the dynamics is well below the shuffled value.

Writes ``bench/results/wae_mdp_fit.{json,md}``.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import torch
from hydra import compose, initialize_config_dir
from torchrl.data import LazyTensorStorage, ReplayBuffer
from torchrl.envs import InitTracker, TransformedEnv

from report import machine_description, write_report
from script_loader import load_script

REPO = Path(__file__).resolve().parents[1]
RESULTS = Path(__file__).parent / "results"
DEFAULT_SETTINGS = (
    "",  # the env's config: straight-through encoder, reconstruction_coef 1000
    "wae.encoder_relaxation=sigmoid",  # the authors' deterministic relaxed encoder
    "wae.encoder_relaxation=sigmoid wae.reconstruction_coef=10",  # ... with a weight close to the authors' balance
    "wae.encoder_relaxation=straight_through wae.reconstruction_coef=100",
    "wae.encoder_relaxation=logistic wae.reconstruction_coef=100",
)


def load_trainer():
    """``trainers/wbu_popgym.py`` as a module (its ``build_agent``, ``make_base_env``, ``wae_iteration``)."""
    return load_script(REPO / "trainers" / "wbu_popgym.py", "wbu_popgym")


def fit(trainer, env_name: str, setting: str, *, frames: int, iterations: int, seed: int,
        n_critic: int | None = None, measure_every: int | None = None) -> dict:
    """One offline fit; returns the row of the table."""
    overrides = [f"env={env_name}", *([f"wae.n_critic={n_critic}"] if n_critic else []), *setting.split()]
    with initialize_config_dir(config_dir=str(trainer.CONFIG_DIR), version_base=None):
        cfg = compose(config_name="wbu_popgym", overrides=overrides)
    torch.manual_seed(seed)
    num_envs = 16
    env = TransformedEnv(trainer.make_base_env(cfg, num_envs=num_envs, seed=seed), InitTracker())
    agent = trainer.build_agent(cfg, env)
    data = env.rollout(frames // num_envs, break_when_any_done=False).reshape(-1)
    held_out = data[-int(cfg.wae.batch_size):]
    buffer = ReplayBuffer(storage=LazyTensorStorage(len(data)), batch_size=int(cfg.wae.batch_size))
    buffer.extend(data[: -len(held_out)])
    loss, wae = agent.wae_loss, agent.wae_loss.wae_mdp

    def measure() -> dict:
        with torch.random.fork_rng(), torch.no_grad():  # measuring draws no random numbers from the fit's stream
            return _measure()

    def _measure() -> dict:
        with torch.no_grad():
            out = loss(held_out)
            logits = wae.encode_logits(held_out["state"], held_out["observation"])
        codes = torch.sigmoid(2.0 * logits / wae.encoder_temperature)  # the sigmoid relaxation's bits (any encoder)
        with torch.no_grad():  # the latent MDP as the belief sees it: binary codes
            hard = wae.encode(held_out["state"], held_out["observation"], hard=True)
            next_hard = wae.encode(held_out["next", "state"], held_out["next", "observation"], hard=True)
            predicted = wae.transition_distribution(hard, held_out["action"]).sample_hard((16,))
            state_error_hard = (held_out["state"] - wae.decode_state(hard)).norm(dim=-1).mean()
            transition_bit_error = (predicted != next_hard[..., :-1]).float().mean()
        with torch.no_grad():  # P̄'s prediction decoded, on the relaxed codes it is trained on
            next_state = held_out["next", "state"]
            z = wae.encode(held_out["state"], held_out["observation"], hard=False)
            z_next = wae.encode(next_state, held_out["next", "observation"], hard=False)

            def predicted_state_error(context: torch.Tensor) -> float:
                samples = wae.transition_distribution(context, held_out["action"]).rsample((16,))
                decoded = wae.decode_state(wae.with_reset_bit(samples, 0.0))
                return float((next_state - decoded).norm(dim=-1).mean())

            encoder_next_error = float((next_state - wae.decode_state(z_next)).norm(dim=-1).mean())
            transition_state_error = predicted_state_error(z)
            shuffled_state_error = predicted_state_error(z[torch.randperm(len(z))])
        return {
            "reconstruction_state": float(out["reconstruction_state"]),
            "reconstruction_observation": float(out["reconstruction_observation"]),
            "wasserstein_steady_state": float(out["wasserstein_steady_state"]),
            "wasserstein_transition": float(out["wasserstein_transition"]),
            "latent_bits_used": int(out["latent_bits_used"]),
            "saturated_logits": float(((2.0 * logits / wae.encoder_temperature).abs() > 10).float().mean()),
            "code_softness": float(torch.minimum(codes, 1.0 - codes).mean()),
            "state_error_hard_codes": float(state_error_hard),
            "transition_bit_error": float(transition_bit_error),
            "next_state_error_encoder": encoder_next_error,
            "next_state_error_transition": transition_state_error,
            "next_state_error_shuffled": shuffled_state_error,
        }

    start = measure()
    began = time.perf_counter()
    max_grad_norm = cfg.wae.get("max_grad_norm")
    curve = []
    for iteration in range(iterations):
        trainer.wae_iteration(agent, buffer, iteration, max_grad_norm=max_grad_norm)
        if measure_every and (iteration + 1) % measure_every == 0 and iteration + 1 < iterations:
            curve.append({"iteration": iteration + 1, **measure()})
            print(json.dumps(curve[-1]), flush=True)
    end = measure()
    return {"setting": setting or "(env config)", "start": start, "end": end, "curve": curve,
            "n_critic": int(cfg.wae.n_critic),
            "model_steps": sum(loss.minimizer_step(i) for i in range(iterations)),
            "seconds": time.perf_counter() - began}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", default="repeat_previous")
    parser.add_argument("--settings", nargs="+", default=list(DEFAULT_SETTINGS))
    parser.add_argument("--frames", type=int, default=20_000)
    parser.add_argument("--iterations", type=int, default=1000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--measure-every", type=int, default=None, help="also measure every this many iterations")
    parser.add_argument("--n-critic", type=int, default=None,
                        help="critic steps per model step (default: the env config's, 5 for RepeatPrevious)")
    parser.add_argument("--output", type=Path, default=RESULTS / "wae_mdp_fit")
    args = parser.parse_args()
    torch.set_num_threads(1)
    trainer = load_trainer()
    load_before = os.getloadavg()[0]
    rows = []
    for setting in args.settings:
        rows.append(fit(trainer, args.env, setting, frames=args.frames, iterations=args.iterations, seed=args.seed,
                        n_critic=args.n_critic, measure_every=args.measure_every))
        print(json.dumps(rows[-1]), flush=True)
    report = {"env": args.env, "frames": args.frames, "iterations": args.iterations, "seed": args.seed,
              "machine": machine_description(),
              "load_average": [load_before, os.getloadavg()[0]], "rows": rows}
    command = f"python bench/wae_mdp_fit.py --env {args.env} --iterations {args.iterations}" + (
        f" --measure-every {args.measure_every}" if args.measure_every else "")
    lines = [
        "# WAE-MDP offline fit: does the latent space encode the state, does P̄ model the dynamics?",
        "",
        f"`{command}` — {report['machine']}; "
        f"load average {load_before:.2f} before, {report['load_average'][1]:.2f} after; {args.frames:,} random-policy "
        f"transitions, seed {args.seed}, {args.iterations} iterations (model steps: every n_critic-th). Errors on a "
        "held-out batch; state / observation reconstruction are `‖s − Ψ^S(z)‖₂` summed over s and s'; the hard-code "
        "state error is one state's (RepeatPrevious' mean-state guess ≈ 2.45); next-state errors `‖s' − Ψ^S(·)‖₂` of "
        "the encoder's z', of P̄'s sample from z and of P̄'s sample from a shuffled z.",
        "",
        "| setting | n_critic | state rec. start → end | obs. rec. start → end | W steady state | W transition "
        "| bits used | saturated logits | code softness | state error, hard codes | P̄ bit error "
        "| next state: encoder / P̄ / P̄ shuffled | s |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for row in rows:
        s, e = row["start"], row["end"]
        lines.append(
            f"| `{row['setting']}` | {row['n_critic']} | {s['reconstruction_state']:.2f} → {e['reconstruction_state']:.2f} "
            f"| {s['reconstruction_observation']:.2f} → {e['reconstruction_observation']:.2f} "
            f"| {e['wasserstein_steady_state']:.2f} | {e['wasserstein_transition']:.2f} | {e['latent_bits_used']} "
            f"| {e['saturated_logits']:.0%} | {e['code_softness']:.3f} | {e['state_error_hard_codes']:.2f} "
            f"| {e['transition_bit_error']:.3f} | {e['next_state_error_encoder']:.2f} / "
            f"{e['next_state_error_transition']:.2f} / {e['next_state_error_shuffled']:.2f} | {row['seconds']:.0f} |"
        )
    if any(row["curve"] for row in rows):
        lines += ["", "Along the fits (iteration: bits used, state error of hard codes, next state encoder / P̄ / "
                  "P̄ shuffled):", "", "| setting | " + " | ".join(str(p["iteration"]) for p in rows[0]["curve"]) + " |",
                  "|---|" + "---|" * len(rows[0]["curve"])]
        for row in rows:
            cells = [f"{p['latent_bits_used']}, {p['state_error_hard_codes']:.2f}, {p['next_state_error_encoder']:.2f} / "
                     f"{p['next_state_error_transition']:.2f} / {p['next_state_error_shuffled']:.2f}" for p in row["curve"]]
            lines.append(f"| `{row['setting']}` | " + " | ".join(cells) + " |")
    write_report(args.output.with_suffix(".json"), report, lines)
    print(f"wrote {args.output.with_suffix('.md')}")


if __name__ == "__main__":
    main()
