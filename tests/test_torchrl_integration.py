"""Stock TorchRL parts drive the library's networks: ``PreviousAction`` + the networks' primers, TorchRL's
``QValueModule`` / ``EGreedyModule`` / ``Collector`` / ``ReplayBuffer(SliceSampler)`` / ``SoftUpdate`` and
``LANLoss`` (issue 25, item 5); the recipe of ``docs/torchrl_integration.md`` runs line for line."""

from __future__ import annotations

import re

import pytest
import torch
from conftest import REPO_ROOT
from tensordict import TensorDict
from torchrl.collectors import Collector
from torchrl.envs import InitTracker, TransformedEnv
from torchrl.envs.utils import RandomPolicy
from torchrl.modules.utils import get_primers_from_module

from torchrl_statebelief import keys
from torchrl_statebelief.envs import MicroBattleEnv
from torchrl_statebelief.modules.lan import AGENT_PREV_ACTION, LocalAdvantageNetwork, PreviousActionRecorder
from torchrl_statebelief.transforms import PreviousAction

pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")

DOC = REPO_ROOT / "docs" / "torchrl_integration.md"
LOOP = "for data in collector:"


def _env(num_envs: int = 3, *, seed: int = 0, primer_first: bool = False, hidden_size: int = 8):
    base = MicroBattleEnv("3m", num_envs=num_envs, seed=seed)
    net = LocalAdvantageNetwork(base.obs_dim, base.n_actions, base.n_agents, hidden_size=hidden_size)
    transforms = [PreviousAction(base.n_actions, base.n_agents), get_primers_from_module(net)]
    if primer_first:
        transforms.reverse()
    env = TransformedEnv(base, InitTracker())
    for transform in transforms:
        env.append_transform(transform)
    return env, net


def _check_previous_actions(data: TensorDict) -> None:
    """``[B, T]`` data: prev_action is zero at every episode start and the one-hot of the action before."""
    prev, action = data[AGENT_PREV_ACTION], data[keys.AGENT_ACTION]
    init = data[keys.IS_INIT].squeeze(-1)
    assert bool((prev[init] == 0).all())
    later = ~init[:, 1:]
    assert bool((prev[:, 1:].argmax(-1) == action[:, :-1])[later].all())
    assert bool((prev[:, 1:].sum(-1) == 1)[later].all())
    torch.testing.assert_close(
        data[keys.next_key(AGENT_PREV_ACTION)], torch.nn.functional.one_hot(action, prev.shape[-1]).float()
    )


def _legal(data: TensorDict) -> bool:
    mask, action = data[keys.AGENT_ACTION_MASK], data[keys.AGENT_ACTION]
    return bool(mask.gather(-1, action.unsqueeze(-1)).all())


