"""A batch of Python (gymnasium-style) envs as one TorchRL env with the privileged ``"state"``.

:class:`PrivilegedGymEnv` steps ``num_envs`` copies of a Python env in a plain loop inside one
:class:`~torchrl.envs.EnvBase` with ``batch_size=[num_envs]``, and writes what each copy shows
(``"observation"``) and its hidden Markov state (``"state"``) as float32 feature vectors. It is
the common base of :class:`~torchrl_statebelief.envs.popgym_env.POPGymEnv` and
:class:`~torchrl_statebelief.envs.minatar_env.POMinAtarEnv`.

**Why a loop and not ``ParallelEnv`` / ``SerialEnv`` over ``GymEnv``.** POPGym and MinAtar envs
take 15–50 µs a step; TorchRL's per-env wrappers cost more than that in tensordict bookkeeping,
``SerialEnv`` adds it once per sub-env and ``ParallelEnv`` adds process hops, which on one busy
core cost more than the envs themselves. One loop that fills numpy arrays and makes one
tensordict per batched step keeps the adapter's overhead well below the cost of WBU's updates.
``GymEnv`` would also rename a dict entry ``"state"`` to ``"observation"``
([TorchRL: torchrl/envs/gym_like.py]); here the two keys are built explicitly. Subclasses say how to
build one copy and how to read its observation and state; everything else (specs, partial resets,
seeding, time limit) lives here.

Seeding: :meth:`~torchrl.envs.EnvBase.set_seed` (or ``seed=``) gives copy ``i`` the seed
``seed + i`` at its next reset; later resets continue each copy's own generator.

Examples:
    >>> import numpy as np
    >>> class Coin:                                          # a two-state toy: the state is hidden
    ...     def reset(self, *, seed=None):
    ...         self.rng = np.random.default_rng(seed) if seed is not None else self.rng
    ...         self.s = int(self.rng.integers(2)); return 0, {}
    ...     def step(self, action):
    ...         reward = float(action == self.s); self.s = int(self.rng.integers(2))
    ...         return 0, reward, False, False, {}
    >>> class CoinEnv(PrivilegedGymEnv):
    ...     def _make_env(self, index): return Coin()
    ...     def _features(self, env, observation):
    ...         return np.zeros(1, np.float32), np.eye(2, dtype=np.float32)[env.s]
    >>> env = CoinEnv(num_actions=2, observation_dim=1, state_dim=2, num_envs=3, max_episode_steps=4, seed=0)
    >>> rollout = env.rollout(4)
    >>> rollout["state"].shape, rollout["next", "truncated"][:, -1].all().item()
    (torch.Size([3, 4, 2]), True)
"""

from __future__ import annotations

from abc import abstractmethod
from typing import Any

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from torchrl_statebelief import keys
from torchrl_statebelief.envs.common import done_spec
from torchrl_statebelief.envs.snapshot import restore, snapshot

__all__ = ["PrivilegedGymEnv", "space_size", "space_features"]


def space_size(space: Any) -> int:
    """Length of :func:`space_features` for a gymnasium space.

    ``Discrete(n)`` → ``n`` (one-hot), ``MultiDiscrete(nvec)`` → ``sum(nvec)`` (one-hot per entry),
    ``Box`` / ``MultiBinary`` → number of entries, ``Tuple`` / ``Dict`` → the sum over their parts.

    Raises:
        TypeError: another kind of space.

    Examples:
        >>> from gymnasium import spaces
        >>> space_size(spaces.Tuple((spaces.MultiDiscrete([4, 4]), spaces.Box(0, 1, (4,)))))
        12
    """
    from gymnasium import spaces

    if isinstance(space, spaces.Discrete):
        return int(space.n)
    if isinstance(space, spaces.MultiDiscrete):
        return int(np.asarray(space.nvec).sum())
    if isinstance(space, (spaces.Box, spaces.MultiBinary)):
        return int(np.prod(space.shape))
    if isinstance(space, spaces.Tuple):
        return sum(space_size(s) for s in space.spaces)
    if isinstance(space, spaces.Dict):
        return sum(space_size(s) for s in space.spaces.values())
    raise TypeError(f"space_size: unsupported gymnasium space {space!r}.")


