"""Issue 25, item 9: malformed inputs across the public API, the error each gets, and what its message says.

Every row is ``(call, exception type, regex)``: the regex must find the key or argument the input got wrong
AND what to do about it (the layout to pass, the option to set, the range to keep to). A row that fails
means a message lost its key or its fix, or an input that is refused today is accepted silently again.
"""

from __future__ import annotations

import functools
import math
import re

import numpy as np
import pytest
import torch
from conftest import compose_config
from tensordict import TensorDict

from torchrl_statebelief.envs import CheckersEnv, MicroBattleEnv, POSpreadEnv, TabularPOMDPEnv
from torchrl_statebelief.modules import WAEMDP, BeliefUpdater
from torchrl_statebelief.modules.lan import CentralizedValue, LocalAdvantageNetwork, make_greedy_policy
from torchrl_statebelief.objectives.belief import BeliefLoss
from torchrl_statebelief.objectives.lan import LANLoss
from torchrl_statebelief.objectives.value_decomposition import ValueDecompositionLoss, make_mixer
from torchrl_statebelief.objectives.wae_mdp import WAEMDPLoss
from torchrl_statebelief.planning import AEMS, AEMSSR, POMCP, bounds
from torchrl_statebelief.planning.evaluation import make_domain, make_planner
from torchrl_statebelief.pomdp import TabularPOMDP
from torchrl_statebelief.recipes import lan as lan_recipe
from torchrl_statebelief.recipes import wbu as wbu_recipe
from torchrl_statebelief.transforms import StateRequest

pytestmark = pytest.mark.filterwarnings(
    "ignore::DeprecationWarning", "ignore::FutureWarning", "ignore::UserWarning"
)

B, T, N, OBS, A, S = 2, 3, 2, 5, 3, 7


# ----------------------------------------------------------------------------------------------- fixtures
@functools.cache
def _lan_loss(action_space: str = "categorical") -> LANLoss:
    torch.manual_seed(0)
    adv = LocalAdvantageNetwork(OBS, A, N, hidden_size=8)
    return LANLoss(adv, CentralizedValue(8, OBS, A, N, S, hidden_size=8), action_space=action_space)


@functools.cache
def _vd_loss(mixer: str = "qmix") -> ValueDecompositionLoss:
    torch.manual_seed(0)
    agent = LocalAdvantageNetwork(OBS, A, N, hidden_size=8, out_key=("agents", "action_value"))
    return ValueDecompositionLoss(agent, make_mixer(mixer, N, S) if mixer != "iql" else None)


TD_LOSSES = {"LANLoss": _lan_loss, "ValueDecompositionLoss": _vd_loss}


def _sequences(**changes) -> TensorDict:
    """A ``[B, T]`` batch of sequences in the TD losses' layout (the LANLoss docstring's)."""
    generator = torch.Generator().manual_seed(0)

    def obs():
        return {
            ("agents", "observation"): torch.randn(B, T, N, OBS, generator=generator),
            ("agents", "prev_action"): torch.zeros(B, T, N, A),
            ("agents", "action_mask"): torch.ones(B, T, N, A, dtype=torch.bool),
            "state": torch.randn(B, T, S, generator=generator),
        }

    nxt = {
        **obs(),
        "reward": torch.randn(B, T, 1, generator=generator),
        "terminated": torch.zeros(B, T, 1, dtype=torch.bool),
    }
    td = TensorDict(
        {
            **obs(),
            ("agents", "action"): torch.randint(A, (B, T, N), generator=generator),
            "next": TensorDict(nxt, [B, T]),
        },
        batch_size=[B, T],
    )
    for key, value in changes.items():
        key = tuple(key.split("/"))
        if value is None:
            del td[key]
        elif callable(value):
            td.set(key, value(td.get(key).clone()))
        else:
            td.set(key, value)
    return td


def _set(index, value):
    def change(tensor):
        tensor[index] = value
        return tensor

    return change


@functools.cache
def _wae() -> WAEMDP:
    torch.manual_seed(0)
    return WAEMDP(2, 3, 2, 4, hidden=(8,), encoder_hidden=(8,), made_hidden=(8,))


@functools.cache
def _wae_loss(initial_transitions: bool = False) -> WAEMDPLoss:
    return WAEMDPLoss(_wae(), critic_hidden=(8,), initial_transitions=initial_transitions)


def _transitions(**changes) -> TensorDict:
    td = TensorDict(
        {
            "state": torch.randn(4, 2),
            "observation": torch.randn(4, 3),
            "action": torch.tensor([0, 1, 1, 0]),
            "next": {
                "state": torch.randn(4, 2),
                "observation": torch.randn(4, 3),
                "reward": torch.zeros(4, 1),
            },
        },
        [4],
    )
    for key, value in changes.items():
        key = tuple(key.split("/"))
        if value is None:
            del td[key]
        elif callable(value):
            td.set(key, value(td.get(key).clone()))
        else:
            td.set(key, value)
    return td


