"""``WAEMDPLoss``: the WAE-MDP objective of WBU (thesis §5.3.2, Algorithm 7), a min-max TorchRL loss.

For a batch of transitions ``(s, o, a, r, s', o')`` of the observation-augmented MDP, with
``z = φ(s, o)`` and ``z' = φ(s', o')`` (relaxed encodings, reset bit 0), the *minimiser* (the
WAE-MDP's parameters) gets

=========================  =================================================================================
key                        term (batch mean)
=========================  =================================================================================
``loss_reconstruction``    ``‖s - Ψ^S(z)‖₂ + ‖o - Ō_μ(z)‖₂ + ‖s' - Ψ^S(z')‖₂ + ‖o' - Ō_μ(z')‖₂`` (norms,
                           not squares: the WAE cost)
``loss_reward``            ``|r - R̄(z, a, z')|`` (``L_R`` of §5.3.2)
``loss_steady_state``      ``α_ss · [F_ξ(z, a, ẑ') - F_ξ(z̄, ā, z̄')]`` with ``ẑ' ~ P̄(· | z, a)`` and the latent
                           model's own transition ``z̄ ~ ξ̄`` (the latent prior), ``ā ~ π̄(· | z̄)`` (the
                           latent policy), ``z̄' ~ P̄(· | z̄, ā)``: the dual estimate of the steady-state
                           Wasserstein over latent transitions (Delgrange et al. 2023; the authors'
                           ``distillation``). ``steady_state_over_transitions=False``: ``F_ξ(z) - F_ξ(z̄)``
                           over states only
``loss_transition``        ``α_P · [F_P(z' | c) - F_P(ẑ' | c)]``, ``ẑ' ~ P̄(· | z, a)``: the local Wasserstein
                           ``L_P``, the critic conditioned on ``c = (s, o, a, z)`` (the authors') or on
                           ``c = (z, a)`` (``transition_critic_context="latent"``); with ``is_init`` rows,
                           also the reset transition ``z_I --0--> φ(s_0, o_0)`` (learns ``P̄(· | z_I, 0)``; its
                           state and observation context is zeros, the reset bit tells it apart)
``loss_observation``       ``w_O · [F_Ω(o') - F_Ω(õ')]``, ``õ' ~ N(sg Ō_μ(z'), Ō_σ²(sg z'))``: trains the
                           variance network Ō_σ only (Algorithm 7, ``L_O``)
``loss_transition_nll``    only with ``transition_likelihood_coef`` ``β > 0`` (ours, not the thesis'):
                           ``β · -log P̄(⌊z'⌉ | z, a)``, the log-probability of the rounded next encoding (the
                           hard code for the sigmoid and straight-through encoders, a Bernoulli draw of it for
                           the logistic one; same pairs as ``L_P``, reset transitions included). The same
                           optimum as ``L_P`` (P̄ equal to the encoded dynamics), another gradient: the
                           Wasserstein term passes back ``∂y/∂l ≈ σ'(l)`` through P̄'s relaxed samples,
                           nothing once a logit is confidently wrong, the likelihood ``σ(l) - b``, most then
=========================  =================================================================================

and the *maximiser* (the three critics) gets ``loss_critic = -(W_ss + W_P + W_O) + λ_GP (GP_ξ + GP_P)
+ λ_GP^Ω GP_Ω``, with the gradient penalty ``E (‖∇_x F(x̂)‖ - 1)²`` at random interpolates
(Gulrajani et al. 2017; :func:`gradient_penalty`): of whole latent transitions for ``F_ξ``, of the
next latent state (the context fixed) for ``F_P``.

**Gradients are split by construction.** The minimiser's terms evaluate the critics with
detached parameters; the critic's terms see detached inputs. So one ``backward`` of the sum of
all ``loss_*`` entries gives each parameter group exactly its own gradient, and two optimizers
(:meth:`WAEMDPLoss.minimizer_parameters`, :meth:`WAEMDPLoss.maximizer_parameters`) can step
them; :meth:`WAEMDPLoss.minimizer_step` tells whether the minimiser steps this iteration
(critics every iteration, the model every ``n_critic``-th).

Examples:
    >>> import torch
    >>> from tensordict import TensorDict
    >>> from torchrl_statebelief.modules import WAEMDP
    >>> wae = WAEMDP(3, 4, 2, 5, hidden=(16,), encoder_hidden=(16,), made_hidden=(16,))
    >>> loss = WAEMDPLoss(wae, critic_hidden=(16,), n_critic=2)
    >>> n = 8
    >>> td = TensorDict({"state": torch.randn(n, 3), "observation": torch.randn(n, 4),
    ...                  "action": torch.randint(2, (n,)), "is_init": torch.zeros(n, 1, dtype=torch.bool),
    ...                  "next": {"state": torch.randn(n, 3), "observation": torch.randn(n, 4),
    ...                           "reward": torch.randn(n, 1)}}, [n])
    >>> out = loss(td)
    >>> sorted(k for k in out.keys() if k.startswith("loss_"))  # doctest: +NORMALIZE_WHITESPACE
    ['loss_critic', 'loss_observation', 'loss_reconstruction', 'loss_reward', 'loss_steady_state',
     'loss_transition']
    >>> sum(out[k] for k in out.keys() if k.startswith("loss_")).backward()
    >>> [loss.minimizer_step(i) for i in range(4)]
    [False, True, False, True]
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.utils import NestedKey
from torch import Tensor, nn
from torchrl.objectives import LossModule

from torchrl_statebelief import keys
from torchrl_statebelief.modules.common import as_features
from torchrl_statebelief.modules.wae_mdp import WAEMDP, LipschitzCritic, call_with_detached_parameters
from torchrl_statebelief.objectives._common import check_finite, check_index_actions, require

if TYPE_CHECKING:
    from torchrl_statebelief.modules.relaxed_bernoulli import AutoregressiveRelaxedBernoulliDistribution

__all__ = ["WAEMDPLoss", "critic_terms", "gradient_penalty"]


def gradient_penalty(
    critic: Callable[..., Tensor], real: Tensor, fake: Tensor, context: Tensor | None = None
) -> Tensor:
    """WGAN-GP's two-sided penalty ``E (‖∇_x F(x̂)‖₂ - 1)²``, ``x̂ = ε real + (1 - ε) fake``, ``ε ~ U(0, 1)``.

    The inputs are detached: the penalty trains the critic only. Zero exactly when the
    critic's gradient has unit norm at every interpolate (e.g. a linear critic with a
    unit-norm weight), positive otherwise.

    Args:
        critic: ``F(x)`` or ``F(x, context)`` → ``[*B]`` (or ``[*B, 1]``).
        real: samples ``[*B, d]`` of one distribution.
        fake: samples ``[*B, d]`` of the other.
        context: an optional context passed to the critic (not interpolated).

    Examples:
        >>> import torch
        >>> lin = torch.nn.Linear(3, 1)
        >>> with torch.no_grad():
        ...     _ = lin.weight.copy_(torch.tensor([[0.6, 0.8, 0.0]]))
        >>> gradient_penalty(lin, torch.randn(16, 3), torch.randn(16, 3)).abs().item() < 1e-10
        True
    """
    if real.shape != fake.shape:
        raise ValueError(
            f"real and fake must have the same shape, got {tuple(real.shape)} and {tuple(fake.shape)}."
        )
    with torch.enable_grad():
        eps = torch.rand(*real.shape[:-1], 1, dtype=real.dtype, device=real.device)
        x = (eps * real.detach() + (1.0 - eps) * fake.detach()).requires_grad_(True)
        out = critic(x) if context is None else critic(x, context.detach())
        (grad,) = torch.autograd.grad(out.sum(), x, create_graph=True)
    return ((grad.norm(dim=-1) - 1.0) ** 2).mean()


def critic_terms(
    critic: LipschitzCritic, real: Tensor, fake: Tensor, context: Tensor | None, *, minimizer: bool = True
) -> tuple[Tensor | None, Tensor]:
    """The two estimates of a Wasserstein term ``E F(real) - E F(fake)`` with the Lipschitz critic ``F``.

    Args:
        critic: ``F``, called as ``critic(x)`` or ``critic(x, context)``.
        real: samples of one distribution.
        fake: samples of the other.
        context: the critic's context, or ``None``.

    Keyword Args:
        minimizer: compute the minimiser's estimate too. Defaults to ``True``.

    Returns:
        ``(for_minimiser, for_critic)``: the minimiser's estimate, with the critic's parameters frozen
        (gradients reach the inputs only; ``None`` without ``minimizer``); the critic's, on detached inputs.
    """
    args_real = (real,) if context is None else (real, context)
    args_fake = (fake,) if context is None else (fake, context)
    for_minimiser = None
    if minimizer:
        for_minimiser = (
            call_with_detached_parameters(critic, *args_real)
            - call_with_detached_parameters(critic, *args_fake)
        ).mean()
    detached = [t.detach() for t in args_real], [t.detach() for t in args_fake]
    for_critic = (critic(*detached[0]) - critic(*detached[1])).mean()
    return for_minimiser, for_critic


def _bits_used(latent: Tensor) -> Tensor:
    """How many of the learned bits take both values (hard, ``> 0.5``) across the batch ``[N, bits]``.

    An encoder that collapses maps every input to one latent code: 0 bits used (the authors stop a
    run when the encoder's marginal entropy falls this low).
    """
    hard = latent > 0.5
    return (hard.any(0) & ~hard.all(0)).sum().to(latent.dtype)


_INIT_HINT = (
    "It is InitTracker's first-step flag: collect through TransformedEnv(env, InitTracker()), or build the "
    "loss with {option}=False."
)


class WAEMDPLoss(LossModule):
    """The WAE-MDP min-max loss (module docstring: every term and its gradient routing).

    Args:
        wae_mdp: the :class:`~torchrl_statebelief.modules.WAEMDP` to train.

    Keyword Args:
        steady_state_coef: ``α_ss``. Defaults to 100 (RepeatPrevious).
        transition_coef: ``α_P``. Defaults to 80 (RepeatPrevious).
        reconstruction_coef: weight of the reconstruction term. Defaults to 1.
        reward_coef: weight of the reward term. Defaults to 1.
        observation_coef: weight of the observation regularizer. Defaults to 1.
        gradient_penalty_coef: ``λ_GP`` of the latent critics. Defaults to 10.
        observation_gradient_penalty_coef: ``λ_GP`` of the observation critic (50–1000 in the
            authors' runs). Defaults to 100.
        n_critic: the minimiser steps every ``n_critic``-th iteration. Defaults to 5.
        critic_hidden: the critics' hidden widths. Defaults to ``(128, 128)``.
        critic_activation: the critics' activation. Defaults to :class:`torch.nn.ELU`.
        initial_transitions: learn ``P̄(· | z_I, 0)`` from the rows flagged ``"is_init"`` (written by
            TorchRL's ``InitTracker``); the key is then required. Defaults to ``True``.
        steady_state_over_transitions: compare latent transitions ``(z, a, z')`` in the steady-state
            regularizer, which trains P̄ and the latent policy π̄ with the prior (the WAE-MDP's
            objective); ``False`` compares latent states only. Defaults to ``True``.
        transition_critic_context: what the transition critic is conditioned on: ``"state"``, the
            raw ``(s, o, a)`` and ``z`` (the authors'), or ``"latent"``, ``(z, a)``. Defaults to
            ``"state"``.
        transition_likelihood_coef: ``β`` of ``loss_transition_nll`` (module docstring): P̄ also fits the
            hard next codes by maximum likelihood. A P̄ trained by the Wasserstein term alone keeps a bit
            it has learned confidently after the encoder re-codes it (docs/wbu.md, "What we tried and what
            it showed"). Defaults to 0 (the thesis' objective; no key).

    Keys (``set_keys``): ``state``, ``observation``, ``action``, ``reward`` (read under
    ``"next"``), ``is_init``. ``state`` and ``observation`` are read at the root and under ``"next"``.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_statebelief.modules import WAEMDP
        >>> wae = WAEMDP(2, 3, 2, 4, hidden=(8,), encoder_hidden=(8,), made_hidden=(8,))
        >>> loss = WAEMDPLoss(wae, critic_hidden=(8,), initial_transitions=False)
        >>> loss.set_keys(observation="obs")
        >>> td = TensorDict({"state": torch.randn(4, 2), "obs": torch.randn(4, 3),
        ...                  "action": torch.tensor([0, 1, 1, 0]),
        ...                  "next": {"state": torch.randn(4, 2), "obs": torch.randn(4, 3),
        ...                           "reward": torch.zeros(4, 1)}}, [4])
        >>> out = loss(td)
        >>> opt_min = torch.optim.Adam(loss.minimizer_parameters())
        >>> opt_max = torch.optim.Adam(loss.maximizer_parameters())
        >>> (loss.minimizer_objective(out) + loss.maximizer_objective(out)).backward()
        >>> opt_max.step(); opt_min.step() if loss.minimizer_step(4) else None
    """

    @dataclass
    class _AcceptedKeys:
        """Configurable tensordict keys (``loss.set_keys(state=..., ...)``).

        Attributes:
            state: the privileged state. Defaults to ``"state"``.
            observation: the observation. Defaults to ``"observation"``.
            action: the action (index or one-hot). Defaults to ``"action"``.
            reward: the reward, read under ``"next"``. Defaults to ``"reward"``.
            is_init: the first-step flag of ``InitTracker``. Defaults to ``"is_init"``.
        """

        state: NestedKey = keys.STATE
        observation: NestedKey = keys.OBSERVATION
        action: NestedKey = keys.ACTION
        reward: NestedKey = keys.REWARD
        is_init: NestedKey = keys.IS_INIT

    tensor_keys: _AcceptedKeys
    default_keys = _AcceptedKeys
    default_value_estimator = None

    MINIMIZER_KEYS = (
        "loss_reconstruction",
        "loss_reward",
        "loss_steady_state",
        "loss_transition",
        "loss_observation",
    )
    OPTIONAL_MINIMIZER_KEYS = ("loss_transition_nll",)
    """Minimiser terms a forward writes only when switched on (``transition_likelihood_coef > 0``)."""
    MAXIMIZER_KEYS = ("loss_critic",)

    def __init__(
        self,
        wae_mdp: WAEMDP,
        *,
        steady_state_coef: float = 100.0,
        transition_coef: float = 80.0,
        reconstruction_coef: float = 1.0,
        reward_coef: float = 1.0,
        observation_coef: float = 1.0,
        gradient_penalty_coef: float = 10.0,
        observation_gradient_penalty_coef: float = 100.0,
        n_critic: int = 5,
        critic_hidden: Sequence[int] = (128, 128),
        critic_activation: type[nn.Module] = nn.ELU,
        initial_transitions: bool = True,
        steady_state_over_transitions: bool = True,
        transition_critic_context: str = "state",
        transition_likelihood_coef: float = 0.0,
    ) -> None:
        super().__init__()
        if isinstance(n_critic, bool) or not isinstance(n_critic, int) or n_critic < 1:
            raise ValueError(f"n_critic must be a positive int, got {n_critic!r}.")
        if transition_critic_context not in ("state", "latent"):
            raise ValueError(
                f"transition_critic_context must be 'state' or 'latent', got {transition_critic_context!r}."
            )
        if not float(transition_likelihood_coef) >= 0.0:
            raise ValueError(f"transition_likelihood_coef must be >= 0, got {transition_likelihood_coef!r}.")
        self.wae_mdp = wae_mdp
        self.transition_likelihood_coef = float(transition_likelihood_coef)
        self.steady_state_coef = float(steady_state_coef)
        self.transition_coef = float(transition_coef)
        self.reconstruction_coef = float(reconstruction_coef)
        self.reward_coef = float(reward_coef)
        self.observation_coef = float(observation_coef)
        self.gradient_penalty_coef = float(gradient_penalty_coef)
        self.observation_gradient_penalty_coef = float(observation_gradient_penalty_coef)
        self.n_critic = n_critic
        self.initial_transitions = bool(initial_transitions)
        self.steady_state_over_transitions = bool(steady_state_over_transitions)
        self.transition_critic_context = transition_critic_context
        latent, events, actions = wae_mdp.latent_dim, wae_mdp.event_dim, wae_mdp.num_actions
        steady_dim = 2 * events + actions if self.steady_state_over_transitions else events
        context_dim = latent + actions
        if transition_critic_context == "state":
            context_dim += wae_mdp.state_dim + wae_mdp.observation_dim
        self.steady_state_critic = LipschitzCritic(
            steady_dim, hidden=critic_hidden, activation=critic_activation
        )
        self.transition_critic = LipschitzCritic(
            events, context_dim=context_dim, hidden=critic_hidden, activation=critic_activation
        )
        self.observation_critic = LipschitzCritic(
            wae_mdp.observation_dim, hidden=critic_hidden, activation=critic_activation
        )

    # ------------------------------------------------------------ plumbing
    def _forward_value_estimator_keys(self, **kwargs) -> None:
        pass

    @property
    def in_keys(self) -> list[NestedKey]:
        k = self.tensor_keys
        out = [
            k.state,
            k.observation,
            k.action,
            keys.next_key(k.reward),
            keys.next_key(k.state),
            keys.next_key(k.observation),
        ]
        if self.initial_transitions:
            out.append(k.is_init)
        return out

    @property
    def out_keys(self) -> list[str]:
        return [
            *self.MINIMIZER_KEYS,
            *(self.OPTIONAL_MINIMIZER_KEYS if self.transition_likelihood_coef > 0 else ()),
            *self.MAXIMIZER_KEYS,
            "wasserstein_steady_state",
            "wasserstein_transition",
            "wasserstein_observation",
            "gradient_penalty",
            "reconstruction_state",
            "reconstruction_observation",
            "reward_error",
            "observation_std",
            "latent_bits_used",
        ]

    def minimizer_parameters(self) -> list[nn.Parameter]:
        """The WAE-MDP's parameters (encoder, P̄, ξ̄, π̄, R̄, decoders, Ō_σ): one optimizer."""
        return list(self.wae_mdp.parameters())

    def maximizer_parameters(self) -> list[nn.Parameter]:
        """The critics' parameters: the other optimizer."""
        critics = (self.steady_state_critic, self.transition_critic, self.observation_critic)
        return [p for critic in critics for p in critic.parameters()]

    def minimizer_step(self, iteration: int) -> bool:
        """Whether the minimiser steps at ``iteration`` (0-based): every ``n_critic``-th."""
        return (int(iteration) + 1) % self.n_critic == 0

    @classmethod
    def minimizer_objective(cls, out: TensorDictBase) -> Tensor:
        """The sum of the minimiser's ``loss_*`` terms of a forward's output."""
        optional = [k for k in cls.OPTIONAL_MINIMIZER_KEYS if k in out.keys()]
        return sum(out.get(k) for k in (*cls.MINIMIZER_KEYS, *optional))

    @classmethod
    def maximizer_objective(cls, out: TensorDictBase) -> Tensor:
        """The critics' loss (``loss_critic``) of a forward's output."""
        return out.get("loss_critic")

    # -------------------------------------------------------------- forward
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """The loss terms (``loss_*``) and diagnostics for a batch of transitions (any batch shape)."""
        return self._terms(tensordict, minimizer=True)

    def critic_loss(self, tensordict: TensorDictBase) -> TensorDictBase:
        """The critics' terms only: ``loss_critic`` and the Wasserstein / penalty diagnostics.

        What an iteration in which the minimiser does not step (:meth:`minimizer_step`) needs, and
        the same values as :meth:`forward`'s for the same random state: the model's samples are
        drawn in the same order, under ``torch.no_grad`` (the critics read them detached anyway),
        and the minimiser's terms (decoders, reward, the frozen-critic estimates) are skipped.

        Examples:
            >>> import torch
            >>> from tensordict import TensorDict
            >>> from torchrl_statebelief.modules import WAEMDP
            >>> wae = WAEMDP(2, 3, 2, 4, hidden=(8,), encoder_hidden=(8,), made_hidden=(8,))
            >>> loss = WAEMDPLoss(wae, critic_hidden=(8,), initial_transitions=False)
            >>> td = TensorDict({"state": torch.randn(4, 2), "observation": torch.randn(4, 3),
            ...                  "action": torch.tensor([0, 1, 1, 0]),
            ...                  "next": {"state": torch.randn(4, 2), "observation": torch.randn(4, 3),
            ...                           "reward": torch.zeros(4, 1)}}, [4])
            >>> with torch.random.fork_rng():
            ...     full = loss(td)["loss_critic"]
            >>> torch.allclose(loss.critic_loss(td)["loss_critic"], full)
            True
        """
        return self._terms(tensordict, minimizer=False)

    def _terms(self, tensordict: TensorDictBase, *, minimizer: bool) -> TensorDictBase:
        name = type(self).__name__
        td = tensordict.reshape(-1)
        batch = td.batch_size
        n = batch[0]
        if n == 0:
            raise ValueError(
                f"{name} got an empty batch (batch_size {tuple(tensordict.batch_size)}): pass at least one "
                "transition."
            )
        wae = self.wae_mdp
        state, observation, action, reward, next_state, next_observation = self._inputs(td, name)

        # the critics read the model's samples detached: without the minimiser, draw them without a graph
        model_grad = contextlib.nullcontext if minimizer else torch.no_grad
        with model_grad():
            z = wae.encode(state, observation, hard=False, batch_shape=batch)
            z_next = wae.encode(next_state, next_observation, hard=False, batch_shape=batch)
        out = {}
        if minimizer:
            out.update(
                self._reconstruction_terms(
                    state, observation, action, reward, next_state, next_observation, z, z_next
                )
            )
        transition, targets, predicted, w_transition_min, w_transition, gp_transition = (
            self._transition_terms(
                td, name, state, observation, action, z, z_next, model_grad, minimizer=minimizer
            )
        )
        w_steady_min, w_steady, gp_steady = self._steady_state_terms(
            batch, z, action, predicted, model_grad, minimizer=minimizer
        )
        w_obs_min, w_obs, gp_obs, std = self._observation_terms(
            z_next, next_observation, model_grad, minimizer=minimizer
        )

        gp_latent = gp_steady + gp_transition
        loss_critic = (
            -(w_steady + w_transition + w_obs)
            + self.gradient_penalty_coef * gp_latent
            + self.observation_gradient_penalty_coef * gp_obs
        )
        if minimizer and self.transition_likelihood_coef > 0:
            nll = -transition.log_prob_hard((targets > 0.5).to(targets.dtype)).mean()
            out["loss_transition_nll"] = self.transition_likelihood_coef * nll
        if minimizer:
            out.update(
                {
                    "loss_steady_state": self.steady_state_coef * w_steady_min,
                    "loss_transition": self.transition_coef * w_transition_min,
                    "loss_observation": self.observation_coef * w_obs_min,
                }
            )
        out.update(
            {
                "loss_critic": loss_critic,
                "wasserstein_steady_state": w_steady.detach(),
                "wasserstein_transition": w_transition.detach(),
                "wasserstein_observation": w_obs.detach(),
                "gradient_penalty": (gp_latent + gp_obs).detach(),
                "observation_std": std.mean().detach(),
                "latent_bits_used": _bits_used(z[..., :-1].detach()),
            }
        )
        return TensorDict(out, batch_size=[])

    def _inputs(self, td: TensorDictBase, name: str) -> tuple[Tensor, ...]:
        """``(s, o, one-hot a, r, s', o')`` of a flat batch, as float features."""
        k, wae, batch = self.tensor_keys, self.wae_mdp, td.batch_size
        n = batch[0]
        state = as_features(require(td, k.state, name, "state"), wae.state_dim, batch, name="state")
        observation = as_features(
            require(td, k.observation, name, "observation"), wae.observation_dim, batch, name="observation"
        )
        raw_action = require(td, k.action, name, "action")
        check_index_actions(raw_action, k.action, name, batch, wae.num_actions)
        action = wae.one_hot(raw_action, batch)
        reward_key = keys.next_key(k.reward)
        reward = require(td, reward_key, name, "reward")
        if reward.numel() != n:
            raise ValueError(
                f"{name}: {reward_key!r} has shape {tuple(reward.shape)}; it must hold one reward per "
                f"transition, [*B] or [*B, 1] ({n} transitions in this batch)."
            )
        check_finite(reward, reward_key, name)
        reward = reward.reshape(n).to(state.dtype)
        next_state = as_features(
            require(td, keys.next_key(k.state), name, "state"), wae.state_dim, batch, name="next state"
        )
        next_observation = as_features(
            require(td, keys.next_key(k.observation), name, "observation"),
            wae.observation_dim,
            batch,
            name="next observation",
        )
        return state, observation, action, reward, next_state, next_observation

    def _reconstruction_terms(
        self,
        state: Tensor,
        observation: Tensor,
        action: Tensor,
        reward: Tensor,
        next_state: Tensor,
        next_observation: Tensor,
        z: Tensor,
        z_next: Tensor,
    ) -> dict[str, Tensor]:
        """Reconstruction (Euclidean norms) and reward terms, with their diagnostics."""
        wae = self.wae_mdp
        rec_state = (state - wae.decode_state(z)).norm(dim=-1) + (next_state - wae.decode_state(z_next)).norm(
            dim=-1
        )
        rec_obs = (observation - wae.observation_mean(z)).norm(dim=-1) + (
            next_observation - wae.observation_mean(z_next)
        ).norm(dim=-1)
        reward_error = (reward - wae.reward(z, action, z_next)).abs()
        return {
            "loss_reconstruction": self.reconstruction_coef * (rec_state + rec_obs).mean(),
            "loss_reward": self.reward_coef * reward_error.mean(),
            "reconstruction_state": rec_state.mean().detach(),
            "reconstruction_observation": rec_obs.mean().detach(),
            "reward_error": reward_error.mean().detach(),
        }

    def _transition_terms(
        self,
        td: TensorDictBase,
        name: str,
        state: Tensor,
        observation: Tensor,
        action: Tensor,
        z: Tensor,
        z_next: Tensor,
        model_grad: Callable[[], contextlib.AbstractContextManager],
        *,
        minimizer: bool,
    ) -> tuple[AutoregressiveRelaxedBernoulliDistribution, Tensor, Tensor, Tensor | None, Tensor, Tensor]:
        """The local transition Wasserstein with the critic on (s, o, a, z) or (z, a), reset transitions too.

        Returns:
            ``(P̄ of the pairs, their targets z', the predicted ẑ', the minimiser's and the critic's
            estimates, the gradient penalty)``.
        """
        k, wae, n = self.tensor_keys, self.wae_mdp, td.batch_size[0]
        latents, actions, targets = z, action, z_next[..., :-1]
        inputs = [state, observation]
        if self.initial_transitions:
            first = (
                require(td, k.is_init, name, "is_init", hint=_INIT_HINT.format(option="initial_transitions"))
                .reshape(n, -1)
                .any(-1)
            )
            if bool(first.any()):
                count = int(first.sum())
                latents = torch.cat([latents, wae.reset_latent(torch.Size([count]), dtype=z.dtype)], 0)
                actions = torch.cat([actions, action.new_zeros(count, wae.num_actions)], 0)
                targets = torch.cat([targets, z[first][..., :-1]], 0)
                inputs = [torch.cat([x, x.new_zeros(count, x.shape[-1])], 0) for x in inputs]
        with model_grad():
            transition = wae.transition_distribution(latents, actions)
            predicted = transition.rsample()
        context = torch.cat([latents, actions], -1)
        if self.transition_critic_context == "state":
            context = torch.cat([*inputs, context], -1)
        w_transition_min, w_transition = critic_terms(
            self.transition_critic, targets, predicted, context, minimizer=minimizer
        )
        gp_transition = gradient_penalty(self.transition_critic, targets, predicted, context)
        return transition, targets, predicted, w_transition_min, w_transition, gp_transition

    def _steady_state_terms(
        self,
        batch: torch.Size,
        z: Tensor,
        action: Tensor,
        predicted: Tensor,
        model_grad: Callable[[], contextlib.AbstractContextManager],
        *,
        minimizer: bool,
    ) -> tuple[Tensor | None, Tensor, Tensor]:
        """The encoded data against the latent model's stationary behaviour: ``(min, critic, penalty)``."""
        wae, n = self.wae_mdp, batch[0]
        with model_grad():
            prior_sample = wae.prior_distribution(batch).rsample()
            if self.steady_state_over_transitions:
                prior_latent = wae.with_reset_bit(prior_sample, 0.0)
                prior_action = wae.latent_policy_distribution(prior_latent).rsample()
                prior_next = wae.transition_distribution(prior_latent, prior_action).rsample()
                encoded = torch.cat([z[..., :-1], action, predicted[:n]], -1)
                generated = torch.cat([prior_sample, prior_action, prior_next], -1)
            else:
                encoded, generated = z[..., :-1], prior_sample
        w_steady_min, w_steady = critic_terms(
            self.steady_state_critic, encoded, generated, None, minimizer=minimizer
        )
        gp_steady = gradient_penalty(self.steady_state_critic, encoded, generated)
        return w_steady_min, w_steady, gp_steady

    def _observation_terms(
        self,
        z_next: Tensor,
        next_observation: Tensor,
        model_grad: Callable[[], contextlib.AbstractContextManager],
        *,
        minimizer: bool,
    ) -> tuple[Tensor | None, Tensor, Tensor, Tensor]:
        """The observation regularizer (trains the variance network only): ``(min, critic, penalty, std)``."""
        wae = self.wae_mdp
        z_obs = z_next.detach()
        with model_grad():
            mean = wae.observation_mean(z_obs).detach()
            std = wae.observation_var(z_obs).sqrt()
        sampled_obs = mean + std * torch.randn_like(mean)
        w_obs_min, w_obs = critic_terms(
            self.observation_critic, next_observation, sampled_obs, None, minimizer=minimizer
        )
        gp_obs = gradient_penalty(self.observation_critic, next_observation, sampled_obs)
        return w_obs_min, w_obs, gp_obs, std
