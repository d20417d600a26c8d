"""``LANLoss``: Local Advantage Networks' TD loss (thesis §3.4.3, Eq. 3.7) as a TorchRL ``LossModule``.

For every agent ``i`` LAN trains the proxy ``Q̃_i = V(s, τ) + A_i(τ_i, a_i)`` toward

``y_i = r + γ (1 − terminated) [V_target(s', τ') + A_i,target(τ'_i, argmax_{legal a} A_i(τ'_i, a))]``

(double-Q: the online advantages pick the next action among the legal ones, the target networks
evaluate it; ``double_q=False`` lets the target pick its own argmax). The squared TD error is
averaged over agents and valid steps (the padding mask of episode replay).

Data layout: a ``[*B, T]`` batch of sequences with TorchRL's root / ``"next"`` layout (what a
collector or :class:`~torchrl_statebelief.experiment.episodes.EpisodeReplayBuffer` gives). Each row
must start at an episode start (``"is_init"`` true at ``t = 0``, or no stored hidden state): the
recurrent networks are unrolled from a zero hidden state at every update (PyMARL's protocol).
When every ``"next"`` step equals the following root step (episode replay, TorchRL's
``trajs_per_batch`` collectors), one pass over the ``T + 1`` observations gives the values at ``t``
and ``t + 1``; otherwise (rows holding several episodes, ``"is_init"`` restarting the GRU) the
sequence pass is followed by one step from each hidden state on the ``"next"`` entries. Both give
the same loss. A flat ``[B*T]`` batch (TorchRL's ``SliceSampler``) gives the loss of the same data as
``[B, T]``: the recurrent networks split it into trajectories where ``"is_init"`` is set, where
``("collector", "traj_ids")`` changes or after a ``("next", "done" | "truncated")`` flag, and refuse a flat
batch that marks none of them (see :func:`~torchrl_statebelief.modules.common.sequence_starts`); the loss
also splits where a ``"next"`` step differs from the following root step
(:func:`~torchrl_statebelief.objectives._common.split_flat_batch`). Feed-forward networks take any flat
batch.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase, TensorDictParams
from tensordict.nn import TensorDictModule, TensorDictModuleBase, dispatch
from tensordict.utils import NestedKey
from torchrl.modules.tensordict_module.rnn import set_recurrent_mode
from torchrl.objectives.utils import distance_loss

from torchrl_statebelief import keys
from torchrl_statebelief.modules.multi_agent_gru import AGENT_HISTORY
from torchrl_statebelief.objectives._common import (
    EpisodeTDLoss,
    check_action_space,
    check_actions,
    check_legal_actions,
    check_loss_function,
    chosen_values,
    extended_sequence,
    masked_argmax,
    masked_mean,
    next_step,
    per_step,
    require,
    split_flat_batch,
    split_time,
    step_entries,
    td_entries,
    weighted_masked_mean,
    with_boundary_keys,
    write_priority,
)
from torchrl_statebelief.objectives._packing import RealSteps, packed_extended, real_steps

__all__ = ["LANLoss"]


class LANLoss(EpisodeTDLoss):
    """The LAN loss: DQN on each agent's proxy ``Q̃_i = V + A_i`` with the Eq. 3.7 target.

    Args:
        advantage_network: a TensorDictModule writing ``("agents", "advantage")``
            ``[*B, n_agents, n_actions]`` and the agent features τ_i the value reads
            (e.g. :class:`~torchrl_statebelief.modules.lan.LocalAdvantageNetwork`). Recurrent networks
            follow TorchRL's protocol: a sequence pass under ``set_recurrent_mode(True)`` writes the
            hidden state under ``"next"``; a step pass (recurrent mode off) reads it.
        value_network: a TensorDictModule writing ``"state_value"`` ``[*B, 1]`` (e.g.
            :class:`~torchrl_statebelief.modules.lan.CentralizedValue`), run after the advantage network
            on the same data. It must be per step (not recurrent): with a padding mask it runs on the
            valid steps only, gathered into a flat batch, and the padded steps get a zero value.

    Keyword Args:
        action_space: ``"categorical"`` (default: indices ``[*B, n_agents]``) or ``"one_hot"``.
        double_q: online argmax, target evaluation (default ``True``); ``False``: the target's argmax.
        mean_advantage: use ``A_i − mean_a A_i`` (thesis Eq. 3.20, the "LAN mean" ablation of §3.6.6)
            in the proxy and in the target. Defaults to ``False`` (raw advantages, LAN).
        detach_agent_features: stop the value's gradient from reaching the advantage network through
            τ_i. Defaults to ``False`` (the value shapes the agents' features, as in the thesis).
        loss_function: ``"l2"`` (default), ``"l1"`` or ``"smooth_l1"``.
        delay_value: keep target copies of both networks (default ``True``), updated by TorchRL's
            :class:`~torchrl.objectives.HardUpdate` / :class:`~torchrl.objectives.SoftUpdate`.
            ``False`` bootstraps from the online networks (no gradient).
        pack_sequences: on padded episode batches (``[B, T]``, each row's real steps first, as episode
            replay samples them), compute the real steps only: each episode's ``L + 1`` steps run as
            one ``PackedSequence`` and every head, value and loss term on the ``R`` real steps, so an
            update costs what its real steps cost whatever the padding. Same loss and gradients as the
            padded computation (to float rounding). Defaults to ``True``; ``False`` computes every
            padded step (the masked computation).

    Keys (``set_keys``): ``advantage``, ``state_value``, ``agent_features`` (τ_i, detached with
    ``detach_agent_features``), ``action``, ``action_mask`` (legal actions, read under ``"next"`` for
    the argmax; ``None`` = all legal), ``reward``, ``terminated`` (both read under ``"next"``) and
    ``mask`` (the padding mask, default ``("collector", "mask")``; absent = every step valid).

    Returns:
        A TensorDict with ``loss_td`` (the loss to minimise) and detached diagnostics:
        ``state_value`` (mean V on valid steps), ``advantage`` (mean chosen A_i), ``target_value``
        (mean y_i) and ``td_error`` (mean |y_i − Q̃_i|).

    Raises:
        KeyError: an entry the loss needs is missing (the message names it).
        ValueError: bad options or shapes, a batch without batch dimensions, float or out-of-range
            categorical actions, non-finite rewards, or an agent with no legal next action at a valid,
            non-terminal step (see ``tests/test_bad_inputs.py`` for every message).

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl.objectives import HardUpdate
        >>> from torchrl_statebelief.modules.lan import CentralizedValue, LocalAdvantageNetwork
        >>> B, T, N, O, A, S = 4, 6, 2, 5, 3, 7
        >>> adv = LocalAdvantageNetwork(O, A, N, hidden_size=16)
        >>> value = CentralizedValue(16, O, A, N, S, hidden_size=32)
        >>> loss = LANLoss(adv, value)
        >>> loss.make_value_estimator(gamma=0.99)
        >>> updater = HardUpdate(loss, value_network_update_interval=200)
        >>> def obs(): return {("agents", "observation"): torch.randn(B, T, N, O),
        ...                    ("agents", "prev_action"): torch.zeros(B, T, N, A),
        ...                    ("agents", "action_mask"): torch.ones(B, T, N, A, dtype=torch.bool),
        ...                    "state": torch.randn(B, T, S)}
        >>> td = TensorDict({**obs(), ("agents", "action"): torch.randint(A, (B, T, N)),
        ...                  "next": TensorDict({**obs(), "reward": torch.randn(B, T, 1),
        ...                                      "terminated": torch.zeros(B, T, 1, dtype=torch.bool)},
        ...                                     [B, T])},
        ...                 batch_size=[B, T])
        >>> out = loss(td)
        >>> sorted(out.keys())
        ['advantage', 'loss_td', 'state_value', 'target_value', 'td_error']
        >>> out["loss_td"].backward()
    """

    @dataclass
    class _AcceptedKeys:
        """Configurable tensordict keys (``loss.set_keys(name=key)``).

        Attributes:
            advantage: per-agent advantages. Defaults to ``("agents", "advantage")``.
            state_value: the centralized value. Defaults to ``"state_value"``.
            agent_features: the τ_i the value reads. Defaults to ``("agents", "history")``.
            action: the agents' actions. Defaults to ``("agents", "action")``.
            action_mask: legal actions (read at the next step). Defaults to ``("agents", "action_mask")``;
                ``set_keys(action_mask=None)``: every action is legal.
            reward: the team reward, under ``"next"``. Defaults to ``"reward"``.
            terminated: the termination flag, under ``"next"``. Defaults to ``"terminated"``.
            mask: the padding mask. Defaults to ``("collector", "mask")``; ``set_keys(mask=None)``: every step
                is valid.
            priority: where each step's TD error (mean over agents, 0 on padding) is written in the input
                batch, for TorchRL's prioritized samplers. Defaults to ``"td_error"`` (TorchRL's name);
                ``set_keys(priority=None)``: not written.
            priority_weight: a prioritized sample's importance-sampling weights (``[*B]``, or one per
                sequence ``[B]``), multiplying each step's loss term. Defaults to ``"priority_weight"``
                (TorchRL's); absent from the batch: every weight is 1; ``None``: never read.
            done, truncated: the trajectory-end flags, under ``"next"``, that split a flat batch into its
                trajectories (with ``"is_init"`` and ``("collector", "traj_ids")``). Default to ``"done"``
                and ``"truncated"``. Bootstrapping reads ``terminated`` only.
        """

        advantage: NestedKey = keys.AGENT_ADVANTAGE
        state_value: NestedKey = keys.STATE_VALUE
        agent_features: NestedKey = AGENT_HISTORY
        action: NestedKey = keys.AGENT_ACTION
        action_mask: NestedKey | None = keys.AGENT_ACTION_MASK
        reward: NestedKey = keys.REWARD
        terminated: NestedKey = keys.TERMINATED
        mask: NestedKey | None = keys.PADDING_MASK
        priority: NestedKey | None = keys.TD_ERROR
        priority_weight: NestedKey | None = keys.PRIORITY_WEIGHT
        done: NestedKey = keys.DONE
        truncated: NestedKey = keys.TRUNCATED

    tensor_keys: _AcceptedKeys
    default_keys = _AcceptedKeys
    out_keys = ["loss_td", "state_value", "advantage", "target_value", "td_error"]

    advantage_network: TensorDictModule
    advantage_network_params: TensorDictParams
    target_advantage_network_params: TensorDictParams
    value_network: TensorDictModule
    value_network_params: TensorDictParams
    target_value_network_params: TensorDictParams

    def __init__(
        self,
        advantage_network: TensorDictModuleBase,
        value_network: TensorDictModuleBase,
        *,
        action_space: str = "categorical",
        double_q: bool = True,
        mean_advantage: bool = False,
        detach_agent_features: bool = False,
        loss_function: str = "l2",
        delay_value: bool = True,
        pack_sequences: bool = True,
    ) -> None:
        super().__init__()
        self.pack_sequences = bool(pack_sequences)
        for name, network in (("advantage_network", advantage_network), ("value_network", value_network)):
            if not isinstance(network, TensorDictModuleBase):
                raise TypeError(f"LANLoss: {name} must be a TensorDictModule; got {type(network).__name__}.")
        self.action_space = check_action_space(action_space)
        self.loss_function = check_loss_function(loss_function)
        self.double_q = bool(double_q)
        self.mean_advantage = bool(mean_advantage)
        self.detach_agent_features = bool(detach_agent_features)
        self.delay_value = bool(delay_value)
        self.convert_to_functional(
            advantage_network, "advantage_network", create_target_params=self.delay_value
        )
        self.convert_to_functional(value_network, "value_network", create_target_params=self.delay_value)
        self.gamma, self.lmbda = 0.99, None

    # ------------------------------------------------------------------ TorchRL conventions
    @property
    def in_keys(self) -> list[NestedKey]:
        k = self.tensor_keys
        found = [k.action, keys.next_key(k.reward), keys.next_key(k.terminated)]
        for network in (self.advantage_network, self.value_network):
            found += [key for key in network.in_keys if key not in found]
        return found

    # ------------------------------------------------------------------ helpers
    def _network_in_keys(self) -> list[NestedKey]:
        found = list(self.advantage_network.in_keys) + list(self.value_network.in_keys)
        if self.tensor_keys.action_mask is not None:
            found.append(self.tensor_keys.action_mask)
        return found

    def _advantages(self, tensordict: TensorDictBase) -> torch.Tensor:
        adv = require(tensordict, self.tensor_keys.advantage, type(self).__name__)
        if self.mean_advantage:
            adv = adv - adv.mean(-1, keepdim=True)
        return adv

    def _value(self, tensordict: TensorDictBase) -> torch.Tensor:
        value = require(tensordict, self.tensor_keys.state_value, type(self).__name__)
        if value.shape[-1] != 1:
            raise ValueError(
                f"LANLoss: {self.tensor_keys.state_value!r} must be [*B, 1]; got {tuple(value.shape)}."
            )
        return value

    def _run(
        self,
        tensordict: TensorDictBase,
        params: TensorDictBase,
        value_params: TensorDictBase,
        *,
        detach: bool = False,
        value_steps: slice | None = None,
        valid: torch.Tensor | None = None,
    ) -> TensorDictBase:
        """Advantage network, then value network (on ``value_steps`` of the time dim only); returns
        the tensordict the value was written to.

        The value network is per step (it reads τ_i, not a sequence), so with a padding mask it runs
        on the ``valid`` steps only and the padded steps get a zero value that the loss never reads.
        """
        with params.to_module(self.advantage_network):
            self.advantage_network(tensordict)
        if detach:
            features = self.tensor_keys.agent_features
            tensordict.set(features, require(tensordict, features, type(self).__name__).detach())
        value_td = tensordict if value_steps is None else tensordict[..., value_steps]
        with value_params.to_module(self.value_network):
            if valid is None or bool(valid.all()):
                self.value_network(value_td)
            else:
                inputs = value_td.select(*self.value_network.in_keys, strict=False)[valid]
                computed = self._value(self.value_network(inputs))
                value = computed.new_zeros(*value_td.batch_size, computed.shape[-1])
                value[valid] = computed
                value_td.set(self.tensor_keys.state_value, value)
        return value_td

    # ------------------------------------------------------------------ forward
    @dispatch
    def forward(self, tensordict: TensorDictBase) -> TensorDict:
        """Computes the LAN loss on a ``[*B, T]`` batch of sequences (or a flat batch).

        Args:
            tensordict: actions, observations and the networks' inputs at the root and under
                ``"next"``, the reward and termination flag under ``"next"``, optionally the mask.

        Returns:
            ``loss_td`` and the diagnostics (see the class docstring).
        """
        name, k = type(self).__name__, self.tensor_keys
        source = tensordict
        action, reward, terminated, mask = td_entries(tensordict, k, name)
        batch_ndim = tensordict.batch_dims

        tensordict = with_boundary_keys(tensordict, k.done, k.truncated)
        tensordict = split_flat_batch(tensordict, self._network_in_keys())
        extended = extended_sequence(tensordict, self._network_in_keys())
        packed = real_steps(mask, batch_ndim) if self.pack_sequences and extended is not None else None
        if packed is not None:  # the real steps only: one packed pass over each episode's T + 1 steps
            values = self._values_packed(extended, packed)
        elif extended is not None:  # one pass over T + 1 steps gives t and t + 1
            values = self._values_from_extended(tensordict, extended, mask)
        else:  # sequence pass, then one step from each t's hidden state to t + 1
            values = self._values_step_by_step(tensordict, mask)
        advantage, value, next_online_adv, next_target_adv, next_value, legal = values

        n_agents = advantage.shape[-2]
        action, reward, terminated, weights, rows = step_entries(
            source, k, name, (action, reward, terminated), (1, n_agents), packed
        )
        if rows is not None:  # computed on the real steps only
            mask, batch_ndim = None, 1
        check_actions(action, k.action, name, self.action_space, advantage)
        if legal is not None:
            check_legal_actions(legal, keys.next_key(k.action_mask), name, terminated, mask)
        chosen = chosen_values(advantage, action, self.action_space)  # [*B, N]
        proxy = value + chosen  # Q̃_i = V + A_i(a_i)
        with torch.no_grad():
            selector = next_online_adv.detach() if self.double_q else next_target_adv
            next_action = masked_argmax(selector, legal)
            next_chosen = next_target_adv.gather(-1, next_action.unsqueeze(-1)).squeeze(-1)
            not_done = 1.0 - per_step(terminated, batch_ndim).to(value.dtype)
            target_value = self._target(
                source,
                per_step(reward, batch_ndim).to(value.dtype),
                not_done,
                next_value + next_chosen,
                mask=mask,
                rows=rows,
            )

        if target_value.shape != proxy.shape:
            raise ValueError(
                f"{name}: the target has shape {tuple(target_value.shape)} but the proxy "
                f"{tuple(proxy.shape)}; the reward and terminated entries must be [*B, 1] (team) or "
                "[*B, n_agents] (per agent)."
            )
        loss = distance_loss(proxy, target_value, self.loss_function)
        write_priority(source, k.priority, target_value, proxy, mask, rows=rows)
        with torch.no_grad():
            diagnostics = {
                "state_value": masked_mean(value, mask),
                "advantage": masked_mean(chosen, mask),
                "target_value": masked_mean(target_value, mask),
                "td_error": masked_mean((target_value - proxy).abs(), mask),
            }
        return TensorDict(
            {"loss_td": weighted_masked_mean(loss, mask, weights), **diagnostics}, batch_size=[]
        )

    def _values_from_extended(
        self, tensordict: TensorDictBase, extended: TensorDictBase, mask: torch.Tensor | None
    ) -> tuple[torch.Tensor, ...]:
        """The networks' outputs at ``t`` and ``t + 1`` from one pass over the ``T + 1`` steps ``extended``.

        Returns:
            ``(A_t, V_t, online A_{t+1}, target A_{t+1}, target V_{t+1}, legal actions at t + 1)``.
        """
        name, k = type(self).__name__, self.tensor_keys
        time_dim, steps = tensordict.batch_dims - 1, tensordict.shape[-1]
        online = extended.copy()  # V is needed at t (online) and at t + 1 (target) only
        value = self._value(
            self._run(
                online,
                self.advantage_network_params,
                self.value_network_params,
                detach=self.detach_agent_features,
                value_steps=slice(0, steps),
                valid=mask,
            )
        )
        advantage, next_online_adv = split_time(self._advantages(online), time_dim, steps)
        with torch.no_grad():
            target = extended.copy()
            next_value = self._value(
                self._run(
                    target,
                    self.target_advantage_network_params,
                    self.target_value_network_params,
                    value_steps=slice(1, None),
                    valid=mask,
                )
            )
            next_target_adv = split_time(self._advantages(target), time_dim, steps)[1]
            legal = None
            if k.action_mask is not None:
                legal = split_time(require(extended, k.action_mask, name), time_dim, steps)[1]
        return advantage, value, next_online_adv, next_target_adv, next_value, legal

    def _values_packed(self, extended: TensorDictBase, steps: RealSteps) -> tuple[torch.Tensor | None, ...]:
        """:meth:`_values_from_extended` on the real steps only: each episode's ``L + 1`` steps packed.

        The networks run on the flat batch of :func:`packed_extended` (the recurrent pass as a
        ``PackedSequence``), the value at the real steps ``t`` (online) and ``t + 1`` (target); every
        output is ``[R, ...]`` in the order of ``batch[mask]``.
        """
        name, k = type(self).__name__, self.tensor_keys
        flat = packed_extended(extended, steps)
        online = flat.copy()
        with self.advantage_network_params.to_module(self.advantage_network):
            self.advantage_network(online)
        if self.detach_agent_features:
            features = k.agent_features
            online.set(features, require(online, features, name).detach())
        value = self._value_at(online, steps.now, self.value_network_params)
        advantages = self._advantages(online)
        advantage, next_online_adv = advantages[steps.now], advantages[steps.following]
        with torch.no_grad():
            target = flat.copy()
            with self.target_advantage_network_params.to_module(self.advantage_network):
                self.advantage_network(target)
            next_value = self._value_at(target, steps.following, self.target_value_network_params)
            next_target_adv = self._advantages(target)[steps.following]
            legal = None if k.action_mask is None else require(flat, k.action_mask, name)[steps.following]
        return advantage, value, next_online_adv, next_target_adv, next_value, legal

    def _value_at(
        self, tensordict: TensorDictBase, rows: torch.Tensor, params: TensorDictBase
    ) -> torch.Tensor:
        """The value network on ``rows`` of a flat batch the advantage network has run on."""
        inputs = tensordict.select(*self.value_network.in_keys, strict=False)[rows]
        with params.to_module(self.value_network):
            return self._value(self.value_network(inputs))

    def _values_step_by_step(
        self, tensordict: TensorDictBase, mask: torch.Tensor | None
    ) -> tuple[torch.Tensor | None, ...]:
        """:meth:`_values_from_extended` by a sequence pass, then one step from each hidden state."""
        name, k = type(self).__name__, self.tensor_keys
        online = tensordict.copy()
        self._run(
            online,
            self.advantage_network_params,
            self.value_network_params,
            detach=self.detach_agent_features,
            valid=mask,
        )
        advantage, value = self._advantages(online), self._value(online)
        with torch.no_grad():
            target = tensordict.copy()
            with self.target_advantage_network_params.to_module(self.advantage_network):
                self.advantage_network(target)
            target_next = next_step(target, name)
            with set_recurrent_mode(False):
                self._run(
                    target_next,
                    self.target_advantage_network_params,
                    self.target_value_network_params,
                    valid=mask,
                )
            next_target_adv, next_value = self._advantages(target_next), self._value(target_next)
            legal = None if k.action_mask is None else require(target_next, k.action_mask, name)
            next_online_adv = None
            if self.double_q:
                online_next = next_step(online, name)
                with (
                    set_recurrent_mode(False),
                    self.advantage_network_params.data.to_module(self.advantage_network),
                ):
                    self.advantage_network(online_next)
                next_online_adv = self._advantages(online_next)
        return advantage, value, next_online_adv, next_target_adv, next_value, legal
