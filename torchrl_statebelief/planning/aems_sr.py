"""AEMS-SR: Anytime Error Minimization Search on a rooted cyclic graph with shared corner beliefs.

Thesis §4.5 (Algorithms 3-5). The search space is a graph with two kinds of nodes:

* **belief nodes** — beliefs before the request decision (phase 0). Expanding one computes,
  with the model's own :meth:`~torchrl_statebelief.planning.TabularPOMDP.expand_support`, every
  action's and observation's posterior (the "no request" branch, A × Ω children) and links
  the "request" branch to the corner beliefs of its support;
* **corner nodes** — one per state ``s``, the belief ``b(s) = 1`` after a request (phase 1),
  **shared**: every request branch and every posterior that is a corner belief points at the
  same node, so the graph has cycles and a corner's subtree is expanded once. (A phase-0
  corner belief is valued as its corner node: requesting there only costs ``c``.)

Values are POMDP-SR values (γ per time step; see :mod:`~torchrl_statebelief.planning.search`):
``Q(b, a) = R(b, a) + γ Σ_o P(o | b, a) V(τ(b, a, o))``, ``Q(b, ι) = -c + Σ_s b(s) V(s)``.
Fringe nodes take the offline bounds; interior values are Eq. 4.4-4.5, kept by updating the
ancestors of every expanded node through a work queue until the changes fall below
``update_threshold`` (the graph is cyclic, so a change can come back). Values are kept
monotone: an update never raises an upper bound or lowers a lower bound (both old and new
values are valid bounds).

**Which node to expand** (Eq. 4.12): the fringe node maximising ``Ψ(b0, b) (U(b) - L(b))``
under the upper-bound greedy policy π̂ (Eq. 4.10). Only corners have several parents, so
``Ψ(b0, b) = Ψ(b0, ξ(b)) P(h | ξ(b), π̂)`` with ``ξ(b)`` the origin of ``b`` — the root or the
corner its tree part hangs from (Eq. 4.14) — and the corners' ``Ψ`` solve the linear system
``Ψ_b0 = Ψ̄ Ψ_b0 + Ψ̄_b0`` (Eq. 4.15-4.17), where ``Ψ̄(n, s)`` sums the discounted probabilities
of the direct paths from ``n`` to corner ``s``. Instead of walking the whole greedy graph at
every expansion (Algorithm 5), every expanded node keeps two summaries of its greedy subtree,
updated with the values along the same ancestor path: the best ``P(h) ê`` over the fringe of
its tree part, and the vector of its direct-path weights into the corners. The origins'
vectors are the rows of ``Ψ̄``; the system is solved over the expanded corners reachable from
the root, and unexpanded corners are fringe nodes weighted by their ``Ψ``. :meth:`AEMSSR.fringe_psi`
computes ``Ψ`` for every fringe node from scratch (a graph walk, as Algorithm 5) for checking.

**Decision** (Algorithm 3): request iff ``L_G(b0, ι) > L_G(b0, ι̅)``; the action maximises the
lower action value, of the root without a request, of the revealed state's corner node after
one (ties broken by the upper bound).

**Online bound refinement** (§4.6.4, ``improve_bounds=True``): after every search the values of
the expanded corner nodes are written into the planner's bound tables
(:class:`~torchrl_statebelief.planning.search.BoundTables`), so later searches, of this episode
and the next ones, start from tighter bounds.
"""

from __future__ import annotations

import heapq
import math
import time
from itertools import chain

import numpy as np

from torchrl_statebelief.planning.bounds import AlphaVectors
from torchrl_statebelief.planning.pomdp import TabularPOMDP
from torchrl_statebelief.planning.search import (
    Planner,
    BoundTables,
    SearchResult,
    StateActions,
    SuccessorCache,
    belief_support,
    check_cost,
    check_planner_options,
    revealable_states,
    tie_break_argmax,
)

__all__ = ["AEMSSR"]

_NO_FRINGE = -1


