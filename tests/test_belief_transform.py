"""BeliefTransform in TorchRL pipelines: specs, rollouts, partial resets in a Collector, A2C isolation."""

from __future__ import annotations

import re

import pytest
import torch
from conftest import REPO_ROOT
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.collectors import Collector
from torchrl.envs import InitTracker, SerialEnv, TransformedEnv
from torchrl.envs.utils import check_env_specs
from torchrl.modules import ProbabilisticActor, ValueOperator
from torchrl.objectives import A2CLoss

from torchrl_statebelief.envs import TabularPOMDPEnv
from torchrl_statebelief.modules import BeliefUpdater
from torchrl_statebelief.pomdp import TabularPOMDP
from torchrl_statebelief.transforms.belief_transform import BeliefTransform


def _pomdp(terminal: bool = False) -> TabularPOMDP:
    """4 states on a ring, 2 actions, 3 noisy observations; state 3 terminal when asked."""
    stay, step = torch.eye(4), torch.roll(torch.eye(4), 1, dims=1)
    transition = torch.stack([0.5 * stay + 0.5 * step, 0.2 * stay + 0.8 * step])
    observation = torch.tensor([[0.8, 0.1, 0.1], [0.1, 0.8, 0.1], [0.1, 0.1, 0.8], [0.4, 0.3, 0.3]])[
        None
    ].repeat(2, 1, 1)
    reward = torch.zeros(4, 2)
    reward[2] = 1.0
    flags = None
    if terminal:
        flags = [False, False, False, True]
        transition[:, 3] = torch.tensor([0.0, 0.0, 0.0, 1.0])  # terminal states are absorbing
    return TabularPOMDP(transition, observation, reward, 0.9, [0.7, 0.3, 0.0, 0.0], flags)


def _updater(seed: int = 0) -> BeliefUpdater:
    torch.manual_seed(seed)
    return BeliefUpdater(3, 2, 4, sub_belief_dim=6, hidden=(16,), made_hidden=(16,))


def _env(
    updater, *, num_envs=4, terminal=False, observation_format="index", max_steps=None
) -> TransformedEnv:
    base = TabularPOMDPEnv(
        _pomdp(terminal),
        num_envs=num_envs,
        observation_format=observation_format,
        max_steps=max_steps,
        seed=0,
    )
    env = TransformedEnv(base, InitTracker())
    env.append_transform(BeliefTransform(updater))
    return env


def _actor(updater, env):
    logits = TensorDictModule(
        nn.Linear(updater.sub_belief_dim, 2), in_keys=["sub_belief"], out_keys=["logits"]
    )
    return ProbabilisticActor(
        logits,
        in_keys=["logits"],
        distribution_class=torch.distributions.Categorical,
        spec=env.action_spec,
        return_log_prob=True,
    )


@pytest.mark.parametrize("observation_format", ["index", "one_hot"])
def test_check_env_specs(observation_format):
    env = _env(_updater(), observation_format=observation_format)
    check_env_specs(env, seed=0)
    spec = env.observation_spec["sub_belief"]
    assert spec.shape == (4, 6) and float(spec.space.low.min()) == -1.0


def test_check_env_specs_on_a_serial_batched_env():
    updater = _updater()
    pomdp = _pomdp()
    env = TransformedEnv(
        SerialEnv(2, lambda: TabularPOMDPEnv(pomdp, num_envs=1, seed=0)), BeliefTransform(updater)
    )
    check_env_specs(env, seed=0)
    rollout = env.rollout(3)
    assert rollout["sub_belief"].shape == (2, 1, 3, 6)
    env.close()


def test_rollout_follows_the_update_rule_and_carries_no_graph():
    updater = _updater()
    env = _env(updater)
    rollout = env.rollout(6)
    beta, nxt = rollout["sub_belief"], rollout["next", "sub_belief"]
    assert not beta.requires_grad and not nxt.requires_grad
    with torch.no_grad():
        assert torch.allclose(beta[:, 0], updater.reset(rollout["observation"][:, 0]))
        assert torch.allclose(nxt, updater(beta, rollout["action"], rollout["next", "observation"]))
    assert torch.equal(beta[:, 1:], nxt[:, :-1])


def test_collector_with_partial_resets():
    updater = _updater()
    env = _env(updater, num_envs=4, terminal=True, max_steps=12)
    collector = Collector(env, _actor(updater, env), frames_per_batch=160, total_frames=320)
    batches = [batch for batch in collector]
    collector.shutdown()
    data = torch.cat(batches, dim=1)  # [4, 80]: the env is never reset between batches
    is_init = data["is_init"][..., 0]
    assert is_init[:, 0].all()
    first_steps = is_init[:, 1:].nonzero()[:, 1]
    assert len(first_steps) > 4 and len(set(first_steps.tolist())) > 1, "episodes must end at different times"
    assert not torch.equal(is_init[0], is_init[1]), "resets must be partial"
    with torch.no_grad():
        reset_beta = updater.reset(data["observation"])
        stepped = updater(data["sub_belief"], data["action"], data["next", "observation"])
    assert torch.allclose(data["sub_belief"][is_init], reset_beta[is_init])
    assert torch.allclose(data["next", "sub_belief"], stepped)
    continuing = ~is_init[:, 1:]
    assert torch.equal(data["sub_belief"][:, 1:][continuing], data["next", "sub_belief"][:, :-1][continuing])


def test_an_a2c_loss_on_the_sub_belief_sends_no_gradient_to_the_updater():
    updater = _updater()
    env = _env(updater, terminal=True, max_steps=8)
    actor = _actor(updater, env)
    critic = ValueOperator(nn.Linear(updater.sub_belief_dim, 1), in_keys=["sub_belief"])
    collector = Collector(env, actor, frames_per_batch=32, total_frames=32)
    data = next(iter(collector))
    collector.shutdown()
    loss = A2CLoss(actor, critic)
    out = loss(data)
    (out["loss_objective"] + out["loss_critic"] + out["loss_entropy"]).backward()
    assert all(p.grad is None for p in updater.parameters())
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in actor.parameters())


def test_errors_name_what_is_wrong():
    updater = _updater()
    with pytest.raises(ValueError, match="num_actions"):
        BeliefTransform(updater, num_actions=3)
    env = TransformedEnv(
        TabularPOMDPEnv(_pomdp(), num_envs=2, seed=0), BeliefTransform(updater, observation_key="obs")
    )
    with pytest.raises(KeyError, match="'obs'"):
        _ = env.observation_spec
    wrong = BeliefUpdater(5, 2, 4, sub_belief_dim=6, hidden=(8,), made_hidden=(8,))
    env = TransformedEnv(TabularPOMDPEnv(_pomdp(), num_envs=2, seed=0), BeliefTransform(wrong))
    with pytest.raises(ValueError, match="5 features"):
        _ = env.observation_spec
    env = _env(updater)
    td = env.reset().exclude("sub_belief")
    td["action"] = torch.zeros(4, dtype=torch.long)
    with pytest.raises(KeyError, match="sub_belief"):
        env.step(td)
    with pytest.raises(NotImplementedError):
        BeliefTransform(updater)(td)


def test_docs_python_blocks_run(monkeypatch, tmp_path):
    text = (REPO_ROOT / "docs" / "wbu.md").read_text()
    blocks = re.findall(r"```python\n(.*?)```", text, flags=re.DOTALL)
    assert blocks, "docs/wbu.md must hold runnable python blocks"
    monkeypatch.chdir(tmp_path)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        for block in blocks:
            exec(compile(block, "docs/wbu.md", "exec"), {"__name__": "__docs__"})
    finally:
        torch.set_num_threads(threads)
