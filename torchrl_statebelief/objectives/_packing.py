"""Packed updates: the real steps of a padded ``[B, T]`` episode batch, as one flat batch for the networks.

Episode replay pads each episode to the longest of its batch; the TD losses (``pack_sequences=True``)
run their networks on the real steps only, each episode's ``L + 1`` steps (its observations and the
one after its last transition) as one trajectory of a flat batch, and every loss term on the ``R``
real steps.
"""

from __future__ import annotations

from typing import NamedTuple

import torch
from tensordict import TensorDictBase

from torchrl_statebelief.modules.common import TRAJ_IDS
from torchrl_statebelief.modules.multi_agent_gru import PADDED_ABOVE

__all__ = ["RealSteps", "packed_extended", "real_steps"]


class RealSteps(NamedTuple):
    """The real steps of a padded ``[B, T]`` batch and where they are in its packed extended sequence."""

    mask: torch.Tensor
    """``[B, T]``: the real steps (each row's first ``L_b``)."""
    extended: torch.Tensor
    """``[B, T + 1]``: the steps of the extended sequence they read (``t ≤ L_b`` of rows with ``L_b > 0``)."""
    now: torch.Tensor
    """``[R]``: the row of ``packed_extended`` holding real step ``(b, t)`` (in ``batch[mask]`` order)."""
    following: torch.Tensor
    """``[R]``: the row holding ``(b, t + 1)``, the step the target bootstraps from."""


def real_steps(mask: torch.Tensor | None, batch_ndim: int) -> RealSteps | None:
    """The :class:`RealSteps` of a ``[B, T]`` padding ``mask`` whose rows are real, then padding.

    ``None`` when packing does not apply or does not pay: no mask, not ``[B, T]``, a row with padding
    before a real step (not an episode-replay layout), or real steps filling at least
    ``PADDED_ABOVE`` of the batch (little padding to skip: the padded computation is faster).

    Examples:
        >>> steps = real_steps(torch.tensor([[True, True, False], [True, False, False]]), 2)
        >>> steps.now.tolist(), steps.following.tolist()
        ([0, 1, 3], [1, 2, 4])
    """
    if mask is None or batch_ndim != 2:
        return None
    lengths = mask.sum(-1)
    if int(lengths.sum()) >= PADDED_ABOVE * mask.numel():
        return None
    columns = torch.arange(mask.shape[-1] + 1, device=mask.device)
    if not torch.equal(columns[:-1] < lengths.unsqueeze(-1), mask):
        return None
    extended_lengths = torch.where(lengths > 0, lengths + 1, 0)
    row_start = torch.cumsum(extended_lengths, 0) - extended_lengths
    row, column = mask.nonzero(as_tuple=True)
    now = row_start[row] + column
    return RealSteps(mask, columns < extended_lengths.unsqueeze(-1), now, now + 1)


def packed_extended(extended: TensorDictBase, steps: RealSteps) -> TensorDictBase:
    """The steps of the ``[B, T + 1]`` ``extended`` sequence that real steps read, as one flat batch.

    Each row is one trajectory, numbered in ``("collector", "traj_ids")``, so the recurrent networks
    unroll each from its own first step (a ``PackedSequence``: the real steps only).
    """
    flat = extended[steps.extended]
    rows = torch.arange(steps.extended.shape[0], device=steps.extended.device)
    flat.set(TRAJ_IDS, rows.unsqueeze(-1).expand_as(steps.extended)[steps.extended])
    return flat
