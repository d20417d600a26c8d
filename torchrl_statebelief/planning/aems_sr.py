"""AEMS-SR: Anytime Error Minimization Search on a rooted cyclic graph with shared corner beliefs.

Thesis §4.5 (Algorithms 3-5). The search space is a graph with two kinds of nodes:

* **belief nodes** — beliefs before the request decision (phase 0). Expanding one computes,
  as the model's :meth:`~torchrl_statebelief.pomdp.TabularPOMDP.expand_support` does, every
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
the root (factorised afresh while it has fewer than :attr:`AEMSSR.incremental_psi_from`
corners; from then on an inverse kept over every expanded corner is updated by one row and
column per newly expanded corner and by Sherman-Morrison where an old corner's flow changed,
O(n²) per solve instead of O(n³)), and unexpanded corners are fringe nodes weighted by their
``Ψ``. :meth:`AEMSSR.fringe_psi` computes ``Ψ`` for every fringe node from scratch (a graph
walk, as Algorithm 5) for checking.

**Decision** (Algorithm 3): request iff ``L_G(b0, ι) > L_G(b0, ι̅)``; the action maximises the
lower action value, of the root without a request, of the revealed state's corner node after
one (ties broken by the upper bound).

**Online bound refinement** (§4.6.4, ``improve_bounds=True``): after every search the values of
the expanded corner nodes are written into the planner's bound tables
(:class:`~torchrl_statebelief.planning.search.BoundTables`), so later searches, of this episode
and the next ones, start from tighter bounds.

**Implementation.** The graph, its beliefs included, lives in arrays handled by compiled kernels
(numba, one module per concept: :mod:`~torchrl_statebelief.planning._graph`,
:mod:`~torchrl_statebelief.planning._expansion`, :mod:`~torchrl_statebelief.planning._backup`,
:mod:`~torchrl_statebelief.planning._corner_system`): the selection, the expansions
(with the compiled model of :class:`~torchrl_statebelief.planning.search.SuccessorCache` and the
bound tables' alpha vectors), the backups and the work queue; one kernel call makes one step of
the search, and the kept inverse of Eq. 4.17 is compiled too. Python keeps the clock and the
factorisation of small corner systems (NumPy). The kernels are compiled, or
loaded from numba's on-disk cache, when the first planner is built, so no search pays for it.
"""

from __future__ import annotations

import importlib
import time
from types import ModuleType
from typing import TYPE_CHECKING, NamedTuple

import numpy as np

from torchrl_statebelief.planning.bounds import AlphaVectors
from torchrl_statebelief.planning.search import (
    BoundTables,
    Planner,
    SearchResult,
    StateActions,
    SuccessorCache,
    check_cost,
    check_planner_options,
    tie_break_argmax,
)
from torchrl_statebelief.pomdp.model import TabularPOMDP
from torchrl_statebelief.pomdp.numba_cache import discard_stale_caches

if TYPE_CHECKING:
    from torchrl_statebelief.planning._graph import Graph

__all__ = ["AEMSSR"]


class _Kernels(NamedTuple):
    """The compiled kernels of the search, one module per concept."""

    graph: ModuleType
    """:mod:`~torchrl_statebelief.planning._graph`: the graph's storage and read-out."""
    expansion: ModuleType
    """:mod:`~torchrl_statebelief.planning._expansion`: selection, expansion, one search step."""
    backup: ModuleType
    """:mod:`~torchrl_statebelief.planning._backup`: backups and the ancestor work queue."""
    corners: ModuleType
    """:mod:`~torchrl_statebelief.planning._corner_system`: the corner system Ψ of Eq. 4.17."""


_KERNELS: _Kernels | None = None
_KERNEL_MODULES = ("_graph", "_expansion", "_backup", "_corner_system")


def _kernels() -> _Kernels:
    """The compiled kernels, imported (numba with them) and warmed on first use, not at package import."""
    global _KERNELS
    if _KERNELS is None:
        names = [f"torchrl_statebelief.planning.{name}" for name in _KERNEL_MODULES]
        discard_stale_caches(names, depends_on=["torchrl_statebelief.pomdp.kernels"])
        _KERNELS = _Kernels(*(importlib.import_module(name) for name in names))
        _KERNELS.expansion.warm_up()
    return _KERNELS


