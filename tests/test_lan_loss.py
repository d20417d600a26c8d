"""LANLoss and the IQL / VDN / QMIX loss against hand computations, gradients, targets and keys."""

from __future__ import annotations

import re

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModuleBase
from torch import nn
from torchrl.objectives import HardUpdate
from torchrl.objectives.utils import ValueEstimators

import torchrl_statebelief.objectives._common as common_objectives
import torchrl_statebelief.objectives.lan as lan_objectives
from torchrl_statebelief.modules.lan import CentralizedValue, LocalAdvantageNetwork
from torchrl_statebelief.objectives.lan import LANLoss
from torchrl_statebelief.objectives.value_decomposition import ValueDecompositionLoss, make_mixer

pytestmark = pytest.mark.filterwarnings("ignore:No target network updater")

GAMMA = 0.9
B, T, N, A = 2, 3, 2, 3


class TableAdvantage(TensorDictModuleBase):
    """A(o) = scale * o + bias: the observation *is* the advantage row; writes τ = o for the value."""

    def __init__(self, out_key=("agents", "advantage")):
        super().__init__()
        self.in_keys = [("agents", "observation")]
        self.out_keys = [out_key, ("agents", "history")]
        self.scale = nn.Parameter(torch.ones(()))
        self.bias = nn.Parameter(torch.zeros(A))

    def forward(self, td):
        obs = td.get(("agents", "observation"))
        td.set(self.out_keys[0], self.scale * obs + self.bias)
        td.set(("agents", "history"), obs)
        return td


class StateValue(TensorDictModuleBase):
    """V(s) = weight * s[..., :1]."""

    def __init__(self):
        super().__init__()
        self.in_keys = ["state", ("agents", "history")]
        self.out_keys = ["state_value"]
        self.weight = nn.Parameter(torch.ones(()))

    def forward(self, td):
        td.set("state_value", self.weight * td.get("state")[..., :1])
        return td


def _episode_batch(seed=0):
    """Two padded episodes in the replay layout (next[t] == root[t + 1]).

    Row 0: three valid steps, terminal at t = 2. Row 1: two valid steps (not terminal), t = 2 is padding.
    The next step of (row 0, t = 0) forbids the action the online advantages prefer.
    """
    g = torch.Generator().manual_seed(seed)
    obs = torch.randn(B, T + 1, N, A, generator=g)
    state = torch.randn(B, T + 1, 4, generator=g)
    legal = torch.ones(B, T + 1, N, A, dtype=torch.bool)
    legal[0, 1, 0, obs[0, 1, 0].argmax()] = False  # the greedy next action of agent 0 is illegal
    legal[1, 3] = False  # padding
    root = {
        ("agents", "observation"): obs[:, :T],
        ("agents", "action_mask"): legal[:, :T],
        "state": state[:, :T],
    }
    nxt = {
        ("agents", "observation"): obs[:, 1:],
        ("agents", "action_mask"): legal[:, 1:],
        "state": state[:, 1:],
    }
    terminated = torch.zeros(B, T, 1, dtype=torch.bool)
    terminated[0, 2] = True
    mask = torch.tensor([[True, True, True], [True, True, False]])
    td = TensorDict(
        {
            **root,
            ("agents", "action"): torch.randint(A, (B, T, N), generator=g),
            ("collector", "mask"): mask,
            "next": TensorDict(
                {**nxt, "reward": torch.randn(B, T, 1, generator=g), "terminated": terminated}, [B, T]
            ),
        },
        batch_size=[B, T],
    )
    return td


