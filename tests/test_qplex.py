"""QPLEX's mixer and loss (hand computations, IGM, stop-gradient, Table 3.3's counts); PyMARL's QMIX."""

from __future__ import annotations

import itertools

import pytest
import torch
from test_lan_loss import GAMMA, TableAdvantage, _episode_batch, _random_sequences
from torch import nn

from torchrl_statebelief.modules.lan import LocalAdvantageNetwork, count_parameters
from torchrl_statebelief.modules.qplex import QPLEXMixer
from torchrl_statebelief.objectives.value_decomposition import ValueDecompositionLoss, make_mixer

pytestmark = pytest.mark.filterwarnings("ignore:No target network updater")


def _one_hot(actions, n_actions):
    return nn.functional.one_hot(torch.as_tensor(actions), n_actions).float()


@pytest.mark.parametrize(
    ("agents", "actions", "state", "unit", "thesis_k"),
    [(5, 12, 98, 4, 43), (27, 36, 1170, 4, 709), (8, 15, 230, 7, 95)],  # 5m_vs_6m, 27m_vs_30m, 3s5z_vs_3s6z
)
def test_parameter_counts_are_those_of_thesis_table_3_3(agents, actions, state, unit, thesis_k):
    count = count_parameters(QPLEXMixer(agents, actions, state, unit))
    assert round(count / 1000) == thesis_k
    assert count == {43: 42_805, 709: 708_581, 95: 95_197}[thesis_k]  # the authors' dmaq_qatten mixer


def test_constant_weights_give_the_hand_computed_duplex_value():
    mixer = QPLEXMixer(2, 3, 4, 2)
    with torch.no_grad():
        for param in mixer.parameters():
            param.zero_()
        mixer.state_bias[-1].bias.fill_(0.7)  # b(s) = 0.7
        mixer.lambda_key.first.bias.fill_(2.0)  # every |v_k| = 2, sigmoids 0.5: λ = 4 heads x 2 x 0.25 = 2
    # logits 0: each head's softmax is 1/2 per agent, so w_i = 4 heads x 1/2 = 2
    q, greedy = torch.tensor([[1.0, -1.0]]), torch.tensor([[3.0, -1.0]])
    q_tot, penalty = mixer(q, greedy, _one_hot([[0, 2]], 3), torch.randn(1, 4))
    # Σ w Q + b + Σ (λ − 1) w (Q − max Q) = 0 + 0.7 + (2 − 1) · 2 · (1 − 3)
    assert q_tot.item() == pytest.approx(0.7 - 4.0, abs=1e-6)
    assert penalty.item() == 0.0


def test_the_attention_matches_a_per_head_reference():
    torch.manual_seed(0)
    n, a, s, d = 3, 4, 9, 32
    index = torch.tensor([[0, 1], [4, 5], [8, 2]])
    mixer = QPLEXMixer(n, a, s, index)
    state = torch.randn(5, s)
    weights, bias, logits = mixer.transformation(state)
    first, second = mixer.queries.first, mixer.queries.rest[0]
    for h in range(4):
        hidden = torch.relu(state @ first.weight[h * 64 : (h + 1) * 64].T + first.bias[h * 64 : (h + 1) * 64])
        query = hidden @ second.weight[h].T  # no bias
        for i in range(n):
            key = state[:, index[i]] @ mixer.keys.weight[h * d : (h + 1) * d].T
            torch.testing.assert_close(logits[:, h, i], (query * key).sum(-1))
    expected = torch.softmax(logits / d**0.5, -1).sum(1)
    torch.testing.assert_close(weights, expected + 1e-10)
    assert bias.shape == (5, 1)


def test_individual_greedy_actions_maximise_q_tot():
    torch.manual_seed(1)
    n, a, s = 2, 3, 5
    mixer = QPLEXMixer(n, a, s, 2)
    for _ in range(5):
        table, state = torch.randn(n, a), torch.randn(1, s)
        greedy = table.max(-1).values.unsqueeze(0)
        values = {}
        for joint in itertools.product(range(a), repeat=n):
            chosen = table[torch.arange(n), torch.tensor(joint)].unsqueeze(0)
            values[joint] = mixer(chosen, greedy, _one_hot([joint], a), state)[0].item()
        assert max(values, key=values.get) == tuple(table.argmax(-1).tolist())


