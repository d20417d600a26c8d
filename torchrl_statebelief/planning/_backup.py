"""Backups of the AEMS-SR graph (Eq. 4.2-4.5) and the work queue of the ancestor updates.

A backup recomputes a node's action values and bounds from its children, its greedy action, the best
fringe score of its greedy subtree and its corner flow (the direct-path weights into the corners,
which feed the corner system of :mod:`~torchrl_statebelief.planning._corner_system`). After an
expansion, :func:`update_ancestors` backs the changes up through a priority queue; the deadline checks
stay in Python (it stops every 64 backups, 0.1 ms at most). numba's cache does not follow calls across files:
the planner discards these kernels' cache when any kernel module changed
(:func:`~torchrl_statebelief.pomdp.numba_cache.discard_stale_caches`).
"""

from __future__ import annotations

import math

import numba
import numpy as np

from torchrl_statebelief.planning._graph import NO_NODE, ROOT, Graph, grown_array, next_stamp, record

__all__ = ["drop_updates", "update_ancestors"]

_CHUNK = 64  # backups between two deadline checks


# ----------------------------------------------------------------- flows
@numba.njit(cache=True)
def _flow_add(g: Graph, stamp: int, count: int, state: int, mass: float) -> int:
    """Adds ``mass`` to ``state`` in the flow built in the scratch arrays; returns the new entry count."""
    if g.mark[state] != stamp:
        g.mark[state] = stamp
        g.scratch_mass[state] = 0.0
        g.scratch_state[count] = state
        count += 1
    g.scratch_mass[state] += mass
    return count


@numba.njit(cache=True)
def _store_flow(g: Graph, node: int, stamp: int, count: int) -> bool:
    """Stores the flow built in the scratch arrays as ``node``'s; returns whether its contents changed.

    The comparison ignores the order, as dict equality does; the new order is stored either way.
    """
    start, old_count = g.flow_start[node], g.flow_size[node]
    changed = old_count != count
    if not changed:
        for i in range(start, start + count):
            state = g.flow_state[i]
            if g.mark[state] != stamp or g.scratch_mass[state] != g.flow_mass[i]:
                changed = True
                break
    if count > g.flow_room[node]:
        room = count + count // 2
        if g.flow_end + room > len(g.flow_state):
            _compact_flows(g, room)
        start = g.flow_end
        g.flow_start[node], g.flow_room[node] = start, room
        g.flow_end = start + room
    for i in range(count):
        state = g.scratch_state[i]
        g.flow_state[start + i], g.flow_mass[start + i] = state, g.scratch_mass[state]
    g.flow_size[node] = count
    return changed


@numba.njit(cache=True)
def _compact_flows(g: Graph, needed: int) -> None:
    """Copies the live flows to the front of a pool with room for ``needed`` more entries (at least 2×)."""
    live = 0
    for node in range(g.size):
        live += max(g.flow_size[node], 0)
    length = max(len(g.flow_state), 2 * (live + needed))
    states, masses = np.empty(length, np.int64), np.empty(length)
    end = 0
    for node in range(g.size):
        count = g.flow_size[node]
        if count > 0:
            start = g.flow_start[node]
            states[end : end + count] = g.flow_state[start : start + count]
            masses[end : end + count] = g.flow_mass[start : start + count]
        g.flow_start[node], g.flow_room[node] = end, max(count, 0)
        end += max(count, 0)
    g.flow_state, g.flow_mass, g.flow_end = states, masses, end


