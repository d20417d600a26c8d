"""POPGymEnv: specs, the privileged state against what the observations imply, seeding, names."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from tensordict import TensorDictBase
from torchrl.envs.utils import check_env_specs

from torchrl_statebelief.envs.privileged_gym import space_features, space_size

pytest.importorskip("popgym")

from torchrl_statebelief.envs.popgym_env import POPGymEnv, available_popgym_envs, register_popgym_env

SUITS, K, DECKS = 4, 8, 2
pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning", "ignore::UserWarning")


@pytest.mark.parametrize(
    "name", ["RepeatPrevious", "PositionOnlyCartPoleEasy", "NoisyPositionOnlyCartPoleEasy"]
)
def test_specs_match_outputs(name):
    env = POPGymEnv(name, num_envs=3, seed=0)
    check_env_specs(env, seed=0)
    td = env.reset()
    assert td["observation"].dtype == td["state"].dtype == torch.float32
    assert td["observation"].shape == (3, env.observation_dim) and td["state"].shape == (3, env.state_dim)


def test_repeat_previous_sizes():
    env = POPGymEnv("RepeatPrevious", num_envs=1, seed=0)
    assert (env.observation_dim, env.state_dim, env.num_actions) == (SUITS, K * SUITS + SUITS, SUITS)
    assert env.episode_limit == 52 * DECKS - 1


def _suits(one_hot: torch.Tensor) -> torch.Tensor:
    return one_hot.reshape(*one_hot.shape[:-1], -1, SUITS).argmax(-1)


def test_repeat_previous_state_is_the_observation_history():
    env = POPGymEnv("RepeatPrevious", num_envs=2, seed=1)
    td = env.rollout(60, break_when_any_done=False)
    observed = td["observation"].argmax(-1)  # [envs, t]: the suit shown at t
    history = _suits(td["state"][..., : K * SUITS])  # [envs, t, K]: the last K suits
    for t in range(K - 1, 60):
        assert torch.equal(history[:, t], observed[:, t - K + 1 : t + 1])
    # the fraction of each suit still in the shoe, from the observations so far
    counts = torch.nn.functional.one_hot(observed, SUITS).cumsum(1).float()
    assert torch.allclose(td["state"][..., K * SUITS :], 1 - counts / (13 * DECKS))


def test_the_state_suffices_for_perfect_play_and_random_play_loses():
    """Acting on the oldest suit of the state (the card shown K-1 steps before the newest) earns 1.0."""
    env = POPGymEnv("RepeatPrevious", num_envs=4, seed=2)

    def oracle(td: TensorDictBase) -> TensorDictBase:
        td["action"] = _suits(td["state"][..., : K * SUITS])[..., 0]
        return td

    td = env.rollout(env.episode_limit, oracle)
    assert td["next", "done"][:, -1].all() and not td["next", "done"][:, :-1].any()
    assert torch.allclose(td["next", "reward"].sum((1, 2)), torch.ones(4))
    random_return = env.rollout(env.episode_limit)["next", "reward"].sum((1, 2))
    assert (random_return < 0).all() and (random_return > -1).all()


def test_cartpole_observation_is_the_position_part_of_the_state():
    env = POPGymEnv("PositionOnlyCartPoleEasy", num_envs=2, seed=0)
    td = env.rollout(30, break_when_any_done=False)
    assert (env.observation_dim, env.state_dim, env.num_actions) == (2, 4, 2)
    assert torch.equal(td["next", "observation"], td["next", "state"][..., [0, 2]])
    noisy = POPGymEnv("NoisyPositionOnlyCartPoleEasy", num_envs=8, seed=0).rollout(
        50, break_when_any_done=False
    )
    noise = noisy["next", "observation"] - noisy["next", "state"][..., [0, 2]]
    assert 0.08 < noise[..., 0].std().item() < 0.12  # sigma 0.1 on x (theta is clipped to its bounds)


def test_seeding_is_reproducible_and_per_copy():
    a = POPGymEnv("RepeatPrevious", num_envs=3, seed=5).rollout(20)
    b = POPGymEnv("RepeatPrevious", num_envs=3, seed=5).rollout(20)
    c = POPGymEnv("RepeatPrevious", num_envs=3, seed=6).rollout(20)
    assert torch.equal(a["observation"], b["observation"])
    assert not torch.equal(a["observation"], c["observation"])
    assert not torch.equal(a["observation"][0], a["observation"][1])  # copies differ


def test_partial_reset_resets_only_the_masked_copies():
    env = POPGymEnv("PositionOnlyCartPoleEasy", num_envs=3, seed=0)
    td = env.reset()
    td["action"] = torch.ones(3, dtype=torch.long)
    for _ in range(5):
        td = env.step(td)["next"].clone().set("action", torch.ones(3, dtype=torch.long))
    before = env._state.copy()
    env.reset(td.set("_reset", torch.tensor([[True], [False], [False]])))
    assert np.array_equal(env._state[1:], before[1:]) and not np.array_equal(env._state[0], before[0])


def test_unknown_name_and_registration():
    with pytest.raises(ValueError, match="RepeatPrevious"):
        POPGymEnv("RepeatPreviouss")
    assert {"RepeatPrevious", "PositionOnlyCartPoleEasy", "NoisyPositionOnlyCartPoleEasy"} <= set(
        available_popgym_envs()
    )
    assert POPGymEnv("RepeatFirstEasy", seed=0).num_actions == SUITS  # any popgym.envs class
    with pytest.raises(ValueError, match="already registered"):
        register_popgym_env("RepeatPrevious", lambda: None)


def test_action_out_of_range_is_refused():
    env = POPGymEnv("RepeatPrevious", num_envs=2, seed=0)
    td = env.reset().set("action", torch.tensor([0, 7]))
    with pytest.raises(ValueError, match="action 7 of env 1"):
        env._step(td)


def test_space_features_round_trip():
    from gymnasium import spaces

    space = spaces.Tuple((spaces.MultiDiscrete([4] * 3), spaces.Box(0, 1, (2,)), spaces.Discrete(5)))
    value = (np.array([3, 0, 2]), np.array([0.25, 0.5], np.float32), 4)
    feats = space_features(space, value)
    assert feats.shape == (space_size(space),) == (19,)
    assert feats[:12].reshape(3, 4).argmax(-1).tolist() == [3, 0, 2] and feats[14:].argmax() == 4
    with pytest.raises(TypeError, match="unsupported"):
        space_size(spaces.Text(5))
