"""Tabular POMDPs, exact beliefs, offline bounds and the online planners AEMS-SR, AEMS and POMCP.

Examples:
    >>> from torchrl_statebelief.planning import domains, bounds
    >>> pomdp = domains.tag()
    >>> pomdp.num_states, pomdp.num_observations, pomdp.num_actions
    (842, 30, 5)
"""

from torchrl_statebelief.planning import bounds, domains
from torchrl_statebelief.planning.aems import AEMS
from torchrl_statebelief.planning.aems_sr import AEMSSR
from torchrl_statebelief.planning.bounds import AlphaVectors, blind, fib, fib_sr, qmdp, qmdp_sr
from torchrl_statebelief.planning.pomcp import POMCP
from torchrl_statebelief.planning.pomdp import SR_NO_REQUEST, SR_REQUEST, Expansion, StateRequestPOMDP, TabularPOMDP
from torchrl_statebelief.planning.search import Planner, SearchResult

__all__ = [
    "AEMS",
    "AEMSSR",
    "AlphaVectors",
    "Expansion",
    "POMCP",
    "Planner",
    "PlannerPolicy",
    "SR_NO_REQUEST",
    "SR_REQUEST",
    "SearchResult",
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


def __getattr__(name: str) -> type:
    """``PlannerPolicy`` loads tensordict (~1.5 s): import it on first use only."""
    if name == "PlannerPolicy":
        from torchrl_statebelief.planning.policy import PlannerPolicy

        return PlannerPolicy
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
