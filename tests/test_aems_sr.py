"""What only AEMS-SR has: Ψ by the corner-belief linear system (vs brute-force path sums), online refinement;
the compiled search reproducing the pure-Python one."""

from __future__ import annotations

import functools
import pickle

import numpy as np
import pytest
import torch
from planner_reference import HORIZON, SAFETY_NET_S, exact_q, revealing_pomdp, tail
from pomdp_reference import exact_sr_value

from torchrl_statebelief.planning import AEMS, AEMSSR, AlphaVectors, blind, fib_sr
from torchrl_statebelief.planning import aems_sr as aems_sr_module
from torchrl_statebelief.planning.evaluation import Evaluation, make_bounds, make_domain
from torchrl_statebelief.pomdp import TabularPOMDP

GAMMA = 0.3


def _planner(pomdp, cost, **options):
    """AEMS-SR with the tests' bounds; every caller sets ``max_expansions`` (the time is a safety net)."""
    options.setdefault("time_budget", SAFETY_NET_S)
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


@pytest.mark.parametrize("kept_from", [AEMSSR.incremental_psi_from, 1])
@pytest.mark.parametrize("seed, expansions", [(0, 15), (1, 40), (2, 80), (3, 120)])
def test_psi_linear_system_equals_path_sums(seed, expansions, kept_from):
    pomdp = revealing_pomdp(seed)
    planner = _planner(pomdp, 0.05, max_expansions=expansions, epsilon=0.0, improve_bounds=False)
    planner.incremental_psi_from = kept_from  # 1: the kept inverse from the first solve on
    planner.search(pomdp.initial_belief)
    graph = planner.graph
    corners = [n for n in range(graph.size) if graph.corner_state[n] >= 0 and graph.expanded[n]]
    assert corners, "the test needs expanded corner beliefs (cycles)"
    by_system = planner.fringe_psi()
    by_paths = _psi_by_path_sums(planner)
    assert by_system.keys() == {n for n, w in by_paths.items() if w > 0} | (
        by_system.keys() - by_paths.keys()
    )
    for node, weight in by_paths.items():
        assert by_system[node] == pytest.approx(weight, rel=1e-8, abs=1e-12)
    # the incremental selection (Eq. 4.14 from per-node summaries) picks the same node as the walk
    scores = {n: psi * (graph.upper[n] - graph.lower[n]) for n, psi in by_system.items()}
    chosen = planner._node_to_expand()
    assert scores[chosen] == pytest.approx(max(scores.values()), rel=1e-9)


class _CheckedAEMSSR(AEMSSR):
    """Checks the kept inverse of Eq. 4.17 against a fresh factorisation at every solve of the search."""

    incremental_psi_from = 1

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.errors: list[float] = []
        self.sizes: list[int] = []

    def _solve_corner_psi(self) -> None:
        kernels = aems_sr_module._kernels()
        state = self._state
        if kernels.corners.prepare_corner_psi(state):
            assert kernels.corners.solve_corner_psi(
                state, self.incremental_psi_from, self.psi_residual_tolerance
            )
            kept = kernels.graph.corner_solution(state)[1].copy()
            exact = np.linalg.solve(*kernels.corners.corner_system(state))
            self.errors.append(float(np.abs(kept - exact).max()))
            self.sizes.append(len(exact))


@pytest.mark.parametrize(
    "domain, expansions, tolerance",
    [
        ("tag", 400, AEMSSR.psi_residual_tolerance),
        ("robot_delivery_3", 1500, AEMSSR.psi_residual_tolerance),
        ("tag", 150, 0.0),  # recomputed at every solve
    ],
)
def test_kept_inverse_matches_a_fresh_solve_at_every_solve(domain, expansions, tolerance):
    pomdp, cost, lower, upper = _thesis_domain(domain)
    planner = _CheckedAEMSSR(
        pomdp,
        cost,
        lower=lower,
        upper=upper,
        time_budget=1e6,
        epsilon=0.0,
        max_expansions=expansions,
        improve_bounds=False,
    )
    planner.psi_residual_tolerance = tolerance
    planner.search(pomdp.initial_belief)
    corners, refreshes = aems_sr_module._kernels().graph.kept_system(planner._state)
    assert corners >= max(planner.sizes)
    assert (refreshes > 0) == (tolerance == 0.0)  # no rounding build-up at the default tolerance
    reference = AEMSSR(
        pomdp,
        cost,
        lower=lower,
        upper=upper,
        time_budget=1e6,
        epsilon=0.0,
        max_expansions=expansions,
        improve_bounds=False,
    )
    reference.incremental_psi_from = 10**9  # factorised afresh at every solve
    reference.search(pomdp.initial_belief)
    assert len(planner.errors) > 50 and max(planner.sizes) > 30  # many solves of growing systems
    assert max(planner.errors) < 1e-12
    assert planner.graph.size == reference.graph.size
    assert planner.history[-1] == pytest.approx(reference.history[-1], rel=1e-12)


