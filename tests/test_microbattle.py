"""MicroBattleEnv: specs, determinism, batching, unit mechanics against hand-computed numbers,
action-mask rules, episode bounds and rewards, strict actions, the registry, the docs."""

from __future__ import annotations

import math
import re

import pytest
import torch
from conftest import REPO_ROOT
from tensordict import TensorDict
from torchrl.envs.utils import check_env_specs

from torchrl_statebelief import keys
from torchrl_statebelief.envs.microbattle import (
    MAPS,
    UNIT_TYPES,
    MapSpec,
    MicroBattleEnv,
    available_maps,
    get_map,
    random_legal_actions,
    register_map,
)

TABLE_3_1 = {
    "2s3z": ({"stalker": 2, "zealot": 3}, {"stalker": 2, "zealot": 3}),
    "3s5z": ({"stalker": 3, "zealot": 5}, {"stalker": 3, "zealot": 5}),
    "1c3s5z": ({"colossus": 1, "stalker": 3, "zealot": 5}, {"colossus": 1, "stalker": 3, "zealot": 5}),
    "5m_vs_6m": ({"marine": 5}, {"marine": 6}),
    "10m_vs_11m": ({"marine": 10}, {"marine": 11}),
    "27m_vs_30m": ({"marine": 27}, {"marine": 30}),
    "3s5z_vs_3s6z": ({"stalker": 3, "zealot": 5}, {"stalker": 3, "zealot": 6}),
    "MMM2": ({"medivac": 1, "marauder": 2, "marine": 7}, {"medivac": 1, "marauder": 3, "marine": 8}),
    "2s_vs_1sc": ({"stalker": 2}, {"spine_crawler": 1}),
    "3s_vs_5z": ({"stalker": 3}, {"zealot": 5}),
    "6h_vs_8z": ({"hydralisk": 6}, {"zealot": 8}),
    "bane_vs_bane": ({"zergling": 20, "baneling": 4}, {"zergling": 20, "baneling": 4}),
    "2c_vs_64zg": ({"colossus": 2}, {"zergling": 64}),
    "corridor": ({"zealot": 6}, {"zergling": 24}),
}
SMAC_LIMITS = {
    "3m": 60,
    "8m": 120,
    "2s3z": 120,
    "3s5z": 150,
    "1c3s5z": 180,
    "5m_vs_6m": 70,
    "10m_vs_11m": 150,
    "27m_vs_30m": 180,
    "3s5z_vs_3s6z": 170,
    "MMM2": 180,
    "2s_vs_1sc": 300,
    "3s_vs_5z": 250,
    "6h_vs_8z": 150,
    "bane_vs_bane": 200,
    "2c_vs_64zg": 400,
    "corridor": 400,
}
BUILTIN = list(SMAC_LIMITS)


@pytest.fixture(autouse=True, scope="module")
def one_torch_thread():
    """The env is op-overhead bound at these sizes; intra-op threads only cost (a lot, on busy cores)."""
    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(previous)


# ---------------------------------------------------------------------------- helpers
def arena(allies, enemies, **fields) -> MicroBattleEnv:
    """A one-battle env of a custom map, no spawn jitter, no collisions (exact hand computations)."""
    fields.setdefault("episode_limit", 100)
    fields.setdefault("collisions", False)
    spec = MapSpec(allies=allies, enemies=enemies, spawn_jitter=0.0, **fields)
    return MicroBattleEnv(spec, num_envs=1, seed=0)


def place(env: MicroBattleEnv, positions, **values) -> TensorDict:
    """Puts the units of battle 0 at ``positions``; ``values`` sets per-unit state (hp, shield, ...)."""
    env.reset()
    state = env.get_battle_state()
    pos = torch.tensor(positions, dtype=torch.float32)
    state["x"], state["y"] = pos[None, :, 0], pos[None, :, 1]
    for name, value in values.items():
        state[name] = torch.tensor([value], dtype=state[name].dtype)
    na = env.n_agents
    state["low"] = state["hp"][:, na:] + state["shield"][:, na:]
    return env.set_battle_state(state)


def act(env: MicroBattleEnv, *actions: int) -> TensorDict:
    """Steps battle 0 with the given agents' actions; returns the ``"next"`` tensordict."""
    action = torch.tensor([list(actions)], dtype=torch.long)
    td = TensorDict({keys.AGENTS: TensorDict({"action": action}, [1, env.n_agents])}, [1])
    return env.step(td)["next"]


def unit_state(env: MicroBattleEnv, name: str) -> list[float]:
    return [round(v, 4) for v in env.get_battle_state()[name][0].tolist()]


def episodes(rollout: TensorDict):
    """(battle, start, end) of every finished episode of a rollout ``[B, T]``."""
    done = rollout["next", keys.DONE][..., 0]
    for b in range(done.shape[0]):
        start = 0
        for end in done[b].nonzero().squeeze(-1).tolist():
            yield b, start, end
            start = end + 1


