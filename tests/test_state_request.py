"""StateRequest: both modes on TabularPOMDPEnv and on a float-state env, reward accounting, phases, errors."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict, TensorDictBase
from test_tabular_env import ReplayPolicy, random_pomdp
from torchrl.data import Categorical, Composite, Unbounded
from torchrl.envs import EnvBase, RewardSum, StepCounter, TransformedEnv
from torchrl.envs.utils import check_env_specs, step_mdp

from torchrl_statebelief import keys
from torchrl_statebelief.envs import TabularPOMDPEnv
from torchrl_statebelief.pomdp import domains
from torchrl_statebelief.transforms import ExactBelief, StateRequest


class DriftEnv(EnvBase):
    """A tiny batch-locked env with a float ``[*B, 2]`` state: a noisy drift left or right.

    The observation is the first coordinate rounded; reward = -|position|. It honours the
    ``"_step"`` mask like any batch-locked TorchRL env should.
    """

    def __init__(self, num_envs: int = 3, seed: int = 0, state_key: str = keys.STATE):
        super().__init__(batch_size=torch.Size([num_envs]))
        self.state_key = state_key
        self.observation_spec = Composite(
            {keys.OBSERVATION: Unbounded((num_envs, 1)), state_key: Unbounded((num_envs, 2))},
            shape=(num_envs,),
        )
        self.action_spec = Categorical(2, shape=(num_envs,))
        self.reward_spec = Unbounded((num_envs, 1))
        self._generator = torch.Generator().manual_seed(seed)
        self._state = torch.zeros(num_envs, 2)

    def _out(self) -> TensorDict:
        return TensorDict(
            {keys.OBSERVATION: self._state[:, :1].round(), self.state_key: self._state.clone()},
            self.batch_size,
        )

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        rows = torch.ones(self.batch_size, dtype=torch.bool)
        if tensordict is not None and "_reset" in tensordict.keys():
            rows = tensordict["_reset"].reshape(-1)
        self._state[rows] = torch.randn(int(rows.sum()), 2, generator=self._generator)
        return self._out()

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        rows = tensordict.get("_step", torch.ones(self.batch_size, dtype=torch.bool)).reshape(-1)
        direction = tensordict[keys.ACTION].float() * 2 - 1
        noise = 0.1 * torch.randn(self.batch_size[0], 2, generator=self._generator)
        moved = self._state + torch.stack([direction, torch.zeros_like(direction)], -1) + noise
        self._state = torch.where(rows[:, None], moved, self._state)
        out = self._out()
        reward = torch.where(rows, -self._state[:, 0].abs(), 0.0)
        out.set(keys.REWARD, reward[:, None])
        out.set(keys.DONE, torch.zeros(*self.batch_size, 1, dtype=torch.bool))
        return out

    def _set_seed(self, seed: int | None) -> None:
        if seed is not None:
            self._generator.manual_seed(seed)


def sr_env(pomdp, *, mode="two_phase", cost=1.0, belief=False, **env_kwargs):
    env = TransformedEnv(TabularPOMDPEnv(pomdp, **env_kwargs), StateRequest(cost, mode=mode))
    if belief:
        env = TransformedEnv(env, ExactBelief(pomdp), auto_unwrap=False)
    return env


# ---------------------------------------------------------------------------------- specs
@pytest.mark.parametrize("mode", ["two_phase", "joint"])
@pytest.mark.parametrize("fmt", ["index", "one_hot"])
@pytest.mark.parametrize("num_envs", [1, 4])
def test_check_env_specs(mode, fmt, num_envs):
    kwargs = dict(num_envs=num_envs, state_format=fmt, observation_format=fmt, max_steps=3, seed=0)
    env = sr_env(domains.tag(), mode=mode, **kwargs)
    check_env_specs(env, break_when_any_done="both")
    assert set(env.full_action_spec.keys()) == {keys.ACTION, keys.REQUEST_STATE}
    assert env.full_observation_spec[keys.REVEALED_STATE].shape == env.full_observation_spec[keys.STATE].shape
    assert env.full_observation_spec[keys.REVEALED_STATE].dtype == env.full_observation_spec[keys.STATE].dtype
    assert (keys.PHASE in env.full_observation_spec.keys()) == (mode == "two_phase")
    check_env_specs(sr_env(domains.tag(), mode=mode, belief=True, **kwargs), break_when_any_done="both")


@pytest.mark.parametrize("mode", ["two_phase", "joint"])
def test_float_state_env(mode):
    env = TransformedEnv(DriftEnv(num_envs=3), StateRequest(0.25, mode=mode))
    check_env_specs(env, break_when_any_done="both")
    rollout = env.rollout(10)
    revealed = rollout["next", keys.STATE_REVEALED][..., 0]
    # two-phase reveals the state the request was made in, joint the state reached
    source = rollout[keys.STATE] if mode == "two_phase" else rollout["next", keys.STATE]
    assert torch.equal(rollout["next", keys.REVEALED_STATE][revealed], source[revealed])
    assert (rollout["next", keys.REVEALED_STATE][~revealed] == 0).all()


def test_custom_state_key():
    env = TransformedEnv(DriftEnv(state_key="true_state"), StateRequest(1.0, state_key="true_state"))
    check_env_specs(env)


# ------------------------------------------------------------------------- accounting
def _requests(rollout, mode) -> torch.Tensor:
    request = rollout[keys.REQUEST_STATE].bool()
    if mode == "two_phase":
        request = request & (rollout[keys.PHASE][..., 0] == 0)
    return request


@pytest.mark.parametrize("mode", ["two_phase", "joint"])
def test_reward_is_base_reward_minus_cost_per_request(mode):
    pomdp = random_pomdp(7, terminal=True)
    cost = 0.75
    torch.manual_seed(0)
    env = sr_env(pomdp, mode=mode, cost=cost, num_envs=4, max_steps=5, seed=11)
    rollout = env.rollout(40, break_when_any_done=False)
    requests = _requests(rollout, mode)
    assert requests.any() and (~requests).any()
    acted = torch.ones_like(requests) if mode == "joint" else rollout[keys.PHASE][..., 0] == 1
    # the base rewards, recomputed from the model at the steps that moved the base env
    base = pomdp.reward.float()[rollout[keys.STATE], rollout[keys.ACTION]] * acted
    total = rollout["next", keys.REWARD].sum()
    assert total.item() == pytest.approx((base.sum() - cost * requests.sum()).item(), abs=1e-4)

    # ... and the base env alone, replaying the actions of the steps that moved it, walks the
    # very same trajectory with the very same rewards: request sub-steps touch nothing.
    columns = acted.all(0)  # the phases are in lock-step here
    moved = rollout[:, columns]
    base_env = TabularPOMDPEnv(pomdp, num_envs=4, max_steps=5, seed=11)
    actions = moved[keys.ACTION].T
    replay = base_env.rollout(len(actions), policy=ReplayPolicy(actions), break_when_any_done=False)
    assert torch.equal(replay[keys.STATE], moved[keys.STATE])
    assert torch.equal(replay["next", keys.STATE], moved["next", keys.STATE])
    charged = cost * requests[:, columns, None].float() if mode == "joint" else 0.0
    assert torch.equal(replay["next", keys.REWARD], moved["next", keys.REWARD] + charged)
    expected = replay["next", keys.REWARD].sum() - cost * requests.sum()
    assert total.item() == pytest.approx(expected.item(), abs=1e-4)


def test_reward_sum_in_an_outer_env_counts_the_costs():
    pomdp = random_pomdp(8)
    env = TransformedEnv(sr_env(pomdp, cost=2.0, num_envs=2, seed=0), RewardSum(), auto_unwrap=False)
    rollout = env.rollout(12)
    assert torch.allclose(rollout["next", "episode_reward"][:, -1], rollout["next", keys.REWARD].sum(1))


# --------------------------------------------------------------------------- two-phase
def test_two_phase_semantics_along_a_rollout():
    pomdp = random_pomdp(9, terminal=True)
    env = sr_env(pomdp, num_envs=3, max_steps=4, seed=2)
    torch.manual_seed(1)
    rollout = env.rollout(30, break_when_any_done=False)
    phase = rollout[keys.PHASE][..., 0]
    next_phase = rollout["next", keys.PHASE][..., 0]
    assert (phase[:, 0::2] == 0).all() and (phase[:, 1::2] == 1).all()  # lock-step alternation
    assert torch.equal(next_phase, 1 - phase)
    request_step = phase == 0
    # request sub-steps: the base state does not move, never done, reward = -cost * request
    assert torch.equal(rollout["next", keys.STATE][request_step], rollout[keys.STATE][request_step])
    assert torch.equal(
        rollout["next", keys.OBSERVATION][request_step], rollout[keys.OBSERVATION][request_step]
    )
    assert not rollout["next", keys.DONE][request_step].any()
    requested = rollout[keys.REQUEST_STATE].bool() & request_step
    assert torch.equal(
        rollout["next", keys.REWARD][request_step][:, 0], -1.0 * requested[request_step].float()
    )
    # the revealed state is the true state exactly when requested, zeros otherwise
    flag = rollout["next", keys.STATE_REVEALED][..., 0]
    assert torch.equal(flag, requested)
    assert torch.equal(rollout["next", keys.REVEALED_STATE][flag], rollout[keys.STATE][flag])
    assert (rollout["next", keys.REVEALED_STATE][~flag] == 0).all()
    # action sub-steps reveal nothing and reset to phase 0 after an episode ends
    assert not flag[~request_step].any()
    assert rollout["next", keys.DONE][~request_step].any()


def test_request_substep_does_not_touch_the_base_env():
    base = TabularPOMDPEnv(random_pomdp(10), num_envs=4, seed=0)
    env = TransformedEnv(base, StateRequest(1.0))
    td = env.reset()
    state, rng = base._state.clone(), base._generator.get_state()
    td.update({keys.REQUEST_STATE: torch.tensor([1, 0, 1, 0]), keys.ACTION: torch.tensor([0, 1, 2, 0])})
    out = env.step(td)["next"]
    assert torch.equal(base._state, state) and torch.equal(base._generator.get_state(), rng)
    assert base._elapsed.tolist() == [0, 0, 0, 0]
    assert out[keys.REVEALED_STATE].tolist() == [state[0].item(), 0, state[2].item(), 0]


def test_mixed_phases_step_the_base_env_only_where_phase_is_one():
    pomdp = domains.tag()
    env = sr_env(pomdp, belief=True, num_envs=3, seed=0)
    base = env.base_env.base_env
    td = env.reset()
    td.update({keys.REQUEST_STATE: torch.tensor([1, 0, 0]), keys.ACTION: torch.tensor([0, 1, 2])})
    td = step_mdp(env.step(td))
    td["_reset"] = torch.tensor([[False], [True], [False]])  # env 1 starts over in phase 0
    td = env.reset(td)
    assert td[keys.PHASE][:, 0].tolist() == [1, 0, 1]
    before = base._state.clone()
    td.update({keys.REQUEST_STATE: torch.tensor([0, 1, 1]), keys.ACTION: torch.tensor([1, 1, 1])})
    out = env.step(td)["next"]
    assert base._elapsed.tolist() == [1, 0, 1]
    assert base._state[1] == before[1]
    assert out[keys.PHASE][:, 0].tolist() == [0, 1, 0]
    assert out[keys.REWARD][:, 0].tolist() == [
        -1.0,
        -1.0,
        -1.0,
    ]  # Tag's move cost, the request cost, move cost
    assert out[keys.STATE_REVEALED][:, 0].tolist() == [False, True, False]
    assert out[keys.REVEALED_STATE][1] == before[1] and out[keys.STATE][1] == before[1]
    assert out[keys.STATE_BELIEF][1, before[1]] == 1.0


def test_random_partial_resets_keep_per_env_phases_right():
    pomdp = random_pomdp(12, terminal=True)
    env = sr_env(pomdp, belief=True, num_envs=5, max_steps=3, seed=3)
    base = env.base_env.base_env
    generator = torch.Generator().manual_seed(0)
    td = env.reset()
    for _ in range(40):
        td.update(env.full_action_spec.rand())
        phase = td[keys.PHASE][:, 0].clone()
        state, elapsed = base._state.clone(), base._elapsed.clone()
        td, td_next = env.step_and_maybe_reset(td)
        out = td["next"]
        acted = phase == 1
        assert torch.equal(
            base._elapsed[~acted & ~out[keys.DONE][:, 0]], elapsed[~acted & ~out[keys.DONE][:, 0]]
        )
        assert torch.equal(out[keys.STATE][~acted], state[~acted])
        assert torch.equal(out[keys.PHASE][:, 0], 1 - phase)
        assert not out[keys.DONE][~acted].any()
        td = td_next
        resets = torch.rand(5, generator=generator) < 0.2
        if resets.any():
            td["_reset"] = resets[:, None]
            td = env.reset(td)
            assert (td[keys.PHASE][resets] == 0).all()


# ------------------------------------------------------------------------------- joint
def test_joint_mode_reveals_the_next_state():
    pomdp = random_pomdp(13)
    cost = 0.5
    env = sr_env(pomdp, mode="joint", cost=cost, num_envs=4, seed=0)
    torch.manual_seed(2)
    rollout = env.rollout(20)
    requested = rollout[keys.REQUEST_STATE].bool()
    flag = rollout["next", keys.STATE_REVEALED][..., 0]
    assert torch.equal(flag, requested)
    assert torch.equal(rollout["next", keys.REVEALED_STATE][flag], rollout["next", keys.STATE][flag])
    assert (rollout["next", keys.REVEALED_STATE][~flag] == 0).all()
    base = pomdp.reward.float()[rollout[keys.STATE], rollout[keys.ACTION]]
    assert torch.equal(rollout["next", keys.REWARD][..., 0], base - cost * requested.float())
    assert keys.PHASE not in rollout.keys()


def test_joint_mode_composes_in_the_same_env():
    pomdp = random_pomdp(14)
    env = TransformedEnv(TabularPOMDPEnv(pomdp, num_envs=2, seed=0))
    env.append_transform(StateRequest(1.0, mode="joint"))
    env.append_transform(ExactBelief(pomdp))
    env.append_transform(StepCounter())
    check_env_specs(env)


# ------------------------------------------------------------------------------ errors
@pytest.mark.parametrize("cost", [0, 0.0, -1.0, float("nan"), float("inf"), True, "1"])
def test_cost_must_be_positive(cost):
    with pytest.raises(ValueError, match="positive, finite request cost"):
        StateRequest(cost)


def test_unknown_mode():
    with pytest.raises(ValueError, match="mode must be one of"):
        StateRequest(1.0, mode="amrl")


class NoStateEnv(DriftEnv):
    def __init__(self):
        super().__init__(state_key="position")


@pytest.mark.parametrize("mode", ["two_phase", "joint"])
def test_env_without_state_names_the_key(mode):
    with pytest.raises(KeyError, match="no 'state' observation"):
        TransformedEnv(NoStateEnv(), StateRequest(1.0, mode=mode)).reset()


def test_two_phase_must_be_last_in_its_env():
    pomdp = random_pomdp(15)
    env = TransformedEnv(TabularPOMDPEnv(pomdp, num_envs=2, seed=0))
    env.append_transform(StateRequest(1.0))
    env.append_transform(StepCounter())
    with pytest.raises(
        RuntimeError, match=r"must be the last transform.*\['StepCounter'\].*auto_unwrap=False"
    ):
        env.rollout(2)


def test_request_values_and_presence_are_checked():
    env = sr_env(random_pomdp(16), num_envs=2, seed=0)
    td = env.reset()
    with pytest.raises(KeyError, match="request_state"):
        env.step(td.clone().set(keys.ACTION, torch.zeros(2, dtype=torch.int64)))
    td.update({keys.ACTION: torch.zeros(2, dtype=torch.int64), keys.REQUEST_STATE: torch.tensor([2, 0])})
    with pytest.raises(ValueError, match="must be 0 or 1"):
        env.step(td)


class StatelessWalk(EnvBase):
    """A non-batch-locked env (its state travels in the tensordict, like TorchRL's Pendulum)."""

    batch_locked = False

    def __init__(self):
        super().__init__(batch_size=torch.Size([]))
        self.observation_spec = Composite({keys.OBSERVATION: Unbounded((1,)), keys.STATE: Unbounded((2,))})
        self.state_spec = Composite({keys.STATE: Unbounded((2,))})
        self.action_spec = Categorical(2, shape=())
        self.reward_spec = Unbounded((1,))

    def _reset(self, tensordict=None, **kwargs):
        shape = tensordict.shape if tensordict is not None else ()
        state = torch.arange(2.0).expand(*shape, 2).clone() + 1
        return TensorDict({keys.OBSERVATION: state[..., :1].clone(), keys.STATE: state}, batch_size=shape)

    def _step(self, tensordict):
        action = tensordict[keys.ACTION].float()
        state = tensordict[keys.STATE] + torch.stack([action, torch.ones_like(action)], -1)
        out = {
            keys.OBSERVATION: state[..., :1].clone(),
            keys.STATE: state,
            keys.REWARD: state[..., :1].clone(),
        }
        out[keys.DONE] = torch.zeros(*tensordict.shape, 1, dtype=torch.bool)
        return TensorDict(out, batch_size=tensordict.shape)

    def _set_seed(self, seed):
        pass


def test_non_batch_locked_env_with_mixed_phases():
    env = TransformedEnv(StatelessWalk(), StateRequest(1.0))
    td = env.reset(TensorDict(batch_size=[3]))
    td.update({keys.REQUEST_STATE: torch.tensor([1, 0, 1]), keys.ACTION: torch.tensor([1, 1, 1])})
    out = env.step(td)["next"]  # every env in phase 0: the base env is not called
    assert out[keys.PHASE][:, 0].tolist() == [1, 1, 1]
    assert out[keys.REWARD][:, 0].tolist() == [-1.0, 0.0, -1.0]
    assert out[keys.REVEALED_STATE].tolist() == [[1.0, 2.0], [0.0, 0.0], [1.0, 2.0]]
    td = step_mdp(env.step(td))
    td[keys.PHASE] = torch.tensor([[1], [0], [1]])  # mixed: only envs 0 and 2 move
    td.update({keys.REQUEST_STATE: torch.tensor([1, 1, 1]), keys.ACTION: torch.tensor([1, 1, 1])})
    out = env.step(td)["next"]
    assert out[keys.PHASE][:, 0].tolist() == [0, 1, 0]
    assert out[keys.STATE].tolist() == [[2.0, 3.0], [1.0, 2.0], [2.0, 3.0]]
    assert out[keys.REWARD][:, 0].tolist() == [2.0, -1.0, 2.0]
    assert out[keys.STATE_REVEALED][:, 0].tolist() == [False, True, False]
    assert out[keys.REVEALED_STATE].tolist() == [[0.0, 0.0], [1.0, 2.0], [0.0, 0.0]]


# ------------------------------------------------------------------------------- docs
def test_docs_python_blocks_run(tmp_path, monkeypatch):
    import re

    from conftest import REPO_ROOT

    monkeypatch.chdir(tmp_path)
    text = (REPO_ROOT / "docs" / "state_requests.md").read_text()
    blocks = re.findall(r"```python\n(.*?)```", text, flags=re.DOTALL)
    assert len(blocks) >= 3
    for number, block in enumerate(blocks):
        exec(compile(block, f"docs/state_requests.md, python block {number}", "exec"), {})