def test_the_advantage_term_trains_lambda_only():
    torch.manual_seed(2)
    mixer = QPLEXMixer(2, 3, 4, 2)
    state = torch.randn(6, 4)
    q = torch.randn(6, 2, requires_grad=True)
    q_tot, _ = mixer(q, q.detach() + 1.0, _one_hot(torch.randint(3, (6, 2)), 3), state)
    q_tot.sum().backward()
    weights = mixer.transformation(state)[0]
    torch.testing.assert_close(q.grad, weights.detach())  # dQ_tot/dQ_i = w_i: no path through λ
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in mixer.lambda_action.parameters())
    mixer.zero_grad()
    q_tot, _ = mixer(q, q.detach(), _one_hot(torch.zeros(6, 2, dtype=torch.long), 3), state)  # greedy: A = 0
    q_tot.sum().backward()
    assert all(p.grad is None or p.grad.abs().sum() == 0 for p in mixer.lambda_action.parameters())


def test_bad_arguments_are_refused():
    with pytest.raises(ValueError, match="lambda_layers"):
        QPLEXMixer(2, 3, 4, 2, lambda_layers=4)
    with pytest.raises(ValueError, match="index the state"):
        QPLEXMixer(2, 3, 4, 3)  # 2 agents x 3 features > 4
    with pytest.raises(ValueError, match=r"n_agents=2, F"):
        QPLEXMixer(2, 3, 4, torch.tensor([0, 1]))
    with pytest.raises(ValueError, match="attention_penalty"):
        QPLEXMixer(2, 3, 4, 2, attention_penalty=-1.0)
    mixer = QPLEXMixer(2, 3, 4, 2)
    with pytest.raises(ValueError, match="joint action"):
        mixer(torch.zeros(1, 2), torch.zeros(1, 2), torch.zeros(1, 2), torch.zeros(1, 4))
    with pytest.raises(ValueError, match="greedy_values"):
        mixer(torch.zeros(1, 2), torch.zeros(1, 3), _one_hot([[0, 0]], 3), torch.zeros(1, 4))
    with pytest.raises(ValueError, match="needs n_actions and agent_features"):
        make_mixer("qplex", 2, 4)


@torch.no_grad()
def _hand_qplex_loss(td, loss, target_bias):
    """The TD loss of QPLEX with loops over steps: the mixer called step by step on hand-picked inputs."""
    online = loss.mixer_network.module
    total, penalty, count = 0.0, 0.0, 0
    for b, t in itertools.product(range(td.shape[0]), range(td.shape[1])):
        if not td["collector", "mask"][b, t]:
            continue
        q_all = td["agents", "observation"][b, t]  # TableAdvantage: Q = observation (online bias 0)
        legal = td["agents", "action_mask"][b, t]
        action = td["agents", "action"][b, t]
        chosen = q_all.gather(-1, action.unsqueeze(-1)).squeeze(-1)
        greedy = torch.where(legal, q_all, -torch.inf).max(-1).values
        q_tot, pen = online(chosen[None], greedy[None], _one_hot(action[None], 3), td["state"][b, t][None])
        next_online = td["next", "agents", "observation"][b, t]
        next_target = next_online + torch.tensor(target_bias)
        next_legal = td["next", "agents", "action_mask"][b, t]
        best = torch.where(next_legal, next_online, -torch.inf).argmax(-1)  # double Q: the online argmax
        with loss.target_mixer_network_params.to_module(loss.mixer_network):
            next_tot, _ = online(
                next_target.gather(-1, best[:, None]).squeeze(-1)[None],
                torch.where(next_legal, next_target, -torch.inf).max(-1).values[None],
                _one_hot(best[None], 3),
                td["next", "state"][b, t][None],
            )
        not_done = 1.0 - float(td["next", "terminated"][b, t, 0])
        y = td["next", "reward"][b, t, 0] + GAMMA * not_done * next_tot
        total += float((y - q_tot) ** 2)
        penalty += float(pen)
        count += 1
    return total / count, penalty / count


