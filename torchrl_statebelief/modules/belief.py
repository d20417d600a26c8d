"""WBU's belief updater: the sub-belief ``β`` and the belief distribution ``b̄ = M(β)`` (thesis §5.4.1).

The sub-belief is updated by a feed-forward network, never through time (§5.4.2):

    β_{t+1} = Φ^sub(sg(β_t), a_t, o_{t+1}) = tanh(MLP([o_{t+1}, one-hot a_t, sg(β_t)]))   (Eq. 5.10)

with the authors' sizes ([WBU code]: MLP [128] → 128 → tanh). The stop-gradient is inside
:meth:`BeliefUpdater.forward`: no gradient ever flows back into ``β_t``. The belief is
``b̄_t = M(β_t)`` (Eq. 5.9), an :class:`~torchrl_statebelief.modules.AutoregressiveRelaxedBernoulli`
over the latent bits conditioned on ``β_t``.

**Reset.** ``β_I = 0`` stands for the belief ``δ_{z_I}`` on the latent reset state. At reset the
first observation is folded in at once, with the all-zero previous action:
``β_0 = Φ^sub(β_I, 0, o_0)`` — the approximation of ``T̄(δ_{z_I}, 0, o_0)``, the posterior under the
initial latent distribution ``P̄(· | z_I, 0)``. :meth:`BeliefUpdater.reset` computes it;
:class:`~torchrl_statebelief.transforms.belief_transform.BeliefTransform` writes it at every reset.

Examples:
    >>> import torch
    >>> updater = BeliefUpdater(observation_dim=4, num_actions=2, event_dim=3, hidden=(16,),
    ...                         sub_belief_dim=8, made_hidden=(16,))
    >>> beta = updater.reset(torch.randn(5, 4))                     # β_0 from the reset observation
    >>> beta = updater(beta, torch.tensor([0, 1, 1, 0, 1]), torch.randn(5, 4))
    >>> beta.shape, updater.belief(beta).rsample().shape
    (torch.Size([5, 8]), torch.Size([5, 3]))
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor, nn

from torchrl_statebelief.modules.common import EMPTY_SHAPE, as_features, as_one_hot, mlp
from torchrl_statebelief.modules.relaxed_bernoulli import (
    AutoregressiveRelaxedBernoulli,
    AutoregressiveRelaxedBernoulliDistribution,
)

__all__ = ["BeliefUpdater"]


class BeliefUpdater(nn.Module):
    """Φ = M ∘ Φ^sub: the sub-belief update network and the belief distribution.

    Args:
        observation_dim: observation feature size (the number of observations for an index).
        num_actions: number of discrete actions.
        event_dim: number of learned latent bits (``wae_mdp.event_dim``, the reset bit excluded).

    Keyword Args:
        sub_belief_dim: size of ``β``. Defaults to 128.
        hidden: hidden widths of Φ^sub. Defaults to ``(128,)``.
        made_hidden: hidden widths of the belief MADE. Defaults to ``(128, 128)``.
        temperature: ``λ_belief`` of ``b̄``. Defaults to 0.67 (RepeatPrevious).
        activation: activation class. Defaults to :class:`torch.nn.ELU`.
        logit_clip: soft bound on ``b̄``'s logits (``c · tanh(l / c)``, see
            :class:`AutoregressiveRelaxedBernoulli`). Defaults to 7, the authors' belief MADE; without it
            a belief trained beside a still-moving WAE-MDP can saturate and stop learning (measured on
            RepeatPrevious: docs/wbu.md). ``None`` turns it off.

    Examples:
        >>> import torch
        >>> updater = BeliefUpdater(3, 2, 4, sub_belief_dim=6, hidden=(8,), made_hidden=(8,))
        >>> beta = torch.zeros(2, 6, requires_grad=True)
        >>> nxt = updater(beta, torch.tensor([1, 0]), torch.randn(2, 3))
        >>> nxt.sum().backward()
        >>> beta.grad is None                                      # sg(β_t): nothing flows back
        True
    """

    def __init__(
        self,
        observation_dim: int,
        num_actions: int,
        event_dim: int,
        *,
        sub_belief_dim: int = 128,
        hidden: Sequence[int] = (128,),
        made_hidden: Sequence[int] = (128, 128),
        temperature: float = 0.67,
        activation: type[nn.Module] = nn.ELU,
        logit_clip: float | None = 7.0,
    ) -> None:
        super().__init__()
        for name, value in [
            ("observation_dim", observation_dim),
            ("num_actions", num_actions),
            ("event_dim", event_dim),
            ("sub_belief_dim", sub_belief_dim),
        ]:
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"{name} must be a positive int, got {value!r}.")
        self.observation_dim = observation_dim
        self.num_actions = num_actions
        self.event_dim = event_dim
        self.sub_belief_dim = sub_belief_dim
        self.update_net = mlp(
            observation_dim + num_actions + sub_belief_dim, hidden, sub_belief_dim, activation=activation
        )
        self.belief_head = AutoregressiveRelaxedBernoulli(
            event_dim,
            sub_belief_dim,
            hidden=made_hidden,
            temperature=temperature,
            activation=activation,
            logit_clip=logit_clip,
        )

    @property
    def temperature(self) -> float:
        """``λ_belief``."""
        return self.belief_head.temperature

    def initial_sub_belief(
        self,
        batch_shape: torch.Size = EMPTY_SHAPE,
        *,
        device: torch.device | None = None,
        dtype: torch.dtype | None = None,
    ) -> Tensor:
        """``β_I = 0`` ``[*batch_shape, sub_belief_dim]`` (the belief ``δ_{z_I}``)."""
        ref = self.belief_head.event_layer.weight
        return torch.zeros(
            *batch_shape, self.sub_belief_dim, device=device or ref.device, dtype=dtype or ref.dtype
        )

    def forward(self, sub_belief: Tensor, action: Tensor, next_observation: Tensor) -> Tensor:
        """``β_{t+1} = tanh(MLP([o_{t+1}, one-hot a_t, sg(β_t)]))``.

        Args:
            sub_belief: ``β_t`` ``[*B, sub_belief_dim]`` (detached here).
            action: ``a_t``: ``[*B]`` indices or ``[*B, num_actions]`` one-hot (all zeros at reset).
            next_observation: ``o_{t+1}``: ``[*B, observation_dim]`` features or ``[*B]`` indices.

        Raises:
            ValueError: a shape that does not fit.
        """
        if sub_belief.ndim < 1 or sub_belief.shape[-1] != self.sub_belief_dim:
            raise ValueError(
                f"sub_belief must have shape [*B, {self.sub_belief_dim}], got {tuple(sub_belief.shape)}."
            )
        batch = sub_belief.shape[:-1]
        action = as_one_hot(action, self.num_actions, batch)
        observation = as_features(next_observation, self.observation_dim, batch, name="next_observation")
        dtype = sub_belief.dtype
        x = torch.cat([observation.to(dtype), action.to(dtype), sub_belief.detach()], -1)
        return torch.tanh(self.update_net(x))

    def reset(self, observation: Tensor, *, batch_shape: torch.Size | None = None) -> Tensor:
        """``β_0 = Φ^sub(β_I, 0, o_0)``: the sub-belief after the reset observation.

        Args:
            observation: ``o_0``, ``[*B, observation_dim]`` features or ``[*B]`` indices.

        Keyword Args:
            batch_shape: the batch shape; inferred from ``observation`` by default.
        """
        if batch_shape is None:
            batch_shape = observation.shape[:-1] if observation.is_floating_point() else observation.shape
        beta = self.initial_sub_belief(batch_shape, device=observation.device)
        action = beta.new_zeros(*batch_shape, self.num_actions)
        return self(beta, action, observation)

    def belief(
        self, sub_belief: Tensor, *, detach_parameters: bool = False
    ) -> AutoregressiveRelaxedBernoulliDistribution:
        """``b̄ = M(β)``: the belief over the learned latent bits (Eq. 5.9)."""
        return self.belief_head(sub_belief, detach_parameters=detach_parameters)
