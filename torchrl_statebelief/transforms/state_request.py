"""``StateRequest``: let an agent buy the privileged true state at a cost (POMDP-SR, thesis §4.4).

The transform works on any TorchRL env that exposes the true state under ``"state"``
(``keys.STATE``). It adds the action ``"request_state"`` (``Categorical(2)``, int64 ``[*B]``:
1 = pay ``cost`` and see the state) next to the env's own actions, and the observations
``"revealed_state"`` (the state's shape and dtype, zeros when not revealed) and
``"state_revealed"`` (bool ``[*B, 1]``). Two modes:

* ``mode="two_phase"`` — the equivalent POMDP of Definition 4.2. Every base step becomes two
  env steps, told apart by the observation ``"phase"`` (int64 ``[*B, 1]``):

  ========  =================  ==========================================================
  phase in  reads              does
  ========  =================  ==========================================================
  0         ``request_state``  does **not** step the base env; reveals the current state if
                               requested; reward ``-cost`` if requested, else 0; never done;
                               phase becomes 1
  1         the env actions    steps the base env (``request_state`` ignored); base reward,
                               done flags and observations; nothing revealed; phase becomes 0
  ========  =================  ==========================================================

* ``mode="joint"`` — AMRL style: one step per base step, the request is taken with the action;
  if requested the reward is the base reward minus ``cost`` and the state *reached* is revealed
  with the next observation.

In both modes a rollout's summed reward is the base env's summed reward minus ``cost`` times
the number of requests. Discounting is left to the user's value estimator (see
``docs/state_requests.md`` for the √γ of the two-phase model).

**Per-env phases.** Each env of a batch has its own phase. A request sub-step skips the base
env through TorchRL's partial-step mechanism (the ``"_step"`` mask, as
:class:`~torchrl.envs.transforms.ConditionalSkip` does): when every env of the batch is in
phase 0 the base env is not called at all; when phases are mixed (e.g. after a partial reset
that follows a phase-0 step) a batch-locked base env receives the mask and must honour it —
TorchRL's contract for batch-locked envs, which :class:`~torchrl_statebelief.envs.TabularPOMDPEnv`
follows — and a non-batch-locked one is stepped on the sub-batch of phase-1 envs. With
synchronous rollouts and auto-reset the phases stay aligned anyway: only phase-1 steps can end
an episode.

**Placement.** When no env of a batch steps, TorchRL skips the ``_step`` of *every* transform
of the same :class:`~torchrl.envs.TransformedEnv`, so in two-phase mode ``StateRequest`` must
be the last transform of its ``TransformedEnv``; anything that must see the request sub-steps
(``ExactBelief``, ``RewardSum``, ``StepCounter``...) goes in an outer one built with
``auto_unwrap=False``. A violation raises a ``RuntimeError`` that says so. Joint mode has no
such constraint.
"""

from __future__ import annotations

import math
from typing import Literal

import torch
from tensordict import TensorDictBase
from torchrl.data import Binary, Bounded, Categorical, Composite, OneHot, TensorSpec
from torchrl.envs import Compose, Transform

from torchrl_statebelief import keys
from torchrl_statebelief.keys import NestedKey

__all__ = ["StateRequest"]

_MODES = ("two_phase", "joint")
_OWN_KEYS = (keys.REVEALED_STATE, keys.STATE_REVEALED, keys.PHASE)
_ACTIVE = "_state_request_active"
"""Private entry of the inverted tensordict: the caller's own ``"_step"`` mask, which ours replaces."""


def _revealed_spec(state_spec: TensorSpec) -> TensorSpec:
    """The spec of a revealed state: the state's shape and dtype, with zeros allowed."""
    if isinstance(state_spec, OneHot):  # one-hot rows, or the all-zero "not revealed" row
        n, shape = state_spec.shape[-1], state_spec.shape
        return Binary(n=n, shape=shape, device=state_spec.device, dtype=state_spec.dtype)
    if isinstance(state_spec, Categorical):  # index 0 is a valid value
        return state_spec.clone()
    if isinstance(state_spec, Bounded):
        zero = torch.zeros((), dtype=state_spec.space.low.dtype, device=state_spec.device)
        return Bounded(
            low=torch.minimum(state_spec.space.low, zero),
            high=torch.maximum(state_spec.space.high, zero),
            shape=state_spec.shape,
            device=state_spec.device,
            dtype=state_spec.dtype,
        )
    return state_spec.clone()


def _expand_mask(mask: torch.Tensor, like: torch.Tensor) -> torch.Tensor:
    """``mask`` ``[*B]`` reshaped to broadcast against ``like`` ``[*B, ...]``."""
    return mask.reshape(*mask.shape, *([1] * (like.ndim - mask.ndim)))


