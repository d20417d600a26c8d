"""Every tensordict key the library reads or writes, declared once.

Components take their keys from here as defaults and let users change them with
``set_keys`` / ``in_keys`` / ``out_keys``, as TorchRL modules do. A nested key is a
tuple; ``("agents", "observation")`` lives in the ``"agents"`` group, with the agent
dimension right after the batch dimensions (TorchRL's multi-agent convention).

Examples:
    >>> from torchrl_statebelief import keys
    >>> keys.STATE
    'state'
    >>> keys.AGENT_ACTION_MASK
    ('agents', 'action_mask')
    >>> keys.next_key(keys.REWARD)
    ('next', 'reward')
"""

from __future__ import annotations

NestedKey = str | tuple[str, ...]

NEXT = "next"
"""The sub-tensordict holding what a step returns (TorchRL's convention)."""

STATE = "state"
"""Privileged true state, at the root of every env: float features, or an index /
one-hot vector for tabular models. Training may read it; a deployed policy must not."""

OBSERVATION = "observation"
"""Single-agent observation, as in TorchRL."""
ACTION = "action"
"""Single-agent action, as in TorchRL."""
REWARD = "reward"
"""Reward; a shared team reward ``[*B, 1]`` in cooperative multi-agent envs."""
DONE = "done"
TERMINATED = "terminated"
TRUNCATED = "truncated"
IS_INIT = "is_init"
"""Written by TorchRL's ``InitTracker``; recurrent modules reset their hidden state on it."""
PADDING_MASK = ("collector", "mask")
"""Validity mask of padded episode batches: ``True`` on real steps, ``False`` on padding (TorchRL's name)."""
TD_ERROR = "td_error"
"""Each step's TD error, which the losses write into their input batch: the priority of prioritized replay."""
PRIORITY_WEIGHT = "priority_weight"
"""A prioritized sample's importance-sampling weights (TorchRL's name); the losses weigh their terms by it."""
SAMPLE_INDEX = "index"
"""The storage slots a sample was drawn from (TorchRL's name), for the priority update."""

AGENTS = "agents"
"""The group of per-agent entries in multi-agent envs."""
AGENT_OBSERVATION = (AGENTS, OBSERVATION)
AGENT_ACTION = (AGENTS, ACTION)
AGENT_ACTION_MASK = (AGENTS, "action_mask")
"""Boolean ``[*B, n_agents, n_actions]``: which actions each agent may take."""
AGENT_ADVANTAGE = (AGENTS, "advantage")
"""LAN's local advantages ``[*B, n_agents, n_actions]``."""
STATE_VALUE = "state_value"
"""LAN's centralized value ``[*B, 1]``, read from the privileged state."""
INFO = "info"
"""Sub-tensordict of per-step episode information (TorchRL's SMACv2 wrapper's name)."""
BATTLE_WON = (INFO, "battle_won")
"""Boolean flag ``[*B, 1]`` of SMAC-like envs, written under ``"next"`` when a battle is won (as TorchRL's
``SMACv2Env`` writes it)."""
LEGACY_BATTLE_WON = "battle_won"
"""The root key :data:`BATTLE_WON` had before; ``MicroBattleEnv`` writes it one more release (deprecated)."""

REQUEST_STATE = "request_state"
"""Action added by ``StateRequest``: 1 = pay the cost and see the state."""
REVEALED_STATE = "revealed_state"
"""Observation added by ``StateRequest``: the revealed state, zeros when not revealed."""
STATE_REVEALED = "state_revealed"
"""Boolean observation added by ``StateRequest``: whether the state was revealed."""
PHASE = "phase"
"""Observation added by ``StateRequest`` in two-phase mode: 0 = request decision, 1 = env action."""

STATE_BELIEF = "state_belief"
"""Written by ``ExactBelief``: probability vector over the states of a tabular model."""
SUB_BELIEF = "sub_belief"
"""Written by ``BeliefTransform``: WBU's belief parameters β (TorchRL's RSSM already uses ``"belief"``)."""
RNN_EMBEDDING = "rnn_embedding"
"""R-A2C's GRU output ``h_t``, the feature its A2C heads read (``("next", ...)`` for GAE)."""
RECURRENT_STATE = "recurrent_state"
"""R-A2C's GRU hidden state carried through collection (the state *before* the step at the root)."""


def next_key(key: NestedKey) -> tuple[str, ...]:
    """Returns ``key`` under the ``"next"`` sub-tensordict.

    Args:
        key: a string or a tuple of strings.

    Examples:
        >>> next_key(("agents", "observation"))
        ('next', 'agents', 'observation')
    """
    if isinstance(key, str):
        return (NEXT, key)
    return (NEXT, *key)
