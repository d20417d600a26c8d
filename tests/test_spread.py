"""POSpreadEnv: specs, world size, MPE dynamics, hand-computed rewards, visibility, seeding, batching."""

from __future__ import annotations

import math

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import check_env_specs

from torchrl_statebelief import keys
from torchrl_statebelief.envs.spread import POSpreadEnv


def place(env: POSpreadEnv, agents, landmarks, velocities=None) -> TensorDict:
    """Resets every env of the batch to the given positions (lists of (x, y)), via set_state."""
    n = env.n_agents
    agents = torch.as_tensor(agents, dtype=torch.float32).reshape(-1, n, 2)
    landmarks = torch.as_tensor(landmarks, dtype=torch.float32).reshape(-1, n, 2)
    velocities = (
        torch.zeros_like(agents) if velocities is None else torch.as_tensor(velocities).reshape(-1, n, 2)
    )
    state = torch.cat([agents.flatten(1), velocities.float().flatten(1), landmarks.flatten(1)], -1)
    state = state.expand(env.batch_size[0], -1)
    return env.reset(TensorDict({keys.STATE: state}, env.batch_size), set_state=True)


def step(env: POSpreadEnv, td: TensorDict, action) -> TensorDict:
    td[keys.AGENT_ACTION] = torch.as_tensor(action).reshape(env.batch_size[0], env.n_agents)
    return env.step(td)["next"]


@pytest.mark.parametrize("n_agents", [3, 6, 9])
@pytest.mark.parametrize("num_envs", [1, 4])
def test_check_env_specs_and_shapes(n_agents, num_envs):
    env = POSpreadEnv(n_agents=n_agents, obs_radius=1.0, num_envs=num_envs, seed=0)
    check_env_specs(env)
    td = env.reset()
    assert td[keys.AGENT_OBSERVATION].shape == (num_envs, n_agents, 4 + 3 * n_agents + 3 * (n_agents - 1))
    assert td[keys.AGENT_ACTION_MASK].shape == (num_envs, n_agents, 5) and td[keys.AGENT_ACTION_MASK].all()
    assert td[keys.STATE].shape == (num_envs, 6 * n_agents)
    assert env.full_action_spec[keys.AGENT_ACTION].shape == (num_envs, n_agents)
    assert env.full_reward_spec[keys.REWARD].shape == (num_envs, 1)
    assert env.group_map[keys.AGENTS] == [f"agent_{i}" for i in range(n_agents)]


@pytest.mark.parametrize("n_agents", [2, 3, 6, 9])
def test_world_half_width_keeps_the_density(n_agents):
    env = POSpreadEnv(n_agents=n_agents, num_envs=256, seed=0)
    width = math.sqrt(n_agents / 3)
    assert env.world_half_width == pytest.approx(width)
    state = env.reset()[keys.STATE]
    positions = torch.cat([state[:, : 2 * n_agents], state[:, 4 * n_agents :]], -1)
    assert positions.abs().max() <= width and positions.abs().max() > 0.95 * width
    assert (state[:, 2 * n_agents : 4 * n_agents] == 0).all()  # agents start at rest
    # entities per unit area: 2N / (2W)^2 = 3/2, whatever N
    assert 2 * n_agents / (2 * width) ** 2 == pytest.approx(1.5)


def test_the_agent_state_index_reads_each_agents_position_and_velocity():
    env = POSpreadEnv(n_agents=5, num_envs=3, seed=1)
    td = env.reset()
    for _ in range(3):
        td = env.step_and_maybe_reset(env.rand_action(td))[1]
    own = td["state"][:, env.agent_state_index]  # [B, N, (position, velocity)]
    torch.testing.assert_close(
        own[..., [2, 3, 0, 1]], td["agents", "observation"][..., :4]
    )  # (velocity, position)
    assert own[..., 2:].abs().sum() > 0


def test_bad_arguments():
    for kwargs in (
        {"n_agents": 1},
        {"n_agents": 2.0},
        {"obs_radius": -0.1},
        {"obs_radius": float("nan")},
        {"obs_radius": "1"},
        {"num_envs": 0},
        {"max_steps": 0},
        {"max_speed": 0.0},
        {"contact_force": -1.0},
    ):
        with pytest.raises(ValueError):
            POSpreadEnv(**kwargs)
    env = POSpreadEnv()
    td = env.reset()
    td[keys.AGENT_ACTION] = torch.tensor([[0, 5, 0]])
    with pytest.raises(ValueError, match="outside"):
        env.step(td)