@functools.cache
def _updater() -> BeliefUpdater:
    return BeliefUpdater(3, 2, _wae().event_dim, sub_belief_dim=4, hidden=(8,), made_hidden=(8,))


@functools.cache
def _belief_loss(regularized: bool = False, initial_terms: bool = False) -> BeliefLoss:
    return BeliefLoss(
        _updater(),
        _wae(),
        reward_coef=1.0 if regularized else 0.0,
        transition_coef=0.0,
        initial_terms=initial_terms,
        critic_hidden=(8,),
    )


def _belief_batch(**changes) -> TensorDict:
    td = TensorDict(
        {
            "sub_belief": torch.zeros(2, 3, 4),
            "observation": torch.randn(2, 3, 3),
            "state": torch.randn(2, 3, 2),
            "action": torch.zeros(2, 3, dtype=torch.long),
            "is_init": torch.zeros(2, 3, 1, dtype=torch.bool),
            "next": {"observation": torch.randn(2, 3, 3), "state": torch.randn(2, 3, 2)},
        },
        [2, 3],
    )
    for key, value in changes.items():
        key = tuple(key.split("/"))
        if value is None:
            del td[key]
        else:
            td.set(key, value)
    return td


T2 = np.full((2, 2, 2), 0.5)
O2 = np.array([[[0.8, 0.2], [0.3, 0.7]]] * 2)
R2 = np.array([[1.0, -1.0], [-1.0, 1.0]])
B2 = [0.5, 0.5]


@functools.cache
def _pomdp() -> TabularPOMDP:
    return TabularPOMDP(T2, O2, R2, 0.9, B2)


def _with(array, index, value):
    out = np.array(array, dtype=np.float64)
    out[index] = value
    return out


@functools.cache
def _bounds():
    return bounds.blind(_pomdp()), bounds.fib_sr(_pomdp(), 0.1)


@functools.cache
def _microbattle() -> MicroBattleEnv:
    return MicroBattleEnv("3m", num_envs=1, seed=0)


def _microbattle_illegal_step():
    env = _microbattle()
    td = env.reset()
    td["agents", "action"] = torch.zeros(1, env.n_agents, dtype=torch.long)  # stop: illegal while alive
    env.step(td)


def _loss(name: str, td_changes: dict, **build):
    return lambda: TD_LOSSES[name](**build)(_sequences(**td_changes))