# ---------------------------------------------------------------- backup
@numba.njit(cache=True)
def _backup_node(g: Graph, node: int) -> tuple[float, bool]:
    """Eq. 4.2-4.5 at ``node`` from its children, and the summaries of its greedy subtree.

    Returns:
        ``(change, summary_changed)``: how far the bounds moved; whether the greedy action,
        the best fringe score or the corner flow changed.
    """
    actions, slot = g.num_actions, g.slot[node]
    starts, q_upper, q_lower = g.action_start[slot], g.q_upper[slot], g.q_lower[slot]
    for a in range(actions):
        upper = lower = g.reward[slot, a]
        for edge in range(starts[a], starts[a + 1]):
            child = g.edge_node[edge]
            if child != node:  # self-loops are solved below
                upper += g.edge_weight[edge] * g.upper[child]
                lower += g.edge_weight[edge] * g.lower[child]
        q_upper[a], q_lower[a] = upper, lower
    width = actions
    if g.corner_state[node] < 0:
        width = actions + 1
        upper = lower = -g.cost
        for edge in range(starts[actions], starts[actions + 1]):
            upper += g.edge_weight[edge] * g.upper[g.edge_node[edge]]
            lower += g.edge_weight[edge] * g.lower[g.edge_node[edge]]
        q_upper[actions], q_lower[actions] = upper, lower
    old_upper, old_lower = g.upper[node], g.lower[node]
    if g.has_loop[slot]:
        # Self-loops solved exactly: the fixed point of V = max_a (q_a + w_a V) is max_a q_a / (1 - w_a),
        # what the work queue would converge to after infinitely many passes around the loop.
        loop = g.loop[slot]
        upper, lower = q_upper[0] / (1.0 - loop[0]), q_lower[0] / (1.0 - loop[0])
        for a in range(1, actions):
            upper = max(upper, q_upper[a] / (1.0 - loop[a]))
            lower = max(lower, q_lower[a] / (1.0 - loop[a]))
        upper, lower = min(old_upper, upper), max(old_lower, lower)
        for a in range(actions):
            q_upper[a] += loop[a] * upper
            q_lower[a] += loop[a] * lower
    greedy, best_lower = 0, q_lower[0]
    for a in range(1, width):
        if q_upper[a] > q_upper[greedy]:
            greedy = a
        best_lower = max(best_lower, q_lower[a])
    upper, lower = min(old_upper, q_upper[greedy]), max(old_lower, best_lower)
    if upper < lower:  # rounding never crosses the bounds
        upper = lower
    change = max(old_upper - upper, lower - old_lower)
    g.upper[node], g.lower[node] = upper, lower

    greedy_changed = g.greedy[node] != greedy
    # the corner flow depends on the greedy action and the children's flows, not on values:
    # recompute it only when one of those changed
    flow_stale = greedy_changed or g.stale[node]
    g.stale[node] = False
    best, best_node, flow_changed = 0.0, NO_NODE, False
    if greedy == actions:  # the greedy policy requests: only direct paths into corners
        if greedy_changed:
            stamp, count = next_stamp(g), 0
            for edge in range(starts[actions], starts[actions + 1]):
                count = _flow_add(g, stamp, count, g.corner_state[g.edge_node[edge]], g.edge_weight[edge])
            flow_changed = _store_flow(g, node, stamp, count)
    else:
        for edge in range(starts[greedy], starts[greedy + 1]):
            child = g.edge_node[edge]
            if g.corner_state[child] < 0:
                score = g.edge_weight[edge] * g.best[child]
                if score > best:
                    best, best_node = score, child
        if best_node != NO_NODE:
            best_node = g.best_node[best_node]  # the child's best fringe node
        if flow_stale:
            stamp, count = next_stamp(g), 0
            for edge in range(starts[greedy], starts[greedy + 1]):
                child, weight = g.edge_node[edge], g.edge_weight[edge]
                if g.corner_state[child] >= 0:
                    count = _flow_add(g, stamp, count, g.corner_state[child], weight)
                else:
                    start = g.flow_start[child]
                    for i in range(start, start + g.flow_size[child]):
                        count = _flow_add(g, stamp, count, g.flow_state[i], weight * g.flow_mass[i])
            flow_changed = _store_flow(g, node, stamp, count)
    summary_changed = greedy_changed or flow_changed or g.best[node] != best or g.best_node[node] != best_node
    g.greedy[node], g.best[node], g.best_node[node] = greedy, best, best_node
    if flow_changed:
        if g.corner_state[node] >= 0 or node == ROOT:
            g.solved = False  # an origin's row of Ψ̄ changed (the fringe scores are read afresh)
            if node != ROOT:
                g.sys_dirty[g.corner_state[node]] = True
        else:
            g.stale[g.parent[node]] = True
    return change, summary_changed