def _hand_lan_loss(td, *, adv_bias, target_adv_bias, mean_advantage=False, double_q=True):
    """Eq. 3.7 with plain Python loops over episodes, steps and agents."""

    def advantage(obs, bias):
        row = [obs[a].item() + bias[a] for a in range(A)]
        if mean_advantage:
            mean = sum(row) / A
            row = [x - mean for x in row]
        return row

    total, count = 0.0, 0
    for b in range(B):
        for t in range(T):
            if not td["collector", "mask"][b, t]:
                continue
            v = td["state"][b, t, 0].item()
            v_next = td["next", "state"][b, t, 0].item()
            r = td["next", "reward"][b, t, 0].item()
            term = float(td["next", "terminated"][b, t, 0])
            for i in range(N):
                a = td["agents", "action"][b, t, i].item()
                q = v + advantage(td["agents", "observation"][b, t, i], adv_bias)[a]
                online_next = advantage(td["next", "agents", "observation"][b, t, i], adv_bias)
                target_next = advantage(td["next", "agents", "observation"][b, t, i], target_adv_bias)
                legal = td["next", "agents", "action_mask"][b, t, i].tolist()
                selector = online_next if double_q else target_next
                best = max((x, j) for j, x in enumerate(selector) if legal[j])[1]
                y = r + GAMMA * (1 - term) * (v_next + target_next[best])
                total += (y - q) ** 2
                count += 1
    return total / count


def _lan(**kwargs):
    loss = LANLoss(TableAdvantage(), StateValue(), **kwargs)
    loss.make_value_estimator(gamma=GAMMA)
    return loss


def _set_target_bias(loss, bias):
    loss.target_advantage_network_params["bias"].data.copy_(torch.tensor(bias))


@pytest.mark.parametrize("double_q", [True, False])
@pytest.mark.parametrize("mean_advantage", [False, True])
def test_lan_loss_matches_hand_computation(double_q, mean_advantage):
    td = _episode_batch()
    loss = _lan(double_q=double_q, mean_advantage=mean_advantage)
    target_bias = [0.3, -0.2, 0.5]  # the target networks differ from the online ones
    _set_target_bias(loss, target_bias)
    out = loss(td)
    expected = _hand_lan_loss(
        td, adv_bias=[0.0] * A, target_adv_bias=target_bias, mean_advantage=mean_advantage, double_q=double_q
    )
    assert out["loss_td"].item() == pytest.approx(expected, rel=1e-5)
    assert {"state_value", "advantage", "target_value", "td_error"} <= set(out.keys())


def test_illegal_next_actions_and_padding_matter():
    td = _episode_batch()
    loss = _lan()
    reference = loss(td)["loss_td"].item()
    everything_legal = td.clone()
    everything_legal["next", "agents", "action_mask"].fill_(True)
    assert loss(everything_legal)["loss_td"].item() != pytest.approx(reference)
    no_mask = td.exclude(("collector", "mask"))  # the padding step now counts
    assert loss(no_mask)["loss_td"].item() != pytest.approx(reference)
    garbage = td.clone()  # what lies on padding steps is irrelevant
    garbage["agents", "observation"][1, 2] = 1e3
    garbage["next", "reward"][1, 2] = -1e3
    assert loss(garbage)["loss_td"].item() == pytest.approx(reference, rel=1e-6)


def test_mean_advantage_is_the_zero_mean_proxy_of_eq_3_20():
    td = _episode_batch()
    raw, mean = _lan(), _lan(mean_advantage=True)
    for loss in (raw, mean):
        loss.advantage_network_params["bias"].data.copy_(torch.tensor([2.0, -1.0, 0.5]))
    # the mean shifts every agent's advantages by a per-state constant: the loss changes ...
    assert mean(td)["loss_td"].item() != pytest.approx(raw(td)["loss_td"].item())
    # ... to the hand computation with A - mean_a A (the targets kept their initial zero bias)
    expected = _hand_lan_loss(td, adv_bias=[2.0, -1.0, 0.5], target_adv_bias=[0.0] * A, mean_advantage=True)
    assert mean(td)["loss_td"].item() == pytest.approx(expected, rel=1e-5)


def test_one_hot_actions_give_the_categorical_loss():
    td = _episode_batch()
    one_hot = td.clone()
    one_hot["agents", "action"] = nn.functional.one_hot(td["agents", "action"], A)
    assert _lan(action_space="one_hot")(one_hot)["loss_td"].item() == pytest.approx(
        _lan()(td)["loss_td"].item()
    )


def test_gradients_reach_both_recurrent_networks():
    torch.manual_seed(0)
    OBS, S = 5, 6
    adv = LocalAdvantageNetwork(OBS, A, N, hidden_size=8)
    value = CentralizedValue(8, OBS, A, N, S, hidden_size=16)
    loss = LANLoss(adv, value)
    td = _random_sequences(OBS, S)
    loss(td)["loss_td"].backward()
    for name, param in [*adv.named_parameters(), *value.named_parameters()]:
        assert param.grad is not None and param.grad.abs().sum() > 0, name


