"""Speed of WBU's two updates at the authors' batch sizes, on RepeatPrevious-sized inputs.

    python -m bench.wbu_speed [--repeats 30]

Sizes (the authors' RepeatPrevious settings, [WBU code]): observation one-hot 4, 4 actions, 20 latent bits
(incl. the reset bit),
every MLP and MADE [128, 128], sub-belief 128, Φ^sub [128]; the state is taken as an 8-float
vector (RepeatPrevious's state is small; its exact layout does not change the cost much).

* ``wae_update``: one WAE-MDP iteration on a batch of 256 transitions — forward of
  ``WAEMDPLoss``, one backward, a critic step and a model step (the worst case of the
  ``n_critic`` schedule; ``wae_critic_only`` is the other iterations).
* ``belief_a2c_update``: one belief + A2C iteration on 16 envs × 4 steps — ``BeliefLoss``
  (K = 16 samples of b̄_t, regularizers on) and TorchRL's ``A2CLoss`` (policy and value MLPs
  [128] on ``"sub_belief"``, GAE λ = 1), one backward, three optimizer steps.
* ``belief_transform_step``: one ``BeliefTransform`` update of 16 envs (collection overhead).

One torch thread; median of ``--repeats`` timed calls after warm-up. Prints a table and writes
``bench/results/wbu_speed.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import time
from pathlib import Path

import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.data import Categorical
from torchrl.modules import ProbabilisticActor, ValueOperator
from torchrl.objectives import A2CLoss
from torchrl.objectives.value import GAE

from torchrl_statebelief.modules import WAEMDP, BeliefUpdater
from torchrl_statebelief.objectives import BeliefLoss, WAEMDPLoss

OBS, STATE, ACTIONS, BITS, WAE_BATCH, ENVS, STEPS = 4, 8, 4, 20, 256, 16, 4


def _timed(fn, repeats: int, warmup: int = 3) -> dict[str, float]:
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return {"median_ms": 1e3 * statistics.median(times), "min_ms": 1e3 * min(times), "repeats": repeats}


def _transitions(n: int) -> TensorDict:
    obs = torch.nn.functional.one_hot(torch.randint(OBS, (n,)), OBS).float()
    next_obs = torch.nn.functional.one_hot(torch.randint(OBS, (n,)), OBS).float()
    return TensorDict(
        {
            "state": torch.randn(n, STATE),
            "observation": obs,
            "action": torch.randint(ACTIONS, (n,)),
            "is_init": torch.rand(n, 1) < 0.05,
            "next": {"state": torch.randn(n, STATE), "observation": next_obs, "reward": torch.randn(n, 1)},
        },
        [n],
    )


def _wae_rows(repeats: int) -> tuple[list[dict], WAEMDP]:
    """``wae_update`` and ``wae_critic_only`` (one WAE-MDP iteration on 256 transitions, with and without the
    model step), and the WAE-MDP they trained."""
    wae = WAEMDP(STATE, OBS, ACTIONS, BITS, activation=nn.ELU)
    wae_loss = WAEMDPLoss(wae)
    opt_min = torch.optim.Adam(wae_loss.minimizer_parameters(), lr=3e-4)
    opt_max = torch.optim.Adam(wae_loss.maximizer_parameters(), lr=1e-3)
    batch = _transitions(WAE_BATCH)

    def wae_update(step_model: bool = True) -> None:
        out = wae_loss(batch)
        opt_min.zero_grad()
        opt_max.zero_grad()
        objective = WAEMDPLoss.maximizer_objective(out)
        if step_model:
            objective = objective + WAEMDPLoss.minimizer_objective(out)
        objective.backward()
        opt_max.step()
        if step_model:
            opt_min.step()

    return [
        {"update": "wae_update", "batch": f"{WAE_BATCH} transitions", **_timed(wae_update, repeats)},
        {
            "update": "wae_critic_only",
            "batch": f"{WAE_BATCH} transitions",
            **_timed(lambda: wae_update(False), repeats),
        },
    ], wae


def _a2c_loss() -> tuple[A2CLoss, ProbabilisticActor]:
    """TorchRL's ``A2CLoss`` (policy and value MLPs [128] on ``"sub_belief"``, GAE λ = 1) and its actor."""
    actor = ProbabilisticActor(
        TensorDictModule(
            nn.Sequential(nn.Linear(128, 128), nn.ELU(), nn.Linear(128, ACTIONS)),
            in_keys=["sub_belief"],
            out_keys=["logits"],
        ),
        in_keys=["logits"],
        distribution_class=torch.distributions.Categorical,
        spec=Categorical(ACTIONS),
        return_log_prob=True,
    )
    critic = ValueOperator(
        nn.Sequential(nn.Linear(128, 128), nn.ELU(), nn.Linear(128, 1)), in_keys=["sub_belief"]
    )
    a2c = A2CLoss(actor, critic, entropy_coeff=1e-3, critic_coeff=0.5)
    a2c.make_value_estimator(GAE, gamma=0.99, lmbda=1.0, value_network=critic)
    return a2c, actor


