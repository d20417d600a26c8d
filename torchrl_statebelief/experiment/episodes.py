"""Episode replay as PyMARL does it: whole episodes padded to the episode limit, with a validity mask.

A TorchRL collector yields ``[num_envs, frames]`` batches in which episodes start and end anywhere
(and span batches). :class:`EpisodeAssembler` stitches them back into whole episodes;
:class:`EpisodeReplayBuffer` keeps them in a TorchRL :class:`~torchrl.data.ReplayBuffer` over a
:class:`~torchrl.data.LazyTensorStorage` (one item = one episode) and samples ``[batch, T]``
tensordicts in TorchRL's root / ``"next"`` layout with the padding mask under ``("collector", "mask")``,
ready for :class:`~torchrl_statebelief.objectives.lan.LANLoss`.

Storage is compact (PyMARL's ``T + 1`` layout): an episode of ``L ≤ max_steps`` transitions keeps
its observation entries once per step (``L + 1`` of them: the ``L`` roots and the final next
observation), its actions and its ``"next"`` transition entries (reward, done flags) ``L`` times,
all padded to ``max_steps + 1``. Sampling rebuilds root ``[:, :T]`` and ``"next"`` ``[:, 1:T+1]`` and,
by default, trims the time dimension to the longest episode of the batch. No hidden state is
stored: recurrent networks are unrolled from zero at every update.

Examples:
    >>> import torch
    >>> from torchrl.envs import InitTracker, TransformedEnv
    >>> from torchrl_statebelief.envs import CheckersEnv
    >>> env = TransformedEnv(CheckersEnv(num_envs=2, seed=0, max_steps=5), InitTracker())
    >>> layout = EpisodeLayout.from_env(env, max_steps=5)
    >>> assembler = EpisodeAssembler(layout, num_envs=2)
    >>> buffer = EpisodeReplayBuffer(layout, 100, batch_size=3)
    >>> rollout = env.rollout(12, break_when_any_done=False)      # 2 envs x (5 + 5 + 2 partial) steps
    >>> episodes = assembler.extend(rollout)
    >>> episodes.shape                                            # 4 whole episodes, max_steps + 1
    torch.Size([4, 6])
    >>> buffer.extend(episodes)
    >>> batch = buffer.sample()
    >>> batch.shape, batch["collector", "mask"].shape, batch["next", "reward"].shape
    (torch.Size([3, 5]), torch.Size([3, 5]), torch.Size([3, 5, 1]))
"""

from __future__ import annotations

import copy
import os
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.utils import NestedKey
from torchrl.data import LazyTensorStorage, ReplayBuffer
from torchrl.envs import EnvBase

from torchrl_statebelief import keys
from torchrl_statebelief.experiment.priorities import ProportionalPriorities
from torchrl_statebelief.experiment.replay_store import ChunkStore, compressed, decompressed
from torchrl_statebelief.keys import PADDING_MASK, PRIORITY_WEIGHT, SAMPLE_INDEX, TD_ERROR

__all__ = ["EpisodeAssembler", "EpisodeLayout", "EpisodeReplayBuffer", "episode_statistics"]

_OBS, _ACT, _TRANS, _LEN = "obs", "act", "trans", "length"


def _keys(values: Iterable[NestedKey]) -> tuple[NestedKey, ...]:
    return tuple(tuple(key) if isinstance(key, list) else key for key in values)


def _same(a: NestedKey, b: NestedKey) -> bool:
    return (a if isinstance(a, tuple) else (a,)) == (b if isinstance(b, tuple) else (b,))


