"""TabularPOMDPEnv: specs, seeding, sampling that follows the model, resets, truncation, partial steps."""

from __future__ import annotations

import time

import numpy as np
import pytest
import torch
from torchrl.envs.utils import check_env_specs, step_mdp

from torchrl_statebelief import keys
from torchrl_statebelief.envs import TabularPOMDPEnv
from torchrl_statebelief.pomdp import TabularPOMDP, domains


def random_pomdp(
    seed: int,
    num_states: int = 4,
    num_actions: int = 3,
    num_observations: int = 3,
    *,
    terminal: bool = False,
    sparsity: float = 0.4,
) -> TabularPOMDP:
    """A random tiny POMDP with some zero entries (so that impossible events exist)."""
    rng = np.random.default_rng(seed)

    def rows(*shape: int) -> np.ndarray:
        values = rng.random(shape) * (rng.random(shape) > sparsity)
        values[..., 0] += values.sum(-1) == 0  # keep every row a distribution
        return values / values.sum(-1, keepdims=True)

    transition = rows(num_actions, num_states, num_states)
    observation = rows(num_actions, num_states, num_observations)
    reward = rng.integers(-3, 4, size=(num_states, num_actions)).astype(float)
    initial = rows(num_states)
    mask = None
    if terminal:
        mask = np.zeros(num_states, dtype=bool)
        mask[-1] = True
        transition[:, -1] = 0.0
        transition[:, -1, -1] = 1.0
        reward[-1] = 0.0
        initial[-1] = 0.0
        initial /= initial.sum()
    return TabularPOMDP(transition, observation, reward, 0.9, initial, mask)


def swap_pomdp() -> TabularPOMDP:
    """Two states that swap deterministically; the observation is the state; R = +1 / -1."""
    transition = torch.tensor([[[0.0, 1.0], [1.0, 0.0]]])
    return TabularPOMDP(transition, torch.eye(2)[None], [[1.0], [-1.0]], 0.9, [1.0, 0.0])


class ReplayPolicy:
    """Writes pre-drawn actions, one ``[B]`` row per call (deterministic across envs)."""

    def __init__(self, actions: torch.Tensor, key=keys.ACTION):
        self.actions, self.key, self.calls = actions, key, 0

    def __call__(self, td):
        td.set(self.key, self.actions[self.calls].clone())
        self.calls += 1
        return td


@pytest.mark.parametrize("fmt", ["index", "one_hot"])
@pytest.mark.parametrize("num_envs", [1, 4])
def test_check_env_specs(fmt, num_envs):
    env = TabularPOMDPEnv(
        domains.tag(), num_envs=num_envs, state_format=fmt, observation_format=fmt, max_steps=3, seed=0
    )
    check_env_specs(env, break_when_any_done="both")
    td = env.reset()
    assert td[keys.STATE].shape == ((num_envs,) if fmt == "index" else (num_envs, 842))
    assert td[keys.OBSERVATION].shape == ((num_envs,) if fmt == "index" else (num_envs, 30))
    assert env.full_reward_spec[keys.REWARD].dtype == torch.float32


def test_mixed_formats_and_one_hot_content():
    pomdp = random_pomdp(0)
    env = TabularPOMDPEnv(pomdp, num_envs=5, state_format="one_hot", observation_format="index", seed=1)
    check_env_specs(env)
    rollout = env.rollout(6)
    state = rollout[keys.STATE]
    assert state.dtype == torch.float32 and bool((state.sum(-1) == 1).all())
    assert rollout[keys.OBSERVATION].dtype == torch.int64


def test_same_seed_same_rollout_and_set_seed_replays():
    pomdp = random_pomdp(1, terminal=True)
    actions = torch.randint(0, 3, (30, 4), generator=torch.Generator().manual_seed(0))

    def run(env):
        return env.rollout(30, policy=ReplayPolicy(actions), break_when_any_done=False)

    first = run(TabularPOMDPEnv(pomdp, num_envs=4, max_steps=7, seed=5))
    second = run(TabularPOMDPEnv(pomdp, num_envs=4, max_steps=7, seed=5))
    other = run(TabularPOMDPEnv(pomdp, num_envs=4, max_steps=7, seed=6))
    assert (first == second).all()
    assert not (first[keys.STATE] == other[keys.STATE]).all()

    env = TabularPOMDPEnv(pomdp, num_envs=4, max_steps=7, seed=0)
    env.set_seed(5)
    assert (run(env) == first).all()


def test_seed_none_follows_torch_manual_seed():
    pomdp = random_pomdp(2)
    torch.manual_seed(3)
    first = TabularPOMDPEnv(pomdp, num_envs=8).rollout(5)
    torch.manual_seed(3)
    second = TabularPOMDPEnv(pomdp, num_envs=8).rollout(5)
    assert (first == second).all()


def _within(counts: torch.Tensor, probabilities: torch.Tensor, total: int) -> None:
    """Empirical frequencies within 5 standard deviations of the model's probabilities."""
    frequencies = counts.double() / total
    sigma = (probabilities * (1 - probabilities) / total).sqrt()
    assert bool(((frequencies - probabilities).abs() <= 5 * sigma + 1e-12).all()), (
        frequencies,
        probabilities,
    )
    assert bool((counts[probabilities == 0] == 0).all()), "sampled an event of probability 0"