# ----------------------------------------------------------------------------------------------- the table
def _td_loss_rows():
    rows = []
    for name in TD_LOSSES:
        rows += [
            pytest.param(
                lambda name=name: TD_LOSSES[name]()(_sequences().reshape(-1)),
                ValueError,
                r"flat batch .* carries no trajectory boundary .*'is_init'.*"
                r"SliceSampler\(.*traj_key=.*InitTracker",
                id=f"{name}-flat-batch-without-boundaries",
            ),
            pytest.param(
                lambda name=name: TD_LOSSES[name]()(_sequences()[0, 0]),
                ValueError,
                rf"{name}: the input tensordict has no batch dimension .*Pass a \[B, T\] batch",
                id=f"{name}-no-batch-dimension",
            ),
            pytest.param(
                _loss(name, {"agents/action": None}),
                KeyError,
                rf"{name}: .*no entry \('agents', 'action'\).*{name}\.set_keys\(action=<your key>\)",
                id=f"{name}-missing-action",
            ),
            pytest.param(
                _loss(name, {"next/reward": None}),
                KeyError,
                rf"no entry \('next', 'reward'\).*{name}\.set_keys\(reward=<your key>\)",
                id=f"{name}-missing-reward",
            ),
            pytest.param(
                _loss(name, {"next/terminated": None}),
                KeyError,
                rf"no entry \('next', 'terminated'\).*{name}\.set_keys\(terminated=<your key>\)",
                id=f"{name}-missing-terminated",
            ),
            pytest.param(
                _loss(name, {"next/agents/action_mask": None}),
                KeyError,
                rf"no entry \('next', 'agents', 'action_mask'\).*set_keys\(action_mask=<your key>\).*"
                rf"{name}\.set_keys\(action_mask=None\)",
                id=f"{name}-missing-next-action-mask",
            ),
            pytest.param(
                _loss(name, {"agents/action": lambda a: a.float() + 0.5}),
                ValueError,
                r"\('agents', 'action'\) holds torch\.float32 values; action_space='categorical' needs "
                r"integer action indices of shape \(2, 3, 2\): cast them with \.long\(\), or .*"
                r"action_space='one_hot'",
                id=f"{name}-float-actions",
            ),
            pytest.param(
                _loss(name, {"agents/action": _set((0, 0, 0), A)}),
                ValueError,
                r"\('agents', 'action'\) holds indices outside \[0, 3\) \(min 0, max 3\).*action spec",
                id=f"{name}-action-out-of-range",
            ),
            pytest.param(
                _loss(name, {"agents/action": lambda a: a[..., :1]}),
                ValueError,
                r"\('agents', 'action'\) has shape \(2, 3, 1\); categorical actions must be indices of shape "
                r"\(2, 3, 2\)",
                id=f"{name}-actions-for-one-agent",
            ),
            pytest.param(
                _loss(name, {"next/agents/action_mask": _set((0, 1, 0), False)}),
                ValueError,
                r"\('next', 'agents', 'action_mask'\) allows no action at batch index \[0, 1\] for agent 0.*"
                r"no-op action.*padding mask.*set_keys\(action_mask=None\)",
                id=f"{name}-no-legal-action",
            ),
            pytest.param(
                _loss(name, {"next/agents/action_mask": lambda m: m.fill_(False)}),
                ValueError,
                r"\('next', 'agents', 'action_mask'\) allows no action",
                id=f"{name}-all-false-action-mask",
            ),
            pytest.param(
                _loss(name, {"next/reward": _set((0, 1, 0), float("nan"))}),
                ValueError,
                r"\('next', 'reward'\) holds non-finite values \(first at index \[0, 1, 0\]: nan\).*"
                r"fix or drop those steps",
                id=f"{name}-nan-reward",
            ),
            pytest.param(
                _loss(name, {"next/reward": _set((1, 2, 0), float("inf"))}),
                ValueError,
                r"\('next', 'reward'\) holds non-finite values \(first at index \[1, 2, 0\]: inf\)",
                id=f"{name}-inf-reward",
            ),
            pytest.param(
                _loss(name, {"next/reward": torch.zeros(B, T, 3)}),
                ValueError,
                r"\('next', 'reward'\) has shape \(2, 3, 3\); it must be \(2, 3\) or \(2, 3, 1\)",
                id=f"{name}-reward-wrong-shape",
            ),
            pytest.param(
                _loss(name, {"collector/mask": torch.ones(B, T, 2, dtype=torch.bool)}),
                ValueError,
                r"padding mask \('collector', 'mask'\) has shape \(2, 3, 2\); it must have the batch shape "
                r"\(2, 3\).*set_keys\(mask=None\)",
                id=f"{name}-padding-mask-wrong-shape",
            ),
        ]
    rows += [
        pytest.param(
            lambda: _lan_loss("one_hot")(_sequences()),
            ValueError,
            r"\('agents', 'action'\) has shape \(2, 3, 2\); action_space='one_hot' needs one-hot actions "
            r"\(2, 3, 2, 3\).*action_space='categorical'",
            id="LANLoss-indices-given-to-one-hot-loss",
        ),
        pytest.param(
            lambda: _vd_loss("iql")(_sequences(**{"next/reward": torch.zeros(B, T, 3)})),
            ValueError,
            r"\('next', 'reward'\) has shape \(2, 3, 3\); it must be .*\(2, 3, 2\) "
            r"\(one value per step, or per agent\)",
            id="ValueDecompositionLoss-iql-reward-wrong-shape",
        ),
        pytest.param(
            lambda: LANLoss(torch.nn.Linear(2, 2), _lan_loss().value_network),
            TypeError,
            r"advantage_network must be a TensorDictModule",
            id="LANLoss-plain-module",
        ),
        pytest.param(
            lambda: LANLoss(
                _lan_loss().advantage_network, _lan_loss().value_network, action_space="discrete"
            ),
            ValueError,
            r"action_space must be 'categorical' or 'one_hot'; got 'discrete'",
            id="LANLoss-unknown-action-space",
        ),
        pytest.param(
            lambda: ValueDecompositionLoss(_vd_loss().local_value_network, loss_function="l3"),
            ValueError,
            r"loss_function must be one of \('l1', 'l2', 'smooth_l1'\); got 'l3'",
            id="ValueDecompositionLoss-unknown-loss-function",
        ),
        pytest.param(
            lambda: _lan_loss().make_value_estimator(gamma=1.5),
            ValueError,
            r"gamma must be in \(0, 1\]; got 1\.5",
            id="LANLoss-gamma-above-one",
        ),
        pytest.param(
            lambda: make_mixer("qmix", N),
            ValueError,
            r"make_mixer\('qmix', \.\.\.\) needs state_size",
            id="make_mixer-qmix-without-state",
        ),
        pytest.param(
            lambda: make_mixer("qtran", N, S),
            ValueError,
            r"kind must be one of \('iql', 'vdn', 'qmix', 'qplex'\); got 'qtran'",
            id="make_mixer-unknown-kind",
        ),
    ]
    return rows