def focus_fire(env: MicroBattleEnv):
    """Scripted policy: every agent attacks the attackable enemy of least hp + shield, else moves east."""
    width = env._tables.state_unit_dim
    n_units = env.n_agents + env.n_enemies

    def policy(td):
        mask = td[keys.AGENT_ACTION_MASK]
        units = td[keys.STATE][:, : n_units * width].view(mask.shape[0], n_units, width)
        enemy_ehp = units[:, env.n_agents :, 0] + units[:, env.n_agents :, 1]
        attack = mask[..., 6 : 6 + env.n_enemies]
        best = torch.where(attack, -enemy_ehp.unsqueeze(1), -math.inf).argmax(-1) + 6
        approach = torch.where(mask[..., 4], 4, torch.where(mask[..., 1], 1, 0))
        td.set(keys.AGENT_ACTION, torch.where(attack.any(-1), best, approach))
        return td

    return policy


# ---------------------------------------------------------------------------- registry and specs
def test_registry_holds_table_3_1_and_3m_8m_with_smac_limits():
    assert set(BUILTIN) <= set(available_maps())
    for name, (allies, enemies) in TABLE_3_1.items():
        spec = get_map(name)
        assert {u: spec.ally_units.count(u) for u in set(spec.ally_units)} == allies, name
        assert {u: spec.enemy_units.count(u) for u in set(spec.enemy_units)} == enemies, name
    for name, limit in SMAC_LIMITS.items():
        assert MAPS[name].episode_limit == limit
    assert get_map("MMM2").n_actions == 6 + 12  # medivacs: attack/heal slots span max(n_enemies, n_allies)
    assert get_map("3s_vs_5z").n_actions == 6 + 5
    assert get_map("corridor").walls  # a terrain map


def test_unknown_map_and_bad_override_and_register():
    with pytest.raises(ValueError, match="known maps: .*3m.*corridor"):
        MicroBattleEnv("4m")
    with pytest.raises(TypeError, match="episode_limt"):
        MicroBattleEnv("3m", episode_limt=5)
    with pytest.raises(ValueError, match="unknown unit type"):
        MapSpec(allies=(("ultralisk", 1),), enemies=(("marine", 1),), episode_limit=10)
    with pytest.raises(ValueError, match="within reach of the wall"):
        MapSpec(allies=(("marine", 1),), enemies=(("marine", 1),), episode_limit=10, walls=((8, 15, 10, 17),))
    with pytest.raises(ValueError, match="already registered"):
        register_map("3m", get_map("3m"))
    assert MicroBattleEnv("3m", episode_limit=7).episode_limit == 7


@pytest.mark.parametrize("map_name", BUILTIN)
def test_check_env_specs_every_map(map_name):
    env = MicroBattleEnv(map_name, num_envs=2, seed=0)
    check_env_specs(env)
    td = env.reset()
    n, a = env.n_agents, env.n_actions
    assert td[keys.AGENT_OBSERVATION].shape == (2, n, env.obs_dim)
    assert td[keys.AGENT_OBSERVATION].dtype == torch.float32
    assert td[keys.AGENT_ACTION_MASK].shape == (2, n, a) and td[keys.AGENT_ACTION_MASK].dtype == torch.bool
    assert td[keys.STATE].shape == (2, env.state_dim)
    assert env.full_action_spec[keys.AGENT_ACTION].n == a
    out = env.rand_step(td)
    for key in (keys.REWARD, keys.DONE, keys.TERMINATED, keys.TRUNCATED, keys.BATTLE_WON):
        assert out["next", key].shape == (2, 1)
    assert out["next", keys.REWARD].dtype == torch.float32


def test_state_without_last_action_and_layout_sizes():
    env = MicroBattleEnv("3m", num_envs=1, seed=0, state_last_action=False)
    assert env.state_dim == 6 * (5 + 1)
    with_actions = MicroBattleEnv("3m", num_envs=1, seed=0)
    assert with_actions.state_dim == 6 * 6 + 3 * 9
    assert with_actions.obs_dim == 4 + 5 * (7 + 1) + 2 + 1
    td = with_actions.reset()
    assert not td[keys.STATE][0, 36:].any()  # no previous action yet: zeros, as in SMAC
    td = with_actions.step(td.set(keys.AGENT_ACTION, torch.tensor([[1, 2, 4]])))["next"]
    assert td[keys.STATE][0, 36:].view(3, 9).argmax(-1).tolist() == [1, 2, 4]
    assert td[keys.STATE][0, 36:].sum() == 3
    index = with_actions.agent_state_index  # each ally's block: health, shield, cooldown, x, y, type
    assert index.tolist() == [list(range(6 * i, 6 * i + 6)) for i in range(3)]
    for _ in range(30):
        td = with_actions.step_and_maybe_reset(with_actions.rand_action(td))[1]
    own_health = td["agents", "observation"][0, :, -3]  # own features: health, shield, type
    assert torch.equal(td[keys.STATE][0, index[:, 0]], own_health) and own_health.unique().numel() > 1


# ---------------------------------------------------------------------------- determinism and batching
def test_same_seed_same_rollout_and_other_seed_differs():
    first = MicroBattleEnv("3m", num_envs=3, seed=11).rollout(60, break_when_any_done=False)
    second = MicroBattleEnv("3m", num_envs=3, seed=11).rollout(60, break_when_any_done=False)
    assert (first == second).all()
    assert first["next", keys.DONE].any()  # the comparison spans an auto-reset
    other = MicroBattleEnv("3m", num_envs=3, seed=12).rollout(60, break_when_any_done=False)
    assert not torch.equal(first[keys.STATE], other[keys.STATE])