def _random_sequences(OBS, S, *, batch=3, steps=5, seed=0):
    g = torch.Generator().manual_seed(seed)
    full = {
        ("agents", "observation"): torch.randn(batch, steps + 1, N, OBS, generator=g),
        ("agents", "prev_action"): nn.functional.one_hot(
            torch.randint(A, (batch, steps + 1, N), generator=g), A
        ).float(),
        ("agents", "action_mask"): torch.ones(batch, steps + 1, N, A, dtype=torch.bool),
        "state": torch.randn(batch, steps + 1, S, generator=g),
        "is_init": torch.zeros(batch, steps + 1, 1, dtype=torch.bool),
    }
    full["is_init"][:, 0] = True
    return TensorDict(
        {
            **{k: v[:, :steps] for k, v in full.items()},
            ("agents", "action"): torch.randint(A, (batch, steps, N), generator=g),
            "next": TensorDict(
                {
                    **{k: v[:, 1:] for k, v in full.items()},
                    "reward": torch.randn(batch, steps, 1, generator=g),
                    "terminated": torch.zeros(batch, steps, 1, dtype=torch.bool),
                },
                [batch, steps],
            ),
        },
        batch_size=[batch, steps],
    )


def test_the_t_plus_one_pass_equals_the_sequence_then_step_pass(monkeypatch):
    torch.manual_seed(0)
    OBS, S = 5, 6
    adv = LocalAdvantageNetwork(OBS, A, N, hidden_size=8)
    value = CentralizedValue(8, OBS, A, N, S, hidden_size=16)
    td = _random_sequences(OBS, S)  # root and next: overlapping views of the same T + 1 steps
    copied = td.clone()  # same values, separate memory: the T + 1 layout is found by comparison
    key = ("agents", "observation")
    assert common_objectives._shifted_view(td[key], td["next", key], 1) is not None
    assert common_objectives._shifted_view(copied[key], copied["next", key], 1) is None
    assert common_objectives.extended_sequence(td, [("agents", "observation")]) is not None
    assert common_objectives.extended_sequence(copied, [("agents", "observation")]) is not None
    shuffled = td.clone()
    shuffled["next", "agents", "observation"] = shuffled["next", "agents", "observation"].flip(1)
    assert common_objectives.extended_sequence(shuffled, [("agents", "observation")]) is None
    for network_loss in (
        LANLoss(adv, value),
        ValueDecompositionLoss(
            LocalAdvantageNetwork(OBS, A, N, hidden_size=8, out_key=("agents", "action_value")),
            make_mixer("qmix", N, S),
        ),
    ):
        fast = network_loss(td)["loss_td"].item()
        assert network_loss(copied)["loss_td"].item() == pytest.approx(fast, rel=1e-6)
        with monkeypatch.context() as patch:
            patch.setattr(lan_objectives, "extended_sequence", lambda *args, **kwargs: None)
            patch.setattr(
                "torchrl_statebelief.objectives.value_decomposition.extended_sequence",
                lambda *args, **kwargs: None,
            )
            slow = network_loss(td)["loss_td"].item()
        assert fast == pytest.approx(slow, rel=1e-5)