# ------------------------------------------------------------ work queue
@numba.njit(cache=True)
def _precedes(key: float, node: int, other_key: float, other_node: int) -> bool:
    """The heap's order: ``(key, node)`` before ``(other_key, other_node)`` as Python orders the tuples."""
    return key < other_key or (key == other_key and node < other_node)


@numba.njit(cache=True)
def _queue(g: Graph, node: int, effect: float) -> None:
    """Queues ``node`` with ``effect``, the largest change that reached it."""
    g.priority[node] = effect
    size = g.heap_size
    if size == len(g.heap_key):
        g.heap_key, g.heap_node = grown_array(g.heap_key, size + 1), grown_array(g.heap_node, size + 1)
    keys, nodes, key, hole = g.heap_key, g.heap_node, -effect, size
    while hole > 0:  # sift the hole up
        parent = (hole - 1) // 2
        if not _precedes(key, node, keys[parent], nodes[parent]):
            break
        keys[hole], nodes[hole] = keys[parent], nodes[parent]
        hole = parent
    keys[hole], nodes[hole] = key, node
    g.heap_size = size + 1


@numba.njit(cache=True)
def _pop(g: Graph) -> int:
    """Removes the first entry of the heap; returns its node."""
    keys, nodes = g.heap_key, g.heap_node
    first = nodes[0]
    size = g.heap_size - 1
    g.heap_size = size
    key, node = keys[size], nodes[size]
    hole = 0
    while True:  # sift the hole down
        child = 2 * hole + 1
        if child >= size:
            break
        if child + 1 < size and _precedes(keys[child + 1], nodes[child + 1], keys[child], nodes[child]):
            child += 1
        if not _precedes(keys[child], nodes[child], key, node):
            break
        keys[hole], nodes[hole] = keys[child], nodes[child]
        hole = child
    keys[hole], nodes[hole] = key, node
    return first


@numba.njit(cache=True)
def update_ancestors(g: Graph, node: int) -> bool:
    """Applies Eq. 4.4-4.5 from ``node`` up through the work queue, while changes exceed the threshold.

    A belief node has one parent; a corner node has many, and the graph has cycles through
    the corners, so a node can be queued again after its descendants changed. A parent is
    queued when the change times the weight of its edges to the node exceeds the threshold
    (its own change cannot be larger). Runs at most 64 backups per call.

    Args:
        g: the graph.
        node: the node just expanded, or -1 to go on with the queue of the previous call.

    Returns:
        Whether updates are left: call again (``node=-1``) or :func:`drop_updates`. The history
        gets ``(L(b0), U(b0))`` once the queue is empty.
    """
    if node >= 0:
        _queue(g, node, math.inf)
    backups, threshold = 0, g.threshold
    while g.heap_size > 0:
        current = _pop(g)
        if g.priority[current] == 0.0:
            continue  # a stale entry: already backed up at a higher priority
        g.priority[current] = 0.0
        change, summary_changed = _backup_node(g, current)
        backups += 1
        if g.corner_state[current] >= 0:
            entry = g.parent_head[current]
            while entry >= 0:
                parent, effect = g.cp_node[entry], g.cp_weight[entry] * change
                if effect > threshold and parent != current and effect > g.priority[parent]:
                    _queue(g, parent, effect)
                entry = g.cp_next[entry]
        else:
            parent = g.parent[current]
            if parent >= 0:
                effect = math.inf if summary_changed else g.parent_weight[current] * change
                if effect > threshold and effect > g.priority[parent]:
                    _queue(g, parent, effect)
        if backups == _CHUNK and g.heap_size > 0:
            return True
    record(g)
    return False


@numba.njit(cache=True)
def drop_updates(g: Graph) -> None:
    """Drops the queued updates (at the deadline: every value is still a valid bound, only less tight)."""
    for i in range(g.heap_size):
        g.priority[g.heap_node[i]] = 0.0
    g.heap_size = 0
    record(g)