@pytest.mark.parametrize("map_name", ["MMM2", "bane_vs_bane", "corridor", "1c3s5z"])
def test_batched_step_equals_each_battle_alone(map_name):
    batch = MicroBattleEnv(map_name, num_envs=4, seed=3)
    batch.reset()
    start = batch.get_battle_state()
    singles = []
    for b in range(4):
        single = MicroBattleEnv(map_name, num_envs=1, seed=100 + b)
        single.reset()
        single.set_battle_state(start[b : b + 1])
        singles.append(single)
    generator = torch.Generator().manual_seed(0)
    for _ in range(30):
        mask = batch.observe()[keys.AGENT_ACTION_MASK]
        action = random_legal_actions(mask, generator)
        td = TensorDict({keys.AGENTS: TensorDict({"action": action}, [4, batch.n_agents])}, [4])
        out = batch.step(td)["next"]
        for b, single in enumerate(singles):
            td1 = TensorDict(
                {keys.AGENTS: TensorDict({"action": action[b : b + 1]}, [1, batch.n_agents])}, [1]
            )
            out1 = single.step(td1)["next"]
            for key in (keys.AGENT_ACTION_MASK, keys.DONE, keys.TERMINATED, keys.BATTLE_WON):
                assert torch.equal(out[key][b : b + 1], out1[key]), key
            for key in (keys.AGENT_OBSERVATION, keys.STATE, keys.REWARD):
                torch.testing.assert_close(out[key][b : b + 1], out1[key], rtol=1e-6, atol=1e-6)
    final = batch.get_battle_state()
    for b, single in enumerate(singles):
        torch.testing.assert_close(final["hp"][b : b + 1], single.get_battle_state()["hp"])


# ---------------------------------------------------------------------------- unit mechanics (hand-computed)
def test_cooldown_gating_and_armor_marine_vs_marauder():
    # marine 9 dmg, cooldown 0.61 s: ready again after ceil(0.61 / 0.125) = 5 ticks -> fires at ticks
    # 0, 5, 10, 15, 20 (4 ticks per step: steps 0, 1, 2, 3, 5); marauder armor 1 -> 8 per hit.
    # marauder 10 dmg (no bonus: marines are light), cooldown 1.07 s -> 9 ticks: ticks 0, 9, 18.
    env = arena((("marine", 1),), (("marauder", 1),))
    place(env, [(10.0, 16.0), (14.0, 16.0)])
    enemy_hp, marine_hp, rewards = [], [], []
    for _ in range(6):
        out = act(env, 6)
        hp = unit_state(env, "hp")
        marine_hp.append(hp[0])
        enemy_hp.append(hp[1])
        rewards.append(out[keys.REWARD].item())
    assert enemy_hp == [117, 109, 101, 93, 93, 85]
    assert marine_hp == [35, 35, 25, 25, 15, 15]
    scale = (125 + 10 + 200) / 20  # SMAC normalisation: max return 20
    assert rewards == pytest.approx([8 / scale] * 4 + [0.0, 8 / scale])


def test_shields_absorb_first_then_armor_and_bonus_vs_armored():
    # marauder vs stalker (armored): 10 + 10 bonus = 20 raw on shields, 20 - 1 armor on hit points;
    # marauder fires at ticks 0, 9, 18, 27, 36 -> steps 0, 2, 4, 6, 9.
    # stalker vs marauder (armored): 13 + 5 - 1 armor = 17 every 15 ticks (1.87 s): steps 0, 3, 7, 11.
    env = arena((("marauder", 1),), (("stalker", 1),))
    place(env, [(10.0, 16.0), (14.0, 16.0)])
    shield, hp, ally = [], [], []
    for _ in range(12):
        act(env, 6)
        shield.append(unit_state(env, "shield")[1])
        hp.append(unit_state(env, "hp")[1])
        ally.append(unit_state(env, "hp")[0])
    assert shield == [60, 60, 40, 40, 20, 20, 0, 0, 0, 0, 0, 0]
    assert hp == [80] * 9 + [61, 61, 42]
    assert ally == [108, 108, 108, 91, 91, 91, 91, 74, 74, 74, 74, 57]
    # a hit that breaks the shield: 5 absorbed, the 15 left lose the armor once
    place(env, [(10.0, 16.0), (14.0, 16.0)], shield=[0.0, 5.0])
    act(env, 6)
    assert unit_state(env, "shield")[1] == 0 and unit_state(env, "hp")[1] == 80 - 14


def test_shield_regeneration_after_delay():
    # 2.8 shields/s (0.35 per 0.125 s tick) once 10 game s = 7.142857 s passed without damage: the
    # first regenerating tick is the 58th (58 * 0.125 = 7.25 >= 7.1429 > 57 * 0.125).
    env = arena((("zealot", 1),), (("spine_crawler", 1),))
    place(env, [(5.0, 16.0), (28.0, 16.0)], shield=[30.0, 0.0], since_damage=[0.0, 0.0])
    for _ in range(14):  # 56 ticks
        act(env, 1)
    assert unit_state(env, "shield")[0] == 30.0
    for _ in range(6):  # ticks 57..80: 23 regenerating ticks
        act(env, 1)
    assert unit_state(env, "shield")[0] == pytest.approx(30.0 + 23 * 0.35, abs=1e-4)
    assert unit_state(env, "hp")[0] == 100.0  # hit points never regenerate


