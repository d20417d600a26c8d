"""``PlannerPolicy``: an online planner as a TorchRL policy on a two-phase POMDP-SR env.

The env is a :class:`~torchrl_statebelief.envs.TabularPOMDPEnv` wrapped in
:class:`~torchrl_statebelief.transforms.StateRequest` (two-phase mode) and, outside it,
:class:`~torchrl_statebelief.transforms.ExactBelief`. At a request sub-step (``"phase"`` 0) the
policy searches from ``"state_belief"`` and writes the decision to ``"request_state"``; at the
action sub-step (``"phase"`` 1) it writes ``"action"`` from the same search: the revealed
state's best action when ``"state_revealed"`` is set, else the belief's (Algorithm 3). It
never reads the privileged ``"state"``. Both action entries are written at every step, as
the env requires; the one the phase does not use is harmless.
"""

from __future__ import annotations

from typing import Protocol

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from torchrl_statebelief import keys
from torchrl_statebelief.planning.search import SearchResult

__all__ = ["Planner", "PlannerPolicy"]


class Planner(Protocol):
    """What :class:`PlannerPolicy` needs: AEMS-SR, AEMS and POMCP all have it."""

    def search(self, belief: torch.Tensor) -> SearchResult: ...


class PlannerPolicy(TensorDictModuleBase):
    """Runs ``planner.search`` at every request decision of every env of the batch.

    Args:
        planner: an object with ``search(belief) -> SearchResult``.

    Keyword Args:
        record: keep every :class:`~torchrl_statebelief.planning.SearchResult` in
            :attr:`results` (for the evaluation's expansion and error-reduction statistics).

    Examples:
        >>> import torch
        >>> from torchrl.envs import TransformedEnv
        >>> from torchrl_statebelief.envs import TabularPOMDPEnv
        >>> from torchrl_statebelief.planning import AEMSSR, blind, fib_sr
        >>> from torchrl_statebelief.pomdp import TabularPOMDP
        >>> from torchrl_statebelief.transforms import ExactBelief, StateRequest
        >>> pomdp = TabularPOMDP(torch.full((2, 2, 2), 0.5), torch.ones(2, 2, 1),
        ...                      [[1.0, -1.0], [-1.0, 1.0]], 0.5, [0.5, 0.5])
        >>> base = TabularPOMDPEnv(pomdp, num_envs=2, reset_observation=0, seed=0)
        >>> env = TransformedEnv(base, StateRequest(0.1))
        >>> env = TransformedEnv(env, ExactBelief(pomdp), auto_unwrap=False)
        >>> planner = AEMSSR(pomdp, 0.1, lower=blind(pomdp), upper=fib_sr(pomdp, 0.1),
        ...                  max_expansions=100, time_budget=60.0)
        >>> rollout = env.rollout(6, PlannerPolicy(planner))
        >>> rollout["request_state"][:, ::2].tolist()          # it always buys the state here...
        [[1, 1, 1], [1, 1, 1]]
        >>> bool((rollout["next", "reward"][:, 1::2] == 1).all())   # ...and always collects the reward
        True
    """

    def __init__(self, planner: Planner, *, record: bool = False) -> None:
        super().__init__()
        self.planner = planner
        self.record = bool(record)
        self.in_keys = [keys.STATE_BELIEF, keys.PHASE, keys.REVEALED_STATE, keys.STATE_REVEALED]
        self.out_keys = [keys.ACTION, keys.REQUEST_STATE]
        self.results: list[SearchResult] = []
        self._pending: dict[int, SearchResult] = {}

    def _search(self, belief: torch.Tensor) -> SearchResult:
        result = self.planner.search(belief)
        if self.record:
            self.results.append(result)
        return result

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        batch = tensordict.batch_size
        count = batch.numel()
        belief = tensordict.get(keys.STATE_BELIEF, None)
        if belief is None:
            raise KeyError(
                f"PlannerPolicy reads {keys.STATE_BELIEF!r}: "
                "put ExactBelief(pomdp) around the StateRequest env."
            )
        phase = tensordict.get(keys.PHASE, None)
        if phase is None:
            raise KeyError(f"PlannerPolicy needs {keys.PHASE!r}: use StateRequest(cost, mode='two_phase').")
        belief = belief.reshape(count, belief.shape[-1]).detach().cpu().to(torch.float64)
        phase = phase.reshape(count, -1)[:, 0].tolist()
        revealed_flag = tensordict.get(keys.STATE_REVEALED).reshape(count, -1)[:, 0].tolist()
        revealed = tensordict.get(keys.REVEALED_STATE)
        if revealed.shape[len(batch) :] not in (torch.Size([]), torch.Size([1])):  # a one-hot state
            revealed = revealed.reshape(count, -1).argmax(-1)
        revealed = revealed.reshape(count).tolist()
        actions, requests = [0] * count, [0] * count
        for env in range(count):
            if phase[env] == 0:
                result = self._pending[env] = self._search(belief[env])
                requests[env] = int(result.request_state)
                actions[env] = result.action
                continue
            result = self._pending.pop(env, None)
            if result is None:  # no request decision seen (e.g. a policy started mid-step): plan now
                actions[env] = self._search(belief[env]).action
            elif revealed_flag[env]:
                actions[env] = result.action_for_state(revealed[env])
            else:
                actions[env] = result.action
        device = tensordict.device if tensordict.device is not None else torch.device("cpu")
        tensordict.set(keys.ACTION, torch.tensor(actions, dtype=torch.int64, device=device).reshape(batch))
        tensordict.set(
            keys.REQUEST_STATE, torch.tensor(requests, dtype=torch.int64, device=device).reshape(batch)
        )
        return tensordict