def test_hand_computed_reward_with_one_collision_pair():
    env = POSpreadEnv(n_agents=3)
    # agents 0 and 1 overlap (0.2 < 2 x 0.15), agent 2 sits on a landmark
    td = place(env, [[0.0, 0.0], [0.2, 0.0], [1.0, 1.0]], [[0.0, 0.5], [1.0, 1.0], [-1.0, 0.0]])
    out = step(env, td, [0, 0, 0])
    # positions move one step after a force (MPE's order): the reward is on the placed positions.
    # coverage: landmark (0, .5) -> agent 0 at 0.5; (1, 1) -> agent 2 at 0; (-1, 0) -> agent 0 at 1.
    # one colliding pair, counted once: -1 (MPE's local rewards would charge it to both agents)
    assert out[keys.REWARD].item() == pytest.approx(-(0.5 + 0.0 + 1.0) - 1.0, abs=1e-6)
    # three agents on top of each other: three pairs
    td = place(env, [[0.0, 0.0], [0.1, 0.0], [0.0, 0.1]], [[0.0, 0.0], [0.0, 0.0], [0.0, 0.0]])
    out = step(env, td, [0, 0, 0])
    assert out[keys.REWARD].item() == pytest.approx(-(0.0 + 0.0 + 0.0) - 3.0, abs=1e-6)
    # just apart (0.3001 > 0.3): no collision
    td = place(env, [[0.0, 0.0], [0.3001, 0.0], [2.0, 2.0]], [[0.0, 0.0], [0.0, 0.0], [0.0, 0.0]])
    out = step(env, td, [0, 0, 0])
    assert out[keys.REWARD].item() == pytest.approx(-0.0 * 3, abs=1e-6)


def test_mpe_dynamics_by_hand():
    env = POSpreadEnv(n_agents=2, contact_force=100.0)
    td = place(env, [[0.0, 0.0], [2.0, 0.0]], [[5.0, 5.0], [5.0, 5.0]])
    out = step(env, td, [POSpreadEnv.RIGHT, POSpreadEnv.UP])
    state = out[keys.STATE][0]
    # step 1: p unchanged (p += v dt with v = 0), v = 5 x 0.1 = 0.5 along the action
    assert state[:4].tolist() == pytest.approx([0.0, 0.0, 2.0, 0.0])
    assert state[4:8].tolist() == pytest.approx([0.5, 0.0, 0.0, 0.5])
    out = step(env, out, [POSpreadEnv.RIGHT, POSpreadEnv.NO_OP])
    state = out[keys.STATE][0]
    # step 2: p += 0.5 x 0.1; v = 0.5 x 0.75 + 0.5 (pushed) or 0.5 x 0.75 (coasting)
    assert state[:4].tolist() == pytest.approx([0.05, 0.0, 2.0, 0.05])
    assert state[4:8].tolist() == pytest.approx([0.875, 0.0, 0.0, 0.375])
    # own velocity and position lead the observation
    assert out[keys.AGENT_OBSERVATION][0, 0, :4].tolist() == pytest.approx([0.875, 0.0, 0.05, 0.0])
    # overlapping agents are pushed apart by MPE's soft contact: |F| = 100 x 1e-3 softplus(0.1 / 1e-3) = 10
    td = place(env, [[0.0, 0.0], [0.2, 0.0]], [[5.0, 5.0], [5.0, 5.0]])
    state = step(env, td, [0, 0])[keys.STATE][0]
    assert state[4:8].tolist() == pytest.approx([-1.0, 0.0, 1.0, 0.0], abs=1e-5)
    ghost = POSpreadEnv(n_agents=2, contact_force=0.0)
    td = place(ghost, [[0.0, 0.0], [0.2, 0.0]], [[5.0, 5.0], [5.0, 5.0]])
    assert (step(ghost, td, [0, 0])[keys.STATE][0, 4:8] == 0).all()


def test_max_speed_clips_the_velocity():
    env = POSpreadEnv(n_agents=2, max_speed=0.6)
    td = place(env, [[0.0, 0.0], [2.0, 0.0]], [[5.0, 5.0], [5.0, 5.0]])
    for _ in range(5):
        td = step(env, td, [POSpreadEnv.RIGHT, POSpreadEnv.NO_OP])
    assert td[keys.STATE][0, 4].item() == pytest.approx(0.6)


def test_visibility_respects_obs_radius_exactly():
    env = POSpreadEnv(n_agents=3, obs_radius=0.5)
    agents = [[0.0, 0.0], [0.0, -0.5001], [-0.4999, 0.0]]
    landmarks = [[0.4999, 0.0], [0.5001, 0.0], [0.0, 0.5]]  # just inside, just outside, on the radius
    obs = place(env, agents, landmarks)[keys.AGENT_OBSERVATION][0, 0]
    slots = obs[4:].reshape(-1, 3)  # 3 landmark slots, then agents 1 and 2
    assert slots[0].tolist() == pytest.approx([1.0, 0.4999, 0.0])
    assert slots[1].tolist() == [0.0, 0.0, 0.0]
    assert slots[2].tolist() == pytest.approx([1.0, 0.0, 0.5])  # distance == radius: visible
    assert slots[3].tolist() == [0.0, 0.0, 0.0]  # agent 1 just outside
    assert slots[4].tolist() == pytest.approx([1.0, -0.4999, 0.0])  # agent 2 just inside
    # agent 2's view of the others skips itself: agents 0 (0.4999 away) and 1 (0.7070 away)
    other = place(env, agents, landmarks)[keys.AGENT_OBSERVATION][0, 2, 4 + 9 :].reshape(2, 3)
    assert other.flatten().tolist() == pytest.approx([1.0, 0.4999, 0.0, 0.0, 0.0, 0.0])
    # obs_radius=None sees everything, every flag 1
    full = POSpreadEnv(n_agents=3)
    obs = place(full, agents, landmarks)[keys.AGENT_OBSERVATION][0, 0, 4:].reshape(-1, 3)
    assert obs[:, 0].tolist() == [1.0] * 5
    assert obs[1].tolist() == pytest.approx([1.0, 0.5001, 0.0])


