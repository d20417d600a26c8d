"""References for the planner tests: exact POMDP-SR action values and hand-built models."""

from __future__ import annotations

import numpy as np
from pomdp_reference import exact_sr_value

from torchrl_statebelief.pomdp import TabularPOMDP

HORIZON = 8

SAFETY_NET_S = 60.0
"""The time budget of the planners in the tests, a safety net only: every search there ends at its expansion
(POMCP: simulation) limit or once its gap closes, long before it, so a slow or busy machine makes a test
slower, never different. No planner test depends on wall-clock time."""


class FakeClock:
    """A stand-in for the planners' ``time`` module whose ``perf_counter`` advances ``tick`` per reading.

    Patched into the planner modules, it makes their deadline logic testable without wall-clock time: a
    search's clock readings, and so where it stops, depend on its code path only.
    """

    def __init__(self, tick: float) -> None:
        self.tick = tick
        self.readings = 0

    def perf_counter(self) -> float:
        self.readings += 1
        return self.readings * self.tick


def tail(pomdp: TabularPOMDP, cost: float, horizon: int = HORIZON) -> float:
    """How far the ``HORIZON``-step value can be from the infinite-horizon one."""
    r_min, r_max = pomdp.reward_bounds()
    return pomdp.discount**horizon / (1 - pomdp.discount) * (max(abs(r_min), abs(r_max)) + cost)


def exact_q(pomdp: TabularPOMDP, cost: float, belief: np.ndarray, horizon: int) -> np.ndarray:
    """Exact ``horizon``-step POMDP-SR action values at a belief after the request decision."""
    transition, observation, reward = pomdp.arrays()
    q = belief @ reward
    for action in range(pomdp.num_actions):
        predicted = belief @ transition[action]
        for obs in range(pomdp.num_observations):
            joint = predicted * observation[action, :, obs]
            probability = joint.sum()
            if probability > 0:
                value, _, _ = exact_sr_value(pomdp, cost, joint / probability, horizon - 1)
                q[action] += pomdp.discount * probability * value
    return q


def example_4_1(discount: float = 0.9) -> TabularPOMDP:
    """Fig. 4.2's property: the MDP and POMDP pick ``left``, the POMDP-SR ``right`` for some costs.

    States: 0 start; 1-2 the first stage after ``left`` (which of two doors is right is hidden);
    3-4 the second stage; 5-6 the stage after ``right``; 7 terminal. Actions: 0 ``left`` /
    door a, 1 ``right`` / door b, 2 the safe exit. One uninformative observation. Present
    values (rewards are divided by γ^t, paid at step t): ``left`` leads through two hidden
    50/50 choices to 10 (the safe exit at either stage pays 5), ``right`` through one to 9 (its
    safe exit pays 4). Without requests ``left`` is worth 5 and ``right`` 4.5; with them
    ``max(5, 10 - cγ - cγ²)`` and ``max(4.5, 9 - cγ)``: ``right`` wins iff ``1/γ² < c < 4/γ``.
    """
    g = discount
    num_states, terminal = 8, 7
    transition = np.zeros((3, num_states, num_states))
    reward = np.zeros((num_states, 3))
    transition[0, 0, [1, 2]] = 0.5
    transition[1, 0, [5, 6]] = 0.5
    transition[2, 0, terminal] = 1.0
    for door, state in enumerate((1, 2)):  # first stage of "left": the right door leads on
        transition[door, state, [3, 4]] = 0.5
        transition[1 - door, state, terminal] = 1.0
        transition[2, state, terminal] = 1.0
        reward[state, 2] = 5 / g
    for door, state in enumerate((3, 4)):  # second stage of "left"
        transition[:, state, terminal] = 1.0
        reward[state, door] = 10 / g**2
        reward[state, 2] = 5 / g**2
    for door, state in enumerate((5, 6)):  # the one stage of "right"
        transition[:, state, terminal] = 1.0
        reward[state, door] = 9 / g
        reward[state, 2] = 4 / g
    transition[:, terminal, terminal] = 1.0
    observation = np.ones((3, num_states, 1))
    start = np.eye(num_states)[0]
    terminal_mask = np.eye(num_states, dtype=bool)[terminal]
    return TabularPOMDP(transition, observation, reward, discount, start, terminal_mask)


def revealing_pomdp(seed: int, discount: float = 0.9) -> TabularPOMDP:
    """Sparse dynamics and an observation that sometimes pins the state: posteriors that are corners."""
    rng = np.random.default_rng(seed)
    states, actions = 4, 2
    transition = rng.dirichlet(np.ones(states), size=(actions, states)) * (
        rng.random((actions, states, states)) < 0.6
    )
    transition[..., 0] += 0.05
    transition /= transition.sum(-1, keepdims=True)
    observation = np.zeros((actions, states, 3))
    observation[:, 0, 0] = 1.0  # state 0 is seen for what it is
    observation[:, 1:, 1:] = rng.dirichlet(np.ones(2), size=(actions, states - 1))
    reward = rng.uniform(-1, 1, size=(states, actions))
    return TabularPOMDP(transition, observation, reward, discount, np.ones(states) / states)
