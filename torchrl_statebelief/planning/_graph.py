"""The search graph of :class:`~torchrl_statebelief.planning.AEMSSR` in arrays: its storage and read-out.

The graph of one search is a :class:`Graph`, a numba structure of growable NumPy arrays (every
array over nodes doubles when full, so its length is a capacity and ``size`` the node count):

* **per node** ``n``: the bounds ``upper``/``lower``; ``best``/``best_node``, the best
  ``P(h) ê`` over the fringe of the node's tree part and the fringe node that has it (``ê`` and
  the node itself at a fringe node); ``corner_state`` (-1 for a belief node); a belief node's
  ``parent`` and ``parent_weight`` (its edge's ``γ P(o | b, a)``); ``greedy``, the action of
  the upper-bound greedy policy π̂ (``num_actions`` for a request); ``stale``, set when a
  child's corner flow changed since the node's last backup; ``priority``, its entry in the
  ancestor work queue (0 when not queued); a belief node's belief: its support and their
  probabilities, the ``belief_size[n]`` entries of the pool ``belief_states``/``belief_probs``
  from ``belief_start[n]``, stored when the node is made (-1 and 0 for a corner node);
* **per expanded node**, through ``slot[n]``: the rows ``action_start[slot]``, ``[A + 2]``
  offsets into the edge arrays ``edge_node``/``edge_weight`` (action ``a``'s children are
  ``action_start[slot, a]:action_start[slot, a + 1]``, a belief node's request branch is
  action ``A``: the corner nodes of its support, weighted by ``b(s)``), ``reward``
  (``R(b, a)``), ``loop`` (the summed weight of a corner's edges to itself, where
  ``has_loop``) and the action values ``q_upper``/``q_lower`` (``[A + 1]``, a request last);
* **corner parents**: a linked list per corner (``parent_head[corner]``, then ``cp_next``) of
  ``(cp_node, cp_weight)``, the parents and the summed weight of their edges to the corner;
* **corner flows**: the direct-path weights of a node's greedy tree part into the corners, a
  list of ``(state, mass)`` in the order of first appearance (the order of the Python dicts
  they replace, which fixes the order of the corner system) at ``flow_start[n]``, of length
  ``flow_size[n]`` (-1 before the first backup), in a pool ``flow_state``/``flow_mass`` with
  room ``flow_room[n]``; the pool is compacted when it is full;
* **the work queue**: a binary heap of ``(heap_key, heap_node)``, ordered as Python compares
  the tuples ``(-effect, node)``;
* **the corner solution** of Eq. 4.17: ``order`` (the expanded corners reachable under π̂),
  their ``psi``, and the unexpanded corners ``leaf_states`` with their ``leaf_psi``; ``solved``
  is cleared when an origin's flow changes;
* **the kept corner system** (:func:`~torchrl_statebelief.planning._corner_system.solve_corner_psi`):
  ``sys_index[state]`` (-1 outside) and ``sys_state``, the expanded corners in the order they joined;
  ``sys_matrix`` ``A = I - Ψ̄`` and ``sys_inverse_t``, ``A^{-1}`` transposed, over their leading
  ``sys_size`` block;
  ``sys_dirty[state]``, set when the corner's flow changed since the last solve;
  ``sys_refreshes``, how often ``A^{-1}`` had to be computed afresh.

The graph's kernels, by concept: this module (storage: the graph, its nodes, beliefs and history,
and views for inspection); :mod:`~torchrl_statebelief.planning._expansion` (Algorithm 4's selection
and the expansion of a node); :mod:`~torchrl_statebelief.planning._backup` (backups and the ancestor
work queue); :mod:`~torchrl_statebelief.planning._corner_system` (the corner system Ψ of Eq. 4.17).
Everything is compiled with ``cache=True`` on first use: the planner imports them, and calls
:func:`~torchrl_statebelief.planning._expansion.warm_up`, when it is built, never at package import.
numba's cache does not follow calls across files: the planner's import discards the four modules'
cached kernels whenever any of them or :mod:`torchrl_statebelief.pomdp.kernels` changed
(:func:`~torchrl_statebelief.pomdp.numba_cache.discard_stale_caches`).
"""