def test_sampling_follows_the_model():
    pomdp = random_pomdp(3)
    num_envs = 20_000
    env = TabularPOMDPEnv(pomdp, num_envs=num_envs, seed=0)
    td = env.reset()
    start = td[keys.STATE]
    _within(torch.bincount(start, minlength=4), pomdp.initial_belief, num_envs)
    # the sampled reset observation is one of the initial state, as if action 0 had led there
    for s in range(4):
        rows = start == s
        if rows.sum() > 500:
            counts = torch.bincount(td[keys.OBSERVATION][rows], minlength=3)
            _within(counts, pomdp.observation[0, s], int(rows.sum()))

    for action in range(3):
        td = step_mdp(env.step(td.set(keys.ACTION, torch.full((num_envs,), action))), keep_other=True)
    # one more step with a fixed action from the states reached: transition and observation rows
    action = 1
    before = td[keys.STATE].clone()
    out = env.step(td.set(keys.ACTION, torch.full((num_envs,), action)))["next"]
    for s in range(4):
        rows = before == s
        if rows.sum() > 1000:
            _within(
                torch.bincount(out[keys.STATE][rows], minlength=4),
                pomdp.transition[action, s],
                int(rows.sum()),
            )
            assert (out[keys.REWARD][rows] == float(pomdp.reward[s, action])).all()
    for s in range(4):
        rows = out[keys.STATE] == s
        if rows.sum() > 1000:
            counts = torch.bincount(out[keys.OBSERVATION][rows], minlength=3)
            _within(counts, pomdp.observation[action, s], int(rows.sum()))


def test_deterministic_model_rewards_exact_and_truncation():
    env = TabularPOMDPEnv(swap_pomdp(), num_envs=2, max_steps=3, seed=0)
    rollout = env.rollout(7, break_when_any_done=False)
    assert rollout[keys.STATE][0].tolist() == [0, 1, 0, 0, 1, 0, 0]  # auto-reset to state 0 after 3 steps
    assert rollout[keys.OBSERVATION][0].tolist() == rollout[keys.STATE][0].tolist()
    assert rollout["next", keys.REWARD][0, :, 0].tolist() == [1.0, -1.0, 1.0, 1.0, -1.0, 1.0, 1.0]
    truncated = rollout["next", keys.TRUNCATED][0, :, 0].tolist()
    assert truncated == [False, False, True, False, False, True, False]
    assert rollout["next", keys.DONE][0, :, 0].tolist() == truncated
    assert not rollout["next", keys.TERMINATED].any()


def test_terminal_states_terminate_and_auto_reset():
    # state 1 is terminal; from state 0 action 0 reaches it with probability 1
    transition = torch.tensor([[[0.0, 1.0], [0.0, 1.0]]])
    pomdp = TabularPOMDP(transition, torch.ones(1, 2, 1), [[2.0], [0.0]], 0.9, [1.0, 0.0], [False, True])
    env = TabularPOMDPEnv(pomdp, num_envs=3, max_steps=1, seed=0)
    rollout = env.rollout(4, break_when_any_done=False)
    assert rollout["next", keys.TERMINATED].all()
    assert not rollout["next", keys.TRUNCATED].any()  # entering a terminal state is not a truncation
    assert (rollout[keys.STATE] == 0).all() and (rollout["next", keys.STATE] == 1).all()
    assert (rollout["next", keys.REWARD] == 2.0).all()


def test_partial_reset_only_resets_the_masked_envs():
    env = TabularPOMDPEnv(swap_pomdp(), num_envs=3, seed=0)
    td = env.reset()
    td = step_mdp(env.step(td.set(keys.ACTION, torch.zeros(3, dtype=torch.int64))))
    assert td[keys.STATE].tolist() == [1, 1, 1]
    td["_reset"] = torch.tensor([[False], [True], [False]])
    td = env.reset(td)
    assert td[keys.STATE].tolist() == [1, 0, 1]
    assert env._state.tolist() == [1, 0, 1]


def test_partial_step_mask_is_honoured():
    env = TabularPOMDPEnv(swap_pomdp(), num_envs=3, seed=0)
    td = env.reset()
    td.set(keys.ACTION, torch.tensor([0, -1, 0]))  # a masked-out env's action is not read
    td.set("_step", torch.tensor([True, False, True]))
    out = env.step(td)["next"]
    assert out[keys.STATE].tolist() == [1, 0, 1]
    assert out[keys.REWARD][:, 0].tolist() == [1.0, 0.0, 1.0]
    assert env._elapsed.tolist() == [1, 0, 1]


def test_reset_observation_constant():
    pomdp = random_pomdp(4)
    env = TabularPOMDPEnv(pomdp, num_envs=50, reset_observation=2, seed=0)
    assert env.num_observations == pomdp.num_observations == 3
    assert (env.reset()[keys.OBSERVATION] == 2).all()
    check_env_specs(env)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"state_format": "onehot"}, "state_format"),
        ({"observation_format": "dense"}, "observation_format"),
        ({"num_envs": 0}, "num_envs"),
        ({"max_steps": 0}, "max_steps"),
        ({"reset_observation": 3}, "reset_observation=3 is outside"),
        ({"reset_observation": "none"}, "reset_observation"),
    ],
)
def test_bad_arguments(kwargs, match):
    with pytest.raises(ValueError, match=match):
        TabularPOMDPEnv(random_pomdp(0), **kwargs)


def test_out_of_range_action_raises():
    env = TabularPOMDPEnv(random_pomdp(0), num_envs=2, seed=0)
    td = env.reset().set(keys.ACTION, torch.tensor([0, 3]))
    with pytest.raises(ValueError, match=r"action 3 is outside \[0, 3\)"):
        env.step(td)


def test_tag_batched_step_is_vectorised_and_fast():
    env = TabularPOMDPEnv(domains.tag(), num_envs=256, seed=0)
    env.rollout(3)
    start = time.perf_counter()
    rollout = env.rollout(50, break_when_any_done=False)
    assert time.perf_counter() - start < 5.0
    assert rollout.batch_size == (256, 50)