class _Graph:
    """The search graph of one AEMS-SR search.

    Per-node scalars live in Python lists (the ancestor updates touch a few of them at a time,
    where NumPy's per-call overhead would dominate); corner values are mirrored in per-state
    arrays for the vectorised request branches and fringe scores.
    """

    def __init__(self, num_states: int, num_actions: int) -> None:
        self.num_actions = num_actions
        self.upper: list[float] = []
        self.lower: list[float] = []
        self.best: list[float] = []  # best P(h) ê over the fringe of the node's tree part (ê itself at a fringe)
        self.best_node: list[int] = []
        self.corner_state: list[int] = []  # the corner's state, -1 for belief nodes
        self.parent: list[int] = []  # belief nodes: their one parent (-1 at the root)
        self.expanded: list[bool] = []
        self.support: list[np.ndarray | None] = []  # a belief node's belief: probs over support, zeros included
        self.probs: list[np.ndarray | None] = []
        self.corner_of_state = np.full(num_states, -1, dtype=np.int64)
        self.state_upper = np.zeros(num_states)  # the corner nodes' values, by state
        self.state_lower = np.zeros(num_states)
        self.state_expanded = np.zeros(num_states, dtype=bool)
        self.corner_parents: dict[int, dict[int, float]] = {}  # corner -> {parent: summed edge weight}
        self.edge_weight: list[float] = []  # belief nodes: the weight of the edge from their parent
        # expanded nodes only
        self.children: dict[int, list[tuple[list[int], list[float]]]] = {}  # per action: child ids, γ P(o | b, a)
        # what a backup reads, per action: (child ids, weights, R(b, a)) without self-loops; the belief children
        # (not corners) with their weights; a corner's self-loop weights (only where it has any)
        self.terms: dict[int, list[tuple[list[int], list[float], float]]] = {}
        self.belief_children: dict[int, list[tuple[list[int], list[float]]]] = {}
        self.loops: dict[int, list[float]] = {}
        # request branches: (states, b(s)), the same as Python lists of corner nodes and weights, and as a flow
        self.requests: dict[int, tuple[np.ndarray, np.ndarray, list[int], list[float], dict[int, float]]] = {}
        self.q_upper: dict[int, list[float]] = {}
        self.q_lower: dict[int, list[float]] = {}
        self.greedy: dict[int, int] = {}
        self.flow: dict[int, dict[int, float]] = {}  # direct-path weights into the corners, by state
        self.stale_flow: set[int] = set()  # nodes whose children's flows changed since their last backup

    @property
    def size(self) -> int:
        return len(self.upper)

    def add_beliefs(self, supports: list[np.ndarray], probs: list[np.ndarray], upper: list[float],
                    lower: list[float], parent: int, weights: list[float]) -> list[int]:
        first = len(self.upper)
        count = len(supports)
        self.edge_weight.extend(weights)
        self.upper.extend(upper)
        self.lower.extend(lower)
        self.best.extend([u - l for u, l in zip(upper, lower)])
        self.best_node.extend(range(first, first + count))
        self.corner_state.extend([-1] * count)
        self.parent.extend([parent] * count)
        self.expanded.extend([False] * count)
        self.support.extend(supports)
        self.probs.extend(probs)
        return list(range(first, first + count))

    def corners(self, states: np.ndarray, parent: int, weights: list[float], tables: BoundTables) -> list[int]:
        """The corner nodes of ``states`` (edges of ``weights`` from ``parent``), created where missing.

        New corners take the tables' corner bounds.
        """
        nodes = self.corner_of_state[states]
        if nodes.min() < 0:
            missing = np.unique(states[nodes < 0])
            first, count = len(self.upper), len(missing)
            upper, lower = tables.corner_upper[missing], tables.corner_lower[missing]
            self.state_upper[missing], self.state_lower[missing] = upper, lower
            self.upper.extend(upper.tolist())
            self.lower.extend(lower.tolist())
            self.best.extend((upper - lower).tolist())
            self.best_node.extend(range(first, first + count))
            self.corner_state.extend(missing.tolist())
            self.parent.extend([-1] * count)
            self.expanded.extend([False] * count)
            self.support.extend([None] * count)
            self.probs.extend([None] * count)
            self.edge_weight.extend([0.0] * count)
            self.corner_of_state[missing] = np.arange(first, first + count)
            for node in range(first, first + count):
                self.corner_parents[node] = {}
            nodes = self.corner_of_state[states]
        nodes = nodes.tolist()
        for node, weight in zip(nodes, weights):
            parents = self.corner_parents[node]
            parents[parent] = parents.get(parent, 0.0) + weight
        return nodes


