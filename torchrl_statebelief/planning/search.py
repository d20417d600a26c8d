"""What every online planner of a POMDP-SR shares: the result, input checks, bound tables, expansions.

All three planners (:class:`~torchrl_statebelief.planning.aems_sr.AEMSSR`,
:class:`~torchrl_statebelief.planning.aems.AEMS`, :class:`~torchrl_statebelief.planning.pomcp.POMCP`)
answer ``planner.search(belief)`` with a :class:`SearchResult` within their time budget. Values
are in POMDP-SR terms (thesis Definition 4.1): one time step is a request decision, then an
environment action, discounted by γ per step; a request costs ``c`` and is not discounted
against the action that follows it. With the reward convention of
:class:`~torchrl_statebelief.pomdp.StateRequestPOMDP` these are exactly the values of
the equivalent POMDP's phase-0 beliefs, so the tree baselines and the graph planner report
comparable numbers.

:class:`BoundTables` holds the offline bounds as mutable alpha vectors so that the planners can
refine them online at corner beliefs (thesis §4.6.4). For every state ``s`` and action ``a``
the refined upper entry ``min(α_a(s), U_G(s, a))`` stays an upper bound: the action values of a
POMDP-SR are convex in the belief, so any vectors whose corner entries bound ``Q*(s, a)`` from
above bound ``Q*(b, a) ≤ Σ_s b(s) Q*(s, a)`` at every belief. Lower corner values are not
valid for a belief that does *not* request (``Σ_s b(s) L(s, a)`` is the value of knowing the
state), so the lower bound is refined through a request vector instead:
``λ_c(s) = -c + L_G(s)``, whose value ``Σ_s b(s) λ_c(s)`` is that of requesting and is a valid
lower bound at every phase-0 belief.

:class:`SuccessorCache` is the expansion code AEMS-SR and AEMS share (compiled, in
:mod:`~torchrl_statebelief.pomdp.kernels`, corner beliefs memoised), and
:func:`paused_garbage_collection` keeps Python's collector from pausing a search.
"""

from __future__ import annotations

import contextlib
import gc
import math
import numbers
import time
from abc import ABC, abstractmethod
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from torchrl_statebelief.planning.bounds import REQUEST_VECTOR, AlphaVectors
from torchrl_statebelief.pomdp.model import TabularPOMDP, model_kernels

__all__ = [
    "Planner",
    "BoundTables",
    "SearchResult",
    "StateActions",
    "SuccessorCache",
    "Successors",
    "belief_support",
    "check_belief",
    "check_cost",
    "check_max_expansions",
    "check_planner_options",
    "paused_garbage_collection",
    "revealable_states",
    "tie_break_argmax",
]

_BELIEF_ATOL = 1e-6


@dataclass(frozen=True)
class SearchResult:
    """A planner's decision at one belief (before the request decision).

    Attributes:
        request_state: whether to pay the cost and see the state.
        action: the environment action to take without a request (the belief's best action).
        action_for_state: ``s -> a``, the action to take once state ``s`` is revealed.
        lower: lower bound on the POMDP-SR value of the belief at the end of the search
            (for POMCP: its value estimate, which is not a bound).
        upper: upper bound on that value (POMCP: the same estimate).
        expansions: node expansions (POMCP: simulations) made.
        elapsed: seconds spent.
        initial_lower: the offline lower bound at the belief, before the search.
        initial_upper: the offline upper bound at the belief, before the search.
    """

    request_state: bool
    action: int
    action_for_state: Callable[[int], int]
    lower: float
    upper: float
    expansions: int
    elapsed: float
    initial_lower: float = float("nan")
    initial_upper: float = float("nan")

    @property
    def error_reduction(self) -> float:
        """``1 - (U_G(b0) - L_G(b0)) / (U(b0) - L(b0))``, the thesis's ER metric (1 when already exact)."""
        initial = self.initial_upper - self.initial_lower
        if not math.isfinite(initial):
            return float("nan")
        if initial <= 0.0:
            return 1.0
        return 1.0 - (self.upper - self.lower) / initial


