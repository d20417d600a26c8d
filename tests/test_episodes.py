"""Episode replay (assembling, padding, masks, sampling) and the greedy evaluation protocol."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs import InitTracker, TransformedEnv

from torchrl_statebelief.envs import CheckersEnv
from torchrl_statebelief.envs.microbattle import MicroBattleEnv
from torchrl_statebelief.experiment import load_checkpoint, save_checkpoint
from torchrl_statebelief.experiment.episodes import (
    EpisodeAssembler,
    EpisodeLayout,
    EpisodeReplayBuffer,
    episode_statistics,
)
from torchrl_statebelief.experiment.evaluation import evaluate_greedy


def _battles(num_envs=3, seed=0):
    return TransformedEnv(MicroBattleEnv("3m", num_envs=num_envs, seed=seed), InitTracker())


def test_assembled_episodes_reproduce_the_collected_steps_across_batch_boundaries():
    env = _battles()
    layout = EpisodeLayout.from_env(env, max_steps=env.base_env.episode_limit)
    rollout = env.rollout(90, env.base_env.rand_action, break_when_any_done=False)
    assembler = EpisodeAssembler(layout, num_envs=3)
    chunks = [assembler.extend(rollout[:, start : start + 7]) for start in range(0, 90, 7)]
    episodes = torch.cat([chunk for chunk in chunks if chunk is not None])
    batch = layout.expand(episodes, trim=False)
    # every finished episode of every env, in order, equals the rollout's steps
    expected = []
    for env_index in range(3):
        done = rollout["next", "done"][env_index, :, 0].nonzero().squeeze(-1).tolist()
        start = 0
        for end in done:
            expected.append((env_index, start, end))
            start = end + 1
    assert len(expected) == episodes.shape[0]
    # episodes come out by batch, then by env: match each one to the rollout by its first observation
    for row in range(batch.shape[0]):
        length = int(batch["collector", "mask"][row].sum())
        matches = [
            (e, s, end)
            for e, s, end in expected
            if end - s + 1 == length
            and torch.equal(rollout["agents", "observation"][e, s], batch["agents", "observation"][row, 0])
        ]
        assert len(matches) == 1, row
        e, s, end = matches[0]
        for key in (
            ("agents", "observation"),
            ("agents", "action_mask"),
            ("agents", "action"),
            "state",
            "is_init",
        ):
            assert torch.equal(batch[key][row, :length], rollout[key][e, s : end + 1]), key
        for key in (
            ("next", "reward"),
            ("next", "terminated"),
            ("next", "agents", "observation"),
            ("next", "battle_won"),
        ):
            assert torch.equal(batch[key][row, :length], rollout[key][e, s : end + 1]), key
        assert not batch["collector", "mask"][row, length:].any()
        assert batch["is_init"][row, 0] and not batch["next", "is_init"][row].any()


def test_unseen_starts_are_dropped_and_overlong_episodes_raise():
    env = TransformedEnv(CheckersEnv(num_envs=1, seed=0, max_steps=5), InitTracker())
    layout = EpisodeLayout.from_env(env, max_steps=5)
    rollout = env.rollout(12, break_when_any_done=False)
    assembler = EpisodeAssembler(layout, num_envs=1)
    assert assembler.extend(rollout[:, 2:]).shape[0] == 1  # the first, headless episode is dropped
    assert assembler.pending == [2]
    short = EpisodeAssembler(EpisodeLayout.from_env(env, max_steps=3), num_envs=1)
    with pytest.raises(ValueError, match="max_steps"):
        short.extend(rollout)
    with pytest.raises(ValueError, match="num_envs"):
        EpisodeAssembler(layout, num_envs=2).extend(rollout)


def test_buffer_samples_trimmed_padded_batches_and_survives_a_checkpoint(tmp_path):
    env = _battles(num_envs=4)
    layout = EpisodeLayout.from_env(env, max_steps=env.base_env.episode_limit)
    episodes = EpisodeAssembler(layout, num_envs=4).extend(
        env.rollout(60, env.base_env.rand_action, break_when_any_done=False)
    )
    buffer = EpisodeReplayBuffer(layout, capacity=8, batch_size=5)
    buffer.extend(episodes)
    assert len(buffer) == min(8, episodes.shape[0])
    batch = buffer.sample()
    lengths = batch["collector", "mask"].sum(-1)
    assert batch.shape == (5, int(lengths.max()))  # trimmed to the longest sampled episode
    assert torch.equal(batch["agents", "observation"][:, 1:], batch["next", "agents", "observation"][:, :-1])
    full = EpisodeReplayBuffer(layout, capacity=8, batch_size=5, trim=False)
    full.extend(episodes)
    assert full.sample().shape == (5, layout.max_steps)
    save_checkpoint(tmp_path / "ckpt.pt", buffer=buffer)
    restored = EpisodeReplayBuffer(layout, capacity=8, batch_size=5)
    load_checkpoint(tmp_path / "ckpt.pt", buffer=restored)
    assert len(restored) == len(buffer)
    stats = episode_statistics(episodes)
    assert stats["return"].shape == stats["length"].shape == stats["won"].shape == (episodes.shape[0],)


def test_layout_names_a_missing_entry():
    layout = EpisodeLayout(("obs",), ("action",), ("reward",), max_steps=3)
    steps = TensorDict(
        {"obs": torch.zeros(2), "action": torch.zeros(2), "next": {"obs": torch.zeros(2)}}, [2]
    )
    with pytest.raises(KeyError, match="reward"):
        layout.compact(steps)


def test_greedy_evaluation_counts_exactly_the_requested_episodes():
    env = TransformedEnv(CheckersEnv(num_envs=3, seed=0, max_steps=4), InitTracker())

    def stop(td):
        td["agents", "action"] = torch.zeros(3, 2, dtype=torch.int64)
        return td

    stats = evaluate_greedy(env, stop, num_episodes=5)
    assert stats["episode_length"] == 4.0
    assert stats["return"] == pytest.approx(-0.04)
    assert "win_rate" not in stats  # Checkers has no battles
    battle_env = _battles(num_envs=4)
    battles = evaluate_greedy(battle_env, battle_env.base_env.rand_action, num_episodes=6)
    assert 0.0 <= battles["win_rate"] <= 1.0


def test_buffer_state_holds_the_stored_episodes_only_and_restores_exactly():
    layout = EpisodeLayout(("obs",), ("action",), ("reward",), max_steps=4)
    steps = TensorDict(
        {
            "obs": torch.arange(3.0),
            "action": torch.zeros(3),
            "next": {"obs": torch.arange(1.0, 4.0), "reward": torch.ones(3)},
        },
        [3],
    )
    for stored in (3, 13):  # part-filled, and wrapped around a 10-episode capacity
        buffer = EpisodeReplayBuffer(layout, 10, batch_size=2)
        for i in range(stored):
            buffer.extend(torch.stack([layout.compact(steps * (i + 1))]))
        state = buffer.state_dict()
        assert all(rows["shape"][0] == min(stored, 10) for rows in state["_storage"]["_storage"].values())
        restored = EpisodeReplayBuffer(layout, 10, batch_size=2)
        restored.load_state_dict(state)
        assert len(restored) == len(buffer)
        for extra in (None, torch.stack([layout.compact(steps * 50)])):
            buffer.extend(extra)
            restored.extend(extra)
            torch.manual_seed(stored)
            expected = buffer.sample()
            torch.manual_seed(stored)
            assert (restored.sample() == expected).all()
    empty = EpisodeReplayBuffer(layout, 10, batch_size=2)
    empty.load_state_dict(EpisodeReplayBuffer(layout, 10, batch_size=2).state_dict())
    assert len(empty) == 0
