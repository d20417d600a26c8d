from __future__ import annotations

import math

import numpy as np
import pytest
from pomdp_reference import bayes, exact_sr_value, exact_value, random_pomdp

from torchrl_statebelief.pomdp import SR_NO_REQUEST, SR_REQUEST, TabularPOMDP


@pytest.mark.parametrize("seed", range(5))
def test_belief_update_matches_brute_force_bayes(seed):
    pomdp = random_pomdp(seed, states=4, actions=3, observations=3, sparse=True)
    rng = np.random.default_rng(seed)
    belief = pomdp.initial_belief.numpy()
    for _ in range(10):
        action, observation = int(rng.integers(3)), int(rng.integers(3))
        expected, expected_p = bayes(pomdp, belief, action, observation)
        posterior, probability = pomdp.belief_update(belief, action, observation)
        assert probability == pytest.approx(expected_p, rel=1e-12)
        np.testing.assert_allclose(posterior.numpy(), expected, atol=1e-12)
        assert float(posterior.sum()) == pytest.approx(1.0, abs=1e-12)
        belief = posterior.numpy()


@pytest.mark.parametrize("seed", range(3))
def test_expand_gives_every_posterior_and_probability(seed):
    pomdp = random_pomdp(seed, states=5, actions=2, observations=3, sparse=True)
    belief = np.array([0.5, 0.0, 0.5, 0.0, 0.0])
    expansion = pomdp.expand(belief)
    np.testing.assert_allclose(expansion.probability.sum(-1), 1.0, atol=1e-12)
    np.testing.assert_allclose(expansion.reward, belief @ pomdp.reward.numpy())
    for action in range(2):
        for observation in range(3):
            full = np.zeros(5)
            full[expansion.states] = expansion.posterior[action, observation]
            posterior, probability = pomdp.belief_update(belief, action, observation)
            assert expansion.probability[action, observation] == pytest.approx(probability)
            np.testing.assert_allclose(full, posterior.numpy(), atol=1e-12)


def test_impossible_observation_raises():
    pomdp = TabularPOMDP(np.eye(2)[None], np.eye(2)[None], np.zeros((2, 1)), 0.9, [1.0, 0.0])
    with pytest.raises(ValueError, match="impossible"):
        pomdp.belief_update(pomdp.initial_belief, 0, 1)


def _valid_arrays():
    transition = np.full((2, 2, 2), 0.5)
    observation = np.full((2, 2, 3), 1 / 3)
    reward = np.zeros((2, 2))
    return transition, observation, reward


@pytest.mark.parametrize(
    "change, match",
    [
        (lambda t, o, r, k: (t[:, :, :1], o, r, k), r"transition must be \[A, S, S\]"),
        (lambda t, o, r, k: (t, o[:, :1], r, k), r"observation must be \[A, S, O\]"),
        (lambda t, o, r, k: (t, o, r[:1], k), r"reward must be \[S, A\]"),
        (lambda t, o, r, k: (t * np.array([1.0, 0.9]), o, r, k), "sums to"),
        (lambda t, o, r, k: (t - np.array([0.6, -0.6]), o, r, k), "negative"),
        (lambda t, o, r, k: (t, o * 2, r, k), "observation.*sums to"),
        (lambda t, o, r, k: (t, o, r, {"discount": 1.0}), "discount"),
        (lambda t, o, r, k: (t, o, r, {"discount": 0.0}), "discount"),
        (lambda t, o, r, k: (t, o, r, {"initial_belief": [0.7, 0.7]}), "initial_belief"),
        (lambda t, o, r, k: (t, o, r, {"terminal": [True, False]}), "not absorbing"),
        (lambda t, o, r, k: (t, o, r, {"initial_belief": [0.5, np.nan]}), "non-finite"),
    ],
)
def test_validation_errors_say_what_to_fix(change, match):
    transition, observation, reward = _valid_arrays()
    transition, observation, reward, kwargs = change(transition, observation, reward, {})
    arguments = {"discount": 0.9, "initial_belief": [0.5, 0.5], **kwargs}
    with pytest.raises(ValueError, match=match):
        TabularPOMDP(
            transition,
            observation,
            reward,
            arguments.pop("discount"),
            arguments.pop("initial_belief"),
            **arguments,
        )


def test_terminal_state_needs_zero_reward():
    transition = np.stack([np.eye(2), np.eye(2)])
    with pytest.raises(ValueError, match="zero reward"):
        TabularPOMDP(transition, np.ones((2, 2, 1)), np.ones((2, 2)), 0.9, [1.0, 0.0], terminal=[False, True])


@pytest.mark.parametrize("cost", [0.0, -1.0, float("nan")])
def test_state_requests_need_a_positive_cost(cost):
    with pytest.raises(ValueError, match="positive"):
        random_pomdp(0).with_state_requests(cost)


def test_equivalent_pomdp_structure():
    base = random_pomdp(1, states=3, actions=2, observations=2, discount=0.64)
    sr = base.with_state_requests(0.3)
    assert (sr.num_states, sr.num_actions, sr.num_observations) == (6, 4, 2 + 3 + 1)
    assert sr.discount == pytest.approx(0.8)
    legal = sr.legal_actions.numpy()
    assert legal[:3, 2:].all() and not legal[:3, :2].any()
    assert legal[3:, :2].all() and not legal[3:, 2:].any()
    requested, probability = sr.belief_update(sr.phase_belief([0.2, 0.3, 0.5], 0), 2 + SR_REQUEST, 2 + 1)
    assert probability == pytest.approx(0.3)
    np.testing.assert_allclose(requested.numpy(), [0, 0, 0, 0, 1, 0])
    declined, probability = sr.belief_update(sr.phase_belief([0.2, 0.3, 0.5], 0), 2 + SR_NO_REQUEST, 5)
    assert probability == pytest.approx(1.0)
    np.testing.assert_allclose(declined.numpy(), [0, 0, 0, 0.2, 0.3, 0.5])
    np.testing.assert_allclose(sr.reward.numpy()[3:, :2], base.reward.numpy() / 0.8)
    np.testing.assert_allclose(sr.reward.numpy()[:3, 2 + SR_REQUEST], -0.3)


@pytest.mark.parametrize("seed, cost", [(0, 0.05), (1, 0.2), (2, 0.5), (3, 1.5)])
def test_equivalent_pomdp_has_the_pomdp_sr_value_and_first_decision(seed, cost):
    base = random_pomdp(seed, states=3, actions=2, observations=2, discount=0.6)
    sr = base.with_state_requests(cost)
    belief = base.initial_belief.numpy()
    horizon = 4
    sr_value, request_first, declined_value = exact_sr_value(base, cost, belief, horizon)
    equivalent_value, first_action = exact_value(sr, sr.phase_belief(belief, 0).numpy(), 2 * horizon)
    assert equivalent_value == pytest.approx(sr_value, abs=1e-10)
    assert first_action == base.num_actions + (SR_REQUEST if request_first else SR_NO_REQUEST)
    phase1_value, _ = exact_value(sr, sr.phase_belief(belief, 1).numpy(), 2 * horizon - 1)
    assert phase1_value == pytest.approx(declined_value / math.sqrt(base.discount), abs=1e-10)
