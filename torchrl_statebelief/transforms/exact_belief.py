"""``ExactBelief``: the exact Bayes filter of a tabular POMDP, carried through TorchRL rollouts.

The transform writes ``"state_belief"`` (``keys.STATE_BELIEF``), a probability vector
``[*B, S]`` (float64 by default, so that it stays exact; ``dtype=torch.float32`` for networks),
from what a deployed agent sees: the action, the observation and — with
:class:`~torchrl_statebelief.transforms.StateRequest` — the revealed state. It never reads
the privileged ``"state"``.

========================================  ===============================================
step                                      belief
========================================  ===============================================
reset                                     ``initial_belief``; when the env samples the
                                          reset observation ``o0 ~ O(. | s0, 0)``,
                                          ``b0'(s) ∝ O(o0 | s, 0) b0(s)`` (see
                                          :class:`~torchrl_statebelief.envs.TabularPOMDPEnv`)
env action ``a``, next observation ``o``  ``b'(s') ∝ O(o | s', a) Σ_s P(s' | s, a) b(s)``
``"state_revealed"`` true                 one-hot on ``"revealed_state"`` (after the update
                                          above in joint mode, where the state reached is
                                          revealed)
two-phase request sub-step, no request    unchanged
========================================  ===============================================

The update is vectorised over the batch: one matrix product per distinct action in the
batch, never a loop over envs. An observation of probability 0 under the belief (the model
and the env disagree) raises a ``ValueError``, and so does a revealed state the belief gives
probability 0.

In two-phase mode ``ExactBelief`` must see the request sub-steps, so it goes in a
``TransformedEnv`` *around* the one holding ``StateRequest`` (``auto_unwrap=False``); see
:class:`~torchrl_statebelief.transforms.StateRequest`.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import torch
from tensordict import TensorDictBase
from torchrl.data import Binary, Bounded, Composite, OneHot, TensorSpec
from torchrl.envs import Transform

from torchrl_statebelief import keys
from torchrl_statebelief.envs.tabular import TabularPOMDPEnv

if TYPE_CHECKING:
    from torchrl_statebelief.pomdp import TabularPOMDP

__all__ = ["ExactBelief"]


def _is_one_hot(spec: TensorSpec) -> bool:
    """Whether a discrete entry is laid out as indicator rows ``[..., n]`` (one-hot, or its all-zero row)."""
    return isinstance(spec, (OneHot, Binary))


class ExactBelief(Transform):
    """Keeps ``"state_belief"`` equal to the exact posterior over a tabular model's states.

    Args:
        pomdp: the model the env samples (a :class:`~torchrl_statebelief.pomdp.TabularPOMDP`
            or anything with its ``transition`` / ``observation`` / ``initial_belief`` tensors).

    Keyword Args:
        state_request: read ``"revealed_state"`` / ``"state_revealed"`` (and ``"phase"`` when
            present) written by ``StateRequest``. ``False`` for an env without state requests.
            Defaults to ``True``.
        reset_update: condition the initial belief on the reset observation,
            ``b0'(s) ∝ O(o0 | s, 0) b0(s)`` (no transition: ``o0`` is an observation of the initial
            state itself). ``None`` (default) follows the
            :class:`~torchrl_statebelief.envs.TabularPOMDPEnv` underneath: ``True`` when its
            ``reset_observation`` is ``"sample"``, ``False`` when it is a constant.
        dtype: the belief's dtype. Defaults to ``torch.float64``.

    Raises:
        KeyError: (when the specs are built) a key it reads is missing from the parent env.
        ValueError: the parent env's sizes do not match the model; at run time, an impossible
            observation or revealed state.

    Examples:
        >>> import torch
        >>> from torchrl.envs import TransformedEnv
        >>> from torchrl_statebelief.envs import TabularPOMDPEnv
        >>> from torchrl_statebelief.pomdp import TabularPOMDP
        >>> T = torch.eye(2)[None]                                   # the state never changes
        >>> O = torch.tensor([[[0.8, 0.2], [0.2, 0.8]]])             # a noisy sensor
        >>> pomdp = TabularPOMDP(T, O, torch.zeros(2, 1), 0.9, [0.5, 0.5])
        >>> env = TabularPOMDPEnv(pomdp, num_envs=1, reset_observation=0, seed=0)
        >>> env = TransformedEnv(env, ExactBelief(pomdp, state_request=False))
        >>> td = env.reset()
        >>> td["state_belief"].tolist()                          # a constant reset observation: b0
        [[0.5, 0.5]]
        >>> td["action"] = torch.tensor([0])
        >>> td = env.step(td)
        >>> o = td["next", "observation"].item()
        >>> expected = [0.8, 0.2] if o == 0 else [0.2, 0.8]
        >>> torch.allclose(td["next", "state_belief"][0], torch.tensor(expected, dtype=torch.float64))
        True
    """

    def __init__(
        self,
        pomdp: TabularPOMDP,
        *,
        state_request: bool = True,
        reset_update: bool | None = None,
        dtype: torch.dtype = torch.float64,
    ) -> None:
        in_keys = [keys.ACTION, keys.OBSERVATION]
        if state_request:
            in_keys += [keys.REVEALED_STATE, keys.STATE_REVEALED, keys.PHASE]
        super().__init__(in_keys=in_keys, out_keys=[keys.STATE_BELIEF])
        if not dtype.is_floating_point:
            raise ValueError(f"ExactBelief dtype must be a floating dtype, got {dtype}.")
        self.pomdp = pomdp
        self.state_request = bool(state_request)
        self.reset_update = reset_update
        self.dtype = dtype
        self.num_states = int(pomdp.num_states)
        self.num_actions = int(pomdp.num_actions)
        self.num_observations = int(pomdp.num_observations)
        self.register_buffer("_transition", torch.as_tensor(pomdp.transition, dtype=torch.float64).clone())
        self.register_buffer("_observation", torch.as_tensor(pomdp.observation, dtype=torch.float64).clone())
        self.register_buffer(
            "_initial_belief", torch.as_tensor(pomdp.initial_belief, dtype=torch.float64).clone()
        )
        self._one_hot_observation = False
        self._one_hot_revealed = False
        self._two_phase = False
        self._configured = False

    # ------------------------------------------------------------------ specs
    def _base_env(self) -> TabularPOMDPEnv | None:
        env = self.parent
        while env is not None:
            if isinstance(env, TabularPOMDPEnv):
                return env
            env = getattr(env, "base_env", None)
        return None

    def _resolved_reset_update(self) -> bool:
        if self.reset_update is not None:
            return bool(self.reset_update)
        env = self._base_env()
        if env is None:
            raise RuntimeError(
                "ExactBelief could not find the TabularPOMDPEnv underneath to read its reset_observation: "
                "pass reset_update=True (the reset observation is informative) or False (it is not)."
            )
        return env.reset_observation == "sample"

    def _configure(self, observation_spec: Composite) -> None:
        """Validates the parent env's observations against the model and reads their layouts."""
        available = list(observation_spec.keys(True, True))
        needed = [keys.OBSERVATION]
        if self.state_request:
            needed += [keys.REVEALED_STATE, keys.STATE_REVEALED]
        for key in needed:
            if key not in available:
                hint = ""
                if key != keys.OBSERVATION:
                    hint = " Put StateRequest below ExactBelief, or pass state_request=False."
                raise KeyError(
                    f"ExactBelief reads {key!r}, which the parent env does not have ({available}).{hint}"
                )
        env = self._base_env()
        if env is not None and (env.num_states, env.num_actions, env.num_observations) != (
            self.num_states,
            self.num_actions,
            self.num_observations,
        ):
            raise ValueError(
                "ExactBelief's model has (S, A, O) = "
                f"{(self.num_states, self.num_actions, self.num_observations)}, "
                f"the env underneath {(env.num_states, env.num_actions, env.num_observations)}."
            )
        self._one_hot_observation = _is_one_hot(observation_spec[keys.OBSERVATION])
        if self.state_request:
            self._one_hot_revealed = _is_one_hot(observation_spec[keys.REVEALED_STATE])
            self._two_phase = keys.PHASE in available
        self._configured = True

    def set_container(self, container) -> None:
        super().set_container(container)
        self._configured = False

    def reset_parent(self) -> None:
        super().reset_parent()
        self._configured = False

    def _ensure_configured(self) -> None:
        if not self._configured:
            self._configure(self.parent.full_observation_spec)

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        self._configure(observation_spec)
        observation_spec[keys.STATE_BELIEF] = Bounded(
            low=0.0,
            high=1.0,
            shape=(*observation_spec.shape, self.num_states),
            dtype=self.dtype,
            device=observation_spec.device,
        )
        return observation_spec

    # --------------------------------------------------------------- helpers
    @staticmethod
    def _column(value: torch.Tensor, batch: torch.Size) -> torch.Tensor:
        """A ``[*B]`` or ``[*B, 1]`` entry as a flat ``[N]`` vector."""
        value = value.reshape(batch.numel(), *value.shape[len(batch) :])
        return value.flatten(1)[:, 0] if value.ndim > 1 else value

    def _index(self, value: torch.Tensor, batch: torch.Size, one_hot: bool) -> torch.Tensor:
        if one_hot:
            return value.reshape(batch.numel(), value.shape[-1]).argmax(-1)
        return self._column(value, batch).long()

    def _bayes(
        self, belief: torch.Tensor, action: torch.Tensor, observation: torch.Tensor, *, predict: bool = True
    ) -> torch.Tensor:
        """Rows of ``belief`` ``[n, S]`` updated by ``(action, observation)`` ``[n]``, one product per action.

        ``predict=False`` skips the transition (the reset observation is one of the state drawn).
        """
        posterior = torch.empty_like(belief)
        for a in action.unique().tolist():
            if not 0 <= a < self.num_actions:
                raise ValueError(f"ExactBelief got action {a}, outside [0, {self.num_actions}).")
            rows = (action == a).nonzero().squeeze(-1)
            predicted = belief[rows] @ self._transition[a] if predict else belief[rows]
            joint = predicted * self._observation[a][:, observation[rows]].T
            probability = joint.sum(-1, keepdim=True)
            impossible = (probability <= 0).squeeze(-1)
            if bool(impossible.any()):
                row = rows[impossible][0].item()
                when = f"after action {a}" if predict else "at reset"
                raise ValueError(
                    f"Impossible observation {observation[row].item()} {when} in env {row}: it has "
                    "probability 0 under the current belief. Does the env sample the same model as "
                    "ExactBelief?"
                )
            posterior[rows] = joint / probability
        return posterior

    def _reveal(self, belief: torch.Tensor, flag: torch.Tensor, revealed: torch.Tensor) -> torch.Tensor:
        rows = flag.nonzero().squeeze(-1)
        if rows.numel() == 0:
            return belief
        states = revealed[rows]
        if bool(((states < 0) | (states >= self.num_states)).any()):
            raise ValueError(f"Revealed states {states.tolist()} are outside [0, {self.num_states}).")
        zero = belief[rows, states] <= 0
        if bool(zero.any()):
            row = rows[zero][0].item()
            raise ValueError(
                f"Revealed state {revealed[row].item()} in env {row} has probability 0 under the belief: "
                "the env and ExactBelief's model disagree."
            )
        belief = belief.clone()
        belief[rows] = 0.0
        belief[rows, states] = 1.0
        return belief

    def _initial(self, count: int) -> torch.Tensor:
        return self._initial_belief.expand(count, -1).clone()

    # ------------------------------------------------------------ env hooks
    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        self._ensure_configured()
        batch = tensordict_reset.batch_size
        count = batch.numel()
        belief = self._initial(count)
        if self._resolved_reset_update():
            rows = torch.arange(count, device=belief.device)
            mask = tensordict.get("_reset", None) if tensordict is not None else None
            if mask is not None:
                rows = rows[mask.reshape(count, *mask.shape[len(batch) :]).flatten(1).any(-1)]
            observation = self._index(
                tensordict_reset.get(keys.OBSERVATION), batch, self._one_hot_observation
            )
            action = torch.zeros(rows.numel(), dtype=torch.int64, device=belief.device)
            belief[rows] = self._bayes(belief[rows], action, observation[rows], predict=False)
        tensordict_reset.set(keys.STATE_BELIEF, belief.to(self.dtype).reshape(*batch, self.num_states))
        return tensordict_reset

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        self._ensure_configured()
        batch = next_tensordict.batch_size
        count = batch.numel()
        previous = tensordict.get(keys.STATE_BELIEF, None)
        if previous is None:
            raise KeyError(
                f"ExactBelief needs the previous {keys.STATE_BELIEF!r} in the tensordict given to env.step "
                "(pass the tensordict returned by reset / step_mdp)."
            )
        belief = previous.reshape(count, self.num_states).to(torch.float64)
        active = tensordict.get("_step", None)  # rows a rollout masks out keep their belief
        if active is None:
            active = torch.ones(count, dtype=torch.bool, device=belief.device)
        else:
            active = self._column(active, batch).bool()
        acted = active.clone()
        if self._two_phase:
            acted &= self._column(tensordict.get(keys.PHASE), batch) == 1
        rows = acted.nonzero().squeeze(-1)
        if rows.numel():
            action = self._column(tensordict.get(keys.ACTION), batch).long()
            observation = self._index(next_tensordict.get(keys.OBSERVATION), batch, self._one_hot_observation)
            belief = belief.clone()
            belief[rows] = self._bayes(belief[rows], action[rows], observation[rows])
        if self.state_request:
            flag = self._column(next_tensordict.get(keys.STATE_REVEALED), batch) & active
            revealed = self._index(next_tensordict.get(keys.REVEALED_STATE), batch, self._one_hot_revealed)
            belief = self._reveal(belief, flag, revealed)
        next_tensordict.set(keys.STATE_BELIEF, belief.to(self.dtype).reshape(*batch, self.num_states))
        return next_tensordict

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        raise NotImplementedError("ExactBelief filters along env steps; use it inside a TransformedEnv.")

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(num_states={self.num_states}, state_request={self.state_request}, "
            f"reset_update={self.reset_update}, dtype={self.dtype})"
        )
