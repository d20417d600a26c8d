"""The compiled model side of the planners: a belief's successors, the corner memo, bounds at beliefs.

What every expansion of :class:`~torchrl_statebelief.planning.AEMSSR` and
:class:`~torchrl_statebelief.planning.AEMS` computes, in numba:

* :func:`expand_support` — :meth:`TabularPOMDP.expand_support
  <torchrl_statebelief.pomdp.TabularPOMDP.expand_support>`: for every action and observation
  ``P(o | b, a)`` and the posterior over the states reachable from the support, and ``R(b, a)``;
* :func:`successors` — the same in the planners' form
  (:class:`~torchrl_statebelief.planning.search.Successors`): the possible posteriors only,
  grouped by action, weighted by ``γ P(o | b, a)``, with the state of each posterior that is a
  corner belief; a corner belief's successors are computed once per :class:`Model` (its memo);
* :func:`belief_bounds` — ``max_k ⟨b, α_k⟩`` of two stacks of alpha vectors at a batch of
  beliefs on one support (:meth:`BoundTables.belief_bounds
  <torchrl_statebelief.planning.search.BoundTables.belief_bounds>`);
* :func:`belief_support` and :func:`revealable_states` — a stored posterior compressed to its
  support, and the states a request reveals.

Every sum runs in the order of its terms' states (supports are increasing). The bounds' sums are
fused multiply-adds, as OpenBLAS's matrix product computed them in the NumPy implementation the
regression numbers of ``tests/test_aems_sr.py`` were recorded with: RobotDelivery's searches
reproduce them to the bit (one belief's bounds, a matrix-vector product there, can differ in the
last bit). Everything is compiled with ``cache=True`` on first use:
:func:`torchrl_statebelief.pomdp.model.model_kernels` imports this module and calls
:func:`warm_up`, never at package import. numba's cache does not follow calls across files: the AEMS-SR
kernels, which call into this module, are discarded when it changes
(:func:`~torchrl_statebelief.pomdp.numba_cache.discard_stale_caches`).
"""

from __future__ import annotations

import numba
import numpy as np
from numba.core import types
from numba.experimental import structref
from numba.extending import intrinsic

__all__ = [
    "MODEL",
    "Model",
    "belief_bounds",
    "belief_support",
    "corner_successors",
    "expand_support",
    "new_model",
    "revealable_states",
    "successors",
    "warm_up",
]


@intrinsic
def _fma(typingctx, a, b, c):
    """``a * b + c`` rounded once (LLVM's ``llvm.fma``)."""

    def codegen(context, builder, signature, args):
        return builder.fma(*args)

    return types.float64(types.float64, types.float64, types.float64), codegen


@structref.register
class _ModelType(types.StructRef):
    """The numba type of :class:`Model`."""

    def preprocess_fields(
        self, fields: tuple[tuple[str, types.Type], ...]
    ) -> tuple[tuple[str, types.Type], ...]:
        return tuple((name, types.unliteral(kind)) for name, kind in fields)


class Model(structref.StructRefProxy):
    """A tabular POMDP for the kernels, with the memo of its corner beliefs' successors (opaque in Python)."""


structref.define_boxing(_ModelType, Model)

_F, _I, _B = types.float64[::1], types.int64[::1], types.boolean[::1]
MODEL = _ModelType(
    [
        ("num_states", types.int64),
        ("num_actions", types.int64),
        ("num_observations", types.int64),
        ("discount", types.float64),
        ("next_start", _I),
        ("next_state", _I),
        ("next_prob", types.float64[:, ::1]),
        ("observation", types.float64[:, :, ::1]),
        ("reward", types.float64[:, ::1]),
        ("terminal", _B),
        ("position", _I),  # scratch, -1 between calls
        # the memo: state s's successors at memo_ints[memo_ints_at[s]:] and memo_floats[memo_floats_at[s]:]
        # (-1: none yet)
        ("memo_ints_at", _I),
        ("memo_floats_at", _I),
        ("memo_ints", _I),
        ("memo_floats", _F),
        ("ints_end", types.int64),
        ("floats_end", types.int64),
    ]
)
"""The numba type of :class:`Model` (a field type for structures that hold one)."""