def _belief_rollout(updater: BeliefUpdater, actor: ProbabilisticActor) -> TensorDict:
    """A ``[16 envs, 4 steps]`` rollout with the updater's sub-beliefs and the actor's log-probabilities."""
    rollout = _transitions(ENVS * STEPS).reshape(ENVS, STEPS)
    with torch.no_grad():
        beta = updater.reset(rollout["observation"][:, 0])
        betas, nexts = [], []
        for t in range(STEPS):
            nxt = updater(beta, rollout["action"][:, t], rollout["next", "observation"][:, t])
            betas.append(beta)
            nexts.append(nxt)
            beta = nxt
    rollout["sub_belief"] = torch.stack(betas, 1)
    rollout["next", "sub_belief"] = torch.stack(nexts, 1)
    rollout["next", "done"] = torch.zeros(ENVS, STEPS, 1, dtype=torch.bool)
    rollout["next", "terminated"] = torch.zeros(ENVS, STEPS, 1, dtype=torch.bool)
    with torch.no_grad():
        actor(rollout)
    return rollout


def _belief_rows(wae: WAEMDP, repeats: int) -> list[dict]:
    """``belief_a2c_update`` (belief loss + A2C, one backward, three optimizer steps) and
    ``belief_transform_step`` (one ``BeliefTransform`` update of 16 envs)."""
    updater = BeliefUpdater(OBS, ACTIONS, wae.event_dim, temperature=0.67)
    belief_loss = BeliefLoss(updater, wae, num_previous_samples=16)
    a2c, actor = _a2c_loss()
    optimizers = (
        torch.optim.Adam(belief_loss.minimizer_parameters(), lr=1e-4),
        torch.optim.Adam(belief_loss.maximizer_parameters(), lr=1e-4),
        torch.optim.Adam(a2c.parameters(), lr=1e-4),
    )
    rollout = _belief_rollout(updater, actor)

    def belief_a2c_update() -> None:
        out = belief_loss(rollout)
        a2c_out = a2c(rollout.clone(False).exclude("advantage", "value_target", "state_value"))
        total = (
            BeliefLoss.minimizer_objective(out)
            + out["loss_critic"]
            + a2c_out["loss_objective"]
            + a2c_out["loss_critic"]
            + a2c_out["loss_entropy"]
        )
        for opt in optimizers:
            opt.zero_grad()
        total.backward()
        nn.utils.clip_grad_norm_(a2c.parameters(), 10.0)
        for opt in optimizers:
            opt.step()

    step_beta = rollout["sub_belief"][:, 0]
    step_action = rollout["action"][:, 0]
    step_obs = rollout["next", "observation"][:, 0]

    def transform_step() -> None:
        with torch.no_grad():
            updater(step_beta, step_action, step_obs)

    return [
        {
            "update": "belief_a2c_update",
            "batch": f"{ENVS} envs x {STEPS} steps",
            **_timed(belief_a2c_update, repeats),
        },
        {"update": "belief_transform_step", "batch": f"{ENVS} envs", **_timed(transform_step, 10 * repeats)},
    ]


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--repeats", type=int, default=30)
    parser.add_argument("--output", type=Path, default=Path(__file__).parent / "results" / "wbu_speed.json")
    args = parser.parse_args()
    torch.set_num_threads(1)
    torch.manual_seed(0)

    wae_rows, wae = _wae_rows(args.repeats)
    rows = [*wae_rows, *_belief_rows(wae, args.repeats)]
    print(f"{'update':<24} {'batch':<20} {'median ms':>10} {'min ms':>9}")
    for row in rows:
        print(f"{row['update']:<24} {row['batch']:<20} {row['median_ms']:>10.2f} {row['min_ms']:>9.2f}")
    result = {
        "rows": rows,
        "sizes": {"observation": OBS, "state": STATE, "actions": ACTIONS, "latent_bits": BITS, "hidden": 128},
        "machine": {
            "platform": platform.platform(),
            "processor": platform.processor(),
            "cpus": os.cpu_count(),
            "torch": torch.__version__,
            "threads": torch.get_num_threads(),
        },
    }
    args.output.parent.mkdir(parents=True, exist_ok=True)
    args.output.write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {args.output}")


if __name__ == "__main__":
    main()
