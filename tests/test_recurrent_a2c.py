"""RecurrentEncoder's POPGym input projection and make_actor_critic's POPGym initialisation, by hand."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from torch import nn

from torchrl_statebelief.modules.recurrent_a2c import RecurrentEncoder, make_actor_critic


def test_the_input_projection_is_popgyms_feature_map_then_preprocessor():
    torch.manual_seed(0)
    encoder = RecurrentEncoder(2, hidden_size=5, input_projection=8)
    first, norm, second, activation = encoder.project
    assert (
        isinstance(norm, nn.LayerNorm)
        and not norm.elementwise_affine
        and isinstance(activation, nn.LeakyReLU)
    )
    assert encoder.cell.input_size == 8
    observation, previous = torch.randn(3, 2), torch.randn(3, 5)
    z = first(observation)
    z = (z - z.mean(-1, keepdim=True)) / torch.sqrt(z.var(-1, unbiased=False, keepdim=True) + norm.eps)
    z = nn.functional.leaky_relu(second(z))
    expected = encoder.cell(z, previous)
    assert torch.allclose(encoder.step(observation, previous), expected, atol=1e-6)
    for layer in (first, second):  # orthogonal: the rows (8 x 2: the columns) are orthonormal
        w = layer.weight
        gram = w.T @ w if w.shape[0] > w.shape[1] else w @ w.T
        assert torch.allclose(gram, torch.eye(gram.shape[0]), atol=1e-5)


def test_without_a_projection_the_gru_reads_the_observation():
    encoder = RecurrentEncoder(2, hidden_size=5)
    observation, previous = torch.randn(3, 2), torch.randn(3, 5)
    assert isinstance(encoder.project, nn.Identity)
    assert torch.equal(encoder.step(observation, previous), encoder.cell(observation, previous))


@pytest.mark.parametrize("value", [0, -3, True, 2.5])
def test_a_bad_projection_width_is_refused(value):
    with pytest.raises(ValueError, match="input_projection must be a positive int"):
        RecurrentEncoder(2, input_projection=value)


def test_popgym_init_orthogonal_hidden_small_outputs_near_uniform_policy():
    torch.manual_seed(0)
    actor, critic = make_actor_critic("h", 16, 4, hidden=(16, 16), orthogonal_init=True)
    policy_mlp, value_mlp = actor.module[0].module, critic.module
    for net, outputs in ((policy_mlp, 4), (value_mlp, 1)):
        linears = [m for m in net if isinstance(m, nn.Linear)]
        assert len(linears) == 3 and linears[-1].out_features == outputs
        for layer in linears[:-1]:
            assert torch.allclose(layer.weight @ layer.weight.T, torch.eye(16), atol=1e-5)
        assert linears[-1].weight.std() < 0.02
    td = TensorDict({"h": torch.randn(256, 16)}, [256])
    logits = actor(td.clone())["logits"]
    assert (logits - logits.mean(-1, keepdim=True)).abs().max() < 0.2  # near uniform, whatever the input
    default_actor, _ = make_actor_critic("h", 16, 4, hidden=(16, 16))
    default_first = default_actor.module[0].module[0].weight
    assert not torch.allclose(default_first @ default_first.T, torch.eye(16), atol=1e-2)  # the default is not