from __future__ import annotations

import numba
import numpy as np
from numba.core import types
from numba.experimental import structref

from torchrl_statebelief.pomdp import kernels as model
from torchrl_statebelief.pomdp.kernels import MODEL

__all__ = [
    "NO_NODE",
    "ROOT",
    "Graph",
    "arrays",
    "capacity",
    "corner_solution",
    "grown_array",
    "grown_rows",
    "history",
    "kept_system",
    "new_graph",
    "new_node",
    "next_stamp",
    "record",
    "reserve_nodes",
    "reserve_slot",
    "store_belief",
]

ROOT = 0
"""The root node: the belief searched from."""
NO_NODE = -1
"""No node (no parent, no best fringe node, no greedy action yet)."""


@structref.register
class _GraphType(types.StructRef):
    """The numba type of :class:`Graph`."""

    def preprocess_fields(
        self, fields: tuple[tuple[str, types.Type], ...]
    ) -> tuple[tuple[str, types.Type], ...]:
        return tuple((name, types.unliteral(kind)) for name, kind in fields)


class Graph(structref.StructRefProxy):
    """The search graph of one AEMS-SR search (opaque in Python: read it through :func:`arrays`)."""


structref.define_boxing(_GraphType, Graph)


_F, _I, _B = types.float64[::1], types.int64[::1], types.boolean[::1]


_F2, _I2 = types.float64[:, ::1], types.int64[:, ::1]


_GRAPH = _GraphType(
    [
        ("num_states", types.int64),
        ("num_actions", types.int64),
        ("cost", types.float64),
        ("threshold", types.float64),
        ("size", types.int64),
        ("slots", types.int64),
        ("edges", types.int64),
        ("parents", types.int64),
        ("flow_end", types.int64),
        ("heap_size", types.int64),
        ("stamp", types.int64),
        ("solved", types.boolean),
        ("history_size", types.int64),
        ("beliefs_end", types.int64),
        ("model", MODEL),
        ("upper_stack", _F2),
        ("lower_stack", _F2),
        # per node
        ("upper", _F),
        ("lower", _F),
        ("best", _F),
        ("best_node", _I),
        ("corner_state", _I),
        ("parent", _I),
        ("parent_weight", _F),
        ("expanded", _B),
        ("greedy", _I),
        ("stale", _B),
        ("slot", _I),
        ("priority", _F),
        ("flow_start", _I),
        ("flow_size", _I),
        ("flow_room", _I),
        ("parent_head", _I),
        ("belief_start", _I),
        ("belief_size", _I),
        # per state
        ("corner_of_state", _I),
        ("state_expanded", _B),
        ("corner_upper", _F),
        ("corner_lower", _F),
        ("mark", _I),
        ("scratch_mass", _F),
        ("scratch_state", _I),
        ("position", _I),
        # per expanded node
        ("action_start", _I2),
        ("reward", _F2),
        ("loop", _F2),
        ("has_loop", _B),
        ("q_upper", _F2),
        ("q_lower", _F2),
        # edges, corner parents, flows, work queue, corner solution, history
        ("edge_node", _I),
        ("edge_weight", _F),
        ("cp_node", _I),
        ("cp_weight", _F),
        ("cp_next", _I),
        ("flow_state", _I),
        ("flow_mass", _F),
        ("heap_key", _F),
        ("heap_node", _I),
        ("order", _I),
        ("psi", _F),
        ("leaf_states", _I),
        ("leaf_psi", _F),
        ("history", _F2),
        ("belief_states", _I),
        ("belief_probs", _F),
        # the maintained corner system (see solve_corner_psi)
        ("sys_size", types.int64),
        ("sys_refreshes", types.int64),
        ("sys_index", _I),
        ("sys_state", _I),
        ("sys_dirty", _B),
        ("sys_matrix", _F2),
        ("sys_inverse_t", _F2),
    ]
)