@dataclass(frozen=True)
class EpisodeLayout:
    """Which entries an episode keeps, and the padded length.

    Args:
        observation_keys: entries present at every step, read at the root for ``t`` and under
            ``"next"`` for the final step (observations, action masks, the state, ``"is_init"``,
            the previous action...).
        action_keys: root entries written by the policy (the actions).
        transition_keys: entries read under ``"next"`` once per transition (reward, done flags).
        max_steps: the episode limit (transitions per episode, at most).

    Examples:
        >>> layout = EpisodeLayout(
        ...     (("agents", "observation"), "state"),
        ...     (("agents", "action"),),
        ...     ("reward", "done"),
        ...     max_steps=10,
        ... )
        >>> layout.max_steps
        10
    """

    observation_keys: tuple[NestedKey, ...]
    action_keys: tuple[NestedKey, ...]
    transition_keys: tuple[NestedKey, ...]
    max_steps: int

    def __post_init__(self) -> None:
        for name in ("observation_keys", "action_keys", "transition_keys"):
            object.__setattr__(self, name, _keys(getattr(self, name)))
        if isinstance(self.max_steps, bool) or not isinstance(self.max_steps, int) or self.max_steps < 1:
            raise ValueError(f"max_steps must be a positive integer; got {self.max_steps!r}.")
        if not self.observation_keys or not self.action_keys:
            raise ValueError("An EpisodeLayout needs at least one observation key and one action key.")

    @classmethod
    def from_env(
        cls,
        env: EnvBase,
        max_steps: int,
        *,
        exclude: Sequence[NestedKey] = (),
        extra_observation_keys: Sequence[NestedKey] = (),
    ) -> EpisodeLayout:
        """The layout of an env's specs: its observation, action, reward and done leaves.

        Args:
            env: the (transformed) env the collector runs.
            max_steps: the episode limit.

        Keyword Args:
            exclude: entries not to store, e.g. a carried hidden state (PyMARL stores none).
            extra_observation_keys: per-step entries written by the policy and carried by
                ``step_mdp`` (e.g. LAN's ``("agents", "prev_action")`` when it is not in the specs).
        """
        exclude = _keys(exclude)

        def leaves(spec) -> list[NestedKey]:
            return [key for key in spec.keys(True, True) if not any(_same(key, ex) for ex in exclude)]

        observation = leaves(env.full_observation_spec)
        for key in _keys(extra_observation_keys):
            if not any(_same(key, k) for k in observation):
                observation.append(key)
        transition = leaves(env.full_reward_spec) + leaves(env.full_done_spec)
        return cls(tuple(observation), tuple(leaves(env.full_action_spec)), tuple(transition), int(max_steps))

    # ------------------------------------------------------------------ compact <-> expanded
    def compact(self, steps: TensorDictBase) -> TensorDict:
        """One episode's ``[L]`` collector steps as a padded ``[max_steps + 1]`` compact record.

        Raises:
            ValueError: ``L`` exceeds ``max_steps``.
            KeyError: an entry of the layout is missing (the message names it).
        """
        length = steps.shape[0]
        if length > self.max_steps or length < 1:
            raise ValueError(f"An episode of {length} steps does not fit max_steps={self.max_steps}.")
        size = self.max_steps + 1
        nxt = steps.get(keys.NEXT)
        record = TensorDict(batch_size=[size], device=steps.device)
        for key in self.observation_keys:
            first, last = _require(steps, key), _require(nxt, key, under_next=True)[-1:]
            record.set((_OBS, *_tuple(key)), _pad(torch.cat([first, last]), size))
        for key in self.action_keys:
            record.set((_ACT, *_tuple(key)), _pad(_require(steps, key), size))
        for key in self.transition_keys:
            record.set((_TRANS, *_tuple(key)), _pad(_require(nxt, key, under_next=True), size))
        record.set(_LEN, torch.full((size,), length, dtype=torch.int64, device=steps.device))
        return record

    def expand(
        self, records: TensorDictBase, *, trim: bool = True, mask_key: NestedKey = PADDING_MASK
    ) -> TensorDict:
        """Compact records ``[B, max_steps + 1]`` as a ``[B, T]`` batch with root, ``"next"`` and the mask.

        Args:
            records: stacked outputs of :meth:`compact`.

        Keyword Args:
            trim: cut ``T`` to the longest episode of the batch (default), else ``T = max_steps``.
            mask_key: where to write the validity mask.
        """
        lengths = records.get(_LEN)[..., 0]
        steps = int(lengths.max()) if trim else self.max_steps
        batch = [*records.shape[:-1], steps]
        out = TensorDict(batch_size=batch, device=records.device)
        obs = records.get(_OBS)
        for key in self.observation_keys:
            value = obs.get(key)
            rest = [slice(None)] * (value.ndim - records.ndim)
            # root and next are two overlapping views of the stored T + 1 steps (no copy; losses
            # recognise the layout and unroll once over T + 1)
            out.set(key, value[(..., slice(None, steps), *rest)])
            out.set(keys.next_key(key), value[(..., slice(1, steps + 1), *rest)])
        for group, keyset, under_next in (
            (_ACT, self.action_keys, False),
            (_TRANS, self.transition_keys, True),
        ):
            source = records.get(group)
            for key in keyset:
                value = source.get(key)
                value = value[
                    (..., slice(None, steps), *([slice(None)] * (value.ndim - records.ndim)))
                ].contiguous()
                out.set(keys.next_key(key) if under_next else key, value)
        if keys.IS_INIT in obs.keys():  # a next step is never an episode start
            out.set(keys.next_key(keys.IS_INIT), torch.zeros_like(out.get(keys.next_key(keys.IS_INIT))))
        time = torch.arange(steps, device=records.device)
        out.set(mask_key, time < lengths.unsqueeze(-1))
        return out


