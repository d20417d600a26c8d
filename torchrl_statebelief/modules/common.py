"""Building blocks shared by the networks: a fully connected network, input encodings, size checks.

Examples:
    >>> import torch
    >>> mlp(4, (8,), 2)(as_features(torch.tensor([1, 3]), 4, torch.Size([2]), name="observation")).shape
    torch.Size([2, 2])
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import Tensor, nn

__all__ = ["EMPTY_SHAPE", "as_features", "as_one_hot", "mlp", "positive_int"]

EMPTY_SHAPE = torch.Size()
"""The default ``sample_shape`` / ``batch_shape``: one sample, no batch dimensions."""


def mlp(
    in_features: int,
    hidden: Sequence[int],
    out_features: int | None,
    *,
    activation: type[nn.Module] = nn.ELU,
) -> nn.Sequential:
    """A fully connected network ``in → hidden... → out`` (activation after every hidden layer).

    Args:
        in_features: input size.
        hidden: hidden widths (may be empty).
        out_features: output size; ``None`` ends on the last hidden layer (activated).

    Keyword Args:
        activation: the activation class. Defaults to :class:`torch.nn.ELU`.

    Examples:
        >>> net = mlp(3, (8, 8), 2)
        >>> net(torch.zeros(5, 3)).shape
        torch.Size([5, 2])
    """
    layers: list[nn.Module] = []
    width = in_features
    for h in hidden:
        layers += [nn.Linear(width, int(h)), activation()]
        width = int(h)
    if out_features is not None:
        layers.append(nn.Linear(width, out_features))
    return nn.Sequential(*layers)


def as_one_hot(action: Tensor, num_actions: int, batch_shape: torch.Size, *, name: str = "action") -> Tensor:
    """An action as a float one-hot ``[*batch_shape, num_actions]``.

    Accepts an integer index ``[*B]`` or ``[*B, 1]``, or a one-hot / float vector ``[*B, A]``.

    Raises:
        ValueError: another shape, or an index outside ``[0, num_actions)``.

    Examples:
        >>> as_one_hot(torch.tensor([2, 0]), 3, torch.Size([2])).tolist()
        [[0.0, 0.0, 1.0], [1.0, 0.0, 0.0]]
    """
    batch_shape = torch.Size(batch_shape)
    if not action.is_floating_point() and action.dtype != torch.bool:
        if action.shape == (*batch_shape, 1):
            action = action.squeeze(-1)
        if action.shape != batch_shape:
            raise ValueError(
                f"{name}: an integer action must have shape {tuple(batch_shape)} (or with a trailing 1), "
                f"got {tuple(action.shape)}."
            )
        if action.numel() and (int(action.min()) < 0 or int(action.max()) >= num_actions):
            raise ValueError(
                f"{name}: indices must lie in [0, {num_actions}), got {action.unique().tolist()}."
            )
        return F.one_hot(action.long(), num_actions).float()
    if action.shape != (*batch_shape, num_actions):
        raise ValueError(
            f"{name}: a one-hot action must have shape {(*batch_shape, num_actions)}, "
            f"got {tuple(action.shape)}."
        )
    return action.float()


def as_features(value: Tensor, dim: int, batch_shape: torch.Size, *, name: str) -> Tensor:
    """An input as float features ``[*batch_shape, dim]``; an integer index ``[*B]`` is one-hot encoded.

    Raises:
        ValueError: a shape that is neither.

    Examples:
        >>> as_features(torch.tensor([1]), 3, torch.Size([1]), name="observation").tolist()
        [[0.0, 1.0, 0.0]]
    """
    batch_shape = torch.Size(batch_shape)
    if not value.is_floating_point():
        if value.shape == batch_shape and value.dtype != torch.bool:
            if value.numel() and (int(value.min()) < 0 or int(value.max()) >= dim):
                raise ValueError(f"{name}: indices must lie in [0, {dim}), got {value.unique().tolist()}.")
            return F.one_hot(value.long(), dim).float()
        value = value.float()
    if value.shape != (*batch_shape, dim):
        raise ValueError(
            f"{name} must be float features of shape {(*batch_shape, dim)} (or an integer index of shape "
            f"{tuple(batch_shape)}), got {tuple(value.shape)}."
        )
    return value


def positive_int(name: str, value: object) -> int:
    """``value`` if it is a positive ``int`` (not a ``bool``), else a ``ValueError`` naming ``name``.

    Examples:
        >>> positive_int("hidden_size", 64)
        64
        >>> positive_int("n_agents", 0)
        Traceback (most recent call last):
        ...
        ValueError: n_agents must be a positive integer, got 0.
    """
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ValueError(f"{name} must be a positive integer, got {value!r}.")
    return value