def test_the_value_network_runs_on_valid_steps_only_with_the_same_loss_and_gradients(monkeypatch):
    torch.manual_seed(0)
    OBS, S = 5, 6
    adv = LocalAdvantageNetwork(OBS, A, N, hidden_size=8)
    value = CentralizedValue(8, OBS, A, N, S, hidden_size=16)
    loss = LANLoss(adv, value, pack_sequences=False)  # the padded computation (packed: test_packed_updates)
    td = _random_sequences(OBS, S, batch=4, steps=6)
    mask = torch.ones(4, 6, dtype=torch.bool)
    mask[0, 4:], mask[2, 1:] = False, False
    td["collector", "mask"] = mask
    seen = []
    value.register_forward_pre_hook(lambda module, args: seen.append(args[0].batch_size.numel()))

    def loss_and_grads():
        loss.zero_grad()
        out = loss(td)["loss_td"]
        out.backward()
        return out.item(), [param.grad.clone() for param in loss.parameters() if param.grad is not None]

    fast, fast_grads = loss_and_grads()
    assert seen == [int(mask.sum())] * 2  # online at t, target at t + 1: valid steps only
    original = LANLoss._run
    monkeypatch.setattr(
        LANLoss, "_run", lambda self, *args, valid=None, **kwargs: original(self, *args, **kwargs)
    )
    seen.clear()
    slow, slow_grads = loss_and_grads()
    assert seen == [mask.numel()] * 2
    assert fast == pytest.approx(slow, rel=1e-6)
    for a, b in zip(fast_grads, slow_grads, strict=True):
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-7)


def test_target_parameters_stay_fixed_until_the_updater_runs():
    torch.manual_seed(0)
    OBS, S = 5, 6
    loss = LANLoss(
        LocalAdvantageNetwork(OBS, A, N, hidden_size=8), CentralizedValue(8, OBS, A, N, S, hidden_size=16)
    )
    updater = HardUpdate(loss, value_network_update_interval=2)
    optim = torch.optim.Adam(loss.parameters(), lr=0.1)
    targets = [loss.target_advantage_network_params, loss.target_value_network_params]
    onlines = [loss.advantage_network_params, loss.value_network_params]
    before = [t.clone() for t in targets]
    td = _random_sequences(OBS, S)
    for _ in range(2):
        optim.zero_grad()
        loss(td)["loss_td"].backward()
        optim.step()
        for target, frozen in zip(targets, before, strict=True):
            assert (target == frozen).all(), "targets moved before the updater copied them"
        updater.step()
    for target, online in zip(targets, onlines, strict=True):  # the second step copies
        assert (target == online.data).all()
    assert not all((t == f).all() for t, f in zip(targets, before, strict=True))


def test_missing_entries_raise_naming_the_key():
    td = _episode_batch()
    loss = _lan()
    cases = [
        ([("next", "reward")], ("next", "reward")),
        ([("agents", "action")], ("agents", "action")),
        ([("next", "agents", "action_mask"), ("agents", "action_mask")], ("agents", "action_mask")),
    ]
    for excluded, named in cases:
        with pytest.raises(KeyError, match=re.escape(f"has no entry {named}")):
            loss(td.exclude(*excluded))


def test_action_mask_and_padding_mask_can_be_switched_off():
    td = _episode_batch()
    everything_legal = td.clone()
    everything_legal["agents", "action_mask"].fill_(True)
    everything_legal["next", "agents", "action_mask"].fill_(True)
    everything_valid = td.clone()
    everything_valid["collector", "mask"].fill_(True)
    loss = _lan()
    loss.set_keys(action_mask=None)  # not TorchRL's "back to the default": no mask at all
    assert loss.tensor_keys.action_mask is None
    without_masks = td.exclude(("agents", "action_mask"), ("next", "agents", "action_mask"))
    assert loss(without_masks)["loss_td"].item() == pytest.approx(_lan()(everything_legal)["loss_td"].item())
    loss = _lan()
    loss.set_keys(mask=None)
    assert loss(td.exclude(("collector", "mask")))["loss_td"].item() == pytest.approx(
        _lan()(everything_valid)["loss_td"].item()
    )
    loss.set_keys(reward=None)  # other keys keep TorchRL's meaning
    assert loss.tensor_keys.reward == "reward" and loss.tensor_keys.mask is None


def test_set_keys_and_options_are_validated():
    td = _episode_batch()
    renamed = td.clone()
    renamed["next", "rew"] = renamed["next", "reward"]
    loss = _lan()
    loss.set_keys(reward="rew")
    assert loss(renamed.exclude(("next", "reward")))["loss_td"].item() == pytest.approx(
        _lan()(td)["loss_td"].item()
    )
    with pytest.raises(ValueError):
        LANLoss(TableAdvantage(), StateValue(), action_space="binary")
    with pytest.raises(ValueError):
        LANLoss(TableAdvantage(), StateValue(), loss_function="huber")
    with pytest.raises(NotImplementedError):
        _lan().make_value_estimator(ValueEstimators.GAE, gamma=0.9)
    with pytest.raises(ValueError, match="lmbda"):
        _lan().make_value_estimator(ValueEstimators.TDLambda, gamma=0.9, lmbda=1.5)


