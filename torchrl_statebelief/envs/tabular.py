"""A batched TorchRL environment that samples a tabular POMDP and exposes its privileged state.

:class:`TabularPOMDPEnv` turns any model with the interface of
:class:`~torchrl_statebelief.pomdp.TabularPOMDP` (``transition[a, s, s']``,
``observation[a, s', o]``, ``reward[s, a]``, ``initial_belief[s]``, ``terminal[s]``) into an
:class:`~torchrl.envs.EnvBase` with ``batch_size=[num_envs]``. Every step is vectorised over
the batch in torch: the next states are drawn with :func:`torch.multinomial` from the rows
``transition[a_i, s_i]`` gathered per env, the observations from ``observation[a_i, s'_i]``,
with a :class:`torch.Generator` the env owns (seeded by :meth:`~torchrl.envs.EnvBase.set_seed`).

Keys (``torchrl_statebelief.keys``): ``"observation"`` (what a policy may see), ``"state"``
(the privileged true state), ``"action"``; under ``"next"``: ``"reward"`` ``[*B, 1]`` float32,
``"done"``, ``"terminated"`` (the state reached is terminal in the model), ``"truncated"``
(``max_steps`` reached).

**The reset observation.** The model emits an observation only after an action, so an
episode's first observation is a convention. ``reset_observation="sample"`` (the default)
draws it from ``observation[0, s0, :]``, as if action 0 had led into the initial state
``s0``: informative, and :class:`~torchrl_statebelief.transforms.ExactBelief` starts from the
initial belief updated by it. ``reset_observation=k`` (an int) always emits observation ``k``,
which then carries no information: the belief at reset is exactly ``initial_belief`` — the
protocol of the published POMDP benchmarks, where the agent starts from ``b0`` without an
observation. ``num_observations`` never changes.

The env depends only on the model's tensors (duck typing): it imports nothing from
:mod:`torchrl_statebelief.pomdp` at run time.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Literal

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Categorical, Composite, OneHot, Unbounded

from torchrl_statebelief import keys
from torchrl_statebelief.envs.common import GeneratorEnvBase, done_spec

if TYPE_CHECKING:
    from torchrl_statebelief.pomdp import TabularPOMDP

__all__ = ["TabularPOMDPEnv"]

_FORMATS = ("index", "one_hot")


class TabularPOMDPEnv(GeneratorEnvBase):
    """Samples a tabular POMDP, ``num_envs`` episodes at a time, with the privileged ``"state"``.

    Args:
        pomdp: the model, e.g. a :class:`~torchrl_statebelief.pomdp.TabularPOMDP`
            (anything with ``transition``, ``observation``, ``reward``, ``initial_belief``,
            ``terminal`` tensors and ``num_states`` / ``num_actions`` / ``num_observations``).

    Keyword Args:
        num_envs: the batch size. Defaults to 1.
        state_format: ``"index"`` (int64 ``[*B]``, a ``Categorical(S)`` spec) or ``"one_hot"``
            (float32 ``[*B, S]``, a ``OneHot(S)`` spec) for ``"state"``. Defaults to ``"index"``.
        observation_format: the same choice for ``"observation"`` (``O`` values).
        max_steps: episode length after which ``"truncated"`` is set (``None``: no limit). A
            step that enters a terminal state is terminated, not truncated.
        reset_observation: ``"sample"`` draws the first observation from
            ``observation[0, s0, :]``; an int ``k`` always emits ``k`` (no information). See the
            module docstring. Defaults to ``"sample"``.
        device: where the model's tensors and the data live. Defaults to ``"cpu"``.
        seed: seeds the env's generator. ``None`` draws a seed from torch's global generator, so
            ``torch.manual_seed`` makes the env reproducible too.

    Raises:
        ValueError: an unknown format, ``num_envs < 1``, ``max_steps < 1``, or a reset
            observation outside ``[0, O)``.

    Partial steps: ``_step`` honours TorchRL's ``"_step"`` mask (an env whose entry is
    ``False`` keeps its state and returns its current observation, zero reward and not done),
    which :class:`~torchrl_statebelief.transforms.StateRequest` relies on when the envs of a
    batch are in different phases. Partial resets (``"_reset"``) resample only the masked envs.

    Examples:
        >>> import torch
        >>> from torchrl.envs.utils import check_env_specs
        >>> from torchrl_statebelief.pomdp import TabularPOMDP
        >>> T = torch.tensor([[[0.0, 1.0], [1.0, 0.0]]])          # one action: swap the state
        >>> O = torch.eye(2)[None]                                  # the observation is the state
        >>> pomdp = TabularPOMDP(T, O, [[1.0], [-1.0]], 0.9, [1.0, 0.0])
        >>> env = TabularPOMDPEnv(pomdp, num_envs=3, max_steps=4, seed=0)
        >>> check_env_specs(env)
        >>> rollout = env.rollout(4)
        >>> rollout["state"][0].tolist(), rollout["next", "reward"][0, :, 0].tolist()
        ([0, 1, 0, 1], [1.0, -1.0, 1.0, -1.0])
        >>> rollout["next", "truncated"][0, :, 0].tolist()
        [False, False, False, True]
    """

    def __init__(
        self,
        pomdp: TabularPOMDP,
        *,
        num_envs: int = 1,
        state_format: Literal["index", "one_hot"] = "index",
        observation_format: Literal["index", "one_hot"] = "index",
        max_steps: int | None = None,
        reset_observation: Literal["sample"] | int = "sample",
        device: torch.device | str = "cpu",
        seed: int | None = None,
    ) -> None:
        if state_format not in _FORMATS:
            raise ValueError(f"state_format must be one of {_FORMATS}, got {state_format!r}.")
        if observation_format not in _FORMATS:
            raise ValueError(f"observation_format must be one of {_FORMATS}, got {observation_format!r}.")
        if isinstance(num_envs, bool) or not isinstance(num_envs, int) or num_envs < 1:
            raise ValueError(f"num_envs must be a positive integer, got {num_envs!r}.")
        if max_steps is not None and (
            isinstance(max_steps, bool) or not isinstance(max_steps, int) or max_steps < 1
        ):
            raise ValueError(f"max_steps must be None or a positive integer, got {max_steps!r}.")
        num_observations = int(pomdp.num_observations)
        if reset_observation != "sample":
            if isinstance(reset_observation, bool) or not isinstance(reset_observation, int):
                raise ValueError(f"reset_observation must be 'sample' or an int, got {reset_observation!r}.")
            if not 0 <= reset_observation < num_observations:
                raise ValueError(
                    f"reset_observation={reset_observation} is outside [0, {num_observations}) "
                    "(the model's observations; the env never adds one)."
                )
        device = torch.device(device)
        super().__init__(device=device, batch_size=torch.Size([num_envs]))
        self.pomdp = pomdp
        self.state_format = state_format
        self.observation_format = observation_format
        self.max_steps = max_steps
        self.reset_observation = reset_observation
        self.num_states = int(pomdp.num_states)
        self.num_actions = int(pomdp.num_actions)
        self.num_observations = num_observations

        as64 = {"dtype": torch.float64, "device": device}
        # buffers, so that ``env.to(device)`` moves the model and the per-env state along
        self.register_buffer("_transition", torch.as_tensor(pomdp.transition, **as64).clone())
        self.register_buffer("_observation", torch.as_tensor(pomdp.observation, **as64).clone())
        self.register_buffer("_reward", torch.as_tensor(pomdp.reward, **as64).to(torch.float32))
        self.register_buffer("_initial_belief", torch.as_tensor(pomdp.initial_belief, **as64).clone())
        self.register_buffer(
            "_terminal", torch.as_tensor(pomdp.terminal, dtype=torch.bool, device=device).clone()
        )
        self.register_buffer("_state", torch.zeros(num_envs, dtype=torch.int64, device=device))
        self.register_buffer("_last_observation", torch.zeros(num_envs, dtype=torch.int64, device=device))
        self.register_buffer("_elapsed", torch.zeros(num_envs, dtype=torch.int64, device=device))

        self._make_specs()
        self._seed_generator(seed)

    def _make_specs(self) -> None:
        batch = self.batch_size
        device = self.device

        def discrete(n: int, fmt: str):
            if fmt == "index":
                return Categorical(n, shape=batch, dtype=torch.int64, device=device)
            return OneHot(n, shape=(*batch, n), dtype=torch.float32, device=device)

        self.observation_spec = Composite(
            {
                keys.OBSERVATION: discrete(self.num_observations, self.observation_format),
                keys.STATE: discrete(self.num_states, self.state_format),
            },
            shape=batch,
            device=device,
        )
        self.action_spec = Categorical(self.num_actions, shape=batch, dtype=torch.int64, device=device)
        self.reward_spec = Unbounded(shape=(*batch, 1), dtype=torch.float32, device=device)
        self.full_done_spec = done_spec(batch, device)

    def _format(self, index: torch.Tensor, n: int, fmt: str) -> torch.Tensor:
        if fmt == "index":
            return index.clone()
        return torch.nn.functional.one_hot(index, n).to(torch.float32)

    def _observation_td(
        self, done: torch.Tensor, terminated: torch.Tensor, truncated: torch.Tensor
    ) -> TensorDict:
        return TensorDict(
            {
                keys.OBSERVATION: self._format(
                    self._last_observation, self.num_observations, self.observation_format
                ),
                keys.STATE: self._format(self._state, self.num_states, self.state_format),
                keys.DONE: done,
                keys.TERMINATED: terminated,
                keys.TRUNCATED: truncated,
            },
            batch_size=self.batch_size,
            device=self.device,
        )

    def _sample(self, probabilities: torch.Tensor) -> torch.Tensor:
        return torch.multinomial(probabilities, 1, generator=self._generator).squeeze(-1)

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        mask = None if tensordict is None else tensordict.get("_reset", None)
        rows = torch.arange(self.batch_size[0], device=self.device)
        if mask is not None:
            rows = rows[mask.reshape(self.batch_size[0], -1).any(-1)]
        count = rows.numel()
        if count:
            start = self._sample(self._initial_belief.expand(count, -1))
            if self.reset_observation == "sample":
                first = self._sample(self._observation[0, start])
            else:
                first = torch.full((count,), self.reset_observation, dtype=torch.int64, device=self.device)
            self._state[rows] = start
            self._last_observation[rows] = first
            self._elapsed[rows] = 0
        false = torch.zeros((*self.batch_size, 1), dtype=torch.bool, device=self.device)
        return self._observation_td(false, false.clone(), false.clone())

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = tensordict.get(keys.ACTION)
        if action.shape != self.batch_size:
            action = action.reshape(self.batch_size)
        action = action.to(torch.int64)
        mask = tensordict.get("_step", None)
        num_envs = self.batch_size[0]
        reward = torch.zeros(num_envs, dtype=torch.float32, device=self.device)
        terminated = torch.zeros(num_envs, dtype=torch.bool, device=self.device)
        truncated = torch.zeros(num_envs, dtype=torch.bool, device=self.device)
        if mask is None:
            rows = slice(None)
            stepping = num_envs
        else:
            rows = mask.reshape(num_envs).nonzero().squeeze(-1)
            stepping = rows.numel()
        if stepping:
            state, act = self._state[rows], action[rows]
            invalid = (act < 0) | (act >= self.num_actions)  # only the envs that step must hold an action
            if bool(invalid.any()):
                raise ValueError(f"action {act[invalid][0].item()} is outside [0, {self.num_actions}).")
            next_state = self._sample(self._transition[act, state])
            observation = self._sample(self._observation[act, next_state])
            reward[rows] = self._reward[state, act]
            self._state[rows] = next_state
            self._last_observation[rows] = observation
            self._elapsed[rows] += 1
            ended = self._terminal[next_state]
            terminated[rows] = ended
            if self.max_steps is not None:
                truncated[rows] = (self._elapsed[rows] >= self.max_steps) & ~ended
        terminated, truncated = terminated.unsqueeze(-1), truncated.unsqueeze(-1)
        out = self._observation_td(terminated | truncated, terminated, truncated)
        out.set(keys.REWARD, reward.unsqueeze(-1))
        return out

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(num_states={self.num_states}, num_actions={self.num_actions}, "
            f"num_observations={self.num_observations}, num_envs={self.batch_size[0]}, "
            f"state_format={self.state_format!r}, observation_format={self.observation_format!r}, "
            f"max_steps={self.max_steps}, reset_observation={self.reset_observation!r})"
        )
