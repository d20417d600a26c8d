"""Algorithm 4's selection and the expansion of a node of the AEMS-SR graph, one search step at a time.

:func:`node_to_expand` picks the fringe node of largest ``Ψ(b0, b)(U(b) - L(b))``; :func:`expand`
computes its successors with the planner's compiled model (:mod:`~torchrl_statebelief.pomdp.kernels`,
whose memo holds the corner beliefs' successors) and the offline bounds of the new children from the
bound tables' alpha vectors (read in place, so the planner's refinements between searches are seen),
and links them into the graph (:mod:`~torchrl_statebelief.planning._graph`); :func:`expand_next` does
both and starts the ancestor updates (:mod:`~torchrl_statebelief.planning._backup`). :func:`warm_up`
compiles every kernel of the search once per process. numba's cache does not follow calls
across files: the planner discards these kernels' cache when any kernel module changed
(:func:`~torchrl_statebelief.pomdp.numba_cache.discard_stale_caches`).
"""

from __future__ import annotations

import numba
import numpy as np

from torchrl_statebelief.planning._backup import drop_updates, update_ancestors
from torchrl_statebelief.planning._corner_system import (
    corner_system,
    prepare_corner_psi,
    set_corner_psi,
    solve_corner_psi,
)
from torchrl_statebelief.planning._graph import (
    NO_NODE,
    ROOT,
    Graph,
    arrays,
    capacity,
    corner_solution,
    grown_array,
    history,
    kept_system,
    new_graph,
    new_node,
    next_stamp,
    reserve_nodes,
    reserve_slot,
    store_belief,
)
from torchrl_statebelief.pomdp import kernels as model

__all__ = ["NEED_SOLVE", "NO_FRINGE", "expand", "expand_next", "node_to_expand", "warm_up"]

NO_FRINGE = -1
"""What :func:`node_to_expand` answers once the root gap is closed, or no fringe node has a gap."""

NEED_SOLVE = -2
"""What :func:`node_to_expand` answers when the corner system must be solved first."""


# ------------------------------------------------------------- expansion
@numba.njit(cache=True)
def _add_corners(g: Graph, states: np.ndarray) -> None:
    """Adds the missing corner nodes of ``states`` (-1: none), in increasing order, at the table bounds."""
    stamp = next_stamp(g)
    missing = np.empty(len(states), np.int64)
    count = 0
    for state in states:
        if state >= 0 and g.corner_of_state[state] < 0 and g.mark[state] != stamp:
            g.mark[state] = stamp
            missing[count] = state
            count += 1
    if count == 0:
        return
    reserve_nodes(g, count)
    for state in np.sort(missing[:count]):
        g.corner_of_state[state] = new_node(
            g, g.corner_upper[state], g.corner_lower[state], state, NO_NODE, 0.0, -1, 0
        )


@numba.njit(cache=True)
def _add_parent(g: Graph, corner: int, parent: int, weight: float) -> None:
    """Adds ``weight`` to the edge ``parent -> corner`` (a parent's edges all come from its one expansion)."""
    head = g.parent_head[corner]
    if head >= 0 and g.cp_node[head] == parent:
        g.cp_weight[head] += weight
        return
    entry = g.parents
    if entry == len(g.cp_node):
        g.cp_node, g.cp_weight = grown_array(g.cp_node, entry + 1), grown_array(g.cp_weight, entry + 1)
        g.cp_next = grown_array(g.cp_next, entry + 1)
    g.cp_node[entry], g.cp_weight[entry], g.cp_next[entry] = parent, weight, head
    g.parent_head[corner] = entry
    g.parents = entry + 1


