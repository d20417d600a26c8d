"""Building blocks shared by the networks: a fully connected network, input encodings, size checks, and
where the trajectories of a flat batch start.

Examples:
    >>> import torch
    >>> mlp(4, (8,), 2)(as_features(torch.tensor([1, 3]), 4, torch.Size([2]), name="observation")).shape
    torch.Size([2, 2])
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import torch
import torch.nn.functional as F
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torch import Tensor, nn

from torchrl_statebelief import keys

__all__ = [
    "BOUNDARY_DONE_KEYS",
    "EMPTY_SHAPE",
    "PackedLayout",
    "TRAJ_IDS",
    "as_features",
    "as_one_hot",
    "mlp",
    "positive_int",
    "sequence_starts",
    "packed_layout",
    "segment_layout",
]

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


TRAJ_IDS = ("collector", "traj_ids")
"""The trajectory id TorchRL's collectors write (and ``SliceSampler(traj_key=...)`` reads)."""
BOUNDARY_DONE_KEYS = ((keys.NEXT, keys.DONE), (keys.NEXT, keys.TRUNCATED))
"""The end-of-trajectory flags: set at ``t - 1``, a trajectory starts at ``t``. ``SliceSampler`` sets both at
the end of every slice it samples. ``("next", "terminated")`` also ends a trajectory but is not enough on its
own: a truncated episode or a slice ends without it."""

FLAT_BATCH_HELP = (
    "Pass [B, T] batches (one sequence per row, time the last batch dimension), or flat [B*T] batches that "
    "mark where each trajectory starts: an 'is_init' entry (TorchRL's InitTracker on the env that filled the "
    "buffer), a ('collector', 'traj_ids') entry, or ('next', 'done') / ('next', 'truncated') flags, e.g. "
    "sampled with SliceSampler(slice_len=T, traj_key=('collector', 'traj_ids')) from a buffer collected "
    "through TransformedEnv(env, InitTracker())."
)


def _per_step(value: Tensor, batch_shape: torch.Size) -> Tensor:
    """A flag / id ``[*B, T]`` or ``[*B, T, ...]`` as ``[*B, T, k]``."""
    return value.reshape(*batch_shape, -1)


def sequence_starts(
    tensordict: TensorDictBase,
    owner: str,
    *,
    is_init_key: NestedKey = keys.IS_INIT,
    traj_key: NestedKey = TRAJ_IDS,
    done_keys: tuple[NestedKey, ...] = BOUNDARY_DONE_KEYS,
    required: bool = True,
) -> Tensor | None:
    """Where the trajectories of a time-ordered batch start: a bool ``[*B, T]`` (time = the last batch dim).

    A trajectory starts at ``t = 0`` and at every ``t`` where ``is_init`` is set, where the trajectory id
    differs from the one at ``t - 1``, or where a done flag (``("next", "done" | "truncated" |
    "terminated")``) is set at ``t - 1``. Every entry the batch carries counts. A batch that carries none
    of ``is_init``, the trajectory id, ``("next", "done")`` or ``("next", "truncated")`` does not say where
    its trajectories start (``"terminated"`` alone cannot: truncated episodes and sampled slices end
    without it), and unrolling it as one sequence would carry the recurrent state from one trajectory
    into the next.

    Args:
        tensordict: the batch (at least one batch dimension).
        owner: the module or loss named in the error.

    Keyword Args:
        is_init_key, traj_key, done_keys: the entries read.
        required: raise when the batch carries none of them (default); ``False`` returns ``None`` instead.

    Raises:
        ValueError: ``required`` and the batch carries none of the entries (the message says which batch
            layouts to pass and how to get them).

    Examples:
        >>> from tensordict import TensorDict
        >>> done = torch.tensor([False, False, False, True, False]).unsqueeze(-1)
        >>> traj_ids = torch.tensor([4, 4, 7, 7, 7])
        >>> td = TensorDict({("collector", "traj_ids"): traj_ids, ("next", "done"): done}, [5])
        >>> sequence_starts(td, "MyModule").tolist()
        [True, False, True, False, True]
    """
    batch = tensordict.batch_size
    if len(batch) < 1:
        raise ValueError(f"{owner}: a sequence batch needs a time dimension (its last batch dimension).")
    marks = []  # [*B, T] flags: a trajectory starts at t
    is_init = tensordict.get(is_init_key, None)
    if is_init is not None:
        marks.append(_per_step(is_init, batch).to(torch.bool).any(-1))
    traj = tensordict.get(traj_key, None)
    if traj is not None:
        traj = _per_step(traj, batch)
        marks.append(F.pad((traj[..., 1:, :] != traj[..., :-1, :]).any(-1), (1, 0)))
    for key in done_keys:
        done = tensordict.get(key, None)
        if done is not None:
            marks.append(F.pad(_per_step(done, batch)[..., :-1, :].to(torch.bool).any(-1), (1, 0)))
    terminated = tensordict.get((keys.NEXT, keys.TERMINATED), None)
    if marks and terminated is not None:  # a terminal step ends its trajectory, but its absence says nothing
        marks.append(F.pad(_per_step(terminated, batch)[..., :-1, :].to(torch.bool).any(-1), (1, 0)))
    if not marks:
        if not required:
            return None
        raise ValueError(
            f"{owner}: the flat batch of shape {tuple(batch)} carries no trajectory boundary (none of "
            f"{is_init_key!r}, {traj_key!r}, {', '.join(map(repr, done_keys))}), so it cannot be split into "
            f"trajectories; unrolled as one sequence it would carry the recurrent state across them. "
            + FLAT_BATCH_HELP
        )
    starts = marks[0].clone()
    for mark in marks[1:]:
        starts |= mark
    starts[..., 0] = True
    return starts