def space_features(space: Any, value: Any) -> np.ndarray:
    """A value of a gymnasium space as a flat float32 feature vector (see :func:`space_size`).

    Examples:
        >>> from gymnasium import spaces
        >>> space_features(spaces.Discrete(3), 2).tolist()
        [0.0, 0.0, 1.0]
        >>> space_features(spaces.Tuple((spaces.MultiDiscrete([2, 2]), spaces.Box(0, 1, (1,)))),
        ...                (np.array([1, 0]), np.array([0.5]))).tolist()
        [0.0, 1.0, 1.0, 0.0, 0.5]
    """
    from gymnasium import spaces

    if isinstance(space, spaces.Discrete):
        out = np.zeros(int(space.n), np.float32)
        out[int(value) - int(space.start)] = 1.0
        return out
    if isinstance(space, spaces.MultiDiscrete):
        nvec = np.asarray(space.nvec).reshape(-1)
        out = np.zeros(int(nvec.sum()), np.float32)
        offsets = np.concatenate([[0], np.cumsum(nvec)[:-1]])
        out[offsets + np.asarray(value, dtype=np.int64).reshape(-1)] = 1.0
        return out
    if isinstance(space, (spaces.Box, spaces.MultiBinary)):
        return np.asarray(value, dtype=np.float32).reshape(-1)
    if isinstance(space, spaces.Tuple):
        return np.concatenate([space_features(s, v) for s, v in zip(space.spaces, value, strict=True)])
    if isinstance(space, spaces.Dict):
        return np.concatenate([space_features(s, value[k]) for k, s in space.spaces.items()])
    raise TypeError(f"space_features: unsupported gymnasium space {space!r}.")


