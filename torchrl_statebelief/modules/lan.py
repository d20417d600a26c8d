"""LAN's networks (thesis §3.5): recurrent local advantages and a permutation-invariant centralized value.

* :class:`LocalAdvantageNetwork` — per agent ``[o_i, a_i^{t-1} one-hot, id_i one-hot] → FC(64) → ReLU →
  GRU(64) → Linear → A_i(h_i, ·)``, written to ``("agents", "advantage")`` ``[*B, n_agents, n_actions]``.
  Weights are shared across agents by default (the agent id keeps policies individual). The same
  network, with ``out_key=("agents", "action_value")``, is the agent network of the IQL / VDN / QMIX
  baselines, and with ``state_size=...`` the "IQL (no fog)" agent that also reads the root ``"state"``.
* :class:`CentralizedValue` — ``V(s, τ) = f([Σ_i φ([τ_i, o_i, a_i^{t-1}, id_i]), s])`` with one shared
  128-unit embedding φ, a sum over agents and two 128-unit layers f, written to ``"state_value"``
  ``[*B, 1]``. Its parameter count does not depend on the number of agents beyond the input sizes.
* :class:`PreviousActionRecorder` — the policy's last module during collection: it writes the chosen
  action, one-hot, to ``("next", "agents", "prev_action")`` so that the next step's input carries it
  (zeros after a reset, through :meth:`LocalAdvantageNetwork.make_tensordict_primer`).
* :func:`make_greedy_policy` — advantage network → masked greedy action → ε-greedy over the legal
  actions → previous-action recorder, the collection policy of LAN and the baselines.

Keys (defaults; every class takes its own): ``("agents", "observation")``, ``("agents", "prev_action")``
(float one-hot ``[*B, n_agents, n_actions]``), ``("agents", "hidden")`` (the carried GRU state
``[*B, n_agents, 64]``), ``"is_init"``, ``("agents", "history")`` (τ_i^t, read by the centralized
value), ``("agents", "advantage")``, ``"state"``, ``"state_value"``.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase, TensorDictSequential
from tensordict.utils import NestedKey
from torch import nn
from torchrl.data import Composite, TensorSpec

from torchrl_statebelief import keys
from torchrl_statebelief.modules.common import positive_int
from torchrl_statebelief.modules.multi_agent_gru import (
    AGENT_HIDDEN,
    AGENT_HISTORY,
    MultiAgentGRU,
    agent_primer,
    set_with_groups,
)

__all__ = [
    "AGENT_EMBEDDING",
    "AGENT_PREV_ACTION",
    "AgentInputEncoder",
    "AgentLinear",
    "CentralizedValue",
    "LegalActionCheck",
    "LocalAdvantageNetwork",
    "PreviousActionRecorder",
    "count_parameters",
    "make_greedy_policy",
]

AGENT_PREV_ACTION = (keys.AGENTS, "prev_action")
"""Default key of the previous action, one-hot float ``[*B, n_agents, n_actions]`` (zeros at t = 0)."""
AGENT_EMBEDDING = (keys.AGENTS, "embedding")
"""Default key of the FC(64) features the GRU reads."""


def _key(key: NestedKey) -> NestedKey:
    return tuple(key) if isinstance(key, list) else key


def _get(tensordict: TensorDictBase, key: NestedKey, owner: str) -> torch.Tensor:
    value = tensordict.get(key, None)
    if value is None:
        raise KeyError(f"{owner}: the entry {key!r} is missing from the tensordict.")
    return value


def _agent_ids(reference: torch.Tensor, n_agents: int) -> torch.Tensor:
    """One-hot agent ids ``[*B, n_agents, n_agents]`` matching ``reference [*B, n_agents, ...]``."""
    eye = torch.eye(n_agents, dtype=reference.dtype, device=reference.device)
    return eye.expand(*reference.shape[:-2], n_agents, n_agents)


class AgentLinear(nn.Module):
    """A linear layer applied to every agent ``[..., n_agents, in] → [..., n_agents, out]``.

    ``share_params=True`` is one ``nn.Linear`` for all agents (same parameter names and shapes);
    ``False`` gives each agent its own weights ``[n_agents, out, in]`` (initialised like ``nn.Linear``).
    ``bias=False`` drops the bias (as ``nn.Linear``'s).

    Examples:
        >>> layer = AgentLinear(4, 2, n_agents=3, share_params=False)
        >>> layer(torch.randn(5, 3, 4)).shape, layer.weight.shape
        (torch.Size([5, 3, 2]), torch.Size([3, 2, 4]))
    """

    def __init__(
        self,
        in_features: int,
        out_features: int,
        n_agents: int,
        *,
        share_params: bool = True,
        bias: bool = True,
        device: torch.device | str | None = None,
    ) -> None:
        super().__init__()
        self.share_params, self.n_agents = bool(share_params), n_agents
        self.in_features, self.out_features = in_features, out_features
        layers = [
            nn.Linear(in_features, out_features, bias=bias, device=device)
            for _ in range(1 if share_params else n_agents)
        ]
        stack = (lambda tensors: tensors[0].clone()) if self.share_params else torch.stack
        # share_params: the parameters of an nn.Linear, under the same names
        self.weight = nn.Parameter(stack([layer.weight.detach() for layer in layers]))
        self.register_parameter(
            "bias", nn.Parameter(stack([layer.bias.detach() for layer in layers])) if bias else None
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.share_params:
            return nn.functional.linear(x, self.weight, self.bias)
        out = torch.einsum("...ni,noi->...no", x, self.weight)
        return out if self.bias is None else out + self.bias


class AgentInputEncoder(TensorDictModuleBase):
    """``[o_i, a_i^{t-1}, id_i (, s)] → Linear → ReLU``, per agent, with shared weights.

    Args:
        observation_size: per-agent observation features.
        n_actions: actions per agent (size of the previous-action one-hot).
        n_agents: number of agents (size of the agent-id one-hot).

    Keyword Args:
        hidden_size: output features. Defaults to 64.
        share_params: one weight matrix for all agents (default) or one per agent.
        state_size: features of the root state concatenated to every agent's input ("no fog");
            ``None`` (default) leaves the state out.
        observation_key, prev_action_key, state_key, out_key: the entries read and written.
        device: where the parameters live.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> enc = AgentInputEncoder(6, 4, n_agents=2, hidden_size=8)
        >>> td = TensorDict({("agents", "observation"): torch.randn(3, 2, 6),
        ...                  ("agents", "prev_action"): torch.zeros(3, 2, 4)}, batch_size=[3])
        >>> enc(td)["agents", "embedding"].shape
        torch.Size([3, 2, 8])
    """

    def __init__(
        self,
        observation_size: int,
        n_actions: int,
        n_agents: int,
        *,
        hidden_size: int = 64,
        share_params: bool = True,
        state_size: int | None = None,
        observation_key: NestedKey = keys.AGENT_OBSERVATION,
        prev_action_key: NestedKey = AGENT_PREV_ACTION,
        state_key: NestedKey = keys.STATE,
        out_key: NestedKey = AGENT_EMBEDDING,
        device: torch.device | str | None = None,
    ) -> None:
        super().__init__()
        self.observation_size = positive_int("observation_size", observation_size)
        self.n_actions = positive_int("n_actions", n_actions)
        self.n_agents = positive_int("n_agents", n_agents)
        self.state_size = None if state_size is None else positive_int("state_size", state_size)
        self.observation_key, self.prev_action_key = _key(observation_key), _key(prev_action_key)
        self.state_key = _key(state_key)
        in_keys = [self.observation_key, self.prev_action_key]
        if self.state_size is not None:
            in_keys.append(self.state_key)
        self.in_keys = in_keys
        self.out_keys = [_key(out_key)]
        in_features = self.observation_size + self.n_actions + self.n_agents + (self.state_size or 0)
        self.linear = AgentLinear(
            in_features,
            positive_int("hidden_size", hidden_size),
            self.n_agents,
            share_params=share_params,
            device=device,
        )

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        obs = _get(tensordict, self.observation_key, type(self).__name__)
        prev = _get(tensordict, self.prev_action_key, type(self).__name__)
        if obs.shape[-2:] != (self.n_agents, self.observation_size):
            raise ValueError(
                f"{type(self).__name__}: {self.observation_key!r} must end with "
                f"(n_agents={self.n_agents}, {self.observation_size}); got {tuple(obs.shape)}."
            )
        prev = prev.to(obs.dtype)
        state = None
        if self.state_size is not None:
            state = _get(tensordict, self.state_key, type(self).__name__).to(obs.dtype)
        if self.linear.share_params:
            # W [o, a, id, s] without materialising the concatenation: the id one-hot selects a
            # per-agent bias, and the state's product is computed once per step, not per agent
            weight, o, a, n = self.linear.weight, self.observation_size, self.n_actions, self.n_agents
            per_agent_bias = weight[:, o + a : o + a + n].t() + self.linear.bias
            features = nn.functional.linear(
                torch.cat([obs, prev], dim=-1), weight[:, : o + a], per_agent_bias
            )
            if state is not None:
                features = features + nn.functional.linear(state, weight[:, o + a + n :]).unsqueeze(-2)
        else:
            parts = [obs, prev, _agent_ids(obs, self.n_agents)]
            if state is not None:
                parts.append(state.unsqueeze(-2).expand(*state.shape[:-1], self.n_agents, state.shape[-1]))
            features = self.linear(torch.cat(parts, dim=-1))
        tensordict.set(self.out_keys[0], torch.relu(features))
        return tensordict


class _AgentHead(TensorDictModuleBase):
    def __init__(
        self,
        hidden_size: int,
        n_actions: int,
        n_agents: int,
        in_key: NestedKey,
        out_key: NestedKey,
        share_params: bool,
        device,
    ) -> None:
        super().__init__()
        self.in_keys, self.out_keys = [_key(in_key)], [_key(out_key)]
        self.linear = AgentLinear(hidden_size, n_actions, n_agents, share_params=share_params, device=device)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        tensordict.set(self.out_keys[0], self.linear(tensordict.get(self.in_keys[0])))
        return tensordict


class LocalAdvantageNetwork(TensorDictSequential):
    """LAN's local advantage network: per agent FC(64) → GRU(64) → advantages (thesis Eq. 3.15).

    Inputs per agent: the observation, the previous action one-hot (zeros at ``t = 0``) and the
    agent-id one-hot (plus the root state with ``state_size``, the "IQL (no fog)" ablation). The GRU
    is a :class:`~torchrl_statebelief.modules.multi_agent_gru.MultiAgentGRU`: one step per call in
    collection (hidden state carried under ``("agents", "hidden")``, reset on ``"is_init"``), and a
    whole sequence ``[*B, T, n_agents, ...]`` inside ``set_recurrent_mode(True)`` (which every TorchRL
    loss sets), unrolled from zeros at each episode start.

    Args:
        observation_size: per-agent observation features.
        n_actions: actions per agent.
        n_agents: number of agents.

    Keyword Args:
        hidden_size: width of the FC layer and of the GRU. Defaults to 64.
        share_params: one set of weights for all agents (default) or one per agent (input layer,
            GRU and output layer; the agent id stays in the input either way).
        state_size: concatenate the root ``state_key`` entry (this many features) to every agent's
            input. ``None`` (default): agents see only their observation.
        observation_key, prev_action_key, state_key, hidden_key, history_key: the entries read
            (``hidden_key`` is also written under ``"next"``; ``history_key`` receives τ_i^t).
        out_key: where the per-agent outputs go. Defaults to ``("agents", "advantage")``; the
            value-decomposition baselines use ``("agents", "action_value")``.
        device: where the parameters live.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> net = LocalAdvantageNetwork(observation_size=6, n_actions=4, n_agents=3)
        >>> td = TensorDict({("agents", "observation"): torch.randn(2, 3, 6),
        ...                  ("agents", "prev_action"): torch.zeros(2, 3, 4),
        ...                  "is_init": torch.ones(2, 1, dtype=torch.bool)}, batch_size=[2])
        >>> out = net(td)
        >>> out["agents", "advantage"].shape, out["next", "agents", "hidden"].shape
        (torch.Size([2, 3, 4]), torch.Size([2, 3, 64]))
    """

    # torchrl.modules.utils.get_primers_from_module takes this network's primer (hidden state and previous
    # action) without descending into the GRU, whose primer it already holds
    _owns_tensordict_primers = True

    def __init__(
        self,
        observation_size: int,
        n_actions: int,
        n_agents: int,
        *,
        hidden_size: int = 64,
        share_params: bool = True,
        state_size: int | None = None,
        observation_key: NestedKey = keys.AGENT_OBSERVATION,
        prev_action_key: NestedKey = AGENT_PREV_ACTION,
        state_key: NestedKey = keys.STATE,
        hidden_key: NestedKey = AGENT_HIDDEN,
        history_key: NestedKey = AGENT_HISTORY,
        out_key: NestedKey = keys.AGENT_ADVANTAGE,
        device: torch.device | str | None = None,
    ) -> None:
        hidden_size = positive_int("hidden_size", hidden_size)
        hidden_key = _key(hidden_key)
        embedding_key = (keys.AGENTS, "embedding")
        encoder = AgentInputEncoder(
            observation_size,
            n_actions,
            n_agents,
            hidden_size=hidden_size,
            share_params=share_params,
            state_size=state_size,
            observation_key=observation_key,
            prev_action_key=prev_action_key,
            state_key=state_key,
            out_key=embedding_key,
            device=device,
        )
        gru = MultiAgentGRU(
            hidden_size,
            hidden_size,
            n_agents,
            share_params=share_params,
            in_keys=[embedding_key, hidden_key, keys.IS_INIT],
            out_keys=[_key(history_key), keys.next_key(hidden_key)],
            device=device,
        )
        head = _AgentHead(hidden_size, n_actions, n_agents, history_key, out_key, share_params, device)
        super().__init__(encoder, gru, head)
        self.observation_size, self.n_actions, self.n_agents = observation_size, n_actions, n_agents
        self.hidden_size = hidden_size
        self.prev_action_key, self.hidden_key = _key(prev_action_key), hidden_key
        self.history_key, self.out_key = _key(history_key), _key(out_key)

    @property
    def gru(self) -> MultiAgentGRU:
        """The :class:`MultiAgentGRU` inside."""
        return self.module[1]

    def make_tensordict_primer(self, *, reset_key: NestedKey | None = None):
        """A :class:`~torchrl.envs.TensorDictPrimer` for the carried hidden state and previous action.

        Append it (after an :class:`~torchrl.envs.InitTracker`) to the env the policy collects from. An env
        with several reset entries (TorchRL's ``PettingZooWrapper``) needs ``reset_key="_reset"``.

        Examples:
            >>> net = LocalAdvantageNetwork(6, 4, n_agents=3)
            >>> sorted(map(str, net.make_tensordict_primer().primers.keys(True, True)))
            ["('agents', 'hidden')", "('agents', 'prev_action')"]
        """
        return agent_primer(
            {
                self.hidden_key: (self.n_agents, self.hidden_size),
                self.prev_action_key: (self.n_agents, self.n_actions),
            },
            self.n_agents,
            reset_key=reset_key,
        )


class CentralizedValue(TensorDictModuleBase):
    """LAN's centralized value ``V(s, τ) = f([Σ_i φ(τ̃_i), s])`` (thesis Eqs. 3.16–3.19).

    ``τ̃_i = [τ_i, o_i, a_i^{t-1}, id_i]`` is embedded by one shared layer φ (128, ReLU), summed over
    agents (permutation invariant), concatenated with the state and passed through two layers of 128
    (ReLU) and a linear output. Used only in training: the privileged ``"state"`` never reaches a
    deployed policy.

    Args:
        history_size: size of τ_i (the advantage network's GRU width).
        observation_size: per-agent observation features.
        n_actions: actions per agent.
        n_agents: number of agents.
        state_size: features of the state.

    Keyword Args:
        hidden_size: width of φ and f. Defaults to 128.
        history_key, observation_key, prev_action_key, state_key: the entries read.
        out_key: where the value goes. Defaults to ``"state_value"``.
        device: where the parameters live.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> value = CentralizedValue(64, 6, 4, n_agents=3, state_size=10)
        >>> td = TensorDict({("agents", "history"): torch.randn(5, 3, 64),
        ...                  ("agents", "observation"): torch.randn(5, 3, 6),
        ...                  ("agents", "prev_action"): torch.zeros(5, 3, 4),
        ...                  "state": torch.randn(5, 10)}, batch_size=[5])
        >>> value(td)["state_value"].shape
        torch.Size([5, 1])
        >>> sum(p.numel() for p in value.parameters())   # independent of n_agents but for the id one-hot
        44417
    """

    def __init__(
        self,
        history_size: int,
        observation_size: int,
        n_actions: int,
        n_agents: int,
        state_size: int,
        *,
        hidden_size: int = 128,
        history_key: NestedKey = AGENT_HISTORY,
        observation_key: NestedKey = keys.AGENT_OBSERVATION,
        prev_action_key: NestedKey = AGENT_PREV_ACTION,
        state_key: NestedKey = keys.STATE,
        out_key: NestedKey = keys.STATE_VALUE,
        device: torch.device | str | None = None,
    ) -> None:
        super().__init__()
        self.history_size = positive_int("history_size", history_size)
        self.observation_size = positive_int("observation_size", observation_size)
        self.n_actions = positive_int("n_actions", n_actions)
        self.n_agents = positive_int("n_agents", n_agents)
        self.state_size = positive_int("state_size", state_size)
        hidden_size = positive_int("hidden_size", hidden_size)
        self.in_keys = [_key(history_key), _key(observation_key), _key(prev_action_key), _key(state_key)]
        self.out_keys = [_key(out_key)]
        agent_features = self.history_size + self.observation_size + self.n_actions + self.n_agents
        self.embedding = nn.Linear(agent_features, hidden_size, device=device)
        self.head = nn.Sequential(
            nn.Linear(hidden_size + self.state_size, hidden_size, device=device),
            nn.ReLU(),
            nn.Linear(hidden_size, hidden_size, device=device),
            nn.ReLU(),
            nn.Linear(hidden_size, 1, device=device),
        )

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        name = type(self).__name__
        history, obs, prev, state = (_get(tensordict, key, name) for key in self.in_keys)
        if history.shape[-2] != self.n_agents:
            raise ValueError(
                f"{name}: {self.in_keys[0]!r} must have n_agents={self.n_agents} agents; "
                f"got {tuple(history.shape)}."
            )
        # φ([τ_i, o_i, a_i, id_i]) without materialising the concatenation: the id one-hot selects a
        # per-agent bias, and the gradient w.r.t. the inputs is computed for τ_i only
        weight, bias = self.embedding.weight, self.embedding.bias
        h, o, a = self.history_size, self.observation_size, self.n_actions
        per_agent_bias = weight[:, h + o + a :].t() + bias  # [n_agents, hidden]
        local = torch.cat([obs.to(history.dtype), prev.to(history.dtype)], dim=-1)
        embedded = nn.functional.linear(local, weight[:, h : h + o + a], per_agent_bias)
        # in place: linear's backward does not read its output, and this saves a copy of the largest
        # activation
        embedded.view(-1, embedded.shape[-1]).addmm_(history.reshape(-1, h), weight[:, :h].t())
        joint = torch.relu(embedded).sum(dim=-2)
        tensordict.set(self.out_keys[0], self.head(torch.cat([joint, state.to(joint.dtype)], dim=-1)))
        return tensordict


class LegalActionCheck(TensorDictModuleBase):
    """Refuses an action mask that leaves an agent without a legal action (the greedy choice and the ε-greedy
    draw would otherwise be undefined: action 0, or torch's "invalid multinomial distribution").

    Args:
        action_mask_key: the bool mask ``[*B, n_agents, n_actions]``.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> check = LegalActionCheck(("agents", "action_mask"))
        >>> td = TensorDict({("agents", "action_mask"): torch.tensor([[[True, False], [False, False]]])}, [1])
        >>> try:
        ...     check(td)
        ... except ValueError as error:
        ...     print(str(error)[:71])
        ('agents', 'action_mask') leaves 1 agent(s) with no legal action (first
    """

    def __init__(self, action_mask_key: NestedKey) -> None:
        super().__init__()
        self.in_keys = [_key(action_mask_key)]
        self.out_keys = []

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        key = self.in_keys[0]
        stuck = ~_get(tensordict, key, type(self).__name__).any(-1)
        if bool(stuck.any()):
            first = tuple(int(i) for i in stuck.nonzero()[0])
            raise ValueError(
                f"{key!r} leaves {int(stuck.sum())} agent(s) with no legal action (first at index {first}); "
                "every agent needs one (an env marks a dead agent's no-op legal, as SMAC does)."
            )
        return tensordict


class PreviousActionRecorder(TensorDictModuleBase):
    """Writes the chosen action, one-hot, to ``("next", <prev_action_key>)`` during collection.

    Put it last in the collection policy; ``step_mdp`` then carries the entry to the next step, where
    :class:`LocalAdvantageNetwork` reads it as the previous action.

    Args:
        n_actions: actions per agent.

    Keyword Args:
        action_key: the action written by the policy. Defaults to ``("agents", "action")``.
        prev_action_key: the previous-action entry (written under ``"next"``).
        one_hot_actions: the action entry is already one-hot (``action_space="one_hot"``).

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> td = TensorDict({("agents", "action"): torch.tensor([[2, 0]])}, batch_size=[1])
        >>> PreviousActionRecorder(3)(td)["next", "agents", "prev_action"]
        tensor([[[0., 0., 1.],
                 [1., 0., 0.]]])
    """

    def __init__(
        self,
        n_actions: int,
        *,
        action_key: NestedKey = keys.AGENT_ACTION,
        prev_action_key: NestedKey = AGENT_PREV_ACTION,
        one_hot_actions: bool = False,
    ) -> None:
        super().__init__()
        self.n_actions = positive_int("n_actions", n_actions)
        self.one_hot_actions = bool(one_hot_actions)
        self.in_keys = [_key(action_key)]
        self.out_keys = [keys.next_key(_key(prev_action_key))]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = _get(tensordict, self.in_keys[0], type(self).__name__)
        if self.one_hot_actions:
            one_hot = action.to(torch.float32)
        else:
            one_hot = nn.functional.one_hot(action.long(), self.n_actions).to(torch.float32)
        set_with_groups(tensordict, self.out_keys[0], one_hot)
        return tensordict


def make_greedy_policy(
    network: TensorDictModuleBase,
    action_spec: TensorSpec,
    *,
    n_actions: int,
    value_key: NestedKey = keys.AGENT_ADVANTAGE,
    action_key: NestedKey = keys.AGENT_ACTION,
    action_mask_key: NestedKey | None = keys.AGENT_ACTION_MASK,
    prev_action_key: NestedKey = AGENT_PREV_ACTION,
    eps_init: float = 1.0,
    eps_end: float = 0.05,
    annealing_num_steps: int = 50_000,
) -> tuple[TensorDictSequential, TensorDictModuleBase]:
    """The collection policy: network → greedy legal action → ε-greedy → previous-action recorder.

    The greedy action maximises ``value_key`` over the legal actions (``action_mask_key``; a mask that
    leaves an agent none is refused with a ``ValueError``, :class:`LegalActionCheck`); with
    probability ε (per agent, annealed linearly from ``eps_init`` to ``eps_end`` over
    ``annealing_num_steps`` frames by ``egreedy.step(frames)``) a uniformly random legal action
    replaces it. Under ``set_exploration_type(ExplorationType.DETERMINISTIC)`` the policy is greedy.

    Args:
        network: writes ``value_key`` ``[*B, n_agents, n_actions]`` (e.g. a :class:`LocalAdvantageNetwork`).
        action_spec: the env's full action spec (``env.full_action_spec``, a ``Composite`` holding the
            categorical ``action_key``).

    Keyword Args:
        n_actions: actions per agent.
        value_key, action_key, action_mask_key, prev_action_key: entries read and written.
        eps_init, eps_end, annealing_num_steps: the ε schedule (Table 3.2: 1 → 0.05 over 50k steps).

    Returns:
        ``(policy, egreedy)``: call ``egreedy.step(frames)`` after each collected batch.

    Examples:
        >>> from torchrl.envs import InitTracker, TransformedEnv
        >>> from torchrl_statebelief.envs import CheckersEnv
        >>> base = CheckersEnv(num_envs=2, seed=0)
        >>> net = LocalAdvantageNetwork(base.OBSERVATION_SIZE, base.NUM_ACTIONS, base.n_agents)
        >>> env = TransformedEnv(base, InitTracker()).append_transform(net.make_tensordict_primer())
        >>> policy, egreedy = make_greedy_policy(net, env.full_action_spec, n_actions=5)
        >>> env.rollout(3, policy)["agents", "action"].shape
        torch.Size([2, 3, 2])
    """
    from torchrl.modules import EGreedyModule, QValueModule

    value_key, action_key = _key(value_key), _key(action_key)
    chosen_key = (
        (*value_key[:-1], "chosen_" + value_key[-1])
        if isinstance(value_key, tuple)
        else "chosen_" + value_key
    )
    greedy = QValueModule(
        action_value_key=value_key,
        action_mask_key=action_mask_key,
        out_keys=[action_key, value_key, chosen_key],
        action_space="categorical",
    )
    if not isinstance(action_spec, Composite):
        raise TypeError(
            "make_greedy_policy needs the env's full action spec (a Composite such as env.full_action_spec), "
            f"so that collectors keep the agent dimension; got {type(action_spec).__name__}."
        )
    egreedy = EGreedyModule(
        action_spec.clone(),
        eps_init=float(eps_init),
        eps_end=float(eps_end),
        annealing_num_steps=int(annealing_num_steps),
        action_key=action_key,
        action_mask_key=action_mask_key,
    )
    recorder = PreviousActionRecorder(n_actions, action_key=action_key, prev_action_key=prev_action_key)
    checks = [] if action_mask_key is None else [LegalActionCheck(action_mask_key)]
    return TensorDictSequential(network, *checks, greedy, egreedy, recorder), egreedy


def count_parameters(module: nn.Module) -> int:
    """The number of trainable parameters of ``module``.

    Examples:
        >>> count_parameters(torch.nn.Linear(3, 2))
        8
    """
    return sum(p.numel() for p in module.parameters() if p.requires_grad)
