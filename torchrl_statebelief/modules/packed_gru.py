"""A GRU over packed sequences whose cost is the sequences' real steps, forward and backward.

``nn.GRU`` on a :class:`~torch.nn.utils.rnn.PackedSequence` computes the real steps only, but on CPU
its backward zero-fills a gradient the size of the whole packed input at every time step (the
input-gate projection is sliced per step), so a 70-step batch pays 70 full-size fills: slower than
the padded computation. :func:`packed_gru` runs the same recurrence with a hand-written backward:
the input projection for all steps in one matrix product, then per step one product with the
recurrent weights on the sequences still running, and the weight gradients in one product at the
end. Same numbers as ``nn.GRU`` (gate order ``r, z, n``; ``n = tanh(W_in x + b_in + r ⊙ (W_hn h +
b_hn))``, ``h' = (1 − z) ⊙ n + z ⊙ h``).

Example:
    >>> import torch
    >>> from torch import nn
    >>> from torch.nn.utils.rnn import pack_sequence
    >>> gru = nn.GRU(3, 4)
    >>> packed = pack_sequence([torch.randn(5, 3), torch.randn(2, 3)])
    >>> reference, _ = gru(packed)
    >>> out = packed_gru(gru, packed.data, torch.zeros(2, 4), packed.batch_sizes.tolist())
    >>> torch.allclose(out, reference.data, atol=1e-6)
    True
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor, nn

__all__ = ["packed_gru"]


def packed_gru(gru: nn.GRU, data: Tensor, h0: Tensor, batch_sizes: Sequence[int]) -> Tensor:
    """The outputs of ``gru`` (one layer, unidirectional) on packed ``data``.

    Args:
        gru: the cell's weights (``weight_ih_l0``, ``weight_hh_l0``, ``bias_ih_l0``, ``bias_hh_l0``).
        data: ``[Σ batch_sizes, input_size]``, time-major, longest sequence first (``PackedSequence.data``).
        h0: ``[batch_sizes[0], hidden_size]``: the initial states, in the same (sorted) order.
        batch_sizes: how many sequences are still running at each step (non-increasing).

    Returns:
        ``[Σ batch_sizes, hidden_size]``: the hidden state after each step, in ``data``'s order.
    """
    if gru.num_layers != 1 or gru.bidirectional or not gru.bias:
        raise ValueError("packed_gru takes a one-layer, unidirectional nn.GRU with biases.")
    gates_in = torch.addmm(gru.bias_ih_l0, data, gru.weight_ih_l0.t())
    sizes = tuple(int(b) for b in batch_sizes)
    needs_grad = torch.is_grad_enabled() and any(
        t.requires_grad for t in (gates_in, h0, gru.weight_hh_l0, gru.bias_hh_l0)
    )
    if not needs_grad:  # a target network's pass: nothing to keep for a backward
        return _steps(gates_in, h0, gru.weight_hh_l0, gru.bias_hh_l0, sizes)[0]
    return _Recurrence.apply(gates_in, h0, gru.weight_hh_l0, gru.bias_hh_l0, sizes)


def _steps(
    gates_in: Tensor, h0: Tensor, w_hh: Tensor, b_hh: Tensor, batch_sizes: tuple[int, ...]
) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """The forward recurrence: the outputs and, for a backward, ``W_hh h + b_hh``, ``[r, z]`` and ``n``."""
    H = h0.shape[-1]
    total = gates_in.shape[0]
    out = gates_in.new_empty(total, H)
    gates_h = gates_in.new_empty(total, 3 * H)
    reset_update = gates_in.new_empty(total, 2 * H)
    candidate = gates_in.new_empty(total, H)
    w_t = w_hh.t()
    h, start = h0, 0
    for b in batch_sizes:
        rows = slice(start, start + b)
        h_prev = h[:b]
        gh = torch.addmm(b_hh, h_prev, w_t, out=gates_h[rows])
        rz = torch.add(gates_in[rows, : 2 * H], gh[:, : 2 * H], out=reset_update[rows]).sigmoid_()
        n = torch.addcmul(gates_in[rows, 2 * H :], rz[:, :H], gh[:, 2 * H :], out=candidate[rows])
        n.tanh_()
        h = torch.addcmul(n, rz[:, H:], h_prev - n, out=out[rows])
        start += b
    return out, gates_h, reset_update, candidate


class _Recurrence(torch.autograd.Function):
    """``h_t = GRU(gates_in_t, h_{t-1})`` over packed steps, with its backward through time."""

    @staticmethod
    def forward(ctx, gates_in: Tensor, h0: Tensor, w_hh: Tensor, b_hh: Tensor, batch_sizes: tuple[int, ...]):
        H = h0.shape[-1]
        out, gates_h, reset_update, candidate = _steps(gates_in, h0, w_hh, b_hh, batch_sizes)
        previous = torch.cat([h0, out])[_previous_rows(batch_sizes, h0.device)]
        r, z = reset_update[:, :H], reset_update[:, H:]
        # the local derivatives, for every step at once
        d_candidate = (1 - z) * (1 - candidate * candidate)  # ∂h'/∂(n's pre-activation)
        d_update = (previous - candidate) * z * (1 - z)  # ∂h'/∂(z's pre-activation)
        d_reset = gates_h[:, 2 * H :] * r * (1 - r)  # ∂(n's pre-activation)/∂(r's pre-activation)
        ctx.save_for_backward(w_hh, r, z, d_candidate, d_update, d_reset, previous)
        ctx.batch_sizes, ctx.sequences = batch_sizes, h0.shape[0]
        return out

    @staticmethod
    def backward(ctx, grad_out: Tensor):
        w_hh, r, z, d_candidate, d_update, d_reset, previous = ctx.saved_tensors
        H = w_hh.shape[1]
        total = grad_out.shape[0]
        grad_gates_h = grad_out.new_empty(total, 3 * H)  # ∂L/∂(W_hh h + b_hh): r, z, n parts
        grad_candidate = grad_out.new_empty(total, H)  # ∂L/∂(n's pre-activation)
        # ∂L/∂h of the step after, in two buffers taking turns; going back in time the running sequences
        # only grow, so the rows a step reads beyond the ones written since are still zero
        grad_h, spare = grad_out.new_zeros(ctx.sequences, H), grad_out.new_zeros(ctx.sequences, H)
        end = total
        for b in reversed(ctx.batch_sizes):
            rows = slice(end - b, end)
            end -= b
            grad = grad_h[:b] + grad_out[rows]
            grad_n = torch.mul(grad, d_candidate[rows], out=grad_candidate[rows])
            torch.mul(grad, d_update[rows], out=grad_gates_h[rows, H : 2 * H])
            torch.mul(grad_n, d_reset[rows], out=grad_gates_h[rows, :H])
            torch.mul(grad_n, r[rows], out=grad_gates_h[rows, 2 * H :])
            torch.addmm(grad * z[rows], grad_gates_h[rows], w_hh, out=spare[:b])
            grad_h, spare = spare, grad_h
        grad_gates_in = torch.cat([grad_gates_h[:, : 2 * H], grad_candidate], dim=1)
        return grad_gates_in, grad_h, grad_gates_h.t() @ previous, grad_gates_h.sum(0), None


def _previous_rows(batch_sizes: tuple[int, ...], device: torch.device) -> Tensor:
    """For each packed row, its hidden state's row one step earlier in ``cat([h0, out])``."""
    sizes = torch.tensor(batch_sizes, device=device)
    offsets = torch.cumsum(sizes, 0) - sizes
    step = torch.repeat_interleave(torch.arange(sizes.numel(), device=device), sizes)
    position = torch.arange(int(sizes.sum()), device=device) - offsets[step]
    earlier = torch.cat([offsets.new_zeros(1), offsets[:-1]])[step] + sizes[0]  # out's rows follow h0's
    return torch.where(step == 0, position, earlier + position)