def _model_loss_rows():
    wae = "WAEMDPLoss"
    belief = "BeliefLoss"
    rows = [
        pytest.param(
            lambda key=key, field=field: _wae_loss()(_transitions(**{key: None})),
            KeyError,
            rf"{wae}: .*no entry {re.escape(repr(tuple(key.split('/')) if '/' in key else key))}.*"
            rf"{wae}\.set_keys\({field}=<your key>\)",
            id=f"{wae}-missing-{key.replace('/', '.')}",
        )
        for key, field in (
            ("state", "state"),
            ("observation", "observation"),
            ("action", "action"),
            ("next/reward", "reward"),
            ("next/state", "state"),
            ("next/observation", "observation"),
        )
    ]
    rows += [
        pytest.param(
            lambda: _wae_loss(initial_transitions=True)(_transitions()),
            KeyError,
            r"no entry 'is_init'.*set_keys\(is_init=<your key>\).*TransformedEnv\(env, InitTracker\(\)\).*"
            r"initial_transitions=False",
            id=f"{wae}-missing-is_init",
        ),
        pytest.param(
            lambda: _wae_loss()(_transitions(**{"next/reward": _set((1, 0), float("nan"))})),
            ValueError,
            r"\('next', 'reward'\) holds non-finite values \(first at index \[1, 0\]: nan\).*fix or drop",
            id=f"{wae}-nan-reward",
        ),
        pytest.param(
            lambda: _wae_loss()(_transitions(**{"next/reward": torch.zeros(4, 2)})),
            ValueError,
            r"\('next', 'reward'\) has shape \(4, 2\); it must hold one reward per transition, \[\*B\] or "
            r"\[\*B, 1\]",
            id=f"{wae}-reward-wrong-shape",
        ),
        pytest.param(
            lambda: _wae_loss()(_transitions(action=torch.tensor([0.0, 1.0, 1.0, 0.0]))),
            ValueError,
            r"'action' holds torch\.float32 values of shape \(4,\); actions must be integer indices \(4,\) "
            r"\(cast them with \.long\(\)\) or one-hot vectors \(4, 2\)",
            id=f"{wae}-float-actions",
        ),
        pytest.param(
            lambda: _wae_loss()(_transitions(action=torch.tensor([0, 2, 1, 0]))),
            ValueError,
            r"'action' holds indices outside \[0, 2\) \(min 0, max 2\).*num_actions",
            id=f"{wae}-action-out-of-range",
        ),
        pytest.param(
            lambda: _wae_loss()(_transitions(state=torch.randn(4, 3))),
            ValueError,
            r"state must be float features of shape \(4, 2\)",
            id=f"{wae}-state-wrong-size",
        ),
        pytest.param(
            lambda: _wae_loss()(_transitions()[:0]),
            ValueError,
            r"WAEMDPLoss got an empty batch .*pass at least one transition",
            id=f"{wae}-empty-batch",
        ),
        pytest.param(
            lambda: WAEMDPLoss(_wae(), n_critic=0),
            ValueError,
            r"n_critic must be a positive int, got 0",
            id=f"{wae}-n_critic-zero",
        ),
        pytest.param(
            lambda: WAEMDPLoss(_wae(), transition_critic_context="both"),
            ValueError,
            r"transition_critic_context must be 'state' or 'latent', got 'both'",
            id=f"{wae}-unknown-critic-context",
        ),
    ]
    rows += [
        pytest.param(
            lambda key=key, field=field: _belief_loss()(_belief_batch(**{key: None})),
            KeyError,
            rf"{belief}: .*no entry {re.escape(repr(tuple(key.split('/')) if '/' in key else key))}.*"
            rf"{belief}\.set_keys\({field}=<your key>\)",
            id=f"{belief}-missing-{key.replace('/', '.')}",
        )
        for key, field in (
            ("sub_belief", "sub_belief"),
            ("action", "action"),
            ("next/observation", "observation"),
        )
    ]
    rows += [
        pytest.param(
            lambda: _belief_loss(initial_terms=True)(_belief_batch(is_init=None)),
            KeyError,
            r"no entry 'is_init'.*set_keys\(is_init=<your key>\).*InitTracker.*initial_terms=False",
            id=f"{belief}-missing-is_init",
        ),
        pytest.param(
            lambda: _belief_loss(regularized=True)(_belief_batch(**{"next/state": None})),
            KeyError,
            rf"no entry \('next', 'state'\).*{belief}\.set_keys\(state=<your key>\)",
            id=f"{belief}-regularizer-missing-next-state",
        ),
        pytest.param(
            lambda: _belief_loss()(_belief_batch(sub_belief=torch.zeros(2, 3, 5))),
            ValueError,
            r"'sub_belief' must have shape \[\*B, 4\] \(the updater's sub_belief_dim\), got \(2, 3, 5\)",
            id=f"{belief}-sub-belief-wrong-size",
        ),
        pytest.param(
            lambda: _belief_loss()(_belief_batch(action=torch.full((2, 3), 1.0))),
            ValueError,
            r"'action' holds torch\.float32 values .*cast them with \.long\(\)",
            id=f"{belief}-float-actions",
        ),
        pytest.param(
            lambda: _belief_loss(regularized=True)(
                _belief_batch(is_init=None, **{"next/sub_belief": torch.zeros(2, 3, 4)}).reshape(-1)
            ),
            ValueError,
            r"BeliefLoss: the flat batch of shape \(6,\) carries no trajectory boundary.*SliceSampler",
            id=f"{belief}-flat-batch-without-boundaries",
        ),
        pytest.param(
            lambda: BeliefLoss(_updater(), _wae(), num_belief_samples=0),
            ValueError,
            r"num_belief_samples must be a positive int, got 0",
            id=f"{belief}-no-belief-samples",
        ),
        pytest.param(
            lambda: BeliefLoss(
                BeliefUpdater(3, 3, _wae().event_dim, sub_belief_dim=4, hidden=(8,), made_hidden=(8,)), _wae()
            ),
            ValueError,
            r"disagree on \(name, updater, model\): \[\('num_actions', 3, 2\)\]",
            id=f"{belief}-updater-model-mismatch",
        ),
    ]
    return rows