def test_delay_value_false_bootstraps_from_the_online_networks():
    td = _episode_batch()
    loss = LANLoss(TableAdvantage(), StateValue(), delay_value=False)
    loss.make_value_estimator(gamma=GAMMA)
    loss.advantage_network_params["bias"].data.copy_(torch.tensor([0.1, 0.2, -0.3]))
    expected = _hand_lan_loss(td, adv_bias=[0.1, 0.2, -0.3], target_adv_bias=[0.1, 0.2, -0.3])
    assert loss(td)["loss_td"].item() == pytest.approx(expected, rel=1e-5)


def _hand_iql(td, mixer=None):
    total, count = 0.0, 0
    for b in range(B):
        for t in range(T):
            if not td["collector", "mask"][b, t]:
                continue
            r = td["next", "reward"][b, t, 0].item()
            term = float(td["next", "terminated"][b, t, 0])
            qs, nexts = [], []
            for i in range(N):
                qs.append(td["agents", "observation"][b, t, i, td["agents", "action"][b, t, i]].item())
                row = td["next", "agents", "observation"][b, t, i].tolist()
                legal = td["next", "agents", "action_mask"][b, t, i].tolist()
                nexts.append(max(x for j, x in enumerate(row) if legal[j]))
            if mixer == "vdn":
                total += (r + GAMMA * (1 - term) * sum(nexts) - sum(qs)) ** 2
                count += 1
            else:
                for q, n in zip(qs, nexts, strict=True):
                    total += (r + GAMMA * (1 - term) * n - q) ** 2
                    count += 1
    return total / count


@pytest.mark.parametrize("kind", ["iql", "vdn"])
def test_iql_and_vdn_match_hand_computations(kind):
    td = _episode_batch()
    loss = ValueDecompositionLoss(TableAdvantage(out_key=("agents", "action_value")), make_mixer(kind, N))
    loss.make_value_estimator(gamma=GAMMA)
    assert loss(td)["loss_td"].item() == pytest.approx(_hand_iql(td, kind), rel=1e-5)


def test_qmix_gradients_reach_agents_and_mixer():
    torch.manual_seed(0)
    OBS, S = 5, 6
    agent = LocalAdvantageNetwork(OBS, A, N, hidden_size=8, out_key=("agents", "action_value"))
    mixer = make_mixer("qmix", N, S, mixing_embed_dim=8)
    loss = ValueDecompositionLoss(agent, mixer)
    loss(_random_sequences(OBS, S))["loss_td"].backward()
    for name, param in [*agent.named_parameters(), *mixer.named_parameters()]:
        assert param.grad is not None and param.grad.abs().sum() > 0, name


def test_detached_agent_features_stop_the_value_gradient_at_the_advantage_network():
    torch.manual_seed(0)
    OBS, S = 5, 6
    td = _random_sequences(OBS, S)
    grads = {}
    for detach in (False, True):
        adv = LocalAdvantageNetwork(OBS, A, N, hidden_size=8)
        with torch.no_grad():  # A no longer depends on the encoder / GRU: only the value path remains
            adv.module[2].linear.weight.zero_()
        value = CentralizedValue(8, OBS, A, N, S, hidden_size=16)
        LANLoss(adv, value, detach_agent_features=detach)(td)["loss_td"].backward()
        grads[detach] = adv.module[1].grus[0].weight_hh_l0.grad
    assert grads[False].abs().sum() > 0
    assert grads[True] is None or grads[True].abs().sum() == 0


def test_soft_update_finds_the_target_parameters():
    from torchrl.objectives import SoftUpdate

    loss = _lan()
    updater = SoftUpdate(loss, tau=0.5)
    with torch.no_grad():
        loss.advantage_network_params["bias"].add_(2.0)
    updater.step()
    torch.testing.assert_close(loss.target_advantage_network_params["bias"].data, torch.ones(A))
