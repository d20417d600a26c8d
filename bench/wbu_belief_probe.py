"""What does a WBU run's latent space, and its belief, know about the state? A probe of a checkpoint.

    python bench/wbu_belief_probe.py runs/wbu_learning_paper/repeat_previous/wbu/seed0
    python bench/wbu_belief_probe.py <run_dir> [<run_dir> ...] --steps 300 --samples 16

For each run directory of ``trainers/wbu_popgym.py`` (finished: ``final_model.pt`` and
``summary.json``; still running: ``checkpoint.pt``; both with ``logs/config.yaml``), rolls out the
run's env (``--envs`` fresh copies, uniform random actions, ``BeliefTransform`` carrying the run's
updater) and compares, at every step, the true state ``s`` with

* the **encoder's** reading ``Ψ^S(φ(s, o))`` (hard bits): what the latent space can hold;
* the **belief's** reading ``Ψ^S(z)``, ``z ~ b̄_t`` (``--samples`` hard samples): what the agent has.

Reported: the mean Euclidean state error of each (and of the constant guess "the mean state", the
no-information baseline), and on RepeatPrevious the accuracy of the oldest suit (the one the action
must repeat) and of the newest one (the current observation), majority vote over the belief's
samples, chance 0.25, and the belief's accuracy for the card of every age in between (how far back its
memory reaches). A belief that matches the encoder on these is doing its job; one at chance is
not, whatever the return. The belief can only carry what P̄ carries: **P̄ one step ahead**, hard
samples of ``P̄(· | φ_hard(s_t, o_t), a_t)`` decoded, against ``s_{t+1}`` (state error, and on
RepeatPrevious the oldest suit, which is the previous state's second oldest, and the suit of every age: P̄ carries
the card of age a - 1 at t to age a at t + 1). On RepeatPrevious also **how the encoder re-codes a card** as it ages:
the latent bits that hold each age's suit, and per bit of age a whether it copies a bit of age a - 1 (or its
negation) or is the exclusive or of two, with P̄'s error on it. Also the sub-belief's saturation (share of ``|β| > 0.99``) and spread (its
standard deviation over envs and steps, mean over units): a saturated updater with no spread gives the
same belief for every history (the collapse of docs/wbu.md). And the **belief loss** under the run's frozen
WAE-MDP: the KL of Eq. 5.13 (``BeliefLoss``'s ``belief_kl``) over the rollout, for the run's updater and for the
same updater re-initialised (seeded) and carried through a rollout of the same envs: the share of the loss the
training removed, on one fixed model (the trainer's logged KL moves with the model it is measured against).
Writes ``bench/results/wbu_belief_probe.{json,md}``.
"""

from __future__ import annotations

import argparse
import copy
import json
import os
import sys
from pathlib import Path
from types import ModuleType
from typing import Any

import torch
from omegaconf import DictConfig, OmegaConf

sys.path.insert(0, str(Path(__file__).resolve().parent))
from report import machine_description, write_report  # noqa: E402
from wae_mdp_fit import load_trainer  # noqa: E402

from torchrl_statebelief.experiment import load_checkpoint  # noqa: E402

RESULTS = Path(__file__).parent / "results"
SUIT = 4  # RepeatPrevious: suits one-hot, the last k = 8 of them first in the state (oldest first)
DEALT_FROM = 10  # from an episode's 10th step on every slot of the state holds a dealt card (8 are needed)


