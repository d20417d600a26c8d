"""MicroBattleEnv(compile_battles=True): the torch.compile'd battle step agrees with the eager one."""

from __future__ import annotations

import shutil

import pytest
import torch
from torchrl.envs.utils import check_env_specs

from torchrl_statebelief import keys
from torchrl_statebelief.envs.microbattle import MapSpec, MicroBattleEnv

pytestmark = pytest.mark.skipif(
    not any(shutil.which(name) for name in ("g++", "c++", "clang++")),
    reason="torch.compile (inductor) needs a C++ compiler on CPU",
)

EVERY_RULE = MapSpec(
    allies=(("marine", 2), ("medivac", 1), ("colossus", 1), ("zealot", 1), ("baneling", 1)),
    enemies=(("stalker", 2), ("medivac", 1), ("zergling", 2), ("baneling", 1), ("spine_crawler", 1)),
    episode_limit=25,
    ally_spawn=(12.0, 16.0),
    enemy_spawn=(19.0, 16.0),
    walls=((15.0, 0.0, 16.0, 13.0),),
    description="shields, armour, splash on target and on self, suicide, healers, a wall, a static unit",
)
OUTPUTS = (
    ("next", keys.AGENT_OBSERVATION),
    ("next", keys.AGENT_ACTION_MASK),
    ("next", keys.STATE),
    ("next", keys.REWARD),
    ("next", keys.TERMINATED),
    ("next", keys.BATTLE_WON),
    keys.AGENT_OBSERVATION,
    keys.AGENT_ACTION_MASK,
    keys.STATE,
)


def _rollout(env: MicroBattleEnv, steps: int) -> list[torch.Tensor]:
    td, outputs = env.reset(), []
    for _ in range(steps):
        env.rand_action(td)
        step, td = env.step_and_maybe_reset(td)
        outputs += [step.get(key) for key in OUTPUTS[:6]]
    return outputs


@pytest.mark.parametrize("enemy_ai", ["closest", "smax"])
def test_compiled_steps_agree_with_eager_ones_from_the_same_battles(enemy_ai):
    eager = MicroBattleEnv(EVERY_RULE, num_envs=8, seed=3, enemy_ai=enemy_ai)
    compiled = MicroBattleEnv(EVERY_RULE, num_envs=8, seed=3, enemy_ai=enemy_ai, compile_battles=True)
    check_env_specs(compiled)
    eager.set_seed(3)
    compiled.set_seed(3)
    td_eager, td_compiled = eager.reset(), compiled.reset()
    resets = 0
    for _ in range(40):
        # every step starts both from the eager battles, so rounding cannot accumulate
        td_compiled.update(compiled.set_battle_state(eager.get_battle_state()))
        eager.rand_action(td_eager)
        td_compiled.set(keys.AGENT_ACTION, td_eager.get(keys.AGENT_ACTION).clone())
        step_eager, td_eager = eager.step_and_maybe_reset(td_eager)
        step_compiled, td_compiled = compiled.step_and_maybe_reset(td_compiled)
        resets += int(step_eager.get(("next", keys.DONE)).sum())
        for key in OUTPUTS:
            source_eager = step_eager if key[0] == "next" else td_eager
            source_compiled = step_compiled if key[0] == "next" else td_compiled
            expected, actual = source_eager.get(key), source_compiled.get(key)
            if expected.is_floating_point():
                torch.testing.assert_close(
                    actual, expected, rtol=0, atol=1e-4, msg=lambda m, k=key: f"{k}{m}"
                )
            else:
                assert torch.equal(actual, expected), key
        for name, value in eager.get_battle_state().items():
            torch.testing.assert_close(compiled.get_battle_state()[name], value, rtol=0, atol=1e-4)
    assert resets > 0  # the compiled partial reset ran too


def test_compiled_battles_are_reproducible_from_the_seed():
    first = _rollout(MicroBattleEnv(EVERY_RULE, num_envs=8, seed=5, compile_battles=True), 30)
    second = _rollout(MicroBattleEnv(EVERY_RULE, num_envs=8, seed=5, compile_battles=True), 30)
    assert all(torch.equal(a, b) for a, b in zip(first, second, strict=True))
