"""bench.microbattle_scripted: a scripted focus-fire policy on MicroBattle maps."""

from __future__ import annotations

import pytest
import torch

from bench import microbattle_scripted


@pytest.fixture(scope="module")
def bench():
    return microbattle_scripted


def test_focus_fire_only_takes_legal_actions_and_ends_every_battle(bench):
    from torchrl_statebelief.envs.microbattle import MicroBattleEnv

    env = MicroBattleEnv("5m_vs_6m", num_envs=16, seed=0)
    td = env.reset()
    for _ in range(5):
        action = bench.focus_fire(env, td["agents", "action_mask"])
        assert td["agents", "action_mask"].gather(-1, action[..., None]).all()
        td["agents", "action"] = action
        td = env.step(td)["next"]
    summary = bench.run("5m_vs_6m", 16, 0)
    assert summary["all_ended"] and summary["length_mean"] <= env.episode_limit


def test_focus_fire_wins_the_even_map_and_loses_the_uneven_one(bench):
    """Regression numbers (64 battles, seed 0): 3 vs 3 mostly won; 5 vs 6 never, ~3 enemies left
    (Lanchester)."""
    torch.manual_seed(0)
    even, uneven = bench.run("3m", 64, 0), bench.run("5m_vs_6m", 64, 0)
    assert 0.5 < even["win_rate"] < 0.8 and even["enemies_left"] < 1.0
    assert uneven["win_rate"] == 0.0 and 2.5 < uneven["enemies_left"] < 3.6 and uneven["allies_left"] == 0.0
    no_jitter = bench.run("5m_vs_6m", 8, 0, spawn_jitter=0.0)
    assert no_jitter["enemies_left"] == pytest.approx(1.0)  # every battle alike: one enemy survives


def test_rows_name_the_enemy_ai(bench):
    row = bench.run("5m_vs_6m", 8, 0, enemy_ai="smax")
    assert row["enemy_ai"] == "smax" and row["all_ended"]
