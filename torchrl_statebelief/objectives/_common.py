"""What the TD losses on episode sequences share: a base loss, input checks, masks and the T + 1 sequence.

Used by :class:`~torchrl_statebelief.objectives.lan.LANLoss` and
:class:`~torchrl_statebelief.objectives.value_decomposition.ValueDecompositionLoss`: the data layout is a
``[*B, T]`` batch of sequences with TorchRL's root / ``"next"`` layout, an optional padding mask
``[*B]`` (episode replay) and per-agent values ``[*B, N, A]``.

Examples:
    >>> import torch
    >>> values = torch.tensor([[1.0, 3.0, 2.0]])
    >>> masked_argmax(values, torch.tensor([[True, False, True]])).tolist()
    [2]
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torchrl.objectives import LossModule
from torchrl.objectives.utils import ValueEstimators

from torchrl_statebelief import keys
from torchrl_statebelief.modules.common import TRAJ_IDS, sequence_starts
from torchrl_statebelief.objectives._packing import RealSteps
from torchrl_statebelief.objectives._returns import lambda_targets

__all__ = [
    "EpisodeTDLoss",
    "check_action_space",
    "check_actions",
    "check_batch_layout",
    "check_finite",
    "check_index_actions",
    "check_legal_actions",
    "check_loss_function",
    "check_step_entry",
    "chosen_values",
    "extended_sequence",
    "masked_argmax",
    "masked_mean",
    "priority_weights",
    "weighted_masked_mean",
    "with_boundary_keys",
    "next_step",
    "per_step",
    "require",
    "split_flat_batch",
    "split_time",
    "step_entries",
    "td_entries",
    "valid_mask",
]

_ACTION_SPACES = {"categorical": "categorical", "one_hot": "one_hot", "one-hot": "one_hot"}
_LOSS_FUNCTIONS = ("l1", "l2", "smooth_l1")


def check_action_space(action_space: str) -> str:
    """The action layout of ``action_space`` (``"categorical"`` or ``"one_hot"``), or a ``ValueError``."""
    if action_space not in _ACTION_SPACES:
        raise ValueError(f"action_space must be 'categorical' or 'one_hot'; got {action_space!r}.")
    return _ACTION_SPACES[action_space]


def check_loss_function(loss_function: str) -> str:
    """``loss_function`` if TorchRL's ``distance_loss`` takes it (``"l1"``, ``"l2"``, ``"smooth_l1"``), else a
    ``ValueError``."""
    if loss_function not in _LOSS_FUNCTIONS:
        raise ValueError(f"loss_function must be one of {_LOSS_FUNCTIONS}; got {loss_function!r}.")
    return loss_function


def require(
    tensordict: TensorDictBase, key: NestedKey, owner: str, field: str | None = None, *, hint: str = ""
) -> torch.Tensor:
    """``tensordict[key]``, or a ``KeyError`` that names the key, the loss and the keys present.

    ``field``: the ``set_keys`` name the key is configured by; the message then says
    ``set_keys(field=...)``, and for the optional ``action_mask`` / ``mask`` also ``set_keys(field=None)``;
    ``hint`` is appended (another way to fix it).

    Examples:
        >>> from tensordict import TensorDict
        >>> try:
        ...     require(TensorDict({}, []), ("next", "observation"), "MyLoss")
        ... except KeyError as err:
        ...     print("has no entry ('next', 'observation')" in str(err))
        True
    """
    value = tensordict.get(key, None)
    if value is None:
        present = ", ".join(sorted(str(k) for k in tensordict.keys(True, True)))
        if field is None:
            fix = f"Rename it with {owner}.set_keys(...)."
        else:
            fix = f"Pass the entry, or point the loss at yours with {owner}.set_keys({field}=<your key>)."
            if field in EpisodeTDLoss.OPTIONAL_KEYS:
                fix += f" Data without one: {owner}.set_keys({field}=None)."
        if hint:
            fix += f" {hint}"
        raise KeyError(
            f"{owner}: the input tensordict has no entry {key!r} (present: {present or 'none'}). {fix}"
        )
    return value


def _first_index(flags: torch.Tensor) -> list[int]:
    return [int(i) for i in flags.nonzero()[0]]


def check_batch_layout(tensordict: TensorDictBase, owner: str) -> None:
    """A ``ValueError`` for a batch without batch dimensions (the TD losses need ``[*B, T]`` or ``[B*T]``)."""
    if tensordict.batch_dims == 0:
        raise ValueError(
            f"{owner}: the input tensordict has no batch dimension (batch_size=[]). Pass a [B, T] batch of "
            "sequences (time the last batch dimension), or a flat [B*T] batch that marks where its "
            "trajectories start ('is_init', ('collector', 'traj_ids') or ('next', 'done') flags); one "
            "sequence of T steps is td.unsqueeze(0) of a [T] batch."
        )


def check_finite(value: torch.Tensor, key: NestedKey, owner: str) -> None:
    """A ``ValueError`` naming ``key`` and the first non-finite entry when ``value`` holds NaN or ±inf.

    Examples:
        >>> try:
        ...     check_finite(torch.tensor([[1.0], [float("nan")]]), ("next", "reward"), "MyLoss")
        ... except ValueError as err:
        ...     print(str(err).split(";")[0])
        MyLoss: ('next', 'reward') holds non-finite values (first at index [1, 0]: nan)
    """
    if value.is_floating_point() and not bool(torch.isfinite(value).all()):
        bad = ~torch.isfinite(value)
        index = _first_index(bad)
        raise ValueError(
            f"{owner}: {key!r} holds non-finite values "
            f"(first at index {index}: {value[tuple(index)].item()}); "
            f"{int(bad.sum())} entries in all. The loss and every gradient would be NaN: fix or drop those "
            "steps before the loss (padded steps too must hold finite values, e.g. zeros)."
        )


def check_step_entry(
    value: torch.Tensor, key: NestedKey, owner: str, batch_shape: torch.Size, sizes: tuple[int, ...]
) -> None:
    """A ``ValueError`` unless the per-step ``value`` is ``[*B]`` or ``[*B, k]`` with ``k`` in ``sizes``."""
    batch_shape = torch.Size(batch_shape)
    shape = value.shape
    ok = shape == batch_shape or (
        len(shape) == len(batch_shape) + 1 and shape[:-1] == batch_shape and shape[-1] in sizes
    )
    if not ok:
        layouts = " or ".join(
            [f"{tuple(batch_shape)}", *(f"{(*batch_shape, k)}" for k in dict.fromkeys(sizes))]
        )
        raise ValueError(
            f"{owner}: {key!r} has shape {tuple(shape)}; it must be {layouts} (one value per step"
            f"{', or per agent' if len(set(sizes)) > 1 else ''}) for the batch shape {tuple(batch_shape)}."
        )


def check_actions(
    action: torch.Tensor, key: NestedKey, owner: str, action_space: str, values: torch.Tensor
) -> None:
    """``ValueError`` unless ``action`` fits the per-agent ``values [*B, N, A]`` in ``action_space``.

    Categorical actions must be integer indices ``[*B, N]`` (or ``[*B, N, 1]``) in ``[0, A)``; one-hot ones
    ``[*B, N, A]``. A float index would be truncated silently by ``.long()``.
    """
    num_actions, expected = values.shape[-1], values.shape[:-1]
    if action_space == "one_hot":
        if action.shape != values.shape:
            raise ValueError(
                f"{owner}: {key!r} has shape {tuple(action.shape)}; action_space='one_hot' needs one-hot "
                f"actions {tuple(values.shape)}. Integer indices need action_space='categorical'."
            )
        return
    if action.is_floating_point() or action.dtype == torch.bool:
        raise ValueError(
            f"{owner}: {key!r} holds {action.dtype} values; action_space='categorical' needs integer action "
            f"indices of shape {tuple(expected)}: cast them with .long(), or build the loss with "
            "action_space='one_hot' for one-hot actions."
        )
    shape = action.shape[:-1] if action.ndim == values.ndim and action.shape[-1] == 1 else action.shape
    if shape != expected:
        raise ValueError(
            f"{owner}: {key!r} has shape {tuple(action.shape)}; categorical actions must be indices of shape "
            f"{tuple(expected)} (batch, agents), one per agent."
        )
    _check_index_range(
        action,
        key,
        owner,
        num_actions,
        f"the networks give {num_actions} actions per agent: check the env's action spec and n_actions.",
    )


def check_index_actions(
    action: torch.Tensor, key: NestedKey, owner: str, batch_shape: torch.Size, num_actions: int
) -> None:
    """``ValueError`` for float actions that are not one-hot ``[*B, A]`` (indices stored as floats)."""
    batch_shape = torch.Size(batch_shape)
    if action.is_floating_point() and action.shape in (batch_shape, (*batch_shape, 1)):
        raise ValueError(
            f"{owner}: {key!r} holds {action.dtype} values of shape {tuple(action.shape)}; actions must be "
            f"integer indices {tuple(batch_shape)} (cast them with .long()) or one-hot vectors "
            f"{(*batch_shape, num_actions)}."
        )
    if not action.is_floating_point() and action.dtype != torch.bool:
        _check_index_range(
            action,
            key,
            owner,
            num_actions,
            f"the model has {num_actions} actions: check the env's action spec and num_actions.",
        )


def _check_index_range(action: torch.Tensor, key: NestedKey, owner: str, num_actions: int, fix: str) -> None:
    """``ValueError`` for action indices outside ``[0, num_actions)``, ending with ``fix``."""
    if not action.numel():
        return
    low, high = torch.aminmax(action)
    if int(low) < 0 or int(high) >= num_actions:
        raise ValueError(
            f"{owner}: {key!r} holds indices outside [0, {num_actions}) "
            f"(min {int(low)}, max {int(high)}); {fix}"
        )


def check_legal_actions(
    legal: torch.Tensor,
    key: NestedKey,
    owner: str,
    terminated: torch.Tensor,
    valid: torch.Tensor | None,
) -> None:
    """``ValueError`` when an agent has no legal action ``legal [*B, N, A]`` at a valid, non-terminal step.

    The target's argmax over no legal action would silently pick action 0. Terminal steps are exempt (their
    target does not bootstrap), so are padded ones (``valid`` false), and so is a step where no agent has a
    legal action (what episode replay's zero padding looks like, marked or not), unless every step of the
    batch is like that (then the action mask itself is wrong). An agent without a legal action beside one
    with some is refused.
    """
    empty = ~legal.to(torch.bool).any(-1)  # [*B, N]
    live = ~per_step(terminated, legal.ndim - 2).to(torch.bool).expand_as(empty)
    if valid is not None:
        live = live & valid.reshape(*valid.shape, 1)
    empty &= live
    if bool(empty.any()):
        nobody = (~legal.to(torch.bool).any(-1)).all(-1, keepdim=True)  # [*B, 1]: a padding-like step
        if not bool((nobody | ~live).all()):
            empty &= ~nobody
    if bool(empty.any()):
        index = _first_index(empty)
        raise ValueError(
            f"{owner}: {key!r} allows no action at batch index {index[:-1]} for agent {index[-1]} "
            f"({int(empty.sum())} such agent-steps), at a valid step that is not terminal: the target's "
            "argmax needs a legal action. Give dead or finished agents a no-op action (as MicroBattleEnv "
            "does), mark the step invalid with the padding mask, or set_keys(action_mask=None) when every "
            "action is legal."
        )


def chosen_values(values: torch.Tensor, action: torch.Tensor, action_space: str) -> torch.Tensor:
    """``values[..., a]`` for per-agent ``values [*, N, A]`` and actions (indices ``[*, N]`` or one-hot)."""
    if action_space == "one_hot":
        return (values * action.to(values.dtype)).sum(-1)
    if action.ndim == values.ndim:  # [*, N, 1] indices
        action = action.squeeze(-1)
    return values.gather(-1, action.long().unsqueeze(-1)).squeeze(-1)


def masked_argmax(values: torch.Tensor, legal: torch.Tensor | None) -> torch.Tensor:
    """Argmax over the legal actions (all actions where ``legal`` is ``None``)."""
    if legal is not None:
        values = torch.where(legal.to(torch.bool), values, torch.finfo(values.dtype).min)
    return values.argmax(-1)


def per_step(value: torch.Tensor, batch_ndim: int) -> torch.Tensor:
    """A reward / flag ``[*B, 1]`` (or ``[*B]``) as ``[*B, 1]`` to broadcast against agents ``[*B, N]``."""
    if value.ndim == batch_ndim:
        value = value.unsqueeze(-1)
    return value


def valid_mask(
    tensordict: TensorDictBase, key: NestedKey | None, batch_shape: torch.Size
) -> torch.Tensor | None:
    """The padding mask as a bool ``[*B]`` tensor, or ``None`` when absent (every step valid)."""
    if key is None:
        return None
    mask = tensordict.get(key, None)
    if mask is None:
        return None
    while mask.ndim > len(batch_shape) and mask.shape[-1] == 1:
        mask = mask.squeeze(-1)
    if mask.shape != batch_shape:
        raise ValueError(
            f"The padding mask {key!r} has shape {tuple(mask.shape)}; it must have the batch shape "
            f"{tuple(batch_shape)} (or with a trailing 1): one flag per step, True where the step is real. "
            "set_keys(mask=None) reads no mask (every step valid)."
        )
    return mask.to(torch.bool)


def masked_mean(values: torch.Tensor, mask: torch.Tensor | None) -> torch.Tensor:
    """Mean of ``values [*B, ...]`` over the valid batch positions ``mask [*B]`` (and every trailing dim)."""
    if mask is None:
        return values.mean()
    weight = mask.reshape(*mask.shape, *([1] * (values.ndim - mask.ndim))).expand_as(values)
    return torch.where(weight, values, torch.zeros_like(values)).sum() / weight.sum().clamp_min(1)


def weighted_masked_mean(
    values: torch.Tensor, mask: torch.Tensor | None, weights: torch.Tensor | None
) -> torch.Tensor:
    """:func:`masked_mean` with each batch position's term multiplied by ``weights`` (``None``: 1)."""
    if weights is None:
        return masked_mean(values, mask)
    weights = weights.reshape(*weights.shape, *([1] * (values.ndim - weights.ndim)))
    return masked_mean(values * weights.to(values.dtype), mask)


def priority_weights(tensordict: TensorDictBase, key: NestedKey | None, owner: str) -> torch.Tensor | None:
    """The importance-sampling weights of a prioritized sample, ``[*B]``, or ``None`` when absent.

    A prioritized sampler writes one weight per batch item under ``key`` (TorchRL's
    ``"priority_weight"``; a sequence's weight repeated at each of its steps for ``[B, T]`` batches).
    The weight multiplies each step's loss term.

    Raises:
        ValueError: a weight is negative or not finite.
    """
    if key is None:
        return None
    weights = tensordict.get(key, None)
    if weights is None:
        return None
    weights = weights.reshape(tensordict.batch_size)
    if not bool(torch.isfinite(weights).all()) or bool((weights < 0).any()):
        raise ValueError(
            f"{owner}: the priority weights {key!r} must be finite and non-negative; "
            "set_keys(priority_weight=None) to ignore them."
        )
    return weights


def with_boundary_keys(tensordict: TensorDictBase, done: NestedKey, truncated: NestedKey) -> TensorDictBase:
    """``tensordict`` with its trajectory-end flags under the names the recurrent networks read.

    A loss configured with ``set_keys(done=..., truncated=...)`` reads its batch's ends from
    ``("next", done)`` and ``("next", truncated)``; the networks split flat batches on
    ``("next", "done")`` and ``("next", "truncated")``. The result is a shallow copy carrying the
    configured flags under those names (``tensordict`` itself when the keys are the defaults).
    """
    renamed = [(key, name) for key, name in ((done, keys.DONE), (truncated, keys.TRUNCATED)) if key != name]
    nxt = tensordict.get(keys.NEXT, None)
    if not renamed or nxt is None:
        return tensordict
    nxt = nxt.copy()
    for key, name in renamed:
        flag = nxt.get(key, None)
        if flag is not None:
            nxt.set(name, flag)
        elif name in nxt.keys():
            nxt.del_(name)  # the batch's own default-named flag is not the one the loss was told to read
    out = tensordict.copy()
    out.set(keys.NEXT, nxt)
    return out


def next_step(tensordict: TensorDictBase, owner: str) -> TensorDictBase:
    """A shallow copy of ``tensordict["next"]`` to run networks on without touching the input."""
    nxt = tensordict.get(keys.NEXT, None)
    if nxt is None:
        raise KeyError(
            f"{owner}: the input tensordict has no 'next' entries (next observations, reward, done)."
        )
    nxt = nxt.copy()
    if keys.IS_INIT in nxt.keys():  # a next step is never an episode start
        nxt.set(keys.IS_INIT, torch.zeros_like(nxt.get(keys.IS_INIT)))
    return nxt


def write_priority(
    tensordict: TensorDictBase,
    key: NestedKey | None,
    target: torch.Tensor,
    prediction: torch.Tensor,
    mask: torch.Tensor | None,
    *,
    rows: torch.Tensor | None = None,
) -> None:
    """Writes each step's TD error ``|target - prediction|`` (mean over agents, 0 on padding) under ``key``.

    The per-step priority TorchRL's prioritized samplers take, as its own losses write it:
    ``buffer.update_priority(info["index"], batch[key])`` after the loss (``PrioritizedSliceSampler``
    for flat batches). ``key=None`` writes nothing.

    Examples:
        >>> from tensordict import TensorDict
        >>> td = TensorDict({}, [2, 3])
        >>> target, prediction = torch.ones(2, 3, 2), torch.zeros(2, 3, 2)
        >>> mask = torch.tensor([[True, True, True], [True, True, False]])
        >>> write_priority(td, "td_error", target, prediction, mask)
        >>> td["td_error"].tolist()
        [[1.0, 1.0, 1.0], [1.0, 1.0, 0.0]]
    """
    if key is None:
        return
    with torch.no_grad():
        error = (target - prediction).abs().mean(-1)
        if mask is not None:
            error = error * mask.to(error.dtype)
        if rows is not None:  # computed on the real steps only: 0 on the padding
            error = error.new_zeros(rows.shape).masked_scatter_(rows, error)
    tensordict.set(key, error.detach())


def split_flat_batch(tensordict: TensorDictBase, in_keys: list[NestedKey]) -> TensorDictBase:
    """A flat batch with every trajectory start made explicit for the recurrent networks.

    The starts are those of :func:`~torchrl_statebelief.modules.common.sequence_starts` and, in a flat
    batch that carries such entries, also every ``t + 1`` that does not continue ``t``: a ``"next"``
    entry of ``in_keys`` at ``t`` differs from the root one at ``t + 1`` (a buffer's chunk that ends
    without a done flag, a slice that starts inside an episode without ``"is_init"``). Where that adds
    starts, the result is a shallow copy numbering the trajectories in ``("collector", "traj_ids")``;
    otherwise (and for any other batch) it is ``tensordict`` itself.
    """
    if tensordict.batch_dims != 1 or tensordict.shape[0] < 2:
        return tensordict
    nxt = tensordict.get(keys.NEXT, None)
    starts = sequence_starts(tensordict, "split_flat_batch", required=False)
    if nxt is None or starts is None:
        return tensordict
    broken = torch.zeros_like(starts[1:])
    for key in dict.fromkeys(in_keys):
        root, following = tensordict.get(key, None), nxt.get(key, None)
        if (
            key == keys.IS_INIT
            or not isinstance(root, torch.Tensor)
            or not isinstance(following, torch.Tensor)
        ):
            continue
        if root.shape == following.shape:
            broken |= (root[1:] != following[:-1]).reshape(broken.shape[0], -1).any(-1)
    if not bool((broken & ~starts[1:]).any()):
        return tensordict
    starts = starts.clone()
    starts[1:] |= broken
    out = tensordict.copy()
    group = out.get(TRAJ_IDS[0], None)
    if isinstance(group, TensorDictBase):  # the copy is shallow: write into a copy of the group
        out.set(TRAJ_IDS[0], group.copy())
    out.set(TRAJ_IDS, starts.long().cumsum(0))
    return out


def extended_sequence(tensordict: TensorDictBase, in_keys: list[NestedKey]) -> TensorDictBase | None:
    """The ``[*B, T + 1]`` sequence ``root_0 … root_{T-1}, next_{T-1}`` of ``in_keys``, when it is exact.

    It is exact when every ``"next"`` step equals the following root step on ``in_keys`` and no
    episode starts after ``t = 0`` (``"is_init"``; in a flat batch also a trajectory-id change or a done
    flag, see :func:`~torchrl_statebelief.modules.common.sequence_starts`), which always holds for
    episode-replay batches. One recurrent pass over ``T + 1`` steps then gives both the values at ``t``
    and at ``t + 1`` (PyMARL's layout) instead of a sequence pass plus a step pass. Returns ``None``
    otherwise.
    """
    if tensordict.batch_dims < 1 or tensordict.shape[-1] < 1:
        return None
    flat_starts = None
    if tensordict.batch_dims == 1:  # a flat batch: one trajectory, or the sequence pass splits it
        flat_starts = sequence_starts(tensordict, "extended_sequence", required=False)
        if flat_starts is not None and bool(flat_starts[1:].any()):
            return None
    nxt = tensordict.get(keys.NEXT, None)
    if nxt is None:
        return None
    root_keys = set(tensordict.keys(True, True))
    next_keys = set(nxt.keys(True, True))
    present = []
    for key in dict.fromkeys(in_keys):
        if key == keys.IS_INIT:
            continue
        in_root, in_next = key in root_keys, key in next_keys
        if in_root != in_next:
            return None
        if in_root:
            present.append(key)
    time_dim = tensordict.batch_dims - 1
    steps = tensordict.shape[-1]
    views = {key: _shifted_view(tensordict.get(key), nxt.get(key), time_dim) for key in present}
    if all(view is not None for view in views.values()):  # root and next share memory: no copy, no check
        extended = tensordict.select(*present).empty(batch_size=[*tensordict.batch_size[:-1], steps + 1])
        for key, view in views.items():
            extended.set(key, view)
        return _with_is_init(extended, tensordict, time_dim, one_trajectory=flat_starts is not None)
    for key in present:  # next_t == root_{t+1} on every input, compared in place
        later = tensordict.get(key).narrow(time_dim, 1, steps - 1) if steps > 1 else None
        if later is not None and not torch.equal(later, nxt.get(key).narrow(time_dim, 0, steps - 1)):
            return None
    root, following = tensordict.select(*present), nxt.select(*present)
    extended = torch.cat([root, following[..., -1:]], dim=time_dim)
    return _with_is_init(extended, tensordict, time_dim, one_trajectory=flat_starts is not None)


def _with_is_init(
    extended: TensorDictBase, tensordict: TensorDictBase, time_dim: int, *, one_trajectory: bool = False
) -> TensorDictBase | None:
    """Adds the root ``"is_init"`` (false at the extra step); ``None`` when an episode starts after t = 0.

    ``one_trajectory``: a flat batch whose boundary entries say it is one trajectory; without an
    ``"is_init"`` of its own it gets an all-false one, so that the recurrent networks know it is one.
    """
    is_init = tensordict.get(keys.IS_INIT, None)
    if is_init is not None:
        if bool(is_init.reshape(*tensordict.batch_size, -1)[..., 1:, :].any()):
            return None
        last = torch.zeros_like(is_init.narrow(time_dim, 0, 1))
        extended.set(keys.IS_INIT, torch.cat([is_init, last], dim=time_dim))
    elif one_trajectory:
        device = next((value.device for value in extended.values(True, True)), None)
        extended.set(keys.IS_INIT, torch.zeros(*extended.batch_size, 1, dtype=torch.bool, device=device))
    return extended


def _shifted_view(root: torch.Tensor, following: torch.Tensor, time_dim: int) -> torch.Tensor | None:
    """The ``T + 1`` view when ``following`` is ``root`` shifted by one step in the same memory.

    Episode replay samples store each episode once (``T + 1`` observations) and give the root and
    ``"next"`` entries as two overlapping views of it; then the extended sequence is that memory.
    """
    if root.shape != following.shape or root.stride() != following.stride() or root.dtype != following.dtype:
        return None
    if (
        root.device != following.device
        or root.untyped_storage().data_ptr() != following.untyped_storage().data_ptr()
    ):
        return None
    if following.storage_offset() - root.storage_offset() != root.stride(time_dim):
        return None
    shape = list(root.shape)
    shape[time_dim] += 1
    return root.as_strided(shape, root.stride(), root.storage_offset())


def td_entries(
    tensordict: TensorDictBase, k: object, owner: str
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor | None]:
    """A TD loss's checked inputs: ``(action, next reward, next terminated, padding mask or None)``.

    Raises:
        KeyError: an entry is missing (named, with the ``set_keys`` fix), the action mask included.
        ValueError: a flat batch without boundaries, a non-finite reward or a badly shaped mask.
    """
    check_batch_layout(tensordict, owner)
    action = require(tensordict, k.action, owner, "action")
    reward = require(tensordict, keys.next_key(k.reward), owner, "reward")
    terminated = require(tensordict, keys.next_key(k.terminated), owner, "terminated")
    if k.action_mask is not None and keys.next_key(k.action_mask) not in tensordict.keys(True, True):
        # read under "next"; the data has no mask at all: name the configured key
        has_root = k.action_mask in tensordict.keys(True, True)
        require(tensordict, keys.next_key(k.action_mask) if has_root else k.action_mask, owner, "action_mask")
    check_finite(reward, keys.next_key(k.reward), owner)
    return action, reward, terminated, valid_mask(tensordict, k.mask, tensordict.batch_size)


def step_entries(
    source: TensorDictBase,
    k: object,
    owner: str,
    entries: tuple[torch.Tensor, torch.Tensor, torch.Tensor],
    sizes: tuple[int, ...],
    packed: RealSteps | None,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor | None, torch.Tensor | None]:
    """``(action, reward, terminated)`` checked against the batch, and its priority weights and real-step
    rows; for a packed update all four at the real steps (``[R, ...]``, the networks' order).

    Raises:
        ValueError: a reward or termination flag that is not ``[*B]`` or ``[*B, k]`` with ``k`` in ``sizes``,
            or bad priority weights.
    """
    action, reward, terminated = entries
    for key, entry in ((k.reward, reward), (k.terminated, terminated)):
        check_step_entry(entry, keys.next_key(key), owner, source.batch_size, sizes)
    weights = priority_weights(source, k.priority_weight, owner)
    if packed is None:
        return action, reward, terminated, weights, None
    rows = packed.mask
    action, reward, terminated = action[rows], reward[rows], terminated[rows]
    return action, reward, terminated, None if weights is None else weights[rows], rows


def split_time(value: torch.Tensor, time_dim: int, steps: int) -> tuple[torch.Tensor, torch.Tensor]:
    """``(value[:T], value[1:T+1])`` along ``time_dim`` of a ``T + 1`` sequence."""
    return value.narrow(time_dim, 0, steps), value.narrow(time_dim, 1, steps)


class EpisodeTDLoss(LossModule):
    """Base of the TD losses on episode sequences: LAN's and its value-decomposition baselines'.

    Their ``action_mask`` and padding ``mask`` keys can be switched off. TorchRL's ``set_keys(name=None)``
    restores a key's default; for these two keys ``None`` means "not in the data": every action is legal (an
    env without action masks, such as MPE) or every step is valid (unpadded batches). The target is TD(0)
    (the protocol's) or TD(λ) on ``[B, T]`` batches, set by :meth:`make_value_estimator`.
    """

    OPTIONAL_KEYS = ("action_mask", "mask", "priority", "priority_weight")
    default_value_estimator = ValueEstimators.TD0

    def set_keys(self, **kwargs) -> None:
        """As :meth:`LossModule.set_keys`; ``=None`` switches an optional key off (``OPTIONAL_KEYS``)."""
        switched_off = [name for name in self.OPTIONAL_KEYS if name in kwargs and kwargs[name] is None]
        super().set_keys(**kwargs)
        for name in switched_off:
            setattr(self.tensor_keys, name, None)

    def make_value_estimator(self, value_type: ValueEstimators | None = None, **hyperparams) -> None:
        """Sets the target: ``make_value_estimator(gamma=0.99)`` (TD(0)) or
        ``make_value_estimator(ValueEstimators.TDLambda, gamma=0.99, lmbda=0.6)`` (λ-returns along each
        ``[B, T]`` row, :mod:`~torchrl_statebelief.objectives._returns`).

        Args:
            value_type: ``None`` or ``ValueEstimators.TD0`` (the protocol's: LAN disables TD(λ), thesis
                §3.6.2), or ``ValueEstimators.TDLambda``.

        Keyword Args:
            gamma: the discount factor in ``(0, 1]``. Defaults to 0.99.
            lmbda: TD(λ)'s λ in ``[0, 1]`` (``TDLambda`` only). Defaults to 0.95 (TorchRL's).

        Raises:
            NotImplementedError: another estimator.
            TypeError: other hyper-parameters.
        """
        if value_type is None:
            value_type = self.default_value_estimator
        if value_type not in (ValueEstimators.TD0, ValueEstimators.TDLambda):
            raise NotImplementedError(
                f"{type(self).__name__} supports the TD(0) and TD(λ) targets; got {value_type}."
            )
        gamma = float(hyperparams.pop("gamma", 0.99))
        lmbda = float(hyperparams.pop("lmbda", 0.95)) if value_type == ValueEstimators.TDLambda else None
        hyperparams.pop("device", None)
        if hyperparams:
            raise TypeError(f"{type(self).__name__}.make_value_estimator: unexpected {sorted(hyperparams)}.")
        if not 0.0 < gamma <= 1.0:
            raise ValueError(f"gamma must be in (0, 1]; got {gamma}.")
        if lmbda is not None and not 0.0 <= lmbda <= 1.0:
            raise ValueError(f"lmbda must be in [0, 1]; got {lmbda}.")
        self.gamma, self.lmbda = gamma, lmbda
        self.value_type = value_type

    def _target(
        self,
        source: TensorDictBase,
        reward: torch.Tensor,
        not_done: torch.Tensor,
        bootstrap: torch.Tensor,
        *,
        mask: torch.Tensor | None,
        rows: torch.Tensor | None,
    ) -> torch.Tensor:
        """``r + γ (1 − d) B`` (TD(0)), or the λ-returns of the batch's rows (TD(λ))."""
        if self.lmbda is None:
            return reward + self.gamma * not_done * bootstrap
        k = self.tensor_keys
        return lambda_targets(
            source,
            reward,
            not_done,
            bootstrap,
            mask=mask,
            rows=rows,
            end_keys=(k.done, k.truncated),
            gamma=self.gamma,
            lmbda=self.lmbda,
            owner=type(self).__name__,
        )

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        pass
