"""Networks and distributions: LAN's advantage and value networks with a multi-agent GRU; WBU's
WAE-MDP, relaxed-Bernoulli MADE and belief updater.

Examples:
    >>> import torch
    >>> from torchrl_statebelief.modules import AutoregressiveRelaxedBernoulli
    >>> made = AutoregressiveRelaxedBernoulli(2, 3, hidden=(8,), temperature=0.5)
    >>> made(torch.zeros(3)).rsample().shape
    torch.Size([2])
"""

from torchrl_statebelief.modules.belief import BeliefUpdater
from torchrl_statebelief.modules.lan import CentralizedValue, LocalAdvantageNetwork, make_greedy_policy
from torchrl_statebelief.modules.multi_agent_gru import MultiAgentGRU
from torchrl_statebelief.modules.recurrent_a2c import RecurrentEncoder, make_actor_critic
from torchrl_statebelief.modules.relaxed_bernoulli import (
    AutoregressiveRelaxedBernoulli,
    AutoregressiveRelaxedBernoulliDistribution,
    binary_concrete_log_prob,
)
from torchrl_statebelief.modules.wae_mdp import (
    WAEMDP,
    LipschitzCritic,
    StateObservationEncoder,
    call_with_detached_parameters,
)

__all__ = [
    "AutoregressiveRelaxedBernoulli",
    "AutoregressiveRelaxedBernoulliDistribution",
    "BeliefUpdater",
    "CentralizedValue",
    "LocalAdvantageNetwork",
    "MultiAgentGRU",
    "RecurrentEncoder",
    "LipschitzCritic",
    "StateObservationEncoder",
    "WAEMDP",
    "binary_concrete_log_prob",
    "call_with_detached_parameters",
    "make_actor_critic",
    "make_greedy_policy",
]
