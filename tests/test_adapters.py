"""make_mpe2_spread / make_smacv2: lazy imports, clear errors, and the wiring into TorchRL's wrappers."""

from __future__ import annotations

import subprocess
import sys
import types

import numpy as np
import pytest
import torch

from torchrl_statebelief import keys
from torchrl_statebelief.envs import adapters


def test_importing_the_adapters_pulls_no_optional_package():
    code = (
        "import sys; import torchrl_statebelief.envs.adapters; "
        "print([m for m in ('mpe2', 'smacv2', 'pysc2') if m in sys.modules])"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"


def test_missing_mpe2_raises_a_clear_import_error(monkeypatch):
    monkeypatch.setitem(sys.modules, "mpe2", None)  # makes `import mpe2` fail, installed or not
    with pytest.raises(ImportError, match=r'pip install -e "\.\[mpe\]"') as info:
        adapters.make_mpe2_spread(n_agents=3)
    assert "mpe2" in str(info.value)


def test_missing_smacv2_raises_a_clear_import_error(monkeypatch):
    monkeypatch.setitem(sys.modules, "smacv2", None)
    with pytest.raises(ImportError, match="StarCraft II") as info:
        adapters.make_smacv2("corridor")
    assert "smacv2" in str(info.value) and "SC2PATH" in str(info.value)


def test_missing_starcraft_binary_raises_a_clear_error(monkeypatch, tmp_path):
    monkeypatch.setitem(sys.modules, "smacv2", types.ModuleType("smacv2"))  # a stand-in package
    monkeypatch.setenv("SC2PATH", str(tmp_path / "no-starcraft-here"))
    with pytest.raises(FileNotFoundError, match="SC2PATH"):
        adapters.make_smacv2("corridor")


def _fake_mpe2(calls: list[dict]) -> types.ModuleType:
    """A stand-in ``mpe2`` whose ``simple_spread_v3.parallel_env`` returns a tiny PettingZoo env
    with simple_spread's spaces (observation 6N, Discrete(5), state 6N²)."""
    from gymnasium import spaces
    from pettingzoo.utils.env import ParallelEnv

    class TinySpread(ParallelEnv):
        metadata = {"name": "tiny_spread"}

        def __init__(self, N=3, max_cycles=25, **kwargs):
            calls.append({"N": N, "max_cycles": max_cycles, **kwargs})
            self.possible_agents = [f"agent_{i}" for i in range(N)]
            self.agents = list(self.possible_agents)
            self.n, self.max_cycles, self.t = N, max_cycles, 0
            self.rng = np.random.default_rng(0)
            box = spaces.Box(-np.inf, np.inf, (6 * N,), np.float32)
            self.observation_spaces = {a: box for a in self.possible_agents}
            self.action_spaces = {a: spaces.Discrete(5) for a in self.possible_agents}
            self.state_space = spaces.Box(-np.inf, np.inf, (6 * N * N,), np.float32)

        def observation_space(self, agent):
            return self.observation_spaces[agent]

        def action_space(self, agent):
            return self.action_spaces[agent]

        def _obs(self):
            return {a: self.rng.standard_normal(6 * self.n).astype(np.float32) for a in self.agents}

        def state(self):
            return np.zeros(6 * self.n * self.n, np.float32)

        def reset(self, seed=None, options=None):
            if seed is not None:
                self.rng = np.random.default_rng(seed)
            self.agents, self.t = list(self.possible_agents), 0
            return self._obs(), {a: {} for a in self.agents}

        def step(self, actions):
            self.t += 1
            last = self.t >= self.max_cycles
            rewards = {a: -float(actions[a]) for a in self.agents}
            flags = {a: False for a in self.agents}
            return self._obs(), rewards, flags, {a: last for a in self.agents}, {a: {} for a in self.agents}

    module = types.ModuleType("mpe2")
    module.simple_spread_v3 = types.SimpleNamespace(parallel_env=TinySpread)
    return module


@pytest.mark.filterwarnings("ignore:PettingZoo in TorchRL is tested")
def test_make_mpe2_spread_wiring_with_a_stand_in_package(monkeypatch):
    from torchrl.envs.libs.pettingzoo import PettingZooWrapper
    from torchrl.envs.utils import check_env_specs

    calls: list[dict] = []
    monkeypatch.setitem(sys.modules, "mpe2", _fake_mpe2(calls))
    env = adapters.make_mpe2_spread(n_agents=4, max_cycles=5, local_ratio=0.25, seed=0)
    assert isinstance(env, PettingZooWrapper)
    assert calls[0] == {"N": 4, "max_cycles": 5, "local_ratio": 0.25, "continuous_actions": False}
    assert env.group_map == {keys.AGENTS: [f"agent_{i}" for i in range(4)]}
    check_env_specs(env)
    td = env.rollout(5)
    assert td[keys.AGENT_OBSERVATION].shape == (5, 4, 24)
    assert td[keys.STATE].shape == (5, 96)
    assert td[keys.AGENT_ACTION].shape == (5, 4) and td[keys.AGENT_ACTION].dtype == torch.int64
    assert td["next", keys.AGENTS, keys.REWARD].shape == (5, 4, 1)  # per-agent rewards, as documented
    assert td["next", keys.TRUNCATED][-1].item()


@pytest.mark.filterwarnings("ignore:PettingZoo in TorchRL is tested")
def test_lan_primer_on_a_pettingzoo_env_with_group_resets(monkeypatch):
    from torchrl.envs import Compose, InitTracker, TransformedEnv

    from torchrl_statebelief.modules.lan import LocalAdvantageNetwork

    monkeypatch.setitem(sys.modules, "mpe2", _fake_mpe2([]))
    net = LocalAdvantageNetwork(12, 5, n_agents=2)
    with pytest.raises(
        Exception, match="reset key"
    ):  # a root "_reset" and the group's: TorchRL cannot choose
        TransformedEnv(
            adapters.make_mpe2_spread(n_agents=2, max_cycles=3),
            Compose(InitTracker(), net.make_tensordict_primer()),
        ).reset()
    env = TransformedEnv(
        adapters.make_mpe2_spread(n_agents=2, max_cycles=3),
        Compose(InitTracker(), net.make_tensordict_primer(reset_key="_reset")),
    )
    td = env.rollout(3)  # random actions: the primer's zeros travel
    assert td["agents", "hidden"].shape == (3, 2, 64) and not td["agents", "hidden"].any()
    assert td["is_init"][0].all() and not td["is_init"][1:].any()


@pytest.mark.filterwarnings("ignore:PettingZoo in TorchRL is tested")
def test_make_mpe2_spread_takes_the_newest_scenario_version(monkeypatch):
    calls: list[dict] = []
    fake = _fake_mpe2(calls)
    fake.simple_spread_v4 = types.SimpleNamespace(
        parallel_env=lambda **kwargs: (
            calls.append({"v4": kwargs}) or fake.simple_spread_v3.parallel_env(**kwargs)
        )
    )
    monkeypatch.setitem(sys.modules, "mpe2", fake)
    adapters.make_mpe2_spread(n_agents=2, max_cycles=3)
    assert "v4" in calls[0] and calls[1]["N"] == 2
    del fake.simple_spread_v3, fake.simple_spread_v4
    with pytest.raises(ImportError, match="simple_spread_v4"):
        adapters.make_mpe2_spread(n_agents=2)


@pytest.mark.filterwarnings("ignore:PettingZoo in TorchRL is tested")
def test_make_mpe2_spread_with_mpe2():
    pytest.importorskip("mpe2")
    from torchrl.envs.utils import check_env_specs

    env = adapters.make_mpe2_spread(n_agents=3, seed=0)
    check_env_specs(env)
    td = env.rollout(25)
    assert td[keys.AGENT_OBSERVATION].shape == (25, 3, 18)
    assert td[keys.STATE].shape == (25, 54)
    assert td["next", keys.TRUNCATED][-1].item()


def test_make_smacv2_with_smacv2():
    pytest.importorskip("smacv2")
    try:
        env = adapters.make_smacv2("3m", seed=0)
    except FileNotFoundError as error:
        pytest.skip(f"no StarCraft II binary: {error}")
    try:
        td = env.reset()
        assert td[keys.AGENT_OBSERVATION].shape[0] == 3
        assert keys.STATE in td.keys() and td[keys.AGENT_ACTION_MASK].dtype == torch.bool
    finally:
        env.close()
