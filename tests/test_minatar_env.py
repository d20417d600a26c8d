"""POMinAtarEnv: specs, the reduced channels against the full state, masking noise by probability, limits."""

from __future__ import annotations

import pytest
import torch
from torchrl.envs.utils import check_env_specs

pytest.importorskip("minatar")

from torchrl_statebelief.envs.minatar_env import POMinAtarEnv

pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning", "ignore::UserWarning")
CANNON, ALIEN, LEFT, RIGHT, FRIENDLY, ENEMY = range(6)


def _grids(td):
    n, t = td.batch_size
    return td["next", "observation"].reshape(n, t, 10, 10, 3), td["next", "state"].reshape(
        n, t, 10, 10, 6
    ).bool()


@pytest.mark.parametrize("noisy", [False, True])
def test_specs_match_outputs(noisy):
    env = POMinAtarEnv(num_envs=2, noisy=noisy, seed=0)
    check_env_specs(env, seed=0)
    assert (env.observation_dim, env.state_dim, env.num_actions) == (300, 600, 6)
    assert POMinAtarEnv(minimal_action_set=True, seed=0).num_actions == 4


def test_directions_dropped_and_bullets_merged():
    td = POMinAtarEnv(num_envs=4, seed=0).rollout(200, break_when_any_done=False)
    obs, state = _grids(td)
    assert torch.equal(obs[..., 0].bool(), state[..., CANNON])
    assert torch.equal(obs[..., 1].bool(), state[..., ALIEN])
    assert torch.equal(obs[..., 2].bool(), state[..., FRIENDLY] | state[..., ENEMY])
    # the full state keeps what the observation hides: the swarm's direction, and which bullet is whose
    assert state[..., LEFT].any() and state[..., RIGHT].any() and state[..., ENEMY].any()
    assert torch.equal(state[..., LEFT] | state[..., RIGHT], state[..., ALIEN])


def test_noise_masks_have_the_stated_probabilities():
    td = POMinAtarEnv(num_envs=8, noisy=True, seed=3).rollout(400, break_when_any_done=False)
    obs, state = _grids(td)
    block = torch.zeros(10, 10, dtype=torch.bool)
    block[0:4, 2:8] = True
    alien, shown = state[..., ALIEN], obs[..., 1].bool()
    assert not (shown & ~alien).any()  # noise only hides
    inside = shown[alien & block].float().mean().item()
    assert abs(inside - 0.8) < 0.03, inside
    assert shown[alien & ~block].all()  # outside the block: always shown
    enemy_only = state[..., ENEMY] & ~state[..., FRIENDLY]
    bullet_shown = obs[..., 2].bool()[enemy_only].float().mean().item()
    assert enemy_only.sum() > 300 and abs(bullet_shown - 2 / 3) < 0.06, bullet_shown
    assert obs[..., 2].bool()[state[..., FRIENDLY]].all() and torch.equal(
        obs[..., 0].bool(), state[..., CANNON]
    )


def test_time_limit_truncates():
    td = POMinAtarEnv(num_envs=2, max_episode_steps=15, sticky_action_prob=0.0, seed=0).rollout(
        15,
        lambda td: td.set("action", torch.zeros(2, dtype=torch.long)),  # "no-op": survives 15 steps
    )
    assert td["next", "truncated"][:, -1].all() and not td["next", "terminated"].any()
    assert POMinAtarEnv(seed=0).max_episode_steps == 1000


def test_seeded_noise_is_reproducible():
    fire = lambda td: td.set("action", torch.full((2,), 5))  # noqa: E731  (rand_action would use torch's RNG)
    a = POMinAtarEnv(num_envs=2, noisy=True, seed=4).rollout(50, fire)
    b = POMinAtarEnv(num_envs=2, noisy=True, seed=4).rollout(50, fire)
    c = POMinAtarEnv(num_envs=2, noisy=True, seed=5).rollout(50, fire)
    assert torch.equal(a["observation"], b["observation"]) and torch.equal(a["state"], b["state"])
    assert not torch.equal(a["observation"], c["observation"])


def test_bad_options_are_refused():
    with pytest.raises(ValueError, match="alien_keep_prob"):
        POMinAtarEnv(alien_keep_prob=1.5)
    with pytest.raises(ValueError, match="alien_noise_rows"):
        POMinAtarEnv(alien_noise_rows=(3, 11))