def load_run(trainer, run_dir: Path, *, envs: int, seed: int) -> tuple:
    """``(cfg, agent, base_env, frames)`` of a WBU run directory: its config, its modules restored, a fresh env."""
    cfg = OmegaConf.load(run_dir / "logs" / "config.yaml")
    # runs from before these keys trained with the defaults of the time: reconstruction weight 1, raw belief logits,
    # the sigmoid encoder, a steady state over latent states, a transition critic on (z, a), no WAE gradient clip,
    # raw P̄ logits
    cfg.wae.setdefault("reconstruction_coef", 1.0)
    cfg.belief.setdefault("logit_clip", None)
    for key, value in (("encoder_relaxation", "sigmoid"), ("steady_state_over_transitions", False),
                       ("transition_critic_context", "latent"), ("max_grad_norm", None),
                       ("transition_logit_clip", None), ("transition_likelihood_coef", 0.0)):
        cfg.wae.setdefault(key, value)
    if cfg.algorithm != "wbu":
        raise ValueError(f"{run_dir}: algorithm={cfg.algorithm!r}; the probe reads a WBU run's latent space and belief.")
    base = trainer.make_base_env(cfg, num_envs=envs, seed=seed)
    agent = trainer.build_agent(cfg, base)
    final = run_dir / "final_model.pt"
    if final.is_file():  # the trainer's last act: the modules' state dicts (the bench deletes checkpoint.pt)
        saved = torch.load(final, weights_only=True)
        frames = json.loads((run_dir / "summary.json").read_text())["frames"]
    else:
        saved = load_checkpoint(run_dir / "checkpoint.pt", restore_rng=False)
        frames = int(saved["counters"]["frames"])
    for name, module in agent.modules().items():
        # runs from before the latent policy have none: neither the belief nor the probe uses it
        missing, unexpected = module.load_state_dict(saved[name], strict=False)
        if unexpected or any("latent_policy." not in key for key in missing):
            raise RuntimeError(f"{run_dir}: {name} does not match its saved state (missing {missing}, "
                               f"unexpected {unexpected}).")
    return cfg, agent, base, frames


def dealt_rows(is_init: torch.Tensor) -> torch.Tensor:
    """``[envs, steps]``: the rollout rows whose state (and next state) hold dealt cards only.

    At an episode's start RepeatPrevious pads the cards not dealt yet with suit index 0, which would count as
    right or wrong guesses of a card that does not exist; rows from the episode's ``DEALT_FROM``-th step on
    (counted from the last ``is_init``, ``[envs, steps(, 1)]``) have none.
    """
    is_init = is_init.reshape(*is_init.shape[:2])
    index = torch.arange(is_init.shape[1], device=is_init.device).expand_as(is_init)
    last_reset = torch.where(is_init, index, torch.zeros_like(index)).cummax(dim=1).values
    return index - last_reset >= DEALT_FROM


def suit_vote(decoded: torch.Tensor, block: slice, rows: torch.Tensor) -> torch.Tensor:
    """Majority suit over the samples (dim 0) of decoded RepeatPrevious states ``[samples, envs, steps, state]``,
    in ``block``, at the ``rows`` (:func:`dealt_rows`): ``[rows]``."""
    return torch.nn.functional.one_hot(decoded[:, rows][..., block].argmax(-1), SUIT).sum(0).argmax(-1)


def suit_accuracy_by_age(believed: torch.Tensor, state: torch.Tensor, rows: torch.Tensor) -> list[float]:
    """RepeatPrevious: the voted suit's accuracy for the card of each age (0 the newest, k - 1 the oldest).

    ``believed`` ``[samples, envs, steps, state]`` decoded samples, ``state`` ``[envs, steps, state]`` the truth,
    scored at the ``rows`` (:func:`dealt_rows`).
    """
    cards = state.shape[-1] // SUIT - 1  # k suit slots, then the dealt fractions
    blocks = [slice(SUIT * slot, SUIT * (slot + 1)) for slot in reversed(range(cards))]
    return [float((suit_vote(believed, block, rows) == state[rows][:, block].argmax(-1)).float().mean())
            for block in blocks]


def suit_codes(code: torch.Tensor, state: torch.Tensor, rows: torch.Tensor, *, contrast: float = 0.6
               ) -> list[list[int]]:
    """RepeatPrevious: the latent bits that encode each card's suit, by the card's age (0 the newest).

    A bit belongs to a card's code when its mean over the ``rows`` (:func:`dealt_rows`) differs by more than
    ``contrast`` between two of the card's suits. ``code`` ``[envs, steps, bits]`` hard encoder codes of ``state``
    ``[envs, steps, state]``.
    """
    cards = state.shape[-1] // SUIT - 1
    code, state = code[rows], state[rows]
    codes = []
    for slot in reversed(range(cards)):
        suit = state[:, SUIT * slot: SUIT * (slot + 1)].argmax(-1)
        means = torch.stack([code[suit == s].mean(0) for s in range(SUIT) if (suit == s).any()])
        codes.append([int(b) for b in torch.nonzero(means.amax(0) - means.amin(0) > contrast).flatten()])
    return codes