# --------------------------------------------------------------- storage
@numba.njit(cache=True)
def grown_array(array: np.ndarray, capacity: int) -> np.ndarray:
    """``array`` copied into a new array of at least ``capacity`` entries (doubling)."""
    length = max(2 * len(array), capacity)
    grown = np.empty(length, array.dtype)
    grown[: len(array)] = array
    return grown


@numba.njit(cache=True)
def grown_rows(array: np.ndarray, capacity: int) -> np.ndarray:
    """The 2-D ``array`` copied into a new array of at least ``capacity`` rows (doubling)."""
    rows = max(2 * array.shape[0], capacity)
    grown = np.empty((rows, array.shape[1]), array.dtype)
    grown[: array.shape[0]] = array
    return grown


@numba.njit(cache=True)
def reserve_nodes(g: Graph, count: int) -> None:
    """Grows the per-node arrays to hold ``count`` more nodes."""
    needed = g.size + count
    if needed <= len(g.upper):
        return
    g.upper, g.lower, g.best = (
        grown_array(g.upper, needed),
        grown_array(g.lower, needed),
        grown_array(g.best, needed),
    )
    g.best_node, g.corner_state = grown_array(g.best_node, needed), grown_array(g.corner_state, needed)
    g.parent, g.parent_weight = grown_array(g.parent, needed), grown_array(g.parent_weight, needed)
    g.expanded, g.greedy, g.stale = (
        grown_array(g.expanded, needed),
        grown_array(g.greedy, needed),
        grown_array(g.stale, needed),
    )
    g.slot, g.priority = grown_array(g.slot, needed), grown_array(g.priority, needed)
    g.flow_start, g.flow_size = grown_array(g.flow_start, needed), grown_array(g.flow_size, needed)
    g.flow_room, g.parent_head = grown_array(g.flow_room, needed), grown_array(g.parent_head, needed)
    g.belief_start, g.belief_size = grown_array(g.belief_start, needed), grown_array(g.belief_size, needed)


@numba.njit(cache=True)
def reserve_slot(g: Graph) -> int:
    """A new row of the per-expanded-node arrays."""
    slot = g.slots
    if slot == g.action_start.shape[0]:
        g.action_start, g.reward = grown_rows(g.action_start, slot + 1), grown_rows(g.reward, slot + 1)
        g.loop, g.has_loop = grown_rows(g.loop, slot + 1), grown_array(g.has_loop, slot + 1)
        g.q_upper, g.q_lower = grown_rows(g.q_upper, slot + 1), grown_rows(g.q_lower, slot + 1)
    g.slots = slot + 1
    return slot


@numba.njit(cache=True)
def new_node(
    g: Graph,
    upper: float,
    lower: float,
    state: int,
    parent: int,
    weight: float,
    belief_start: int,
    belief_size: int,
) -> int:
    """A fringe node (capacity reserved by the caller)."""
    node = g.size
    g.size = node + 1
    g.upper[node], g.lower[node] = upper, lower
    g.best[node], g.best_node[node] = upper - lower, node
    g.corner_state[node], g.parent[node], g.parent_weight[node] = state, parent, weight
    g.expanded[node], g.greedy[node], g.stale[node], g.slot[node] = False, NO_NODE, False, NO_NODE
    g.priority[node] = 0.0
    g.flow_start[node], g.flow_size[node], g.flow_room[node] = 0, -1, 0
    g.parent_head[node], g.belief_start[node], g.belief_size[node] = NO_NODE, belief_start, belief_size
    return node


