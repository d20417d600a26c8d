from __future__ import annotations

import numpy as np
import pytest

from torchrl_statebelief.planning import blind, fib, fib_sr, qmdp
from torchrl_statebelief.pomdp.domains import TAG_CELLS, robot_delivery, robot_delivery_state_count, tag


@pytest.fixture(scope="module")
def tag_model():
    return tag()


def _cell(row, col):
    return TAG_CELLS.index((row, col))


def test_tag_sizes_and_initial_belief(tag_model):
    assert (tag_model.num_states, tag_model.num_observations, tag_model.num_actions) == (842, 30, 5)
    assert tag_model.discount == 0.95
    belief = tag_model.initial_belief.numpy()
    assert belief[-1] == 0 and np.allclose(belief[:-1], 1 / 841)
    assert tag_model.terminal.numpy().nonzero()[0].tolist() == [841]


def test_tag_opponent_runs_away_and_walls_turn_moves_into_stays(tag_model):
    transition, observation, reward = tag_model.arrays()
    robot, opponent = _cell(4, 0), _cell(4, 9)
    state = robot * 29 + opponent
    north_robot = _cell(3, 0)
    successors = {int(s): p for s, p in enumerate(transition[0, state]) if p > 0}
    # Same row: 0.2 north, 0.2 south (wall: stay); to the right of the robot: 0.4 east (edge: stay); 0.2 stay.
    assert successors == pytest.approx(
        {north_robot * 29 + opponent: 0.8, north_robot * 29 + _cell(3, 9): 0.2}
    )
    assert reward[state].tolist() == [-1, -1, -1, -1, -10]
    assert observation[0, north_robot * 29 + opponent].argmax() == north_robot


def test_tag_colocated_tag_ends_the_episode(tag_model):
    transition, observation, reward = tag_model.arrays()
    state = _cell(1, 6) * 29 + _cell(1, 6)
    assert reward[state, 4] == 10 and transition[4, state, 841] == 1.0
    assert observation[0, state].argmax() == 29


def test_tag_bound_regressions(tag_model):
    belief = tag_model.initial_belief.numpy()
    assert qmdp(tag_model).value(belief) == pytest.approx(0.8193, abs=5e-4)
    assert blind(tag_model).value(belief) == pytest.approx(-20.0, abs=1e-3)
    assert fib(tag_model).value(belief) == pytest.approx(0.327, abs=1e-3)
    assert fib_sr(tag_model, 1.0).value(belief) == pytest.approx(0.725, abs=1e-3)


@pytest.mark.parametrize("n, expected", [(3, 133), (5, 305), (7, 541)])
def test_robot_delivery_state_counts_match_the_thesis(n, expected):
    assert robot_delivery_state_count(n) == expected
    assert robot_delivery(n).num_states == expected


def test_robot_delivery_dynamics_by_hand():
    n = 3
    pomdp = robot_delivery(n)
    transition, observation, reward = pomdp.arrays()
    statuses = n + 3
    cells = (
        [(r, c) for r in range(2) for c in range(0, 5, 2)]
        + [(r, c) for r in range(2, 5) for c in range(5)]
        + [(5, 2)]
    )

    def state(cell, status):
        return cells.index(cell) * statuses + status

    waiting, carried, none_left = n, n + 1, n + 2
    above_delivery = state((4, 2), carried)
    deliver = transition[1, above_delivery]
    assert reward[above_delivery, 1] == 1.0
    assert deliver[state((5, 2), none_left)] == pytest.approx(1 / 3)
    assert deliver[state((5, 2), waiting)] == pytest.approx(2 / 3 * 0.2)
    for pickup in range(n):
        assert deliver[state((5, 2), pickup)] == pytest.approx(2 / 3 * 0.8 / 3)
    assert observation[1, state((5, 2), none_left)].argmax() == 4

    top_of_corridor = state((0, 2), 1)
    assert transition[0, top_of_corridor, state((0, 2), carried)] == 1.0
    assert observation[0, state((0, 2), carried)].argmax() == 4
    assert observation[2, state((0, 2), carried)].argmax() == 3

    waiting_state = state((3, 1), waiting)
    left = transition[2, waiting_state]
    assert left[state((3, 0), waiting)] == pytest.approx(0.9 * 0.2)
    assert left[state((3, 1), 0)] == pytest.approx(0.1 * 0.8 / 3)

    exit_cell = state((3, 4), none_left)
    assert transition[3, exit_cell, pomdp.num_states - 1] == pytest.approx(0.9)
    assert reward[exit_cell, 3] == pytest.approx(0.9)
    assert pomdp.initial_belief.numpy()[[state((4, 2), p) for p in range(n)]].tolist() == [1 / 3] * 3

    # Tables 4.4 and 4.5's f = 0.2, with t = 0.5 and e = 4 to see each reach the model
    other = robot_delivery(n, fail=0.2, transfer=0.5, expected_packages=4.0)
    transition, _, reward = other.arrays()
    deliver = transition[1, above_delivery]
    assert deliver[state((5, 2), none_left)] == pytest.approx(1 / 4)
    assert deliver[state((5, 2), waiting)] == pytest.approx(3 / 4 * 0.5)
    left = transition[2, waiting_state]
    assert left[state((3, 0), waiting)] == pytest.approx(0.8 * 0.5)
    assert reward[exit_cell, 3] == pytest.approx(0.8)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"n_corridors": 1}, "at least 2"),
        ({"fail": 1.5}, "fail"),
        ({"fail": -0.1}, "fail"),
        ({"transfer": 1.01}, "transfer"),
        ({"expected_packages": 0.5}, "expected_packages must be a finite number >= 1"),
        ({"expected_packages": float("inf")}, "expected_packages"),
        ({"exit_row": 7}, "exit_row"),
        ({"delivery_column": 9}, "delivery"),
    ],
)
def test_robot_delivery_rejects_bad_layouts(kwargs, match):
    with pytest.raises(ValueError, match=match):
        robot_delivery(**kwargs)