def test_state_layout_and_truncation():
    env = POSpreadEnv(n_agents=3, num_envs=2, seed=0)
    rollout = env.rollout(30, break_when_any_done=False)
    truncated = rollout["next", keys.TRUNCATED][..., 0]
    assert truncated[:, 24].all() and int(truncated.sum()) == 2 and not rollout["next", keys.TERMINATED].any()
    state, obs = rollout[keys.STATE], rollout[keys.AGENT_OBSERVATION]
    assert torch.equal(obs[..., 2:4], state[..., :6].reshape(2, 30, 3, 2))  # own position
    assert torch.equal(obs[..., 0:2], state[..., 6:12].reshape(2, 30, 3, 2))  # own velocity
    relative = state[..., 12:].reshape(2, 30, 1, 3, 2) - state[..., :6].reshape(2, 30, 3, 1, 2)
    assert torch.allclose(obs[..., 4:13].reshape(2, 30, 3, 3, 3)[..., 1:], relative)
    assert (state[:, 25, 6:12] == 0).all()  # the auto-reset starts at rest


def test_same_seed_same_rollout():
    def run(seed):
        env = POSpreadEnv(n_agents=3, obs_radius=0.8, num_envs=3, seed=seed)
        torch.manual_seed(seed)  # the random policy (env.rand_action) draws from torch's generator
        return env.rollout(30, break_when_any_done=False)

    first, second, other = run(3), run(3), run(4)
    assert torch.equal(first["next", keys.AGENT_OBSERVATION], second["next", keys.AGENT_OBSERVATION])
    assert torch.equal(first["next", keys.REWARD], second["next", keys.REWARD])
    assert not torch.allclose(first[keys.STATE][:, 0], other[keys.STATE][:, 0])
    # the env's own generator draws the starts: global seeding does not change them
    env = POSpreadEnv(n_agents=3, num_envs=3, seed=3)
    torch.manual_seed(123)
    assert torch.equal(env.reset()[keys.STATE], first[keys.STATE][:, 0])


def test_batched_equals_single_env_stepping():
    n, num_envs, steps = 4, 3, 20
    generator = torch.Generator().manual_seed(0)
    starts = POSpreadEnv(n_agents=n, num_envs=num_envs, seed=7).reset()[keys.STATE]
    starts[0, :4] = torch.tensor([0.0, 0.0, 0.1, 0.05])  # make env 0 start with a collision
    plan = torch.randint(0, 5, (steps, num_envs, n), generator=generator)

    def replay(env, rows):
        td = env.reset(TensorDict({keys.STATE: starts[rows]}, env.batch_size), set_state=True)
        outputs = []
        for t in range(steps):
            td[keys.AGENT_ACTION] = plan[t, rows]
            td = env.step(td)["next"]
            outputs.append(td.clone())
        return torch.stack(outputs, 1)

    batched = replay(POSpreadEnv(n_agents=n, obs_radius=0.7, num_envs=num_envs), slice(None))
    for i in range(num_envs):
        single = replay(POSpreadEnv(n_agents=n, obs_radius=0.7), slice(i, i + 1))
        for key in (keys.STATE, keys.AGENT_OBSERVATION, keys.REWARD):
            assert torch.allclose(batched[key][i], single[key][0], atol=1e-6), key
    assert (batched[keys.REWARD][0] < -1).any()  # the collision was seen


def test_partial_reset_only_touches_the_masked_envs():
    env = POSpreadEnv(n_agents=3, num_envs=3, seed=0)
    td = env.reset()
    before = td[keys.STATE].clone()
    td = env.rand_step(td)["next"]
    moved = td[keys.STATE].clone()
    td.set("_reset", torch.tensor([[False], [True], [False]]))
    after = env.reset(td)[keys.STATE]
    assert torch.equal(after[[0, 2]], moved[[0, 2]])
    assert not torch.equal(after[1], before[1]) and (after[1, 6:12] == 0).all()


def test_the_docs_examples_run(capsys):
    """Every Checkers / POSpread python block of docs/envs.md runs."""
    import re
    from pathlib import Path

    docs = Path(__file__).resolve().parents[1] / "docs"
    page = docs / "envs.md"
    text = page.read_text()
    blocks = re.findall(r"```python\n(.*?)```", text, flags=re.DOTALL)
    blocks = [block for block in blocks if "CheckersEnv" in block or "POSpreadEnv" in block]
    assert len(blocks) >= 3
    for number, block in enumerate(blocks):
        exec(compile(block, f"{page.name}, python block {number}", "exec"), {})
    printed = capsys.readouterr().out
    assert "torch.Size([8, 200, 2, 38])" in printed and "N=9: half-width 1.732" in printed