def test_attack_range_sight_and_mask_of_dead_targets():
    env = arena((("marine", 2),), (("marine", 2),))
    # enemy 0 exactly at range 5, enemy 1 just beyond; ally 1 far away (sight 9)
    td = place(env, [(10.0, 16.0), (10.0, 4.0), (15.0, 16.0), (15.01, 16.0)])
    mask = td[keys.AGENT_ACTION_MASK][0]
    assert mask[0].tolist() == [False, True, True, True, True, True, True, False]
    assert not mask[1, 6:].any()
    obs = td[keys.AGENT_OBSERVATION][0, 0]
    width = 7 + 1
    enemy0 = obs[4 : 4 + width].tolist()
    assert enemy0[:5] == pytest.approx([1.0, 1.0, 5 / 9, 5 / 9, 0.0])  # visible, attackable, dist, dx, dy
    assert enemy0[5:] == [1.0, 0.0, 1.0]  # hp, shield, type one-hot
    ally1 = obs[4 + 2 * width : 4 + 3 * width]
    assert not ally1.any()  # 12 away: outside the sight range 9
    # a dead enemy cannot be attacked and is not observed
    td = place(env, [(10.0, 16.0), (10.0, 4.0), (15.0, 16.0), (14.0, 16.0)], hp=[45.0, 45.0, 45.0, 0.0])
    assert td[keys.AGENT_ACTION_MASK][0, 0].tolist()[6:] == [True, False]
    assert not td[keys.AGENT_OBSERVATION][0, 0, 4 + width : 4 + 2 * width].any()


def test_dead_agents_see_zeros_and_may_only_noop_and_death_at_zero_hp():
    env = arena((("marine", 2),), (("marine", 1),))
    td = place(env, [(10.0, 16.0), (10.0, 17.0), (14.0, 16.0)], hp=[45.0, 0.0, 9.0])
    mask = td[keys.AGENT_ACTION_MASK][0]
    assert mask[1].tolist() == [True] + [False] * (env.n_actions - 1)
    assert not td[keys.AGENT_OBSERVATION][0, 1].any()
    units = td[keys.STATE][0, : 3 * 6].view(3, 6)
    assert not units[1].any()  # dead units are zeros in the state
    out = act(env, 6, 0)  # 9 damage on a 9-hp marine: dead at exactly 0 hp
    assert unit_state(env, "hp")[2] == 0.0
    assert out[keys.BATTLE_WON].item() and out[keys.TERMINATED].item() and not out[keys.TRUNCATED].item()
    scale = (45 + 10 + 200) / 20
    assert out[keys.REWARD].item() == pytest.approx((9 + 10 + 200) / scale)


def test_medivac_heals_biological_allies_in_range():
    # 12.6 hp/s: 1.575 per tick, 6.3 per env step, capped at the maximum
    env = arena((("marine", 1), ("medivac", 1)), (("spine_crawler", 1),))
    assert env.n_actions == 6 + 2
    td = place(env, [(10.0, 16.0), (12.0, 16.0), (28.0, 16.0)], hp=[20.0, 150.0, 300.0])
    mask = td[keys.AGENT_ACTION_MASK][0]
    assert mask[1].tolist()[6:] == [True, False]  # heal the marine; never itself
    assert mask[0].tolist()[6:] == [False, False]  # spine crawler out of range; slot 7 does not exist
    act(env, 1, 6)
    assert unit_state(env, "hp")[0] == pytest.approx(26.3, abs=1e-4)
    place(env, [(10.0, 16.0), (12.0, 16.0), (28.0, 16.0)], hp=[44.0, 150.0, 300.0])
    act(env, 1, 6)
    assert unit_state(env, "hp")[0] == 45.0
    td = place(env, [(10.0, 16.0), (14.5, 16.0), (28.0, 16.0)])
    assert not td[keys.AGENT_ACTION_MASK][0, 1, 6]  # 4.5 > heal range 4


def test_baneling_splash_and_suicide():
    # 16 + 19 vs light = 35 on every ground enemy within 2.2 of the baneling, which dies
    env = arena((("baneling", 1),), (("zergling", 3),))
    place(env, [(10.0, 16.0), (11.5, 16.0), (10.0, 18.1), (12.4, 16.0)])
    out = act(env, 6)
    assert unit_state(env, "hp") == [0.0, 0.0, 0.0, 35.0]
    scale = (3 * 35 + 3 * 10 + 200) / 20
    assert out[keys.REWARD].item() == pytest.approx((70 + 20) / scale)
    assert out[keys.TERMINATED].item() and not out[keys.BATTLE_WON].item()  # the allies are gone: a loss


def test_colossus_splash_around_the_target():
    # 20 + 10 vs light = 30 on every ground enemy within 1.4 of the target
    env = arena((("colossus", 1),), (("zergling", 3),))
    place(env, [(10.0, 16.0), (16.0, 16.0), (16.0, 17.3), (17.5, 16.0)])
    act(env, 6)
    assert unit_state(env, "hp")[1:] == [5.0, 5.0, 35.0]


