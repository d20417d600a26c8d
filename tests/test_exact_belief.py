"""ExactBelief against a brute-force Bayes filter (plain Python loops over NumPy arrays)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from test_tabular_env import random_pomdp, swap_pomdp
from torchrl.envs import TransformedEnv
from torchrl.envs.utils import check_env_specs, step_mdp

from torchrl_statebelief import keys
from torchrl_statebelief.envs import TabularPOMDPEnv
from torchrl_statebelief.pomdp import TabularPOMDP
from torchrl_statebelief.transforms import ExactBelief, StateRequest


def brute_force_update(belief, transition, observation, action, obs, *, predict=True):
    """b'(s') ∝ O(o | s', a) Σ_s P(s' | s, a) b(s), one state at a time."""
    num_states = len(belief)
    posterior = np.zeros(num_states)
    for s_next in range(num_states):
        if predict:
            predicted = sum(transition[action, s, s_next] * belief[s] for s in range(num_states))
        else:
            predicted = belief[s_next]
        posterior[s_next] = observation[action, s_next, obs] * predicted
    assert posterior.sum() > 0
    return posterior / posterior.sum()


def index(value: torch.Tensor) -> int:
    return int(value.argmax()) if value.ndim else int(value)


def brute_force_beliefs(
    rollout, pomdp: TabularPOMDP, *, two_phase: bool, state_request: bool, reset_update: bool
):
    """The beliefs a filter that only sees actions, observations and revealed states must hold."""
    transition, observation, _ = pomdp.arrays()
    num_envs, steps = rollout.batch_size
    expected = np.zeros((num_envs, steps, pomdp.num_states))
    for env in range(num_envs):
        belief = None
        for t in range(steps):
            td = rollout[env, t]
            if belief is None:  # the start of an episode
                belief = pomdp.initial_belief.numpy().copy()
                if reset_update:
                    belief = brute_force_update(
                        belief, transition, observation, 0, index(td[keys.OBSERVATION]), predict=False
                    )
                assert np.allclose(td[keys.STATE_BELIEF].numpy(), belief, atol=1e-12)
            acted = not two_phase or int(td[keys.PHASE]) == 1
            if acted:
                belief = brute_force_update(
                    belief, transition, observation, int(td[keys.ACTION]), index(td["next", keys.OBSERVATION])
                )
            if state_request and bool(td["next", keys.STATE_REVEALED]):
                belief = np.zeros(pomdp.num_states)
                belief[index(td["next", keys.REVEALED_STATE])] = 1.0
            expected[env, t] = belief
            if bool(td["next", keys.DONE]):
                belief = None
    return expected


def make_env(pomdp, *, mode, fmt="index", reset_observation="sample", num_envs=3, seed=0, max_steps=6):
    env = TabularPOMDPEnv(
        pomdp,
        num_envs=num_envs,
        state_format=fmt,
        observation_format=fmt,
        reset_observation=reset_observation,
        max_steps=max_steps,
        seed=seed,
    )
    if mode is None:
        return TransformedEnv(env, ExactBelief(pomdp, state_request=False))
    env = TransformedEnv(env, StateRequest(0.5, mode=mode))
    return TransformedEnv(env, ExactBelief(pomdp), auto_unwrap=False)


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("mode", ["two_phase", "joint", None])
@pytest.mark.parametrize("fmt", ["index", "one_hot"])
def test_matches_brute_force_bayes(seed, mode, fmt):
    pomdp = random_pomdp(100 + seed, num_states=5, num_actions=3, num_observations=3, terminal=True)
    reset_observation = "sample" if seed != 2 else 1
    env = make_env(pomdp, mode=mode, fmt=fmt, reset_observation=reset_observation, seed=seed)
    torch.manual_seed(seed)
    rollout = env.rollout(30, break_when_any_done=False)
    belief = rollout["next", keys.STATE_BELIEF]
    assert belief.dtype == torch.float64
    assert torch.allclose(belief.sum(-1), torch.ones(belief.shape[:-1], dtype=torch.float64), atol=1e-12)
    assert (belief >= 0).all()
    expected = brute_force_beliefs(
        rollout,
        pomdp,
        two_phase=mode == "two_phase",
        state_request=mode is not None,
        reset_update=reset_observation == "sample",
    )
    assert np.allclose(belief.numpy(), expected, atol=1e-10)
    # the true state always keeps positive probability, and a reveal collapses the belief onto it
    true_state = rollout["next", keys.STATE]
    if fmt == "one_hot":
        true_state = true_state.argmax(-1)
    assert (belief.gather(-1, true_state[..., None]) > 0).all()
    if mode is not None:
        flag = rollout["next", keys.STATE_REVEALED][..., 0]
        assert flag.any()
        state_now = rollout[keys.STATE] if mode == "two_phase" else rollout["next", keys.STATE]
        if fmt == "one_hot":
            state_now = state_now.argmax(-1)
        assert torch.equal(belief[flag].argmax(-1), state_now[flag])
        assert (belief[flag].max(-1).values == 1.0).all()


def test_two_phase_request_substep_without_request_leaves_it_unchanged():
    pomdp = random_pomdp(3)
    env = make_env(pomdp, mode="two_phase", num_envs=2)
    td = env.reset()
    td.update({keys.REQUEST_STATE: torch.tensor([0, 1]), keys.ACTION: torch.tensor([0, 0])})
    out = env.step(td)["next"]
    assert torch.equal(out[keys.STATE_BELIEF][0], td[keys.STATE_BELIEF][0])
    assert out[keys.STATE_BELIEF][1, out[keys.REVEALED_STATE][1]] == 1.0


def test_it_never_reads_the_state():
    pomdp = random_pomdp(4, terminal=True)
    env = make_env(pomdp, mode="two_phase", num_envs=3)
    transform = env.transform[0] if hasattr(env.transform, "transforms") else env.transform
    assert keys.STATE not in transform.in_keys
    torch.manual_seed(0)
    rollout = env.rollout(20, break_when_any_done=False)
    for t in range(20):
        step = rollout[:, t].exclude(keys.STATE, ("next", keys.STATE), ("next", keys.STATE_BELIEF))
        replayed = transform._step(step, step["next"].clone())
        assert torch.equal(replayed[keys.STATE_BELIEF], rollout[:, t]["next", keys.STATE_BELIEF])


def test_reset_belief_follows_the_reset_observation_choice():
    pomdp = random_pomdp(5)
    constant = make_env(pomdp, mode=None, reset_observation=0, num_envs=4).reset()
    assert torch.equal(constant[keys.STATE_BELIEF], pomdp.initial_belief.expand(4, -1))
    sampled = make_env(pomdp, mode=None, num_envs=4).reset()
    for env in range(4):
        o = int(sampled[keys.OBSERVATION][env])
        expected = pomdp.initial_belief * pomdp.observation[0, :, o]
        assert torch.allclose(sampled[keys.STATE_BELIEF][env], expected / expected.sum(), atol=1e-12)
    # an explicit choice overrides the env's
    belief = ExactBelief(pomdp, state_request=False, reset_update=False)
    env = TransformedEnv(TabularPOMDPEnv(pomdp, num_envs=4, seed=0), belief)
    assert torch.equal(env.reset()[keys.STATE_BELIEF], pomdp.initial_belief.expand(4, -1))


def test_partial_reset_keeps_the_other_beliefs():
    pomdp = swap_pomdp()
    env = make_env(pomdp, mode="joint", num_envs=3)
    td = env.reset()
    td.update(
        {
            keys.ACTION: torch.zeros(3, dtype=torch.int64),
            keys.REQUEST_STATE: torch.zeros(3, dtype=torch.int64),
        }
    )
    td = step_mdp(env.step(td))
    assert td[keys.STATE_BELIEF].tolist() == [[0.0, 1.0]] * 3
    td["_reset"] = torch.tensor([[False], [True], [False]])
    td = env.reset(td)
    assert td[keys.STATE_BELIEF].tolist() == [[0.0, 1.0], [1.0, 0.0], [0.0, 1.0]]


def test_impossible_observation_raises():
    # the env's model always emits observation 1, the filter's model says it never happens
    transition = torch.eye(2)[None]
    always = {o: torch.eye(2)[o].expand(1, 2, 2) for o in (0, 1)}
    env_model = TabularPOMDP(transition, always[1], torch.zeros(2, 1), 0.9, [0.5, 0.5])
    filter_model = TabularPOMDP(transition, always[0], torch.zeros(2, 1), 0.9, [0.5, 0.5])
    base = TabularPOMDPEnv(env_model, num_envs=2, reset_observation=0, seed=0)
    env = TransformedEnv(base, ExactBelief(filter_model, state_request=False))
    td = env.reset().set(keys.ACTION, torch.zeros(2, dtype=torch.int64))
    with pytest.raises(ValueError, match="Impossible observation 1 after action 0 in env 0"):
        env.step(td)


def test_float32_option_and_specs():
    pomdp = random_pomdp(6)
    base = TransformedEnv(TabularPOMDPEnv(pomdp, num_envs=2, seed=0), StateRequest(1.0))
    env = TransformedEnv(base, ExactBelief(pomdp, dtype=torch.float32), auto_unwrap=False)
    check_env_specs(env)
    assert env.reset()[keys.STATE_BELIEF].dtype == torch.float32


def test_missing_keys_and_mismatched_model_raise():
    pomdp = random_pomdp(7)
    with pytest.raises(KeyError, match="revealed_state.*state_request=False"):
        TransformedEnv(TabularPOMDPEnv(pomdp, seed=0), ExactBelief(pomdp)).reset()
    other = random_pomdp(8, num_states=6)
    with pytest.raises(ValueError, match=r"\(S, A, O\) = \(6, 3, 3\)"):
        TransformedEnv(TabularPOMDPEnv(pomdp, seed=0), ExactBelief(other, state_request=False)).reset()
    with pytest.raises(ValueError, match="floating dtype"):
        ExactBelief(pomdp, dtype=torch.int64)
