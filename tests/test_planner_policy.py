"""PlannerPolicy in TorchRL rollouts and collectors on TabularPOMDPEnv + StateRequest + ExactBelief."""

from __future__ import annotations

import pytest
import torch
from planner_reference import SAFETY_NET_S
from torchrl.collectors import Collector
from torchrl.envs import TransformedEnv

from torchrl_statebelief.envs import TabularPOMDPEnv
from torchrl_statebelief.planning import AEMS, AEMSSR, POMCP, PlannerPolicy, blind, fib_sr
from torchrl_statebelief.pomdp import TabularPOMDP
from torchrl_statebelief.transforms import ExactBelief, StateRequest

# Two states that reshuffle at random, seen through a noisy sensor; each state pays a different action.
POMDP = TabularPOMDP(
    torch.full((2, 2, 2), 0.5),
    torch.tensor([[[0.7, 0.3], [0.3, 0.7]]] * 2),
    [[1.0, -1.0], [-1.0, 1.0]],
    0.5,
    [0.5, 0.5],
)


def _env(cost: float, *, num_envs: int = 3, state_format: str = "index", seed: int = 0):
    base = TabularPOMDPEnv(
        POMDP, num_envs=num_envs, state_format=state_format, reset_observation=0, seed=seed
    )
    return TransformedEnv(TransformedEnv(base, StateRequest(cost)), ExactBelief(POMDP), auto_unwrap=False)


def _planner(kind: str, cost: float):
    """A planner bounded by expansions (POMCP: simulations), not time: about what 0.02 s gave each
    unloaded (AEMS-SR closes its gap first); the time budget is a safety net, so a rollout is the same
    on any machine."""
    if kind == "pomcp":
        return POMCP(POMDP, cost, time_budget=SAFETY_NET_S, max_expansions=300, horizon=12, seed=0)
    cls, limit = (AEMSSR, 2000) if kind == "aems_sr" else (AEMS, 150)
    return cls(
        POMDP,
        cost,
        lower=blind(POMDP),
        upper=fib_sr(POMDP, cost),
        time_budget=SAFETY_NET_S,
        max_expansions=limit,
    )


@pytest.mark.parametrize("kind", ["aems_sr", "aems", "pomcp"])
@pytest.mark.parametrize("state_format", ["index", "one_hot"])
def test_cheap_requests_are_bought_and_acted_on(kind, state_format):
    env = _env(0.05, state_format=state_format)
    rollout = env.rollout(8, PlannerPolicy(_planner(kind, 0.05)))
    phase = rollout["phase"][..., 0]
    assert (phase[:, ::2] == 0).all() and (phase[:, 1::2] == 1).all()
    assert (rollout["request_state"][:, ::2] == 1).all()  # worth 1 - 0.05 per step against ≤ 0.4 blind
    state = rollout["state"] if state_format == "index" else rollout["state"].argmax(-1)
    acted = rollout["action"][:, 1::2]
    assert (acted == state[:, 1::2]).all()  # the revealed state's rewarding action
    assert (rollout["next", "reward"][:, 1::2] == 1.0).all()


def test_expensive_requests_are_declined():
    env = _env(5.0)
    policy = PlannerPolicy(_planner("aems_sr", 5.0), record=True)
    rollout = env.rollout(6, policy)
    assert (rollout["request_state"] == 0).all()
    assert not rollout["next", "state_revealed"].any()
    assert len(policy.results) == 3 * 3  # one search per env per request decision


def test_runs_in_a_collector():
    env = _env(0.05, num_envs=2)
    policy = PlannerPolicy(_planner("aems_sr", 0.05))
    collector = Collector(
        env, policy, frames_per_batch=8, total_frames=16, auto_register_policy_transforms=False
    )
    batches = list(collector)
    collector.shutdown()
    assert len(batches) == 2
    for batch in batches:
        assert batch["request_state"].shape == batch["action"].shape == batch["phase"][..., 0].shape
        assert ((batch["next", "reward"] >= -1.0) & (batch["next", "reward"] <= 1.0)).all()


def test_needs_the_belief_and_the_phase():
    env = TabularPOMDPEnv(POMDP, num_envs=1, seed=0)
    with pytest.raises(KeyError, match="state_belief"):
        PlannerPolicy(_planner("aems_sr", 0.1))(env.reset())
    env = TransformedEnv(TabularPOMDPEnv(POMDP, num_envs=1, seed=0), ExactBelief(POMDP, state_request=False))
    with pytest.raises(KeyError, match="phase"):
        PlannerPolicy(_planner("aems_sr", 0.1))(env.reset())