@numba.njit(cache=True)
def new_model(
    next_start: np.ndarray,
    next_state: np.ndarray,
    next_prob: np.ndarray,
    observation: np.ndarray,
    reward: np.ndarray,
    terminal: np.ndarray,
    discount: float,
) -> Model:
    """The model of :class:`~torchrl_statebelief.pomdp.TabularPOMDP`'s arrays, with an empty memo.

    Args:
        next_start: ``[S + 1]`` the states reachable from ``s`` are
            ``next_state[next_start[s]:next_start[s + 1]]``
            (:meth:`~torchrl_statebelief.pomdp.TabularPOMDP.sparse_transition`).
        next_state: those states, increasing per state.
        next_prob: ``[nnz, A]`` ``next_prob[i, a] = P(next_state[i] | s, a)``.
        observation: ``[A, S, O]`` ``O(o | s', a)``.
        reward: ``[S, A]``.
        terminal: ``[S]`` the terminal states.
        discount: γ.
    """
    m = structref.new(MODEL)
    num_states = len(next_start) - 1
    m.num_states, m.num_actions, m.num_observations = num_states, observation.shape[0], observation.shape[2]
    m.discount, m.next_start, m.next_state, m.next_prob = discount, next_start, next_state, next_prob
    m.observation, m.reward, m.terminal = observation, reward, terminal
    m.position = np.full(num_states, -1, np.int64)
    m.memo_ints_at, m.memo_floats_at = np.full(num_states, -1, np.int64), np.full(num_states, -1, np.int64)
    m.memo_ints, m.memo_floats = np.empty(1024, np.int64), np.empty(4096)
    m.ints_end, m.floats_end = 0, 0
    return m