@pytest.mark.parametrize("seed, expansions", [(0, 3), (1, 4), (2, 4), (3, 5)])
def test_vectorised_corner_psi_equals_the_walk(seed, expansions):
    pomdp = revealing_pomdp(seed)
    planner = _planner(pomdp, 0.05, max_expansions=expansions, epsilon=0.0, improve_bounds=False)
    planner.search(pomdp.initial_belief)
    graph = planner.graph
    by_walk = planner.fringe_psi()
    order, psi, leaf_states, leaf_psi = planner._corner_psi()
    assert len(order) and len(leaf_states), "the test needs expanded and unexpanded corners"
    assert all(graph.expanded[n] and graph.corner_state[n] >= 0 for n in order)
    assert len(set(leaf_states.tolist())) == len(leaf_states)
    for state, weight in zip(leaf_states.tolist(), leaf_psi.tolist(), strict=True):
        assert weight == pytest.approx(by_walk[int(graph.corner_of_state[state])], rel=1e-10)
    unexpanded = {n for n in by_walk if graph.corner_state[n] >= 0}
    assert unexpanded == set(graph.corner_of_state[leaf_states].tolist())


@pytest.mark.parametrize("keep", [False, True])
def test_kept_refinements_carry_over_between_episodes(keep):
    # 400 expansions per decision, not a time budget (it was 0.02 s, ~1300 expansions unloaded, and failed
    # under load): every search expands corners, so each of the 3 steps refines the bounds once
    pomdp, cost, lower, upper = _thesis_domain("robot_delivery_3")
    evaluation = Evaluation(
        pomdp,
        cost,
        "aems_sr",
        (lower, upper),
        SAFETY_NET_S,
        improve_bounds=True,
        max_steps=3,
        keep_refinements=keep,
        max_expansions=400,
    )
    first = evaluation.episode(0)
    assert first.steps == 3 and first.expansions == 400
    kept = evaluation.__dict__.get("_kept_planner")
    assert (kept is not None) == keep
    if keep:
        after_first = kept.tables.refinements
        table = kept.tables.corner_upper.copy()
        evaluation.episode(1)
        assert evaluation.__dict__["_kept_planner"] is kept and kept.tables.refinements == after_first + 3
        assert (
            after_first == 3
            and np.all(kept.tables.corner_upper <= table)
            and np.any(kept.tables.corner_upper < table)
        )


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


