"""MicroBattle: a batched, pure-torch, SMAC-like multi-agent environment (no StarCraft II needed).

* :class:`MicroBattleEnv` — the TorchRL env (``("agents", ...)`` group, privileged ``"state"``).
* :class:`MapSpec`, :func:`register_map`, :data:`MAPS`, :func:`available_maps`, :func:`get_map` —
  the map registry (the 14 SMAC maps of the thesis's Table 3.1, plus 3m and 8m).
* :data:`UNIT_TYPES` / :class:`UnitType` — unit numbers and their sources.

Examples:
    >>> from torchrl_statebelief.envs.microbattle import MicroBattleEnv, available_maps
    >>> len(available_maps()) >= 16
    True
    >>> env = MicroBattleEnv("2s3z", num_envs=2, seed=0)
    >>> td = env.reset()
    >>> td["agents", "action_mask"].shape, td["state"].shape
    (torch.Size([2, 5, 11]), torch.Size([2, 125]))
"""

from torchrl_statebelief.envs.microbattle.env import MicroBattleEnv, random_legal_actions
from torchrl_statebelief.envs.microbattle.maps import MAPS, MapSpec, available_maps, get_map, register_map
from torchrl_statebelief.envs.microbattle.units import UNIT_TYPES, UnitType

__all__ = [
    "MAPS",
    "UNIT_TYPES",
    "MapSpec",
    "MicroBattleEnv",
    "UnitType",
    "available_maps",
    "get_map",
    "random_legal_actions",
    "register_map",
]
