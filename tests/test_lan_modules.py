"""LAN's networks: shapes, inputs, the multi-agent GRU's two modes, primers, policy."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from torchrl.collectors import Collector
from torchrl.envs import Compose, InitTracker, TransformedEnv
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.modules import set_recurrent_mode

from torchrl_statebelief.envs import CheckersEnv
from torchrl_statebelief.modules.lan import (
    CentralizedValue,
    LocalAdvantageNetwork,
    PreviousActionRecorder,
    count_parameters,
    make_greedy_policy,
)
from torchrl_statebelief.modules.multi_agent_gru import MultiAgentGRU

OBS, A, N = 6, 4, 3


def _step_td(batch, *, init=True, hidden=None):
    td = TensorDict(
        {
            ("agents", "observation"): torch.randn(batch, N, OBS),
            ("agents", "prev_action"): torch.zeros(batch, N, A),
            "is_init": torch.full((batch, 1), init),
        },
        batch_size=[batch],
    )
    if hidden is not None:
        td["agents", "hidden"] = hidden
    return td


def test_local_advantage_network_shapes_and_inputs():
    net = LocalAdvantageNetwork(OBS, A, N)
    out = net(_step_td(5))
    assert out["agents", "advantage"].shape == (5, N, A)
    assert out["agents", "history"].shape == (5, N, 64)
    assert out["next", "agents", "hidden"].shape == (5, N, 64)
    assert net.module[0].linear.in_features == OBS + A + N  # observation, previous action, agent id
    no_fog = LocalAdvantageNetwork(OBS, A, N, state_size=7)
    assert no_fog.module[0].linear.in_features == OBS + A + N + 7
    td = _step_td(5)
    with pytest.raises(KeyError, match="state"):
        no_fog(td)
    td["state"] = torch.randn(5, 7)
    assert no_fog(td)["agents", "advantage"].shape == (5, N, A)


def test_agent_id_makes_shared_weights_give_individual_outputs():
    net = LocalAdvantageNetwork(OBS, A, N)
    td = _step_td(2)
    td["agents", "observation"] = (
        td["agents", "observation"][:, :1].expand(2, N, OBS).clone()
    )  # same input for all
    adv = net(td)["agents", "advantage"]
    assert not torch.allclose(adv[:, 0], adv[:, 1])


def test_missing_previous_action_names_the_key():
    net = LocalAdvantageNetwork(OBS, A, N)
    with pytest.raises(KeyError, match="prev_action"):
        net(_step_td(2).exclude(("agents", "prev_action")))


@pytest.mark.parametrize("share_params", [True, False])
def test_gru_step_by_step_equals_sequence_pass_with_resets(share_params):
    torch.manual_seed(0)
    gru = MultiAgentGRU(OBS, 8, N, share_params=share_params)
    steps = 7
    seq = TensorDict(
        {
            ("agents", "embedding"): torch.randn(2, steps, N, OBS),
            "is_init": torch.zeros(2, steps, 1, dtype=torch.bool),
        },
        [2, steps],
    )
    seq["is_init"][:, 0] = True
    seq["is_init"][0, 4] = True  # a new episode inside row 0
    with set_recurrent_mode(True):
        whole = gru(seq.clone())["agents", "history"]
    hidden, outputs = None, []
    for t in range(steps):
        td = seq[:, t].clone()
        if hidden is not None:
            td["agents", "hidden"] = hidden
        td = gru(td)
        outputs.append(td["agents", "history"])
        hidden = td["next", "agents", "hidden"]
    torch.testing.assert_close(torch.stack(outputs, 1), whole, rtol=1e-5, atol=1e-6)
    fresh = seq[:, 4:].clone()  # the restart really restarts: row 0 from t = 4 equals a fresh sequence
    fresh["is_init"][:, 0] = True
    with set_recurrent_mode(True):
        restarted = gru(fresh)["agents", "history"]
    torch.testing.assert_close(restarted[0], whole[0, 4:], rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("share_params", [True, False])
def test_gru_sequence_pass_equals_a_per_agent_gru_cell_loop(share_params):
    """Each agent's τ_i is its own GRU recursion over its own inputs: no mixing of agents or steps."""
    torch.manual_seed(0)
    gru = MultiAgentGRU(OBS, 8, N, share_params=share_params)
    batch, steps = 3, 5
    x = torch.randn(batch, steps, N, OBS)
    with set_recurrent_mode(True):
        whole = gru(TensorDict({("agents", "embedding"): x}, [batch, steps]))["agents", "history"]
    for agent in range(N):
        reference = gru.grus[0 if share_params else agent]
        cell = torch.nn.GRUCell(OBS, 8)
        cell.load_state_dict(
            {name.removesuffix("_l0"): value for name, value in reference.state_dict().items()}
        )
        h = torch.zeros(batch, 8)
        for t in range(steps):
            h = cell(x[:, t, agent], h)
            torch.testing.assert_close(whole[:, t, agent], h, rtol=1e-5, atol=1e-6)