# Recorded with the pure-Python implementation (before the numba kernels) on the thesis's domains and bounds,
# from the initial belief, epsilon 0, no time limit: the history's (L, U) at the start, a quarter, half, three
# quarters and the end of the search, its column sums, the graph size, the decision and a fingerprint of the
# revealed-state actions (count, Σ s·A + a). "refined": improve_bounds, a search of 1000 (Tag: 200)
# expansions, then one of 200. The Python version summed request branches wider than 32 states with a NumPy
# dot product, the kernels sum in order: that moves Tag's values by ≤ 2e-13 (RobotDelivery's are
# bit-identical). From 48 reachable corners on, Eq. 4.17 is solved from a kept inverse (rounding differs from
# a fresh factorisation): in RobotDelivery-5's 1000-expansion search a near tie at expansion 833 is broken the
# other way, expansions 833-905 come in another order and the history is the same again from 906 on (same
# graph and final bounds); its sums are recorded anew. The values are compared to a relative 1e-5: on another
# host of the 2-core machine type (AMD EPYC, 2026-12-23) the bounds' products and Eq. 4.17's solves round
# differently, which moved Tag's 1000-expansion sums by 1.4e-6 and RobotDelivery-5's refined history by 5e-7
# (relative) with the same graph, decisions and revealed-state actions; those discrete outcomes are compared
# exactly.
REGRESSION = {
    ("robot_delivery_3", "50"): dict(
        size=390,
        request=False,
        action=0,
        known=(0, 0),
        sums=(43.51823298491766, 135.48076824460276),
        history=[
            (0.0, 2.7120402768884477),
            (0.8703646597001866, 2.660089132477857),
            (0.8703646597001866, 2.6551991394173187),
            (0.8703646597001866, 2.64389027546705),
            (0.8703646597008503, 2.637450041986517),
        ],
    ),
    ("robot_delivery_3", "200"): dict(
        size=1438,
        request=False,
        action=0,
        known=(0, 0),
        sums=(174.0729319400449, 529.708277469791),
        history=[
            (0.0, 2.7120402768884477),
            (0.8703646597008503, 2.637450041986517),
            (0.8703646597008503, 2.630453494731986),
            (0.8703646597008503, 2.6250517425702142),
            (0.8703646597008503, 2.6216147925427777),
        ],
    ),
    ("robot_delivery_3", "1000"): dict(
        size=6562,
        request=True,
        action=0,
        known=(44, 11319),
        sums=(1125.2626620559204, 2617.046830145275),
        history=[
            (0.0, 2.7120402768884477),
            (0.8703646597008503, 2.619586634743919),
            (1.0456411993653567, 2.611295794826746),
            (1.4404682628269514, 2.6051103195543823),
            (1.472338611570529, 2.6010946055533393),
        ],
    ),
    ("robot_delivery_3", "refined"): dict(
        size=1446,
        request=True,
        action=0,
        known=(0, 0),
        sums=(295.94006092567724, 528.4645843309434),
        history=[
            (1.4723386115705293, 2.6992919608719865),
            (1.4723386115705293, 2.6300567138191058),
            (1.4723386115705293, 2.6258083732880357),
            (1.4723386115705293, 2.6195240830293987),
            (1.4723386115705293, 2.6133495930030493),
        ],
    ),
    ("robot_delivery_5", "50"): dict(
        size=418,
        request=False,
        action=0,
        known=(0, 0),
        sums=(42.557595174681275, 127.76512317524336),
        history=[
            (0.0, 2.555400153908542),
            (0.8511519034936328, 2.5076053397741367),
            (0.8511519034936328, 2.5019128716185923),
            (0.8511519034936328, 2.4975151649194496),
            (0.8511519034936358, 2.4874349723270477),
        ],
    ),
    ("robot_delivery_5", "200"): dict(
        size=1474,
        request=False,
        action=0,
        known=(0, 0),
        sums=(170.23038069872663, 499.4918566273987),
        history=[
            (0.0, 2.555400153908542),
            (0.8511519034936358, 2.4874349723270477),
            (0.8511519034936358, 2.481469153018808),
            (0.8511519034936358, 2.475069859422624),
            (0.8511519034936358, 2.4703557006634798),
        ],
    ),
    ("robot_delivery_5", "1000"): dict(
        size=6417,
        request=False,
        action=0,
        known=(73, 42187),
        sums=(933.9403216257409, 2466.8394759349067),
        history=[
            (0.0, 2.555400153908542),
            (0.8511519034936358, 2.468617675620342),
            (0.851151903493636, 2.459612962202985),
            (0.851151903493636, 2.4557162172567684),
            (1.3941070453664963, 2.453367993198416),
        ],
    ),
    ("robot_delivery_5", "refined"): dict(
        size=1475,
        request=False,
        action=0,
        known=(0, 0),
        sums=(280.0767373726958, 499.21199534376996),
        history=[
            (1.3247176723817458, 2.5525147159891755),
            (1.3941070453664963, 2.4859019388972388),
            (1.3941070453664963, 2.480184167779034),
            (1.3941070453664963, 2.473953965591566),
            (1.3941070453664963, 2.4690481867967002),
        ],
    ),
    ("tag", "50"): dict(
        size=1164,
        request=True,
        action=0,
        known=(48, 96362),
        sums=(-982.7735190210122, 36.964092277007985),
        history=[
            (-19.965534830519033, 0.7247861232041691),
            (-19.390028826651864, 0.7247861231480552),
            (-19.390028826651864, 0.7247861230620807),
            (-19.140483614597045, 0.7247861230220063),
            (-18.897944981352076, 0.7247861229649628),
        ],
    ),
    ("tag", "200"): dict(
        size=1866,
        request=True,
        action=0,
        known=(138, 279290),
        sums=(-3671.802126406332, 144.96196244892334),
        history=[
            (-19.965534830519033, 0.7247861232041691),
            (-18.897944981352076, 0.7247861229649628),
            (-18.178200204677992, 0.722574198300415),
            (-17.572894706275626, 0.7189488206316688),
            (-17.184669841499336, 0.7124278178805104),
        ],
    ),
    ("tag", "1000"): dict(
        size=5729,
        request=True,
        action=0,
        known=(369, 780876),
        sums=(-14707.207413479144, 675.5443764749471),
        history=[
            (-19.965534830519033, 0.7247861232041691),
            (-16.696034477069094, 0.7059131349767354),
            (-14.55643758119485, 0.6777238956392475),
            (-12.84811141341149, 0.6416054100389845),
            (-10.589456944403523, 0.6207887729163608),
        ],
    ),
    ("tag", "refined"): dict(
        size=1862,
        request=True,
        action=0,
        known=(164, 362501),
        sums=(-3167.2377579082968, 141.49305717529066),
        history=[
            (-17.18466984041615, 0.7124278178595991),
            (-16.287257102755554, 0.7090242837614387),
            (-15.684566031150672, 0.7031070357156222),
            (-15.169432252513316, 0.7000476458012961),
            (-14.800996928489257, 0.6958132461951587),
        ],
    ),
}