def test_enemy_ai_moves_to_the_closest_ally_then_attacks():
    env = arena((("marine", 2),), (("zergling", 1),))
    place(env, [(10.0, 16.0), (10.0, 30.0), (20.0, 16.0)])
    act(env, 1, 1)
    x = unit_state(env, "x")[2]
    assert x == pytest.approx(20.0 - 4.13 * 0.5, abs=1e-4)  # towards the closer ally, at full speed
    place(env, [(10.0, 16.0), (10.0, 30.0), (11.5, 16.0)])
    act(env, 1, 1)
    assert unit_state(env, "hp")[0] == 45 - 5  # in range: bites (cooldown 0.5 s = 4 ticks: once)
    assert unit_state(env, "x")[2] == 11.5


def test_smax_ai_keeps_its_target_while_in_range():
    positions = [(10.0, 16.0), (10.0, 20.0), (14.0, 16.0)]  # ally A at 4 (in range), ally B at 5.66 (out)
    runs = {}
    for ai in ("closest", "smax"):
        env = arena((("marine", 2),), (("marine", 1),), enemy_ai=ai)
        place(env, positions)
        act(env, 1, 1)  # one shot at A, the closest in range
        assert unit_state(env, "hp")[:2] == [36.0, 45.0]
        state = env.get_battle_state()
        state["x"][0, 1], state["y"][0, 1] = 13.0, 17.0  # B now closer (1.41) while A stays in range
        env.set_battle_state(state)
        act(env, 1, 1)
        runs[ai] = unit_state(env, "hp")[:2]
    assert runs == {"closest": [36.0, 36.0], "smax": [27.0, 45.0]}


def test_smax_ai_without_allies_in_sight_heads_for_its_rotated_spawn_on_one_axis():
    for ai, expected in (("smax", (23.0 - 1.575, 20.0)), ("closest", None)):
        env = arena((("marine", 1),), (("marine", 1),), enemy_ai=ai)  # enemy spawn (23, 16): goal (9, 16)
        place(env, [(3.0, 16.0), (23.0, 20.0)])  # the ally is 20.4 away, out of sight 9
        act(env, 1)
        x, y = unit_state(env, "x")[1], unit_state(env, "y")[1]
        if expected is None:
            assert y < 20.0 - 0.2  # straight at the closest ally
        else:
            assert (x, y) == pytest.approx(expected)


def test_smax_ai_chases_a_random_ally_in_sight():
    battles = 400
    spec = MapSpec(
        allies=(("marine", 3),),
        enemies=(("marine", 1),),
        spawn_jitter=0.0,
        episode_limit=100,
        collisions=False,
        enemy_ai="smax",
    )
    moves = {}
    for seed in (0, 0, 1):
        env = MicroBattleEnv(spec, num_envs=battles, seed=seed)
        env.reset()
        state = env.get_battle_state()
        # A 7 north and B 6.5 south: in sight, out of range; C 10 east: out of sight
        for unit, (x, y) in enumerate([(16.0, 23.0), (16.0, 9.5), (26.0, 16.0), (16.0, 16.0)]):
            state["x"][:, unit], state["y"][:, unit] = x, y
        env.set_battle_state(state)
        td = TensorDict(
            {keys.AGENTS: TensorDict({"action": torch.ones(battles, 3, dtype=torch.long)}, [battles, 3])},
            [battles],
        )
        env.step(td)
        after = env.get_battle_state()
        moves.setdefault(seed, []).append((after["x"][:, 3].clone(), after["y"][:, 3].clone()))
    x, y = moves[0][0]
    assert torch.equal(x, torch.full_like(x, 16.0))  # never east, towards C
    north = torch.isclose(y, torch.tensor(16.0 + 1.575))
    assert bool((north | torch.isclose(y, torch.tensor(16.0 - 1.575))).all())
    assert 0.4 < north.float().mean().item() < 0.6
    assert torch.equal(y, moves[0][1][1])  # same seed, same draws
    assert not torch.equal(y, moves[1][0][1])


def test_smax_ai_draws_do_not_move_the_spawns_and_partial_resets_reset_its_memory():
    spawns = []
    for steps in (0, 3):
        env = MicroBattleEnv("5m_vs_6m", num_envs=4, seed=3, enemy_ai="smax")
        td = env.reset()
        for _ in range(steps):
            env.rand_action(td)
            td = env.step(td)["next"]
        env.reset()
        spawns.append(env.get_battle_state()["x"])
    assert torch.equal(*spawns)  # the AI's draws use their own generator
    env = MicroBattleEnv("5m_vs_6m", num_envs=4, seed=0, enemy_ai="smax")
    td = env.reset()
    for _ in range(6):
        td = env.step(env.rand_action(td))["next"]
    before = env.get_battle_state()
    assert bool((before["enemy_target"] >= 0).any())
    rows = torch.tensor([True, False, True, False])
    env.reset(TensorDict({"_reset": rows.unsqueeze(-1)}, [4]))
    after = env.get_battle_state()
    na = env.n_agents
    assert bool((after["enemy_target"][rows] == -1).all())
    torch.testing.assert_close(after["enemy_target"][~rows], before["enemy_target"][~rows])
    torch.testing.assert_close(
        after["enemy_goal_x"][rows], env.map_spec.map_size[0] - after["x"][rows][:, na:]
    )
    torch.testing.assert_close(
        after["enemy_goal_y"][rows], env.map_spec.map_size[1] - after["y"][rows][:, na:]
    )
    td = env.rand_action(env.observe())
    td["_step"] = ~rows
    env.step(td)
    stepped = env.get_battle_state()
    torch.testing.assert_close(stepped["enemy_target"][rows], after["enemy_target"][rows])  # not stepped