@numba.njit(cache=True)
def expand(g: Graph, node: int) -> None:
    """Expands the fringe node ``node`` (no backup): A × Ω posteriors, and a belief node's request branch."""
    state = g.corner_state[node]
    if state >= 0:
        splits, weights, reachable, posteriors, corner_states, reward = model.corner_successors(
            g.model, state
        )
        request_states, request_probs = np.empty(0, np.int64), np.empty(0)
    else:
        start, size = g.belief_start[node], g.belief_size[node]
        support, probs = g.belief_states[start : start + size], g.belief_probs[start : start + size]
        splits, weights, reachable, posteriors, corner_states, reward = model.successors(
            g.model, support, probs
        )
        request_states, request_probs = model.revealable_states(support, probs, g.model.terminal)
    beliefs = posteriors[corner_states < 0]
    upper, lower = model.belief_bounds(g.upper_stack, g.lower_stack, reachable, beliefs)
    _link(
        g,
        node,
        weights,
        splits,
        reward,
        corner_states,
        reachable,
        beliefs,
        upper,
        lower,
        request_states,
        request_probs,
    )


@numba.njit(cache=True)
def _link(
    g: Graph,
    node: int,
    weights: np.ndarray,
    splits: np.ndarray,
    reward: np.ndarray,
    corner_states: np.ndarray,
    reachable: np.ndarray,
    beliefs: np.ndarray,
    child_upper: np.ndarray,
    child_lower: np.ndarray,
    request_states: np.ndarray,
    request_probs: np.ndarray,
) -> None:
    """Links the successors of the fringe node ``node`` (the bookkeeping of one expansion).

    Args:
        g: the graph.
        node: the node expanded.
        weights: ``[k]`` ``γ P(o | b, a)`` of the successors
            (:func:`~torchrl_statebelief.pomdp.kernels.successors`).
        splits: ``[A + 1]`` action ``a``'s successors are ``splits[a]:splits[a + 1]``.
        reward: ``[A]`` ``R(b, a)``.
        corner_states: ``[k]`` the state of a successor that is a corner belief, else -1.
        reachable: ``[R]`` the states the successors' beliefs are over.
        beliefs: ``[m, R]`` the beliefs of the ``m`` other successors, in order.
        child_upper: ``[m]`` their upper bounds.
        child_lower: ``[m]`` their lower bounds.
        request_states: a belief node's request branch: the revealable states (empty for a corner).
        request_probs: their probabilities.
    """
    actions, count, requests = g.num_actions, len(weights), len(request_states)
    first_edge = g.edges
    if first_edge + count + requests > len(g.edge_node):
        g.edge_node = grown_array(g.edge_node, first_edge + count + requests)
        g.edge_weight = grown_array(g.edge_weight, first_edge + count + requests)
    g.edges = first_edge + count + requests
    slot = reserve_slot(g)
    g.slot[node] = slot
    reserve_nodes(g, len(child_upper))
    row = 0
    for i in range(count):
        g.edge_weight[first_edge + i] = weights[i]
        if corner_states[i] < 0:
            start, size = store_belief(g, reachable, beliefs[row])
            g.edge_node[first_edge + i] = new_node(
                g, child_upper[row], child_lower[row], -1, node, weights[i], start, size
            )
            row += 1
    if row < count:
        _add_corners(g, corner_states)
        for i in range(count):
            if corner_states[i] >= 0:
                corner = g.corner_of_state[corner_states[i]]
                g.edge_node[first_edge + i] = corner
                _add_parent(g, corner, node, weights[i])
    has_loop = False
    for a in range(actions):
        g.action_start[slot, a] = first_edge + splits[a]
        g.reward[slot, a] = reward[a]
        loop = 0.0
        for edge in range(first_edge + splits[a], first_edge + splits[a + 1]):
            if g.edge_node[edge] == node:  # a corner's posterior can be the corner itself
                loop += g.edge_weight[edge]
                has_loop = True
        g.loop[slot, a] = loop
    g.has_loop[slot] = has_loop
    g.action_start[slot, actions] = first_edge + count
    g.action_start[slot, actions + 1] = first_edge + count + requests
    if requests:
        _add_corners(g, request_states)
        for i in range(requests):
            corner = g.corner_of_state[request_states[i]]
            g.edge_node[first_edge + count + i] = corner
            g.edge_weight[first_edge + count + i] = request_probs[i]
            _add_parent(g, corner, node, request_probs[i])
    state = g.corner_state[node]
    if state >= 0:
        g.state_expanded[state] = True
    g.expanded[node] = True


