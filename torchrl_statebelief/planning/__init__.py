"""Offline bounds and the online planners AEMS-SR, AEMS and POMCP, for the models of ``pomdp``.

Examples:
    >>> from torchrl_statebelief.planning import blind
    >>> from torchrl_statebelief.pomdp import domains
    >>> blind(domains.tag()).alphas.shape
    (5, 842)
"""

from torchrl_statebelief.planning import bounds
from torchrl_statebelief.planning.aems import AEMS
from torchrl_statebelief.planning.aems_sr import AEMSSR
from torchrl_statebelief.planning.bounds import AlphaVectors, blind, fib, fib_sr, qmdp, qmdp_sr
from torchrl_statebelief.planning.pomcp import POMCP
from torchrl_statebelief.planning.search import Planner, SearchResult

__all__ = [
    "AEMS",
    "AEMSSR",
    "AlphaVectors",
    "POMCP",
    "Planner",
    "PlannerPolicy",
    "SearchResult",
    "blind",
    "bounds",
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