def test_smax_ai_needs_a_generator_and_is_a_known_name():
    env = arena((("marine", 1),), (("marine", 1),), enemy_ai="smax")
    with pytest.raises(ValueError, match="generator"):
        env._sim.step(torch.ones(1, 1, dtype=torch.long))
    with pytest.raises(ValueError, match="enemy_ai"):
        MapSpec(allies=(("marine", 1),), enemies=(("marine", 1),), episode_limit=10, enemy_ai="scripted")


def test_collisions_push_overlapping_ground_units_apart():
    # SMAX's push: each of two overlapping units moves half the overlap; static units do not move
    env = arena((("marine", 2), ("medivac", 1)), (("spine_crawler", 1),), collisions=True)
    place(env, [(10.0, 16.0), (10.2, 16.0), (10.1, 16.0), (28.0, 16.0)])
    act(env, 1, 1, 1)
    x = unit_state(env, "x")
    assert x[1] - x[0] == pytest.approx(0.375 + 0.375, abs=1e-5) and x[0] + x[1] == pytest.approx(
        20.2, abs=1e-5
    )
    assert x[2] == pytest.approx(10.1)  # the medivac flies over
    place(env, [(27.0, 16.0), (10.0, 16.0), (10.0, 20.0), (28.0, 16.0)])
    act(env, 1, 1, 1)
    assert unit_state(env, "x")[3] == 28.0 and unit_state(env, "x")[0] == pytest.approx(
        28.0 - 1.375, abs=1e-5
    )


def test_corridor_walls_block_ground_moves():
    env = arena(
        (("zealot", 1),), (("zergling", 1),), walls=((12.0, 0.0, 20.0, 14.0), (12.0, 18.0, 20.0, 32.0))
    )
    td = place(env, [(11.5, 10.0), (30.0, 30.0)])
    assert td[keys.AGENT_ACTION_MASK][0, 0, 4].item() is False  # east: into the wall
    for _ in range(3):
        act(env, 3)  # south along the wall
    assert unit_state(env, "x")[0] == 11.5 and unit_state(env, "y")[0] == pytest.approx(10.0 - 3 * 1.575)
    # the built-in AI walks into the wall, slides along it to the corridor and goes through
    place(env, [(5.0, 16.0), (25.0, 10.0)])
    for _ in range(12):
        act(env, 1)
        x, y = unit_state(env, "x")[1], unit_state(env, "y")[1]
        assert not (12 < x < 20 and not 14 <= y <= 18)
    assert x < 12


# ---------------------------------------------------------------------------- action mask rules
def reference_mask(env: MicroBattleEnv) -> torch.Tensor:
    """The mask rules, unit by unit, in plain Python."""
    spec = env.map_spec
    names = spec.ally_units + spec.enemy_units
    state = env.get_battle_state()
    na, ne, n_actions = env.n_agents, env.n_enemies, env.n_actions
    width, height = spec.map_size
    out = torch.zeros(env.batch_size[0], na, n_actions, dtype=torch.bool)
    for b in range(env.batch_size[0]):
        x, y, hp = state["x"][b].tolist(), state["y"][b].tolist(), state["hp"][b].tolist()
        for i in range(na):
            me = UNIT_TYPES[names[i]]
            if hp[i] <= 0:
                out[b, i, 0] = True
                continue
            out[b, i, 1] = True
            for d, (dx, dy) in enumerate(((0, 1), (0, -1), (1, 0), (-1, 0))):
                px = x[i] + dx * me.speed * spec.step_seconds
                py = y[i] + dy * me.speed * spec.step_seconds
                inside = any(x0 < px < x1 and y0 < py < y1 for x0, y0, x1, y1 in spec.walls) and not me.air
                out[b, i, 2 + d] = me.speed > 0 and 0 <= px <= width and 0 <= py <= height and not inside
            for k in range(n_actions - 6):
                j = k if me.is_healer else na + k
                if (me.is_healer and (k >= na or k == i)) or (not me.is_healer and k >= ne):
                    continue
                other = UNIT_TYPES[names[j]]
                allowed = me.can_heal(other) if me.is_healer else me.can_attack(other)
                close = math.hypot(x[j] - x[i], y[j] - y[i]) <= me.attack_range
                out[b, i, 6 + k] = allowed and hp[j] > 0 and close
    return out


