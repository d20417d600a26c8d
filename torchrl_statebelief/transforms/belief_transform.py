"""``BeliefTransform``: carries WBU's sub-belief ``"sub_belief"`` through TorchRL rollouts.

=========================  =====================================================================
env event                  ``"sub_belief"`` (``keys.SUB_BELIEF``)
=========================  =====================================================================
reset (all or some envs)   ``β_0 = Φ^sub(β_I, 0, o_0)``: ``β_I = 0`` (the belief on the latent reset
                           state) updated by the reset observation with the all-zero previous
                           action; envs that are not reset keep their ``β`` (TorchRL merges the
                           reset rows only)
step with action ``a_t``   ``("next", "sub_belief") = Φ^sub(β_t, a_t, o_{t+1})``
a row masked by ``_step``  unchanged
=========================  =====================================================================

The update runs under :func:`torch.no_grad`: what the transform writes carries no graph, so a
policy that reads ``"sub_belief"`` like an observation (any TorchRL actor, A2C, PPO, ...) never
sends a gradient into the updater — WBU's separation of belief learning and control (§5.4.5).
:class:`~torchrl_statebelief.objectives.BeliefLoss` recomputes ``β_{t+1}`` with gradients from the
stored ``β_t``. The transform holds the very updater the loss trains, so collection always uses
the current weights in the same process (processes of a multi-process collector need the
updater's weights synchronised like a policy's).

Examples:
    >>> import torch
    >>> from torchrl.envs import TransformedEnv
    >>> from torchrl_statebelief.envs import TabularPOMDPEnv
    >>> from torchrl_statebelief.modules import BeliefUpdater
    >>> from torchrl_statebelief.pomdp import TabularPOMDP
    >>> pomdp = TabularPOMDP(torch.eye(2)[None].repeat(2, 1, 1), torch.full((2, 2, 3), 1 / 3),
    ...                      torch.zeros(2, 2), 0.9, [0.5, 0.5])
    >>> updater = BeliefUpdater(3, 2, 4, sub_belief_dim=8, hidden=(16,), made_hidden=(16,))
    >>> env = TransformedEnv(TabularPOMDPEnv(pomdp, num_envs=3, seed=0), BeliefTransform(updater))
    >>> rollout = env.rollout(5)
    >>> rollout["sub_belief"].shape, rollout["next", "sub_belief"].requires_grad
    (torch.Size([3, 5, 8]), False)
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torchrl.data import Bounded, Categorical, Composite, OneHot
from torchrl.envs import Transform

from torchrl_statebelief import keys
from torchrl_statebelief.modules.belief import BeliefUpdater

__all__ = ["BeliefTransform"]


class BeliefTransform(Transform):
    """Writes ``"sub_belief"`` at reset and after every step, from the action and the new observation.

    Args:
        updater: the :class:`~torchrl_statebelief.modules.BeliefUpdater` (shared with the loss).

    Keyword Args:
        observation_key: the observation Φ^sub reads. Defaults to ``"observation"``.
        action_key: the action. Defaults to ``"action"``.
        num_actions: the number of actions, to one-hot an index action; defaults to the
            updater's, and must match it.
        sub_belief_key: where ``β`` goes. Defaults to ``"sub_belief"``.

    Raises:
        ValueError: ``num_actions`` disagrees with the updater, or (when the specs are built) the
            parent env's observation or action sizes do not fit the updater.
        KeyError: (when the specs are built) the parent env has no ``observation_key``; at a step,
            the input tensordict has no ``sub_belief_key`` (pass what ``reset`` / ``step_mdp`` returned).

    Examples:
        >>> import torch
        >>> from torchrl.envs import TransformedEnv
        >>> from torchrl.envs.utils import check_env_specs
        >>> from torchrl_statebelief.envs import TabularPOMDPEnv
        >>> from torchrl_statebelief.modules import BeliefUpdater
        >>> from torchrl_statebelief.pomdp import TabularPOMDP
        >>> pomdp = TabularPOMDP(torch.eye(2)[None], torch.eye(2)[None], torch.zeros(2, 1), 0.9, [0.5, 0.5])
        >>> updater = BeliefUpdater(2, 1, 3, sub_belief_dim=4, hidden=(8,), made_hidden=(8,))
        >>> env = TransformedEnv(TabularPOMDPEnv(pomdp, observation_format="one_hot", seed=0),
        ...                      BeliefTransform(updater))
        >>> check_env_specs(env, seed=0)
        >>> td = env.reset()
        >>> torch.allclose(td["sub_belief"], updater.reset(td["observation"]))
        True
    """

    def __init__(
        self,
        updater: BeliefUpdater,
        *,
        observation_key: NestedKey = keys.OBSERVATION,
        action_key: NestedKey = keys.ACTION,
        num_actions: int | None = None,
        sub_belief_key: NestedKey = keys.SUB_BELIEF,
    ) -> None:
        super().__init__(in_keys=[observation_key, action_key], out_keys=[sub_belief_key])
        if num_actions is not None and int(num_actions) != updater.num_actions:
            raise ValueError(
                f"num_actions={num_actions} but the updater reads {updater.num_actions} actions."
            )
        self.updater = updater
        self.observation_key = observation_key
        self.action_key = action_key
        self.sub_belief_key = sub_belief_key
        self.num_actions = updater.num_actions

    # ------------------------------------------------------------------ specs
    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        if self.observation_key not in observation_spec.keys(True, True):
            raise KeyError(
                f"BeliefTransform reads {self.observation_key!r}, which the parent env does not have "
                f"({list(observation_spec.keys(True, True))}); pass observation_key=..."
            )
        obs_spec = observation_spec[self.observation_key]
        batch = observation_spec.shape
        obs_shape = obs_spec.shape[len(batch) :]
        if isinstance(obs_spec, Categorical) and obs_shape == ():
            size = obs_spec.space.n
        else:
            size = obs_shape[-1] if len(obs_shape) else 1
        if len(obs_shape) > 1 or size != self.updater.observation_dim:
            raise ValueError(
                f"BeliefTransform: {self.observation_key!r} has per-env shape {tuple(obs_shape)} "
                f"({type(obs_spec).__name__}), the updater reads {self.updater.observation_dim} features "
                "(or an index among that many)."
            )
        parent = self.parent
        if parent is not None:
            action_spec = parent.full_action_spec.get(self.action_key, None)
            if action_spec is not None:
                n = getattr(getattr(action_spec, "space", None), "n", None)
                if isinstance(action_spec, OneHot):
                    n = action_spec.shape[-1]
                if n is not None and int(n) != self.num_actions:
                    raise ValueError(
                        f"BeliefTransform: the env has {n} actions under {self.action_key!r}, "
                        f"the updater reads {self.num_actions}."
                    )
        ref = next(self.updater.parameters())
        observation_spec[self.sub_belief_key] = Bounded(
            low=-1.0,
            high=1.0,
            shape=(*batch, self.updater.sub_belief_dim),
            dtype=ref.dtype,
            device=observation_spec.device,
        )
        return observation_spec

    # ------------------------------------------------------------ env hooks
    def _to_updater(self, value: torch.Tensor) -> torch.Tensor:
        return value.to(next(self.updater.parameters()).device)

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        batch = tensordict_reset.batch_size
        observation = self._to_updater(tensordict_reset.get(self.observation_key))
        with torch.no_grad():
            beta = self.updater.reset(observation, batch_shape=batch)
        tensordict_reset.set(self.sub_belief_key, beta.to(tensordict_reset.device or beta.device))
        return tensordict_reset

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        previous = tensordict.get(self.sub_belief_key, None)
        if previous is None:
            raise KeyError(
                f"BeliefTransform needs the previous {self.sub_belief_key!r} in the tensordict given to "
                "env.step (pass the tensordict returned by reset / step_mdp)."
            )
        batch = next_tensordict.batch_size
        action = tensordict.get(self.action_key, None)
        if action is None:
            raise KeyError(
                f"BeliefTransform reads the action {self.action_key!r}, which the tensordict does not have."
            )
        observation = next_tensordict.get(self.observation_key)
        with torch.no_grad():
            beta = self.updater(
                self._to_updater(previous), self._to_updater(action), self._to_updater(observation)
            ).to(previous.device)
            active = tensordict.get("_step", None)
            if active is not None:
                active = active.reshape(*batch, -1).any(-1)
                beta = torch.where(active[..., None], beta, previous)
        next_tensordict.set(self.sub_belief_key, beta)
        return next_tensordict

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        raise NotImplementedError(
            "BeliefTransform updates the sub-belief along env steps; use it inside a TransformedEnv. "
            "To recompute sub-beliefs offline, call the BeliefUpdater directly."
        )

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(observation_key={self.observation_key!r}, "
            f"action_key={self.action_key!r}, "
            f"sub_belief_key={self.sub_belief_key!r}, sub_belief_dim={self.updater.sub_belief_dim})"
        )
