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
the same loss. A batch without a time dimension also works for feed-forward networks.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase, TensorDictParams
from tensordict.nn import TensorDictModule, TensorDictModuleBase, dispatch
from tensordict.utils import NestedKey
from torchrl.modules.tensordict_module.rnn import set_recurrent_mode
from torchrl.objectives import LossModule
from torchrl.objectives.utils import ValueEstimators, distance_loss

from torchrl_statebelief import keys
from torchrl_statebelief.modules.multi_agent_gru import AGENT_HISTORY

__all__ = ["LANLoss", "OptionalKeysLoss", "PADDING_MASK"]

PADDING_MASK = ("collector", "mask")
"""Default validity-mask key: ``True`` on real steps, ``False`` on padding (TorchRL's collector name)."""

_ACTION_SPACES = {"categorical": "categorical", "one_hot": "one_hot", "one-hot": "one_hot"}
_LOSS_FUNCTIONS = ("l1", "l2", "smooth_l1")


def _check_action_space(action_space: str) -> str:
    if action_space not in _ACTION_SPACES:
        raise ValueError(f"action_space must be 'categorical' or 'one_hot'; got {action_space!r}.")
    return _ACTION_SPACES[action_space]


def _check_loss_function(loss_function: str) -> str:
    if loss_function not in _LOSS_FUNCTIONS:
        raise ValueError(f"loss_function must be one of {_LOSS_FUNCTIONS}; got {loss_function!r}.")
    return loss_function


def require(tensordict: TensorDictBase, key: NestedKey, owner: str) -> torch.Tensor:
    """``tensordict[key]``, or a ``KeyError`` naming the key and who needs it."""
    value = tensordict.get(key, None)
    if value is None:
        raise KeyError(f"{owner}: the input tensordict has no entry {key!r}.")
    return value


def chosen_values(values: torch.Tensor, action: torch.Tensor, action_space: str) -> torch.Tensor:
    """``values[..., a]`` for per-agent ``values [*, N, A]`` and actions (indices ``[*, N]`` or one-hot)."""
    if action_space == "one_hot":
        return (values * action.to(values.dtype)).sum(-1)
    if action.ndim == values.ndim:  # [*, N, 1] indices
        action = action.squeeze(-1)
    return values.gather(-1, action.long().unsqueeze(-1)).squeeze(-1)


def masked_argmax(values: torch.Tensor, legal: torch.Tensor | None) -> torch.Tensor:
    """Argmax over the legal actions (all actions where ``legal`` is ``None``)."""
    if legal is not None:
        values = torch.where(legal.to(torch.bool), values, torch.finfo(values.dtype).min)
    return values.argmax(-1)


def per_step(value: torch.Tensor, batch_ndim: int) -> torch.Tensor:
    """A reward / flag ``[*B, 1]`` (or ``[*B]``) as ``[*B, 1]`` to broadcast against agents ``[*B, N]``."""
    if value.ndim == batch_ndim:
        value = value.unsqueeze(-1)
    return value


def valid_mask(tensordict: TensorDictBase, key: NestedKey | None, batch_shape: torch.Size) -> torch.Tensor | None:
    """The padding mask as a bool ``[*B]`` tensor, or ``None`` when absent (every step valid)."""
    if key is None:
        return None
    mask = tensordict.get(key, None)
    if mask is None:
        return None
    while mask.ndim > len(batch_shape) and mask.shape[-1] == 1:
        mask = mask.squeeze(-1)
    if mask.shape != batch_shape:
        raise ValueError(
            f"The mask {key!r} has shape {tuple(mask.shape)}; expected the batch shape {tuple(batch_shape)}."
        )
    return mask.to(torch.bool)


def masked_mean(values: torch.Tensor, mask: torch.Tensor | None) -> torch.Tensor:
    """Mean of ``values [*B, ...]`` over the valid batch positions ``mask [*B]`` (and every trailing dim)."""
    if mask is None:
        return values.mean()
    weight = mask.reshape(*mask.shape, *([1] * (values.ndim - mask.ndim))).expand_as(values)
    return torch.where(weight, values, torch.zeros_like(values)).sum() / weight.sum().clamp_min(1)