class StateActions:
    """``s -> a`` once state ``s`` is revealed: the search's choice where it has one, else the bounds'.

    Args:
        actions: ``{state: action}`` for the revealed states the search expanded.
        tables: the bounds (copied now) that pick the other states' actions: the largest
            lower action value, ties broken by the upper one.
    """

    def __init__(self, actions: dict[int, int], tables: BoundTables) -> None:
        self.actions = actions
        self._lower, self._upper = tables.lower_actions.copy(), tables.upper_actions.copy()

    def __call__(self, state: int) -> int:
        state = int(state)
        if not 0 <= state < self._lower.shape[1]:
            raise ValueError(f"state {state} is outside [0, {self._lower.shape[1]}).")
        if state in self.actions:
            return self.actions[state]
        return tie_break_argmax(self._lower[:, state], self._upper[:, state])


def check_cost(cost: float) -> float:
    """The request cost as a float; raises ``ValueError`` unless it is a positive finite number."""
    if isinstance(cost, bool) or not isinstance(cost, (int, float)) or not math.isfinite(cost) or cost <= 0:
        raise ValueError(
            f"cost (the state-request cost c) must be a positive, finite number, got {cost!r}: a request "
            "is paid for, never rewarded."
        )
    return float(cost)


def check_max_expansions(max_expansions: int | None) -> int | None:
    """``max_expansions`` (expansions, for POMCP simulations, per search) as an int, or ``None`` (no limit).

    A search stops at whichever comes first, its time budget or this many expansions; with a limit and a
    time budget it never reaches, a search is deterministic (the same on a slow or busy machine).

    Raises:
        ValueError: neither ``None`` nor a positive integer (a float such as ``1e3`` is refused too).

    Examples:
        >>> check_max_expansions(None), check_max_expansions(200)
        (None, 200)
    """
    if max_expansions is None:
        return None
    if (
        isinstance(max_expansions, bool)
        or not isinstance(max_expansions, numbers.Integral)
        or max_expansions < 1
    ):
        raise ValueError(
            f"max_expansions must be None (no limit) or a positive integer, got {max_expansions!r}."
        )
    return int(max_expansions)


def check_planner_options(time_budget: float, epsilon: float, max_expansions: int | None) -> None:
    """Validates the options every planner shares."""
    if not time_budget > 0 or not math.isfinite(time_budget):
        raise ValueError(f"time_budget must be a positive number of seconds, got {time_budget!r}.")
    if not epsilon >= 0:
        raise ValueError(f"epsilon must be non-negative, got {epsilon!r}.")
    check_max_expansions(max_expansions)


def check_belief(belief: Any, num_states: int) -> np.ndarray:
    """A ``[S]`` float64 copy of ``belief``; raises ``ValueError`` on a wrong size or a non-distribution."""
    if isinstance(belief, torch.Tensor):
        belief = belief.detach().cpu().numpy()
    if np.ndim(belief) != 1:
        raise ValueError(
            f"belief must be a vector of {num_states} probabilities, got shape {np.shape(belief)}."
        )
    array = np.array(belief, dtype=np.float64)
    if array.shape != (num_states,):
        raise ValueError(f"belief has {array.size} entries, the model has {num_states} states.")
    if not np.all(np.isfinite(array)) or np.any(array < 0) or abs(array.sum() - 1.0) > _BELIEF_ATOL:
        raise ValueError(f"belief must be non-negative and sum to 1, got sum {array.sum():.8f}.")
    return array / array.sum()


def tie_break_argmax(primary: np.ndarray, secondary: np.ndarray, *, tol: float = 1e-12) -> int | np.ndarray:
    """``argmax primary`` over the last axis, ties (within ``tol``) broken by the largest ``secondary``.

    An int for vectors, an array of them for a batch ``[..., n]`` (the vectors must be finite).

    Examples:
        >>> import numpy as np
        >>> tie_break_argmax(np.array([1.0, 2.0, 2.0]), np.array([0.0, 1.0, 3.0]))
        2
        >>> tie_break_argmax(np.array([[1.0, 2.0, 2.0], [3.0, 2.0, 2.0]]), np.array([[0.0, 1.0, 3.0]] * 2))
        array([2, 0])
    """
    near_best = primary >= primary.max(-1, keepdims=True) - tol
    choice = np.where(near_best, secondary, -np.inf).argmax(-1)
    return int(choice) if primary.ndim == 1 else choice