@functools.cache
def _thesis_domain(name: str) -> tuple[TabularPOMDP, float, AlphaVectors, AlphaVectors]:
    """``(pomdp, cost, lower, upper)`` as bench/aems_sr_speed.py builds them (one thread: tiny products)."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        pomdp, cost = (
            make_domain("tag")
            if name == "tag"
            else make_domain("robot_delivery", n_corridors=int(name.rsplit("_", 1)[1]))
        )
        return (pomdp, cost, *make_bounds(pomdp, cost))
    finally:
        torch.set_num_threads(threads)


@pytest.mark.parametrize("domain, case", list(REGRESSION))
def test_search_reproduces_the_recorded_numbers(domain, case):
    pomdp, cost, lower, upper = _thesis_domain(domain)
    expected = REGRESSION[domain, case]
    options = dict(lower=lower, upper=upper, time_budget=1e6, epsilon=0.0)
    if case == "refined":
        planner = AEMSSR(
            pomdp, cost, max_expansions=200 if domain == "tag" else 1000, improve_bounds=True, **options
        )
        planner.search(pomdp.initial_belief)
        planner.max_expansions = 200
    else:
        planner = AEMSSR(pomdp, cost, max_expansions=int(case), improve_bounds=False, **options)
    result = planner.search(pomdp.initial_belief)
    history = planner.history
    steps = len(history) - 1
    assert result.expansions == steps == planner.max_expansions
    assert (result.lower, result.upper) == history[-1]
    close = dict(rel=1e-5, abs=1e-9)
    assert [history[i] for i in (0, steps // 4, steps // 2, 3 * steps // 4, steps)] == [
        pytest.approx(point, **close) for point in expected["history"]
    ]
    assert np.sum(history, axis=0).tolist() == pytest.approx(expected["sums"], **close)
    assert planner.graph.size == expected["size"]
    assert (result.request_state, result.action) == (expected["request"], expected["action"])
    known = result.action_for_state.actions
    assert (len(known), sum(s * pomdp.num_actions + a for s, a in known.items())) == expected["known"]


def test_searches_compile_nothing_and_planners_copy():
    """The kernels are compiled once, when the first planner is built: a search never waits for numba."""
    from torchrl_statebelief.planning import _backup, _corner_system, _expansion, _graph
    from torchrl_statebelief.pomdp import kernels

    def signatures() -> dict[str, int]:
        return {
            f"{module.__name__}.{name}": len(f.signatures)
            for module in (_graph, _expansion, _backup, _corner_system, kernels)
            for name, f in vars(module).items()
            if hasattr(f, "signatures")
        }

    pomdp = revealing_pomdp(1)
    planner = _planner(pomdp, 0.05, max_expansions=80, epsilon=0.0)
    compiled = signatures()
    assert compiled["torchrl_statebelief.planning._expansion.expand_next"] == 1
    assert compiled["torchrl_statebelief.pomdp.kernels.successors"] == 1
    planner.search(pomdp.initial_belief)
    assert planner._corner_psi()[0].size, "the search must have solved a corner system"
    copy = pickle.loads(pickle.dumps(planner))
    copy.search(np.full(4, 0.25))
    planner.search(np.full(4, 0.25))
    assert copy.history == planner.history
    AEMS(
        pomdp,
        0.05,
        lower=blind(pomdp),
        upper=fib_sr(pomdp, 0.05),
        max_expansions=20,
        time_budget=SAFETY_NET_S,
    ).search(np.full(4, 0.25))
    assert signatures() == compiled
