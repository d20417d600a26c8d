"""TD(λ) targets of the LAN and value-decomposition losses: hand-computed λ-returns, TD(0) at λ = 0."""

from __future__ import annotations

import pytest
import torch
from test_lan_loss import GAMMA, StateValue, TableAdvantage, _episode_batch, _random_sequences
from torchrl.objectives.utils import ValueEstimators

from torchrl_statebelief.modules.lan import CentralizedValue, LocalAdvantageNetwork
from torchrl_statebelief.objectives.lan import LANLoss
from torchrl_statebelief.objectives.value_decomposition import ValueDecompositionLoss, make_mixer

pytestmark = pytest.mark.filterwarnings("ignore:No target network updater")
LAMBDA = 0.6


def _lan(lmbda=None, **kwargs):
    return _estimated(LANLoss(TableAdvantage(), StateValue(), **kwargs), lmbda)


def _hand_lan_lambda_loss(td, target_bias):
    """λ-returns by loops: per episode row and agent, backwards from its last real step."""
    total, count = 0.0, 0
    batch, steps, agents, actions = td["agents", "observation"].shape
    for b in range(batch):
        real = [t for t in range(steps) if td["collector", "mask"][b, t]]
        for i in range(agents):
            targets, following = {}, None
            for t in reversed(real):
                r = td["next", "reward"][b, t, 0].item()
                not_done = 1.0 - float(td["next", "terminated"][b, t, 0])
                online = td["next", "agents", "observation"][b, t, i].tolist()
                legal = td["next", "agents", "action_mask"][b, t, i].tolist()
                best = max((x, j) for j, x in enumerate(online) if legal[j])[1]  # double Q: online argmax
                bootstrap = td["next", "state"][b, t, 0].item() + online[best] + target_bias[best]
                later = bootstrap if following is None else (1 - LAMBDA) * bootstrap + LAMBDA * following
                targets[t] = following = r + GAMMA * not_done * later
            for t in real:
                a = td["agents", "action"][b, t, i].item()
                q = td["state"][b, t, 0].item() + td["agents", "observation"][b, t, i, a].item()
                total += (targets[t] - q) ** 2
                count += 1
    return total / count


def test_lan_lambda_returns_match_hand_computation():
    td = _episode_batch()
    loss = _lan(LAMBDA)
    target_bias = [0.3, -0.2, 0.5]
    loss.target_advantage_network_params["bias"].data.copy_(torch.tensor(target_bias))
    assert loss(td)["loss_td"].item() == pytest.approx(_hand_lan_lambda_loss(td, target_bias), rel=1e-5)
    assert loss(td)["loss_td"].item() != pytest.approx(_lan()(td)["loss_td"].item(), rel=1e-3)  # λ matters


def test_lambda_zero_is_td0_and_a_done_flag_cuts_the_return():
    td = _episode_batch()
    for make in (_lan, _table_qmix):
        assert make(0.0)(td)["loss_td"].item() == pytest.approx(make()(td)["loss_td"].item(), rel=1e-6)
    cut = td.clone()
    cut["next", "done"] = torch.zeros(2, 3, 1, dtype=torch.bool)
    cut["next", "done"][:, 0] = True  # every row's episode ends at t = 0 (a time limit): one-step at t = 0
    one_step_at_0 = _lan()(cut[:, :1].clone().set(("collector", "mask"), cut["collector", "mask"][:, :1]))
    rest = _lan(1.0)(cut[:, 1:].clone().set(("collector", "mask"), cut["collector", "mask"][:, 1:]))
    whole = _lan(1.0)(cut)
    real = cut["collector", "mask"].sum().item()
    expected = (one_step_at_0["loss_td"].item() * 2 + rest["loss_td"].item() * (real - 2)) / real
    assert whole["loss_td"].item() == pytest.approx(expected, rel=1e-5)


def _estimated(loss, lmbda):
    if lmbda is None:
        loss.make_value_estimator(gamma=GAMMA)
    else:
        loss.make_value_estimator(ValueEstimators.TDLambda, gamma=GAMMA, lmbda=lmbda)
    return loss


def _table_qmix(lmbda=None):
    torch.manual_seed(0)
    return _estimated(
        ValueDecompositionLoss(TableAdvantage(("agents", "action_value")), make_mixer("qmix", 2, 4)), lmbda
    )


def _qmix(lmbda=None, *, seed, pack=True):
    torch.manual_seed(seed)
    agent = LocalAdvantageNetwork(5, 3, 2, hidden_size=8, out_key=("agents", "action_value"))
    return _estimated(ValueDecompositionLoss(agent, make_mixer("qmix", 2, 6), pack_sequences=pack), lmbda)


def test_packed_and_padded_lambda_targets_agree():
    torch.manual_seed(0)
    td = _random_sequences(5, 6, batch=4, steps=6)
    mask = torch.ones(4, 6, dtype=torch.bool)
    mask[0, 4:], mask[2, 1:] = False, False
    td["collector", "mask"] = mask
    adv = LocalAdvantageNetwork(5, 3, 2, hidden_size=8)
    value = CentralizedValue(8, 5, 3, 2, 6, hidden_size=16)
    packed, padded = LANLoss(adv, value), LANLoss(adv, value, pack_sequences=False)
    qmix_packed, qmix_padded = _qmix(LAMBDA, seed=1), _qmix(LAMBDA, seed=1, pack=False)
    for loss in (packed, padded):
        loss.make_value_estimator(ValueEstimators.TDLambda, gamma=GAMMA, lmbda=LAMBDA)
    assert packed(td.clone())["loss_td"].item() == pytest.approx(
        padded(td.clone())["loss_td"].item(), rel=1e-5
    )
    assert qmix_packed(td.clone())["loss_td"].item() == pytest.approx(
        qmix_padded(td.clone())["loss_td"].item(), rel=1e-5
    )


def test_a_flat_batch_is_refused_for_lambda_targets():
    td = _random_sequences(5, 6, batch=1, steps=6)[0]  # [T]: one trajectory, flat
    with pytest.raises(ValueError, match=r"TD\(λ\) targets need \[B, T\] sequence batches"):
        _qmix(LAMBDA, seed=0)(td)