def _tuple(key: NestedKey) -> tuple[str, ...]:
    return key if isinstance(key, tuple) else (key,)


def _require(td: TensorDictBase, key: NestedKey, *, under_next: bool = False) -> torch.Tensor:
    value = td.get(key, None)
    if value is None:
        where = keys.next_key(key) if under_next else key
        raise KeyError(f"EpisodeLayout: the collected data has no entry {where!r}.")
    return value


def _pad(value: torch.Tensor, size: int) -> torch.Tensor:
    if value.shape[0] == size:
        return value
    padded = value.new_zeros((size, *value.shape[1:]))
    padded[: value.shape[0]] = value
    return padded


class EpisodeAssembler:
    """Stitches collector batches ``[num_envs, frames]`` into whole compact episodes.

    Episodes may start and end anywhere in a batch and span several batches; the steps of an
    unfinished episode are kept until its ``("next", "done")`` arrives. Steps seen before the
    first episode start of an env (``"is_init"`` false with nothing pending) are dropped.

    Args:
        layout: what to keep (see :class:`EpisodeLayout`).
        num_envs: the collector's env batch size.

    Keyword Args:
        done_key: the end-of-episode flag under ``"next"``. Defaults to ``"done"``.

    Examples:
        >>> from torchrl.envs import InitTracker, TransformedEnv
        >>> from torchrl_statebelief.envs import CheckersEnv
        >>> env = TransformedEnv(CheckersEnv(num_envs=1, seed=0, max_steps=4), InitTracker())
        >>> assembler = EpisodeAssembler(EpisodeLayout.from_env(env, max_steps=4), num_envs=1)
        >>> data = env.rollout(6, break_when_any_done=False)
        >>> assembler.extend(data[:, :3]) is None, assembler.extend(data[:, 3:]).shape, assembler.pending
        (True, torch.Size([1, 5]), [2])
    """

    def __init__(self, layout: EpisodeLayout, num_envs: int, *, done_key: NestedKey = keys.DONE) -> None:
        if isinstance(num_envs, bool) or not isinstance(num_envs, int) or num_envs < 1:
            raise ValueError(f"num_envs must be a positive integer; got {num_envs!r}.")
        self.layout = layout
        self.num_envs = num_envs
        self.done_key = done_key
        self._selected = (
            *layout.observation_keys,
            *layout.action_keys,
            *(keys.next_key(key) for key in (*layout.observation_keys, *layout.transition_keys, done_key)),
        )
        self._partial: list[list[TensorDictBase]] = [[] for _ in range(num_envs)]

    @property
    def pending(self) -> list[int]:
        """Steps held for each env's unfinished episode."""
        return [sum(part.shape[0] for part in parts) for parts in self._partial]

    def reset(self) -> None:
        """Drops the unfinished episodes (e.g. after the envs were reset outside the collector)."""
        self._partial = [[] for _ in range(self.num_envs)]

    def state_dict(self) -> dict[str, Any]:
        """The steps of the episodes still running, per env (a checkpoint resumes them mid-episode)."""
        partial = {}
        for env, parts in enumerate(self._partial):
            if parts:
                steps = torch.cat(parts)
                partial[str(env)] = {"steps": steps.to_dict(), "length": steps.shape[0]}
        return {"num_envs": self.num_envs, "partial": partial}

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        """Restores :meth:`state_dict` (from an assembler of the same ``num_envs``)."""
        if state_dict["num_envs"] != self.num_envs:
            raise ValueError(
                f"EpisodeAssembler.load_state_dict: saved for num_envs={state_dict['num_envs']}, "
                f"this assembler has num_envs={self.num_envs}."
            )
        self.reset()
        for env, saved in state_dict["partial"].items():
            self._partial[int(env)] = [TensorDict(saved["steps"], batch_size=[saved["length"]])]

    def extend(self, batch: TensorDictBase) -> TensorDict | None:
        """Adds a collector batch; returns the episodes it completed, stacked ``[K, max_steps + 1]``.

        Args:
            batch: ``[num_envs, frames]`` (or ``[frames]`` when ``num_envs == 1``, or ``[workers,
                envs, frames]`` with ``workers × envs == num_envs`` from a multi-process collector).

        Returns:
            The compact episodes, or ``None`` when none finished.
        """
        if batch.batch_dims == 1:
            batch = batch.unsqueeze(0)
        elif batch.batch_dims > 2:  # [workers, envs, frames] of a multi-process collector
            batch = batch.reshape(-1, batch.shape[-1])
        if batch.batch_dims != 2 or batch.shape[0] != self.num_envs:
            raise ValueError(
                f"EpisodeAssembler expects batches [num_envs={self.num_envs}, frames]; "
                f"got {tuple(batch.shape)}."
            )
        data = batch.select(*self._selected, strict=False)
        done = _require(data, keys.next_key(self.done_key)).reshape(self.num_envs, -1)
        init = data.get(keys.IS_INIT, None)
        init = None if init is None else init.reshape(self.num_envs, -1)
        finished = []
        for env, row_done in enumerate(done.tolist()):
            row, start = data[env], 0
            frames = len(row_done)
            ends = [t for t, flag in enumerate(row_done) if flag]
            for end in ends:
                finished.extend(
                    self._take(env, row[start : end + 1], None if init is None else bool(init[env, start]))
                )
                start = end + 1
            if start < frames:
                self._hold(env, row[start:], None if init is None else bool(init[env, start]))
        if not finished:
            return None
        return torch.stack(finished)

    def _hold(self, env: int, segment: TensorDictBase, starts: bool | None) -> None:
        if not self._partial[env] and starts is False:
            return  # the tail of an episode whose start we never saw
        self._partial[env].append(segment)
        if sum(part.shape[0] for part in self._partial[env]) > self.layout.max_steps:
            raise ValueError(
                f"An episode of env {env} runs past max_steps={self.layout.max_steps}: the layout's "
                "limit must be at least the env's episode limit."
            )

    def _take(self, env: int, segment: TensorDictBase, starts: bool | None) -> list[TensorDict]:
        parts = self._partial[env]
        self._partial[env] = []
        if not parts and starts is False:
            return []
        steps = torch.cat([*parts, segment]) if parts else segment
        return [self.layout.compact(steps)]