# ------------------------------------------------------------------------------- the documented recipe
def test_doc_recipe_collects_with_stock_exploration_and_trains_lan(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    blocks = re.findall(r"```python\n(.*?)```", DOC.read_text(), flags=re.DOTALL)
    assert len(blocks) == 1
    setup, loop = blocks[0].split(LOOP)  # every line runs, in order; the test looks in between
    namespace: dict = {}
    exec(compile(setup, f"{DOC.name}, python block 0 (setup)", "exec"), namespace)
    loss, policy, egreedy = namespace["loss"], namespace["policy"], namespace["egreedy"]
    # stock TorchRL modules only: nothing of make_greedy_policy's in the policy
    assert not any(isinstance(module, PreviousActionRecorder) for module in policy.modules())
    assert [type(m).__module__.split(".")[0] for m in policy.module[1:]] == ["torchrl", "torchrl"]
    names = ("advantage_network_params", "value_network_params")
    online0 = {name: getattr(loss, name).clone() for name in names}
    target0 = {name: getattr(loss, "target_" + name).clone() for name in names}
    eps0 = float(egreedy.eps)

    exec(compile(LOOP + loop, f"{DOC.name}, python block 0 (loop)", "exec"), namespace)
    data, batch, out, buffer = namespace["data"], namespace["batch"], namespace["out"], namespace["buffer"]

    assert torch.isfinite(out["loss_td"]).item()
    for name in names:
        online, target = getattr(loss, name), getattr(loss, "target_" + name)
        assert not (online == online0[name]).all(), f"{name}: the optimiser changed nothing"
        assert not (target == target0[name]).all(), f"target_{name}: SoftUpdate did not move it"
        assert not (target == online).all()  # tau = 0.1: between the initial and the online parameters
    assert float(egreedy.eps) < eps0
    # what the collector stored: [num_envs, T], legal actions, previous actions, hidden states, traj ids
    assert data.batch_size == torch.Size([4, 20]) and len(buffer) == 240
    assert _legal(data)
    _check_previous_actions(data)
    assert data["next", "agents", "hidden"].shape == (4, 20, 3, 32)
    assert ("collector", "traj_ids") in data.keys(True)
    # a SliceSampler batch is flat and carries the boundaries the loss splits by
    assert batch.batch_size == torch.Size([40])
    assert keys.IS_INIT in batch.keys() and ("collector", "traj_ids") in batch.keys(True)


# ------------------------------------------------------------------------------- PreviousAction
def test_previous_action_with_primers_in_either_order():
    rollouts = []
    for primer_first in (False, True):
        torch.manual_seed(0)
        env, _ = _env(primer_first=primer_first)
        rollout = env.rollout(70, break_when_any_done=False)  # > episode_limit: episodes restart
        assert int(rollout[keys.IS_INIT][:, 1:].sum()) > 0  # partial resets happened
        _check_previous_actions(rollout)
        rollouts.append(rollout)
    torch.testing.assert_close(rollouts[0][AGENT_PREV_ACTION], rollouts[1][AGENT_PREV_ACTION])


def test_previous_action_partial_reset_zeros_only_the_reset_battles():
    env, _ = _env()
    td = env.reset()
    for _ in range(3):
        td = env.step_and_maybe_reset(env.rand_action(td))[1]
    before = td[AGENT_PREV_ACTION].clone()
    assert bool((before.sum(-1) == 1).all())
    td.set("_reset", torch.tensor([[False], [True], [False]]))
    out = env.reset(td)
    assert bool((out[AGENT_PREV_ACTION][1] == 0).all())
    torch.testing.assert_close(out[AGENT_PREV_ACTION][[0, 2]], before[[0, 2]])
    assert out[keys.IS_INIT][:, 0].tolist() == [False, True, False]


def test_previous_action_spec_options_and_errors():
    base = MicroBattleEnv("3m", num_envs=2, seed=0)
    env = TransformedEnv(base, InitTracker())
    env.append_transform(PreviousAction(base.n_actions, base.n_agents))
    spec = env.observation_spec[AGENT_PREV_ACTION]
    assert spec.shape == (2, 3, 9) and env.observation_spec["agents"].shape == (2, 3)
    assert env.full_action_spec == base.full_action_spec  # rand_action is still the env's (legal) one
    # one-hot actions, and a missing action named in the error
    transform = PreviousAction(4, 2, action_key="act", prev_action_key="prev", one_hot_actions=True)
    one_hot = torch.nn.functional.one_hot(torch.tensor([[1, 3]]), 4)
    out = transform._step(TensorDict({"act": one_hot}, [1]), TensorDict({}, [1]))
    assert out["prev"].tolist() == one_hot.float().tolist()
    with pytest.raises(KeyError, match="'act'"):
        transform._step(TensorDict({}, [1]), TensorDict({}, [1]))
    with pytest.raises(ValueError, match="n_actions"):
        PreviousAction(0, 2)


def test_get_primers_from_module_gives_the_networks_primer_once():
    net = LocalAdvantageNetwork(5, 4, 3, hidden_size=8)
    primer = get_primers_from_module(net)  # the GRU inside is not primed a second time
    assert sorted(primer.primers.keys(True, True)) == sorted([("agents", "hidden"), AGENT_PREV_ACTION])


# ------------------------------------------------------------------------------- random collection
def test_random_collection_samples_legal_actions():
    env, _ = _env(num_envs=4)
    torch.manual_seed(0)
    td = env.reset()
    for _ in range(5):
        td = env.rand_step(td)
        assert _legal(td)
        td = env.step_and_maybe_reset(env.rand_action(td))[1]
    collector = Collector(env, env.rand_action, frames_per_batch=40, total_frames=80)
    for data in collector:
        assert _legal(data)
        _check_previous_actions(data)
    collector.shutdown()


def test_random_policy_ignores_the_mask():
    """The documented limit: TorchRL's RandomPolicy samples the (cloned, unmasked) action spec."""
    env, _ = _env(num_envs=4)
    torch.manual_seed(0)
    policy = RandomPolicy(env.full_action_spec)
    td = env.reset()
    with pytest.raises(ValueError, match="not available"):
        for _ in range(10):
            td = env.step_and_maybe_reset(policy(td))[1]


def _priority_losses_and_data():
    from torchrl.envs import Compose

    from torchrl_statebelief.modules.lan import CentralizedValue
    from torchrl_statebelief.objectives.lan import LANLoss
    from torchrl_statebelief.objectives.value_decomposition import ValueDecompositionLoss, make_mixer

    env = MicroBattleEnv("3m", num_envs=1, seed=0)
    torch.manual_seed(0)
    advantage = LocalAdvantageNetwork(env.obs_dim, env.n_actions, env.n_agents, hidden_size=8)
    value = CentralizedValue(8, env.obs_dim, env.n_actions, env.n_agents, env.state_dim, hidden_size=8)
    q_net = LocalAdvantageNetwork(
        env.obs_dim, env.n_actions, env.n_agents, hidden_size=8, out_key=("agents", "action_value")
    )
    losses = [
        LANLoss(advantage, value),
        ValueDecompositionLoss(q_net, make_mixer("qmix", env.n_agents, env.state_dim, mixing_embed_dim=4)),
    ]
    for loss in losses:
        loss.make_value_estimator(gamma=0.99)
    transformed = TransformedEnv(env, Compose(InitTracker(), advantage.make_tensordict_primer()))
    data = transformed.rollout(60, break_when_any_done=False).reshape(-1)
    data.set(("collector", "traj_ids"), torch.zeros(60, dtype=torch.long))
    return losses, data


def _slice_buffer(data, sampler):
    from torchrl.data import LazyTensorStorage, ReplayBuffer

    buffer = ReplayBuffer(storage=LazyTensorStorage(100), sampler=sampler, batch_size=20)
    buffer.extend(data)
    return buffer


def test_the_losses_write_per_step_priorities():
    from torchrl.data import SliceSampler

    losses, data = _priority_losses_and_data()
    buffer = _slice_buffer(data, SliceSampler(slice_len=10, traj_key=("collector", "traj_ids")))
    for loss in losses:
        batch = buffer.sample()
        out = loss(batch)
        priority = batch["td_error"]  # TorchRL's priority key, per step
        assert priority.shape == batch.shape and (priority >= 0).all() and priority.sum() > 0
        assert torch.isclose(priority.mean(), out["td_error"], rtol=1e-5)  # the flat batch has no padding
    losses[0].set_keys(priority=None)
    batch = buffer.sample()
    losses[0](batch)
    assert "td_error" not in batch.keys()


def test_a_prioritized_slice_sampler_takes_the_priorities():
    from torchrl.data import PrioritizedSliceSampler

    try:
        sampler = PrioritizedSliceSampler(
            max_capacity=100, alpha=0.7, beta=0.5, slice_len=10, traj_key=("collector", "traj_ids")
        )
    except RuntimeError as error:  # TorchRL built without its C++ segment trees
        pytest.skip(f"PrioritizedSliceSampler unavailable here: {error}")
    losses, data = _priority_losses_and_data()
    buffer = _slice_buffer(data, sampler)
    try:
        batch, info = buffer.sample(return_info=True)
    except RuntimeError as error:
        pytest.skip(f"PrioritizedSliceSampler unavailable here: {error}")
    losses[0](batch)
    buffer.update_priority(info["index"], batch["td_error"])