def next_step(tensordict: TensorDictBase, owner: str) -> TensorDictBase:
    """A shallow copy of ``tensordict["next"]`` to run networks on without touching the input."""
    nxt = tensordict.get(keys.NEXT, None)
    if nxt is None:
        raise KeyError(f"{owner}: the input tensordict has no 'next' entries (next observations, reward, done).")
    nxt = nxt.copy()
    if keys.IS_INIT in nxt.keys():  # a next step is never an episode start
        nxt.set(keys.IS_INIT, torch.zeros_like(nxt.get(keys.IS_INIT)))
    return nxt


def extended_sequence(tensordict: TensorDictBase, in_keys: list[NestedKey]) -> TensorDictBase | None:
    """The ``[*B, T + 1]`` sequence ``root_0 … root_{T-1}, next_{T-1}`` of ``in_keys``, when it is exact.

    It is exact when every ``"next"`` step equals the following root step on ``in_keys`` and no
    episode starts after ``t = 0`` (``"is_init"``), which always holds for episode-replay batches.
    One recurrent pass over ``T + 1`` steps then gives both the values at ``t`` and at ``t + 1``
    (PyMARL's layout) instead of a sequence pass plus a step pass. Returns ``None`` otherwise.
    """
    if tensordict.batch_dims < 1 or tensordict.shape[-1] < 1:
        return None
    nxt = tensordict.get(keys.NEXT, None)
    if nxt is None:
        return None
    root_keys = set(tensordict.keys(True, True))
    next_keys = set(nxt.keys(True, True))
    present = []
    for key in dict.fromkeys(in_keys):
        if key == keys.IS_INIT:
            continue
        in_root, in_next = key in root_keys, key in next_keys
        if in_root != in_next:
            return None
        if in_root:
            present.append(key)
    time_dim = tensordict.batch_dims - 1
    steps = tensordict.shape[-1]
    views = {key: _shifted_view(tensordict.get(key), nxt.get(key), time_dim) for key in present}
    if all(view is not None for view in views.values()):  # root and next share memory: no copy, no check
        extended = tensordict.select(*present).empty(batch_size=[*tensordict.batch_size[:-1], steps + 1])
        for key, view in views.items():
            extended.set(key, view)
        return _with_is_init(extended, tensordict, time_dim)
    for key in present:  # next_t == root_{t+1} on every input, compared in place
        later = tensordict.get(key).narrow(time_dim, 1, steps - 1) if steps > 1 else None
        if later is not None and not torch.equal(later, nxt.get(key).narrow(time_dim, 0, steps - 1)):
            return None
    root, following = tensordict.select(*present), nxt.select(*present)
    return _with_is_init(torch.cat([root, following[..., -1:]], dim=time_dim), tensordict, time_dim)


def _with_is_init(extended: TensorDictBase, tensordict: TensorDictBase, time_dim: int) -> TensorDictBase | None:
    """Adds the root ``"is_init"`` (false at the extra step); ``None`` when an episode starts after t = 0."""
    is_init = tensordict.get(keys.IS_INIT, None)
    if is_init is not None:
        if bool(is_init.reshape(*tensordict.batch_size, -1)[..., 1:, :].any()):
            return None
        last = torch.zeros_like(is_init.narrow(time_dim, 0, 1))
        extended.set(keys.IS_INIT, torch.cat([is_init, last], dim=time_dim))
    return extended


def _shifted_view(root: torch.Tensor, following: torch.Tensor, time_dim: int) -> torch.Tensor | None:
    """The ``T + 1`` view when ``following`` is ``root`` shifted by one step in the same memory.

    Episode replay samples store each episode once (``T + 1`` observations) and give the root and
    ``"next"`` entries as two overlapping views of it; then the extended sequence is that memory.
    """
    if root.shape != following.shape or root.stride() != following.stride() or root.dtype != following.dtype:
        return None
    if root.device != following.device or root.untyped_storage().data_ptr() != following.untyped_storage().data_ptr():
        return None
    if following.storage_offset() - root.storage_offset() != root.stride(time_dim):
        return None
    shape = list(root.shape)
    shape[time_dim] += 1
    return root.as_strided(shape, root.stride(), root.storage_offset())


