"""Python envs resume mid-episode: plain-data snapshots of their copies, through a weights-only load."""

from __future__ import annotations

import io
import random

import numpy as np
import pytest
import torch

from torchrl_statebelief.envs.snapshot import restore, snapshot


def _through_a_file(obj):
    buffer = io.BytesIO()
    torch.save(obj, buffer)
    buffer.seek(0)
    return torch.load(buffer, weights_only=True)


class _Game:
    def __init__(self, seed):
        self.rng = np.random.default_rng(seed)
        self.legacy = np.random.RandomState(seed)
        self.python = random.Random(seed)
        self.deck = _Deck(self.rng)
        self.board = np.zeros((2, 3), np.int8)
        self.names = np.array(["a", "bb"])
        self.count = np.int64(0)
        self.history: list[tuple[int, float]] = []
        self.bonus = None

    def step(self):
        self.board[self.rng.integers(2), self.rng.integers(3)] += 1
        self.count += 1
        self.history.append((int(self.legacy.randint(10)), self.python.random()))
        self.bonus = self.deck.draw()
        return self.board.copy(), self.history[-1], self.bonus


class _Deck:
    def __init__(self, rng):
        self.rng = rng  # shared with the game, as POPGym's Deck shares its env's generator
        self.cards = list(range(10))

    def draw(self):
        return self.cards.pop(int(self.rng.integers(len(self.cards))))


def test_a_restored_object_continues_step_for_step_and_keeps_shared_generators_shared():
    game = _Game(0)
    for _ in range(3):
        game.step()
    saved = _through_a_file(snapshot(game))
    other = _Game(1)
    board = other.board
    restore(other, saved)
    assert other.deck.rng is other.rng and other.board is board  # in place: identities kept
    assert isinstance(other.count, np.int64) and other.count == 3
    for _ in range(5):
        ours, theirs = game.step(), other.step()
        assert np.array_equal(ours[0], theirs[0]) and ours[1:] == theirs[1:]


def test_what_has_no_plain_data_form_is_named():
    game = _Game(0)
    game.deck.callback = print
    with pytest.raises(TypeError, match=r"'deck\.callback' holds a builtin_function_or_method"):
        snapshot(game)
    assert snapshot(game, attributes=["board", "count"]).keys() == {"board", "count"}


def test_a_snapshot_restores_only_into_an_object_built_alike():
    saved = snapshot(_Game(0))
    other = _Game(0)
    other.deck = object()
    with pytest.raises(ValueError, match=r"'deck' was a _Deck when saved and is a object here"):
        restore(other, saved)


def _random_steps(env, tensordict, generator, steps):
    outputs = []
    for _ in range(steps):
        tensordict = tensordict.clone()
        tensordict["action"] = torch.randint(0, env.num_actions, (env.num_envs,), generator=generator)
        out, tensordict = env.step_and_maybe_reset(tensordict)
        outputs.append(out["next"].select("observation", "state", "reward", "done").clone())
    return torch.stack(outputs), tensordict


def _make_popgym(name):
    pytest.importorskip("popgym")
    from torchrl_statebelief.envs.popgym_env import POPGymEnv

    return lambda seed: POPGymEnv(name, num_envs=3, seed=seed)


def _make_minatar():
    pytest.importorskip("minatar")
    from torchrl_statebelief.envs.minatar_env import POMinAtarEnv

    return lambda seed: POMinAtarEnv(num_envs=2, noisy=True, seed=seed)


@pytest.mark.parametrize(
    "make",
    [
        pytest.param(lambda: _make_popgym("RepeatPrevious"), id="RepeatPrevious"),
        pytest.param(lambda: _make_popgym("PositionOnlyCartPoleEasy"), id="PositionOnlyCartPoleEasy"),
        pytest.param(lambda: _make_popgym("NoisyPositionOnlyCartPoleEasy"), id="NoisyCartPole"),
        pytest.param(_make_minatar, id="noisy-SpaceInvaders"),
    ],
)
def test_an_env_loaded_from_a_state_dict_mid_episode_continues_its_episodes(make):
    """Saved 7 steps in (mid-episode), loaded into an env seeded otherwise: 300 more steps, through
    several resets, are the same observations, states, rewards and done flags."""
    build = make()
    env = build(0)
    actions = torch.Generator().manual_seed(1)
    _, carrier = _random_steps(env, env.reset(), actions, 7)
    assert bool((torch.as_tensor(env._elapsed) > 0).all())
    other = build(123)
    other.reset()
    other.load_state_dict(_through_a_file(env.state_dict()))
    draws = actions.get_state()
    ours, _ = _random_steps(env, carrier, actions, 300)
    actions.set_state(draws)
    theirs, _ = _random_steps(other, carrier, actions, 300)
    assert int(ours["done"].sum()) >= 3 and (ours == theirs).all()


def test_a_state_dict_of_another_batch_size_is_refused():
    make = _make_popgym("RepeatPrevious")
    saved = make(0).state_dict()
    from torchrl_statebelief.envs.popgym_env import POPGymEnv

    with pytest.raises(ValueError, match="holds 3 copies, this env 2; build the env with the num_envs"):
        POPGymEnv("RepeatPrevious", num_envs=2, seed=0).load_state_dict(saved)
