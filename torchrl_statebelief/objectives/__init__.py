"""TorchRL losses: ``LANLoss`` and its value-decomposition baselines; WBU's ``WAEMDPLoss`` and ``BeliefLoss``.

Examples:
    >>> from torchrl_statebelief.objectives import BeliefLoss, WAEMDPLoss
    >>> WAEMDPLoss.MINIMIZER_KEYS[0], BeliefLoss.MINIMIZER_KEYS[0]
    ('loss_reconstruction', 'loss_belief')
"""

from torchrl_statebelief.objectives.belief import BeliefLoss
from torchrl_statebelief.objectives.lan import LANLoss
from torchrl_statebelief.objectives.value_decomposition import ValueDecompositionLoss
from torchrl_statebelief.objectives.wae_mdp import WAEMDPLoss, gradient_penalty

__all__ = ["BeliefLoss", "LANLoss", "ValueDecompositionLoss", "WAEMDPLoss", "gradient_penalty"]
