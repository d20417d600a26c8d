"""Test helpers for WBU: a tiny latent POMDP whose exact belief update can be enumerated.

The latent model has ``d`` bits (``2^d`` latent states), ``A`` actions and Gaussian
observations ``o ~ N(2 z - 1, σ² I)`` (a noisy view of every bit). Its transition is an
:class:`~torchrl_statebelief.modules.AutoregressiveRelaxedBernoulli` fitted (by exact cross
entropy of its zero-temperature distribution) to a transition table; every *exact* quantity
below uses the fitted MADE's own zero-temperature probabilities, so the exact filter is the
posterior of that very model in the zero-temperature limit, not of the table.
"""

from __future__ import annotations

import itertools

import torch
from tensordict import TensorDict
from torch import Tensor, nn
from torch.distributions import Independent, Normal

from torchrl_statebelief.modules import AutoregressiveRelaxedBernoulli, BeliefUpdater
from torchrl_statebelief.modules.common import EMPTY_SHAPE, as_one_hot


def all_bits(d: int) -> Tensor:
    """Every binary vector of length ``d``, ``[2^d, d]``, in ``itertools.product`` order (bit 0 slowest)."""
    return torch.tensor(list(itertools.product([0.0, 1.0], repeat=d)))


def default_tables(num_states: int = 4, *, p: float = 0.85) -> tuple[Tensor, Tensor]:
    """A latent model on a ring of ``num_states``, 2 actions: ``(transition[a, z, z'], initial[z'])``.

    Action 0 stays with probability ``p``, action 1 moves to the next state (mod ``num_states``)
    with probability ``p``; the rest is spread uniformly. The initial distribution decreases
    linearly (``[0.4, 0.3, 0.2, 0.1]`` for 4 states).
    """
    rest = (1.0 - p) / (num_states - 1)
    eye = torch.eye(num_states)
    stay = rest + (p - rest) * eye
    move = rest + (p - rest) * torch.roll(eye, 1, dims=1)
    initial = torch.arange(num_states, 0, -1, dtype=torch.float32)
    return torch.stack([stay, move]), initial / initial.sum()


