"""SMAXEnv (the ``smax`` extra): TorchRL specs, MicroBattleEnv's keys, seeds, partial resets and steps, the
outcome flags, the last actions in the state, checkpoints, bad input, and the LAN trainer on it."""

from __future__ import annotations

import pytest
import torch
from conftest import compose_config
from tensordict import TensorDict

pytest.importorskip("jaxmarl")

from torchrl_statebelief import keys
from torchrl_statebelief.envs.microbattle import MicroBattleEnv
from torchrl_statebelief.envs.smax import STOP_ACTION, SMAXEnv, smax_maps


@pytest.fixture(scope="module")
def env3m():
    return SMAXEnv("3m", num_envs=4, seed=0)


def _stop(env: SMAXEnv) -> TensorDict:
    action = torch.full((env.batch_size[0], env.n_agents), STOP_ACTION)
    return TensorDict(
        {keys.AGENTS: TensorDict({"action": action}, [env.batch_size[0], env.n_agents])}, env.batch_size
    )


@pytest.mark.parametrize("map_name", ["3m", "2s3z"])
def test_specs_hold_and_sizes_follow_the_map(map_name):
    from torchrl.envs.utils import check_env_specs

    env = SMAXEnv(map_name, num_envs=3, seed=0)
    check_env_specs(env, seed=0)
    n_enemies = {"3m": 3, "2s3z": 5}[map_name]
    assert env.n_actions == 5 + n_enemies and env.episode_limit == 100
    assert env.compile_seconds > 0
    td = env.reset()
    assert td[keys.STATE].shape == (3, env.state_dim) and td[keys.AGENT_OBSERVATION].shape == (
        3,
        env.n_agents,
        env.obs_dim,
    )


def test_keys_and_spec_types_match_microbattle(env3m):
    micro = MicroBattleEnv("3m", num_envs=4, seed=0)

    def layout(spec):
        leaves = spec.keys(include_nested=True, leaves_only=True)
        return {
            key: (type(spec[key]).__name__, spec[key].dtype)
            for key in leaves
            if key != keys.LEGACY_BATTLE_WON
        }

    for name in ("full_observation_spec", "full_action_spec", "full_reward_spec", "full_done_spec"):
        assert layout(getattr(env3m, name)) == layout(getattr(micro, name)), name
    assert env3m.group_map == micro.group_map


def test_same_seed_same_battles_other_seed_others():
    first, second = SMAXEnv("3m", num_envs=3, seed=7), SMAXEnv("3m", num_envs=3, seed=7)
    same = first.rollout(40, break_when_any_done=False)
    again = second.rollout(40, break_when_any_done=False)
    assert all(torch.equal(same[k], again[k]) for k in same.keys(include_nested=True, leaves_only=True))
    second.set_seed(8)
    assert not torch.equal(same[keys.STATE], second.rollout(40, break_when_any_done=False)[keys.STATE])


def test_partial_reset_and_partial_step_leave_the_other_battles_alone(env3m):
    env3m.set_seed(1)
    td = env3m.reset()
    for _ in range(3):
        td = env3m.step(env3m.rand_action(td))["next"]
    before = td[keys.STATE].clone()
    kept = torch.tensor([False, True, True, False])
    td.set("_reset", ~kept.unsqueeze(-1))
    reset = env3m.reset(td)
    assert torch.equal(reset[keys.STATE][kept], before[kept])
    assert not torch.equal(reset[keys.STATE][~kept], before[~kept])
    assert (reset[keys.STATE][~kept][:, -env3m.n_agents * env3m.n_actions :] == 0).all()  # no last action yet
    step = env3m.rand_action(reset.clone())
    step.set("_step", kept.unsqueeze(-1))
    out = env3m.step(step)["next"]
    assert (
        torch.equal(out[keys.STATE][~kept], reset[keys.STATE][~kept]) and (out[keys.REWARD][~kept] == 0).all()
    )
    assert not torch.equal(out[keys.STATE][kept], reset[keys.STATE][kept])


def test_the_state_ends_with_the_last_actions_one_hot(env3m):
    td = env3m.reset()
    td = env3m.rand_action(td)
    out = env3m.step(td)["next"]
    last = out[keys.STATE][:, -env3m.n_agents * env3m.n_actions :].reshape(4, env3m.n_agents, env3m.n_actions)
    assert torch.equal(last.argmax(-1), td[keys.AGENT_ACTION]) and torch.equal(last.sum(-1), torch.ones(4, 3))


@pytest.mark.parametrize("truncation", [False, True])
def test_a_time_out_ends_the_battle_as_a_defeat(truncation):
    env = SMAXEnv("3m", num_envs=2, seed=0, max_steps=5, timeout_is_truncation=truncation)
    env.reset()
    for step in range(5):
        out = env.step(_stop(env))["next"]
        assert bool(out[keys.DONE].all()) == (step == 4)
    assert bool(out[keys.TRUNCATED].all()) == truncation and bool(out[keys.TERMINATED].all()) != truncation
    assert not out[keys.BATTLE_WON].any()