def segment_layout(starts: Tensor) -> tuple[Tensor, Tensor, int, int]:
    """How a flat sequence ``[T]`` with trajectory ``starts`` packs into a padded ``[S, L]`` batch.

    Returns:
        ``(segment, position, S, L)``: step ``t`` goes to row ``segment[t]``, column ``position[t]`` of
        ``S`` rows (one per trajectory) of ``L`` steps (the longest one).

    Examples:
        >>> segment, position, S, L = segment_layout(torch.tensor([True, False, True, False, False]))
        >>> segment.tolist(), position.tolist(), S, L
        ([0, 0, 1, 1, 1], [0, 1, 0, 1, 2], 2, 3)
    """
    if starts.ndim != 1 or starts.numel() == 0 or not bool(starts[0]):
        raise ValueError("segment_layout takes non-empty flat starts [T] with starts[0] set.")
    segment = starts.long().cumsum(0) - 1
    first = starts.nonzero().squeeze(-1)
    position = torch.arange(starts.numel(), device=starts.device) - first[segment]
    lengths = torch.diff(first, append=first.new_tensor([starts.numel()]))
    return segment, position, int(first.numel()), int(lengths.max())


class PackedLayout(NamedTuple):
    """Where the steps of a flat sequence go in a :class:`~torch.nn.utils.rnn.PackedSequence` (see
    :func:`packed_layout`)."""

    index: Tensor
    """``[T]``: the row of step ``t`` in the packed data (time-major, the longest trajectory first)."""
    batch_sizes: Tensor
    """``[L]`` (CPU int64): how many trajectories are still running at each time step."""
    sorted_indices: Tensor
    """``[S]``: the trajectories from the longest to the shortest (``PackedSequence``'s field)."""


def packed_layout(starts: Tensor, *, segments: tuple[Tensor, Tensor, int, int] | None = None) -> PackedLayout:
    """How a flat sequence ``[T]`` with trajectory ``starts`` lays out as a ``PackedSequence``.

    A recurrent pass over the packed data (:func:`~torchrl_statebelief.modules.packed_gru.packed_gru`)
    computes each trajectory's real steps only, not padding to the longest one. ``segments``: the
    :func:`segment_layout` of ``starts`` when the caller has it already.

    Examples:
        >>> layout = packed_layout(torch.tensor([True, False, True, False, False]))
        >>> layout.index.tolist(), layout.batch_sizes.tolist(), layout.sorted_indices.tolist()
        ([1, 3, 0, 2, 4], [2, 2, 1], [1, 0])
    """
    segment, position, _, steps = segment_layout(starts) if segments is None else segments
    lengths = torch.bincount(segment)
    order = torch.sort(lengths, descending=True, stable=True)
    rank = torch.empty_like(order.indices)
    rank[order.indices] = torch.arange(order.indices.numel(), device=starts.device)
    batch_sizes = (order.values.unsqueeze(0) > torch.arange(steps, device=starts.device).unsqueeze(1)).sum(1)
    offsets = torch.cumsum(batch_sizes, 0) - batch_sizes
    return PackedLayout(offsets[position] + rank[segment], batch_sizes.cpu(), order.indices)
