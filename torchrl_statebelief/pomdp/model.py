"""Validated tabular POMDPs, exact belief updates, and the equivalent POMDP of a POMDP-SR.

Conventions (thesis §4.2): ``transition[a, s, s'] = P(s' | s, a)``,
``observation[a, s', o] = O(o | s', a)`` (the observation of the state reached by ``a``),
``reward[s, a] = R(s, a)``. Terminal states are absorbing with zero reward: their value is 0.

The model is held as float64 NumPy arrays (the planners' hot paths run on them) and exposed
as torch tensors sharing the same memory. Belief updates and expansions work on the
belief's support and the states reachable from it in one step, so a belief with a small support
costs little even on models with hundreds of states. Expansions are compiled
(:mod:`~torchrl_statebelief.pomdp.kernels`, numba), loaded by :func:`model_kernels` on
first use.
"""

from __future__ import annotations

import importlib
import math
from dataclasses import dataclass
from types import ModuleType
from typing import Any

import numpy as np
import torch

__all__ = ["Expansion", "SR_NO_REQUEST", "SR_REQUEST", "StateRequestPOMDP", "TabularPOMDP", "model_kernels"]

_ATOL = 1e-6
_MODEL_KERNELS: ModuleType | None = None


def model_kernels() -> ModuleType:
    """:mod:`~torchrl_statebelief.pomdp.kernels`, imported (numba with it) and warmed on first use.

    Not at package import: numba's import and the kernels' cache take about a second.
    """
    global _MODEL_KERNELS
    if _MODEL_KERNELS is None:
        _MODEL_KERNELS = importlib.import_module("torchrl_statebelief.pomdp.kernels")
        _MODEL_KERNELS.warm_up()
    return _MODEL_KERNELS


def _as_array(name: str, value: Any, ndim: int) -> np.ndarray:
    if isinstance(value, torch.Tensor):
        value = value.detach().cpu().numpy()
    array = np.array(value, dtype=np.float64)
    if array.ndim != ndim:
        raise ValueError(f"{name} must have {ndim} dimensions, got shape {tuple(array.shape)}.")
    if not np.all(np.isfinite(array)):
        index = [int(i) for i in np.argwhere(~np.isfinite(array))[0]]
        raise ValueError(
            f"{name}{index} = {array[tuple(index)]} is non-finite; every entry of {name} must be a finite "
            f"number ({int((~np.isfinite(array)).sum())} entries are not)."
        )
    return array


def _check_distribution(name: str, array: np.ndarray, layout: str, atol: float) -> None:
    negative = np.argwhere(array < 0)
    if len(negative):
        index = [int(i) for i in negative[0]]
        raise ValueError(
            f"{name}{index} = {array[tuple(index)]} is negative ({layout}): probabilities must be >= 0."
        )
    sums = array.sum(-1)
    bad = np.argwhere(np.abs(sums - 1.0) > atol)
    if len(bad):
        index = tuple(int(i) for i in bad[0])
        raise ValueError(
            f"{name}{list(index) if index else ''} sums to {sums[index]:.8f}, not 1 ({layout}); "
            f"{len(bad)} row(s) are off by more than atol={atol}: normalise each row (divide by its sum)."
        )


@dataclass(frozen=True)
class Expansion:
    """Every successor of a belief: what one node expansion of a planner computes.

    Attributes:
        states: ``[R]`` indices of the states reachable in one step (the posteriors' support).
        probability: ``[A, O]`` observation probabilities ``P(o | b, a)``.
        posterior: ``[A, O, R]`` posteriors over ``states``; rows with zero probability are zero.
        reward: ``[A]`` expected immediate rewards ``R(b, a)``.
    """

    states: np.ndarray
    probability: np.ndarray
    posterior: np.ndarray
    reward: np.ndarray


