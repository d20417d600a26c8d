"""The packed GRU recurrence equals nn.GRU, forward and backward, and MultiAgentGRU's flat-batch pass over
trajectories of unequal lengths equals running each trajectory on its own."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from torch import nn
from torch.nn.utils.rnn import pack_sequence
from torchrl.modules import set_recurrent_mode

from torchrl_statebelief.modules.common import packed_layout
from torchrl_statebelief.modules.multi_agent_gru import MultiAgentGRU
from torchrl_statebelief.modules.packed_gru import packed_gru


def test_packed_gru_matches_nn_gru_on_a_packed_sequence_forward_and_backward():
    torch.manual_seed(0)
    gru = nn.GRU(3, 4).double()
    sequences = [torch.randn(n, 3, dtype=torch.float64, requires_grad=True) for n in (6, 4, 4, 1)]
    h0 = torch.randn(4, 4, dtype=torch.float64, requires_grad=True)
    packed = pack_sequence(sequences)
    reference, _ = gru(packed, h0.unsqueeze(0))
    out = packed_gru(gru, packed.data, h0, packed.batch_sizes.tolist())
    torch.testing.assert_close(out, reference.data, rtol=0, atol=1e-12)
    weights = torch.randn_like(out)
    inputs = [*sequences, h0, *gru.parameters()]
    expected = torch.autograd.grad((reference.data * weights).sum(), inputs, retain_graph=True)
    got = torch.autograd.grad((out * weights).sum(), inputs)
    for a, b in zip(got, expected, strict=True):
        torch.testing.assert_close(a, b, rtol=0, atol=1e-12)


def test_packed_gru_without_gradients_gives_the_same_outputs():
    torch.manual_seed(0)
    gru = nn.GRU(3, 4)
    packed = pack_sequence([torch.randn(5, 3), torch.randn(3, 3)])
    h0 = torch.randn(2, 4)
    with_graph = packed_gru(gru, packed.data, h0, packed.batch_sizes.tolist())
    with torch.no_grad():
        without = packed_gru(gru, packed.data, h0, packed.batch_sizes.tolist())
    assert with_graph.requires_grad and not without.requires_grad
    torch.testing.assert_close(without, with_graph.detach(), rtol=0, atol=0)


def test_packed_gru_refuses_a_stacked_gru():
    with pytest.raises(ValueError, match="one-layer, unidirectional"):
        packed_gru(nn.GRU(3, 4, num_layers=2), torch.zeros(2, 3), torch.zeros(1, 4), [1, 1])


def test_the_packed_layout_orders_steps_time_major_longest_first():
    starts = torch.tensor([True, False, True, False, False, True])  # lengths 2, 3, 1
    layout = packed_layout(starts)
    assert layout.sorted_indices.tolist() == [1, 0, 2] and layout.batch_sizes.tolist() == [3, 2, 1]
    # t = 0: trajectories 1, 0, 2; t = 1: 1, 0; t = 2: 1
    assert layout.index.tolist() == [1, 4, 0, 3, 5, 2]


@pytest.mark.parametrize("share_params", [True, False])
def test_a_flat_batch_of_unequal_trajectories_gives_each_trajectorys_own_pass(share_params):
    torch.manual_seed(0)
    N, F, H = 3, 4, 5
    gru = MultiAgentGRU(F, H, n_agents=N, share_params=share_params)
    lengths = [7, 1, 3, 2]  # fill 13 / 28: the packed recurrence
    x = torch.randn(sum(lengths), N, F, requires_grad=True)
    traj = torch.repeat_interleave(torch.arange(len(lengths)), torch.tensor(lengths))
    flat = TensorDict({("agents", "embedding"): x, ("collector", "traj_ids"): traj}, [sum(lengths)])
    with set_recurrent_mode(True):
        out = gru(flat)["agents", "history"]
        rows = [
            gru(TensorDict({("agents", "embedding"): part[None]}, [1, part.shape[0]]))["agents", "history"][0]
            for part in x.split(lengths)
        ]
    torch.testing.assert_close(out, torch.cat(rows), rtol=0, atol=1e-6)
    (grad,) = torch.autograd.grad(out.square().sum(), x, retain_graph=True)
    (expected,) = torch.autograd.grad(torch.cat(rows).square().sum(), x)
    torch.testing.assert_close(grad, expected, rtol=1e-5, atol=1e-6)
