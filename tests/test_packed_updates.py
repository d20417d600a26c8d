"""Packed updates: on padded episode batches the TD losses compute the real steps only (each episode's
``L + 1`` steps as one ``PackedSequence``, heads, values, mixers and loss terms on the real steps), with the
loss, gradients and priorities of the padded computation."""

from __future__ import annotations

import pytest
import torch
from test_flat_batches import HIDDEN, OBS, A, N, S, _rows

from torchrl_statebelief.modules.lan import CentralizedValue, LocalAdvantageNetwork
from torchrl_statebelief.modules.multi_agent_gru import MultiAgentGRU
from torchrl_statebelief.objectives.lan import LANLoss
from torchrl_statebelief.objectives.value_decomposition import ValueDecompositionLoss, make_mixer

pytestmark = pytest.mark.filterwarnings("ignore:No target network updater")


def _make(kind: str, *, pack: bool):
    torch.manual_seed(0)
    if kind == "lan":
        adv = LocalAdvantageNetwork(OBS, A, N, hidden_size=HIDDEN)
        return LANLoss(adv, CentralizedValue(HIDDEN, OBS, A, N, S, hidden_size=16), pack_sequences=pack)
    agent = LocalAdvantageNetwork(OBS, A, N, hidden_size=HIDDEN, out_key=("agents", "action_value"))
    mixer = None if kind == "iql" else make_mixer(kind, N, S, mixing_embed_dim=8)
    return ValueDecompositionLoss(agent, mixer, pack_sequences=pack)


def _padded_episodes():
    """Five episodes of lengths 6, 2, 4, 1 and 0 (an empty row), padded to 6 steps; row 0 terminates."""
    rows = _rows(batch=5, steps=6, seed=3)
    lengths = torch.tensor([6, 2, 4, 1, 0])
    rows["collector", "mask"] = torch.arange(6) < lengths.unsqueeze(-1)
    return rows


def _loss_grads_priorities(loss, batch):
    loss.zero_grad()
    out = loss(batch)
    out["loss_td"].backward()
    grads = {name: p.grad.clone() for name, p in loss.named_parameters() if p.grad is not None}
    return out.detach(), grads, batch["td_error"].clone()


@pytest.mark.parametrize("kind", ["lan", "qmix", "vdn", "iql"])
def test_a_packed_update_equals_the_padded_one(kind):
    batch = _padded_episodes()
    expected, expected_grads, expected_priority = _loss_grads_priorities(
        _make(kind, pack=False), batch.clone()
    )
    got, grads, priority = _loss_grads_priorities(_make(kind, pack=True), batch.clone())
    for key in expected.keys():
        torch.testing.assert_close(got[key], expected[key], rtol=1e-6, atol=1e-6)
    assert grads.keys() == expected_grads.keys() and len(grads) > 0
    for name, grad in grads.items():
        torch.testing.assert_close(grad, expected_grads[name], rtol=1e-5, atol=1e-6, msg=name)
    torch.testing.assert_close(priority, expected_priority, rtol=1e-6, atol=1e-6)
    assert bool((priority[~batch["collector", "mask"]] == 0).all())


@pytest.mark.parametrize("kind", ["lan", "qmix"])
def test_a_packed_update_with_priority_weights_equals_the_padded_one(kind):
    batch = _padded_episodes()
    batch["priority_weight"] = torch.tensor([[0.5], [1.0], [2.0], [0.25], [1.0]]).expand(5, 6).clone()
    expected = _make(kind, pack=False)(batch.clone())["loss_td"]
    torch.testing.assert_close(
        _make(kind, pack=True)(batch.clone())["loss_td"], expected, rtol=1e-6, atol=1e-7
    )


def test_the_recurrent_pass_sees_each_episodes_real_steps_and_its_next_step_only(monkeypatch):
    batch = _padded_episodes()
    seen = []
    forward = MultiAgentGRU.forward

    def recording(self, tensordict):
        seen.append(tensordict.batch_size)
        return forward(self, tensordict)

    monkeypatch.setattr(MultiAgentGRU, "forward", recording)
    _make("lan", pack=True)(batch)
    real = int(batch["collector", "mask"].sum())
    episodes = int(batch["collector", "mask"].any(-1).sum())
    assert seen == [torch.Size([real + episodes])] * 2  # online and target: L + 1 steps per episode
    seen.clear()
    _make("lan", pack=False)(batch)  # the padded computation runs every step of the T + 1 sequences
    assert seen == [torch.Size([5, 7])] * 2