def _pomdp_rows():
    return [
        pytest.param(
            lambda: TabularPOMDP(T2 * 0.9, O2, R2, 0.9, B2),
            ValueError,
            r"transition\[0, 0\] sums to 0\.90*, not 1 "
            r"\(transition\[a, s, :\] must be a distribution over s'\).*normalise each row",
            id="TabularPOMDP-transition-rows-not-summing-to-one",
        ),
        pytest.param(
            lambda: TabularPOMDP(_with(T2, (0, 0), [1.5, -0.5]), O2, R2, 0.9, B2),
            ValueError,
            r"transition\[0, 0, 1\] = -0\.5 is negative .*probabilities must be >= 0",
            id="TabularPOMDP-negative-transition",
        ),
        pytest.param(
            lambda: TabularPOMDP(_with(T2, (1, 0, 1), np.nan), O2, R2, 0.9, B2),
            ValueError,
            r"transition\[1, 0, 1\] = nan is non-finite; every entry of transition must be a finite number",
            id="TabularPOMDP-nan-transition",
        ),
        pytest.param(
            lambda: TabularPOMDP(T2, O2 * 2, R2, 0.9, B2),
            ValueError,
            r"observation\[0, 0\] sums to 2\.0+, not 1 "
            r"\(observation\[a, s', :\] must be a distribution over o\)",
            id="TabularPOMDP-observation-rows-not-summing-to-one",
        ),
        pytest.param(
            lambda: TabularPOMDP(T2, _with(O2, (0, 1), [1.2, -0.2]), R2, 0.9, B2),
            ValueError,
            r"observation\[0, 1, 1\] = -0\.2 is negative",
            id="TabularPOMDP-negative-observation",
        ),
        pytest.param(
            lambda: TabularPOMDP(T2, O2, _with(R2, (0, 1), np.nan), 0.9, B2),
            ValueError,
            r"reward\[0, 1\] = nan is non-finite; every entry of reward must be a finite number",
            id="TabularPOMDP-nan-reward",
        ),
        pytest.param(
            lambda: TabularPOMDP(T2, O2, R2, 0.9, [0.5, 0.6]),
            ValueError,
            r"initial_belief sums to 1\.10+, not 1 \(initial_belief must be a distribution over states\)",
            id="TabularPOMDP-initial-belief-not-a-distribution",
        ),
        pytest.param(
            lambda: TabularPOMDP(T2, O2, R2, 1.0, B2),
            ValueError,
            r"discount must lie in \(0, 1\), got 1\.0",
            id="TabularPOMDP-discount-one",
        ),
        pytest.param(
            lambda: TabularPOMDP(T2[0], O2, R2, 0.9, B2),
            ValueError,
            r"transition must have 3 dimensions, got shape \(2, 2\)",
            id="TabularPOMDP-transition-wrong-dims",
        ),
        pytest.param(
            lambda: TabularPOMDP(T2, O2, R2.T[:1], 0.9, B2),
            ValueError,
            r"reward must be \[S, A\] = \[2, 2\], got shape \(1, 2\)",
            id="TabularPOMDP-reward-wrong-shape",
        ),
        pytest.param(
            lambda: TabularPOMDP(T2, O2, R2, 0.9, B2, legal_actions=[[True, True], [False, False]]),
            ValueError,
            r"legal_actions\[1\] is all False: state 1 has no legal action .*at least one legal action",
            id="TabularPOMDP-state-without-legal-action",
        ),
        pytest.param(
            lambda: TabularPOMDP(T2, O2, R2, 0.9, B2, terminal=[True, False]),
            ValueError,
            r"terminal state 0 is not absorbing: transition\[:, 0, 0\] must be 1",
            id="TabularPOMDP-terminal-not-absorbing",
        ),
        pytest.param(
            lambda: _pomdp().belief_update([0.5, 0.6], 0, 0),
            ValueError,
            r"belief must be a probability vector \(non-negative, summing to 1\); got min 0\.5, sum 1\.1",
            id="TabularPOMDP-belief-update-bad-belief",
        ),
        pytest.param(
            lambda: _pomdp().belief_update(B2, 5, 0),
            ValueError,
            r"action 5 is outside \[0, 2\)",
            id="TabularPOMDP-belief-update-action-out-of-range",
        ),
    ]