class StateRequest(Transform):
    """Adds a paid ``"request_state"`` action that reveals the privileged ``"state"``.

    Args:
        cost: the price ``c > 0`` of one request, charged as a reward of ``-cost``.

    Keyword Args:
        mode: ``"two_phase"`` (Definition 4.2: a request sub-step, then an action sub-step) or
            ``"joint"`` (AMRL: request and action together, the next state revealed).
            Defaults to ``"two_phase"``.
        state_key: where the parent env exposes the true state. Defaults to ``keys.STATE``.

    Raises:
        ValueError: ``cost`` is not a positive finite number, or ``mode`` is unknown.
        KeyError: (when the specs are built) the parent env has no ``state_key`` observation,
            or already has a ``"request_state"`` action.
        RuntimeError: (two-phase) another transform follows this one in its ``TransformedEnv``.

    Examples:
        >>> import torch
        >>> from torchrl.envs import TransformedEnv
        >>> from torchrl.envs.utils import check_env_specs
        >>> from torchrl_statebelief.envs import TabularPOMDPEnv
        >>> from torchrl_statebelief.pomdp import TabularPOMDP
        >>> T = torch.full((2, 3, 3), 1 / 3)                  # the state reshuffles uniformly
        >>> pomdp = TabularPOMDP(T, torch.ones(2, 3, 1), torch.ones(3, 2), 0.9, torch.ones(3) / 3)
        >>> env = TransformedEnv(TabularPOMDPEnv(pomdp, num_envs=2, seed=0), StateRequest(0.5))
        >>> check_env_specs(env)
        >>> td = env.reset()
        >>> td["phase"].squeeze(-1).tolist()
        [0, 0]
        >>> td["request_state"] = torch.tensor([1, 0])      # env 0 buys its state
        >>> td["action"] = torch.tensor([0, 0])             # ignored in phase 0
        >>> out = env.step(td)["next"]
        >>> out["reward"].squeeze(-1).tolist(), out["phase"].squeeze(-1).tolist()
        ([-0.5, 0.0], [1, 1])
        >>> bool((out["revealed_state"][0] == td["state"][0]).all())
        True
        >>> out["state_revealed"].squeeze(-1).tolist()
        [True, False]
        >>> bool((out["state"] == td["state"]).all())       # the base env did not move
        True
    """

    def __init__(
        self,
        cost: float,
        *,
        mode: Literal["two_phase", "joint"] = "two_phase",
        state_key: NestedKey = keys.STATE,
    ) -> None:
        if (
            isinstance(cost, bool)
            or not isinstance(cost, (int, float))
            or not math.isfinite(cost)
            or cost <= 0
        ):
            raise ValueError(
                "StateRequest needs a positive, finite request cost (the price of seeing the state once), "
                f"got {cost!r}."
            )
        if mode not in _MODES:
            raise ValueError(f"StateRequest mode must be one of {_MODES}, got {mode!r}.")
        in_keys: list[NestedKey] = [state_key, keys.REQUEST_STATE]
        out_keys: list[NestedKey] = [keys.REVEALED_STATE, keys.STATE_REVEALED]
        if mode == "two_phase":
            in_keys.append(keys.PHASE)
            out_keys.append(keys.PHASE)
        super().__init__(in_keys=in_keys, out_keys=out_keys)
        self.cost = float(cost)
        self.mode = mode
        self.state_key = state_key

    # ------------------------------------------------------------------ specs
    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        if self.state_key not in observation_spec.keys(True, True):
            raise self._missing_state(list(observation_spec.keys(True, True)))
        batch = observation_spec.shape
        device = observation_spec.device
        observation_spec[keys.REVEALED_STATE] = _revealed_spec(observation_spec[self.state_key])
        observation_spec[keys.STATE_REVEALED] = Categorical(
            2, shape=(*batch, 1), dtype=torch.bool, device=device
        )
        if self.mode == "two_phase":
            observation_spec[keys.PHASE] = Categorical(2, shape=(*batch, 1), dtype=torch.int64, device=device)
        return observation_spec

    def transform_action_spec(self, action_spec: Composite) -> Composite:
        if keys.REQUEST_STATE in action_spec.keys(True, True):
            raise KeyError(
                f"The parent env already has a {keys.REQUEST_STATE!r} action: is StateRequest applied twice?"
            )
        action_spec[keys.REQUEST_STATE] = Categorical(
            2, shape=action_spec.shape, dtype=torch.int64, device=action_spec.device
        )
        return action_spec

    # --------------------------------------------------------------- helpers
    def _missing_state(self, available: list[NestedKey]) -> KeyError:
        return KeyError(
            f"StateRequest reveals the privileged state, but the parent env has no {self.state_key!r} "
            f"observation (its observation keys: {available}). Expose the true state under "
            f"{self.state_key!r} (torchrl_statebelief.keys.STATE) or pass state_key=... to StateRequest."
        )

    def _check_placement(self) -> None:
        if self.mode != "two_phase":
            return
        node: Transform = self
        ref = self.__dict__.get("_container")
        while ref is not None:
            container = ref()
            if not isinstance(container, Compose):
                return
            if container.transforms[-1] is not node:
                later = container.transforms[list(container.transforms).index(node) + 1 :]
                raise RuntimeError(
                    "StateRequest(mode='two_phase') must be the last transform of its TransformedEnv: a "
                    "request sub-step does not step the base env, and TorchRL then skips the _step of every "
                    "transform of that TransformedEnv, so "
                    f"{[type(t).__name__ for t in later]} would miss it. "
                    "Put them in an outer env: TransformedEnv(TransformedEnv(env, StateRequest(cost)), "
                    "transform, auto_unwrap=False)."
                )
            node, ref = container, container.__dict__.get("_container")

    def _batch_mask(self, value: torch.Tensor, batch: torch.Size) -> torch.Tensor:
        """A ``[*B]`` or ``[*B, 1]`` entry as ``[*B]``."""
        return value.flatten(len(batch))[..., 0] if value.ndim > len(batch) else value

    def _requests(
        self, tensordict: TensorDictBase, where: torch.Tensor | None, *, validate: bool = True
    ) -> torch.Tensor:
        """The ``[*B]`` boolean requests; ``where`` restricts the 0/1 check to the rows that use them."""
        request = tensordict.get(keys.REQUEST_STATE, None)
        if request is None:
            raise KeyError(
                f"StateRequest expects the action {keys.REQUEST_STATE!r} (1 = pay {self.cost} and see the "
                "state) in the tensordict given to env.step."
            )
        request = self._batch_mask(request, tensordict.batch_size)
        check = request if where is None else request[where]
        if validate and bool(((check != 0) & (check != 1)).any()):
            raise ValueError(f"{keys.REQUEST_STATE!r} must be 0 or 1, got values {check.unique().tolist()}.")
        return request.bool()

    def _parent_keys(self) -> tuple[list[NestedKey], list[NestedKey], list[NestedKey]]:
        parent = self.parent
        reward_keys = list(parent.reward_keys)
        if len(reward_keys) != 1:
            raise RuntimeError(
                f"StateRequest needs exactly one reward key in the parent env, found {reward_keys}."
            )
        return list(parent.full_observation_spec.keys(True, True)), reward_keys, list(parent.done_keys)

    def _hidden(self, state: torch.Tensor) -> torch.Tensor:
        return torch.zeros_like(state)

    def _request_outputs(
        self, tensordict: TensorDictBase, request: torch.Tensor
    ) -> dict[NestedKey, torch.Tensor]:
        """What a request sub-step returns: the current observation, ``-cost`` if requested, phase 1."""
        observation_keys, reward_keys, done_keys = self._parent_keys()
        out: dict[NestedKey, torch.Tensor] = {}
        for key in observation_keys:
            value = tensordict.get(key, None)
            if value is None:
                raise KeyError(
                    f"A request sub-step returns the current observation, but {key!r} is missing from the "
                    "tensordict given to env.step (pass the tensordict returned by reset / step_mdp)."
                )
            out[key] = value
        state = tensordict.get(self.state_key)
        parent = self.parent
        env_dims = len(parent.batch_size)

        def zeros(spec: TensorSpec) -> torch.Tensor:  # the data's batch, the entry's own dims
            shape = (*tensordict.batch_size, *spec.shape[env_dims:])
            return torch.zeros(shape, dtype=spec.dtype, device=state.device)

        reward = zeros(parent.full_reward_spec[reward_keys[0]])
        out[reward_keys[0]] = reward - self.cost * _expand_mask(request, reward).to(reward.dtype)
        for key in done_keys:
            out[key] = zeros(parent.full_done_spec[key])
        out[keys.REVEALED_STATE] = torch.where(_expand_mask(request, state), state, self._hidden(state))
        out[keys.STATE_REVEALED] = request.unsqueeze(-1).clone()
        out[keys.PHASE] = torch.ones((*request.shape, 1), dtype=torch.int64, device=state.device)
        return out

    # ------------------------------------------------------------ env hooks
    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        self._check_placement()
        state = tensordict_reset.get(self.state_key, None)
        if state is None:
            raise self._missing_state(list(tensordict_reset.keys(True, True)))
        batch = tensordict_reset.batch_size
        tensordict_reset.set(keys.REVEALED_STATE, self._hidden(state))
        tensordict_reset.set(
            keys.STATE_REVEALED, torch.zeros((*batch, 1), dtype=torch.bool, device=state.device)
        )
        if self.mode == "two_phase":
            tensordict_reset.set(keys.PHASE, torch.zeros((*batch, 1), dtype=torch.int64, device=state.device))
        return tensordict_reset

    def _inv_call(self, tensordict: TensorDictBase) -> TensorDictBase:
        if self.mode != "two_phase":
            self._requests(tensordict, None)  # validated before the base env moves; used in _step
            return tensordict
        self._check_placement()
        phase = tensordict.get(keys.PHASE, None)
        if phase is None:
            raise KeyError(
                f"StateRequest(mode='two_phase') needs the {keys.PHASE!r} entry returned by reset/step in "
                "the tensordict given to env.step."
            )
        batch = tensordict.batch_size
        acting = self._batch_mask(phase, batch) == 1
        active = tensordict.get("_step", None)
        active = torch.ones_like(acting) if active is None else active.reshape(batch).bool()
        requesting = active & ~acting
        request = self._requests(tensordict, requesting) & requesting
        stepping = active & acting
        if bool(stepping.all()):
            return tensordict
        batch_locked = self.parent.batch_locked
        if batch_locked:  # TorchRL hands our "_step" to the base env and to _step: keep the caller's
            tensordict.set(_ACTIVE, active)
        tensordict.set("_step", stepping)
        if not bool(stepping.any()) or not batch_locked:
            # TorchRL fills the envs it does not step from the root of this tensordict (and, when
            # none steps, skips every transform's _step): write what a request sub-step returns.
            outputs = self._request_outputs(tensordict, request)
            if not bool(active.all()):
                for key, value in outputs.items():
                    current = tensordict.get(key, None)
                    if current is not None:
                        outputs[key] = torch.where(_expand_mask(requesting, value), value, current)
            for key, value in outputs.items():
                tensordict.set(key, value)
        return tensordict

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        if self.mode == "joint":
            return self._joint_step(tensordict, next_tensordict)
        batch = next_tensordict.batch_size
        acting = self._batch_mask(tensordict.get(keys.PHASE), batch) == 1
        active = tensordict.get(_ACTIVE, None)  # set when _inv_call replaced the caller's "_step"
        if active is None:
            active = tensordict.get("_step", None)
        active = torch.ones_like(acting) if active is None else active.reshape(batch).bool()
        stepping = active & acting
        state = next_tensordict.get(self.state_key)
        next_tensordict.set(keys.REVEALED_STATE, self._hidden(state))
        next_tensordict.set(
            keys.STATE_REVEALED, torch.zeros((*batch, 1), dtype=torch.bool, device=state.device)
        )
        next_tensordict.set(keys.PHASE, torch.zeros((*batch, 1), dtype=torch.int64, device=state.device))
        if bool(stepping.all()):
            return next_tensordict
        # Mixed phases: the base env honoured the "_step" mask; the rows it did not step get the
        # outputs of a request sub-step (or, for rows masked out by the caller, their current values).
        requesting = active & ~acting
        request = self._requests(tensordict, requesting) & requesting
        outputs = self._request_outputs(tensordict, request)
        for key, value in outputs.items():
            current = tensordict.get(key, None) if key in _OWN_KEYS else None
            if current is not None:
                value = torch.where(_expand_mask(requesting, value), value, current)
            stepped = next_tensordict.get(key)
            next_tensordict.set(key, torch.where(_expand_mask(stepping, value), stepped, value))
        return next_tensordict

    def _joint_step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        batch = next_tensordict.batch_size
        active = tensordict.get("_step", None)
        request = self._requests(tensordict, None, validate=False)  # validated by _inv_call
        if active is not None:
            request = request & active.reshape(batch).bool()
        _, reward_keys, _ = self._parent_keys()
        reward = next_tensordict.get(reward_keys[0])
        next_tensordict.set(
            reward_keys[0], reward - self.cost * _expand_mask(request, reward).to(reward.dtype)
        )
        state = next_tensordict.get(self.state_key)
        next_tensordict.set(
            keys.REVEALED_STATE, torch.where(_expand_mask(request, state), state, self._hidden(state))
        )
        next_tensordict.set(keys.STATE_REVEALED, request.unsqueeze(-1).clone())
        return next_tensordict

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        raise NotImplementedError(
            "StateRequest acts inside an env (TransformedEnv); it has no meaning on stored data."
        )

    def __repr__(self) -> str:
        return f"{type(self).__name__}(cost={self.cost}, mode={self.mode!r})"
