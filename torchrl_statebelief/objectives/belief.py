"""``BeliefLoss``: trains WBU's belief updater against the latent belief update (thesis §5.4.3, Algorithm 6).

The latent POMDP is the WAE-MDP's: transition ``P̄`` and observation model ``Ō`` (Gaussian,
Remark 5.2). It is **frozen** here: every call into it uses detached parameters, so no
gradient of this loss ever reaches the WAE-MDP; gradients do flow *through* it into the
belief samples. The input is on-policy data as a collector returns it with
:class:`~torchrl_statebelief.transforms.belief_transform.BeliefTransform` and ``InitTracker``:
``β_t`` at the root, ``a_t``, ``o_{t+1}`` (and ``β_{t+1}``) under ``"next"``.

For each row, ``β_{t+1} = Φ^sub(sg β_t, a_t, o_{t+1})`` is recomputed with gradients (the
stored ``β_t`` is the stop-gradient input) and, with ``z'_m ~ b̄_{t+1} = M(β_{t+1})``
(reparameterised, ``m = 1..M``) and ``z_k ~ b̄_t = M(β_t)`` (``k = 1..K``, stop-gradient
samples), the Monte-Carlo KL of Eq. 5.13 is

    KL_t = 1/M Σ_m [ log b̄_{t+1}(z'_m) - LME_k log P̄(z'_m | sg z_k, a_t) - log Ō(o_{t+1} | z'_m) ] + N_t,

with ``LME_k x_k = log (1/K Σ_k e^{x_k})`` (Algorithm 6's ``LSE(x_j - log B_NEXT)``), ``log Ō`` taken with
Ō's variance under a stop-gradient (the authors' observation filter; ``observation_variance_gradient``), and
the *normalising term* ``N_t = LME_k log Ō(o_{t+1} | z''_k)``, ``z''_k ~ P̄(· | z_k, a_t)`` — the MC
estimate of ``log E_{b̄_t} E_{P̄} Ō(o_{t+1} | ·)``, the first term of Eq. 5.13. It has no gradient
with respect to Φ; it is added (detached) so that the value estimates the KL itself (≥ 0 in
expectation up to the MC bias). Rows flagged ``"is_init"`` add the reset term: the belief
``β_0 = Φ^sub(β_I, 0, o_0)`` against the posterior from ``b̄_{-1} = δ_{z_I}``, i.e. with
``log P̄(z' | z_I, 0)`` (no sampling of the previous belief).

The regularizers of Eq. 5.3 (Algorithm 6), with ``z_t ~ b̄_t`` (reparameterised) and
``z̄' ~ P̄(· | z_t, a_t)`` (reparameterised through the frozen P̄):

* reward: ``|R̄(φ(s_t, o_t), a_t, φ(s_{t+1}, o_{t+1})) - R̄(z_t, a_t, z̄')|`` (``L_R̄^Φ``; R̄ reads
  ``(z, a, z')`` as in the authors' code);
* transition: ``F(φ(s_{t+1}, o_{t+1}) | φ(s_t, o_t), a_t) - F(z̄' | φ(s_t, o_t), a_t)``, the dual
  estimate of ``L_P̄^Φ`` with this loss's own Lipschitz critic ``F`` (the maximiser, with a
  gradient penalty), conditioned on the true latent state and action; Algorithm 6 compares
  against the encoded next state, as here.

For the regularizers to train Φ^sub, ``b̄_t`` must carry a gradient: the loss uses the
``β_t`` it recomputed for the previous row when the previous row along the last batch
dimension (time, as a collector lays it out) is that step — detected by
``("next", "sub_belief")`` of the previous row being equal to ``"sub_belief"`` of this
row — and the recomputed ``β_0`` on ``is_init`` rows; otherwise the stored ``β_t`` (then only
the belief head M gets the regularizers' gradient). In a flat batch ``[B*T]`` rows are linked only
inside a trajectory (split where ``"is_init"`` is set, where ``("collector", "traj_ids")`` changes or
after a ``("next", "done" | "truncated")`` flag); a flat batch that marks none of them is refused when the
regularizers would link its rows.

Examples:
    >>> import torch
    >>> from tensordict import TensorDict
    >>> from torchrl_statebelief.modules import WAEMDP, BeliefUpdater
    >>> wae = WAEMDP(3, 4, 2, 5, hidden=(16,), encoder_hidden=(16,), made_hidden=(16,))
    >>> updater = BeliefUpdater(4, 2, wae.event_dim, sub_belief_dim=8, hidden=(16,), made_hidden=(16,))
    >>> loss = BeliefLoss(updater, wae, num_previous_samples=4, critic_hidden=(16,))
    >>> n = 6
    >>> td = TensorDict({"sub_belief": torch.zeros(n, 8), "observation": torch.randn(n, 4),
    ...                  "state": torch.randn(n, 3), "action": torch.randint(2, (n,)),
    ...                  "is_init": torch.ones(n, 1, dtype=torch.bool),
    ...                  "next": {"observation": torch.randn(n, 4), "state": torch.randn(n, 3)}}, [n])
    >>> out = loss(td)
    >>> sorted(k for k in out.keys() if k.startswith("loss_"))
    ['loss_belief', 'loss_critic', 'loss_reward_regularizer', 'loss_transition_regularizer']
    >>> sum(out[k] for k in out.keys() if k.startswith("loss_")).backward()
    >>> all(p.grad is None for p in wae.parameters())               # the WAE-MDP is never updated
    True
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.utils import NestedKey
from torch import Tensor, nn
from torch.distributions import Independent, Normal
from torchrl.objectives import LossModule

from torchrl_statebelief import keys
from torchrl_statebelief.modules.belief import BeliefUpdater
from torchrl_statebelief.modules.common import as_features, sequence_starts
from torchrl_statebelief.modules.wae_mdp import LipschitzCritic
from torchrl_statebelief.objectives._common import check_index_actions, require
from torchrl_statebelief.objectives.wae_mdp import _INIT_HINT, critic_terms, gradient_penalty

__all__ = ["BeliefLoss"]


def _log_mean_exp(x: Tensor, dim: int) -> Tensor:
    return torch.logsumexp(x, dim=dim) - math.log(x.shape[dim])


class BeliefLoss(LossModule):
    """The belief loss of WBU: MC KL to the latent belief update + reward/transition regularizers.

    Args:
        updater: the :class:`~torchrl_statebelief.modules.BeliefUpdater` to train.
        wae_mdp: the latent model, frozen: a :class:`~torchrl_statebelief.modules.WAEMDP` or
            anything with its ``event_dim``, ``latent_dim``, ``num_actions``, ``observation_dim``,
            ``one_hot``, ``with_reset_bit``, ``reset_latent``, ``transition_distribution``,
            ``observation_distribution`` (and, for the regularizers, ``state_dim``, ``encode``,
            ``reward``) methods. It is held but not registered as a submodule: the loss's
            ``parameters()`` and state dict are the updater's and the critic's only.

    Keyword Args:
        num_belief_samples: ``M``, samples of ``b̄_{t+1}`` per row. Defaults to 1.
        num_previous_samples: ``K`` (``B_NEXT``), samples of ``b̄_t`` for the log-mean-exp. Defaults to 16.
        kl_coef: weight of the KL (the authors' "belief loss factor"). Defaults to 1.
        reward_coef: ``w_R̄``; 0 switches the reward regularizer off. Defaults to 1.
        transition_coef: ``w_P̄``; 0 switches the transition regularizer (and its critic) off.
            Defaults to 1.
        gradient_penalty_coef: the critic's ``λ_GP``. Defaults to 10.
        critic_hidden: the critic's hidden widths. Defaults to ``(128, 128)``.
        critic_activation: the critic's activation. Defaults to :class:`torch.nn.ELU`.
        initial_terms: add the reset term on ``is_init`` rows (the key is then required).
            Defaults to ``True``.
        normalizing_term: add the (detached) normalising term of Eq. 5.13. Defaults to ``True``.
        observation_variance_gradient: let the gradient of ``log Ō(o | z')`` reach the belief samples
            through Ō's variance ``Ō_σ²(z')`` as well as through its mean. Defaults to ``False``: the
            authors' observation filter scores ``N(o; Ō_μ(z'), sg Ō_σ²(z'))``. The variance net is trained
            on encoder codes only; with its gradient the belief can lower the loss by moving to latent
            points where Ō is vague instead of where Ō_μ explains ``o`` — on RepeatPrevious it did, then
            its sub-belief saturated (the same β for every history) and it never read an observation
            again (docs/wbu.md, "the belief collapse").
        normalize_observation_log_prob: divide ``log Ō`` by ``observation_dim`` in the KL term and in
            the normalising term (a tempered likelihood ``Ō^{1/d}``; the authors'
            ``normalize_log_obs_filter``). Defaults to ``False``.

    Keys (``set_keys``): ``sub_belief`` (root; under ``"next"`` optional, only to link rows in
    time), ``observation`` (root and ``"next"``), ``action``, ``is_init``, ``state`` (root and
    ``"next"``, read only by the regularizers).

    Raises:
        ValueError: the updater and the latent model disagree on sizes.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_statebelief.modules import WAEMDP, BeliefUpdater
        >>> wae = WAEMDP(2, 3, 2, 4, hidden=(8,), encoder_hidden=(8,), made_hidden=(8,))
        >>> updater = BeliefUpdater(3, 2, wae.event_dim, sub_belief_dim=4, hidden=(8,), made_hidden=(8,))
        >>> loss = BeliefLoss(updater, wae, reward_coef=0.0, transition_coef=0.0, initial_terms=False)
        >>> td = TensorDict({"sub_belief": torch.zeros(2, 3, 4),
        ...                  "action": torch.zeros(2, 3, dtype=torch.long),
        ...                  "next": {"observation": torch.randn(2, 3, 3)}}, [2, 3])   # [envs, time]
        >>> out = loss(td)
        >>> out["loss_belief"].backward()
        >>> updater.update_net[0].weight.grad is not None
        True
    """

    @dataclass
    class _AcceptedKeys:
        """Configurable tensordict keys (``loss.set_keys(sub_belief=..., ...)``).

        Attributes:
            sub_belief: β. Defaults to ``"sub_belief"``.
            observation: the observation. Defaults to ``"observation"``.
            action: the action. Defaults to ``"action"``.
            state: the privileged state (regularizers). Defaults to ``"state"``.
            is_init: ``InitTracker``'s flag. Defaults to ``"is_init"``.
        """

        sub_belief: NestedKey = keys.SUB_BELIEF
        observation: NestedKey = keys.OBSERVATION
        action: NestedKey = keys.ACTION
        state: NestedKey = keys.STATE
        is_init: NestedKey = keys.IS_INIT

    tensor_keys: _AcceptedKeys
    default_keys = _AcceptedKeys
    default_value_estimator = None

    MINIMIZER_KEYS = ("loss_belief", "loss_reward_regularizer", "loss_transition_regularizer")
    MAXIMIZER_KEYS = ("loss_critic",)

    def __init__(
        self,
        updater: BeliefUpdater,
        wae_mdp: Any,
        *,
        num_belief_samples: int = 1,
        num_previous_samples: int = 16,
        kl_coef: float = 1.0,
        reward_coef: float = 1.0,
        transition_coef: float = 1.0,
        gradient_penalty_coef: float = 10.0,
        critic_hidden: Sequence[int] = (128, 128),
        critic_activation: type[nn.Module] = nn.ELU,
        initial_terms: bool = True,
        normalizing_term: bool = True,
        observation_variance_gradient: bool = False,
        normalize_observation_log_prob: bool = False,
    ) -> None:
        super().__init__()
        for name, value in [
            ("num_belief_samples", num_belief_samples),
            ("num_previous_samples", num_previous_samples),
        ]:
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"{name} must be a positive int, got {value!r}.")
        mismatch = [
            (attr, getattr(updater, attr), getattr(wae_mdp, attr))
            for attr in ("event_dim", "num_actions", "observation_dim")
            if getattr(updater, attr) != getattr(wae_mdp, attr)
        ]
        if mismatch:
            raise ValueError(
                f"BeliefUpdater and the latent model disagree on (name, updater, model): {mismatch}."
            )
        self.updater = updater
        # held, not registered: ``BeliefLoss.parameters()`` (and its state dict) never include the
        # WAE-MDP, so an optimizer built on this loss cannot step the model with the WAE loss's gradients
        self.__dict__["wae_mdp"] = wae_mdp
        self.num_belief_samples = num_belief_samples
        self.num_previous_samples = num_previous_samples
        self.kl_coef = float(kl_coef)
        self.reward_coef = float(reward_coef)
        self.transition_coef = float(transition_coef)
        self.gradient_penalty_coef = float(gradient_penalty_coef)
        self.initial_terms = bool(initial_terms)
        self.normalizing_term = bool(normalizing_term)
        self.observation_variance_gradient = bool(observation_variance_gradient)
        self.normalize_observation_log_prob = bool(normalize_observation_log_prob)
        if self.transition_coef:
            self.transition_critic = LipschitzCritic(
                wae_mdp.event_dim,
                context_dim=wae_mdp.latent_dim + wae_mdp.num_actions,
                hidden=critic_hidden,
                activation=critic_activation,
            )
        else:
            self.transition_critic = None

    # ------------------------------------------------------------ plumbing
    def _forward_value_estimator_keys(self, **kwargs) -> None:
        pass

    @property
    def _regularized(self) -> bool:
        return bool(self.reward_coef or self.transition_coef)

    @property
    def in_keys(self) -> list[NestedKey]:
        k = self.tensor_keys
        out = [k.sub_belief, k.action, keys.next_key(k.observation)]
        if self.initial_terms:
            out += [k.is_init, k.observation]
        if self._regularized:
            out += [k.state, keys.next_key(k.state), k.observation]
        return list(dict.fromkeys(out))

    @property
    def out_keys(self) -> list[str]:
        return [
            *self.MINIMIZER_KEYS,
            *self.MAXIMIZER_KEYS,
            "belief_kl",
            "belief_normalizer",
            "belief_log_prob",
            "wasserstein_transition",
            "gradient_penalty",
            "sub_belief_saturation",
            "sub_belief_spread",
        ]

    def minimizer_parameters(self) -> list[nn.Parameter]:
        """The updater's parameters (Φ^sub and the belief MADE M)."""
        return list(self.updater.parameters())

    def maximizer_parameters(self) -> list[nn.Parameter]:
        """The transition-regularizer critic's parameters (empty when it is off)."""
        return [] if self.transition_critic is None else list(self.transition_critic.parameters())

    @classmethod
    def minimizer_objective(cls, out: TensorDictBase) -> Tensor:
        """The sum of the minimiser's ``loss_*`` terms of a forward's output."""
        return sum(out.get(k) for k in cls.MINIMIZER_KEYS)

    # ----------------------------------------------------------------- KL
    def _log_observation(self, latent: Tensor, observation: Tensor) -> Tensor:
        """``log Ō(o | z)`` as the belief loss scores it (Ō frozen; see ``observation_variance_gradient``
        and ``normalize_observation_log_prob``)."""
        model = self.wae_mdp
        dist = model.observation_distribution(latent, detach_parameters=True)
        if not self.observation_variance_gradient:
            # the authors' observation filter: N(o; Ō_μ(z), sg Ō_σ²(z)) -- the gradient reaches z through the
            # mean only, so the belief cannot lower its loss by moving to where the variance net is vague
            dist = Independent(Normal(dist.mean, dist.variance.detach().sqrt(), validate_args=False), 1)
        log_obs = dist.log_prob(observation)
        if self.normalize_observation_log_prob:
            log_obs = log_obs / model.observation_dim
        return log_obs

    def _kl(
        self, next_sub_belief: Tensor, previous: Tensor, action: Tensor, observation: Tensor, *, dirac: bool
    ) -> tuple[Tensor, Tensor]:
        """Per-row MC KL (without the normalising term) and the mean log b̄_{t+1}(z').

        ``previous`` is ``[K, n, latent]`` samples of b̄_t (``dirac``: ``[n, latent]`` = z_I).
        """
        model = self.wae_mdp
        belief = self.updater.belief(next_sub_belief)
        # samples in logit space: densities stay exact where float32 rounds y to 0 or 1
        u_next, log_q = belief.rsample_with_log_prob(
            (self.num_belief_samples,), logit=True
        )  # [M, n, d], [M, n]
        z_next_full = model.with_reset_bit(torch.sigmoid(u_next), 0.0)
        log_obs = self._log_observation(z_next_full, observation)
        if dirac:
            transition = model.transition_distribution(previous, action, detach_parameters=True)
            log_transition = transition.log_prob_logit(u_next)
        else:
            k, n = previous.shape[:2]
            transition = model.transition_distribution(
                previous, action.expand(k, n, action.shape[-1]), detach_parameters=True
            )  # batch [K, n]
            log_transition = _log_mean_exp(
                transition.log_prob_logit(u_next.unsqueeze(1)), dim=1
            )  # [M, K, n] -> [M, n]
        return (log_q - log_transition - log_obs).mean(0), log_q.mean(0)

    @torch.no_grad()
    def _normalizer(self, previous: Tensor, action: Tensor, observation: Tensor, *, dirac: bool) -> Tensor:
        """``LME_k log Ō(o | z''_k)``, ``z''_k ~ P̄(· | z_k, a)``: the MC log-normaliser of Eq. 5.13."""
        model = self.wae_mdp
        prev = previous.unsqueeze(0) if dirac else previous
        act = action.unsqueeze(0) if dirac else action.expand(prev.shape[0], *action.shape)
        reps = self.num_previous_samples if dirac else 1
        predicted = model.transition_distribution(prev, act, detach_parameters=True).sample((reps,))
        predicted = model.with_reset_bit(predicted.flatten(0, 1), 0.0)
        log_obs = self._log_observation(predicted, observation)
        return _log_mean_exp(log_obs, dim=0)

    # -------------------------------------------------------------- forward
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """The loss terms (``loss_*``) and diagnostics; the last batch dimension is read as time."""
        name = type(self).__name__
        k = self.tensor_keys
        model, updater = self.wae_mdp, self.updater
        td = tensordict if tensordict.batch_dims else tensordict.unsqueeze(0)
        steps = td.batch_size[-1]
        td = td.reshape(-1)
        n = td.batch_size[0]
        if n == 0:
            raise ValueError(
                f"{name} got an empty batch (batch_size {tuple(tensordict.batch_size)}): pass at least one "
                "transition."
            )
        batch = td.batch_size
        sub_belief, action, next_observation = self._step_inputs(td, tensordict, name)

        # step terms: β_{t+1} with gradient from sg(β_t)
        next_sub_belief = updater(sub_belief, action, next_observation)
        with torch.no_grad():
            previous_bits = updater.belief(sub_belief).sample((self.num_previous_samples,))
        previous = model.with_reset_bit(previous_bits, 0.0)
        kl, log_q = self._kl(next_sub_belief, previous, action, next_observation, dirac=False)

        # reset terms: β_0 = Φ^sub(β_I, 0, o_0) against the posterior from δ_{z_I}
        observation = None
        initial_rows = None
        first_sub_belief = None
        if self.initial_terms or self._regularized:
            observation = as_features(
                require(td, k.observation, name, "observation"),
                model.observation_dim,
                batch,
                name="observation",
            ).to(sub_belief.dtype)
        if self.initial_terms:
            initial_rows = (
                require(td, k.is_init, name, "is_init", hint=_INIT_HINT.format(option="initial_terms"))
                .reshape(n, -1)
                .any(-1)
            )
            if bool(initial_rows.any()):
                count = int(initial_rows.sum())
                first_sub_belief = updater.reset(observation[initial_rows], batch_shape=torch.Size([count]))
                z_reset = model.reset_latent(torch.Size([count]), dtype=sub_belief.dtype)
                zero_action = action.new_zeros(count, model.num_actions)
                kl0, log_q0 = self._kl(
                    first_sub_belief, z_reset, zero_action, observation[initial_rows], dirac=True
                )
                kl, log_q = torch.cat([kl, kl0]), torch.cat([log_q, log_q0])
        if self.normalizing_term:
            normalizer = self._normalizer(previous, action, next_observation, dirac=False)
            if first_sub_belief is not None:
                normalizer = torch.cat(
                    [
                        normalizer,
                        self._normalizer(z_reset, zero_action, observation[initial_rows], dirac=True),
                    ]
                )
        else:
            normalizer = torch.zeros_like(kl)
        out = self._belief_terms(kl, log_q, normalizer, next_sub_belief)
        if self._regularized:
            current = self._current_sub_belief(
                td,
                sub_belief,
                next_sub_belief,
                steps,
                initial_rows,
                first_sub_belief,
                flat=tensordict.batch_dims == 1,
            )
            out.update(self._regularizer_terms(td, name, current, action, observation, next_observation))
        return TensorDict(out, batch_size=[])

    def _step_inputs(
        self, td: TensorDictBase, tensordict: TensorDictBase, name: str
    ) -> tuple[Tensor, Tensor, Tensor]:
        """``(sg(β_t), one-hot a_t, o_{t+1})`` of the flat batch ``td`` (of ``tensordict``), checked."""
        k, model, updater = self.tensor_keys, self.wae_mdp, self.updater
        n, batch = td.batch_size[0], td.batch_size
        sub_belief = require(td, k.sub_belief, name, "sub_belief").detach()
        if sub_belief.shape != (n, updater.sub_belief_dim):
            raise ValueError(
                f"{name}: {k.sub_belief!r} must have shape [*B, {updater.sub_belief_dim}] (the updater's "
                f"sub_belief_dim), got {tuple(tensordict.get(k.sub_belief).shape)}: build the BeliefUpdater "
                "with the size the data was collected with."
            )
        raw_action = require(td, k.action, name, "action")
        check_index_actions(raw_action, k.action, name, batch, model.num_actions)
        action = model.one_hot(raw_action, batch).to(sub_belief.dtype)
        next_observation = as_features(
            require(td, keys.next_key(k.observation), name, "observation"),
            model.observation_dim,
            batch,
            name="next observation",
        ).to(sub_belief.dtype)
        return sub_belief, action, next_observation

    def _belief_terms(
        self, kl: Tensor, log_q: Tensor, normalizer: Tensor, next_sub_belief: Tensor
    ) -> dict[str, Tensor]:
        """The belief loss and its diagnostics; the regularizers' entries at zero."""
        n = next_sub_belief.shape[0]
        kl_total = kl + normalizer.detach()
        zero = kl_total.new_zeros(())
        return {
            "loss_belief": self.kl_coef * kl_total.mean(),
            "loss_reward_regularizer": zero,
            "loss_transition_regularizer": zero,
            "loss_critic": zero,
            "belief_kl": kl_total.mean().detach(),
            "belief_normalizer": normalizer.mean().detach(),
            "belief_log_prob": log_q.mean().detach(),
            "wasserstein_transition": zero,
            "gradient_penalty": zero,
            # a collapsed updater: tanh saturated, the same β for every history (no gradient gets through)
            "sub_belief_saturation": (next_sub_belief.detach().abs() > 0.99).float().mean(),
            "sub_belief_spread": next_sub_belief.detach().std(0).mean() if n > 1 else zero,
        }

    def _current_sub_belief(
        self,
        td: TensorDictBase,
        sub_belief: Tensor,
        next_sub_belief: Tensor,
        steps: int,
        initial_rows: Tensor | None,
        first_sub_belief: Tensor | None,
        *,
        flat: bool = False,
    ) -> Tensor:
        """β_t with a gradient where it can be had: from the previous step's update, or from the reset.

        ``flat``: ``td`` is the caller's flat batch, whose rows are linked only inside a trajectory
        (:func:`~torchrl_statebelief.modules.common.sequence_starts`; refused when it marks none).
        """
        n = sub_belief.shape[0]
        current = sub_belief
        stored_next = td.get(keys.next_key(self.tensor_keys.sub_belief), None)
        if stored_next is not None and n > 1:
            time_index = torch.arange(n, device=sub_belief.device) % steps
            linked = torch.zeros(n, dtype=torch.bool, device=sub_belief.device)
            linked[1:] = (time_index[1:] > 0) & (stored_next[:-1].detach() == sub_belief[1:]).all(-1)
            if initial_rows is not None:
                linked &= ~initial_rows
            if flat:  # a flat batch links a row to the previous one only inside a trajectory
                linked &= ~sequence_starts(td, type(self).__name__, is_init_key=self.tensor_keys.is_init)
            shifted = torch.cat([sub_belief[:1], next_sub_belief[:-1]], 0)
            current = torch.where(linked[:, None], shifted, current)
        if first_sub_belief is not None:
            current = current.index_put((initial_rows.nonzero().squeeze(-1),), first_sub_belief)
        return current

    def _regularizer_terms(
        self,
        td: TensorDictBase,
        name: str,
        current: Tensor,
        action: Tensor,
        observation: Tensor,
        next_observation: Tensor,
    ) -> dict[str, Tensor]:
        """The reward and transition regularizers of the belief ``current`` against the encoded data."""
        k, model, updater, batch = self.tensor_keys, self.wae_mdp, self.updater, td.batch_size
        out = {}
        state = as_features(require(td, k.state, name, "state"), model.state_dim, batch, name="state")
        next_state = as_features(
            require(td, keys.next_key(k.state), name, "state"), model.state_dim, batch, name="next state"
        )
        with torch.no_grad():
            encoded = model.encode(state, observation, hard=False, batch_shape=batch)
            encoded_next = model.encode(next_state, next_observation, hard=False, batch_shape=batch)
        believed = model.with_reset_bit(updater.belief(current).rsample(), 0.0)
        believed_next = model.transition_distribution(believed, action, detach_parameters=True).rsample()
        if self.reward_coef:
            true_reward = model.reward(encoded, action, encoded_next, detach_parameters=True)
            believed_reward = model.reward(
                believed, action, model.with_reset_bit(believed_next, 0.0), detach_parameters=True
            )
            out["loss_reward_regularizer"] = self.reward_coef * (true_reward - believed_reward).abs().mean()
        if self.transition_critic is not None:
            context = torch.cat([encoded, action], -1)
            target = encoded_next[..., :-1]
            w_min, w = critic_terms(self.transition_critic, target, believed_next, context)
            gp = gradient_penalty(self.transition_critic, target, believed_next, context)
            out["loss_transition_regularizer"] = self.transition_coef * w_min
            out["loss_critic"] = -w + self.gradient_penalty_coef * gp
            out["wasserstein_transition"] = w.detach()
            out["gradient_penalty"] = gp.detach()
        return out
