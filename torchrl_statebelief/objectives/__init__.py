"""TorchRL losses: WBU's ``WAEMDPLoss`` and ``BeliefLoss``.

Examples:
    >>> from torchrl_statebelief.objectives import BeliefLoss, WAEMDPLoss
    >>> WAEMDPLoss.MINIMIZER_KEYS[0], BeliefLoss.MINIMIZER_KEYS[0]
    ('loss_reconstruction', 'loss_belief')
"""

from torchrl_statebelief.objectives.belief import BeliefLoss
from torchrl_statebelief.objectives.wae_mdp import WAEMDPLoss, gradient_penalty

__all__ = ["BeliefLoss", "WAEMDPLoss", "gradient_penalty"]
