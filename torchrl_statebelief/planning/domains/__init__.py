"""Benchmark POMDPs of thesis §4.7.1: Tag and RobotDelivery."""

from torchrl_statebelief.planning.domains.tag import TAG_ACTIONS, TAG_CELLS, tag

__all__ = ["TAG_ACTIONS", "TAG_CELLS", "tag"]
