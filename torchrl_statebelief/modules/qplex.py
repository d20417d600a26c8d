"""QPLEX's duplex dueling mixer [QPLEX], as the authors' SMAC configuration builds it.

For per-agent values ``Q_i(τ_i, a_i)`` and their greedy values ``max_a Q_i(τ_i, a)`` (legal actions only),
:class:`QPLEXMixer` computes

* the **transformation** ``Q_i' = w_i(s) Q_i + b(s) / n``, ``V_i' = w_i(s) max Q_i + b(s) / n``: the positive
  weights ``w_i(s) = Σ_h softmax_i(q_h(s) · k_h(u_i) / √d)`` come from multi-head dot-product attention
  between a query of the state and a key of each agent's own state features ``u_i`` (the authors' Qatten
  weights), ``b(s)`` from a small network of the state;
* the **duplex dueling** ``Q_tot = Σ_i Q_i' + Σ_i (λ_i(s, a) − 1) · sg(Q_i' − V_i')`` (``sg``: stop-gradient),
  that is ``V_tot + Σ_i λ_i A_i'`` with ``V_tot = Σ_i V_i'``, where the advantage weights
  ``λ_i(s, a) = Σ_k |v_k(s)| σ(φ_{k,i}(s)) σ(ψ_{k,i}(s, a)) > 0`` are the paper's "scalable multi-head
  attention" over the state and the one-hot joint action ``a``.

Since every ``A_i' ≤ 0`` with equality at the greedy action and every ``λ_i > 0``, the individual greedy
actions maximise ``Q_tot`` (the IGM principle). The stop-gradient follows the authors' code: the advantage
term trains ``λ`` only, the first term trains the agents' values and the transformation.

The mixer also returns the attention-logit penalty of the authors' code,
``c · Σ_h mean_i (q_h · k_h(u_i))²`` (``c = 0.001``), added to the TD loss. The loss averages it over the
valid steps at ``t``; the authors' learner averages it over the whole padded batch, which also holds each
episode's final state (on padded batches theirs is about 0.7–0.8× ours).

Defaults are the authors' SMAC configuration [QPLEX code, qplex_qatten_sc2.yaml] (mixer ``dmaq_qatten``),
whose parameter counts on SMAC's sizes are those of [Thesis Table 3.3] (``python -m bench.lan_learning
--params-only``). The mixer reads the state and the agents' values only; the loss
(:class:`~torchrl_statebelief.objectives.value_decomposition.ValueDecompositionLoss`) supplies the greedy
values and the joint action.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from torchrl_statebelief.modules.common import positive_int
from torchrl_statebelief.modules.lan import AgentLinear

__all__ = ["QPLEXMixer"]


class _HeadMLPs(nn.Module):
    """``heads`` independent MLPs of one shared input ``[..., in] → [..., heads, out]`` (ReLU between
    ``layers`` linear layers of width ``hidden``), each layer initialised like ``nn.Linear``."""

    def __init__(
        self, in_features: int, out_features: int, heads: int, *, hidden: int, layers: int, last_bias: bool
    ) -> None:
        super().__init__()
        self.heads = heads
        widths = [in_features] + [hidden] * (layers - 1) + [out_features]
        # the first layer reads the shared input: one nn.Linear for all heads (same count as one per head)
        self.first = nn.Linear(in_features, heads * widths[1], bias=layers > 1 or last_bias)
        self.rest = nn.ModuleList(
            AgentLinear(widths[i], widths[i + 1], heads, share_params=False, bias=i + 1 < layers or last_bias)
            for i in range(1, layers)
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = self.first(x).unflatten(-1, (self.heads, -1))
        for layer in self.rest:
            x = layer(torch.relu(x))
        return x


class QPLEXMixer(nn.Module):
    """QPLEX's mixer: ``(Q_i, max Q_i, one-hot joint action, state) → (Q_tot, attention penalty)``.

    Args:
        n_agents: number of agents ``n``.
        n_actions: actions per agent ``A``.
        state_size: features of the state ``S``.
        agent_features: the state features that describe each agent, read by the attention keys: an ``int``
            ``F`` (the state starts with ``n`` blocks of ``F`` features, agent by agent, as in SMAC,
            MicroBattle and SMAX) or an index tensor ``[n, F]`` into the state.

    Keyword Args:
        embed_dim: attention width ``d``. Defaults to 32 (``mixing_embed_dim``).
        hypernet_embed: hidden width of the attention queries. Defaults to 64.
        attention_heads: attention heads of the transformation. Defaults to 4 (``n_head``).
        lambda_heads: heads of the advantage weights. Defaults to 4 (``num_kernel``).
        lambda_layers: linear layers of each λ head network, 1 to 3. Defaults to 1
            (``adv_hypernet_layers``).
        lambda_embed: hidden width of the λ head networks when ``lambda_layers > 1``. Defaults to 64.
        attention_penalty: weight ``c`` of the attention-logit penalty. Defaults to 0.001
            (``attend_reg_coef``).
        device: where the parameters live.

    Examples:
        >>> mixer = QPLEXMixer(3, 5, 20, agent_features=4)
        >>> q = torch.randn(8, 3)
        >>> joint = torch.nn.functional.one_hot(torch.randint(5, (8, 3)), 5).float()
        >>> q_tot, penalty = mixer(q, q + 1.0, joint, torch.randn(8, 20))
        >>> q_tot.shape, penalty.shape
        (torch.Size([8, 1]), torch.Size([8, 1]))
    """

    def __init__(
        self,
        n_agents: int,
        n_actions: int,
        state_size: int,
        agent_features: int | torch.Tensor,
        *,
        embed_dim: int = 32,
        hypernet_embed: int = 64,
        attention_heads: int = 4,
        lambda_heads: int = 4,
        lambda_layers: int = 1,
        lambda_embed: int = 64,
        attention_penalty: float = 1e-3,
        device: torch.device | str | None = None,
    ) -> None:
        super().__init__()
        n, a, s = (
            positive_int(k, v)
            for k, v in (("n_agents", n_agents), ("n_actions", n_actions), ("state_size", state_size))
        )
        if lambda_layers not in (1, 2, 3):
            raise ValueError(
                f"lambda_layers must be 1, 2 or 3 (the authors' options); got {lambda_layers!r}."
            )
        if not attention_penalty >= 0.0:
            raise ValueError(f"attention_penalty must be >= 0; got {attention_penalty!r}.")
        index = self._agent_index(agent_features, n, s)
        self.n_agents, self.n_actions, self.state_size = n, a, s
        heads = positive_int("attention_heads", attention_heads)
        self.embed_dim, self.attention_heads = positive_int("embed_dim", embed_dim), heads
        self.attention_penalty = float(attention_penalty)
        self.register_buffer("agent_index", index.to(device), persistent=False)
        self.queries = _HeadMLPs(
            s,
            self.embed_dim,
            heads,
            hidden=positive_int("hypernet_embed", hypernet_embed),
            layers=2,
            last_bias=False,
        )
        self.keys = nn.Linear(index.shape[-1], heads * self.embed_dim, bias=False)  # one per head
        self.state_bias = nn.Sequential(nn.Linear(s, self.embed_dim), nn.ReLU(), nn.Linear(self.embed_dim, 1))
        kernels, width = (
            positive_int("lambda_heads", lambda_heads),
            positive_int("lambda_embed", lambda_embed),
        )
        self.lambda_key = _HeadMLPs(s, 1, kernels, hidden=width, layers=lambda_layers, last_bias=True)
        self.lambda_agents = _HeadMLPs(s, n, kernels, hidden=width, layers=lambda_layers, last_bias=True)
        self.lambda_action = _HeadMLPs(
            s + n * a, n, kernels, hidden=width, layers=lambda_layers, last_bias=True
        )
        self.to(device)

    @staticmethod
    def _agent_index(agent_features: int | torch.Tensor, n_agents: int, state_size: int) -> torch.Tensor:
        if isinstance(agent_features, torch.Tensor):
            index = agent_features.to(torch.long)
            if index.ndim != 2 or index.shape[0] != n_agents:
                raise ValueError(
                    f"agent_features must be an index tensor [n_agents={n_agents}, F]; got shape "
                    f"{tuple(index.shape)}."
                )
        else:
            features = positive_int("agent_features", agent_features)
            index = torch.arange(n_agents * features).view(n_agents, features)
        if index.numel() == 0 or index.min() < 0 or index.max() >= state_size:
            raise ValueError(f"agent_features must index the state's {state_size} features.")
        return index

    def transformation(self, state: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """``(w [*B, n], b [*B, 1], attention logits [*B, heads, n])`` of the state ``[*B, S]``."""
        units = state[..., self.agent_index]  # [*B, n, F]
        keys = self.keys(units).unflatten(-1, (self.attention_heads, self.embed_dim))  # [*B, n, H, d]
        queries = self.queries(state)  # [*B, H, d]
        logits = torch.einsum("...hd,...nhd->...hn", queries, keys)
        weights = torch.softmax(logits / math.sqrt(self.embed_dim), dim=-1).sum(-2) + 1e-10
        return weights, self.state_bias(state), logits

    def advantage_weights(self, state: torch.Tensor, joint_action: torch.Tensor) -> torch.Tensor:
        """``λ [*B, n] > 0`` of the state ``[*B, S]`` and the one-hot joint action ``[*B, n, A]``."""
        state_action = torch.cat([state, joint_action.flatten(-2).to(state.dtype)], -1)
        key = self.lambda_key(state).abs() + 1e-10  # [*B, K, 1]
        return (
            key * torch.sigmoid(self.lambda_agents(state)) * torch.sigmoid(self.lambda_action(state_action))
        ).sum(-2)

    def forward(
        self,
        agent_values: torch.Tensor,
        greedy_values: torch.Tensor,
        joint_action: torch.Tensor,
        state: torch.Tensor,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Mixes ``Q_i [*B, n]`` (or ``[*B, n, 1]``) with their greedy values, the joint action and the state.

        Returns:
            ``Q_tot [*B, 1]`` and the attention penalty ``[*B, 1]``.
        """
        agent_values = self._per_agent(agent_values, "agent_values")
        greedy_values = self._per_agent(greedy_values, "greedy_values")
        if joint_action.shape[-2:] != (self.n_agents, self.n_actions):
            raise ValueError(
                f"QPLEXMixer: the joint action must be one-hot [*B, {self.n_agents}, {self.n_actions}]; got "
                f"shape {tuple(joint_action.shape)}."
            )
        if state.shape[-1] != self.state_size:
            raise ValueError(
                f"QPLEXMixer: the state has {state.shape[-1]} features, expected {self.state_size}."
            )
        weights, bias, logits = self.transformation(state)
        advantages = (weights * (agent_values - greedy_values)).detach()
        lambdas = self.advantage_weights(state, joint_action)
        q_tot = (weights * agent_values).sum(-1, keepdim=True) + bias
        q_tot = q_tot + ((lambdas - 1.0) * advantages).sum(-1, keepdim=True)
        penalty = self.attention_penalty * logits.square().mean(-1).sum(-1, keepdim=True)
        return q_tot, penalty

    def _per_agent(self, values: torch.Tensor, name: str) -> torch.Tensor:
        if values.shape[-1] == 1 and values.ndim >= 2 and values.shape[-2] == self.n_agents:
            values = values.squeeze(-1)
        if values.shape[-1] != self.n_agents:
            raise ValueError(
                f"QPLEXMixer: {name} must be [*B, {self.n_agents}] (or [*B, {self.n_agents}, 1]); got shape "
                f"{tuple(values.shape)}."
            )
        return values
