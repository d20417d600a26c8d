"""TD(λ) targets for the episode losses: λ-returns built backwards along each ``[B, T]`` row.

With ``B_t`` the one-step bootstrap at ``t + 1`` (the target networks' value of the online argmax) and
``d_t`` the termination flag, the target at ``t`` is

``G_t = r_t + γ (1 − d_t) [(1 − λ) B_t + λ G_{t+1}]`` while the episode goes on at ``t + 1``, and
``G_t = r_t + γ (1 − d_t) B_t`` at its last step in the batch (the end of its row, a done flag, padding).

``λ = 0`` is the TD(0) target; this is PyMARL's ``build_td_lambda_targets`` (Q(λ) without trace cutting)
[PyMARL], which LAN's protocol switches off [Thesis §3.6.2] and which the LAN ablations can switch on.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase

from torchrl_statebelief import keys

__all__ = ["lambda_returns", "lambda_targets"]


def lambda_returns(
    reward: torch.Tensor,
    not_done: torch.Tensor,
    bootstrap: torch.Tensor,
    continues: torch.Tensor,
    *,
    gamma: float,
    lmbda: float,
) -> torch.Tensor:
    """λ-returns of ``[B, T, ...]`` rows (time is dim 1).

    Args:
        reward, not_done: ``[B, T, 1]`` (or broadcastable to ``bootstrap``).
        bootstrap: ``B_t`` ``[B, T, k]``.
        continues: bool ``[B, T, 1]``: step ``t + 1`` of the row continues the episode of step ``t``.

    Keyword Args:
        gamma: the discount.
        lmbda: λ in ``[0, 1]``.

    Examples:
        >>> r, nd = torch.ones(1, 3, 1), torch.ones(1, 3, 1)
        >>> go_on = torch.tensor([True, True, False]).view(1, 3, 1)
        >>> lambda_returns(r, nd, torch.zeros(1, 3, 1), go_on, gamma=0.5, lmbda=1.0).flatten().tolist()
        [1.75, 1.5, 1.0]
    """
    one_step = reward + gamma * not_done * bootstrap
    returns = one_step.clone()
    for t in range(reward.shape[1] - 2, -1, -1):
        blended = reward[:, t] + gamma * not_done[:, t] * (
            (1.0 - lmbda) * bootstrap[:, t] + lmbda * returns[:, t + 1]
        )
        returns[:, t] = torch.where(continues[:, t], blended, one_step[:, t])
    return returns


def lambda_targets(
    source: TensorDictBase,
    reward: torch.Tensor,
    not_done: torch.Tensor,
    bootstrap: torch.Tensor,
    *,
    mask: torch.Tensor | None,
    rows: torch.Tensor | None,
    end_keys: tuple[object, ...],
    gamma: float,
    lmbda: float,
    owner: str,
) -> torch.Tensor:
    """The TD(λ) targets of a loss's batch, in the layout of its ``reward`` / ``bootstrap`` entries.

    Args:
        source: the loss's ``[B, T]`` batch (its flags under ``("next", key)`` for ``end_keys`` — done,
            truncated — and ``"is_init"`` mark where episodes end and start inside a row).
        reward, not_done, bootstrap: per step, ``[B, T, ...]``, or ``[R, ...]`` at the real steps ``rows``.

    Keyword Args:
        mask: the padding mask ``[B, T]`` of an unpacked batch (``None``: every step real).
        rows: the real steps ``[B, T]`` of a packed batch (``None``: unpacked).

    Raises:
        ValueError: a batch that is not ``[B, T]`` sequences (flat batches carry no rows to run along).
    """
    if source.batch_dims != 2:
        raise ValueError(
            f"{owner}: TD(λ) targets need [B, T] sequence batches (episode replay); got a batch of shape "
            f"{tuple(source.batch_size)}. Use the TD(0) target (make_value_estimator()) for flat batches."
        )
    shape = source.batch_size

    def full(value: torch.Tensor) -> torch.Tensor:
        if rows is None:
            return value
        out = value.new_zeros(*shape, *value.shape[1:])
        out[rows] = value
        return out

    valid = rows if rows is not None else mask
    valid = torch.ones(shape, dtype=torch.bool, device=reward.device) if valid is None else valid
    ends = torch.zeros_like(valid)
    for key in end_keys:
        flag = source.get(keys.next_key(key), None)
        if flag is not None:
            ends |= flag.reshape(shape).to(torch.bool)
    starts = source.get(keys.IS_INIT, None)
    starts = torch.zeros_like(valid) if starts is None else starts.reshape(shape).to(torch.bool)
    continues = torch.zeros_like(valid)
    continues[:, :-1] = valid[:, 1:] & ~ends[:, :-1] & ~starts[:, 1:]
    returns = lambda_returns(
        full(reward), full(not_done), full(bootstrap), continues.unsqueeze(-1), gamma=gamma, lmbda=lmbda
    )
    return returns if rows is None else returns[rows]