class EpisodeReplayBuffer:
    """A TorchRL replay buffer of whole episodes that samples padded ``[batch, T]`` sequences.

    Args:
        layout: the episode layout.
        capacity: episodes kept (FIFO). Table 3.2: 5000.

    Keyword Args:
        batch_size: episodes per sample. Table 3.2: 32.
        trim: cut sampled batches to their longest episode (default ``True``).
        mask_key: where the validity mask goes. Defaults to ``("collector", "mask")``.
        device: the storage device.
        prioritized: sample episodes by their TD error (proportional prioritized replay [PER], see
            :class:`~torchrl_statebelief.experiment.priorities.ProportionalPriorities`) instead of
            uniformly. A sample then carries each episode's slot under ``"index"`` and its
            importance-sampling weight under ``"priority_weight"`` (``[batch, T]``, the episode's
            value at every step; the losses read the weight); :meth:`update_priority` takes the TD
            errors the loss wrote. Defaults to ``False``.
        alpha: the prioritization exponent. Defaults to 0.6.
        beta: the importance-sampling exponent of :meth:`sample` (anneal it towards 1 by setting
            ``buffer.beta``). Defaults to 0.4.
        priority_eps: added to every episode's TD error. Defaults to 1e-6.

    Examples:
        >>> layout = EpisodeLayout(("obs",), ("action",), ("reward",), max_steps=4)
        >>> steps = TensorDict({"obs": torch.arange(3.0), "action": torch.zeros(3),
        ...                     "next": {"obs": torch.arange(1.0, 4.0), "reward": torch.ones(3)}}, [3])
        >>> buffer = EpisodeReplayBuffer(layout, 10, batch_size=2)
        >>> buffer.extend(torch.stack([layout.compact(steps)]))
        >>> batch = buffer.sample()
        >>> batch["obs"][0].tolist(), batch["next", "obs"][0].tolist(), batch["collector", "mask"][0].tolist()
        ([0.0, 1.0, 2.0], [1.0, 2.0, 3.0], [True, True, True])
    """

    def __init__(
        self,
        layout: EpisodeLayout,
        capacity: int = 5000,
        *,
        batch_size: int = 32,
        trim: bool = True,
        mask_key: NestedKey = PADDING_MASK,
        device: torch.device | str = "cpu",
        prioritized: bool = False,
        alpha: float = 0.6,
        beta: float = 0.4,
        priority_eps: float = 1e-6,
    ) -> None:
        if isinstance(capacity, bool) or not isinstance(capacity, int) or capacity < 1:
            raise ValueError(f"capacity must be a positive integer; got {capacity!r}.")
        self.layout = layout
        self.batch_size = int(batch_size)
        self.trim = bool(trim)
        self.mask_key = mask_key
        self.buffer = ReplayBuffer(
            storage=LazyTensorStorage(capacity, device=device), batch_size=self.batch_size
        )
        self.priorities = (
            ProportionalPriorities(capacity, alpha=alpha, eps=priority_eps) if prioritized else None
        )
        self.beta = float(beta)
        self.store: ChunkStore | None = None
        self._changed = torch.zeros(capacity, dtype=torch.bool)  # slots written since the last state_dict()

    def save_incrementally(self, directory: str | os.PathLike[str]) -> None:
        """From now on :meth:`state_dict` writes the episodes stored since its last call to chunk files in
        ``directory`` and holds only their list: a periodic checkpoint adds what is new, not the whole
        buffer (see :mod:`~torchrl_statebelief.experiment.replay_store`). Call it before loading a
        state saved this way, with the directory it was saved to.
        """
        self.store = ChunkStore(directory)
        self._changed[: len(self)] = True

    def checkpoint_committed(self) -> None:
        """A checkpoint holding the last :meth:`state_dict` is in place: chunks it no longer lists go."""
        if self.store is not None:
            self.store.committed()

    def __len__(self) -> int:
        return len(self.buffer)

    def extend(self, episodes: TensorDictBase | None) -> None:
        """Stores compact episodes ``[K, max_steps + 1]`` (``None`` is ignored)."""
        if episodes is None or episodes.shape[0] == 0:
            return
        index = self.buffer.extend(episodes)
        self._changed[torch.as_tensor(index)] = True
        if self.priorities is not None:
            self.priorities.add(torch.as_tensor(index))

    def sample(self, batch_size: int | None = None) -> TensorDict:
        """Samples episodes (uniformly, or by priority) and returns them expanded, ``[batch, T]``."""
        if len(self) == 0:
            raise RuntimeError("EpisodeReplayBuffer.sample(): the buffer is empty.")
        n = batch_size or self.batch_size
        if self.priorities is None:
            return self.layout.expand(self.buffer.sample(n), trim=self.trim, mask_key=self.mask_key)
        index, weight = self.priorities.sample(n, size=len(self), beta=self.beta)
        batch = self.layout.expand(self.buffer.storage[index], trim=self.trim, mask_key=self.mask_key)
        steps = batch.shape[1]  # one entry per step, as every batch entry: the episode's, repeated
        batch.set(SAMPLE_INDEX, index.unsqueeze(1).expand(-1, steps).to(batch.device))
        batch.set(PRIORITY_WEIGHT, weight.unsqueeze(1).expand(-1, steps).to(batch.device))
        return batch

    def update_priority(self, batch: TensorDictBase, *, key: NestedKey = TD_ERROR) -> None:
        """Gives the episodes of a prioritized ``batch`` the mean TD error the loss wrote under ``key``.

        Raises:
            KeyError: the batch lacks ``"index"`` (not sampled by a prioritized buffer) or ``key`` (the
                loss was told ``set_keys(priority=None)``).
        """
        if self.priorities is None:
            raise RuntimeError(
                "update_priority: this buffer samples uniformly; build it with prioritized=True."
            )
        for needed in (SAMPLE_INDEX, key):
            if needed not in batch.keys(True, True):
                raise KeyError(
                    f"update_priority: the batch has no {needed!r}; pass the batch sample() returned, after "
                    "the loss wrote each step's TD error into it (its priority key)."
                )
        error = batch.get(key).detach().reshape(*batch.shape[:2], -1).mean(-1)
        mask = batch.get(self.mask_key, None)
        valid = torch.ones_like(error) if mask is None else mask.reshape(error.shape).to(error.dtype)
        per_episode = (error * valid).sum(-1) / valid.sum(-1).clamp_min(1)
        self.priorities.update(batch.get(SAMPLE_INDEX)[:, 0], per_episode)

    def state_dict(self) -> dict:
        """TorchRL's replay-buffer state (write cursor, counters) with the stored episodes only.

        The storage's rows past ``len(self)`` are never sampled and are left out: an early checkpoint of
        a 5000-episode buffer holds the episodes collected so far, not 5000 rows of padding. The rows are
        zlib-compressed (level 1; the padding of short episodes is zeros), exactly restored on load.
        """
        state = self.buffer.state_dict()
        n = len(self)
        if self.store is None:
            state = _with_storage_rows(state, lambda rows: compressed(rows[:n]))
        else:
            changed = self._changed[:n].nonzero().squeeze(-1)
            if changed.numel():
                self.store.write(changed, self.buffer.storage.get(changed))
            self._changed.zero_()
            state = _with_storage_rows(state, lambda rows: _row_layout(rows, n))
            state["chunks"] = self.store.manifest()
        if self.priorities is not None:
            state["priorities"] = self.priorities.state_dict()
        return state

    def load_state_dict(self, state_dict: dict) -> None:
        """Restores a :meth:`state_dict` (or the full TorchRL replay-buffer state older checkpoints hold)."""
        capacity = self.buffer.storage.max_size
        state_dict = dict(state_dict)
        priorities = state_dict.pop("priorities", None)
        chunks = state_dict.pop("chunks", None)
        if chunks is not None and self.store is None:
            raise ValueError(
                "EpisodeReplayBuffer.load_state_dict: the episodes were saved in chunk files; call "
                "save_incrementally(<the replay directory beside the checkpoint>) before loading."
            )
        if (priorities is None) != (self.priorities is None):
            raise ValueError(
                "EpisodeReplayBuffer.load_state_dict: the state was saved by a "
                f"{'uniform' if priorities is None else 'prioritized'} buffer; build this one with "
                f"prioritized={priorities is not None}."
            )
        self.buffer.load_state_dict(
            _with_storage_rows(state_dict, lambda rows: _padded(decompressed(rows), capacity))
        )
        self._changed.zero_()
        if chunks is not None:
            self.store.load(
                chunks, self.buffer.storage._storage
            )  # the rows; storage.set() would reset its length
        elif self.store is not None:  # saved whole: the next state_dict() writes every stored episode
            self._changed[: len(self)] = True
        if self.priorities is not None:
            self.priorities.load_state_dict(priorities)


