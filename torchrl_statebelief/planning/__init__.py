"""Tabular POMDPs, exact beliefs, offline bounds and (with the planner issue) online planners.

Examples:
    >>> from torchrl_statebelief.planning import domains, bounds
    >>> pomdp = domains.tag()
    >>> pomdp.num_states, pomdp.num_observations, pomdp.num_actions
    (842, 30, 5)
"""

from torchrl_statebelief.planning import bounds, domains
from torchrl_statebelief.planning.bounds import AlphaVectors, blind, fib, fib_sr, qmdp, qmdp_sr
from torchrl_statebelief.planning.pomdp import SR_NO_REQUEST, SR_REQUEST, Expansion, StateRequestPOMDP, TabularPOMDP

__all__ = [
    "AlphaVectors",
    "Expansion",
    "SR_NO_REQUEST",
    "SR_REQUEST",
    "StateRequestPOMDP",
    "TabularPOMDP",
    "blind",
    "bounds",
    "domains",
    "fib",
    "fib_sr",
    "qmdp",
    "qmdp_sr",
]