def test_collection_values_equal_the_training_sequence_pass():
    """Advantages computed during a rollout (one step at a time) equal a sequence pass over it."""
    torch.manual_seed(0)
    base = CheckersEnv(num_envs=2, seed=0, max_steps=6)
    net = LocalAdvantageNetwork(base.OBSERVATION_SIZE, base.NUM_ACTIONS, base.n_agents, hidden_size=16)
    env = TransformedEnv(base, Compose(InitTracker(), net.make_tensordict_primer()))
    policy, _ = make_greedy_policy(
        net, env.full_action_spec, n_actions=base.NUM_ACTIONS, action_mask_key=None
    )
    with torch.no_grad():
        rollout = env.rollout(15, policy, break_when_any_done=False)  # 2 resets per row
        assert rollout["is_init"][:, 1:].any()
        replay = rollout.exclude(("agents", "advantage"), ("agents", "hidden"), ("next", "agents", "hidden"))
        with set_recurrent_mode(True):
            replay = net(replay)
    # QValueModule masks nothing here (no action mask), so the stored advantages are the raw ones
    torch.testing.assert_close(
        replay["agents", "advantage"], rollout["agents", "advantage"], rtol=1e-5, atol=1e-6
    )
    # the previous action fed at t + 1 is the action taken at t, and zeros at every episode start
    prev = rollout["agents", "prev_action"]
    assert (prev[rollout["is_init"].squeeze(-1)] == 0).all()
    taken = torch.nn.functional.one_hot(rollout["agents", "action"], base.NUM_ACTIONS).float()
    assert torch.equal(rollout["next", "agents", "prev_action"], taken)


def test_centralized_value_is_permutation_invariant_and_scales_with_inputs_only():
    torch.manual_seed(0)
    value = CentralizedValue(8, OBS, A, N, state_size=5, hidden_size=16)
    td = TensorDict(
        {
            ("agents", "history"): torch.randn(4, N, 8),
            ("agents", "observation"): torch.randn(4, N, OBS),
            ("agents", "prev_action"): torch.zeros(4, N, A),
            "state": torch.randn(4, 5),
        },
        [4],
    )
    v = value(td.clone())["state_value"]
    assert v.shape == (4, 1)
    # swapping two agents' data *and* their ids leaves the sum of embeddings unchanged
    perm = [1, 0, 2]
    id_weight = value.embedding.weight[:, -N:]
    swapped = CentralizedValue(8, OBS, A, N, state_size=5, hidden_size=16)
    swapped.load_state_dict(value.state_dict())
    with torch.no_grad():
        swapped.embedding.weight[:, -N:] = id_weight[:, perm]
    permuted = td.clone()
    for key in (("agents", "history"), ("agents", "observation"), ("agents", "prev_action")):
        permuted[key] = td[key][:, perm]
    torch.testing.assert_close(swapped(permuted)["state_value"], v)
    # parameters grow only with the per-agent input sizes (the id one-hot), not with a per-agent network
    small, large = CentralizedValue(64, OBS, A, 2, 10), CentralizedValue(64, OBS, A, 20, 10)
    assert count_parameters(large) - count_parameters(small) == 18 * 128


def test_previous_action_recorder_and_one_hot_actions():
    td = TensorDict({("agents", "action"): torch.tensor([[1, 0, 3]])}, [1])
    out = PreviousActionRecorder(A)(td)
    assert out["next", "agents", "prev_action"].argmax(-1).tolist() == [[1, 0, 3]]
    one_hot = TensorDict({("agents", "action"): torch.eye(A)[[2, 2, 0]].unsqueeze(0)}, [1])
    assert PreviousActionRecorder(A, one_hot_actions=True)(one_hot)[
        "next", "agents", "prev_action"
    ].shape == (1, 3, A)