@pytest.mark.parametrize("map_name", ["3m", "MMM2", "corridor", "2c_vs_64zg"])
def test_action_mask_follows_the_rules(map_name):
    env = MicroBattleEnv(map_name, num_envs=4, seed=5)
    td = env.reset()
    checked_attacks = 0
    for _ in range(60):
        assert torch.equal(td[keys.AGENT_ACTION_MASK], reference_mask(env))
        checked_attacks += int(td[keys.AGENT_ACTION_MASK][..., 6:].sum())
        _, td = env.step_and_maybe_reset(env.rand_action(td))
    assert checked_attacks > 0


# ---------------------------------------------------------------------------- episodes and rewards
@pytest.mark.parametrize("map_name", BUILTIN)
def test_random_battles_end_within_the_limit_with_return_in_0_20(map_name):
    env = MicroBattleEnv(map_name, num_envs=4, seed=1)
    limit = env.episode_limit
    rollout = env.rollout(limit, break_when_any_done=False)
    reward = rollout["next", keys.REWARD][..., 0]
    assert (reward >= 0).all()
    done = rollout["next", keys.DONE][..., 0]
    assert done.any(-1).all()  # every battle's first episode ended within the limit
    assert torch.equal(
        done, rollout["next", keys.TERMINATED][..., 0] | rollout["next", keys.TRUNCATED][..., 0]
    )
    assert not (rollout["next", keys.BATTLE_WON] & ~rollout["next", keys.TERMINATED]).any()
    for b, start, end in episodes(rollout):
        assert end - start + 1 <= limit
        assert reward[b, start : end + 1].sum() <= 20.0 + 1e-4
        if end + 1 < done.shape[1]:  # auto-reset: the next step starts a fresh battle
            assert not rollout[keys.AGENT_ACTION_MASK][b, end + 1, :, 0].any()


def test_timeout_is_a_defeat_terminated_or_truncated():
    def stop(td):  # stop when alive, no-op when dead
        return td.set(keys.AGENT_ACTION, td[keys.AGENT_ACTION_MASK][..., 1].long())

    env = MicroBattleEnv(
        "2s_vs_1sc", num_envs=2, seed=0, episode_limit=5
    )  # the spine crawler is out of reach
    rollout = env.rollout(5, stop)
    assert rollout["next", keys.DONE][:, -1].all() and not rollout["next", keys.DONE][:, :-1].any()
    assert rollout["next", keys.TERMINATED][:, -1].all() and not rollout["next", keys.TRUNCATED].any()
    assert not rollout["next", keys.BATTLE_WON].any()
    env = MicroBattleEnv("2s_vs_1sc", num_envs=2, seed=0, episode_limit=5, timeout_is_truncation=True)
    rollout = env.rollout(5, stop)
    assert rollout["next", keys.TRUNCATED][:, -1].all() and not rollout["next", keys.TERMINATED].any()


def test_focus_fire_on_3m_wins_with_return_20():
    env = MicroBattleEnv("3m", num_envs=16, seed=1)
    rollout = env.rollout(env.episode_limit, focus_fire(env), break_when_any_done=False)
    reward = rollout["next", keys.REWARD][..., 0]
    returns, wins = [], []
    for b, start, end in episodes(rollout):
        if start == 0:
            returns.append(float(reward[b, : end + 1].sum()))
            wins.append(bool(rollout["next", keys.BATTLE_WON][b, end]))
    assert sum(wins) >= 4
    for ret, won in zip(returns, wins, strict=True):
        assert ret <= 20.0 + 1e-4
        if won:
            assert ret == pytest.approx(20.0, abs=1e-3)


def test_healing_and_shield_regeneration_cannot_be_farmed():
    # only new lows of an enemy's hp + shield pay: a regenerated shield is not rewarded twice
    env = arena((("stalker", 1),), (("zealot", 1),))
    place(env, [(5.0, 16.0), (11.0, 16.0)], shield=[80.0, 10.0])
    first = act(env, 6)[keys.REWARD].item()  # 13 raw: 10 on the shield, 3 - 1 armor = 2 on hp
    scale = (150 + 10 + 200) / 20
    assert first == pytest.approx(12 / scale)
    state = env.get_battle_state()
    state["shield"][0, 1] = 50.0  # as if it had regenerated
    env.set_battle_state(state)
    later = [act(env, 6)[keys.REWARD].item() for _ in range(3)]  # the stalker fires again at tick 15
    assert unit_state(env, "shield")[1] == 37.0
    assert later == [0.0, 0.0, 0.0] and unit_state(env, "low")[0] == 98.0


# ---------------------------------------------------------------------------- actions
def test_strict_actions_names_battle_agent_and_action():
    env = MicroBattleEnv("3m", num_envs=4, seed=0)
    td = env.reset()
    action = td[keys.AGENT_ACTION_MASK][..., 1].long()  # stop everywhere
    action[2, 1] = 8  # attack enemy 2: out of range at spawn
    td.set(keys.AGENT_ACTION, action)
    with pytest.raises(ValueError, match=r"action 8 of agent 1 in battle 2 is not available"):
        env.step(td)
    action[2, 1] = 99
    with pytest.raises(ValueError, match=r"action 99 of agent 1 in battle 2"):
        env.step(td.set(keys.AGENT_ACTION, action))
    lenient = MicroBattleEnv("3m", num_envs=4, seed=0, strict_actions=False)
    td = lenient.reset()
    action = td[keys.AGENT_ACTION_MASK][..., 1].long()
    action[2, 1] = 8
    action[0, 0] = 0  # no-op for a living agent
    lenient.step(td.set(keys.AGENT_ACTION, action))
    assert lenient.get_battle_state()["last_action"][2, 1].item() == 1
    assert lenient.get_battle_state()["last_action"][0, 0].item() == 1