def split_time(value: torch.Tensor, time_dim: int, steps: int) -> tuple[torch.Tensor, torch.Tensor]:
    """``(value[:T], value[1:T+1])`` along ``time_dim`` of a ``T + 1`` sequence."""
    return value.narrow(time_dim, 0, steps), value.narrow(time_dim, 1, steps)


class OptionalKeysLoss(LossModule):
    """A :class:`~torchrl.objectives.LossModule` whose ``action_mask`` and padding ``mask`` keys can be switched off.

    TorchRL's ``set_keys(name=None)`` restores a key's default. For these two keys ``None`` means "not in the data":
    every action is legal (an env without action masks, such as MPE) or every step is valid (unpadded batches).
    """

    OPTIONAL_KEYS = ("action_mask", "mask")

    def set_keys(self, **kwargs) -> None:
        """As :meth:`LossModule.set_keys`; ``action_mask=None`` / ``mask=None`` stop the loss reading that entry."""
        switched_off = [name for name in self.OPTIONAL_KEYS if name in kwargs and kwargs[name] is None]
        super().set_keys(**kwargs)
        for name in switched_off:
            setattr(self.tensor_keys, name, None)


class LANLoss(OptionalKeysLoss):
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
        ValueError: bad options or shapes.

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
        ...                                      "terminated": torch.zeros(B, T, 1, dtype=torch.bool)}, [B, T])},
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
        """

        advantage: NestedKey = keys.AGENT_ADVANTAGE
        state_value: NestedKey = keys.STATE_VALUE
        agent_features: NestedKey = AGENT_HISTORY
        action: NestedKey = keys.AGENT_ACTION
        action_mask: NestedKey | None = keys.AGENT_ACTION_MASK
        reward: NestedKey = keys.REWARD
        terminated: NestedKey = keys.TERMINATED
        mask: NestedKey | None = PADDING_MASK

    tensor_keys: _AcceptedKeys
    default_keys = _AcceptedKeys
    default_value_estimator = ValueEstimators.TD0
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
    ) -> None:
        super().__init__()
        for name, network in (("advantage_network", advantage_network), ("value_network", value_network)):
            if not isinstance(network, TensorDictModuleBase):
                raise TypeError(f"LANLoss: {name} must be a TensorDictModule; got {type(network).__name__}.")
        self.action_space = _check_action_space(action_space)
        self.loss_function = _check_loss_function(loss_function)
        self.double_q = bool(double_q)
        self.mean_advantage = bool(mean_advantage)
        self.detach_agent_features = bool(detach_agent_features)
        self.delay_value = bool(delay_value)
        self.convert_to_functional(advantage_network, "advantage_network", create_target_params=self.delay_value)
        self.convert_to_functional(value_network, "value_network", create_target_params=self.delay_value)
        self.gamma = 0.99

    # ------------------------------------------------------------------ TorchRL conventions
    def make_value_estimator(self, value_type: ValueEstimators | None = None, **hyperparams) -> None:
        """Sets the discount: ``loss.make_value_estimator(gamma=0.99)`` (TD(0), the only estimator).

        Args:
            value_type: ``None`` or ``ValueEstimators.TD0`` (LAN disables TD(λ), thesis §3.6.2).

        Keyword Args:
            gamma: the discount factor in ``(0, 1]``. Defaults to 0.99.

        Raises:
            NotImplementedError: another estimator.
            TypeError: other hyper-parameters.
        """
        if value_type is None:
            value_type = self.default_value_estimator
        if value_type != ValueEstimators.TD0:
            raise NotImplementedError(f"{type(self).__name__} supports only the TD(0) target; got {value_type}.")
        gamma = hyperparams.pop("gamma", 0.99)
        hyperparams.pop("device", None)
        if hyperparams:
            raise TypeError(f"{type(self).__name__}.make_value_estimator: unexpected {sorted(hyperparams)}.")
        gamma = float(gamma)
        if not 0.0 < gamma <= 1.0:
            raise ValueError(f"gamma must be in (0, 1]; got {gamma}.")
        self.gamma = gamma
        self.value_type = value_type

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        pass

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
            raise ValueError(f"LANLoss: {self.tensor_keys.state_value!r} must be [*B, 1]; got {tuple(value.shape)}.")
        return value

    def _run(self, tensordict: TensorDictBase, params: TensorDictBase, value_params: TensorDictBase,
             *, detach: bool = False, value_steps: slice | None = None,
             valid: torch.Tensor | None = None) -> TensorDictBase:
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
        action = require(tensordict, k.action, name)
        reward = require(tensordict, keys.next_key(k.reward), name)
        terminated = require(tensordict, keys.next_key(k.terminated), name)
        batch_ndim = tensordict.batch_dims
        mask = valid_mask(tensordict, k.mask, tensordict.batch_size)

        extended = extended_sequence(tensordict, self._network_in_keys())
        if extended is not None:  # one pass over T + 1 steps gives t and t + 1
            time_dim, steps = tensordict.batch_dims - 1, tensordict.shape[-1]
            online = extended.copy()  # V is needed at t (online) and at t + 1 (target) only
            value = self._value(self._run(online, self.advantage_network_params, self.value_network_params,
                                          detach=self.detach_agent_features, value_steps=slice(0, steps),
                                          valid=mask))
            advantage, next_online_adv = split_time(self._advantages(online), time_dim, steps)
            with torch.no_grad():
                target = extended.copy()
                next_value = self._value(self._run(target, self.target_advantage_network_params,
                                                   self.target_value_network_params, value_steps=slice(1, None),
                                                   valid=mask))
                next_target_adv = split_time(self._advantages(target), time_dim, steps)[1]
                legal = None
                if k.action_mask is not None:
                    legal = split_time(require(extended, k.action_mask, name), time_dim, steps)[1]
        else:  # sequence pass, then one step from each t's hidden state to t + 1
            online = tensordict.copy()
            self._run(online, self.advantage_network_params, self.value_network_params,
                      detach=self.detach_agent_features, valid=mask)
            advantage, value = self._advantages(online), self._value(online)
            with torch.no_grad():
                target = tensordict.copy()
                with self.target_advantage_network_params.to_module(self.advantage_network):
                    self.advantage_network(target)
                target_next = next_step(target, name)
                with set_recurrent_mode(False):
                    self._run(target_next, self.target_advantage_network_params, self.target_value_network_params,
                              valid=mask)
                next_target_adv, next_value = self._advantages(target_next), self._value(target_next)
                legal = None if k.action_mask is None else require(target_next, k.action_mask, name)
                next_online_adv = None
                if self.double_q:
                    online_next = next_step(online, name)
                    with set_recurrent_mode(False), self.advantage_network_params.data.to_module(
                        self.advantage_network
                    ):
                        self.advantage_network(online_next)
                    next_online_adv = self._advantages(online_next)

        chosen = chosen_values(advantage, action, self.action_space)  # [*B, N]
        proxy = value + chosen  # Q̃_i = V + A_i(a_i)
        with torch.no_grad():
            selector = next_online_adv.detach() if self.double_q else next_target_adv
            next_action = masked_argmax(selector, legal)
            next_chosen = next_target_adv.gather(-1, next_action.unsqueeze(-1)).squeeze(-1)
            not_done = 1.0 - per_step(terminated, batch_ndim).to(value.dtype)
            target_value = per_step(reward, batch_ndim).to(value.dtype) + self.gamma * not_done * (
                next_value + next_chosen
            )

        if target_value.shape != proxy.shape:
            raise ValueError(
                f"{name}: the target has shape {tuple(target_value.shape)} but the proxy {tuple(proxy.shape)}; "
                "the reward and terminated entries must be [*B, 1] (team) or [*B, n_agents] (per agent)."
            )
        loss = distance_loss(proxy, target_value, self.loss_function)
        with torch.no_grad():
            diagnostics = {
                "state_value": masked_mean(value, mask),
                "advantage": masked_mean(chosen, mask),
                "target_value": masked_mean(target_value, mask),
                "td_error": masked_mean((target_value - proxy).abs(), mask),
            }
        return TensorDict({"loss_td": masked_mean(loss, mask), **diagnostics}, batch_size=[])