@numba.njit(cache=True)
def new_graph(
    m: model.Model,
    upper_stack: np.ndarray,
    lower_stack: np.ndarray,
    cost: float,
    threshold: float,
    corner_upper: np.ndarray,
    corner_lower: np.ndarray,
    root_states: np.ndarray,
    root_probs: np.ndarray,
    capacity: np.ndarray,
) -> Graph:
    """A graph holding only its root, a fringe belief node at the tables' bounds.

    Args:
        m: the compiled model (with its memo of corner successors).
        upper_stack: ``[A + 1, S]`` the bound tables' upper alpha vectors, the request vector last.
        lower_stack: ``[K + 1, S]`` their lower alpha vectors.
        cost: the request cost ``c``.
        threshold: the ancestor updates' ``update_threshold``.
        corner_upper: ``[S]`` the bound tables' corner upper bounds (new corner nodes start there).
        corner_lower: ``[S]`` their corner lower bounds.
        root_states: the support of the root's belief.
        root_probs: its probabilities.
        capacity: ``[7]`` what earlier searches needed, as :func:`capacity` gives it (zeros: small
            defaults); half as much again is reserved. The arrays grow as needed, by copying: a
            search that fits spares itself copies of milliseconds, which could fall near its deadline.
    """
    g = structref.new(_GRAPH)
    num_states, num_actions, width = m.num_states, m.num_actions, m.num_actions + 1
    room = capacity + capacity // 2
    nodes, slots, edges, parents = (
        max(room[0], 1024),
        max(room[1], 256),
        max(room[2], 1024),
        max(room[3], 1024),
    )
    flows, beliefs, history_rows = max(room[4], 1024), max(room[5], 4096), max(room[6], 256)
    g.num_states, g.num_actions, g.cost, g.threshold = num_states, num_actions, cost, threshold
    g.model, g.upper_stack, g.lower_stack = m, upper_stack, lower_stack
    g.size, g.slots, g.edges, g.parents, g.flow_end, g.heap_size, g.stamp = 0, 0, 0, 0, 0, 0, 0
    g.solved, g.history_size, g.beliefs_end = False, 0, 0
    g.upper, g.lower, g.best = np.empty(nodes), np.empty(nodes), np.empty(nodes)
    g.best_node, g.corner_state = np.empty(nodes, np.int64), np.empty(nodes, np.int64)
    g.parent, g.parent_weight = np.empty(nodes, np.int64), np.empty(nodes)
    g.expanded, g.greedy, g.stale = (
        np.empty(nodes, np.bool_),
        np.empty(nodes, np.int64),
        np.empty(nodes, np.bool_),
    )
    g.slot, g.priority = np.empty(nodes, np.int64), np.empty(nodes)
    g.flow_start, g.flow_size = np.empty(nodes, np.int64), np.empty(nodes, np.int64)
    g.flow_room, g.parent_head = np.empty(nodes, np.int64), np.empty(nodes, np.int64)
    g.belief_start, g.belief_size = np.empty(nodes, np.int64), np.empty(nodes, np.int64)
    g.corner_of_state, g.state_expanded = (
        np.full(num_states, NO_NODE, np.int64),
        np.zeros(num_states, np.bool_),
    )
    g.corner_upper, g.corner_lower = corner_upper, corner_lower
    g.mark, g.scratch_mass = np.zeros(num_states, np.int64), np.zeros(num_states)
    g.scratch_state, g.position = np.empty(num_states, np.int64), np.full(num_states, -1, np.int64)
    g.action_start, g.reward = np.empty((slots, num_actions + 2), np.int64), np.empty((slots, num_actions))
    g.loop, g.has_loop = np.empty((slots, num_actions)), np.empty(slots, np.bool_)
    g.q_upper, g.q_lower = np.empty((slots, width)), np.empty((slots, width))
    g.edge_node, g.edge_weight = np.empty(edges, np.int64), np.empty(edges)
    g.cp_node, g.cp_weight, g.cp_next = (
        np.empty(parents, np.int64),
        np.empty(parents),
        np.empty(parents, np.int64),
    )
    g.flow_state, g.flow_mass = np.empty(flows, np.int64), np.empty(flows)
    g.heap_key, g.heap_node = np.empty(64), np.empty(64, np.int64)
    g.order, g.psi = np.empty(0, np.int64), np.empty(0)
    g.leaf_states, g.leaf_psi = np.empty(0, np.int64), np.empty(0)
    g.history = np.empty((history_rows, 2))
    g.belief_states, g.belief_probs = np.empty(beliefs, np.int64), np.empty(beliefs)
    g.sys_size, g.sys_refreshes = 0, 0
    g.sys_index, g.sys_state = np.full(num_states, -1, np.int64), np.empty(num_states, np.int64)
    g.sys_dirty = np.zeros(num_states, np.bool_)
    g.sys_matrix, g.sys_inverse_t = np.empty((0, 0)), np.empty((0, 0))
    upper, lower = model.belief_bounds(
        upper_stack, lower_stack, root_states, root_probs.reshape((1, len(root_probs)))
    )
    new_node(g, upper[0], lower[0], -1, NO_NODE, 1.0, *store_belief(g, root_states, root_probs))
    record(g)
    return g