def test_partial_step_mask_leaves_other_battles_untouched():
    env = MicroBattleEnv("3m", num_envs=3, seed=0)
    td = env.rand_action(env.reset())
    before = env.get_battle_state()
    td.set("_step", torch.tensor([True, False, True]))
    out = env.step(td)
    after = env.get_battle_state()
    assert torch.equal(after["x"][1], before["x"][1]) and after["elapsed"].tolist() == [1, 0, 1]
    assert out["next", keys.REWARD][1].item() == 0.0


def test_transformed_env_delegates_rand_action():
    from torchrl.envs import InitTracker, RewardSum, TransformedEnv

    env = TransformedEnv(MicroBattleEnv("3m", num_envs=4, seed=0), InitTracker())
    env.append_transform(RewardSum())
    rollout = env.rollout(80, break_when_any_done=False)  # random legal actions through the base env
    assert rollout["next", keys.DONE].any() and rollout["is_init"][:, 0].all()


def test_collector_runs_with_auto_reset():
    from torchrl.collectors import Collector

    env = MicroBattleEnv("3m", num_envs=8, seed=0, episode_limit=20)

    def policy(td):
        return td.set(keys.AGENT_ACTION, random_legal_actions(td[keys.AGENT_ACTION_MASK]))

    collector = Collector(env, policy, frames_per_batch=8 * 30, total_frames=8 * 60)
    batches = list(collector)
    collector.shutdown()
    assert len(batches) == 2
    assert batches[0]["next", keys.DONE].sum() >= 8  # every battle ended at least once: limit 20 < 30
    assert batches[1][keys.AGENT_OBSERVATION].shape == (8, 30, 3, env.obs_dim)


# ---------------------------------------------------------------------------- docs
def test_docs_microbattle_examples_run():
    text = (REPO_ROOT / "docs" / "envs.md").read_text()
    section = text.split("## MicroBattle", 1)[1].split("\n## ", 1)[0]
    blocks = re.findall(r"```python\n(.*?)```", section, flags=re.DOTALL)
    assert blocks
    for block in blocks:
        exec(compile(block, "docs/envs.md", "exec"), {})
    assert "## CheckersEnv and POSpreadEnv" in text
    for name in BUILTIN:
        assert f"`{name}`" in section


def test_the_battle_flag_sits_under_info_as_in_torchrl_and_the_root_key_is_deprecated():
    import warnings

    import torchrl_statebelief.envs.microbattle.env as env_module

    env_module._LEGACY_WARNED = False
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        env = MicroBattleEnv("3m", num_envs=4, seed=0)
        MicroBattleEnv("3m", num_envs=1, seed=0)  # once per process
    deprecations = [w for w in caught if issubclass(w.category, DeprecationWarning)]
    assert len(deprecations) == 1 and '("info", "battle_won")' in str(deprecations[0].message)
    assert deprecations[0].filename == __file__  # points at the caller
    assert keys.BATTLE_WON == ("info", "battle_won")
    rollout = env.rollout(80, break_when_any_done=False)
    assert rollout["next", "info", "battle_won"].dtype == torch.bool
    assert torch.equal(rollout["next", keys.BATTLE_WON], rollout["next", keys.LEGACY_BATTLE_WON])
    assert keys.BATTLE_WON in env.full_observation_spec.keys(True, True)


def test_state_dict_holds_the_battles_in_flight_and_resumes_them_step_for_step():
    import io

    def legal_actions(td, generator):
        mask = td[keys.AGENT_ACTION_MASK].float()
        flat = torch.multinomial(mask.reshape(-1, mask.shape[-1]), 1, generator=generator)
        return flat.reshape(mask.shape[:-1])

    env = MicroBattleEnv("3s5z", num_envs=3, seed=0)
    td, generator = env.reset(), torch.Generator().manual_seed(1)
    for _ in range(7):  # mid-battle
        td["agents", "action"] = legal_actions(td, generator)
        td = env.step_and_maybe_reset(td)[1]
    file = io.BytesIO()
    torch.save(env.state_dict(), file)
    file.seek(0)
    saved, actions_state, start = torch.load(file, weights_only=True), generator.get_state(), td.clone()
    states = []
    for _ in range(30):  # through resets: finished battles restart
        td["agents", "action"] = legal_actions(td, generator)
        out, td = env.step_and_maybe_reset(td)
        states.append(out["next", "state"])
    other = MicroBattleEnv("3s5z", num_envs=3, seed=123)
    other.reset()
    other.load_state_dict(saved)
    generator.set_state(actions_state)
    td = start
    for expected in states:
        td["agents", "action"] = legal_actions(td, generator)
        out, td = other.step_and_maybe_reset(td)
        assert torch.equal(out["next", "state"], expected)
    with pytest.raises(ValueError, match="num_envs the state was saved from"):
        MicroBattleEnv("3s5z", num_envs=2, seed=0).load_state_dict(saved)