_COST = r"cost \(the state-request cost c\) must be a positive, finite number, got {}"


def _cost_and_planner_rows():
    rows = [
        pytest.param(
            lambda: StateRequest(cost=-1),
            ValueError,
            r"StateRequest needs a positive, finite request cost .*got -1",
            id="StateRequest-negative-cost",
        ),
        pytest.param(
            lambda: StateRequest(cost=1.0, mode="both"),
            ValueError,
            r"StateRequest mode must be one of \('two_phase', 'joint'\), got 'both'",
            id="StateRequest-unknown-mode",
        ),
        pytest.param(
            lambda: _pomdp().with_state_requests(-1),
            ValueError,
            _COST.format("-1"),
            id="with_state_requests-negative-cost",
        ),
        pytest.param(
            lambda: _pomdp().with_state_requests(math.nan),
            ValueError,
            _COST.format("nan"),
            id="with_state_requests-nan-cost",
        ),
        pytest.param(
            lambda: bounds.fib_sr(_pomdp(), -1),
            ValueError,
            r"fib_sr: " + _COST.format("-1"),
            id="fib_sr-negative-cost",
        ),
        pytest.param(
            lambda: POMCP(_pomdp(), -1),
            ValueError,
            _COST.format("-1"),
            id="POMCP-negative-cost",
        ),
    ]
    for planner in (AEMS, AEMSSR):
        name = planner.__name__
        rows += [
            pytest.param(
                lambda planner=planner: planner(_pomdp(), -1, lower=_bounds()[0], upper=_bounds()[1]),
                ValueError,
                _COST.format("-1"),
                id=f"{name}-negative-cost",
            ),
            pytest.param(
                lambda planner=planner: planner(
                    _pomdp(), 0.1, lower=_bounds()[0], upper=_bounds()[1], max_expansions=0
                ),
                ValueError,
                r"max_expansions must be None \(no limit\) or a positive integer, got 0",
                id=f"{name}-max_expansions-zero",
            ),
            pytest.param(
                lambda planner=planner: planner(
                    _pomdp(), 0.1, lower=_bounds()[0], upper=_bounds()[1], time_budget=-1
                ),
                ValueError,
                r"time_budget must be a positive number of seconds, got -1",
                id=f"{name}-negative-time_budget",
            ),
            pytest.param(
                lambda planner=planner: planner(
                    _pomdp(), 0.1, lower=_bounds()[0], upper=_bounds()[1], epsilon=-1e-3
                ),
                ValueError,
                r"epsilon must be non-negative, got -0\.001",
                id=f"{name}-negative-epsilon",
            ),
        ]
    rows += [
        pytest.param(
            lambda: POMCP(_pomdp(), 0.1, max_expansions=0),
            ValueError,
            r"max_expansions must be None \(no limit\) or a positive integer, got 0",
            id="POMCP-max_expansions-zero",
        ),
        pytest.param(
            lambda: POMCP(_pomdp(), 0.1, max_expansions=1e3),
            ValueError,
            r"max_expansions must be None \(no limit\) or a positive integer, got 1000\.0",
            id="POMCP-max_expansions-float",
        ),
        pytest.param(
            lambda: POMCP(_pomdp(), 0.1, time_budget=-1),
            ValueError,
            r"time_budget must be a positive number of seconds, got -1",
            id="POMCP-negative-time_budget",
        ),
        pytest.param(
            lambda: POMCP(_pomdp(), 0.1, num_particles=0),
            ValueError,
            r"num_particles and horizon must be positive, got 0 and 100",
            id="POMCP-no-particles",
        ),
        pytest.param(
            lambda: AEMSSR(_pomdp(), 0.1, lower=_bounds()[0], upper=_bounds()[1], update_threshold=0),
            ValueError,
            r"update_threshold must be positive, got 0",
            id="AEMSSR-zero-update_threshold",
        ),
        pytest.param(
            lambda: AEMSSR(
                _pomdp(), 0.1, lower=_bounds()[0], upper=bounds.fib(_pomdp()), max_expansions=1
            ).search(B2),
            ValueError,
            r"upper bound 'fib' has no request vector.*use fib_sr\(pomdp, cost\) or qmdp_sr\(pomdp\)",
            id="AEMSSR-upper-bound-without-request-vector",
        ),
        pytest.param(
            lambda: POMCP(_pomdp(), 0.1, max_expansions=1, seed=0).search([0.5, 0.6]),
            ValueError,
            r"belief must be non-negative and sum to 1, got sum 1\.1",
            id="POMCP-search-bad-belief",
        ),
        pytest.param(
            lambda: POMCP(_pomdp(), 0.1, max_expansions=1, seed=0).search([1.0, 0.0, 0.0]),
            ValueError,
            r"belief has 3 entries, the model has 2 states",
            id="POMCP-search-belief-wrong-size",
        ),
        pytest.param(
            lambda: make_domain("nowhere"),
            ValueError,
            r"domain must be one of \('robot_delivery', 'tag'\), got 'nowhere'",
            id="make_domain-unknown",
        ),
        pytest.param(
            lambda: make_planner("sarsop", _pomdp(), 0.1, bounds=None, time_budget=1.0),
            ValueError,
            r"planner must be one of .*, got 'sarsop'",
            id="make_planner-unknown",
        ),
    ]
    return rows


