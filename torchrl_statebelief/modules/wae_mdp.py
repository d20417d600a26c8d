"""The WAE-MDP world model of WBU (thesis §5.3), over the observation-augmented MDP (state × observation).

A latent state is a vector of ``latent_bits`` numbers in ``[0, 1]``: ``latent_bits - 1``
learned bits and, last, the fixed *reset bit* of the authors' code (1 only for the latent
reset state ``z_I``, the state every episode starts from; 0 for every encoded state). The
components ([Thesis Definition 5.1]; sizes and the reset bit from [WBU code]):

=======================================  ==================================================================
component                                what it is
=======================================  ==================================================================
``encoder`` φ(s, o)                      MLP per input, fused MLP → logits ``x``; relaxed bits
                                         ``sigmoid(2x / λ_enc)`` in training (or, ``encoder_relaxation``,
                                         noisy or straight-through ones), hard bits ``x > 0`` in eval
``transition`` P̄(z' | z, a)              :class:`AutoregressiveRelaxedBernoulli` over the learned bits,
                                         conditioned on ``[z, one-hot a]``; ``P̄(· | z_I, 0)`` is the
                                         initial latent distribution
``prior`` ξ̄                              the same kind of distribution with no context: the latent
                                         stationary distribution of the steady-state regularizer
``reward_model`` R̄(z, a, z')             MLP → scalar
``state_decoder`` Ψ^S(z)                 deterministic MLP → state features
``observation_decoder`` Ō_μ(z)           deterministic MLP → observation features (the Gaussian's mean)
``observation_variance`` Ō_σ(z)          MLP → variance ``min_variance + softplus(·)`` (Remark 5.2)
``latent_policy`` π̄(a | z)               MLP → action logits; a relaxed one-hot (Gumbel-softmax) sample. It
                                         distils the behaviour policy into the latent space, so that the
                                         steady-state regularizer can compare whole latent transitions
                                         ``(z, a, z')`` (Delgrange et al. 2023; the authors' ``distillation``)
=======================================  ==================================================================

Inputs are float feature vectors. An integer index per env (a tabular state or observation,
as :class:`~torchrl_statebelief.envs.TabularPOMDPEnv` emits by default) is one-hot encoded on
the way in; actions may be indices or one-hot vectors.

Examples:
    >>> import torch
    >>> wae = WAEMDP(state_dim=3, observation_dim=4, num_actions=2, latent_bits=5, hidden=(16,),
    ...              encoder_hidden=(16,), made_hidden=(16,))
    >>> z = wae.encode(torch.randn(8, 3), torch.randn(8, 4))
    >>> z.shape, bool((z[:, -1] == 0).all())                      # the reset bit of real states is 0
    (torch.Size([8, 5]), True)
    >>> wae.transition_distribution(z, torch.zeros(8, dtype=torch.long)).rsample().shape
    torch.Size([8, 4])
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import Tensor, nn
from torch.distributions import Independent, Normal, RelaxedOneHotCategorical

from torchrl_statebelief.modules.common import EMPTY_SHAPE, as_features, as_one_hot, mlp
from torchrl_statebelief.modules.relaxed_bernoulli import (
    AutoregressiveRelaxedBernoulli,
    AutoregressiveRelaxedBernoulliDistribution,
    logistic_noise,
)

__all__ = [
    "LipschitzCritic",
    "StateObservationEncoder",
    "WAEMDP",
    "call_with_detached_parameters",
]


def call_with_detached_parameters(module: nn.Module, *args: Tensor) -> Tensor:
    """Calls ``module(*args)`` with its parameters detached: gradients reach the inputs only.

    This is how the belief loss uses the WAE-MDP (and how a minimiser uses a critic): the
    frozen network still passes gradients to what flows into it.

    Examples:
        >>> lin = torch.nn.Linear(2, 1)
        >>> x = torch.ones(1, 2, requires_grad=True)
        >>> call_with_detached_parameters(lin, x).sum().backward()
        >>> lin.weight.grad is None, x.grad is not None
        (True, True)
    """
    params = {name: p.detach() for name, p in module.named_parameters()}
    return torch.func.functional_call(module, params, args)


class StateObservationEncoder(nn.Module):
    """φ(s, o) → logits: one MLP per input, then a fused MLP ([WBU code]: [128, 128] each).

    Args:
        state_dim: state feature size.
        observation_dim: observation feature size.
        out_features: number of logits (the learned latent bits).

    Keyword Args:
        hidden: widths of the per-input MLPs. Defaults to ``(128, 128)``.
        fused_hidden: widths of the fused MLP. Defaults to ``(128, 128)``.
        activation: activation class. Defaults to :class:`torch.nn.ELU`.

    Examples:
        >>> enc = StateObservationEncoder(3, 2, 5, hidden=(8,), fused_hidden=(8,))
        >>> enc(torch.zeros(4, 3), torch.zeros(4, 2)).shape
        torch.Size([4, 5])
    """

    def __init__(
        self,
        state_dim: int,
        observation_dim: int,
        out_features: int,
        *,
        hidden: Sequence[int] = (128, 128),
        fused_hidden: Sequence[int] = (128, 128),
        activation: type[nn.Module] = nn.ELU,
    ) -> None:
        super().__init__()
        hidden = tuple(hidden)
        width = hidden[-1] if hidden else None
        self.state_net = mlp(state_dim, hidden, None, activation=activation)
        self.observation_net = mlp(observation_dim, hidden, None, activation=activation)
        fused_in = 2 * width if width else state_dim + observation_dim
        self.fused = mlp(fused_in, fused_hidden, out_features, activation=activation)

    def forward(self, state: Tensor, observation: Tensor) -> Tensor:
        return self.fused(torch.cat([self.state_net(state), self.observation_net(observation)], -1))


class LipschitzCritic(nn.Module):
    """A critic ``F(x | context) → ℝ`` for the dual form of a Wasserstein distance.

    Lipschitz continuity in ``x`` is not built in: the losses enforce it with the gradient
    penalty of Gulrajani et al. (see :func:`~torchrl_statebelief.objectives.gradient_penalty`).
    A context (e.g. ``[z, one-hot a]``) makes the estimate local: one distance per context.

    Args:
        input_dim: size of ``x``.

    Keyword Args:
        context_dim: size of the context (0 for none). Defaults to 0.
        hidden: hidden widths. Defaults to ``(128, 128)``.
        activation: activation class. Defaults to :class:`torch.nn.ELU`.

    Examples:
        >>> critic = LipschitzCritic(3, context_dim=2, hidden=(8,))
        >>> critic(torch.zeros(5, 3), torch.zeros(5, 2)).shape
        torch.Size([5])
    """

    def __init__(
        self,
        input_dim: int,
        *,
        context_dim: int = 0,
        hidden: Sequence[int] = (128, 128),
        activation: type[nn.Module] = nn.ELU,
    ) -> None:
        super().__init__()
        self.input_dim = int(input_dim)
        self.context_dim = int(context_dim)
        self.net = mlp(self.input_dim + self.context_dim, hidden, 1, activation=activation)

    def forward(self, x: Tensor, context: Tensor | None = None) -> Tensor:
        if x.shape[-1] != self.input_dim:
            raise ValueError(f"LipschitzCritic expects x [..., {self.input_dim}], got {tuple(x.shape)}.")
        if self.context_dim:
            if context is None or context.shape[-1] != self.context_dim:
                raise ValueError(f"LipschitzCritic expects a context [..., {self.context_dim}].")
            x = torch.cat([x, context.expand(*x.shape[:-1], self.context_dim)], -1)
        return self.net(x).squeeze(-1)


class WAEMDP(nn.Module):
    """The WAE-MDP components of WBU: encoder, latent transition, prior, reward, decoders, observation model.

    Args:
        state_dim: state feature size (the number of states for a tabular index).
        observation_dim: observation feature size (the number of observations for an index).
        num_actions: number of discrete actions.
        latent_bits: latent size *including* the reset bit ([WBU code]: 20 for RepeatPrevious).

    Keyword Args:
        encoder_hidden: per-input encoder MLP widths. Defaults to ``(128, 128)``.
        fused_hidden: fused encoder MLP widths. Defaults to ``(128, 128)``.
        hidden: widths of the reward, decoder and variance MLPs. Defaults to ``(128, 128)``.
        made_hidden: widths of the transition's and prior's MADEs. Defaults to ``(128, 128)``.
        encoder_temperature: ``λ_enc``. Defaults to 0.67 (RepeatPrevious).
        transition_temperature: ``λ_P`` of P̄. Defaults to 0.5 (RepeatPrevious).
        prior_temperature: temperature of the prior ξ̄. Defaults to ``transition_temperature``.
        transition_logit_clip: soft bound ``c`` on P̄'s logits, ``l ↦ c · tanh(l / c)`` (as the authors' belief
            MADE, :class:`AutoregressiveRelaxedBernoulli`'s ``logit_clip``). It bounds the logits, not the
            pre-activations, so it does not free a bit that the Wasserstein term can no longer move
            (docs/wbu.md, "What we tried and what it showed"; see ``WAEMDPLoss``'s
            ``transition_likelihood_coef``). ``None`` (default, the authors' P̄): raw logits.
        latent_policy_temperature: temperature of π̄'s relaxed one-hot samples. Defaults to the
            authors' ``1 / (1.5 (num_actions - 1))`` (1 with a single action).
        min_observation_variance: the variance floor of Ō. Defaults to ``1e-3``.
        encoder_relaxation: the training-mode bits of φ. ``"sigmoid"`` (the authors'): the
            deterministic ``sigmoid(2x / λ_enc)``; ``"logistic"``: a relaxed Bernoulli sample
            ``sigmoid((x + L) / λ_enc)``, ``L ~ Logistic(0, 1)``; ``"straight_through"``: the hard bits
            ``x > 0`` with the gradient of ``sigmoid(2x / λ_enc)``. With ``"sigmoid"`` the decoders can
            read information from small variations of nearly saturated bits, which the hard codes the
            belief works with lose (docs/wbu.md, "What we tried"); the other two leave only decisive bits
            informative. Defaults to ``"sigmoid"``.
        activation: activation class. Defaults to :class:`torch.nn.ELU`.

    Examples:
        >>> import torch
        >>> wae = WAEMDP(4, 4, 4, 6, hidden=(16,), encoder_hidden=(16,), made_hidden=(16,))
        >>> z_reset = wae.reset_latent(torch.Size([2]))
        >>> z_reset[0].tolist()
        [0.0, 0.0, 0.0, 0.0, 0.0, 1.0]
        >>> initial = wae.initial_distribution(torch.Size([2]))   # P̄(· | z_I, a = 0)
        >>> initial.batch_shape, initial.event_shape
        (torch.Size([2]), torch.Size([5]))
        >>> _ = wae.eval()
        >>> set(wae.encode(torch.randn(3, 4), torch.randn(3, 4)).unique().tolist()) <= {0.0, 1.0}
        True
    """

    ENCODER_RELAXATIONS = ("sigmoid", "logistic", "straight_through")

    def __init__(
        self,
        state_dim: int,
        observation_dim: int,
        num_actions: int,
        latent_bits: int,
        *,
        encoder_hidden: Sequence[int] = (128, 128),
        fused_hidden: Sequence[int] = (128, 128),
        hidden: Sequence[int] = (128, 128),
        made_hidden: Sequence[int] = (128, 128),
        encoder_temperature: float = 0.67,
        transition_temperature: float = 0.5,
        prior_temperature: float | None = None,
        transition_logit_clip: float | None = None,
        latent_policy_temperature: float | None = None,
        min_observation_variance: float = 1e-3,
        encoder_relaxation: str = "sigmoid",
        activation: type[nn.Module] = nn.ELU,
    ) -> None:
        super().__init__()
        for name, value, low in [
            ("state_dim", state_dim, 1),
            ("observation_dim", observation_dim, 1),
            ("num_actions", num_actions, 1),
            ("latent_bits", latent_bits, 2),
        ]:
            if isinstance(value, bool) or not isinstance(value, int) or value < low:
                raise ValueError(f"{name} must be an int >= {low}, got {value!r}.")
        if not encoder_temperature > 0:
            raise ValueError(f"encoder_temperature must be > 0, got {encoder_temperature!r}.")
        if not min_observation_variance > 0:
            raise ValueError(f"min_observation_variance must be > 0, got {min_observation_variance!r}.")
        self.state_dim = state_dim
        self.observation_dim = observation_dim
        self.num_actions = num_actions
        self.latent_dim = latent_bits
        self.event_dim = latent_bits - 1
        self.encoder_temperature = float(encoder_temperature)
        if encoder_relaxation not in self.ENCODER_RELAXATIONS:
            raise ValueError(
                f"encoder_relaxation must be one of {self.ENCODER_RELAXATIONS}, got {encoder_relaxation!r}."
            )
        self.encoder_relaxation = encoder_relaxation
        self.min_observation_variance = float(min_observation_variance)
        prior_temperature = transition_temperature if prior_temperature is None else prior_temperature
        if latent_policy_temperature is None:
            latent_policy_temperature = 1.0 / (1.5 * (num_actions - 1)) if num_actions > 1 else 1.0
        if not latent_policy_temperature > 0:
            raise ValueError(f"latent_policy_temperature must be > 0, got {latent_policy_temperature!r}.")
        self.latent_policy_temperature = float(latent_policy_temperature)

        self.encoder = StateObservationEncoder(
            state_dim,
            observation_dim,
            self.event_dim,
            hidden=encoder_hidden,
            fused_hidden=fused_hidden,
            activation=activation,
        )
        self.transition = AutoregressiveRelaxedBernoulli(
            self.event_dim,
            self.latent_dim + num_actions,
            hidden=made_hidden,
            temperature=transition_temperature,
            activation=activation,
            logit_clip=transition_logit_clip,
        )
        self.prior = AutoregressiveRelaxedBernoulli(
            self.event_dim, 0, hidden=made_hidden, temperature=prior_temperature, activation=activation
        )
        self.reward_model = mlp(2 * self.latent_dim + num_actions, hidden, 1, activation=activation)
        self.state_decoder = mlp(self.latent_dim, hidden, state_dim, activation=activation)
        self.observation_decoder = mlp(self.latent_dim, hidden, observation_dim, activation=activation)
        self.observation_variance = mlp(self.latent_dim, hidden, observation_dim, activation=activation)
        self.latent_policy = mlp(self.latent_dim, hidden, num_actions, activation=activation)

    # -------------------------------------------------------------- helpers
    def _latent(self, latent: Tensor, name: str = "latent") -> Tensor:
        if latent.ndim < 1 or latent.shape[-1] != self.latent_dim:
            raise ValueError(
                f"{name} must have shape [*B, {self.latent_dim}] (latent bits incl. the reset bit), "
                f"got {tuple(latent.shape)}."
            )
        return latent

    def one_hot(self, action: Tensor, batch_shape: torch.Size) -> Tensor:
        """``action`` (index or one-hot) as a float one-hot ``[*batch_shape, num_actions]``."""
        return as_one_hot(action, self.num_actions, batch_shape)

    def with_reset_bit(self, bits: Tensor, reset: float | Tensor = 0.0) -> Tensor:
        """Appends the reset bit to learned bits ``[*B, latent_bits - 1]``.

        Examples:
            >>> wae = WAEMDP(1, 1, 1, 3, hidden=(4,), encoder_hidden=(4,), made_hidden=(4,))
            >>> wae.with_reset_bit(torch.ones(2)).tolist()
            [1.0, 1.0, 0.0]
        """
        if bits.shape[-1] != self.event_dim:
            raise ValueError(f"bits must have shape [*B, {self.event_dim}], got {tuple(bits.shape)}.")
        flag = torch.as_tensor(reset, dtype=bits.dtype, device=bits.device).expand(*bits.shape[:-1], 1)
        return torch.cat([bits, flag], -1)

    def reset_latent(
        self,
        batch_shape: torch.Size = EMPTY_SHAPE,
        *,
        device: torch.device | None = None,
        dtype: torch.dtype | None = None,
    ) -> Tensor:
        """The latent reset state ``z_I`` (learned bits 0, reset bit 1), ``[*batch_shape, latent_bits]``."""
        ref = self.transition.event_layer.weight
        z = torch.zeros(*batch_shape, self.latent_dim, device=device or ref.device, dtype=dtype or ref.dtype)
        z[..., -1] = 1.0
        return z

    # ------------------------------------------------------------- encoder
    def encode_logits(
        self, state: Tensor, observation: Tensor, *, batch_shape: torch.Size | None = None
    ) -> Tensor:
        """The encoder's logits ``x`` ``[*B, latent_bits - 1]``.

        ``batch_shape`` defaults to the observation's shape less its last dimension when it is
        float, its whole shape when it is an integer index.
        """
        batch = batch_shape
        if batch is None:
            batch = observation.shape[:-1] if observation.is_floating_point() else observation.shape
        state = as_features(state, self.state_dim, batch, name="state")
        observation = as_features(observation, self.observation_dim, batch, name="observation")
        return self.encoder(state, observation)

    def encode(
        self,
        state: Tensor,
        observation: Tensor,
        *,
        hard: bool | None = None,
        batch_shape: torch.Size | None = None,
    ) -> Tensor:
        """φ(s, o): relaxed bits ``sigmoid(2x / λ_enc)`` (or hard ``x > 0``) with reset bit 0.

        ``encoder_relaxation`` (constructor) chooses the relaxed bits: ``"logistic"`` draws fresh
        logistic noise at every call, ``"straight_through"`` returns hard bits carrying the
        sigmoid's gradient.

        Args:
            state: ``[*B, state_dim]`` features or ``[*B]`` indices.
            observation: ``[*B, observation_dim]`` features or ``[*B]`` indices.

        Keyword Args:
            hard: hard bits; ``None`` (default) means hard in eval mode, relaxed in training.
            batch_shape: see :meth:`encode_logits`.
        """
        logits = self.encode_logits(state, observation, batch_shape=batch_shape)
        if hard is None:
            hard = not self.training
        if hard:
            bits = (logits > 0).to(logits.dtype)
        elif self.encoder_relaxation == "logistic":
            bits = torch.sigmoid((logits + logistic_noise(logits.shape, logits)) / self.encoder_temperature)
        else:
            bits = torch.sigmoid(2.0 * logits / self.encoder_temperature)
            if self.encoder_relaxation == "straight_through":
                bits = bits + ((logits > 0).to(logits.dtype) - bits).detach()
        return self.with_reset_bit(bits, 0.0)

    # ------------------------------------------------------------ dynamics
    def transition_distribution(
        self, latent: Tensor, action: Tensor, *, detach_parameters: bool = False
    ) -> AutoregressiveRelaxedBernoulliDistribution:
        """P̄(· | z, a) over the learned bits of the next latent state.

        Args:
            latent: ``[*B, latent_bits]``.
            action: ``[*B]`` indices or ``[*B, num_actions]`` one-hot.

        Keyword Args:
            detach_parameters: a frozen P̄ (gradients reach ``latent`` only). Defaults to ``False``.
        """
        latent = self._latent(latent)
        action = self.one_hot(action, latent.shape[:-1])
        return self.transition(
            torch.cat([latent, action.to(latent.dtype)], -1), detach_parameters=detach_parameters
        )

    def initial_distribution(
        self, batch_shape: torch.Size = EMPTY_SHAPE, *, detach_parameters: bool = False
    ) -> AutoregressiveRelaxedBernoulliDistribution:
        """The initial latent distribution ``P̄(· | z_I, a = 0)`` (0 = the all-zero action vector)."""
        z = self.reset_latent(batch_shape)
        action = z.new_zeros(*batch_shape, self.num_actions)
        return self.transition(torch.cat([z, action], -1), detach_parameters=detach_parameters)

    def prior_distribution(
        self, batch_shape: torch.Size = EMPTY_SHAPE, *, detach_parameters: bool = False
    ) -> AutoregressiveRelaxedBernoulliDistribution:
        """The latent stationary distribution ξ̄ of the steady-state regularizer."""
        ref = self.prior.event_layer.weight
        return self.prior(ref.new_zeros(*batch_shape, 0), detach_parameters=detach_parameters)

    def reward(
        self, latent: Tensor, action: Tensor, next_latent: Tensor, *, detach_parameters: bool = False
    ) -> Tensor:
        """R̄(z, a, z') ``[*B]``."""
        latent, next_latent = self._latent(latent), self._latent(next_latent, "next_latent")
        action = self.one_hot(action, latent.shape[:-1]).to(latent.dtype)
        x = torch.cat([latent, action, next_latent], -1)
        out = (
            call_with_detached_parameters(self.reward_model, x) if detach_parameters else self.reward_model(x)
        )
        return out.squeeze(-1)

    def decode_state(self, latent: Tensor) -> Tensor:
        """Ψ^S(z): the deterministic state decoder."""
        return self.state_decoder(self._latent(latent))

    def observation_mean(self, latent: Tensor, *, detach_parameters: bool = False) -> Tensor:
        """Ō_μ(z): the deterministic observation decoder (the Gaussian's mean)."""
        latent = self._latent(latent)
        if detach_parameters:
            return call_with_detached_parameters(self.observation_decoder, latent)
        return self.observation_decoder(latent)

    def observation_var(self, latent: Tensor, *, detach_parameters: bool = False) -> Tensor:
        """Ō_σ²(z) = ``min_observation_variance + softplus(net(z))``."""
        latent = self._latent(latent)
        raw = (
            call_with_detached_parameters(self.observation_variance, latent)
            if detach_parameters
            else self.observation_variance(latent)
        )
        return self.min_observation_variance + F.softplus(raw)

    def observation_distribution(self, latent: Tensor, *, detach_parameters: bool = False) -> Independent:
        """Ō(· | z) = N(Ō_μ(z), diag Ō_σ²(z)) (Eq. 5.14, with a learned, floored variance)."""
        mean = self.observation_mean(latent, detach_parameters=detach_parameters)
        var = self.observation_var(latent, detach_parameters=detach_parameters)
        return Independent(Normal(mean, var.sqrt(), validate_args=False), 1)

    def latent_policy_distribution(self, latent: Tensor) -> RelaxedOneHotCategorical:
        """π̄(· | z): a relaxed one-hot categorical over the actions (reparameterised samples).

        Examples:
            >>> wae = WAEMDP(2, 2, 3, 4, hidden=(8,), encoder_hidden=(8,), made_hidden=(8,))
            >>> a = wae.latent_policy_distribution(wae.reset_latent(torch.Size([5]))).rsample()
            >>> a.shape, bool(torch.allclose(a.sum(-1), torch.ones(5)))
            (torch.Size([5, 3]), True)
        """
        logits = self.latent_policy(self._latent(latent))
        return RelaxedOneHotCategorical(
            torch.tensor(self.latent_policy_temperature, dtype=logits.dtype, device=logits.device),
            logits=logits,
        )
