"""A multi-agent GRU for TorchRL: one recurrent cell per agent, run step by step or over whole sequences.

TorchRL's :class:`~torchrl.modules.GRUModule` handles one hidden state per batch element;
multi-agent tensordicts carry an agent dimension right after the batch dimensions
(``[*B, n_agents, ...]``, TorchRL's group convention). :class:`MultiAgentGRU` flattens that
agent dimension into the batch, so every agent runs the same cell (``share_params=True``, the
default) or its own (``share_params=False``), and follows ``GRUModule``'s protocol:

* **collection** (recurrent mode off, the default): one step. The hidden state is read from
  ``("agents", "hidden")`` (zeros when absent), reset to zero where the root ``"is_init"`` flag
  (TorchRL's :class:`~torchrl.envs.InitTracker`) is set, and the new hidden state is written to
  ``("next", "agents", "hidden")`` so that ``step_mdp`` carries it to the next step. Register
  the hidden state in the env with :meth:`MultiAgentGRU.make_tensordict_primer`.
* **training** (inside :class:`~torchrl.modules.set_recurrent_mode` ``(True)``, which every
  TorchRL ``LossModule`` forward sets): the last batch dimension is time. The sequence is
  unrolled from the stored hidden state at ``t = 0`` — or from zeros where ``is_init`` is set
  there or no hidden state is stored, which is how PyMARL trains (no stored hidden states) —
  and restarted from zeros wherever ``is_init`` is set later in the sequence. A flat batch ``[B*T]``
  (what TorchRL's ``SliceSampler`` returns) is split into its trajectories — where ``is_init`` is set,
  where ``("collector", "traj_ids")`` changes, after a ``("next", "done" | "truncated")`` flag (see
  :func:`~torchrl_statebelief.modules.common.sequence_starts`) — and each is unrolled from its stored
  hidden state (zeros at an episode start), as the rows of a ``[B, T]`` batch; a flat batch that marks
  none of these is refused (``ValueError``) rather than unrolled as one long sequence.

Both modes give the same numbers: unrolling step by step equals the sequence pass.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey
from torch import nn
from torchrl.data import Composite, Unbounded
from torchrl.modules.tensordict_module.rnn import recurrent_mode

from torchrl_statebelief import keys
from torchrl_statebelief.modules.common import packed_layout, positive_int, segment_layout, sequence_starts
from torchrl_statebelief.modules.packed_gru import packed_gru

__all__ = ["AGENT_HIDDEN", "AGENT_HISTORY", "MultiAgentGRU", "agent_primer", "set_with_groups"]

AGENT_HIDDEN = (keys.AGENTS, "hidden")
"""Default key of the carried recurrent state ``[*B, n_agents, hidden_size]``."""
AGENT_HISTORY = (keys.AGENTS, "history")
"""Default key of the GRU output τ_i^t (the hidden state after reading step ``t``)."""
PADDED_ABOVE = 0.75
"""A flat batch whose trajectories fill at least this share of the padded ``[S, L]`` layout runs padded
(``nn.GRU`` per step is faster than the packed recurrence when there is little padding to skip)."""


def set_with_groups(tensordict: TensorDictBase, key: NestedKey, value: torch.Tensor) -> None:
    """``tensordict.set(key, value)``, creating missing sub-tensordicts with the batch size of their group.

    Writing ``("next", "agents", "hidden")`` before the env has filled ``"next"`` would create a
    ``"next"/"agents"`` sub-tensordict with the root batch size only; collectors then fail to stack it
    with the env's ``[*B, n_agents]`` group. This gives ``("next", *group)`` the batch size of the
    root's ``group`` when that exists.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> td = TensorDict({("agents", "x"): torch.zeros(2, 3, 1)}, [2])
        >>> td["agents"].batch_size = [2, 3]
        >>> set_with_groups(td, ("next", "agents", "h"), torch.zeros(2, 3, 4))
        >>> td["next", "agents"].batch_size
        torch.Size([2, 3])
    """
    key = key if isinstance(key, tuple) else (key,)
    parent = tensordict
    for depth, name in enumerate(key[:-1]):
        child = parent.get(name, None)
        if child is None:
            batch = parent.batch_size
            if key[0] == keys.NEXT and depth >= 1:
                mirror = tensordict.get(key[1 : depth + 1], None)
                if isinstance(mirror, TensorDictBase):
                    batch = mirror.batch_size
            child = parent.empty(batch_size=batch) if hasattr(parent, "empty") else None
            parent.set(name, child)
            child = parent.get(name)
        parent = child
    parent.set(key[-1], value)


def agent_primer(
    entries: dict[NestedKey, tuple[int, ...]], n_agents: int, *, reset_key: NestedKey | None = None
):
    """A :class:`~torchrl.envs.TensorDictPrimer` for per-agent entries ``{key: (n_agents, *features)}``.

    ``reset_key`` names the env's reset entry where it has several (TorchRL's ``PettingZooWrapper`` has a root
    ``"_reset"`` and one per group): ``"_reset"`` resets the entries when the whole env resets.

    Nested keys get group composites of shape ``(n_agents,)``, so that the env's specs (and the
    tensordicts collectors pre-allocate from them) keep the agent dimension of the group: a primer
    built from a flat ``{("agents", "hidden"): spec}`` dict gives the group the env's batch size only,
    which breaks collectors.

    Examples:
        >>> primer = agent_primer({("agents", "hidden"): (3, 8)}, n_agents=3)
        >>> primer.primers["agents"].shape, primer.primers["agents", "hidden"].shape
        (torch.Size([3]), torch.Size([3, 8]))
    """
    from torchrl.envs import TensorDictPrimer

    root = Composite()
    for key, shape in entries.items():
        key = key if isinstance(key, tuple) else (key,)
        parent = root
        for name in key[:-1]:
            if name not in parent.keys():
                parent[name] = Composite(shape=(n_agents,))
            parent = parent[name]
        parent[key[-1]] = Unbounded(shape=tuple(shape))
    return TensorDictPrimer(root, expand_specs=True, reset_key=reset_key)


def _as_key(key: NestedKey) -> NestedKey:
    if isinstance(key, list):
        return tuple(key)
    return key


class MultiAgentGRU(TensorDictModuleBase):
    """A single-layer GRU applied to every agent of a multi-agent tensordict.

    Args:
        input_size: features per agent of the input entry.
        hidden_size: size of the hidden state τ_i.
        n_agents: number of agents (the size of the dimension right after the batch dims).

    Keyword Args:
        share_params: one GRU for all agents (default) or one per agent.
        in_keys: ``[input, hidden, is_init]``. Defaults to
            ``[("agents", "embedding"), ("agents", "hidden"), "is_init"]``.
        out_keys: ``[output, ("next", <hidden>)]``. Defaults to
            ``[("agents", "history"), ("next", "agents", "hidden")]``. The second one must be the
            hidden key under ``"next"`` (what :meth:`make_tensordict_primer` expects).
        default_recurrent_mode: the mode used outside any ``set_recurrent_mode`` context.
            Defaults to ``False`` (one step, for collection).
        device: where the parameters live.

    Raises:
        ValueError: a bad size, or keys that do not follow the protocol above.
        KeyError: at call time, the input entry is missing (the message names it).

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl.modules import set_recurrent_mode
        >>> gru = MultiAgentGRU(4, 8, n_agents=3)
        >>> seq = TensorDict({("agents", "embedding"): torch.randn(2, 5, 3, 4)}, batch_size=[2, 5])
        >>> with set_recurrent_mode(True):
        ...     out = gru(seq.clone())
        >>> out["agents", "history"].shape
        torch.Size([2, 5, 3, 8])
        >>> step = seq[:, 0].clone()                      # collection: one step at a time
        >>> step["is_init"] = torch.ones(2, 1, dtype=torch.bool)
        >>> torch.allclose(gru(step)["agents", "history"], out["agents", "history"][:, 0], atol=1e-6)
        True
    """

    def __init__(
        self,
        input_size: int,
        hidden_size: int,
        n_agents: int,
        *,
        share_params: bool = True,
        in_keys: Sequence[NestedKey] | None = None,
        out_keys: Sequence[NestedKey] | None = None,
        default_recurrent_mode: bool = False,
        device: torch.device | str | None = None,
    ) -> None:
        super().__init__()
        self.input_size = positive_int("input_size", input_size)
        self.hidden_size = positive_int("hidden_size", hidden_size)
        self.n_agents = positive_int("n_agents", n_agents)
        self.share_params = bool(share_params)
        if in_keys is None:
            in_keys = [(keys.AGENTS, "embedding"), AGENT_HIDDEN, keys.IS_INIT]
        in_keys = [_as_key(key) for key in in_keys]
        if len(in_keys) == 2:
            in_keys = [*in_keys, keys.IS_INIT]
        if len(in_keys) != 3:
            raise ValueError(f"MultiAgentGRU takes in_keys [input, hidden, is_init]; got {in_keys}.")
        if out_keys is None:
            out_keys = [AGENT_HISTORY, keys.next_key(in_keys[1])]
        out_keys = [_as_key(key) for key in out_keys]
        if len(out_keys) != 2:
            raise ValueError(f"MultiAgentGRU takes out_keys [output, ('next', hidden)]; got {out_keys}.")
        hidden_in = in_keys[1] if isinstance(in_keys[1], tuple) else (in_keys[1],)
        hidden_out = out_keys[1] if isinstance(out_keys[1], tuple) else (out_keys[1],)
        if hidden_out != (keys.NEXT, *hidden_in):
            raise ValueError(
                f"out_keys[1] must be the hidden key under 'next' ({(keys.NEXT, *hidden_in)}); "
                f"got {out_keys[1]}."
            )
        self.in_keys = in_keys
        self.out_keys = out_keys
        self.default_recurrent_mode = bool(default_recurrent_mode)
        n_cells = 1 if self.share_params else self.n_agents
        self.grus = nn.ModuleList(
            nn.GRU(self.input_size, self.hidden_size, device=device) for _ in range(n_cells)
        )

    # ------------------------------------------------------------------ helpers
    @property
    def recurrent_mode(self) -> bool:
        """Whether calls unroll a sequence (the last batch dim is time) or take one step."""
        mode = recurrent_mode()
        return self.default_recurrent_mode if mode is None else bool(mode)

    def make_tensordict_primer(self, *, reset_key: NestedKey | None = None):
        """A :class:`~torchrl.envs.TensorDictPrimer` registering the hidden state in an env.

        Append it to a :class:`~torchrl.envs.TransformedEnv` (with an
        :class:`~torchrl.envs.InitTracker`) so the hidden state starts at zero and travels from
        step to step in collectors. ``reset_key``: see :func:`agent_primer`.

        Examples:
            >>> MultiAgentGRU(4, 8, n_agents=3).make_tensordict_primer().primers["agents", "hidden"].shape
            torch.Size([3, 8])
        """
        return agent_primer(
            {self.in_keys[1]: (self.n_agents, self.hidden_size)}, self.n_agents, reset_key=reset_key
        )

    def _run(self, x: torch.Tensor, h0: torch.Tensor) -> torch.Tensor:
        """GRU over ``x [M, T, N, F]`` from ``h0 [M, N, H]``; returns ``[M, T, N, H]``."""
        M, T, N, F = x.shape
        # time-major: a step (T = 1, collection) is a plain reshape, and a sequence needs no
        # batch-first transposes inside nn.GRU
        if self.share_params:
            flat = x.transpose(0, 1).reshape(T, M * N, F)
            out, _ = self.grus[0](flat, h0.reshape(1, M * N, self.hidden_size))
            return out.view(T, M, N, self.hidden_size).transpose(0, 1)
        outs = [
            self.grus[i](x[:, :, i].transpose(0, 1), h0[:, i].unsqueeze(0).contiguous())[0] for i in range(N)
        ]
        return torch.stack(outs, dim=2).transpose(0, 1)

    def _check_agents(self, x: torch.Tensor, key: NestedKey) -> None:
        if x.ndim < 2 or x.shape[-2] != self.n_agents or x.shape[-1] != self.input_size:
            raise ValueError(
                f"MultiAgentGRU expects {key!r} of shape [*B, n_agents={self.n_agents}, "
                f"input_size={self.input_size}]; got {tuple(x.shape)}."
            )

    # ------------------------------------------------------------------ forward
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        in_key, hidden_key, init_key = self.in_keys
        x = tensordict.get(in_key, None)
        if x is None:
            raise KeyError(f"MultiAgentGRU: the input entry {in_key!r} is missing from the tensordict.")
        self._check_agents(x, in_key)
        hidden = tensordict.get(hidden_key, None)
        is_init = tensordict.get(init_key, None)
        N, H = self.n_agents, self.hidden_size
        if self.recurrent_mode:
            out = self._sequence(tensordict, x, hidden, is_init)
        else:
            batch = x.shape[:-2]
            if hidden is None:
                hidden = x.new_zeros(*batch, N, H)
            if is_init is not None:
                reset = is_init.reshape(*batch, 1, 1).to(torch.bool)
                hidden = torch.where(reset, torch.zeros_like(hidden), hidden)
            M = batch.numel()
            out = self._run(x.reshape(M, 1, N, -1), hidden.reshape(M, N, H)).reshape(*batch, N, H)
        set_with_groups(tensordict, self.out_keys[0], out)
        set_with_groups(tensordict, self.out_keys[1], out)
        return tensordict

    def _sequence(
        self,
        tensordict: TensorDictBase,
        x: torch.Tensor,
        hidden: torch.Tensor | None,
        is_init: torch.Tensor | None,
    ) -> torch.Tensor:
        if tensordict.batch_dims < 1:
            raise ValueError(
                "MultiAgentGRU in recurrent mode needs a tensordict with a time dimension (its last)."
            )
        if tensordict.batch_dims == 1:  # a flat batch: split into its trajectories, or refused
            starts = sequence_starts(tensordict, type(self).__name__, is_init_key=self.in_keys[2])
            if bool(starts[1:].any()):
                return self._segments(x, hidden, is_init, starts)
        N, H = self.n_agents, self.hidden_size
        lead = x.shape[: tensordict.batch_dims - 1]
        T = x.shape[tensordict.batch_dims - 1]
        M = lead.numel()
        x = x.reshape(M, T, N, -1)
        h0 = x.new_zeros(M, N, H) if hidden is None else hidden.reshape(M, T, N, H)[:, 0]
        if is_init is None:
            resets = None
        else:
            resets = is_init.reshape(M, T).to(torch.bool)
            h0 = torch.where(resets[:, 0, None, None], torch.zeros_like(h0), h0)
        if resets is None or not bool(resets[:, 1:].any()):
            out = self._run(x, h0)
        else:  # restart from zeros wherever an episode starts inside the sequence
            steps, h = [], h0
            for t in range(T):
                if t > 0:
                    h = torch.where(resets[:, t, None, None], torch.zeros_like(h), h)
                h = self._run(x[:, t : t + 1], h)[:, 0]
                steps.append(h)
            out = torch.stack(steps, dim=1)
        return out.reshape(*lead, T, N, H)

    def _segments(
        self, x: torch.Tensor, hidden: torch.Tensor | None, is_init: torch.Tensor | None, starts: torch.Tensor
    ) -> torch.Tensor:
        """The sequence pass over a flat batch ``x [T, N, F]`` holding several trajectories (``starts [T]``).

        Each starts from its stored hidden state at its first step (zeros where ``is_init`` is set there or
        none is stored): the numbers of the same trajectories laid out as ``[S, L]`` rows. Trajectories of
        unequal lengths run packed (:func:`~torchrl_statebelief.modules.packed_gru.packed_gru`: their real
        steps only); when they fill at least ``PADDED_ABOVE`` of the padded ``[S, L]`` layout, padded
        (``nn.GRU``'s own recurrence is faster per step).
        """
        N, H = self.n_agents, self.hidden_size
        T = x.shape[0]
        first = starts.nonzero().squeeze(-1)
        S = first.numel()
        if hidden is None:
            h0 = x.new_zeros(S, N, H)
        else:
            h0 = hidden.reshape(T, N, H)[first]
            if is_init is not None:
                reset = is_init.reshape(T).to(torch.bool)[first]
                h0 = torch.where(reset[:, None, None], torch.zeros_like(h0), h0)
        segments = segment_layout(starts)
        segment, position, S, L = segments
        if T >= PADDED_ABOVE * S * L:
            padded = x.new_zeros(S, L, N, x.shape[-1]).index_put((segment, position), x)
            return self._run(padded, h0)[segment, position]
        layout = packed_layout(starts, segments=segments)
        data = x.new_empty(x.shape).index_copy_(0, layout.index, x)  # [T, N, F] in packed order
        h0 = h0[layout.sorted_indices]
        if self.share_params:  # the agents of a trajectory are N consecutive sequences
            out = packed_gru(
                self.grus[0], data.reshape(T * N, -1), h0.reshape(S * N, H), (layout.batch_sizes * N).tolist()
            ).view(T, N, H)
        else:
            sizes = layout.batch_sizes.tolist()
            out = torch.stack(
                [packed_gru(self.grus[i], data[:, i], h0[:, i], sizes) for i in range(N)], dim=1
            )
        return out[layout.index]

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(input_size={self.input_size}, hidden_size={self.hidden_size}, "
            f"n_agents={self.n_agents}, share_params={self.share_params}, in_keys={self.in_keys}, "
            f"out_keys={self.out_keys})"
        )