def belief_support(states: np.ndarray, probs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The states of positive probability of the belief ``probs`` over ``states``, and their probabilities.

    AEMS stores a child's belief as its row of :attr:`Successors.posteriors`, zeros included,
    and compresses it only if the child is expanded (few of them are).

    Examples:
        >>> import numpy as np
        >>> belief_support(np.array([3, 5, 8]), np.array([0.25, 0.0, 0.75]))
        (array([3, 8]), array([0.25, 0.75]))
    """
    return model_kernels().belief_support(states, probs)


@dataclass(frozen=True)
class Successors:
    """The successors of one belief with non-zero probability, as the planners build nodes from them.

    Attributes:
        splits: ``[A + 1]`` action ``a``'s successors are ``splits[a]:splits[a + 1]``.
        weights: ``[k]`` ``γ P(o | b, a)``.
        reachable: ``[R]`` the states the posteriors live on.
        posteriors: ``[k, R]`` the posteriors ``τ(b, a, o)`` over ``reachable``.
        corner_states: ``[k]`` the state of a posterior that is a corner belief, else -1.
        reward: ``[A]`` ``R(b, a)``.
    """

    splits: np.ndarray
    weights: np.ndarray
    reachable: np.ndarray
    posteriors: np.ndarray
    corner_states: np.ndarray
    reward: np.ndarray


class SuccessorCache:
    """The successors of beliefs (:class:`Successors`), compiled, memoised for corner beliefs.

    A corner belief's successors depend on its state only, and every search meets the same
    corners again, so they are computed once per planner; other beliefs are expanded afresh
    (memoising them too would spare AEMS its repeated subtrees, the redundancy the graph of
    AEMS-SR removes by construction). AEMS-SR and AEMS share this code: AEMS calls it, AEMS-SR's
    compiled expansion reads :attr:`model` directly.

    Args:
        pomdp: the model.

    Attributes:
        model: the compiled model and its memo
            (a :class:`~torchrl_statebelief.pomdp.kernels.Model`, rebuilt when unpickled).

    Examples:
        >>> import numpy as np
        >>> from torchrl_statebelief.pomdp import TabularPOMDP
        >>> pomdp = TabularPOMDP(np.full((1, 2, 2), 0.5), np.array([[[1.0, 0.0], [0.5, 0.5]]]),
        ...                      np.zeros((2, 1)), 0.9, [1.0, 0.0])
        >>> successors = SuccessorCache(pomdp)(np.array([0]), np.array([1.0]))
        >>> successors.corner_states.tolist(), successors.posteriors.round(3).tolist()
        ([-1, 1], [[0.667, 0.333], [0.0, 1.0]])
    """

    def __init__(self, pomdp: TabularPOMDP) -> None:
        self.pomdp = pomdp
        self._corners: dict[int, Successors] = {}  # the memo's results as Python objects, for Python callers
        self.model = self._new_model()

    def _new_model(self) -> Any:
        """:attr:`model` with an empty memo."""
        _, observation, reward = self.pomdp.arrays()
        return model_kernels().new_model(
            *self.pomdp.sparse_transition(),
            observation,
            reward,
            self.pomdp.terminal.numpy(),
            self.pomdp.discount,
        )

    def __call__(self, support: np.ndarray, probs: np.ndarray) -> Successors:
        """The successors of the belief ``probs`` on ``support`` (positive probabilities only)."""
        if len(support) != 1:
            return Successors(*model_kernels().successors(self.model, support, probs))
        state = int(support[0])
        successors = self._corners.get(state)
        if successors is None:
            successors = self._corners[state] = Successors(
                *model_kernels().successors(self.model, support, probs)
            )
        return successors

    def __getstate__(self) -> dict:
        """Pickles without the compiled model (rebuilt, with an empty memo, on unpickling)."""
        return {key: value for key, value in self.__dict__.items() if key != "model"}

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self.model = self._new_model()


def revealable_states(
    support: np.ndarray, probs: np.ndarray, terminal: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The request branch of a belief on ``support``: the states a request reveals and their probabilities.

    A terminal state is worth 0, revealed or not, so it gets no corner unless every state is terminal.

    Examples:
        >>> import numpy as np
        >>> revealable_states(np.array([0, 2]), np.array([0.5, 0.5]), np.array([False, False, True]))
        (array([0]), array([0.5]))
    """
    return model_kernels().revealable_states(support, probs, terminal)


@contextlib.contextmanager
def paused_garbage_collection() -> Iterator[None]:
    """Keeps Python's cyclic garbage collector off during a search.

    A search allocates thousands of small lists and dicts, which triggers full collections of
    tens of milliseconds at unpredictable moments — enough to break a 5 ms deadline margin.
    The search graphs hold no reference cycles, so reference counting frees them anyway.
    """
    enabled = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if enabled:
            gc.enable()


class Planner(ABC):
    """The interface of every planner: ``search(belief) -> SearchResult``, anytime, within its budget.

    ``search`` checks the belief, starts the clock and keeps the garbage collector paused; subclasses
    implement ``_search``. They set ``self.pomdp`` (the model the beliefs are over).
    """

    pomdp: TabularPOMDP

    def search(self, belief: Any) -> SearchResult:
        """Searches from ``belief`` (before the request decision) for at most ``time_budget`` seconds.

        Raises:
            ValueError: ``belief`` is not a probability vector over the model's states.
        """
        start = time.perf_counter()
        belief = check_belief(belief, self.pomdp.num_states)
        with paused_garbage_collection():
            return self._search(belief, start)

    @abstractmethod
    def _search(self, belief: np.ndarray, start: float) -> SearchResult:
        """Searches from a checked belief; ``start`` is the ``time.perf_counter()`` of the call."""


class BoundTables:
    """Offline bounds of a POMDP-SR as mutable per-state tables, refined online at corner beliefs.

    Args:
        pomdp: the base POMDP.
        cost: the request cost ``c``.
        lower: a lower bound of the POMDP-SR (e.g. :func:`~torchrl_statebelief.planning.blind`).
        upper: an upper bound valid at both phases (:func:`~torchrl_statebelief.planning.fib_sr`
            or :func:`~torchrl_statebelief.planning.qmdp_sr`).

    Raises:
        ValueError: wrong kinds or sizes, or an upper bound without a request vector.

    Examples:
        >>> import numpy as np
        >>> from torchrl_statebelief.planning import blind, fib_sr
        >>> from torchrl_statebelief.pomdp import TabularPOMDP
        >>> pomdp = TabularPOMDP(np.full((2, 2, 2), 0.5), np.ones((2, 2, 1)),
        ...                      np.array([[1.0, -1.0], [-1.0, 1.0]]), 0.5, [0.5, 0.5])
        >>> tables = BoundTables(pomdp, 0.1, lower=blind(pomdp), upper=fib_sr(pomdp, 0.1))
        >>> upper, lower = tables.belief_bounds(np.array([0, 1]), np.array([0.5, 0.5]))
        >>> round(float(upper), 4), round(float(lower), 4)   # blind alone gives 0; requesting earns 1 - c now
        (1.8, 0.9)
        >>> tables.corner_upper.round(4).tolist()   # U after a request: 1 now, then (1 - c) per step
        [1.9, 1.9]
    """

    def __init__(self, pomdp: TabularPOMDP, cost: float, *, lower: AlphaVectors, upper: AlphaVectors) -> None:
        num_states, num_actions = pomdp.num_states, pomdp.num_actions
        for name, bound, kind in (("lower", lower, "lower"), ("upper", upper, "upper")):
            if not isinstance(bound, AlphaVectors):
                raise ValueError(f"{name} must be an AlphaVectors bound, got {type(bound).__name__}.")
            if bound.kind != kind:
                raise ValueError(f"{name} must be a {kind} bound, got a {bound.kind} bound ({bound.name}).")
            if bound.alphas.shape[1] != num_states:
                raise ValueError(
                    f"{name} has vectors over {bound.alphas.shape[1]} states, the model has {num_states}."
                )
        if not np.any(upper.actions == REQUEST_VECTOR):
            raise ValueError(
                f"The upper bound {upper.name!r} has no request vector, so it does not bound a POMDP-SR "
                "before the request decision (Lemma 4.4): use fib_sr(pomdp, cost) or qmdp_sr(pomdp)."
            )
        self.cost = check_cost(cost)
        self.num_actions = num_actions
        self.upper_name, self.lower_name = upper.name, lower.name
        action_upper = upper.action_alphas()
        if action_upper.shape[0] != num_actions:
            raise ValueError(
                f"upper has {action_upper.shape[0]} action vectors, the model has {num_actions} actions."
            )
        # the vectors belief_bounds maximises over, the request vector last: [A + 1, S] and [K + 1, S]
        self.upper_stack = np.concatenate(
            [action_upper, upper.alphas[upper.actions == REQUEST_VECTOR].max(0)[None]]
        )
        self.upper_actions = self.upper_stack[:-1]  # [A, S], refined in place
        self.upper_request = self.upper_stack[-1]  # [S]
        plain_lower = lower.actions != REQUEST_VECTOR
        self.lower_vectors = lower.alphas[plain_lower].copy()  # [K, S], valid at both phases; never refined
        if np.array_equal(np.sort(lower.actions[plain_lower]), np.arange(num_actions)):
            self.lower_actions = lower.action_alphas().copy()  # [A, S], L(s, a) at corner beliefs
        else:
            self.lower_actions = np.repeat(self.lower_vectors.max(0, keepdims=True), num_actions, axis=0)
        if np.any(~plain_lower):
            request_lower = lower.alphas[~plain_lower].max(0)
        else:
            request_lower = self.lower_vectors.max(0) - self.cost
        self.lower_stack = np.concatenate([self.lower_vectors, request_lower[None]])
        self.lower_request = self.lower_stack[-1]  # λ_c [S], refined
        self.corner_upper = self.upper_actions.max(0)  # U at corner beliefs after a request [S]
        self.corner_lower = np.maximum(self.lower_vectors.max(0), self.lower_request + self.cost)
        self.refinements = 0

    def belief_bounds(self, states: np.ndarray, probs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(U, L)`` at phase-0 beliefs given by their support ``states`` and ``probs`` ``[..., R]``."""
        return _bounds(self.upper_stack, self.lower_stack, states, probs)

    def phase1_bounds(self, states: np.ndarray, probs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(U, L)`` at beliefs after declining the request (no request vectors)."""
        return _bounds(self.upper_actions, self.lower_vectors, states, probs)

    def offline_decision(self, states: np.ndarray, probs: np.ndarray) -> tuple[bool, int]:
        """``(request, action)`` from the bounds alone, for a search that had no time to expand its root."""
        lower_actions = probs @ self.lower_actions[:, states].T
        request = bool(probs @ self.lower_request[states] > lower_actions.max())
        return request, tie_break_argmax(lower_actions, probs @ self.upper_actions[:, states].T)

    def refine(self, states: np.ndarray, q_upper: np.ndarray, lower_values: np.ndarray) -> None:
        """Writes graph values at expanded corner beliefs into the tables (thesis §4.6.4).

        Args:
            states: ``[n]`` states of expanded corner beliefs.
            q_upper: ``[n, A]`` their upper action values ``U_G(s, a)``.
            lower_values: ``[n]`` their lower values ``L_G(s)``.
        """
        if len(states) == 0:
            return
        self.upper_actions[:, states] = np.minimum(self.upper_actions[:, states], q_upper.T)
        best = self.upper_actions[:, states].max(0)
        self.corner_upper[states] = best
        self.upper_request[states] = np.minimum(self.upper_request[states], best - self.cost)
        self.corner_lower[states] = np.maximum(self.corner_lower[states], lower_values)
        self.lower_request[states] = np.maximum(
            self.lower_request[states], self.corner_lower[states] - self.cost
        )
        self.refinements += 1


def _bounds(upper: np.ndarray, lower: np.ndarray, states: np.ndarray, probs: np.ndarray) -> tuple[Any, Any]:
    """``(max_v ⟨b, upper_v⟩, max_v ⟨b, lower_v⟩)`` at the beliefs ``probs`` ``[..., R]`` over ``states``.

    Scalars for one belief, arrays of shape ``probs.shape[:-1]`` otherwise.
    """
    probs = np.asarray(probs, np.float64)
    upper_values, lower_values = model_kernels().belief_bounds(
        upper, lower, np.asarray(states, np.int64), np.ascontiguousarray(probs.reshape(-1, len(states)))
    )
    shape = probs.shape[:-1]
    return upper_values.reshape(shape)[()], lower_values.reshape(shape)[()]  # [()]: a 0-d array's scalar