class PrivilegedGymEnv(EnvBase):
    """``num_envs`` Python envs stepped in one loop; float ``"observation"`` and privileged ``"state"``.

    A copy must offer ``reset(*, seed=None) -> (observation, info)`` and
    ``step(action) -> (observation, reward, terminated, truncated, info)`` (the gymnasium API).
    Subclasses implement :meth:`_make_env` and :meth:`_features`.

    Args:
        num_actions: size of the discrete action space (``"action"``: int64 ``[*B]``).
        observation_dim: length of the observation features.
        state_dim: length of the state features.

    Keyword Args:
        num_envs: copies stepped together (the batch size). Defaults to 1.
        max_episode_steps: truncate an episode after this many steps (``None``: the copy's own
            limit only). Defaults to ``None``.
        seed: seed of the first reset (copy ``i`` gets ``seed + i``); ``None`` draws one.
        device: where the tensors go. Defaults to CPU.

    Keys: ``"observation"``, ``"state"`` (float32 ``[*B, dim]``), ``"action"``; under ``"next"``
    ``"reward"`` ``[*B, 1]``, ``"done"``, ``"terminated"``, ``"truncated"`` ``[*B, 1]``.
    """

    episode_attributes: tuple[str, ...] = ("_observation", "_state", "_elapsed", "_pending_seeds")
    """The env's own attributes that an episode in flight changes (saved by :meth:`get_extra_state`)."""

    def __init__(
        self,
        num_actions: int,
        observation_dim: int,
        state_dim: int,
        *,
        num_envs: int = 1,
        max_episode_steps: int | None = None,
        seed: int | None = None,
        device: torch.device | str = "cpu",
    ) -> None:
        for name, value in [
            ("num_actions", num_actions),
            ("observation_dim", observation_dim),
            ("state_dim", state_dim),
            ("num_envs", num_envs),
        ]:
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"{name} must be a positive int, got {value!r}.")
        if max_episode_steps is not None and (
            isinstance(max_episode_steps, bool) or int(max_episode_steps) < 1
        ):
            raise ValueError(f"max_episode_steps must be a positive int or None, got {max_episode_steps!r}.")
        super().__init__(device=device, batch_size=torch.Size([num_envs]))
        self.num_actions = num_actions
        self.observation_dim = observation_dim
        self.state_dim = state_dim
        self.num_envs = num_envs
        self.max_episode_steps = None if max_episode_steps is None else int(max_episode_steps)
        self._envs = [self._make_env(i) for i in range(num_envs)]
        self._observation = np.zeros((num_envs, observation_dim), np.float32)
        self._state = np.zeros((num_envs, state_dim), np.float32)
        self._elapsed = np.zeros(num_envs, np.int64)
        self._pending_seeds: list[int | None] = [None] * num_envs
        batch = self.batch_size
        self.observation_spec = Composite(
            {
                keys.OBSERVATION: Unbounded(
                    shape=(*batch, observation_dim), dtype=torch.float32, device=self.device
                ),
                keys.STATE: Unbounded(shape=(*batch, state_dim), dtype=torch.float32, device=self.device),
            },
            shape=batch,
            device=self.device,
        )
        self.action_spec = Categorical(num_actions, shape=batch, dtype=torch.int64, device=self.device)
        self.reward_spec = Unbounded(shape=(*batch, 1), dtype=torch.float32, device=self.device)
        self.full_done_spec = done_spec(batch, self.device)
        if seed is None:
            seed = int(np.random.SeedSequence().generate_state(1)[0])
        self.set_seed(int(seed))

    # ------------------------------------------------------------- subclass API
    @abstractmethod
    def _make_env(self, index: int) -> Any:
        """Builds copy ``index`` (called once per copy, in ``__init__``)."""

    @abstractmethod
    def _features(self, env: Any, observation: Any) -> tuple[np.ndarray, np.ndarray]:
        """``(observation features, state features)`` of ``env`` right after it returned ``observation``."""

    # ---------------------------------------------------------------- EnvBase
    def _set_seed(self, seed: int | None) -> None:
        if seed is not None:
            self._pending_seeds = [int(seed) + i for i in range(self.num_envs)]

    def _record(self, index: int, observation: Any) -> None:
        obs, state = self._features(self._envs[index], observation)
        self._observation[index] = obs
        self._state[index] = state

    def _tensordict(self, **extra: torch.Tensor) -> TensorDict:
        return TensorDict(
            {
                keys.OBSERVATION: torch.from_numpy(self._observation.copy()).to(self.device),
                keys.STATE: torch.from_numpy(self._state.copy()).to(self.device),
                **extra,
            },
            batch_size=self.batch_size,
            device=self.device,
        )

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs: Any) -> TensorDictBase:
        mask = None if tensordict is None else tensordict.get("_reset", None)
        if mask is None:
            rows = range(self.num_envs)
        else:
            rows = mask.reshape(self.num_envs, -1).any(-1).nonzero().squeeze(-1).tolist()
        for i in rows:
            seed, self._pending_seeds[i] = self._pending_seeds[i], None
            observation, _ = self._envs[i].reset(seed=seed)
            self._elapsed[i] = 0
            self._record(i, observation)
        false = torch.zeros((*self.batch_size, 1), dtype=torch.bool, device=self.device)
        return self._tensordict(
            **{keys.DONE: false, keys.TERMINATED: false.clone(), keys.TRUNCATED: false.clone()}
        )

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = tensordict.get(keys.ACTION).reshape(self.num_envs).to(torch.int64).cpu().numpy()
        mask = tensordict.get("_step", None)
        rows = (
            range(self.num_envs)
            if mask is None
            else mask.reshape(self.num_envs).nonzero().squeeze(-1).tolist()
        )
        reward = np.zeros(self.num_envs, np.float32)
        terminated = np.zeros(self.num_envs, bool)
        truncated = np.zeros(self.num_envs, bool)
        for i in rows:
            a = int(action[i])
            if not 0 <= a < self.num_actions:
                raise ValueError(
                    f"{type(self).__name__}: action {a} of env {i} is outside [0, {self.num_actions})."
                )
            observation, r, term, trunc, _ = self._envs[i].step(a)
            self._elapsed[i] += 1
            if self.max_episode_steps is not None and self._elapsed[i] >= self.max_episode_steps:
                trunc = True
            reward[i], terminated[i] = float(r), bool(term)
            truncated[i] = bool(trunc) and not bool(term)
            self._record(i, observation)
        term_t = torch.from_numpy(terminated).to(self.device).unsqueeze(-1)
        trunc_t = torch.from_numpy(truncated).to(self.device).unsqueeze(-1)
        return self._tensordict(
            **{
                keys.REWARD: torch.from_numpy(reward).to(self.device).unsqueeze(-1),
                keys.DONE: term_t | trunc_t,
                keys.TERMINATED: term_t,
                keys.TRUNCATED: trunc_t,
            }
        )

    # ---------------------------------------------------------------- snapshots
    def get_extra_state(self) -> dict[str, Any]:
        """The episodes in flight: every copy's attributes, the features last seen and the step counts.

        ``env.state_dict()`` holds it (``nn.Module``'s extra state) as plain data (see
        :mod:`torchrl_statebelief.envs.snapshot`), so a checkpoint of a collector's env resumes
        its episodes mid-way, step for step, with ``env.load_state_dict(...)``.

        Raises:
            TypeError: a copy keeps its episode in something with no plain-data form (named).
        """
        return {
            "copies": [snapshot(env) for env in self._envs],
            "env": snapshot(self, attributes=self.episode_attributes),
        }

    def set_extra_state(self, state: dict[str, Any]) -> None:
        """Restores :meth:`get_extra_state` (from an env built with the same arguments)."""
        copies = state["copies"]
        if len(copies) != self.num_envs:
            raise ValueError(
                f"{type(self).__name__}.load_state_dict: the state holds {len(copies)} copies, this env "
                f"{self.num_envs}; build the env with the num_envs the state was saved from."
            )
        for env, saved in zip(self._envs, copies, strict=True):
            restore(env, saved)
        restore(self, state["env"])

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(num_envs={self.num_envs}, num_actions={self.num_actions}, "
            f"observation_dim={self.observation_dim}, state_dim={self.state_dim}, "
            f"max_episode_steps={self.max_episode_steps})"
        )