class FixedLatentModel(nn.Module):
    """The latent model as :class:`~torchrl_statebelief.objectives.BeliefLoss` reads it (duck-typed WAE-MDP).

    Args:
        transition: table ``[A, 2^d, 2^d]``.
        initial: ``P(z_0)`` ``[2^d]``.

    Keyword Args:
        temperature: ``λ_P``.
        sigma: the observation noise.
        hidden: the MADE's hidden widths.
        fit_steps: Adam steps of the fit.
    """

    def __init__(
        self,
        transition: Tensor,
        initial: Tensor,
        *,
        temperature: float = 0.2,
        sigma: float = 0.8,
        hidden: tuple[int, ...] = (32, 32),
        fit_steps: int = 400,
        seed: int = 0,
    ) -> None:
        super().__init__()
        num_actions, num_states, _ = transition.shape
        d = num_states.bit_length() - 1
        assert 2**d == num_states
        self.event_dim, self.latent_dim, self.num_actions, self.observation_dim = d, d + 1, num_actions, d
        self.sigma = sigma
        torch.manual_seed(seed)
        self.made = AutoregressiveRelaxedBernoulli(
            d, d + 1 + num_actions, hidden=hidden, temperature=temperature
        )
        self._fit(transition, initial, fit_steps)
        for p in self.made.parameters():
            p.requires_grad_(False)

    # -------------------------------------------------------- the interface
    def one_hot(self, action: Tensor, batch_shape: torch.Size) -> Tensor:
        return as_one_hot(action, self.num_actions, batch_shape)

    def with_reset_bit(self, bits: Tensor, reset: float = 0.0) -> Tensor:
        return torch.cat([bits, torch.full_like(bits[..., :1], float(reset))], -1)

    def reset_latent(self, batch_shape=EMPTY_SHAPE, *, device=None, dtype=None) -> Tensor:
        z = torch.zeros(*batch_shape, self.latent_dim, dtype=dtype or torch.float32)
        z[..., -1] = 1.0
        return z

    def transition_distribution(self, latent: Tensor, action: Tensor, *, detach_parameters: bool = False):
        action = self.one_hot(action, latent.shape[:-1]).to(latent.dtype)
        return self.made(torch.cat([latent, action], -1), detach_parameters=detach_parameters)

    def observation_distribution(self, latent: Tensor, *, detach_parameters: bool = False) -> Independent:
        mean = 2.0 * latent[..., : self.event_dim] - 1.0
        return Independent(Normal(mean, torch.full_like(mean, self.sigma)), 1)

    # ------------------------------------------------------------ exact side
    def _contexts(self) -> tuple[Tensor, Tensor]:
        """Every (binary state, action) context ``[A, 2^d, ctx]`` and the reset context ``[ctx]``."""
        bits = self.with_reset_bit(all_bits(self.event_dim))
        actions = torch.eye(self.num_actions)
        grid = torch.cat(
            [bits[None].expand(self.num_actions, -1, -1), actions[:, None].expand(-1, len(bits), -1)], -1
        )
        reset = torch.cat([self.reset_latent(), torch.zeros(self.num_actions)])
        return grid, reset

    def _fit(self, transition: Tensor, initial: Tensor, steps: int) -> None:
        grid, reset = self._contexts()
        contexts = torch.cat([grid.reshape(-1, grid.shape[-1]), reset[None]], 0)  # [A*S + 1, ctx]
        targets = torch.cat([transition.reshape(-1, transition.shape[-1]), initial[None]], 0)  # [A*S + 1, S]
        bits = all_bits(self.event_dim)
        optimizer = torch.optim.Adam(self.made.parameters(), lr=1e-2)
        for _ in range(steps):
            log_p = self.made(contexts).log_prob_hard(bits[:, None, :])  # [S', contexts]
            loss = -(targets * log_p.T).sum(-1).mean()
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()

    @torch.no_grad()
    def hard_tables(self) -> tuple[Tensor, Tensor]:
        """The fitted model's zero-temperature ``(transition[a, z, z'], initial[z'])``."""
        grid, reset = self._contexts()
        bits = all_bits(self.event_dim)
        transition = self.made(grid).log_prob_hard(bits[:, None, None, :]).exp().permute(1, 2, 0)
        initial = self.made(reset).log_prob_hard(bits).exp()
        return transition, initial

    @torch.no_grad()
    def likelihood(self, observation: Tensor) -> Tensor:
        """``Ō(o | z)`` for every binary ``z``: ``[*B, 2^d]``."""
        bits = self.with_reset_bit(all_bits(self.event_dim))
        return self.observation_distribution(bits).log_prob(observation.unsqueeze(-2)).exp()

    @torch.no_grad()
    def sample_episodes(self, num_envs: int, steps: int, generator: torch.Generator | None = None):
        """Trajectories: observations ``[B, T+1, d]``, actions ``[B, T]``, beliefs ``[B, T+1, 2^d]``.

        The beliefs are exact.
        """
        transition, initial = self.hard_tables()
        bits = all_bits(self.event_dim)
        state = torch.multinomial(initial.expand(num_envs, -1), 1, generator=generator).squeeze(-1)
        observations, actions, beliefs = [], [], []

        def observe(s: Tensor) -> Tensor:
            return (
                2.0 * bits[s] - 1.0 + self.sigma * torch.randn(num_envs, self.event_dim, generator=generator)
            )

        o = observe(state)
        belief = initial * self.likelihood(o)
        belief = belief / belief.sum(-1, keepdim=True)
        observations.append(o)
        beliefs.append(belief)
        for _ in range(steps):
            a = torch.randint(self.num_actions, (num_envs,), generator=generator)
            state = torch.multinomial(transition[a, state], 1, generator=generator).squeeze(-1)
            o = observe(state)
            predicted = torch.einsum("bz,bzy->by", belief, transition[a])
            belief = predicted * self.likelihood(o)
            belief = belief / belief.sum(-1, keepdim=True)
            observations.append(o)
            actions.append(a)
            beliefs.append(belief)
        return torch.stack(observations, 1), torch.stack(actions, 1), torch.stack(beliefs, 1)


@torch.no_grad()
def roll_sub_beliefs(updater: BeliefUpdater, observations: Tensor, actions: Tensor) -> Tensor:
    """``β_0 = Φ(0, 0, o_0)``, ``β_{t+1} = Φ(β_t, a_t, o_{t+1})``: ``[B, T+1, sub_belief_dim]``."""
    beta = updater.reset(observations[:, 0])
    out = [beta]
    for t in range(actions.shape[1]):
        beta = updater(beta, actions[:, t], observations[:, t + 1])
        out.append(beta)
    return torch.stack(out, 1)


