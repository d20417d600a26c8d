"""A2C heads on a feature key, and the GRU history encoder of the R-A2C baseline (thesis §2.3.3, §5.5).

Both algorithms of :mod:`torchrl_statebelief.recipes.wbu` (``trainers/wbu_popgym.py``) run TorchRL's
``A2CLoss`` with the same two heads, built by :func:`make_actor_critic`: separate policy and value MLPs
([WBU code]: [128]) that read one feature key.

* WBU: the key is ``"sub_belief"``, written without gradient by
  :class:`~torchrl_statebelief.transforms.belief_transform.BeliefTransform`.
* R-A2C: the key is ``"rnn_embedding"``, the hidden state ``h_t = GRU(o_t, h_{t-1})`` of a
  :class:`RecurrentEncoder`. During collection :meth:`RecurrentEncoder.policy_module` steps it
  one step at a time (the hidden state travels in ``"recurrent_state"``, reset where
  ``"is_init"`` is set; :meth:`RecurrentEncoder.make_tensordict_primer` declares it on the env).
  For the update, :meth:`RecurrentEncoder.unroll` recomputes ``h_t`` *with* gradients over the
  batch's time dimension from the stored hidden state before its first step (truncated BPTT over
  the batch, the history before it detached) and also ``h'_t = GRU(o_{t+1}, h_t)`` for the value
  of the next step, which GAE reads under ``("next", "rnn_embedding")``. The A2C losses then
  train the GRU through BPTT, the heads through the usual paths.

Examples:
    >>> import torch
    >>> from tensordict import TensorDict
    >>> encoder = RecurrentEncoder(3, hidden_size=8)
    >>> obs = torch.randn(2, 6, 3)                                   # o_0 .. o_5 of 2 episodes
    >>> td = TensorDict({"observation": obs[:, :5], "recurrent_state": torch.zeros(2, 5, 8),
    ...                  "is_init": torch.zeros(2, 5, 1, dtype=torch.bool),
    ...                  "next": {"observation": obs[:, 1:]}}, [2, 5])
    >>> td = encoder.unroll(td)
    >>> td["rnn_embedding"].shape, td["rnn_embedding"].requires_grad
    (torch.Size([2, 5, 8]), True)
    >>> torch.allclose(td["next", "rnn_embedding"][:, :-1], td["rnn_embedding"][:, 1:])  # no episode ends
    True
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModule, TensorDictModuleBase
from tensordict.utils import NestedKey
from torch import Tensor, nn
from torchrl.data import Categorical, Unbounded
from torchrl.envs import TensorDictPrimer
from torchrl.modules import ProbabilisticActor, ValueOperator

from torchrl_statebelief import keys
from torchrl_statebelief.keys import RECURRENT_STATE, RNN_EMBEDDING
from torchrl_statebelief.modules.common import mlp, segment_layout, sequence_starts

__all__ = ["RecurrentEncoder", "make_actor_critic"]


def make_actor_critic(
    feature_key: NestedKey,
    feature_dim: int,
    num_actions: int,
    *,
    hidden: Sequence[int] = (128,),
    activation: type[nn.Module] = nn.ELU,
    orthogonal_init: bool = False,
) -> tuple[ProbabilisticActor, ValueOperator]:
    """Separate policy (categorical) and value MLPs reading ``feature_key``.

    Args:
        feature_key: the input key (``"sub_belief"`` for WBU, ``"rnn_embedding"`` for R-A2C).
        feature_dim: its size.
        num_actions: number of discrete actions.

    Keyword Args:
        hidden: hidden widths of each MLP. Defaults to ``(128,)``.
        activation: activation class. Defaults to :class:`torch.nn.ELU`.
        orthogonal_init: POPGym's baseline initialisation (``popgym/baselines/ray_models/base_model.py``, the
            authors' R-A2C): orthogonal hidden weights, output weights drawn from N(0, 0.01²), so the first
            policy is near uniform and the first values near 0. Defaults to ``False`` (PyTorch's defaults).

    Returns:
        ``(actor, critic)``: a ``ProbabilisticActor`` writing ``"logits"``, ``"action"`` and its
        log-probability, and a ``ValueOperator`` writing ``"state_value"``.

    Examples:
        >>> from tensordict import TensorDict
        >>> actor, critic = make_actor_critic("sub_belief", 6, 3, hidden=(8,))
        >>> td = critic(actor(TensorDict({"sub_belief": torch.zeros(4, 6)}, [4])))
        >>> td["action"].shape, td["state_value"].shape
        (torch.Size([4]), torch.Size([4, 1]))
    """
    policy_mlp, value_mlp = (mlp(feature_dim, hidden, out, activation=activation) for out in (num_actions, 1))
    if orthogonal_init:
        for net in (policy_mlp, value_mlp):
            _orthogonal_init(net, small_output=True)
    policy_net = TensorDictModule(policy_mlp, in_keys=[feature_key], out_keys=["logits"])
    actor = ProbabilisticActor(
        policy_net,
        in_keys=["logits"],
        distribution_class=torch.distributions.Categorical,
        spec=Categorical(num_actions),
        return_log_prob=True,
    )
    critic = ValueOperator(value_mlp, in_keys=[feature_key])
    return actor, critic


def _orthogonal_init(net: nn.Sequential, *, small_output: bool) -> None:
    """POPGym's init: orthogonal weights for the linear layers of ``net`` (biases as they are); with
    ``small_output`` the last one's weights are drawn from N(0, 0.01²) instead."""
    linears = [module for module in net if isinstance(module, nn.Linear)]
    for layer in linears[:-1] if small_output else linears:
        nn.init.orthogonal_(layer.weight)
    if small_output:
        nn.init.normal_(linears[-1].weight, std=0.01)


class _EncoderStep(TensorDictModuleBase):
    """One collection step of a :class:`RecurrentEncoder` (no gradient is needed there)."""

    def __init__(self, encoder: RecurrentEncoder) -> None:
        super().__init__()
        self.encoder = encoder
        self.in_keys = [encoder.observation_key, RECURRENT_STATE, keys.IS_INIT]
        self.out_keys = [RNN_EMBEDDING, (keys.NEXT, RECURRENT_STATE)]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        enc = self.encoder
        observation = tensordict.get(enc.observation_key)
        batch = observation.shape[:-1]
        previous = tensordict.get(RECURRENT_STATE, None)
        if previous is None:
            previous = observation.new_zeros(*batch, enc.hidden_size)
        is_init = tensordict.get(keys.IS_INIT, None)
        hidden = enc.step(observation, previous, None if is_init is None else is_init.reshape(batch))
        tensordict.set(RNN_EMBEDDING, hidden)
        tensordict.set((keys.NEXT, RECURRENT_STATE), hidden)
        return tensordict


class RecurrentEncoder(nn.Module):
    """R-A2C's history encoder ``h_t = GRU(o_t, h_{t-1})`` (``h_{-1} = 0`` at every episode start).

    Args:
        observation_dim: observation feature size.

    Keyword Args:
        hidden_size: GRU width. Defaults to 128.
        observation_key: what it reads. Defaults to ``"observation"``.
        input_projection: ``None`` (the default) feeds the observation to the GRU as it is; a width ``P``
            first maps it through ``Linear(D, P) → LayerNorm(P)`` (no affine) ``→ Linear(P, P) → LeakyReLU``,
            orthogonally initialised: POPGym's baseline GRU model (its ``feature_map`` and preprocessor,
            ``popgym/baselines/ray_models/base_model.py``), which the authors' R-A2C ran.

    Examples:
        >>> import torch
        >>> encoder = RecurrentEncoder(2, hidden_size=4)
        >>> h = encoder.step(torch.ones(3, 2), torch.ones(3, 4), torch.tensor([True, False, False]))
        >>> torch.allclose(h[0], encoder.step(torch.ones(1, 2), torch.zeros(1, 4))[0])   # reset row
        True
    """

    def __init__(
        self,
        observation_dim: int,
        *,
        hidden_size: int = 128,
        observation_key: NestedKey = keys.OBSERVATION,
        input_projection: int | None = None,
    ) -> None:
        super().__init__()
        sizes = [("observation_dim", observation_dim), ("hidden_size", hidden_size)]
        for name, value in sizes + (
            [] if input_projection is None else [("input_projection", input_projection)]
        ):
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"{name} must be a positive int, got {value!r}.")
        self.observation_dim = observation_dim
        self.hidden_size = hidden_size
        self.observation_key = observation_key
        if input_projection is None:
            self.project = nn.Identity()
        else:
            self.project = nn.Sequential(
                nn.Linear(observation_dim, input_projection),
                nn.LayerNorm(input_projection, elementwise_affine=False),
                nn.Linear(input_projection, input_projection),
                nn.LeakyReLU(),
            )
            _orthogonal_init(self.project, small_output=False)
        self.cell = nn.GRUCell(observation_dim if input_projection is None else input_projection, hidden_size)

    def step(self, observation: Tensor, previous: Tensor, is_init: Tensor | None = None) -> Tensor:
        """``h_t`` from ``o_t`` ``[*B, D]`` and ``h_{t-1}`` ``[*B, H]``, zeroed where ``is_init`` ``[*B]``."""
        if observation.shape[-1] != self.observation_dim:
            raise ValueError(
                f"RecurrentEncoder: {self.observation_key!r} must have {self.observation_dim} features, "
                f"got shape {tuple(observation.shape)}."
            )
        if is_init is not None:
            previous = torch.where(is_init[..., None], torch.zeros_like(previous), previous)
        batch = observation.shape[:-1]
        features = self.project(observation.reshape(-1, self.observation_dim).float())
        out = self.cell(features, previous.reshape(-1, self.hidden_size))
        return out.reshape(*batch, self.hidden_size)

    def policy_module(self) -> TensorDictModuleBase:
        """The collection-time module: writes ``"rnn_embedding"`` and ``("next", "recurrent_state")``."""
        return _EncoderStep(self)

    def make_tensordict_primer(self) -> TensorDictPrimer:
        """Declares ``"recurrent_state"`` (zeros at reset) on the env, as TorchRL's ``GRUModule`` primer."""
        return TensorDictPrimer(
            {RECURRENT_STATE: Unbounded(shape=(self.hidden_size,))}, reset_key="_reset", expand_specs=True
        )

    def unroll(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Writes ``"rnn_embedding"`` and ``("next", "rnn_embedding")`` with gradients, time = last batch dim.

        The hidden state before the first step is the stored ``"recurrent_state"`` (detached);
        inside the batch it is recomputed, and reset where ``"is_init"`` is set. A flat batch ``[B*T]``
        is split into its trajectories where ``"is_init"`` is set, where ``("collector", "traj_ids")``
        changes or after a ``("next", "done" | "truncated")`` flag (see
        :func:`~torchrl_statebelief.modules.common.sequence_starts`; ``SliceSampler`` marks the end of
        each slice so); each starts from its stored ``"recurrent_state"``, as the rows of a ``[B, T]`` batch.

        Raises:
            KeyError: a key the unroll needs is missing.
        """
        for key in (self.observation_key, (keys.NEXT, self.observation_key), RECURRENT_STATE, keys.IS_INIT):
            if tensordict.get(key, None) is None:
                raise KeyError(f"RecurrentEncoder.unroll reads {key!r}, which the batch does not have.")
        if tensordict.batch_dims < 1:
            raise ValueError("RecurrentEncoder.unroll needs a batch with a time dimension (the last one).")
        observation = tensordict.get(self.observation_key)
        next_observation = tensordict.get((keys.NEXT, self.observation_key))
        is_init = tensordict.get(keys.IS_INIT).reshape(tensordict.batch_size)
        stored = tensordict.get(RECURRENT_STATE)
        starts = None
        if tensordict.batch_dims == 1:
            starts = sequence_starts(tensordict, "RecurrentEncoder.unroll")
        if starts is not None and bool(starts[1:].any()):  # a flat batch of several trajectories
            segment, position, rows, steps = segment_layout(starts)
            index = (segment, position)
            padded = [
                value.new_zeros(rows, steps, *value.shape[1:]).index_put(index, value)
                for value in (observation, next_observation, is_init)
            ]
            hidden = stored[starts].detach()
            embeddings, nexts = self._unroll_rows(*padded, hidden)
            embeddings, nexts = embeddings[index], nexts[index]
        else:
            embeddings, nexts = self._unroll_rows(
                observation, next_observation, is_init, stored[..., 0, :].detach()
            )
        tensordict.set(RNN_EMBEDDING, embeddings)
        tensordict.set((keys.NEXT, RNN_EMBEDDING), nexts)
        return tensordict

    def _unroll_rows(
        self, observation: Tensor, next_observation: Tensor, is_init: Tensor, hidden: Tensor
    ) -> tuple[Tensor, Tensor]:
        """``(h_t, GRU(o_{t+1}, h_t))`` ``[*B, T, H]`` of the rows ``[*B, T]`` from the states ``[*B, H]``."""
        embeddings, nexts = [], []
        for t in range(observation.shape[is_init.ndim - 1]):
            hidden = self.step(observation[..., t, :], hidden, is_init[..., t])
            embeddings.append(hidden)
            nexts.append(self.step(next_observation[..., t, :], hidden))
        return torch.stack(embeddings, -2), torch.stack(nexts, -2)