def _agrees(candidates: list[torch.Tensor], target: torch.Tensor, agreement: float) -> bool:
    """Whether one of ``candidates`` (or its negation) equals ``target`` on at least ``agreement`` of the rows."""
    return any(max(m, 1.0 - m) >= agreement for m in ((c == target).float().mean().item() for c in candidates))


def recoding(previous: torch.Tensor, following: torch.Tensor, predicted: torch.Tensor, codes: list[list[int]],
             rows: torch.Tensor, *, agreement: float = 0.95) -> list[list[dict]]:
    """How the encoder re-codes a card as it ages one step, and how well P̄ follows, bit by bit.

    For the card of age ``a ≥ 1`` at ``t + 1`` (age ``a - 1`` at ``t``), each bit of its code in ``φ(s_{t+1})``
    is compared with the bits of its code in ``φ(s_t)``: ``"copy"`` when one of them (or its negation) agrees on
    ``agreement`` of the steps, ``"xor"`` when the exclusive or of two of them (or its negation) does, ``"other"``
    otherwise; and P̄'s error on it: the share of hard samples of ``P̄(· | φ(s_t), a_t)`` that differ from
    ``φ(s_{t+1})``'s bit.

    Args:
        previous: ``[envs, steps, bits]`` hard codes ``φ(s_t, o_t)``.
        following: ``[envs, steps, bits]`` hard codes ``φ(s_{t+1}, o_{t+1})``.
        predicted: ``[samples, envs, steps, bits]`` hard samples of ``P̄`` from ``previous``.
        codes: :func:`suit_codes` of the cards by age.
        rows: the ``[envs, steps]`` rows to compare (:func:`dealt_rows`).

    Returns:
        By age ``1 .. k - 1``, one ``{"bit", "relation", "transition_error"}`` per bit of the card's code.
    """
    previous, following, predicted = previous[rows], following[rows], predicted[:, rows]
    out = []
    for age in range(1, len(codes)):
        sources = [previous[:, b] for b in codes[age - 1]]
        pairs = [x != y for i, x in enumerate(sources) for y in sources[i + 1:]]
        bits = []
        for bit in codes[age]:
            target = following[:, bit]
            relation = ("copy" if _agrees(sources, target, agreement)
                        else "xor" if _agrees(pairs, target, agreement) else "other")
            error = float((predicted[..., bit] != target).float().mean())
            bits.append({"bit": bit, "relation": relation, "transition_error": error})
        out.append(bits)
    return out


def belief_kl(trainer: ModuleType, cfg: DictConfig, agent: Any, *, steps: int, envs: int, seed: int) -> float:
    """Mean belief KL of ``agent``'s updater on a fresh ``[envs, steps]`` random-action rollout.

    Args:
        trainer: the ``trainers/wbu_popgym.py`` module (:func:`wae_mdp_fit.load_trainer`).
        cfg: the run's config.
        agent: the trainer's ``Agent`` (its WAE-MDP in eval mode).

    Keyword Args:
        steps: rollout length.
        envs: envs rolled out together.
        seed: seeds the envs and the rollout's draws, so that two agents see the same card sequences.

    Returns:
        ``BeliefLoss``'s ``belief_kl`` over the rollout (Eq. 5.13, no gradient).
    """
    env = trainer.transformed(trainer.make_base_env(cfg, num_envs=envs, seed=seed), agent)
    with torch.no_grad(), torch.random.fork_rng():
        torch.manual_seed(seed)
        td = env.rollout(steps, break_when_any_done=False)
        return float(agent.belief_loss(td).get("belief_kl"))


def untrained(agent: Any, *, seed: int) -> Any:
    """A copy of ``agent`` whose belief updater is re-initialised (seeded, the global RNG untouched); the
    WAE-MDP, the heads and everything else stay as trained."""
    fresh = copy.deepcopy(agent)
    with torch.random.fork_rng():
        torch.manual_seed(seed)
        for module in fresh.updater.modules():
            if hasattr(module, "reset_parameters"):
                module.reset_parameters()
    return fresh


