"""Can P̄ learn RepeatPrevious' dynamics when the latent codes are known? (The WAE-MDP's P̄ and critic, no encoder.)

    python bench/wae_transition_oracle.py                    # the Wasserstein objective and maximum likelihood
    python bench/wae_transition_oracle.py --iterations 20000 --n-critic 5
    python bench/wae_transition_oracle.py --codes recoded    # a card's code changes as it ages (copy + xor)
    python bench/wae_transition_oracle.py --codes recoded --pretrain-codes shift   # the code changes mid-fit
    python bench/wae_transition_oracle.py --codes recoded --pretrain-codes shift --overrides wae.transition_logit_clip=7

WBU's belief can only carry memory forward if the latent transition P̄ models the dynamics. This
separates P̄ from the encoder: every RepeatPrevious state is coded by hand as 2 bits per card
(8 cards = 16 bits, then 3 constant zero bits: the 19 learned bits of the trainer's WAE-MDP), and
the trainer's P̄ (``build_agent`` of ``trainers/wbu_popgym.py``, the env's config) is fitted on
``--frames`` random-policy transitions, by

* ``wasserstein``: the local transition loss of ``WAEMDPLoss`` alone, a critic ``F(z' | z, a)``
  (the trainer's critic widths) with gradient penalty ``λ_GP`` stepping every iteration, P̄ every
  ``--n-critic``-th, Adam at the config's rates;
* ``likelihood``: maximum likelihood of the hard next codes (``log_prob_hard``), one step per iteration.

With ``--overrides wae.transition_likelihood_coef=β`` the ``wasserstein`` fit adds ``WAEMDPLoss``'s likelihood
term to P̄'s steps, weighed ``β / α_P`` against its Wasserstein term as in the trainer's loss (where P̄ also
gets the steady-state term's gradient, which this fit leaves out).

The next state is the current one shifted by one card plus a random new card, so a P̄ that has
learned the dynamics predicts the 14 shifted bits (and the 3 constant ones) exactly and the 2 new
bits at chance. Reported: the share of correct bits of hard P̄ samples on held-out transitions,
per group, along the fit. Writes ``bench/results/wae_transition_oracle.{json,md}``.

``--codes shift`` (default) codes every card alike, so the dynamics are a shift: each of the 14 bits
copies a bit of the previous state. A trained WBU encoder does not: it codes each age's card its own
way, and P̄ must re-code the card as it ages (``bench/wbu_belief_probe.py`` finds bits that are the
exclusive or of two bits of the card's previous code). ``--codes recoded`` codes the cards of odd
slots with ``(hi, hi ⊕ lo)`` instead of ``(hi, lo)``, so that every step of a card's life needs one
copied bit and one exclusive or; its shifted bits are reported as two groups, ``copied`` and ``xor``.
``--overrides`` are trainer config overrides (after ``env=repeat_previous``) that build P̄ and its critic.
``--pretrain-codes shift --codes recoded`` first fits the shift codes, then re-codes the odd cards: can a P̄
trained on one code (its logits grown large) follow an encoder that changes it, as a WBU encoder does?
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

import torch
from hydra import compose, initialize_config_dir
from torchrl.envs import InitTracker, TransformedEnv

from report import machine_description, write_report
from wae_mdp_fit import load_trainer
from torchrl_statebelief.modules.wae_mdp import LipschitzCritic, call_with_detached_parameters
from torchrl_statebelief.objectives import gradient_penalty

RESULTS = Path(__file__).parent / "results"
CARDS, SUITS = 8, 4
HELD_OUT = 512


CODES = ("shift", "recoded")


def card_codes(state: torch.Tensor, event_dim: int, *, codes: str = "shift") -> torch.Tensor:
    """2 bits per card of RepeatPrevious' state features (8 one-hot suits first), zero-padded to ``event_dim``.

    ``codes="shift"``: ``(hi, lo)`` of the suit's index for every card; ``"recoded"``: ``(hi, hi ⊕ lo)`` for the
    cards of odd slots, so a card moving one slot keeps its first bit and exclusive-ors the second.
    """
    if codes not in CODES:
        raise ValueError(f"codes must be one of {CODES}, got {codes!r}.")
    suits = state[..., : CARDS * SUITS].reshape(*state.shape[:-1], CARDS, SUITS).argmax(-1)
    high, low = suits // 2, suits % 2
    if codes == "recoded":
        odd = torch.arange(CARDS, device=state.device) % 2 == 1
        low = torch.where(odd, high ^ low, low)
    bits = torch.stack([high, low], -1).reshape(*state.shape[:-1], 2 * CARDS).to(state.dtype)
    return torch.cat([bits, bits.new_zeros(*bits.shape[:-1], event_dim - 2 * CARDS)], -1)


def fit(trainer, objective: str, *, frames: int, iterations: int, n_critic: int, seed: int, points: int,
        codes: str = "shift", overrides: tuple[str, ...] = (), pretrain_codes: str | None = None,
        pretrain_iterations: int = 0) -> dict:
    """One fit of a fresh P̄ on ``codes`` (:func:`card_codes`), built from the trainer's config with ``overrides``;
    returns its accuracy curve.

    With ``pretrain_codes``, P̄ and its critic first fit those codes for ``pretrain_iterations`` (same objective,
    same optimizers), and the curve, measured on ``codes``, starts when the codes change: how a P̄ trained on one
    code follows an encoder that re-codes the cards, as a WBU encoder does during training.
    """
    with initialize_config_dir(config_dir=str(trainer.CONFIG_DIR), version_base=None):
        cfg = compose(config_name="wbu_popgym", overrides=["env=repeat_previous", *overrides])
    torch.manual_seed(seed)
    env = TransformedEnv(trainer.make_base_env(cfg, num_envs=16, seed=seed), InitTracker())
    wae = trainer.build_agent(cfg, env).wae_loss.wae_mdp
    data = env.rollout(frames // 16, break_when_any_done=False).reshape(-1)

    def coded(name: str) -> tuple[torch.Tensor, torch.Tensor]:
        return (wae.with_reset_bit(card_codes(data["state"], wae.event_dim, codes=name), 0.0),
                card_codes(data["next", "state"], wae.event_dim, codes=name))

    z, z_next = coded(codes)
    action = wae.one_hot(data["action"], data.batch_size)
    train, held = slice(0, len(z) - HELD_OUT), slice(len(z) - HELD_OUT, len(z))
    critic = LipschitzCritic(wae.event_dim, context_dim=wae.latent_dim + wae.num_actions, hidden=tuple(cfg.model.hidden))
    critic_optimizer = torch.optim.Adam(critic.parameters(), lr=float(cfg.wae.lr_max))
    optimizer = torch.optim.Adam(wae.transition.parameters(), lr=float(cfg.wae.lr_min))
    penalty = float(cfg.wae.gradient_penalty_coef)
    # WAEMDPLoss weighs the transition Wasserstein by α_P and the likelihood term by β: here P̄'s Wasserstein has
    # weight 1, so the likelihood gets β / α_P
    likelihood_weight = float(cfg.wae.transition_likelihood_coef) / float(cfg.wae.transition_coef)

    def accuracy(iteration: int) -> dict:
        with torch.random.fork_rng(), torch.no_grad():
            distribution = wae.transition_distribution(z[held], action[held])
            predicted = distribution.sample_hard((8,))
            logits = distribution.logits(z_next[held])
        right = (predicted == z_next[held]).float().mean((0, 1))
        shifted = right[: 2 * CARDS - 2]
        point = {"iteration": iteration, "shifted": float(shifted.mean()),
                 "new_card": float(right[2 * CARDS - 2: 2 * CARDS].mean()), "constant": float(right[2 * CARDS:].mean()),
                 "shifted_abs_logit": float(logits[:, : 2 * CARDS - 2].abs().mean())}
        if codes == "recoded":  # a card's first bit is copied as it moves a slot, its second exclusive-ored
            point.update(copied=float(shifted[0::2].mean()), xor=float(shifted[1::2].mean()),
                         xor_by_bit=[round(float(v), 4) for v in shifted[1::2]])
        return point

    def step(iteration: int, z: torch.Tensor, z_next: torch.Tensor) -> None:
        rows = torch.randint(train.stop, (int(cfg.wae.batch_size),))
        context = torch.cat([z[rows], action[rows]], -1)
        distribution = wae.transition_distribution(z[rows], action[rows])
        if objective == "likelihood":
            loss = -distribution.log_prob_hard(z_next[rows]).mean()
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
            return
        fake = distribution.rsample()
        real = z_next[rows]
        critic_loss = -(critic(real, context) - critic(fake.detach(), context)).mean()
        critic_loss = critic_loss + penalty * gradient_penalty(critic, real, fake, context)
        critic_optimizer.zero_grad()
        optimizer.zero_grad()
        step_model = iteration % n_critic == 0
        total = critic_loss
        if step_model:  # P̄ raises the frozen critic at its samples
            total = total - call_with_detached_parameters(critic, fake, context).mean()
            if likelihood_weight > 0:
                total = total - likelihood_weight * distribution.log_prob_hard(real).mean()
        total.backward()
        critic_optimizer.step()
        if step_model:
            optimizer.step()

    began = time.perf_counter()
    if pretrain_codes is not None:
        first, first_next = coded(pretrain_codes)
        for iteration in range(1, pretrain_iterations + 1):
            step(iteration, first, first_next)
    pretrain_seconds, began = time.perf_counter() - began, time.perf_counter()
    curve = [accuracy(0)]
    for iteration in range(1, iterations + 1):
        step(iteration, z, z_next)
        if iteration % max(1, iterations // points) == 0:
            curve.append(accuracy(iteration))
    return {"objective": objective, "codes": codes, "iterations": iterations,
            "pretrain_codes": pretrain_codes, "pretrain_iterations": pretrain_iterations if pretrain_codes else 0,
            "n_critic": n_critic if objective != "likelihood" else 1, "curve": curve,
            "seconds": time.perf_counter() - began, "pretrain_seconds": pretrain_seconds}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--iterations", type=int, default=10_000)
    parser.add_argument("--likelihood-iterations", type=int, default=2_000)
    parser.add_argument("--n-critic", type=int, default=5)
    parser.add_argument("--frames", type=int, default=20_000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--codes", choices=CODES, default="shift")
    parser.add_argument("--pretrain-codes", choices=CODES, default=None,
                        help="fit these codes first (--pretrain-iterations; the likelihood fit 1/n_critic of them, "
                        "the same number of P̄ steps), then switch to --codes")
    parser.add_argument("--pretrain-iterations", type=int, default=20_000)
    parser.add_argument("--overrides", nargs="*", default=[], help="trainer config overrides, e.g. "
                        "wae.transition_logit_clip=7")
    parser.add_argument("--output", type=Path, default=None,
                        help="defaults to bench/results/wae_transition_oracle[_recoded].json")
    args = parser.parse_args()
    torch.set_num_threads(1)
    trainer = load_trainer()
    load_before = os.getloadavg()[0]
    name = "wae_transition_oracle" + ("" if args.codes == "shift" else "_recoded")
    if args.pretrain_codes:
        name += f"_after_{args.pretrain_codes}"
    output = args.output or RESULTS / f"{name}.json"
    common = {"frames": args.frames, "seed": args.seed, "points": 10, "codes": args.codes,
              "overrides": tuple(args.overrides), "pretrain_codes": args.pretrain_codes}
    runs = [
        fit(trainer, "wasserstein", iterations=args.iterations, n_critic=args.n_critic,
            pretrain_iterations=args.pretrain_iterations, **common),
        fit(trainer, "likelihood", iterations=args.likelihood_iterations, n_critic=1,
            pretrain_iterations=args.pretrain_iterations // args.n_critic, **common),
    ]
    machine = machine_description()
    report = {"frames": args.frames, "seed": args.seed, "codes": args.codes, "overrides": args.overrides,
              "pretrain_codes": args.pretrain_codes,
              "machine": machine,
              "load_average": [load_before, os.getloadavg()[0]], "runs": runs}
    lines = [
        "# P̄ on known codes: can the latent transition learn RepeatPrevious' dynamics?",
        "",
        f"`python bench/wae_transition_oracle.py --iterations {args.iterations} --n-critic {args.n_critic} "
        f"--codes {args.codes}"
        + (f" --pretrain-codes {args.pretrain_codes} --pretrain-iterations {args.pretrain_iterations}"
           if args.pretrain_codes else "")
        + "".join(f" {o}" for o in (["--overrides", *args.overrides] if args.overrides else []))
        + (f" --output {args.output}" if args.output else "")
        + f"` — {machine}; load average {load_before:.2f} before, "
        f"{report['load_average'][1]:.2f} after; {args.frames:,} random-policy transitions, seed {args.seed}. "
        "Codes by hand: 2 bits per card"
        + (" ((hi, hi ⊕ lo) on odd slots: a card moving a slot copies one bit and exclusive-ors the other)"
           if args.codes == "recoded" else "") + ", 3 constant bits. "
        "Share of correct bits of hard P̄ samples on 512 held-out transitions (ideal: shifted and constant 1.0, "
        "new card 0.5); |logit|: P̄'s mean absolute logit on the shifted bits (teacher-forced)."
        + (f" P̄ first fitted the `{args.pretrain_codes}` codes ({args.pretrain_iterations:,} iterations; the "
           "likelihood fit the same number of P̄ steps); the iterations count from the switch." if args.pretrain_codes
           else ""),
        "",
    ]
    groups = ["shifted", *(("copied", "xor") if args.codes == "recoded" else ()), "new_card", "constant"]
    for run in runs:
        steps = "P̄ steps every " + (f"{run['n_critic']}-th iteration" if run["n_critic"] > 1 else "iteration")
        seconds = f"{run['seconds']:.0f} s" + (f" after {run['pretrain_seconds']:.0f} s of pretraining"
                                              if run["pretrain_iterations"] else "")
        lines += [f"## {run['objective']} ({steps}, {seconds})", "",
                  "| iteration | " + " | ".join(g.replace("_", " ") + " bits" for g in groups) + " | \\|logit\\| |",
                  "|---|" + "---|" * (len(groups) + 1)]
        lines += [f"| {p['iteration']} | " + " | ".join(f"{p[g]:.3f}" for g in groups)
                  + f" | {p['shifted_abs_logit']:.1f} |" for p in run["curve"]]
        if args.codes == "recoded":  # a bit stuck at 0.75 has learned a monotone stand-in for its exclusive or
            lines += ["", "Exclusive-or bits one by one at the end: "
                      + ", ".join(f"{v:.2f}" for v in run["curve"][-1]["xor_by_bit"])]
        lines.append("")
    print(write_report(output, report, lines))


if __name__ == "__main__":
    main()
