"""What only AEMS-SR has: Ψ by the corner-belief linear system (vs brute-force path sums), online refinement."""

from __future__ import annotations

import numpy as np
import pytest

from planner_reference import HORIZON, exact_q, revealing_pomdp, tail
from pomdp_reference import exact_sr_value
from torchrl_statebelief.planning import AEMSSR, blind, fib_sr

GAMMA = 0.3


def _planner(pomdp, cost, **options):
    options.setdefault("time_budget", 5.0)
    return AEMSSR(pomdp, cost, lower=blind(pomdp), upper=fib_sr(pomdp, cost), **options)


def _psi_by_path_sums(planner: AEMSSR, depth: int = 2000) -> dict[int, float]:
    """Σ over paths of length ≤ depth of γ^d P(h | b0, π̂), by pushing path mass down the greedy graph."""
    graph = planner.graph
    mass = {planner.root: 1.0}
    total: dict[int, float] = {}
    for _ in range(depth):
        pushed: dict[int, float] = {}
        for node, weight in mass.items():
            if not graph.expanded[node]:
                total[node] = total.get(node, 0.0) + weight
                continue
            for child, edge in planner.greedy_edges(node):
                pushed[child] = pushed.get(child, 0.0) + weight * edge
        mass = {node: w for node, w in pushed.items() if w > 1e-300}
        if not mass:
            break
    return total


@pytest.mark.parametrize("seed, expansions", [(0, 15), (1, 40), (2, 80), (3, 120)])
def test_psi_linear_system_equals_path_sums(seed, expansions):
    pomdp = revealing_pomdp(seed)
    planner = _planner(pomdp, 0.05, max_expansions=expansions, epsilon=0.0, improve_bounds=False)
    planner.search(pomdp.initial_belief)
    graph = planner.graph
    corners = [n for n in range(graph.size) if graph.corner_state[n] >= 0 and graph.expanded[n]]
    assert corners, "the test needs expanded corner beliefs (cycles)"
    by_system = planner.fringe_psi()
    by_paths = _psi_by_path_sums(planner)
    assert by_system.keys() == {n for n, w in by_paths.items() if w > 0} | (by_system.keys() - by_paths.keys())
    for node, weight in by_paths.items():
        assert by_system[node] == pytest.approx(weight, rel=1e-8, abs=1e-12)
    # the incremental selection (Eq. 4.14 from per-node summaries) picks the same node as the walk
    scores = {n: psi * (graph.upper[n] - graph.lower[n]) for n, psi in by_system.items()}
    chosen = planner._node_to_expand()
    assert scores[chosen] == pytest.approx(max(scores.values()), rel=1e-9)


@pytest.mark.parametrize("seed, expansions", [(0, 3), (1, 4), (2, 4), (3, 5)])
def test_vectorised_corner_psi_equals_the_walk(seed, expansions):
    pomdp = revealing_pomdp(seed)
    planner = _planner(pomdp, 0.05, max_expansions=expansions, epsilon=0.0, improve_bounds=False)
    planner.search(pomdp.initial_belief)
    graph = planner.graph
    by_walk = planner.fringe_psi()
    planner._corner_solution = None
    order, psi, leaf_states, leaf_psi = planner._corner_psi()
    assert order and len(leaf_states), "the test needs expanded and unexpanded corners"
    assert all(graph.expanded[n] and graph.corner_state[n] >= 0 for n in order)
    assert len(set(leaf_states.tolist())) == len(leaf_states)
    for state, weight in zip(leaf_states.tolist(), leaf_psi.tolist()):
        assert weight == pytest.approx(by_walk[int(graph.corner_of_state[state])], rel=1e-10)
    unexpanded = {n for n in by_walk if graph.corner_state[n] >= 0}
    assert unexpanded == set(graph.corner_of_state[leaf_states].tolist())


def test_refined_bounds_stay_valid_and_get_tighter():
    pomdp = revealing_pomdp(5, discount=GAMMA)
    cost = 0.1
    planner = _planner(pomdp, cost, max_expansions=60, epsilon=0.0)
    before = planner.tables.corner_upper.copy()
    planner.search(pomdp.initial_belief)
    planner.search(np.array([0.1, 0.2, 0.3, 0.4]))
    assert np.any(planner.tables.corner_upper < before - 1e-9)
    horizon = 6  # four states and three observations: keep the exhaustive search small
    slack = tail(pomdp, cost) / pomdp.discount ** (HORIZON - horizon)
    rng = np.random.default_rng(0)
    for belief in np.concatenate([np.eye(4), rng.dirichlet(np.ones(4), size=4)]):
        support = np.flatnonzero(belief)
        upper, lower = planner.tables.belief_bounds(support, belief[support])
        value, _, _ = exact_sr_value(pomdp, cost, belief, horizon)
        assert lower <= value + slack + 1e-9 and upper >= value - slack - 1e-9
    for state in range(4):
        corner_value = exact_q(pomdp, cost, np.eye(4)[state], horizon).max()
        assert planner.tables.corner_upper[state] >= corner_value - slack - 1e-9
        assert planner.tables.corner_lower[state] <= corner_value + slack + 1e-9