def rollout_tensordict(updater: BeliefUpdater, observations: Tensor, actions: Tensor) -> TensorDict:
    """The ``[B, T]`` tensordict a collector with ``BeliefTransform`` + ``InitTracker`` would give."""
    betas = roll_sub_beliefs(updater, observations, actions)
    num_envs, steps = actions.shape
    is_init = torch.zeros(num_envs, steps, 1, dtype=torch.bool)
    is_init[:, 0] = True
    return TensorDict(
        {
            "sub_belief": betas[:, :-1],
            "observation": observations[:, :-1],
            "action": actions,
            "is_init": is_init,
            "next": {"sub_belief": betas[:, 1:], "observation": observations[:, 1:]},
        },
        batch_size=[num_envs, steps],
    )


@torch.no_grad()
def belief_tv(updater: BeliefUpdater, betas: Tensor, exact: Tensor) -> Tensor:
    """Total variation between the zero-temperature ``b̄(β)`` (enumerated) and the exact beliefs, per row."""
    bits = all_bits(updater.event_dim)
    learned = (
        updater.belief(betas).log_prob_hard(bits.reshape(len(bits), *([1] * (betas.ndim - 1)), -1)).exp()
    )
    learned = learned.movedim(0, -1)
    return 0.5 * (learned - exact).abs().sum(-1)


def train_belief_on_latent_model(
    model: FixedLatentModel,
    steps: int,
    *,
    belief_temperature: float = 0.5,
    num_envs: int = 64,
    horizon: int = 4,
    lr: float = 3e-3,
    seed: int = 0,
    eval_envs: int = 512,
    sub_belief_dim: int = 32,
    hidden: tuple[int, ...] = (64,),
    made_hidden: tuple[int, ...] = (32,),
) -> dict[str, float | list[float]]:
    """Trains a ``BeliefUpdater`` with ``BeliefLoss`` (KL only: P̄, Ō fixed to ``model``) on fresh episodes.

    Returns the mean total variation to the exact posterior on held-out episodes (``tv``, and
    ``tv_by_step`` for t = 0..horizon), before training (``tv_untrained``) and of the prior
    predictive that ignores observations (``tv_prior``), and the trained ``updater``.
    """
    from torchrl_statebelief.objectives import BeliefLoss

    torch.manual_seed(seed)
    d = model.event_dim
    updater = BeliefUpdater(
        model.observation_dim,
        model.num_actions,
        d,
        sub_belief_dim=sub_belief_dim,
        hidden=hidden,
        made_hidden=made_hidden,
        temperature=belief_temperature,
    )
    loss = BeliefLoss(updater, model, reward_coef=0.0, transition_coef=0.0, num_previous_samples=16)
    optimizer = torch.optim.Adam(updater.parameters(), lr=lr)
    generator = torch.Generator().manual_seed(10_000 + seed)
    eval_obs, eval_actions, exact = model.sample_episodes(eval_envs, horizon, generator)

    def tv() -> Tensor:
        return belief_tv(updater, roll_sub_beliefs(updater, eval_obs, eval_actions), exact).mean(0)

    untrained = tv().mean().item()
    transition, initial = model.hard_tables()
    prior = [initial.expand(eval_envs, -1)]
    for t in range(horizon):
        prior.append(torch.einsum("bz,bzy->by", prior[-1], transition[eval_actions[:, t]]))
    tv_prior = (0.5 * (torch.stack(prior, 1) - exact).abs().sum(-1)).mean().item()
    kl = float("nan")
    for _ in range(steps):
        observations, actions, _ = model.sample_episodes(num_envs, horizon, generator)
        out = loss(rollout_tensordict(updater, observations, actions))
        optimizer.zero_grad()
        out["loss_belief"].backward()
        optimizer.step()
        kl = out["belief_kl"].item()
    by_step = tv()
    return {
        "tv": by_step.mean().item(),
        "tv_by_step": by_step.tolist(),
        "tv_untrained": untrained,
        "tv_prior": tv_prior,
        "belief_kl": kl,
        "updater": updater,
    }