def _env_rows():
    return [
        pytest.param(
            lambda: MicroBattleEnv("nowhere"),
            ValueError,
            r"unknown MicroBattle map 'nowhere'; known maps: 3m, 8m, .*corridor",
            id="MicroBattleEnv-unknown-map",
        ),
        pytest.param(
            lambda: MicroBattleEnv("3m", num_envs=0),
            ValueError,
            r"num_envs must be a positive integer, got 0",
            id="MicroBattleEnv-no-envs",
        ),
        pytest.param(
            _microbattle_illegal_step,
            ValueError,
            r"action 0 of agent 0 in battle 0 is not available \(legal actions: .*\).*"
            r"Read \('agents', 'action_mask'\), or pass strict_actions=False",
            id="MicroBattleEnv-illegal-action",
        ),
        pytest.param(
            lambda: CheckersEnv(num_envs=0),
            ValueError,
            r"num_envs must be a positive integer, got 0",
            id="CheckersEnv-no-envs",
        ),
        pytest.param(
            lambda: POSpreadEnv(num_envs=0),
            ValueError,
            r"num_envs must be an integer >= 1, got 0",
            id="POSpreadEnv-no-envs",
        ),
        pytest.param(
            lambda: TabularPOMDPEnv(_pomdp(), num_envs=0),
            ValueError,
            r"num_envs must be a positive integer, got 0",
            id="TabularPOMDPEnv-no-envs",
        ),
        pytest.param(
            lambda: TabularPOMDPEnv(_pomdp(), state_format="dense"),
            ValueError,
            r"state_format must be one of .*, got 'dense'",
            id="TabularPOMDPEnv-unknown-state-format",
        ),
    ]


_LAN_INFO = lan_recipe.EnvInfo(
    n_agents=N, n_actions=A, observation_size=OBS, state_size=S, episode_limit=10, has_battles=False
)


