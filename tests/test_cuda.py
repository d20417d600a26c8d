"""The update path on a GPU: the packed recurrence and the packed losses on ``cuda`` (skipped without one)."""

from __future__ import annotations

import pytest
import torch
from torch import nn
from torch.nn.utils.rnn import pack_sequence

from torchrl_statebelief.modules.packed_gru import packed_gru

pytestmark = [
    pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device"),
    pytest.mark.filterwarnings("ignore:No target network updater"),
]


def test_packed_gru_on_cuda_matches_nn_gru():
    torch.manual_seed(0)
    gru = nn.GRU(3, 4).cuda()
    sequences = [torch.randn(n, 3, device="cuda", requires_grad=True) for n in (6, 4, 1)]
    packed = pack_sequence(sequences)
    h0 = torch.zeros(3, 4, device="cuda")
    reference, _ = gru(packed, h0.unsqueeze(0))
    out = packed_gru(gru, packed.data, h0, packed.batch_sizes.tolist())
    torch.testing.assert_close(out, reference.data, rtol=1e-5, atol=1e-6)
    expected = torch.autograd.grad(reference.data.sum(), sequences, retain_graph=True)
    for a, b in zip(torch.autograd.grad(out.sum(), sequences), expected, strict=True):
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("kind", ["lan", "qmix"])
def test_a_packed_update_on_cuda_equals_the_padded_one(kind):
    from test_packed_updates import _make, _padded_episodes

    batch = _padded_episodes().to("cuda")
    padded = _make(kind, pack=False).to("cuda")(batch.clone())["loss_td"]
    packed = _make(kind, pack=True).to("cuda")(batch.clone())["loss_td"]
    assert packed.device.type == "cuda"
    torch.testing.assert_close(packed, padded, rtol=1e-5, atol=1e-6)