def test_won_battles_have_no_enemy_left_and_returns_stay_in_scale():
    env = SMAXEnv("3m", num_envs=32, seed=3, reward_scale=10.0)
    rollout = env.rollout(300, break_when_any_done=False)
    done = rollout["next", keys.DONE].squeeze(-1)
    won = rollout["next", keys.BATTLE_WON].squeeze(-1)
    assert bool(done.any()) and not bool((won & ~done).any())
    returns = rollout["next", keys.REWARD].squeeze(-1).cumsum(-1)
    assert float(rollout["next", keys.REWARD].min()) >= 0 and float(returns[:, -1].max()) <= 20.0 * 4


def test_a_checkpoint_resumes_the_battles_step_for_step():
    env = SMAXEnv("3m", num_envs=3, seed=5)
    td = env.reset()
    for _ in range(4):
        td = env.step_and_maybe_reset(env.rand_action(td))[1]
    saved = env.state_dict()
    resumed = SMAXEnv("3m", num_envs=3, seed=99)
    resumed.load_state_dict(saved)
    td_resumed = td.clone()
    for _ in range(30):
        out, td = env.step_and_maybe_reset(env.rand_action(td))
        out_resumed, td_resumed = resumed.step_and_maybe_reset(resumed.rand_action(td_resumed))
        assert torch.equal(out["next", keys.STATE], out_resumed["next", keys.STATE])
    with pytest.raises(ValueError, match="num_envs"):
        SMAXEnv("3m", num_envs=2, seed=0).load_state_dict(saved)


def test_illegal_actions_are_named_or_replaced_with_stop(env3m):
    td = env3m.reset()
    td.set(keys.AGENT_ACTION, torch.full((4, 3), 7))  # attack enemy 2: out of range at the start
    with pytest.raises(ValueError, match=r"SMAXEnv\(3m\): action 7 of agent 0 in battle 0 is not available"):
        env3m.step(td)
    lenient = SMAXEnv("3m", num_envs=4, seed=0, strict_actions=False)
    td = lenient.reset()
    td.set(keys.AGENT_ACTION, torch.full((4, 3), 7))
    lenient.step(td)  # stop instead


def test_bad_arguments_are_refused():
    with pytest.raises(ValueError, match="unknown map 'nine_marines'.*3m"):
        SMAXEnv("nine_marines")
    with pytest.raises(ValueError, match="num_envs"):
        SMAXEnv("3m", num_envs=0)
    with pytest.raises(ValueError, match="reward_scale"):
        SMAXEnv("3m", reward_scale=0.0)
    assert {"3m", "5m_vs_6m", "3s5z_vs_3s6z", "6h_vs_8z"} <= set(smax_maps())


@pytest.mark.parametrize("algorithm", ["lan", "qmix", "qplex"])
def test_the_lan_trainer_runs_on_smax(tmp_path, algorithm):
    from torchrl_statebelief.recipes import lan

    cfg = compose_config("lan_smac_like", "preset=smoke", "env=smax", f"algorithm={algorithm}")
    summary = lan.train(cfg, tmp_path)
    assert summary["env"] == "smax" and summary["frames"] >= 320 and summary["updates"] > 0
    assert 0.0 <= summary["final_win_rate"] <= 1.0


def test_the_normalized_state_is_smaxs_world_state_rescaled():
    raw, scaled = (
        SMAXEnv("2s3z", num_envs=4, seed=2),
        SMAXEnv("2s3z", num_envs=4, seed=2, normalize_state=True),
    )
    td_raw, td_scaled = raw.reset(), scaled.reset()
    for _ in range(6):
        td_raw = raw.step_and_maybe_reset(raw.rand_action(td_raw))[1]
        td_scaled = scaled.step_and_maybe_reset(scaled.rand_action(td_scaled))[1]
    units = raw.n_agents + raw.n_enemies
    world = units * 10  # per unit: health, x, y, cooldown, 6 type bits
    a, b = (
        td_raw[keys.STATE][:, :world].view(4, units, 10),
        td_scaled[keys.STATE][:, :world].view(4, units, 10),
    )
    alive = a[..., 0] > 0
    assert torch.equal(alive, b[..., 0] > 0) and torch.allclose(a[..., 0], b[..., 0])
    assert torch.allclose((b[..., 1:3] * 16 + 16)[alive], a[..., 1:3][alive], atol=1e-5)
    cooldowns = torch.tensor([0.61, 1.07, 1.87, 0.86, 0.5, 0.59])[a[..., 4:].argmax(-1)]
    assert torch.allclose(b[..., 3][alive], (a[..., 3].clamp_min(0) / cooldowns)[alive], atol=1e-5)
    assert float(b[..., :3].abs().max()) <= 1.0 + 1e-6 and float(a.abs().max()) > 2.0
    assert 0.0 <= float(b[..., 3].min()) and float(b[..., 3].max()) <= 1.25  # cooldowns up to +2/16 s
    for env, td in ((raw, td_raw), (scaled, td_scaled)):  # the allies' blocks, health first
        assert env.agent_state_index.tolist() == [
            list(range(10 * i, 10 * i + 10)) for i in range(env.n_agents)
        ]
        assert torch.equal(td[keys.STATE][:, env.agent_state_index[:, 0]], b[:, : env.n_agents, 0])