# ------------------------------------------------------------- selection
@numba.njit(cache=True)
def _leaf_score(g: Graph, i: int) -> float:
    """``Ψ (U - L)`` of the ``i``-th unexpanded corner of the corner solution."""
    corner = g.corner_of_state[g.leaf_states[i]]
    return g.leaf_psi[i] * (g.upper[corner] - g.lower[corner])


@numba.njit(cache=True)
def node_to_expand(g: Graph, epsilon: float) -> int:
    """Algorithm 4: the fringe node of largest ``Ψ(b0, b)(U(b) - L(b))``.

    Returns:
        That node; :data:`NO_FRINGE` once the root gap is at most ``epsilon`` or every gap is
        closed, :data:`NEED_SOLVE` when the corner system must be solved first.
    """
    if g.upper[ROOT] - g.lower[ROOT] <= epsilon:
        return NO_FRINGE
    if not g.expanded[ROOT]:
        return ROOT
    if prepare_corner_psi(g):
        return NEED_SOLVE
    best, best_node = g.best[ROOT], g.best_node[ROOT]
    if len(g.order):
        top, top_score = 0, g.psi[0] * g.best[g.order[0]]
        for i in range(1, len(g.order)):
            score = g.psi[i] * g.best[g.order[i]]
            if score > top_score:
                top, top_score = i, score
        if top_score > best:
            best, best_node = top_score, g.best_node[g.order[top]]
    if len(g.leaf_states):
        top, top_score = 0, _leaf_score(g, 0)
        for i in range(1, len(g.leaf_states)):
            score = _leaf_score(g, i)
            if score > top_score:
                top, top_score = i, score
        if top_score > best:
            best, best_node = top_score, g.corner_of_state[g.leaf_states[top]]
    if not best > 0.0:
        return NO_FRINGE
    return best_node


@numba.njit(cache=True)
def expand_next(g: Graph, epsilon: float) -> int:
    """One step of the search: Algorithm 4, the expansion of its node and the first backups of the update.

    Returns:
        :data:`NO_FRINGE` or :data:`NEED_SOLVE` as :func:`node_to_expand` (nothing was expanded);
        else 1 if updates are left (go on with
        :func:`~torchrl_statebelief.planning._backup.update_ancestors`), 0 if not.
    """
    node = node_to_expand(g, epsilon)
    if node < 0:
        return node
    expand(g, node)
    return 1 if update_ancestors(g, node) else 0


_warmed = False


def warm_up() -> None:
    """Compiles (or loads from the cache) every kernel once per process, on a two-state model.

    Every call here passes the types the planner passes, so that no search compiles anything.
    """
    global _warmed
    if _warmed:
        return
    model.warm_up()
    # two states that swap, one observation: the root is a uniform belief with a request branch, its posterior
    # is uniform too, and the corners' posteriors are corners
    m = model.new_model(
        np.array([0, 1, 2]),
        np.array([1, 0]),
        np.ones((2, 1)),
        np.ones((1, 2, 1)),
        np.zeros((2, 1)),
        np.zeros(2, np.bool_),
        0.5,
    )
    stack = np.array([[1.0, 1.0], [0.5, 0.5]])
    g = new_graph(
        m,
        stack,
        stack * 0.0,
        0.1,
        1e-6,
        np.ones(2),
        np.zeros(2),
        np.array([0, 1]),
        np.array([0.5, 0.5]),
        np.zeros(7, np.int64),
    )
    expand_next(g, 0.0)
    drop_updates(g)
    corner = int(arrays(g)[9][1])  # corner_of_state[1]
    expand(g, corner)
    while update_ancestors(g, corner):
        pass
    if prepare_corner_psi(g) and not solve_corner_psi(g, 1, 0.0):
        set_corner_psi(g, np.linalg.solve(*corner_system(g)))
    node_to_expand(g, 0.0)
    capacity(g)
    history(g)
    corner_solution(g)
    kept_system(g)
    _warmed = True