# ---------------------------------------------------------------- expansion
@numba.njit(cache=True)
def _predict(
    next_start: np.ndarray,
    next_state: np.ndarray,
    next_prob: np.ndarray,
    observation: np.ndarray,
    reward: np.ndarray,
    position: np.ndarray,
    support: np.ndarray,
    weights: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The one-step prediction of the belief ``weights`` on ``support``; ``position`` is scratch, all -1.

    Returns:
        ``(reachable [R], Σ_s b(s) P(s' | s, a) [A, R], P(o | b, a) [A, O], R(b, a) [A])``.
    """
    total = 0
    for s in support:
        total += next_start[s + 1] - next_start[s]
    found = np.empty(min(total, len(position)), np.int64)
    count = 0
    for s in support:
        for i in range(next_start[s], next_start[s + 1]):
            if position[next_state[i]] < 0:
                position[next_state[i]] = 0
                found[count] = next_state[i]
                count += 1
    reachable = np.sort(found[:count])
    for r in range(count):
        position[reachable[r]] = r
    num_actions, num_observations = observation.shape[0], observation.shape[2]
    predicted = np.zeros((num_actions, count))
    rewards = np.zeros(num_actions)
    for a in range(num_actions):
        for j in range(len(support)):
            s, w = support[j], weights[j]
            for i in range(next_start[s], next_start[s + 1]):  # the other states add exact zeros
                predicted[a, position[next_state[i]]] += w * next_prob[i, a]
            rewards[a] += w * reward[s, a]
    probability = np.zeros((num_actions, num_observations))
    for a in range(num_actions):
        for r in range(count):
            if predicted[a, r] != 0.0:  # else it adds exact zeros
                for o in range(num_observations):
                    probability[a, o] += predicted[a, r] * observation[a, reachable[r], o]
    for r in range(count):
        position[reachable[r]] = -1
    return reachable, predicted, probability, rewards


@numba.njit(cache=True)
def expand_support(
    next_start: np.ndarray,
    next_state: np.ndarray,
    next_prob: np.ndarray,
    observation: np.ndarray,
    reward: np.ndarray,
    support: np.ndarray,
    weights: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Every successor of the belief ``weights`` on ``support``, from the arrays that :func:`new_model` takes.

    Returns:
        ``(reachable [R], P(o | b, a) [A, O], posteriors [A, O, R], R(b, a) [A])``; the posteriors of
        impossible observations are zero.
    """
    position = np.full(len(next_start) - 1, -1, np.int64)
    reachable, predicted, probability, rewards = _predict(
        next_start, next_state, next_prob, observation, reward, position, support, weights
    )
    num_actions, num_observations, count = probability.shape[0], probability.shape[1], len(reachable)
    posterior = np.zeros((num_actions, num_observations, count))
    for a in range(num_actions):
        for o in range(num_observations):
            if probability[a, o] > 0.0:
                for r in range(count):
                    posterior[a, o, r] = predicted[a, r] * observation[a, reachable[r], o] / probability[a, o]
    return reachable, probability, posterior, rewards


@numba.njit(cache=True)
def _compute_successors(
    m: Model, support: np.ndarray, weights: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """:func:`successors` without the memo."""
    reachable, predicted, probability, rewards = _predict(
        m.next_start, m.next_state, m.next_prob, m.observation, m.reward, m.position, support, weights
    )
    num_actions, num_observations, count = m.num_actions, m.num_observations, len(reachable)
    possible = 0
    for a in range(num_actions):
        for o in range(num_observations):
            possible += probability[a, o] > 0.0
    splits, edge_weights = np.empty(num_actions + 1, np.int64), np.empty(possible)
    posteriors, corner_states = np.empty((possible, count)), np.empty(possible, np.int64)
    row = 0
    splits[0] = 0
    for a in range(num_actions):
        for o in range(num_observations):
            p = probability[a, o]
            if p > 0.0:
                edge_weights[row] = m.discount * p
                positive, last = 0, -1
                for r in range(count):
                    value = 0.0
                    if predicted[a, r] != 0.0:
                        value = predicted[a, r] * m.observation[a, reachable[r], o] / p
                    posteriors[row, r] = value
                    if value != 0.0:
                        positive, last = positive + 1, r
                corner_states[row] = reachable[last] if positive == 1 else -1  # a corner belief
                row += 1
        splits[a + 1] = row
    return splits, edge_weights, reachable, posteriors, corner_states, rewards


@numba.njit(cache=True)
def _reserve(pool: np.ndarray, end: int, count: int) -> np.ndarray:
    """``pool``, or a copy at least twice as long, with room for ``count`` entries after ``end``."""
    if end + count <= len(pool):
        return pool
    grown = np.empty(max(2 * len(pool), end + count), pool.dtype)
    grown[:end] = pool[:end]
    return grown


@numba.njit(cache=True)
def corner_successors(
    m: Model, state: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """:func:`successors` of the corner belief of ``state``, computed once and then read from the memo.

    The memo holds, from ``memo_ints_at[state]``: ``k``, ``R``, the splits, the corner states and the
    reachable states; from ``memo_floats_at[state]``: the weights, the rewards and the ``[k, R]`` posteriors.
    The arrays returned are views of the memo.
    """
    actions = m.num_actions
    if m.memo_ints_at[state] < 0:
        splits, weights, reachable, posteriors, corner_states, rewards = _compute_successors(
            m, np.full(1, state, np.int64), np.ones(1)
        )
        count, width = len(weights), len(reachable)
        start, end = m.ints_end, m.ints_end + 2 + actions + 1 + count + width
        m.memo_ints = _reserve(m.memo_ints, start, end - start)
        ints = m.memo_ints
        ints[start], ints[start + 1] = count, width
        ints[start + 2 : start + 3 + actions] = splits
        ints[start + 3 + actions : start + 3 + actions + count] = corner_states
        ints[start + 3 + actions + count : end] = reachable
        m.memo_ints_at[state], m.ints_end = start, end
        start, end = m.floats_end, m.floats_end + count + actions + count * width
        m.memo_floats = _reserve(m.memo_floats, start, end - start)
        floats = m.memo_floats
        floats[start : start + count] = weights
        floats[start + count : start + count + actions] = rewards
        floats[start + count + actions : end] = posteriors.ravel()
        m.memo_floats_at[state], m.floats_end = start, end
    first = m.memo_ints_at[state]
    count, width = m.memo_ints[first], m.memo_ints[first + 1]
    ints = m.memo_ints[first + 2 : first + 3 + actions + count + width]
    splits, corner_states = ints[: actions + 1], ints[actions + 1 : actions + 1 + count]
    reachable = ints[actions + 1 + count : actions + 1 + count + width]
    first = m.memo_floats_at[state]
    floats = m.memo_floats[first : first + count + actions + count * width]
    weights, rewards = floats[:count], floats[count : count + actions]
    posteriors = floats[count + actions :].reshape((count, width))
    return splits, weights, reachable, posteriors, corner_states, rewards


@numba.njit(cache=True)
def successors(
    m: Model, support: np.ndarray, weights: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The successors with non-zero probability of the belief ``weights`` on ``support`` (positive entries).

    Returns:
        ``(splits [A + 1], γ P(o | b, a) [k], reachable [R], posteriors [k, R], corner states [k],
        R(b, a) [A])`` as :class:`~torchrl_statebelief.planning.search.Successors` describes them; memo
        views for a corner belief.
    """
    if len(support) == 1:
        return corner_successors(m, support[0])
    return _compute_successors(m, support, weights)


@numba.njit(cache=True)
def belief_support(states: np.ndarray, probs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(states, probs)`` restricted to the positive probabilities."""
    count = 0
    for p in probs:
        count += p > 0.0
    support, positive = np.empty(count, np.int64), np.empty(count)
    count = 0
    for i in range(len(probs)):
        if probs[i] > 0.0:
            support[count], positive[count] = states[i], probs[i]
            count += 1
    return support, positive


@numba.njit(cache=True)
def revealable_states(
    support: np.ndarray, probs: np.ndarray, terminal: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The non-terminal states of ``support`` and their probabilities; all of them if all are terminal."""
    live = 0
    for s in support:
        live += not terminal[s]
    if live == 0:
        return support.copy(), probs.copy()
    states, weights = np.empty(live, np.int64), np.empty(live)
    live = 0
    for i in range(len(support)):
        if not terminal[support[i]]:
            states[live], weights[live] = support[i], probs[i]
            live += 1
    return states, weights


# ------------------------------------------------------------------- bounds
@numba.njit(cache=True)
def _max_products(stack: np.ndarray, states: np.ndarray, probs: np.ndarray, out: np.ndarray) -> None:
    """``out[k] = max_v Σ_r probs[k, r] stack[v, states[r]]``; each sum in fused multiply-adds by ``r``.

    Zero probabilities are skipped: with finite vectors they add exact zeros.
    """
    totals = np.empty(stack.shape[0])
    for k in range(probs.shape[0]):
        totals[:] = 0.0
        for r in range(len(states)):
            p = probs[k, r]
            if p != 0.0:
                for v in range(stack.shape[0]):  # independent sums: they overlap in the pipeline
                    totals[v] = _fma(p, stack[v, states[r]], totals[v])
        out[k] = totals.max()


@numba.njit(cache=True)
def belief_bounds(
    upper: np.ndarray, lower: np.ndarray, states: np.ndarray, probs: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """``(max_v ⟨b, upper_v⟩, max_v ⟨b, lower_v⟩)`` at the beliefs ``probs`` ``[k, R]`` over ``states``.

    Args:
        upper: ``[V, S]`` alpha vectors.
        lower: ``[W, S]`` alpha vectors.
        states: ``[R]`` the beliefs' states.
        probs: ``[k, R]`` the beliefs.
    """
    upper_values, lower_values = np.empty(probs.shape[0]), np.empty(probs.shape[0])
    _max_products(upper, states, probs, upper_values)
    _max_products(lower, states, probs, lower_values)
    return upper_values, lower_values


_warmed = False


def warm_up() -> None:
    """Compiles (or loads from the cache) every kernel once per process, with the types the planners pass."""
    global _warmed
    if _warmed:
        return
    next_start, next_state, next_prob = np.array([0, 2, 4]), np.array([0, 1, 0, 1]), np.full((4, 1), 0.5)
    observation, reward, terminal = (
        np.array([[[1.0, 0.0], [0.5, 0.5]]]),
        np.zeros((2, 1)),
        np.array([False, True]),
    )
    support, probs = np.array([0, 1]), np.array([0.5, 0.5])
    expand_support(next_start, next_state, next_prob, observation, reward, support, probs)
    m = new_model(next_start, next_state, next_prob, observation, reward, terminal, 0.9)
    successors(m, support, probs)
    successors(m, support[:1].copy(), np.ones(1))
    belief_support(support, probs)
    revealable_states(support, probs, terminal)
    belief_bounds(reward.T.copy(), reward.T.copy(), support, probs[None])
    _warmed = True
