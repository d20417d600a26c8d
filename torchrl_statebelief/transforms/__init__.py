"""TorchRL env transforms: buy the privileged state (``StateRequest``), track the exact belief
(``ExactBelief``), carry WBU's learned sub-belief through rollouts (``BeliefTransform``), write the agents'
previous action for stock TorchRL policies (``PreviousAction``).

Examples:
    >>> import torch
    >>> from torchrl.envs import TransformedEnv
    >>> from torchrl_statebelief.envs import TabularPOMDPEnv
    >>> from torchrl_statebelief.pomdp import domains
    >>> from torchrl_statebelief.transforms import ExactBelief, StateRequest
    >>> pomdp = domains.tag()
    >>> env = TransformedEnv(TabularPOMDPEnv(pomdp, num_envs=4, seed=0), StateRequest(1.0))
    >>> env = TransformedEnv(env, ExactBelief(pomdp), auto_unwrap=False)
    >>> rollout = env.rollout(6)
    >>> rollout["phase"][0, :, 0].tolist()
    [0, 1, 0, 1, 0, 1]
    >>> torch.allclose(rollout["next", "state_belief"].sum(-1), torch.ones(4, 6, dtype=torch.float64))
    True
"""

from torchrl_statebelief.transforms.belief_transform import BeliefTransform
from torchrl_statebelief.transforms.exact_belief import ExactBelief
from torchrl_statebelief.transforms.previous_action import PreviousAction
from torchrl_statebelief.transforms.state_request import StateRequest

__all__ = ["BeliefTransform", "ExactBelief", "PreviousAction", "StateRequest"]