class TabularPOMDP:
    """A finite POMDP with validated arrays, exact belief updates and its transitions in sparse form.

    Args:
        transition: ``[A, S, S]``, ``transition[a, s, s'] = P(s' | s, a)``; rows sum to 1.
        observation: ``[A, S, O]``, ``observation[a, s', o] = O(o | s', a)``; rows sum to 1.
        reward: ``[S, A]``.
        discount: γ in (0, 1).
        initial_belief: ``[S]`` probability vector.
        terminal: optional ``[S]`` boolean mask of terminal states (absorbing, zero reward).

    Keyword Args:
        legal_actions: optional ``[S, A]`` boolean mask; ``None`` means every action is legal
            everywhere. Every state needs one legal action, and all states in a belief's
            support must share the same legal set (planners read it from the support).
        atol: tolerance on probability sums. Defaults to ``1e-6``.

    Raises:
        ValueError: wrong shapes, negative entries, rows not summing to 1, discount outside
            (0, 1), terminal states that are not absorbing or have non-zero reward.

    Examples:
        >>> import numpy as np
        >>> T = np.full((2, 2, 2), 0.5)                      # states reshuffle uniformly
        >>> O = np.array([[[0.8, 0.2], [0.3, 0.7]]] * 2)      # a noisy state sensor
        >>> R = np.array([[1.0, -1.0], [-1.0, 1.0]])
        >>> pomdp = TabularPOMDP(T, O, R, 0.9, [0.5, 0.5])
        >>> posterior, p = pomdp.belief_update(pomdp.initial_belief, 0, 1)
        >>> round(p, 3), posterior.round(decimals=3).tolist()
        (0.45, [0.222, 0.778])
    """

    def __init__(
        self,
        transition: Any,
        observation: Any,
        reward: Any,
        discount: float,
        initial_belief: Any,
        terminal: Any | None = None,
        *,
        legal_actions: Any | None = None,
        atol: float = _ATOL,
    ) -> None:
        transition = _as_array("transition", transition, 3)
        observation = _as_array("observation", observation, 3)
        reward = _as_array("reward", reward, 2)
        initial_belief = _as_array("initial_belief", initial_belief, 1)
        num_actions, num_states, _ = transition.shape
        if transition.shape != (num_actions, num_states, num_states):
            raise ValueError(f"transition must be [A, S, S], got shape {transition.shape}.")
        if observation.shape[:2] != (num_actions, num_states):
            raise ValueError(
                f"observation must be [A, S, O] = [{num_actions}, {num_states}, O], "
                f"got shape {observation.shape}."
            )
        if reward.shape != (num_states, num_actions):
            raise ValueError(
                f"reward must be [S, A] = [{num_states}, {num_actions}], got shape {reward.shape}."
            )
        if initial_belief.shape != (num_states,):
            raise ValueError(
                f"initial_belief must be [S] = [{num_states}], got shape {initial_belief.shape}."
            )
        if not 0.0 < float(discount) < 1.0:
            raise ValueError(f"discount must lie in (0, 1), got {discount}.")
        _check_distribution(
            "transition", transition, "transition[a, s, :] must be a distribution over s'", atol
        )
        _check_distribution(
            "observation", observation, "observation[a, s', :] must be a distribution over o", atol
        )
        _check_distribution(
            "initial_belief", initial_belief, "initial_belief must be a distribution over states", atol
        )

        terminal_mask = np.zeros(num_states, dtype=bool)
        if terminal is not None:
            terminal_mask = np.array(
                terminal.cpu() if isinstance(terminal, torch.Tensor) else terminal, dtype=bool
            )
            if terminal_mask.shape != (num_states,):
                raise ValueError(
                    f"terminal must be a [S] = [{num_states}] mask, got shape {terminal_mask.shape}."
                )
            for state in np.flatnonzero(terminal_mask):
                if np.any(np.abs(transition[:, state, state] - 1.0) > atol):
                    raise ValueError(
                        f"terminal state {state} is not absorbing: transition[:, {state}, {state}] must be 1."
                    )
                if np.any(reward[state] != 0.0):
                    raise ValueError(
                        f"terminal state {state} must have zero reward, got {reward[state].tolist()}."
                    )

        if legal_actions is None:
            legal = np.ones((num_states, num_actions), dtype=bool)
        else:
            legal = np.array(
                legal_actions.cpu() if isinstance(legal_actions, torch.Tensor) else legal_actions, bool
            )
            if legal.shape != (num_states, num_actions):
                raise ValueError(
                    f"legal_actions must be [S, A] = [{num_states}, {num_actions}], got {legal.shape}."
                )
            empty = np.flatnonzero(~legal.any(1))
            if len(empty):
                raise ValueError(
                    f"legal_actions[{int(empty[0])}] is all False: state {int(empty[0])} has no legal action "
                    f"({len(empty)} such states); every state needs at least one legal action (give terminal "
                    "states a no-op one)."
                )

        self._transition = transition
        self._observation = observation
        self._reward = reward
        self._initial_belief = initial_belief / initial_belief.sum()
        self._terminal = terminal_mask
        self._legal = legal
        self.discount = float(discount)
        sources, targets = np.nonzero((transition > 0).any(0))
        self._next_start = np.searchsorted(sources, np.arange(num_states + 1))
        self._next_state = np.ascontiguousarray(targets)
        self._next_prob = np.ascontiguousarray(transition[:, sources, targets].T)

    @property
    def num_states(self) -> int:
        return self._transition.shape[1]

    @property
    def num_actions(self) -> int:
        return self._transition.shape[0]

    @property
    def num_observations(self) -> int:
        return self._observation.shape[2]

    @property
    def transition(self) -> torch.Tensor:
        """``[A, S, S]`` float64 tensor (shares memory with the model)."""
        return torch.from_numpy(self._transition)

    @property
    def observation(self) -> torch.Tensor:
        """``[A, S, O]`` float64 tensor."""
        return torch.from_numpy(self._observation)

    @property
    def reward(self) -> torch.Tensor:
        """``[S, A]`` float64 tensor."""
        return torch.from_numpy(self._reward)

    @property
    def initial_belief(self) -> torch.Tensor:
        """``[S]`` float64 tensor."""
        return torch.from_numpy(self._initial_belief)

    @property
    def terminal(self) -> torch.Tensor:
        """``[S]`` bool tensor."""
        return torch.from_numpy(self._terminal)

    @property
    def legal_actions(self) -> torch.Tensor:
        """``[S, A]`` bool tensor."""
        return torch.from_numpy(self._legal)

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(transition, observation, reward)`` as the model's own NumPy arrays (read-only use)."""
        return self._transition, self._observation, self._reward

    def sparse_transition(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The transitions as ``(start, states, probs)``, what the planners' expansions read.

        ``states[start[s]:start[s + 1]]`` are the states reachable from ``s`` in one step under
        some action, in increasing order, and ``probs[i, a] = P(states[i] | s, a)``.

        Examples:
            >>> import numpy as np
            >>> T = np.array([[[0.5, 0.5, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]])
            >>> pomdp = TabularPOMDP(T, np.ones((1, 3, 1)), np.zeros((3, 1)), 0.9, [1, 0, 0])
            >>> start, states, probs = pomdp.sparse_transition()
            >>> start.tolist(), states.tolist(), probs[:, 0].tolist()
            ([0, 2, 3, 4], [0, 1, 1, 2], [0.5, 0.5, 1.0, 1.0])
        """
        return self._next_start, self._next_state, self._next_prob

    def reward_bounds(self) -> tuple[float, float]:
        """``(R_min, R_max)`` over legal, non-terminal state-action pairs."""
        mask = self._legal & ~self._terminal[:, None]
        values = self._reward[mask]
        return float(values.min()), float(values.max())

    def _check_belief(self, belief: np.ndarray) -> None:
        if belief.shape[-1] != self.num_states:
            raise ValueError(
                f"belief has {belief.shape[-1]} entries, the model has {self.num_states} states."
            )
        if np.any(belief < 0) or np.any(np.abs(belief.sum(-1) - 1.0) > _ATOL):
            raise ValueError(
                "belief must be a probability vector (non-negative, summing to 1); got min "
                f"{float(belief.min()):.6g}, sum {float(belief.sum(-1)):.8f}."
            )

    def belief_update(self, belief: Any, action: int, observation: int) -> tuple[torch.Tensor, float]:
        """Bayes filter: ``b'(s') ∝ O(o | s', a) Σ_s P(s' | s, a) b(s)``.

        Args:
            belief: ``[S]`` probability vector (tensor or array).
            action: the action taken.
            observation: the observation received.

        Returns:
            ``(b', P(o | b, a))`` with ``b'`` a float64 tensor.

        Raises:
            ValueError: a malformed belief, an out-of-range action or observation, or an
                observation that has probability 0 under ``belief`` and ``action``.
        """
        belief = np.asarray(belief.detach().cpu() if isinstance(belief, torch.Tensor) else belief, np.float64)
        self._check_belief(belief)
        if not 0 <= action < self.num_actions:
            raise ValueError(f"action {action} is outside [0, {self.num_actions}).")
        if not 0 <= observation < self.num_observations:
            raise ValueError(f"observation {observation} is outside [0, {self.num_observations}).")
        support = np.flatnonzero(belief)
        predicted = belief[support] @ self._transition[action, support]
        joint = predicted * self._observation[action, :, observation]
        probability = float(joint.sum())
        if probability <= 0.0:
            raise ValueError(
                f"observation {observation} is impossible after action {action} from this belief "
                "(P(o | b, a) = 0)."
            )
        return torch.from_numpy(joint / probability), probability

    def expand(self, belief: Any) -> Expansion:
        """All successors of ``belief``: for every action and observation, ``P(o | b, a)`` and ``b'``.

        The work is restricted to the belief's support and the states reachable from it.

        Examples:
            >>> import numpy as np
            >>> pomdp = TabularPOMDP(np.full((1, 2, 2), 0.5), np.array([[[1.0, 0.0], [0.0, 1.0]]]),
            ...                      np.zeros((2, 1)), 0.9, [1.0, 0.0])
            >>> expansion = pomdp.expand(pomdp.initial_belief)
            >>> expansion.probability.tolist(), expansion.posterior[0].tolist()
            ([[0.5, 0.5]], [[1.0, 0.0], [0.0, 1.0]])
        """
        belief = np.asarray(belief.detach().cpu() if isinstance(belief, torch.Tensor) else belief, np.float64)
        support = np.flatnonzero(belief)
        return self.expand_support(support, belief[support])

    def expand_support(self, support: np.ndarray, weights: np.ndarray) -> Expansion:
        """:meth:`expand` for the belief ``weights`` on the states ``support`` (what the planners store).

        Examples:
            >>> import numpy as np
            >>> pomdp = TabularPOMDP(np.full((1, 3, 3), 1 / 3), np.ones((1, 3, 1)), np.zeros((3, 1)), 0.9,
            ...                      [1.0, 0.0, 0.0])
            >>> pomdp.expand_support(np.array([2]), np.array([1.0])).posterior.round(3).tolist()
            [[[0.333, 0.333, 0.333]]]
        """
        return Expansion(
            *model_kernels().expand_support(
                self._next_start,
                self._next_state,
                self._next_prob,
                self._observation,
                self._reward,
                np.asarray(support, np.int64),
                np.asarray(weights, np.float64),
            )
        )

    def with_state_requests(self, cost: float) -> StateRequestPOMDP:
        """The equivalent two-phase POMDP of Definition 4.2 for this model and request ``cost``."""
        return StateRequestPOMDP(self, cost)

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(num_states={self.num_states}, num_actions={self.num_actions}, "
            f"num_observations={self.num_observations}, discount={self.discount})"
        )


SR_NO_REQUEST = 0
"""Offset of the "do not request" action after the base actions in the equivalent POMDP."""
SR_REQUEST = 1
"""Offset of the "request the state" action after the base actions in the equivalent POMDP."""


class StateRequestPOMDP(TabularPOMDP):
    """The equivalent POMDP of a POMDP-SR ⟨P, c⟩ (thesis Definition 4.2), for tree baselines.

    States ``phase * S + s``: phase 0 decides whether to request, phase 1 takes the base
    action. Actions ``0 .. A-1`` are the base actions (legal in phase 1), ``A + SR_NO_REQUEST``
    and ``A + SR_REQUEST`` the request decision (legal in phase 0). Observations ``0 .. O-1``
    are the base observations (reaching phase 0), ``O + s`` reveals state ``s`` after a
    request, ``O + S`` is the placeholder o* after declining. The discount is √γ.

    **Reward convention.** One POMDP-SR step t is two steps 2t (request) and 2t + 1 (action)
    here, discounted by √γ^{2t} = γ^t and √γ^{2t+1} = γ^t √γ. A request at step t must weigh
    c·γ^t against the base reward's R·γ^t, so this model pays ``-c`` for a request and
    ``R(s, a) / √γ`` for a base action. Then the value of a phase-0 belief equals the
    POMDP-SR value exactly, and a phase-1 value is the POMDP-SR action value divided by √γ.
    The thesis writes the request reward as ``-c / √γ`` with an unscaled ``R``; with rewards
    at the action phase that charges c/γ per request instead of c, so it is not used here.

    Args:
        base: the POMDP.
        cost: the request cost c > 0.

    Examples:
        >>> import numpy as np
        >>> base = TabularPOMDP(np.full((2, 2, 2), 0.5), np.ones((2, 2, 1)), np.array([[1., -1.], [-1., 1.]]),
        ...                     0.81, [0.5, 0.5])
        >>> sr = base.with_state_requests(0.1)
        >>> sr.num_states, sr.num_actions, sr.num_observations, round(sr.discount, 6)
        (4, 4, 4, 0.9)
    """

    def __init__(self, base: TabularPOMDP, cost: float) -> None:
        if not cost > 0.0 or not math.isfinite(cost):
            raise ValueError(
                f"cost (the state-request cost c) must be a positive, finite number, got {cost!r}: a request "
                "is paid for, never rewarded."
            )
        transition, observation, reward = base.arrays()
        num_states, num_actions, num_observations = base.num_states, base.num_actions, base.num_observations
        root_gamma = math.sqrt(base.discount)
        request, no_request = num_actions + SR_REQUEST, num_actions + SR_NO_REQUEST
        placeholder = num_observations + num_states
        states, actions = 2 * num_states, num_actions + 2

        eq_transition = np.zeros((actions, states, states))
        eq_observation = np.zeros((actions, states, num_observations + num_states + 1))
        eq_reward = np.zeros((states, actions))
        legal = np.zeros((states, actions), dtype=bool)
        phase0, phase1 = np.arange(num_states), num_states + np.arange(num_states)

        eq_transition[:num_actions, phase1[:, None], phase0[None, :]] = transition
        eq_transition[num_actions:, phase0, phase1] = 1.0
        eq_transition[:num_actions, phase0, phase0] = 1.0
        eq_transition[num_actions:, phase1, phase1] = 1.0
        eq_observation[:num_actions, :num_states, :num_observations] = observation
        eq_observation[:num_actions, num_states:, placeholder] = 1.0
        eq_observation[request, phase1, num_observations + np.arange(num_states)] = 1.0
        eq_observation[request, phase0, placeholder] = 1.0
        eq_observation[no_request, :, placeholder] = 1.0
        eq_reward[phase1, :num_actions] = reward / root_gamma
        eq_reward[phase0, request] = -cost
        legal[phase0, num_actions:] = True
        legal[phase1, :num_actions] = True

        terminal = np.concatenate([base.terminal.numpy(), base.terminal.numpy()])
        for state in np.flatnonzero(terminal):
            eq_transition[:, state] = 0.0
            eq_transition[:, state, state] = 1.0
            eq_reward[state] = 0.0
        super().__init__(
            eq_transition,
            eq_observation,
            eq_reward,
            root_gamma,
            np.concatenate([base.initial_belief.numpy(), np.zeros(num_states)]),
            terminal,
            legal_actions=legal,
        )
        self.base = base
        self.cost = float(cost)

    def phase_belief(self, belief: Any, phase: int) -> torch.Tensor:
        """Lifts a base belief ``[S]`` to this model's ``[2S]`` belief in ``phase`` (0 or 1)."""
        belief = torch.as_tensor(belief, dtype=torch.float64)
        zeros = torch.zeros_like(belief)
        return torch.cat([belief, zeros]) if phase == 0 else torch.cat([zeros, belief])
