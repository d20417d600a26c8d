"""Benchmark POMDPs of thesis §4.7.1: Tag and RobotDelivery."""

from torchrl_statebelief.pomdp.domains.robot_delivery import (
    ROBOT_DELIVERY_ACTIONS,
    robot_delivery,
    robot_delivery_state_count,
)
from torchrl_statebelief.pomdp.domains.tag import TAG_ACTIONS, TAG_CELLS, tag

__all__ = [
    "ROBOT_DELIVERY_ACTIONS",
    "TAG_ACTIONS",
    "TAG_CELLS",
    "robot_delivery",
    "robot_delivery_state_count",
    "tag",
]