def probe(trainer, run_dir: Path, *, steps: int, envs: int, samples: int, seed: int) -> dict:
    """The probe's numbers for one run directory."""
    cfg, agent, base, frames = load_run(trainer, run_dir, envs=envs, seed=seed)
    env = trainer.transformed(base, agent)
    wae = agent.wae_loss.wae_mdp.eval()
    torch.manual_seed(seed)
    with torch.no_grad():
        td = env.rollout(steps, break_when_any_done=False)
        state, observation = td["next", "state"], td["next", "observation"]
        following = wae.encode(state, observation, hard=True)
        encoded = wae.decode_state(following)
        bits = agent.updater.belief(td["next", "sub_belief"]).sample_hard((samples,))
        believed = wae.decode_state(wae.with_reset_bit(bits, 0.0))  # [samples, envs, steps, state]
        row = {
            "run": str(run_dir),
            "frames": frames,
            "env": cfg.env.name,
            "state_error_mean_guess": float((state - state.mean((0, 1))).norm(dim=-1).mean()),
            "state_error_encoder": float((state - encoded).norm(dim=-1).mean()),
            "state_error_belief": float((state - believed).norm(dim=-1).mean()),
            # a collapsed updater: tanh saturated and the same β for every history
            "sub_belief_saturation": float((td["next", "sub_belief"].abs() > 0.99).float().mean()),
            "sub_belief_spread": float(td["next", "sub_belief"].flatten(0, 1).std(0).mean()),
        }
        # P̄ one step ahead from the encoder's hard code of the previous step: what the belief can carry forward
        previous = wae.encode(td["state"], td["observation"], hard=True)
        predicted_bits = wae.transition_distribution(previous, td["action"]).sample_hard((samples,))
        predicted = wae.decode_state(wae.with_reset_bit(predicted_bits, 0.0))
        row["state_error_transition"] = float((state - predicted).norm(dim=-1).mean())
        if cfg.env.name == "RepeatPrevious":
            rows = dealt_rows(td["is_init"])
            for label, block in (("oldest", slice(0, SUIT)), ("newest", slice(wae.state_dim - 8, wae.state_dim - SUIT))):
                truth = state[rows][:, block].argmax(-1)
                row[f"{label}_suit_encoder"] = float((encoded[rows][:, block].argmax(-1) == truth).float().mean())
                row[f"{label}_suit_belief"] = float((suit_vote(believed, block, rows) == truth).float().mean())
            row["belief_suit_by_age"] = suit_accuracy_by_age(believed, state, rows)
            # P̄'s card of age a at t + 1 is its age a - 1 card at t carried one step (age 0: the new card, chance);
            # the oldest is the previous step's second oldest: P̄ knows it if it models the shift
            row["transition_suit_by_age"] = suit_accuracy_by_age(predicted, state, rows)
            row["oldest_suit_transition"] = row["transition_suit_by_age"][-1]
            codes = suit_codes(following[..., : wae.event_dim], state, rows)
            row["suit_code_bits_by_age"] = codes
            row["recoding_by_age"] = recoding(previous[..., : wae.event_dim], following[..., : wae.event_dim],
                                              predicted_bits, codes, rows)
    row["belief_kl"] = belief_kl(trainer, cfg, agent, steps=steps, envs=envs, seed=seed)
    row["belief_kl_untrained"] = belief_kl(trainer, cfg, untrained(agent, seed=seed), steps=steps, envs=envs, seed=seed)
    return row


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("run_dirs", nargs="+", type=Path)
    parser.add_argument("--steps", type=int, default=300)
    parser.add_argument("--envs", type=int, default=16)
    parser.add_argument("--samples", type=int, default=16)
    parser.add_argument("--seed", type=int, default=123)
    parser.add_argument("--output", type=Path, default=RESULTS / "wbu_belief_probe")
    args = parser.parse_args()
    torch.set_num_threads(1)
    trainer = load_trainer()
    load_before = os.getloadavg()[0]
    rows = [probe(trainer, run_dir, steps=args.steps, envs=args.envs, samples=args.samples, seed=args.seed)
            for run_dir in args.run_dirs]
    for row in rows:
        print(json.dumps(row))
    report = {"machine": machine_description(), "steps": args.steps,
              "envs": args.envs, "samples": args.samples, "seed": args.seed,
              "load_average": [load_before, os.getloadavg()[0]], "rows": rows}
    suits = any("oldest_suit_belief" in row for row in rows)
    header = ("| run | frames | state error: mean guess / encoder / belief / P̄ one step | β saturated / spread | "
              "belief KL: trained / untrained updater |")
    rule = "|---|---|---|---|---|"
    if suits:
        header += " oldest suit: encoder / belief / P̄ one step | newest suit: encoder / belief |"
        rule += "---|---|"
    lines = ["# WBU belief probe: what the latent space and the belief know about the state", "",
             f"`python bench/wbu_belief_probe.py` — {report['machine']}, load average {load_before:.2f} before and "
             f"{report['load_average'][1]:.2f} after; {args.envs} envs × {args.steps} steps of "
             f"uniform random actions, {args.samples} hard belief samples per step, seed {args.seed}. Errors are "
             "Euclidean norms of state − Ψ^S(z); suit accuracies from each episode's 10th step on (chance 0.25).", "",
             header, rule]
    by_age = [row for row in rows if "belief_suit_by_age" in row]
    for row in rows:
        line = (f"| `{row['run']}` | {row['frames']:,} | {row['state_error_mean_guess']:.2f} / "
                f"{row['state_error_encoder']:.2f} / {row['state_error_belief']:.2f} / "
                f"{row['state_error_transition']:.2f} | "
                f"{row['sub_belief_saturation']:.2f} / {row['sub_belief_spread']:.3f} | "
                f"{row['belief_kl']:.3g} / {row['belief_kl_untrained']:.3g} |")
        if "oldest_suit_belief" in row:
            line += (f" {row['oldest_suit_encoder']:.2f} / {row['oldest_suit_belief']:.2f} / "
                     f"{row['oldest_suit_transition']:.2f} | "
                     f"{row['newest_suit_encoder']:.2f} / {row['newest_suit_belief']:.2f} |")
        lines.append(line)
    if by_age:
        ages = len(by_age[0]["belief_suit_by_age"])
        lines += ["", "The belief's suit accuracy by the card's age (0: the current observation; chance 0.25):", "",
                  "| run | frames | " + " | ".join(str(age) for age in range(ages)) + " |", "|---|---|" + "---|" * ages]
        lines += [f"| `{row['run']}` | {row['frames']:,} | " + " | ".join(f"{v:.2f}" for v in row["belief_suit_by_age"])
                  + " |" for row in by_age]
        lines += ["", "P̄ one step ahead, suit accuracy by the card's age at t + 1 (the card one step younger at t, "
                  "carried by P̄; age 0 is the new card, chance 0.25):", "",
                  "| run | frames | " + " | ".join(str(age) for age in range(ages)) + " |", "|---|---|" + "---|" * ages]
        lines += [f"| `{row['run']}` | {row['frames']:,} | "
                  + " | ".join(f"{v:.2f}" for v in row["transition_suit_by_age"]) + " |" for row in by_age]
        lines += ["", "How the encoder re-codes a card as it ages by one step: per bit of its code at age a, `copy` "
                  "(one bit of its code at age a − 1, or its negation), `xor` (the exclusive or of two), `other`; "
                  "then the bit (z_i of the code at age a) and in brackets P̄'s error on it (hard samples against φ(s_{t+1})):", "",
                  "| run | " + " | ".join(f"{age - 1}→{age}" for age in range(1, ages)) + " |",
                  "|---|" + "---|" * (ages - 1)]
        lines += [f"| `{row['run']}` | " + " | ".join(
            ", ".join(f"{b['relation']} z{b['bit']} ({b['transition_error']:.2f})" for b in bits)
            for bits in row["recoding_by_age"])
            + " |" for row in by_age]
    write_report(args.output.with_suffix(".json"), report, lines)
    print(f"wrote {args.output.with_suffix('.md')}")


if __name__ == "__main__":
    main()
