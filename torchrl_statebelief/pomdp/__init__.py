"""Tabular POMDPs with exact belief updates, the equivalent POMDP of a POMDP-SR, and the benchmark domains.

The model layer: envs, transforms and planners are built on it, and it imports none of them.

Examples:
    >>> from torchrl_statebelief.pomdp import domains
    >>> pomdp = domains.tag()
    >>> pomdp.num_states, pomdp.num_observations, pomdp.num_actions
    (842, 30, 5)
"""

from torchrl_statebelief.pomdp import domains
from torchrl_statebelief.pomdp.model import (
    SR_NO_REQUEST,
    SR_REQUEST,
    Expansion,
    StateRequestPOMDP,
    TabularPOMDP,
)

__all__ = ["SR_NO_REQUEST", "SR_REQUEST", "Expansion", "StateRequestPOMDP", "TabularPOMDP", "domains"]