class _Graph(NamedTuple):
    """Views of the arrays of a search graph (:mod:`~torchrl_statebelief.planning._graph`), by node.

    The per-expanded-node rows (``action_start``, ``q_upper``, ``q_lower``) are indexed by
    ``slot[node]``; action ``a``'s edges are ``action_start[slot, a]:action_start[slot, a + 1]``
    into ``edge_node``/``edge_weight``, the request branch is action ``A``.
    """

    upper: np.ndarray
    lower: np.ndarray
    best: np.ndarray  # best P(h) ê over the fringe of the node's tree part (ê itself at a fringe)
    best_node: np.ndarray
    corner_state: np.ndarray  # the corner's state, -1 for belief nodes
    parent: np.ndarray  # belief nodes: their one parent (-1 at the root)
    expanded: np.ndarray
    greedy: np.ndarray  # the action of π̂ (A: request), -1 before the first backup
    slot: np.ndarray
    corner_of_state: np.ndarray
    state_expanded: np.ndarray
    action_start: np.ndarray
    edge_node: np.ndarray
    edge_weight: np.ndarray
    q_upper: np.ndarray  # [A + 1] per slot, the request last (corners: A entries)
    q_lower: np.ndarray

    @property
    def size(self) -> int:
        """The number of nodes."""
        return len(self.upper)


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
        >>> from torchrl_statebelief.planning import blind, fib_sr
        >>> from torchrl_statebelief.pomdp import TabularPOMDP
        >>> # two states that swap at random; one observation; each state pays a different action
        >>> pomdp = TabularPOMDP(np.full((2, 2, 2), 0.5), np.ones((2, 2, 1)),
        ...                      np.array([[1.0, -1.0], [-1.0, 1.0]]), 0.5, [0.5, 0.5])
        >>> planner = AEMSSR(pomdp, 0.1, lower=blind(pomdp), upper=fib_sr(pomdp, 0.1),
        ...                  max_expansions=100, time_budget=60.0)   # the gap closes first (5 expansions)
        >>> result = planner.search(pomdp.initial_belief)
        >>> result.request_state, [result.action_for_state(s) for s in range(2)]
        (True, [0, 1])
        >>> round(result.lower, 3), result.upper - result.lower <= 1e-3   # (1 - c) / (1 - γ)
        (1.8, True)
    """

    incremental_psi_from = 48
    """Corner systems of this many reachable expanded corners and more are kept as an inverse (O(n²) per
    solve, see ``_corner_system.solve_corner_psi``); smaller ones are factorised afresh (NumPy)."""
    psi_residual_tolerance = 1e-11
    """The kept inverse is recomputed when a solution's residual exceeds this times its largest entry."""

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
        self._successors = SuccessorCache(pomdp)
        _kernels()  # compiled (or loaded from numba's cache) here, before any search's clock starts
        self._state: Graph | None = None  # the kernels' graph of the last search
        self._root: tuple[np.ndarray, np.ndarray] | None = None  # the last search's belief: (support, probs)
        self._capacity = np.zeros(
            7, np.int64
        )  # the arrays' sizes the searches so far needed, reserved for the next
        self._history = np.zeros((0, 2))
        self.graph: _Graph | None = None  # views of the last search's graph
        self.root = 0

    # ---------------------------------------------------------------- search
    def _search(self, belief: np.ndarray, start: float) -> SearchResult:
        kernels, tables = _kernels(), self.tables
        support = np.flatnonzero(belief)
        probs = belief[support]
        offline_upper, offline_lower = self._offline.belief_bounds(support, probs)
        self._root = support, probs
        self._state = state = kernels.graph.new_graph(
            self._successors.model,
            tables.upper_stack,
            tables.lower_stack,
            self.cost,
            self.update_threshold,
            tables.corner_upper,
            tables.corner_lower,
            support,
            probs,
            self._capacity,
        )
        limit, epsilon = self.max_expansions, self.epsilon
        expansions = 0
        deadline = start + self.time_budget
        while time.perf_counter() < deadline and (limit is None or expansions < limit):
            step = kernels.expansion.expand_next(state, epsilon)
            if step == kernels.expansion.NEED_SOLVE:
                self._solve_corner_psi()
                step = kernels.expansion.expand_next(state, epsilon)
            if step == kernels.expansion.NO_FRINGE:
                break
            if step:
                self._finish_updates(deadline)
            expansions += 1
        self._history = kernels.graph.history(state)
        self._capacity = np.maximum(self._capacity, kernels.graph.capacity(state))
        self.graph = _Graph(*kernels.graph.arrays(state))
        if (
            self.improve_bounds
        ):  # before the decision: its time counts, and unexpanded corners' actions use it
            self._refine_bounds()
        return self._decide(expansions, start, float(offline_lower), float(offline_upper))

    def _decide(
        self, expansions: int, start: float, offline_lower: float, offline_upper: float
    ) -> SearchResult:
        graph, root, tables, actions = self.graph, self.root, self.tables, self.num_actions
        if graph.expanded[root]:
            slot = graph.slot[root]
            q_lower, q_upper = graph.q_lower[slot], graph.q_upper[slot]
            request = bool(q_lower[actions] > q_lower[:actions].max())
            action = tie_break_argmax(q_lower[:actions], q_upper[:actions])
        else:  # no time for a single expansion: the offline bounds decide
            request, action = tables.offline_decision(*self._root)
        states = np.flatnonzero(graph.state_expanded)
        slots = graph.slot[graph.corner_of_state[states]]
        known = dict(
            zip(
                states.tolist(),
                tie_break_argmax(graph.q_lower[slots, :actions], graph.q_upper[slots, :actions]).tolist(),
                strict=True,
            )
        )
        return SearchResult(
            request_state=request,
            action=action,
            action_for_state=StateActions(known, tables),
            lower=float(graph.lower[root]),
            upper=float(graph.upper[root]),
            expansions=expansions,
            elapsed=time.perf_counter() - start,
            initial_lower=offline_lower,
            initial_upper=offline_upper,
        )

    def _refine_bounds(self) -> None:
        graph = self.graph
        states = np.flatnonzero(graph.state_expanded)
        if len(states):
            corners = graph.corner_of_state[states]
            self.tables.refine(
                states, graph.q_upper[graph.slot[corners], : self.num_actions], graph.lower[corners]
            )

    # ---------------------------------------------------------------- update
    def _finish_updates(self, deadline: float) -> None:
        """Goes on with the ancestor updates of the last expansion (Eq. 4.4-4.5) until they end or time is up.

        The kernels check back every 64 backups; at the deadline the remaining updates are
        dropped: every value is still a valid bound, only less tight.
        """
        kernels, state = _kernels(), self._state
        pending = True
        while pending:
            if time.perf_counter() > deadline:
                kernels.backup.drop_updates(state)
                return
            pending = kernels.backup.update_ancestors(state, -1)

    # ------------------------------------------------------------- selection
    def _solve_corner_psi(self) -> None:
        """Solves Eq. 4.17 over the expanded corners reachable under π̂, where their flows changed."""
        kernels = _kernels()
        state = self._state
        if kernels.corners.prepare_corner_psi(state) and not kernels.corners.solve_corner_psi(
            state, self.incremental_psi_from, self.psi_residual_tolerance
        ):
            kernels.corners.set_corner_psi(state, np.linalg.solve(*kernels.corners.corner_system(state)))

    def _corner_psi(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Eq. 4.17 over the expanded corners reachable under π̂.

        Returns:
            ``(expanded corner nodes, their Ψ, unexpanded corner states, their Ψ)``.
        """
        self._solve_corner_psi()
        return _kernels().graph.corner_solution(self._state)

    def _node_to_expand(self) -> int:
        """Algorithm 4: the fringe node of largest ``Ψ(b0, b)(U(b) - L(b))``, or -1 if every gap is closed."""
        kernels = _kernels()
        node = kernels.expansion.node_to_expand(self._state, -np.inf)
        if node == kernels.expansion.NEED_SOLVE:
            self._solve_corner_psi()
            node = kernels.expansion.node_to_expand(self._state, -np.inf)
        return node

    # ------------------------------------------------------------ inspection
    @property
    def history(self) -> list[tuple[float, float]]:
        """``(L_G(b0), U_G(b0))`` at the start of the last search and after every expansion."""
        return [(low, high) for low, high in self._history.tolist()]

    def greedy_edges(self, node: int) -> list[tuple[int, float]]:
        """The edges of ``node`` under π̂ as ``(child, weight)``: ``γ P(o | b, a)``, ``b(s)`` for a request."""
        graph = self.graph
        if not graph.expanded[node]:
            return []
        slot, greedy = graph.slot[node], graph.greedy[node]
        edges = slice(graph.action_start[slot, greedy], graph.action_start[slot, greedy + 1])
        return list(zip(graph.edge_node[edges].tolist(), graph.edge_weight[edges].tolist(), strict=True))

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
        corner_nodes = sorted(
            {c for _, corners in local.values() for c in corners} | (set(local) - {self.root})
        )
        index = {node: i for i, node in enumerate(corner_nodes)}
        transfer = np.zeros((len(corner_nodes), len(corner_nodes)))
        source = np.zeros(len(corner_nodes))
        for origin, (_, corners) in local.items():
            for corner, weight in corners.items():
                if origin == self.root:
                    source[index[corner]] += weight
                else:
                    transfer[index[corner], index[origin]] += weight
        psi_corner = (
            np.linalg.solve(np.eye(len(corner_nodes)) - transfer, source) if corner_nodes else np.zeros(0)
        )
        psi: dict[int, float] = {}
        for origin, (fringe, _) in local.items():
            scale = 1.0 if origin == self.root else psi_corner[index[origin]]
            for node, weight in fringe.items():
                psi[node] = psi.get(node, 0.0) + scale * weight
        for corner in corner_nodes:
            if not graph.expanded[corner]:
                psi[corner] = float(psi_corner[index[corner]])
        return psi

    def __getstate__(self) -> dict:
        """Pickles and copies without the compiled graph of the last search (its views in ``graph`` stay)."""
        return {**self.__dict__, "_state": None}

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(cost={self.cost}, upper={self.tables.upper_name!r}, "
            f"lower={self.tables.lower_name!r}, "
            f"time_budget={self.time_budget}, epsilon={self.epsilon}, improve_bounds={self.improve_bounds})"
        )