def _with_storage_rows(state: dict, change: Callable[[Any], Any]) -> dict:
    """``state`` (a replay buffer's) with ``change`` applied to every stored tensor; the rest as it is.

    The storage's state dict is copied, not rebuilt: it carries the tensordict's metadata (its batch size).
    """
    rows = state["_storage"].get("_storage")
    if not isinstance(rows, dict):  # an empty buffer: nothing stored yet
        return state
    changed = copy.copy(rows)
    for key, value in rows.items():
        changed[key] = change(value)
    return {**state, "_storage": {**state["_storage"], "_storage": changed}}


def _row_layout(rows: torch.Tensor, n: int) -> dict:
    """The dtype and shape of ``rows[:n]`` with no data: zeros on load, which the chunks then fill."""
    return compressed(rows[:n].new_zeros((0, *rows.shape[1:]))) | {"shape": (n, *rows.shape[1:])}


def _padded(rows: torch.Tensor, capacity: int) -> torch.Tensor:
    """``rows`` followed by zero rows up to ``capacity`` (the storage's unwritten rows)."""
    if rows.shape[0] >= capacity:
        return rows
    full = rows.new_zeros((capacity, *rows.shape[1:]))
    full[: rows.shape[0]] = rows
    return full


def episode_statistics(
    episodes: TensorDictBase,
    *,
    reward_key: NestedKey = keys.REWARD,
    won_key: NestedKey | None = keys.BATTLE_WON,
) -> dict[str, torch.Tensor]:
    """Per-episode ``return`` and ``length`` (and ``won`` when the layout stores ``won_key``) of episodes.

    Examples:
        >>> layout = EpisodeLayout(("obs",), ("action",), ("reward",), max_steps=4)
        >>> steps = TensorDict({"obs": torch.zeros(2), "action": torch.zeros(2),
        ...                     "next": {"obs": torch.zeros(2), "reward": torch.tensor([1.0, 2.0])}}, [2])
        >>> stats = episode_statistics(torch.stack([layout.compact(steps)]))
        >>> stats["return"].tolist(), stats["length"].tolist()
        ([3.0], [2])
    """
    lengths = episodes.get(_LEN)[:, 0]
    reward = episodes.get((_TRANS, *_tuple(reward_key)))
    stats = {"return": reward.reshape(reward.shape[0], reward.shape[1], -1).sum((1, 2)), "length": lengths}
    if won_key is not None:
        won = episodes.get((_OBS, *_tuple(won_key)), None)
        if won is not None:
            rows = torch.arange(won.shape[0], device=won.device)
            stats["won"] = won.reshape(won.shape[0], won.shape[1], -1)[rows, lengths].any(-1)
    return stats
