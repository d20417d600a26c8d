"""``PreviousAction``: the env writes each agent's previous action, one-hot, so stock TorchRL policies drive
the library's recurrent agent networks.

:class:`~torchrl_statebelief.modules.lan.LocalAdvantageNetwork` (LAN, and the IQL / VDN / QMIX agent network)
reads the previous action ``("agents", "prev_action")`` (float one-hot ``[*B, n_agents, n_actions]``, zeros
at an episode start). :func:`~torchrl_statebelief.modules.lan.make_greedy_policy` writes it from inside the
policy (a :class:`~torchrl_statebelief.modules.lan.PreviousActionRecorder` last in the sequence); with this
transform the env writes it instead, so that any policy works, e.g. TorchRL's own
``TensorDictSequential(net, QValueModule(...), EGreedyModule(...))``, a ``RandomPolicy`` or
``env.rand_step()``.

It is a :class:`~torchrl.envs.TensorDictPrimer` of that entry (zeros at every reset, partial resets included,
and the entry in the env's observation spec, so collectors pre-allocate it and ``step_mdp`` carries it) whose
step writes the action just taken, one-hot, to ``("next", "agents", "prev_action")``. The GRU's hidden state
still needs its own primer, as TorchRL's ``GRUModule`` does: ``torchrl.modules.utils.get_primers_from_module(
policy)`` (or ``net.make_tensordict_primer()``) after an :class:`~torchrl.envs.InitTracker`. Those primers
also prime the previous action; in any order, this transform's step has the last word on it.

Examples:
    >>> import torch
    >>> from torchrl.envs import InitTracker, TransformedEnv
    >>> from torchrl_statebelief.envs import MicroBattleEnv
    >>> base = MicroBattleEnv("3m", num_envs=2, seed=0)
    >>> env = TransformedEnv(base, InitTracker())
    >>> env = env.append_transform(PreviousAction(base.n_actions, base.n_agents))
    >>> rollout = env.rollout(4)                       # random legal actions (env.rand_action)
    >>> prev = rollout["agents", "prev_action"]
    >>> bool((prev[:, 0] == 0).all())                  # zeros at the episode start
    True
    >>> bool((prev[:, 1:].argmax(-1) == rollout["agents", "action"][:, :-1]).all())
    True
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torchrl.envs import TensorDictPrimer

from torchrl_statebelief import keys
from torchrl_statebelief.modules.common import positive_int
from torchrl_statebelief.modules.lan import AGENT_PREV_ACTION
from torchrl_statebelief.modules.multi_agent_gru import agent_primer

__all__ = ["PreviousAction"]


def _tuple(key: NestedKey) -> tuple[str, ...]:
    return tuple(key) if isinstance(key, (tuple, list)) else (key,)


class PreviousAction(TensorDictPrimer):
    """Writes every agent's last action, one-hot, as the observation ``("agents", "prev_action")``.

    Zeros after a reset (of the battles reset only, on a partial reset); after a step, the one-hot of the
    ``action_key`` entry the step read. Place it in a :class:`~torchrl.envs.TransformedEnv`, next to an
    :class:`~torchrl.envs.InitTracker` and the GRU's primers.

    Args:
        n_actions: actions per agent (the size of the one-hot).
        n_agents: number of agents (the group's size).

    Keyword Args:
        action_key: the action the env reads, integer indices ``[*B, n_agents]`` (or one-hot with
            ``one_hot_actions``). Defaults to ``("agents", "action")``.
        prev_action_key: the entry written. Defaults to ``("agents", "prev_action")``, what
            :class:`~torchrl_statebelief.modules.lan.LocalAdvantageNetwork` reads.
        one_hot_actions: the action entry is already one-hot (``action_space="one_hot"``).
        reset_key: the env's reset entry where it has several (see
            :func:`~torchrl_statebelief.modules.multi_agent_gru.agent_primer`).

    Raises:
        ValueError: a non-positive size.
        KeyError: (at a step) the action entry is missing.

    Examples:
        >>> t = PreviousAction(n_actions=9, n_agents=3)
        >>> t.primers["agents", "prev_action"].shape
        torch.Size([3, 9])
    """

    def __init__(
        self,
        n_actions: int,
        n_agents: int,
        *,
        action_key: NestedKey = keys.AGENT_ACTION,
        prev_action_key: NestedKey = AGENT_PREV_ACTION,
        one_hot_actions: bool = False,
        reset_key: NestedKey | None = None,
    ) -> None:
        self.n_actions = positive_int("n_actions", n_actions)
        self.n_agents = positive_int("n_agents", n_agents)
        prev_action_key = _tuple(prev_action_key)
        primer = agent_primer({prev_action_key: (self.n_agents, self.n_actions)}, self.n_agents)
        super().__init__(primer.primers, expand_specs=True, reset_key=reset_key)
        self.action_key = _tuple(action_key)
        self.prev_action_key = prev_action_key
        self.one_hot_actions = bool(one_hot_actions)

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        action = tensordict.get(self.action_key, None)
        if action is None:
            raise KeyError(
                f"PreviousAction: the action {self.action_key!r} is missing from the step's input; pass "
                "action_key=... to the transform if the env reads its action elsewhere."
            )
        if self.one_hot_actions:
            one_hot = action.to(torch.float32)
        else:
            one_hot = torch.nn.functional.one_hot(action.long(), self.n_actions).to(torch.float32)
        key = self.prev_action_key
        parent = next_tensordict
        for depth, name in enumerate(key[:-1]):  # the group keeps its agent dim (as in the root input)
            child = parent.get(name, None)
            if child is None:
                mirror = tensordict.get(key[: depth + 1], None)
                batch = mirror.batch_size if isinstance(mirror, TensorDictBase) else parent.batch_size
                parent.set(name, parent.empty(batch_size=batch))
                child = parent.get(name)
            parent = child
        parent.set(key[-1], one_hot)
        return next_tensordict

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(n_actions={self.n_actions}, n_agents={self.n_agents}, "
            f"action_key={self.action_key!r}, prev_action_key={self.prev_action_key!r})"
        )