@numba.njit(cache=True)
def record(g: Graph) -> None:
    """Appends ``(L(b0), U(b0))`` to the history."""
    if g.history_size == g.history.shape[0]:
        g.history = grown_rows(g.history, g.history_size + 1)
    g.history[g.history_size, 0], g.history[g.history_size, 1] = g.lower[ROOT], g.upper[ROOT]
    g.history_size += 1


@numba.njit(cache=True)
def next_stamp(g: Graph) -> int:
    """A fresh value for ``mark``: a state is marked in the current pass iff ``mark[state]`` equals it."""
    g.stamp += 1
    return g.stamp


@numba.njit(cache=True)
def store_belief(g: Graph, states: np.ndarray, probs: np.ndarray) -> tuple[int, int]:
    """Stores the belief ``probs`` on ``states`` (positive entries); its ``(start, size)`` in the pool."""
    start, size = g.beliefs_end, 0
    if start + len(states) > len(g.belief_states):
        g.belief_states = grown_array(g.belief_states, start + len(states))
        g.belief_probs = grown_array(g.belief_probs, start + len(states))
    for i in range(len(states)):
        if probs[i] > 0.0:
            g.belief_states[start + size], g.belief_probs[start + size] = states[i], probs[i]
            size += 1
    g.beliefs_end = start + size
    return start, size


# ------------------------------------------------------------ inspection
@numba.njit(cache=True)
def capacity(g: Graph) -> np.ndarray:
    """``[7]`` what ``g``'s arrays hold, :func:`new_graph`'s ``capacity`` for a search like this one.

    Nodes, expanded nodes, edges, corner parents, flow entries, belief entries, history rows.
    """
    return np.array([g.size, g.slots, g.edges, g.parents, g.flow_end, g.beliefs_end, g.history_size])


@numba.njit(cache=True)
def arrays(g: Graph) -> tuple[np.ndarray, ...]:
    """Views of the graph's arrays, trimmed to their sizes, for inspection from Python.

    Returns:
        ``(upper, lower, best, best_node, corner_state, parent, expanded, greedy, slot,
        corner_of_state, state_expanded, action_start, edge_node, edge_weight, q_upper, q_lower)``.
    """
    n, slots = g.size, g.slots
    return (
        g.upper[:n],
        g.lower[:n],
        g.best[:n],
        g.best_node[:n],
        g.corner_state[:n],
        g.parent[:n],
        g.expanded[:n],
        g.greedy[:n],
        g.slot[:n],
        g.corner_of_state,
        g.state_expanded,
        g.action_start[:slots],
        g.edge_node[: g.edges],
        g.edge_weight[: g.edges],
        g.q_upper[:slots],
        g.q_lower[:slots],
    )


@numba.njit(cache=True)
def history(g: Graph) -> np.ndarray:
    """``[expansions + 1, 2]`` ``(L(b0), U(b0))`` at the start and after every expansion."""
    return g.history[: g.history_size]


@numba.njit(cache=True)
def kept_system(g: Graph) -> tuple[int, int]:
    """``(corners, refreshes)`` of the kept corner system: its size, how often its inverse was recomputed."""
    return g.sys_size, g.sys_refreshes


@numba.njit(cache=True)
def corner_solution(g: Graph) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``(expanded corner nodes, their Ψ, unexpanded corner states, their Ψ)`` of the last corner solution."""
    return g.order, g.psi, g.leaf_states, g.leaf_psi
