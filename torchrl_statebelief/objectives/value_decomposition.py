"""IQL, VDN and QMIX in LAN's pipeline: same episode batches, double-Q target, legal-action argmax, masks.

:class:`ValueDecompositionLoss` trains per-agent recurrent Q-networks (the same
:class:`~torchrl_statebelief.modules.lan.LocalAdvantageNetwork`, writing ``("agents", "action_value")``)

* alone — **IQL**: ``y_i = r + γ (1 − terminated) Q_i,target(τ'_i, argmax_{legal a} Q_i(τ'_i, a))``, the
  squared TD error averaged over agents and valid steps; "IQL (no fog)" is IQL whose agents also read
  the state (``LocalAdvantageNetwork(state_size=...)``);
* or through a mixer — **VDN** (TorchRL's :class:`~torchrl.modules.models.multiagent.VDNMixer`, a sum),
  **QMIX** (:class:`~torchrl.modules.models.multiagent.QMixer`, a monotonic hyper-network on the
  state) or **QPLEX** (:class:`~torchrl_statebelief.modules.qplex.QPLEXMixer`, duplex dueling):
  ``y = r + γ (1 − terminated) Q_tot,target(s', Q_i,target(τ'_i, a*_i))`` with ``a*_i`` the online
  legal argmax, the squared error averaged over valid steps.

QPLEX's mixer also reads each agent's greedy value ``max_{legal a} Q_i`` and the one-hot joint action
(the taken one at ``t``; ``a*`` with the target network's greedy values at ``t + 1``, as the authors'
learner does), which this loss computes, and adds its attention penalty as ``loss_mixer``.

Batch layouts as in :class:`~torchrl_statebelief.objectives.lan.LANLoss`: ``[B, T]`` rows, or flat ``[B*T]``
batches that mark their trajectory boundaries (``"is_init"``, ``("collector", "traj_ids")`` or done flags).

TorchRL's own ``QMixerLoss`` has neither double-Q nor a padding mask
([TorchRL: torchrl/objectives/multiagent/qmixer.py]), hence this loss.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import torch
from tensordict import TensorDict, TensorDictBase, TensorDictParams
from tensordict.nn import TensorDictModule, TensorDictModuleBase, dispatch
from tensordict.utils import NestedKey
from torchrl.modules.tensordict_module.rnn import set_recurrent_mode
from torchrl.objectives.utils import distance_loss

from torchrl_statebelief import keys
from torchrl_statebelief.modules.qmix import HypernetQMixer
from torchrl_statebelief.modules.qplex import QPLEXMixer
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

__all__ = ["MIXERS", "ValueDecompositionLoss", "make_mixer"]

MIXERS = ("iql", "vdn", "qmix", "qplex")
AGENT_ACTION_VALUE = (keys.AGENTS, "action_value")
AGENT_CHOSEN_VALUE = (keys.AGENTS, "chosen_action_value")
AGENT_GREEDY_VALUE = (keys.AGENTS, "greedy_action_value")
AGENT_JOINT_ACTION = (keys.AGENTS, "action_one_hot")
CHOSEN_VALUE = "chosen_action_value"
MIXER_PENALTY = "mixer_penalty"


def make_mixer(
    kind: str,
    n_agents: int,
    state_size: int | None = None,
    *,
    mixing_embed_dim: int = 32,
    hypernet_embed: int | None = None,
    n_actions: int | None = None,
    agent_features: int | torch.Tensor | None = None,
    qplex_options: Mapping[str, Any] | None = None,
    local_value_key: NestedKey = AGENT_CHOSEN_VALUE,
    state_key: NestedKey = keys.STATE,
    out_key: NestedKey = CHOSEN_VALUE,
    device: torch.device | str = "cpu",
) -> TensorDictModule | None:
    """The mixer for ``kind`` wrapped as a TensorDictModule (``None`` for IQL).

    Args:
        kind: ``"iql"``, ``"vdn"``, ``"qmix"`` or ``"qplex"``.
        n_agents: number of agents.
        state_size: features of the state (QMIX and QPLEX).

    Keyword Args:
        mixing_embed_dim: QMIX's mixing width, QPLEX's attention width. Defaults to 32 (PyMARL's).
        hypernet_embed: QMIX only: ``None`` (default) for TorchRL's ``QMixer`` (one-layer hyper-networks), a
            width for :class:`~torchrl_statebelief.modules.qmix.HypernetQMixer` (PyMARL's two-layer ones: 64).
        n_actions: actions per agent (QPLEX only: its λ weights read the one-hot joint action).
        agent_features: each agent's features in the state (QPLEX only; see
            :class:`~torchrl_statebelief.modules.qplex.QPLEXMixer`).
        qplex_options: further keyword arguments of ``QPLEXMixer`` (heads, widths, penalty).
        local_value_key, state_key, out_key: the mixer's entries (QPLEX's also reads
            ``("agents", "greedy_action_value")`` and ``("agents", "action_one_hot")`` and writes
            ``"mixer_penalty"``, entries its loss fills and reads).
        device: where the parameters live.

    Examples:
        >>> mixer = make_mixer("qmix", n_agents=3, state_size=10)
        >>> type(mixer.module).__name__, mixer.in_keys
        ('QMixer', [('agents', 'chosen_action_value'), 'state'])
        >>> make_mixer("iql", n_agents=3) is None
        True
    """
    from torchrl.modules.models.multiagent import QMixer, VDNMixer

    if kind not in MIXERS:
        raise ValueError(f"kind must be one of {MIXERS}; got {kind!r}.")
    if kind == "iql":
        return None
    if kind == "vdn":
        return TensorDictModule(VDNMixer(n_agents, device), in_keys=[local_value_key], out_keys=[out_key])
    if state_size is None:
        raise ValueError(f"make_mixer({kind!r}, ...) needs state_size.")
    if kind == "qplex":
        if n_actions is None or agent_features is None:
            raise ValueError("make_mixer('qplex', ...) needs n_actions and agent_features.")
        qplex = QPLEXMixer(
            n_agents,
            n_actions,
            state_size,
            agent_features,
            embed_dim=mixing_embed_dim,
            device=device,
            **dict(qplex_options or {}),
        )
        return TensorDictModule(
            qplex,
            in_keys=[local_value_key, AGENT_GREEDY_VALUE, AGENT_JOINT_ACTION, state_key],
            out_keys=[out_key, MIXER_PENALTY],
        )
    if hypernet_embed is None:
        mixer = QMixer(
            state_shape=(state_size,), mixing_embed_dim=mixing_embed_dim, n_agents=n_agents, device=device
        )
    else:
        mixer = HypernetQMixer(
            (state_size,), mixing_embed_dim, n_agents, hypernet_embed=hypernet_embed, device=device
        )
    return TensorDictModule(mixer, in_keys=[local_value_key, state_key], out_keys=[out_key])


class ValueDecompositionLoss(EpisodeTDLoss):
    """Double-Q TD loss for IQL (no mixer), VDN and QMIX on episode sequences with a padding mask.

    Args:
        local_value_network: a TensorDictModule writing per-agent Q-values ``("agents", "action_value")``
            ``[*B, n_agents, n_actions]`` (recurrent ones follow the protocol of
            :class:`~torchrl_statebelief.objectives.lan.LANLoss`).
        mixer_network: ``None`` for IQL, or a TensorDictModule reading ``("agents", "chosen_action_value")``
            ``[*B, n_agents, 1]`` (and the state) and writing ``"chosen_action_value"`` ``[*B, 1]``
            (see :func:`make_mixer`). A mixer that reads ``("agents", "greedy_action_value")`` or
            ``("agents", "action_one_hot")`` gets them from the loss; one that writes ``"mixer_penalty"``
            ``[*B, 1]`` has its mean over valid steps returned as ``loss_mixer``.

    Keyword Args:
        action_space: ``"categorical"`` (default) or ``"one_hot"``.
        double_q: online argmax, target evaluation (default ``True``).
        loss_function: ``"l2"`` (default), ``"l1"`` or ``"smooth_l1"``.
        delay_value: keep target networks for ``HardUpdate`` / ``SoftUpdate`` (default ``True``).
        pack_sequences: on padded episode batches compute the real steps only (as ``LANLoss``).
            Defaults to ``True``.

    Keys (``set_keys``): ``action_value``, ``local_value``, ``global_value``, ``action``,
    ``action_mask``, ``reward``, ``terminated``, ``mask`` — as in
    :class:`~torchrl_statebelief.objectives.lan.LANLoss`.

    Returns:
        ``loss_td`` (with QPLEX also ``loss_mixer``; minimise the sum of the ``loss_*`` entries) plus the
        detached diagnostics ``chosen_action_value`` (mean Q_i, or Q_tot with a mixer), ``target_value`` and
        ``td_error`` (mean |y − Q|).

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_statebelief.modules.lan import LocalAdvantageNetwork
        >>> B, T, N, O, A, S = 4, 6, 2, 5, 3, 7
        >>> agent = LocalAdvantageNetwork(O, A, N, hidden_size=16, out_key=("agents", "action_value"))
        >>> from torchrl.objectives import HardUpdate
        >>> loss = ValueDecompositionLoss(agent, make_mixer("qmix", N, S))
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
        >>> loss(td)["loss_td"].shape
        torch.Size([])
    """

    @dataclass
    class _AcceptedKeys:
        """Configurable tensordict keys (``loss.set_keys(name=key)``).

        Attributes:
            action_value: per-agent Q-values. Defaults to ``("agents", "action_value")``.
            local_value: the chosen Q_i the mixer reads. Defaults to ``("agents", "chosen_action_value")``.
            global_value: the mixer's output. Defaults to ``"chosen_action_value"``.
            greedy_value: each agent's greedy value ``max_{legal a} Q_i`` (for mixers that read it).
                Defaults to ``("agents", "greedy_action_value")``.
            joint_action: the one-hot joint action (for mixers that read it). Defaults to
                ``("agents", "action_one_hot")``.
            mixer_penalty: a mixer's regularisation term. Defaults to ``"mixer_penalty"``.
            action, action_mask, reward, terminated, mask, priority, priority_weight, done, truncated: as in
                ``LANLoss``.
        """

        action_value: NestedKey = AGENT_ACTION_VALUE
        local_value: NestedKey = AGENT_CHOSEN_VALUE
        global_value: NestedKey = CHOSEN_VALUE
        greedy_value: NestedKey = AGENT_GREEDY_VALUE
        joint_action: NestedKey = AGENT_JOINT_ACTION
        mixer_penalty: NestedKey = MIXER_PENALTY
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
    out_keys = ["loss_td", "chosen_action_value", "target_value", "td_error"]

    local_value_network: TensorDictModule
    local_value_network_params: TensorDictParams
    target_local_value_network_params: TensorDictParams
    mixer_network: TensorDictModule
    mixer_network_params: TensorDictParams
    target_mixer_network_params: TensorDictParams

    def __init__(
        self,
        local_value_network: TensorDictModuleBase,
        mixer_network: TensorDictModuleBase | None = None,
        *,
        action_space: str = "categorical",
        double_q: bool = True,
        loss_function: str = "l2",
        delay_value: bool = True,
        pack_sequences: bool = True,
    ) -> None:
        super().__init__()
        if not isinstance(local_value_network, TensorDictModuleBase):
            raise TypeError("ValueDecompositionLoss: local_value_network must be a TensorDictModule.")
        if mixer_network is not None and not isinstance(mixer_network, TensorDictModuleBase):
            raise TypeError("ValueDecompositionLoss: mixer_network must be a TensorDictModule or None (IQL).")
        self.action_space = check_action_space(action_space)
        self.loss_function = check_loss_function(loss_function)
        self.double_q = bool(double_q)
        self.delay_value = bool(delay_value)
        self.pack_sequences = bool(pack_sequences)
        self.has_mixer = mixer_network is not None
        self.convert_to_functional(
            local_value_network, "local_value_network", create_target_params=self.delay_value
        )
        if self.has_mixer:
            self.convert_to_functional(mixer_network, "mixer_network", create_target_params=self.delay_value)
        self.gamma, self.lmbda = 0.99, None

    @property
    def in_keys(self) -> list[NestedKey]:
        k = self.tensor_keys
        found = [k.action, keys.next_key(k.reward), keys.next_key(k.terminated)]
        found += [key for key in self.local_value_network.in_keys if key not in found]
        return found

    def _mixer_data_keys(self) -> list[NestedKey]:
        """The mixer's inputs read from the batch (the state), and the legal actions of its greedy values."""
        if not self.has_mixer:
            return []
        k = self.tensor_keys
        computed = (k.local_value, k.greedy_value, k.joint_action)
        found = [key for key in self.mixer_network.in_keys if key not in computed]
        if k.greedy_value in self.mixer_network.in_keys and k.action_mask is not None:
            found.append(k.action_mask)
        return found

    def _mix(
        self,
        tensordict: TensorDictBase,
        chosen: torch.Tensor,
        params: TensorDictBase,
        values: torch.Tensor,
        joint_action: torch.Tensor,
    ) -> torch.Tensor:
        """The mixer's ``Q_tot`` of the chosen values ``[*B, N]``; ``values [*B, N, A]`` give the greedy
        values and ``joint_action [*B, N, A]`` is the one-hot joint action, for mixers that read them."""
        name, k, in_keys = type(self).__name__, self.tensor_keys, self.mixer_network.in_keys
        tensordict.set(k.local_value, chosen.unsqueeze(-1))
        if k.greedy_value in in_keys:
            legal = None if k.action_mask is None else require(tensordict, k.action_mask, name)
            greedy = values.gather(-1, masked_argmax(values, legal).unsqueeze(-1))
            tensordict.set(k.greedy_value, greedy)
        if k.joint_action in in_keys:
            tensordict.set(k.joint_action, joint_action.to(chosen.dtype))
        for key in in_keys:  # TorchRL's QMixer views its inputs
            tensordict.set(key, require(tensordict, key, name).contiguous())
        with params.to_module(self.mixer_network):
            self.mixer_network(tensordict)
        return require(tensordict, k.global_value, name)

    def _joint_action(self, action: torch.Tensor, n_actions: int) -> torch.Tensor:
        """The taken actions one-hot ``[*B, N, A]``."""
        if self.action_space == "one_hot":
            return action
        if action.ndim > 1 and action.shape[-1] == 1:
            action = action.squeeze(-1)
        return torch.nn.functional.one_hot(action.long(), n_actions)

    def _values_packed(self, extended: TensorDictBase, steps: RealSteps) -> tuple[torch.Tensor | None, ...]:
        """The Q-values at the real steps ``t`` and ``t + 1`` from one packed pass over each episode's
        ``L + 1`` steps (see ``LANLoss``), and the mixer's inputs there; every output is ``[R, ...]``.

        Returns:
            ``(Q_t, online Q_{t+1}, target Q_{t+1}, legal actions at t + 1, mixer inputs at t, at t + 1)``.
        """
        name, k, net = type(self).__name__, self.tensor_keys, self.local_value_network
        flat = packed_extended(extended, steps)
        mixer_keys = self._mixer_data_keys()
        online = flat.copy()
        with self.local_value_network_params.to_module(net):
            net(online)
        q_all = require(online, k.action_value, name)
        q_values, next_online_q = q_all[steps.now], q_all[steps.following]
        at_t = flat.select(*mixer_keys)[steps.now]
        with torch.no_grad():
            target = flat.copy()
            with self.target_local_value_network_params.to_module(net):
                net(target)
            next_target_q = require(target, k.action_value, name)[steps.following]
            at_next = flat.select(*mixer_keys)[steps.following]
            legal = None if k.action_mask is None else require(flat, k.action_mask, name)[steps.following]
        return q_values, next_online_q, next_target_q, legal, at_t, at_next

    def _values_from_extended(
        self, tensordict: TensorDictBase, extended: TensorDictBase
    ) -> tuple[torch.Tensor | TensorDictBase | None, ...]:
        """The Q-values at ``t`` and ``t + 1`` from one pass over the ``T + 1`` steps ``extended``.

        Returns:
            ``(Q_t, online Q_{t+1}, target Q_{t+1}, legal actions at t + 1, the steps at t, at t + 1)``.
        """
        name, k, net = type(self).__name__, self.tensor_keys, self.local_value_network
        time_dim, steps = tensordict.batch_dims - 1, tensordict.shape[-1]
        online = extended.copy()
        with self.local_value_network_params.to_module(net):
            net(online)
        q_values, next_online_q = split_time(require(online, k.action_value, name), time_dim, steps)
        with torch.no_grad():
            target = extended.copy()
            with self.target_local_value_network_params.to_module(net):
                net(target)
            target_next = target[..., 1:]
            next_target_q = require(target_next, k.action_value, name)
            legal = None if k.action_mask is None else require(target_next, k.action_mask, name)
        return q_values, next_online_q, next_target_q, legal, online[..., :steps], target_next

    def _values_step_by_step(
        self, tensordict: TensorDictBase
    ) -> tuple[torch.Tensor | TensorDictBase | None, ...]:
        """The Q-values of a sequence pass at ``t``, then of one step from each ``t``'s hidden state to
        ``t + 1`` (the outputs of :meth:`_values_from_extended`; online ``Q_{t+1}`` only with double Q)."""
        name, k, net = type(self).__name__, self.tensor_keys, self.local_value_network
        online = tensordict.copy()
        with self.local_value_network_params.to_module(net):
            net(online)
        q_values = require(online, k.action_value, name)
        with torch.no_grad():
            target = tensordict.copy()
            with self.target_local_value_network_params.to_module(net):
                net(target)
            target_next = next_step(target, name)
            with set_recurrent_mode(False), self.target_local_value_network_params.to_module(net):
                net(target_next)
            next_target_q = require(target_next, k.action_value, name)
            legal = None if k.action_mask is None else require(target_next, k.action_mask, name)
            next_online_q = None
            if self.double_q:
                online_next = next_step(online, name)
                with set_recurrent_mode(False), self.local_value_network_params.data.to_module(net):
                    net(online_next)
                next_online_q = require(online_next, k.action_value, name)
        return q_values, next_online_q, next_target_q, legal, online, target_next

    @dispatch
    def forward(self, tensordict: TensorDictBase) -> TensorDict:
        """Computes the loss on a ``[*B, T]`` batch of sequences (or a flat batch)."""
        name, k = type(self).__name__, self.tensor_keys
        source = tensordict
        action, reward, terminated, mask = td_entries(tensordict, k, name)
        batch_ndim = tensordict.batch_dims
        net = self.local_value_network

        in_keys = list(net.in_keys) + ([k.action_mask] if k.action_mask is not None else [])
        in_keys += [key for key in self._mixer_data_keys() if key not in in_keys]
        tensordict = with_boundary_keys(tensordict, k.done, k.truncated)
        tensordict = split_flat_batch(tensordict, in_keys)
        extended = extended_sequence(tensordict, in_keys)
        packed = real_steps(mask, batch_ndim) if self.pack_sequences and extended is not None else None
        if packed is not None:  # the real steps only: one packed pass over each episode's T + 1 steps
            q_values, next_online_q, next_target_q, legal, online, target_next = self._values_packed(
                extended, packed
            )
        elif extended is not None:  # one pass over T + 1 steps gives t and t + 1
            q_values, next_online_q, next_target_q, legal, online, target_next = self._values_from_extended(
                tensordict, extended
            )
        else:  # sequence pass, then one step from each t's hidden state to t + 1
            q_values, next_online_q, next_target_q, legal, online, target_next = self._values_step_by_step(
                tensordict
            )

        sizes = (1,) if self.has_mixer else (1, q_values.shape[-2])  # a mixer gives one team value
        action, reward, terminated, weights, rows = step_entries(
            source, k, name, (action, reward, terminated), sizes, packed
        )
        if rows is not None:  # computed on the real steps only
            mask, batch_ndim = None, 1
        check_actions(action, k.action, name, self.action_space, q_values)
        if legal is not None:
            check_legal_actions(legal, keys.next_key(k.action_mask), name, terminated, mask)
        chosen = chosen_values(q_values, action, self.action_space)  # [*B, N]
        n_actions = q_values.shape[-1]
        prediction, penalty = chosen, None
        if self.has_mixer:
            prediction = self._mix(
                online, chosen, self.mixer_network_params, q_values, self._joint_action(action, n_actions)
            )
            penalty = online.get(k.mixer_penalty, None) if k.mixer_penalty is not None else None
        with torch.no_grad():
            next_action = masked_argmax(next_online_q.detach() if self.double_q else next_target_q, legal)
            next_value = next_target_q.gather(-1, next_action.unsqueeze(-1)).squeeze(-1)
            if self.has_mixer:
                next_joint = torch.nn.functional.one_hot(next_action, n_actions)
                next_value = self._mix(
                    target_next, next_value, self.target_mixer_network_params, next_target_q, next_joint
                )
            not_done = 1.0 - per_step(terminated, batch_ndim).to(next_value.dtype)
            target_value = self._target(
                source,
                per_step(reward, batch_ndim).to(next_value.dtype),
                not_done,
                next_value,
                mask=mask,
                rows=rows,
            )

        if target_value.shape != prediction.shape:
            raise ValueError(
                f"{name}: the target has shape {tuple(target_value.shape)} but the prediction "
                f"{tuple(prediction.shape)}; the reward and terminated entries must be [*B, 1]."
            )
        loss = distance_loss(prediction, target_value, self.loss_function)
        write_priority(source, k.priority, target_value, prediction, mask, rows=rows)
        with torch.no_grad():
            diagnostics = {
                "chosen_action_value": masked_mean(prediction, mask),
                "target_value": masked_mean(target_value, mask),
                "td_error": masked_mean((target_value - prediction).abs(), mask),
            }
        losses = {"loss_td": weighted_masked_mean(loss, mask, weights)}
        if penalty is not None:
            losses["loss_mixer"] = masked_mean(penalty, mask)
        return TensorDict({**losses, **diagnostics}, batch_size=[])