def _qplex_loss(**kwargs):
    mixer = make_mixer("qplex", 2, 4, n_actions=3, agent_features=torch.tensor([[0, 1], [2, 3]]))
    loss = ValueDecompositionLoss(TableAdvantage(out_key=("agents", "action_value")), mixer, **kwargs)
    loss.make_value_estimator(gamma=GAMMA)
    return loss


def test_qplex_loss_matches_hand_computation():
    torch.manual_seed(0)
    td = _episode_batch()
    loss = _qplex_loss()
    target_bias = [0.3, -0.2, 0.5]  # the target networks differ from the online ones
    loss.target_local_value_network_params["bias"].data.copy_(torch.tensor(target_bias))
    for param in loss.target_mixer_network_params.values(True, True):
        if param.is_floating_point():
            param.data.add_(0.05 * torch.randn_like(param))
    out = loss(td)
    expected_td, expected_penalty = _hand_qplex_loss(td, loss, target_bias)
    assert out["loss_td"].item() == pytest.approx(expected_td, rel=1e-5)
    assert out["loss_mixer"].item() == pytest.approx(expected_penalty, rel=1e-5)
    assert out["loss_mixer"].item() > 0.0


def test_qplex_gradients_reach_agents_and_every_mixer_part():
    torch.manual_seed(0)
    OBS, S, N, A = 5, 6, 2, 3
    agent = LocalAdvantageNetwork(OBS, A, N, hidden_size=8, out_key=("agents", "action_value"))
    mixer = make_mixer("qplex", N, S, n_actions=A, agent_features=3, qplex_options={"lambda_layers": 2})
    loss = ValueDecompositionLoss(agent, mixer)
    out = loss(_random_sequences(OBS, S))
    (out["loss_td"] + out["loss_mixer"]).backward()
    for name, param in [*agent.named_parameters(), *mixer.named_parameters()]:
        assert param.grad is not None and param.grad.abs().sum() > 0, name


def test_packed_padded_and_step_by_step_passes_agree(monkeypatch):
    torch.manual_seed(0)
    OBS, S, N, A = 5, 6, 2, 3
    agent = LocalAdvantageNetwork(OBS, A, N, hidden_size=8, out_key=("agents", "action_value"))
    mixer = make_mixer("qplex", N, S, n_actions=A, agent_features=3)
    td = _random_sequences(OBS, S, batch=4, steps=6)
    # root and next view the same steps: action 1 illegal at random, at t and t + 1 alike
    td["agents", "action_mask"][..., 1] = torch.rand(4, 6, N) > 0.5
    mask = torch.ones(4, 6, dtype=torch.bool)
    mask[0, 4:], mask[2, 1:] = False, False
    td["collector", "mask"] = mask
    packed = ValueDecompositionLoss(agent, mixer)
    padded = ValueDecompositionLoss(agent, mixer, pack_sequences=False)
    padded.load_state_dict(packed.state_dict())
    results = [packed(td.clone()), padded(td.clone())]
    monkeypatch.setattr(
        "torchrl_statebelief.objectives.value_decomposition.extended_sequence", lambda *args, **kwargs: None
    )
    results.append(padded(td.clone()))
    for out in results[1:]:
        for key in ("loss_td", "loss_mixer"):
            assert out[key].item() == pytest.approx(results[0][key].item(), rel=1e-5), key


def test_pymarls_qmix_mixer_is_monotonic_and_is_the_thesis_size():
    from torchrl_statebelief.modules.qmix import HypernetQMixer

    assert count_parameters(HypernetQMixer((98,), 32, 5)) == 31_521  # [Thesis Table 3.3]: 32k
    assert count_parameters(HypernetQMixer((1170,), 32, 27)) == 283_105  # 283k
    torch.manual_seed(3)
    mixer = HypernetQMixer((6,), 8, 3, hypernet_embed=16)
    q = torch.randn(10, 3, 1, requires_grad=True)
    mixer(q, torch.randn(10, 6)).sum().backward()
    assert (q.grad >= 0).all()  # monotonic in every agent's value
    assert isinstance(mixer.hyper_w_1[0], nn.Linear) and mixer.hyper_w_1[0].out_features == 16
    trained = make_mixer("qmix", 3, 6, hypernet_embed=16)
    assert isinstance(trained.module, HypernetQMixer)