class AEMSSR(Planner):
    """The AEMS-SR online planner of a POMDP-SR ⟨pomdp, cost⟩ (thesis Algorithms 3-5).

    Args:
        pomdp: the base POMDP (not its equivalent POMDP).
        cost: the request cost ``c > 0``.

    Keyword Args:
        lower: offline lower bound (e.g. ``blind(pomdp)``).
        upper: offline upper bound valid before the request decision (``fib_sr(pomdp, cost)`` or
            ``qmdp_sr(pomdp)``).
        time_budget: seconds per search. Defaults to 0.1.
        epsilon: stop once the root gap ``U_G(b0) - L_G(b0)`` is at most this. Defaults to 1e-3.
        max_expansions: stop after this many expansions (``None``: no limit).
        improve_bounds: refine the bounds at expanded corner beliefs after every search (§4.6.4).
        update_threshold: ancestor updates stop propagating changes smaller than this.

    Raises:
        ValueError: a non-positive cost, bounds of the wrong kind or size, or bad options.

    Examples:
        >>> import numpy as np
        >>> from torchrl_statebelief.planning import TabularPOMDP, blind, fib_sr
        >>> # two states that swap at random; one observation; each state pays a different action
        >>> pomdp = TabularPOMDP(np.full((2, 2, 2), 0.5), np.ones((2, 2, 1)),
        ...                      np.array([[1.0, -1.0], [-1.0, 1.0]]), 0.5, [0.5, 0.5])
        >>> planner = AEMSSR(pomdp, 0.1, lower=blind(pomdp), upper=fib_sr(pomdp, 0.1), time_budget=1.0)
        >>> result = planner.search(pomdp.initial_belief)
        >>> result.request_state, [result.action_for_state(s) for s in range(2)]
        (True, [0, 1])
        >>> round(result.lower, 3), result.upper - result.lower <= 1e-3   # (1 - c) / (1 - γ)
        (1.8, True)
    """

    def __init__(
        self,
        pomdp: TabularPOMDP,
        cost: float,
        *,
        lower: AlphaVectors,
        upper: AlphaVectors,
        time_budget: float = 0.1,
        epsilon: float = 1e-3,
        max_expansions: int | None = None,
        improve_bounds: bool = True,
        update_threshold: float = 1e-6,
    ) -> None:
        check_planner_options(time_budget, epsilon, max_expansions)
        if not update_threshold > 0:
            raise ValueError(f"update_threshold must be positive, got {update_threshold!r}.")
        self.pomdp = pomdp
        self.cost = check_cost(cost)
        self.tables = BoundTables(pomdp, self.cost, lower=lower, upper=upper)
        self._offline = BoundTables(pomdp, self.cost, lower=lower, upper=upper)
        self.time_budget = float(time_budget)
        self.epsilon = float(epsilon)
        self.max_expansions = None if max_expansions is None else int(max_expansions)
        self.improve_bounds = bool(improve_bounds)
        self.update_threshold = float(update_threshold)
        self.discount = pomdp.discount
        self.num_actions = pomdp.num_actions
        self._terminal = pomdp.terminal.numpy()
        self._successors = SuccessorCache(pomdp)
        self.graph = _Graph(pomdp.num_states, pomdp.num_actions)
        self.root = 0
        self._corner_solution: tuple[list[int], np.ndarray, np.ndarray, np.ndarray] | None = None
        self.history: list[tuple[float, float]] = []  # (L_G(b0), U_G(b0)) after every expansion of the last search

    # ---------------------------------------------------------------- search
    def _search(self, belief: np.ndarray, start: float) -> SearchResult:
        support = np.flatnonzero(belief)
        probs = belief[support]
        graph = self.graph = _Graph(self.pomdp.num_states, self.num_actions)
        upper, lower = self.tables.belief_bounds(support, probs)
        offline_upper, offline_lower = self._offline.belief_bounds(support, probs)
        self.root = graph.add_beliefs([support], [probs], [float(upper)], [float(lower)], -1, [1.0])[0]
        self._corner_solution = None
        root, epsilon, budget, limit = self.root, self.epsilon, self.time_budget, self.max_expansions
        self.history = history = [(graph.lower[root], graph.upper[root])]
        expansions = 0
        deadline = start + budget
        while time.perf_counter() < deadline:
            if graph.upper[root] - graph.lower[root] <= epsilon or (limit is not None and expansions >= limit):
                break
            node = self._node_to_expand()
            if node == _NO_FRINGE:
                break
            self._expand(node)
            self._update_ancestors(node, deadline)
            expansions += 1
            history.append((graph.lower[root], graph.upper[root]))
        result = self._decide(expansions, start, float(offline_lower), float(offline_upper))
        if self.improve_bounds:
            self._refine_bounds()
        return result

    def _decide(self, expansions: int, start: float, offline_lower: float, offline_upper: float) -> SearchResult:
        graph, root, tables, actions = self.graph, self.root, self.tables, self.num_actions
        if graph.expanded[root]:
            q_lower, q_upper = np.array(graph.q_lower[root]), np.array(graph.q_upper[root])
            request = bool(q_lower[actions] > q_lower[:actions].max())
            action = tie_break_argmax(q_lower[:actions], q_upper[:actions])
        else:  # no time for a single expansion: the offline bounds decide
            request, action = tables.offline_decision(graph.support[root], graph.probs[root])
        known = {graph.corner_state[n]: tie_break_argmax(np.array(graph.q_lower[n]), np.array(graph.q_upper[n]))
                 for n in graph.corner_of_state[graph.state_expanded].tolist()}
        return SearchResult(
            request_state=request,
            action=action,
            action_for_state=StateActions(known, tables),
            lower=graph.lower[root],
            upper=graph.upper[root],
            expansions=expansions,
            elapsed=time.perf_counter() - start,
            initial_lower=offline_lower,
            initial_upper=offline_upper,
        )

    def _refine_bounds(self) -> None:
        graph = self.graph
        corners = graph.corner_of_state[graph.state_expanded].tolist()
        if corners:
            q_upper = np.array([graph.q_upper[n] for n in corners])
            states = np.flatnonzero(graph.state_expanded)
            self.tables.refine(states, q_upper, graph.state_lower[states])

    # ------------------------------------------------------------- expansion
    def _expand(self, node: int) -> None:
        """Adds the successors of ``node``: A × Ω posteriors, and the request branch of a belief node."""
        graph, tables = self.graph, self.tables
        state = graph.corner_state[node]
        if state >= 0:
            successors = self._successors(np.array([state]), np.ones(1))
        else:
            support, probs = belief_support(graph.support[node], graph.probs[node])
            successors = self._successors(support, probs)
        weights, corner_states = successors.weights, successors.corner_states
        is_corner = corner_states >= 0
        ids = [0] * len(weights)
        if not is_corner.all():
            rows = np.flatnonzero(~is_corner)
            posteriors = successors.posteriors[rows]
            upper, lower = tables.belief_bounds(successors.reachable, posteriors)
            rows = rows.tolist()
            added = graph.add_beliefs([successors.reachable] * len(rows), list(posteriors),
                                      upper.tolist(), lower.tolist(), node, [weights[r] for r in rows])
            for row, child in zip(rows, added):
                ids[row] = child
        if is_corner.any():
            rows = np.flatnonzero(is_corner).tolist()
            for row, child in zip(rows, graph.corners(corner_states[rows], node, [weights[r] for r in rows], tables)):
                ids[row] = child
        splits, reward, flags = successors.splits, successors.reward, is_corner.tolist()
        children = graph.children[node] = [(ids[splits[a]:splits[a + 1]], weights[splits[a]:splits[a + 1]])
                                           for a in range(self.num_actions)]
        belief_rows = [[r for r in range(splits[a], splits[a + 1]) if not flags[r]] for a in range(self.num_actions)]
        graph.belief_children[node] = [([ids[r] for r in rows], [weights[r] for r in rows]) for rows in belief_rows]
        if node in ids:  # a corner's posterior can be the corner itself
            graph.loops[node] = [sum(w for c, w in zip(*action) if c == node) for action in children]
            graph.terms[node] = [([c for c in a_ids if c != node], [w for c, w in zip(a_ids, a_weights) if c != node], r)
                                 for (a_ids, a_weights), r in zip(children, reward)]
        else:
            graph.terms[node] = [(a_ids, a_weights, r) for (a_ids, a_weights), r in zip(children, reward)]
        if state < 0:
            support, probs = revealable_states(support, probs, self._terminal)
            weights = probs.tolist()
            corners = graph.corners(support, node, weights, tables)
            graph.requests[node] = (support, probs, corners, weights, dict(zip(support.tolist(), weights)))
        else:
            graph.state_expanded[state] = True
        graph.expanded[node] = True

    # ---------------------------------------------------------------- values
    def _backup(self, node: int) -> tuple[float, bool]:
        """Eq. 4.2-4.5 at ``node`` from its children, and the summaries of its greedy subtree.

        Returns:
            ``(change, summary_changed)``: how far the bounds moved; whether the greedy action,
            the best fringe score or the corner flow changed.
        """
        graph, cost = self.graph, self.cost
        upper_of, lower_of, corner_state = graph.upper, graph.lower, graph.corner_state
        q_upper, q_lower = [], []
        for ids, weights, reward in graph.terms[node]:
            if len(ids) == 1:  # the common case (deterministic observations): no loop
                weight, child = weights[0], ids[0]
                q_upper.append(reward + weight * upper_of[child])
                q_lower.append(reward + weight * lower_of[child])
                continue
            upper = lower = reward
            for child, weight in zip(ids, weights):
                upper += weight * upper_of[child]
                lower += weight * lower_of[child]
            q_upper.append(upper)
            q_lower.append(lower)
        request = graph.requests.get(node)
        if request is not None:
            states, probs, corners, weights, request_flow = request
            if len(corners) > 32:  # wide beliefs: vectorised over the per-state mirrors
                q_upper.append(float(probs @ graph.state_upper[states]) - cost)
                q_lower.append(float(probs @ graph.state_lower[states]) - cost)
            else:
                upper = lower = -cost
                for corner, weight in zip(corners, weights):
                    upper += weight * upper_of[corner]
                    lower += weight * lower_of[corner]
                q_upper.append(upper)
                q_lower.append(lower)
        loops = graph.loops.get(node)
        old_upper, old_lower = upper_of[node], lower_of[node]
        if loops is not None:
            # Self-loops solved exactly: the fixed point of V = max_a (q_a + w_a V) is max_a q_a / (1 - w_a),
            # what the work queue would converge to after infinitely many passes around the loop.
            upper = min(old_upper, max(q / (1.0 - w) for q, w in zip(q_upper, loops)))
            lower = max(old_lower, max(q / (1.0 - w) for q, w in zip(q_lower, loops)))
            q_upper = [q + w * upper for q, w in zip(q_upper, loops)]
            q_lower = [q + w * lower for q, w in zip(q_lower, loops)]
        best_upper = max(q_upper)
        upper = min(old_upper, best_upper)
        lower = max(old_lower, max(q_lower))
        if upper < lower:  # rounding never crosses the bounds
            upper = lower
        change = max(old_upper - upper, lower - old_lower)
        upper_of[node], lower_of[node] = upper, lower
        graph.q_upper[node], graph.q_lower[node] = q_upper, q_lower
        state = corner_state[node]
        if state >= 0:
            graph.state_upper[state], graph.state_lower[state] = upper, lower

        greedy = q_upper.index(best_upper)
        greedy_changed = graph.greedy.get(node) != greedy
        # the corner flow depends on the greedy action and the children's flows, not on values:
        # recompute it only when one of those changed
        flow_stale = greedy_changed
        stale_flow = graph.stale_flow
        if node in stale_flow:
            stale_flow.remove(node)
            flow_stale = True
        best, best_node = 0.0, _NO_FRINGE
        best_of, flow_of = graph.best, graph.flow
        old_flow = flow_of.get(node)
        if greedy == self.num_actions:  # the greedy policy requests: only direct paths into corners
            flow = request_flow
        else:
            for child, weight in zip(*graph.belief_children[node][greedy]):
                score = weight * best_of[child]
                if score > best:
                    best, best_node = score, child
            if best_node != _NO_FRINGE:
                best_node = graph.best_node[best_node]  # the child's best fringe node
            flow = old_flow
            if flow_stale:
                flow = {}
                for child, weight in zip(*graph.children[node][greedy]):
                    child_state = corner_state[child]
                    if child_state >= 0:
                        flow[child_state] = flow.get(child_state, 0.0) + weight
                        continue
                    child_flow = flow_of.get(child)
                    if child_flow:
                        for target, mass in child_flow.items():
                            flow[target] = flow.get(target, 0.0) + weight * mass
        flow_changed = flow is not old_flow and old_flow != flow
        best_node_of = graph.best_node
        summary_changed = greedy_changed or flow_changed or best_of[node] != best or best_node_of[node] != best_node
        graph.greedy[node] = greedy
        best_of[node], best_node_of[node] = best, best_node
        flow_of[node] = flow
        if flow_changed:
            if state >= 0 or node == self.root:
                self._corner_solution = None  # an origin's row of Ψ̄ changed (the fringe scores are read afresh)
            else:
                stale_flow.add(graph.parent[node])
        return change, summary_changed

    def _update_ancestors(self, node: int, deadline: float) -> None:
        """Re-applies Eq. 4.4-4.5 from ``node`` upwards, through a work queue, until changes fall below the threshold.

        A belief node has one parent; a corner node has many, and the graph has cycles through
        the corners, so a node can be queued again after its descendants changed. A parent is
        queued when the change times the weight of its edges to the node exceeds the threshold
        (its own change cannot be larger). At the deadline the remaining updates are dropped:
        every value is still a valid bound, only less tight.
        """
        graph, threshold = self.graph, self.update_threshold
        corner_state, corner_parents, parent_of, edge_weight = (graph.corner_state, graph.corner_parents,
                                                                graph.parent, graph.edge_weight)
        priority = {node: math.inf}  # queued nodes -> the largest change that reached them
        heap = [(-math.inf, node)]
        backups = 0
        heappop, heappush = heapq.heappop, heapq.heappush
        while heap:
            _, current = heappop(heap)
            if current not in priority:
                continue  # a stale entry: already backed up at a higher priority
            del priority[current]
            change, summary_changed = self._backup(current)
            backups += 1
            if corner_state[current] >= 0:
                for parent, weight in corner_parents[current].items():
                    effect = weight * change
                    if effect > threshold and parent != current and effect > priority.get(parent, 0.0):
                        priority[parent] = effect
                        heappush(heap, (-effect, parent))
            else:
                parent = parent_of[current]
                if parent >= 0:
                    effect = math.inf if summary_changed else edge_weight[current] * change
                    if effect > threshold and effect > priority.get(parent, 0.0):
                        priority[parent] = effect
                        heappush(heap, (-effect, parent))
            if backups % 16 == 0 and time.perf_counter() > deadline:
                return

    # ------------------------------------------------------------- selection
    def _corner_psi(self) -> tuple[list[int], np.ndarray, np.ndarray, np.ndarray]:
        """Eq. 4.17 over the expanded corners reachable under π̂.

        Returns:
            ``(expanded corner nodes, their Ψ, unexpanded corner states, their Ψ)``.
        """
        if self._corner_solution is not None:
            return self._corner_solution
        graph = self.graph
        root_flow = graph.flow[self.root]
        order: list[int] = []
        order_states: list[int] = []
        expanded = set(np.flatnonzero(graph.state_expanded).tolist())
        frontier = [state for state in root_flow if state in expanded]  # a depth-first walk, in the flows' order
        seen = set(frontier)
        while frontier:
            state = frontier.pop()
            order_states.append(state)
            order.append(int(graph.corner_of_state[state]))
            for target in graph.flow[order[-1]]:
                if target in expanded and target not in seen:
                    seen.add(target)
                    frontier.append(target)
        # every (origin, target) pair of direct-path weights, the root's first, then the corners' in order
        flows = [root_flow] + [graph.flow[corner] for corner in order]
        counts = [len(flow) for flow in flows]
        total = sum(counts)
        targets = np.fromiter(chain.from_iterable(flows), np.int64, total)
        masses = np.fromiter(chain.from_iterable(flow.values() for flow in flows), np.float64, total)
        origins = np.repeat(np.arange(-1, len(order)), counts)  # -1: the root
        position = np.full(len(graph.state_expanded), -1)
        position[order_states] = np.arange(len(order))
        rows = position[targets]  # the target's row in the system, -1 for an unexpanded corner
        psi = np.zeros(len(order))
        if order:
            is_inner = rows >= 0
            from_corner = is_inner & (origins >= 0)
            transfer = np.zeros((len(order), len(order)))  # transfer[j, i] = Ψ̄(corner i, corner j)
            transfer[rows[from_corner], origins[from_corner]] = masses[from_corner]  # one entry per pair
            source = np.zeros(len(order))
            from_root = is_inner & (origins < 0)
            source[rows[from_root]] = masses[from_root]
            psi = np.linalg.solve(np.eye(len(order)) - transfer, source)
            masses = np.where(origins >= 0, psi[origins] * masses, masses)
        leaf = rows < 0
        targets, masses = targets[leaf], masses[leaf]
        # the leaves in order of first appearance, their Ψ summed in the order of the pairs (as a dict would)
        states, first = np.unique(targets, return_index=True)
        states = states[np.argsort(first)]
        summed = np.zeros(len(graph.state_expanded))
        np.add.at(summed, targets, masses)
        self._corner_solution = (order, psi, states, summed[states])
        return self._corner_solution

    def _node_to_expand(self) -> int:
        """Algorithm 4: the fringe node of largest ``Ψ(b0, b)(U(b) - L(b))``, or -1 if every gap is closed."""
        graph, root = self.graph, self.root
        if not graph.expanded[root]:
            return root
        order, psi, leaf_states, leaf_psi = self._corner_psi()
        best, best_node = graph.best[root], graph.best_node[root]
        if order:
            scores = psi * np.array([graph.best[n] for n in order])
            top = int(np.argmax(scores))
            if scores[top] > best:
                best, best_node = float(scores[top]), graph.best_node[order[top]]
        if len(leaf_states):
            scores = leaf_psi * (graph.state_upper[leaf_states] - graph.state_lower[leaf_states])
            top = int(np.argmax(scores))
            if scores[top] > best:
                best, best_node = float(scores[top]), int(graph.corner_of_state[leaf_states[top]])
        return best_node if best > 0.0 else _NO_FRINGE

    # ------------------------------------------------------------ inspection
    def greedy_edges(self, node: int) -> list[tuple[int, float]]:
        """The edges of ``node`` under π̂ as ``(child, weight)``: ``γ P(o | b, a)``, or ``b(s)`` for a request."""
        graph = self.graph
        if not graph.expanded[node]:
            return []
        greedy = graph.greedy[node]
        if greedy == self.num_actions:
            _, _, corners, weights, _ = graph.requests[node]
            return list(zip(corners, weights))
        ids, weights = graph.children[node][greedy]
        return list(zip(ids, weights))

    def fringe_psi(self) -> dict[int, float]:
        """``Ψ(b0, b)`` for every fringe node reachable under π̂, from scratch (Eq. 4.14-4.17).

        Walks the tree part of every origin (the root and the expanded corners) as Algorithm 5
        does, builds ``Ψ̄`` and ``Ψ̄_b0`` and solves ``(I - Ψ̄) Ψ_b0 = Ψ̄_b0``.
        """
        graph = self.graph

        def walk(origin: int) -> tuple[dict[int, float], dict[int, float]]:
            fringe: dict[int, float] = {}
            corners: dict[int, float] = {}
            stack = [(child, weight) for child, weight in self.greedy_edges(origin)]
            while stack:
                node, weight = stack.pop()
                if graph.corner_state[node] >= 0:
                    corners[node] = corners.get(node, 0.0) + weight
                elif not graph.expanded[node]:
                    fringe[node] = fringe.get(node, 0.0) + weight
                else:
                    stack.extend((child, weight * w) for child, w in self.greedy_edges(node))
            return fringe, corners

        if not graph.expanded[self.root]:
            return {self.root: 1.0}
        local = {self.root: walk(self.root)}
        pending = list(local[self.root][1])
        while pending:
            corner = pending.pop()
            if corner in local or not graph.expanded[corner]:
                continue
            local[corner] = walk(corner)
            pending.extend(local[corner][1])
        corner_nodes = sorted({c for _, corners in local.values() for c in corners} | (set(local) - {self.root}))
        index = {node: i for i, node in enumerate(corner_nodes)}
        transfer = np.zeros((len(corner_nodes), len(corner_nodes)))
        source = np.zeros(len(corner_nodes))
        for origin, (_, corners) in local.items():
            for corner, weight in corners.items():
                if origin == self.root:
                    source[index[corner]] += weight
                else:
                    transfer[index[corner], index[origin]] += weight
        psi_corner = np.linalg.solve(np.eye(len(corner_nodes)) - transfer, source) if corner_nodes else np.zeros(0)
        psi: dict[int, float] = {}
        for origin, (fringe, _) in local.items():
            scale = 1.0 if origin == self.root else psi_corner[index[origin]]
            for node, weight in fringe.items():
                psi[node] = psi.get(node, 0.0) + scale * weight
        for corner in corner_nodes:
            if not graph.expanded[corner]:
                psi[corner] = float(psi_corner[index[corner]])
        return psi

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(cost={self.cost}, upper={self.tables.upper_name!r}, lower={self.tables.lower_name!r}, "
            f"time_budget={self.time_budget}, epsilon={self.epsilon}, improve_bounds={self.improve_bounds})"
        )