def test_greedy_policy_respects_the_action_mask_and_runs_in_a_collector():
    torch.manual_seed(0)
    base = CheckersEnv(num_envs=3, seed=0)
    net = LocalAdvantageNetwork(base.OBSERVATION_SIZE, base.NUM_ACTIONS, base.n_agents, hidden_size=16)
    env = TransformedEnv(base, Compose(InitTracker(), net.make_tensordict_primer()))
    policy, egreedy = make_greedy_policy(net, env.full_action_spec, n_actions=base.NUM_ACTIONS)
    td = env.reset()
    td["agents", "action_mask"][..., 0] = False  # forbid action 0 everywhere
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        greedy = policy(td.clone())["agents", "action"]
    assert (greedy != 0).all()
    assert (policy(td.clone())["agents", "action"] != 0).all()  # eps = 1: random but legal
    collector = Collector(env, policy, frames_per_batch=12, total_frames=24)
    for batch in collector:
        assert batch["agents", "hidden"].shape == (3, 4, 2, 16)
        egreedy.step(batch.numel())
    collector.shutdown()
    assert egreedy.eps < 1.0
    with pytest.raises(TypeError, match="full action spec"):
        make_greedy_policy(net, env.full_action_spec["agents", "action"], n_actions=base.NUM_ACTIONS)


def test_bad_sizes_raise():
    with pytest.raises(ValueError):
        LocalAdvantageNetwork(0, A, N)
    with pytest.raises(ValueError, match="n_agents"):
        MultiAgentGRU(OBS, 8, N)(TensorDict({("agents", "embedding"): torch.randn(2, N + 1, OBS)}, [2]))
    with pytest.raises(ValueError, match="next"):
        MultiAgentGRU(OBS, 8, N, out_keys=[("agents", "history"), ("agents", "hidden")])


def test_unshared_parameters_give_every_agent_its_own_network():
    shared, separate = LocalAdvantageNetwork(OBS, A, N), LocalAdvantageNetwork(OBS, A, N, share_params=False)
    assert count_parameters(separate) == N * count_parameters(shared)
    td = _step_td(2)
    out = separate(td.clone())["agents", "advantage"]
    with torch.no_grad():
        separate.module[2].linear.bias[1] += 1.0  # agent 1's own head
    again = separate(td.clone())["agents", "advantage"]
    torch.testing.assert_close(out[:, [0, 2]], again[:, [0, 2]])
    torch.testing.assert_close(again[:, 1], out[:, 1] + 1.0)


def test_split_input_layers_equal_the_concatenated_layers():
    from torchrl_statebelief.modules.lan import AgentInputEncoder

    torch.manual_seed(0)
    shared = AgentInputEncoder(OBS, A, N, hidden_size=8, state_size=5)
    separate = AgentInputEncoder(
        OBS, A, N, hidden_size=8, state_size=5, share_params=False
    )  # the plain concat path
    with torch.no_grad():
        separate.linear.weight.copy_(shared.linear.weight.expand(N, -1, -1))
        separate.linear.bias.copy_(shared.linear.bias.expand(N, -1))
    td = _step_td(4)
    td["agents", "prev_action"] = torch.eye(A)[torch.randint(A, (4, N))]
    td["state"] = torch.randn(4, 5)
    torch.testing.assert_close(
        shared(td.clone())["agents", "embedding"], separate(td.clone())["agents", "embedding"]
    )
    value = CentralizedValue(8, OBS, A, N, state_size=5, hidden_size=16)
    td["agents", "history"] = torch.randn(4, N, 8)
    inputs = torch.cat(
        [
            td["agents", "history"],
            td["agents", "observation"],
            td["agents", "prev_action"],
            torch.eye(N).expand(4, N, N),
        ],
        -1,
    )
    expected = value.head(torch.cat([torch.relu(value.embedding(inputs)).sum(-2), td["state"]], -1))
    torch.testing.assert_close(value(td.clone())["state_value"], expected)