def _recipe_rows():
    return [
        pytest.param(
            lambda: wbu_recipe.check_config(compose_config("wbu_popgym", "algorithm=ppo")),
            ValueError,
            r"algorithm='ppo': choose one of \('wbu', 'r_a2c'\)",
            id="wbu.check_config-unknown-algorithm",
        ),
        pytest.param(
            lambda: wbu_recipe.check_config(compose_config("wbu_popgym", "env.kind=atari")),
            ValueError,
            r"env.kind='atari': choose one of \('popgym', 'minatar'\)",
            id="wbu.check_config-unknown-env-kind",
        ),
        pytest.param(
            lambda: wbu_recipe.check_config(compose_config("wbu_popgym", "model.activation=gelu")),
            ValueError,
            r"model.activation='gelu': choose one of \(",
            id="wbu.check_config-unknown-activation",
        ),
        pytest.param(
            lambda: wbu_recipe.check_config(compose_config("wbu_popgym", "env.num_envs=0")),
            ValueError,
            r"env.num_envs must be a positive integer, got 0",
            id="wbu.check_config-no-envs",
        ),
        pytest.param(
            lambda: lan_recipe.make_agent_network(
                compose_config("lan_smac_like", "algorithm=mappo"), _LAN_INFO
            ),
            ValueError,
            r"algorithm='mappo': choose one of "
            r"\('lan', 'lan_mean', 'iql', 'vdn', 'qmix', 'qplex', 'iql_no_fog'\)",
            id="lan.make_agent_network-unknown-algorithm",
        ),
        pytest.param(
            lambda: lan_recipe.make_loss(
                compose_config("lan_smac_like", "algorithm=qplex"),
                lan_recipe.make_agent_network(compose_config("lan_smac_like", "algorithm=qplex"), _LAN_INFO),
                _LAN_INFO,
            ),
            ValueError,
            r"algorithm=qplex needs an env whose agent_state_index says where each agent's features lie",
            id="lan.make_loss-qplex-without-agent-features",
        ),
        pytest.param(
            lambda: lan_recipe.make_base_env(
                compose_config("lan_smac_like", "env.map=nowhere"), num_envs=1, seed=0
            ),
            ValueError,
            r"unknown MicroBattle map 'nowhere'; known maps: ",
            id="lan.make_base_env-unknown-map",
        ),
        pytest.param(
            lambda: lan_recipe.make_base_env(
                compose_config("lan_smac_like", "env.name=sc2"), num_envs=1, seed=0
            ),
            ValueError,
            r"env.name='sc2': choose one of \('microbattle', 'smax', 'checkers', 'spread'\)",
            id="lan.make_base_env-unknown-env",
        ),
        pytest.param(
            lambda: lan_recipe.make_base_env(compose_config("lan_smac_like"), num_envs=0, seed=0),
            ValueError,
            r"num_envs must be a positive integer, got 0",
            id="lan.make_base_env-no-envs",
        ),
    ]


TABLE = [*_td_loss_rows(), *_model_loss_rows(), *_pomdp_rows(), *_cost_and_planner_rows(), *_env_rows()]
TABLE += _recipe_rows()


@pytest.mark.parametrize(("call", "error", "message"), TABLE)
def test_bad_input_is_refused_with_a_message_naming_it_and_the_fix(call, error, message):
    with pytest.raises(error) as info:
        call()
    text = str(info.value.args[0]) if info.value.args else str(info.value)
    assert re.search(message, text, re.DOTALL), f"message does not match {message!r}:\n{text}"


# ------------------------------------------------------------------------- what the checks must not refuse
@pytest.mark.parametrize("name", TD_LOSSES)
def test_no_legal_action_is_accepted_where_the_target_does_not_read_it(name):
    """Terminal and padded steps may carry an all-false action mask (episode replay pads with zeros)."""
    loss = TD_LOSSES[name]()
    terminal = _sequences(
        **{
            "next/agents/action_mask": _set((0, 2), False),
            "next/terminated": _set((0, 2), True),
        }
    )
    assert torch.isfinite(loss(terminal)["loss_td"])
    padded = _sequences(
        **{
            "next/agents/action_mask": _set((1, 2), False),
            "next/reward": _set((1, 2), 0.0),
            "collector/mask": torch.tensor([[True] * 3, [True, True, False]]),
        }
    )
    assert torch.isfinite(loss(padded)["loss_td"])
    unmarked_padding = padded.exclude(("collector", "mask"))  # every agent without an action: padding
    assert torch.isfinite(loss(unmarked_padding)["loss_td"])


def test_make_greedy_policy_refuses_a_mask_with_no_legal_action():
    base = CheckersEnv(num_envs=2, seed=0)
    net = LocalAdvantageNetwork(base.OBSERVATION_SIZE, base.NUM_ACTIONS, base.n_agents)
    from torchrl.envs import InitTracker, TransformedEnv

    env = TransformedEnv(base, InitTracker()).append_transform(net.make_tensordict_primer())
    policy, _ = make_greedy_policy(net, env.full_action_spec, n_actions=base.NUM_ACTIONS)
    td = env.reset()
    td["agents", "action_mask"] = torch.zeros_like(td["agents", "action_mask"])
    with pytest.raises(ValueError, match=r"\('agents', 'action_mask'\).*no legal action"):
        policy(td)
